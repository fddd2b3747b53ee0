"""Four-stage variable-impedance experiments (thesis Ch. 5, Tables 5.1–5.4, Figs. 5.2–5.15).

For one task (spring, non-linear spring, board polishing, porridge stirring) the trials of each stage
run in one batched MJX call (`sims.impedance.batch_trials`):

1. "high":     no model, constant K_max          2. "low":      no model, constant K_free
3. "model":    model (online IGMM), constant K_free
4. "adaptive": model, stiffness from the prediction error (eq. 4.2)
   "efferent": stage 4 with the efferent copy in the model input (H2)

Stages 1/2 share one compiled function (a constant stiffness passed as K_free), and so do 3/4
(stage 3 is the adaptive law with K_max = K_free, which is exactly constant), so a task costs two
compilations (three with the efferent variant). Trials differ by their sensor-noise seed and a
random start offset. Springs and porridge learn from scratch within the trial. Polishing follows the
thesis: the model is first learned along an epicycle at high stiffness on surface 1 (per trial),
stages 3/4 start from it on the sine wave; then on surface 2 the surface-1 model (as stage 4 left
it) is re-used frozen ("s2-reused") or adapted online ("s2-adapted"), next to "s2-high"/"s2-low".

Results: per stage and axis the RMS tracking error (mean ± std over trials), mean stiffness, RMS
force-prediction error, the same RMS over the first and last third of the trial (adaptation), and
the thesis's orderings as measured booleans. `save_experiment` writes JSON + PNG plots.
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import jax
import matplotlib
import matplotlib.pyplot as plt
import numpy as np

from dynamics.checks import INT32_MAX, check_choice, check_positive_int
from dynamics.compile import cached
from sims import impedance as imp
from sims.filters import butter_lowpass, filtfilt
from sims.sensor import FTSensorConfig
from sims.tasks import EE_KINDS, TASK_NAMES, make_task
from train.io.data import atomic_save_figure, write_json
from train.io.provenance import provenance
from train.logs import progress as bar
from train.logs import stage

_log = logging.getLogger(__name__)
RESULT_FORMAT = "fmplan.impedance-experiment"
RESULT_VERSION = 1
AXES = ("x", "y", "z")

STAGE_LABELS = {
    "high": "1: no model, high constant stiffness",
    "low": "2: no model, low constant stiffness",
    "model": "3: model, low constant stiffness",
    "adaptive": "4: model, adaptive stiffness",
    "efferent": "4 with efferent copy (H2)",
    "s2-high": "surface 2: high constant stiffness",
    "s2-low": "surface 2: low constant stiffness, no model",
    "s2-reused": "surface 2: surface-1 model re-used frozen, adaptive stiffness",
    "s2-adapted": "surface 2: surface-1 model adapted online, adaptive stiffness",
}


@dataclass(frozen=True)
class ExperimentConfig:
    """One experiment: a task through the four stages.

    task:           "spring" | "nonlinear-spring" | "polishing" | "porridge".
    trials:         trials per stage (seeds and start offsets), >= 1.
    steps:          control steps per trial (2 ms each: 3000 = 6 s, as the thesis's plots).
    ee:             "cartesian" (point mass, fast) or "arm7" (7-DoF arm, task-space law).
    seed:           PRNG seed of the trials' noise and start offsets.
    start_noise:    std of the start offset per perturbed axis, m.
    record_every:   log every n-th step for the plots (must divide steps).
    chunk:          trials vmapped together (lax.map over chunks; see `batch_trials`); None: the
                    end-effector's default (`sims.impedance.default_chunk`: 128, or 1 for the arm on CPU).
    efferent:       also run the efferent-copy variant (H2).
    pretrain_steps: polishing: steps of the epicycle run that learns the first model (None: steps).
    k_free, k_max:  low and high stiffness, N/m. slope, centre: logistic of the stiffness law (1/N, N).
    sensor_noise:   force-sensor noise std, N. capacity: IGMM component slots.
    ft_sensor:      read the force through a wrist F/T sensor model (`sims.sensor.FTSensorConfig()`: ATI
                    Mini45 resolution and noise, bias drift, one-sample delay) on top of sensor_noise.
    """

    task: str = "spring"
    trials: int = 16
    steps: int = 3000
    ee: str = "cartesian"
    seed: int = 0
    start_noise: float = 0.005
    record_every: int = 5
    chunk: int | None = None
    efferent: bool = True
    pretrain_steps: int | None = None
    k_free: float = 100.0
    k_max: float = 1000.0
    slope: float = 1.5
    centre: float = 2.0
    sensor_noise: float = 0.5
    capacity: int = 8
    ft_sensor: bool = True

    def __post_init__(self):
        check_choice("task", self.task, TASK_NAMES)
        check_choice("ee", self.ee, EE_KINDS)
        optional = tuple(n for n in ("chunk", "pretrain_steps") if getattr(self, n) is not None)
        for name in ("trials", "steps", "record_every", "capacity") + optional:
            check_positive_int(name, getattr(self, name), INT32_MAX, numpy=False)
        if self.steps % self.record_every:
            raise ValueError(f"record_every ({self.record_every}) must divide steps ({self.steps})")
        if self.start_noise < 0 or self.sensor_noise < 0:
            raise ValueError(f"start_noise and sensor_noise must be >= 0, got {self.start_noise}, {self.sensor_noise}")
        if not 0 < self.k_free <= self.k_max:
            raise ValueError(f"need 0 < k_free <= k_max (stiffness bounds reversed?), got {self.k_free}, {self.k_max}")
        if not (math.isfinite(self.slope) and self.slope > 0):
            raise ValueError(f"slope (of the stiffness law's logistic) must be > 0 (1/N), got {self.slope}")
        if not (math.isfinite(self.centre) and self.centre >= 0):
            raise ValueError(f"centre (of the stiffness law's logistic) must be >= 0 (N), got {self.centre}")

    @classmethod
    def quick(cls, task: str = "spring", **changes) -> "ExperimentConfig":
        """Tiny sizes for a smoke run (2 trials × 500 steps, no efferent variant)."""
        base = dict(task=task, trials=2, steps=500, record_every=2, efferent=False, pretrain_steps=500)
        base.update(changes)
        return cls(**base)


# ----------------------------------------------------------------------------------------------
# Tasks and stage configurations
# ----------------------------------------------------------------------------------------------
def controller_config(exp: ExperimentConfig, task, kind: str, efferent: bool = False, learn: bool = True):
    """ImpedanceConfig for `kind` "nomodel" (constant stiffness = params.k_free) or "model" (adaptive)."""
    common = dict(
        force_axes=task.force_axes,
        target_force=task.target_force,
        k_free=exp.k_free,
        k_max=exp.k_max,
        slope=exp.slope,
        centre=exp.centre,
        sensor_noise=exp.sensor_noise,
        sensor=FTSensorConfig() if exp.ft_sensor else None,
        efferent=efferent,
        igmm=imp.default_igmm_config(efferent=efferent, capacity=exp.capacity),
    )
    if kind == "nomodel":
        return imp.ImpedanceConfig(stiffness="free", use_model=False, learn=False, **common)
    if kind == "model":
        return imp.ImpedanceConfig(stiffness="adaptive", use_model=True, learn=learn, **common)
    if kind == "pretrain":
        # high constant stiffness, model learned but not used (the thesis's demonstration run)
        return imp.ImpedanceConfig(stiffness="max", use_model=False, learn=True, **common)
    raise ValueError(f"unknown controller kind {kind!r}")


def stage_params(cfg, stage: str):
    """StiffnessParams of a stage: 'high' = constant K_max, 'model' = law with K_max = K_free."""
    p = cfg.params()
    if stage in ("high", "s2-high"):
        return p._replace(k_free=p.k_max)
    if stage == "model":
        return p._replace(k_max=p.k_free)
    return p


# ----------------------------------------------------------------------------------------------
# Running
# ----------------------------------------------------------------------------------------------
class _Runner:
    """Runs the stages of one experiment: one batched, jitted trial function per (task, controller config,
    steps), kept in the compile cache (`dynamics.compile`) under the task."""

    def __init__(self, exp: ExperimentConfig, progress: Callable[[str], None] | None, total: int | None = None,
                 labels: dict[str, str] | None = None):
        self.exp = exp
        self.progress = progress or (lambda msg: None)
        self.labels = STAGE_LABELS if labels is None else labels
        self.bar = bar(desc=f"impedance {exp.task}", total=stage_count(exp) if total is None else total, unit="stage")
        key = jax.random.PRNGKey(exp.seed)
        k_noise, k_off = jax.random.split(key)
        self.keys = jax.random.split(k_noise, exp.trials)
        self.offsets_raw = exp.start_noise * jax.random.normal(k_off, (exp.trials, 3))
        self.timing: dict[str, float] = {}

    def run(self, name: str, task, cfg, params, model_states=None, steps=None, record=True):
        steps = self.exp.steps if steps is None else steps
        rec = self.exp.record_every if record and steps % self.exp.record_every == 0 else 0
        chunk = self.exp.chunk or imp.default_chunk(task.plant)
        fn = cached(task, ("trials", cfg, steps, rec, chunk),
                    lambda: imp.batch_trials(imp.make_trial(task, cfg, steps, record_every=rec), chunk=chunk))

        t0 = time.perf_counter()
        label = f"impedance {self.exp.task} stage {name} ({self.labels.get(name, 'pretraining on the epicycle')}), " \
                f"{self.exp.trials} trials x {steps} steps"
        with stage(label, _log):
            metrics, log, cs = fn(params, self.keys, self.offsets_raw, model_states)
            jax.block_until_ready(metrics)
        self.timing[name] = time.perf_counter() - t0
        self.bar.update()
        self.progress(f"  {name:<11} {self.timing[name]:6.1f} s  ({self.labels.get(name, name)})")
        return metrics, log, cs


def stage_count(exp: ExperimentConfig) -> int:
    """How many batched runs (stages and pretraining runs) `run_experiment` makes for `exp`."""
    if exp.task == "polishing":
        return 1 + 4 + (2 if exp.efferent else 0) + 4
    return 4 + (1 if exp.efferent else 0)


def _to_numpy(tree):
    return jax.tree_util.tree_map(lambda a: np.asarray(a), tree)


def run_experiment(exp: ExperimentConfig, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run every stage of `exp` and return the results (numpy): {"config", "task", "report_axes",
    "stages": {name: {"metrics": TrialMetrics (per trial), "log": TrialLog of all trials}}, "timing"}.

    Each stage logs a start and an end line (logger "train.experiments.impedance"; a bar over the stages on
    a terminal); progress: also called with one line per stage (e.g. `print`)."""
    _log.info("impedance experiment: task %s, %d trials x %d steps, ee %s", exp.task, exp.trials, exp.steps, exp.ee)
    runner = _Runner(exp, progress)
    try:
        return _run_stages(exp, runner)
    finally:
        runner.bar.close()


def _run_stages(exp: ExperimentConfig, runner: "_Runner") -> dict[str, Any]:
    stages: dict[str, dict] = {}

    def keep(name, out):
        metrics, log, cs = out
        stages[name] = {"metrics": _to_numpy(metrics), "log": _to_numpy(log) if log is not None else None}
        return cs

    if exp.task == "polishing":
        task = make_task("polishing", exp.ee, surface=1, trajectory="sine")
        epi = make_task("polishing", exp.ee, surface=1, trajectory="epicycle")
        pre_steps = exp.pretrain_steps or exp.steps
        nomodel = controller_config(exp, task, "nomodel")
        model = controller_config(exp, task, "model")
        pre = controller_config(exp, task, "pretrain")
        _, _, pre_cs = runner.run("pretrain", epi, pre, pre.params(), steps=pre_steps, record=False)
        for st in ("high", "low"):
            keep(st, runner.run(st, task, nomodel, stage_params(nomodel, st)))
        keep("model", runner.run("model", task, model, stage_params(model, "model"), pre_cs.model))
        s1_cs = keep("adaptive", runner.run("adaptive", task, model, stage_params(model, "adaptive"), pre_cs.model))
        if exp.efferent:
            pre_e = controller_config(exp, task, "pretrain", efferent=True)
            model_e = controller_config(exp, task, "model", efferent=True)
            _, _, pre_e_cs = runner.run("pretrain-e", epi, pre_e, pre_e.params(), steps=pre_steps, record=False)
            keep("efferent", runner.run("efferent", task, model_e, model_e.params(), pre_e_cs.model))
        task2 = make_task("polishing", exp.ee, surface=2, trajectory="sine")
        for st in ("s2-high", "s2-low"):
            keep(st, runner.run(st, task2, nomodel, stage_params(nomodel, st)))
        frozen = controller_config(exp, task2, "model", learn=False)
        keep("s2-reused", runner.run("s2-reused", task2, frozen, frozen.params(), s1_cs.model))
        keep("s2-adapted", runner.run("s2-adapted", task2, model, model.params(), s1_cs.model))
    else:
        task = make_task(exp.task, exp.ee)
        nomodel = controller_config(exp, task, "nomodel")
        model = controller_config(exp, task, "model")
        for st in ("high", "low"):
            keep(st, runner.run(st, task, nomodel, stage_params(nomodel, st)))
        for st in ("model", "adaptive"):
            keep(st, runner.run(st, task, model, stage_params(model, st)))
        if exp.efferent:
            model_e = controller_config(exp, task, "model", efferent=True)
            keep("efferent", runner.run("efferent", task, model_e, model_e.params()))
    return {
        "config": exp,
        "task": task.config,
        "report_axes": tuple(task.report_axes),
        "dt": task.plant.dt,
        "stages": stages,
        "timing": runner.timing,
    }


# ----------------------------------------------------------------------------------------------
# Summaries
# ----------------------------------------------------------------------------------------------
def _third(n: int, part: str) -> slice:
    """The first (`part` "first") or else the last third of n logged steps, at least one step."""
    m = max(n // 3, 1)
    return slice(0, m) if part == "first" else slice(n - m, n)


def _segment_rms(log, axes, part: str) -> np.ndarray | None:
    """RMS tracking error over the first or last third of the logged trials: (trials, len(axes))."""
    if log is None:
        return None
    err = (log.x_ref - log.x)[..., list(axes)]  # (B, T', A)
    return np.sqrt(np.mean(err[:, _third(err.shape[1], part)] ** 2, axis=1))


def summarise(result: dict[str, Any]) -> dict[str, Any]:
    """Tables of the experiment: per stage and reported axis mean ± std over trials, and orderings."""
    axes = result["report_axes"]
    rows = []
    by_name = {}
    for name, st in result["stages"].items():
        m = st["metrics"]
        has_model = name not in ("high", "low", "s2-high", "s2-low")
        row = {
            "stage": name,
            "label": STAGE_LABELS.get(name, name),
            "axes": [AXES[a] for a in axes],
            "rms_error_mean": m.rms_error[:, axes].mean(0).tolist(),
            "rms_error_std": m.rms_error[:, axes].std(0).tolist(),
            "mean_stiffness": m.mean_stiffness[:, axes].mean(0).tolist(),
            "mean_stiffness_std": m.mean_stiffness[:, axes].std(0).tolist(),
            "rms_force_error": m.rms_force_error[:, axes].mean(0).tolist() if has_model else None,
            "rms_force_error_std": m.rms_force_error[:, axes].std(0).tolist() if has_model else None,
            "n_components": float(np.mean(m.n_components)) if has_model else None,
            "max_force": float(np.max(m.max_force)),
        }
        for part in ("first", "last"):
            seg = _segment_rms(st["log"], axes, part)
            row[f"rms_error_{part}_third"] = None if seg is None else seg.mean(0).tolist()
        rows.append(row)
        by_name[name] = row
    return {"rows": rows, "orderings": orderings(by_name)}


def orderings(rows: dict[str, dict]) -> dict[str, Any]:
    """The thesis's claims as measured facts (mean over reported axes of the RMS tracking error)."""

    def e(n):
        return float(np.mean(rows[n]["rms_error_mean"]))

    def k(n):
        return float(np.mean(rows[n]["mean_stiffness"]))

    out: dict[str, Any] = {}
    if all(n in rows for n in ("high", "low", "model", "adaptive")):
        out["stage4_beats_stage2"] = e("adaptive") < e("low")
        out["stage4_beats_stage3"] = e("adaptive") < e("model")
        out["stage4_over_stage1_error_ratio"] = e("adaptive") / max(e("high"), 1e-12)
        out["stage4_within_1.5x_of_stage1"] = e("adaptive") <= 1.5 * e("high")
        out["stage4_over_stage1_stiffness_ratio"] = k("adaptive") / max(k("high"), 1e-12)
        out["stage4_lower_stiffness_than_stage1"] = k("adaptive") < k("high")
    if "efferent" in rows and "adaptive" in rows:
        out["efferent_beats_stage4"] = e("efferent") < e("adaptive")
    if "s2-reused" in rows and "s2-adapted" in rows:
        out["s2_reused_worse_than_adapted"] = e("s2-reused") > e("s2-adapted")
        first_r, first_a = rows["s2-reused"]["rms_error_first_third"], rows["s2-adapted"]["rms_error_first_third"]
        last_r, last_a = rows["s2-reused"]["rms_error_last_third"], rows["s2-adapted"]["rms_error_last_third"]
        if first_a is not None and last_a is not None:
            out["s2_adapted_last_over_first_third"] = float(np.mean(last_a) / max(np.mean(first_a), 1e-12))
            out["s2_reused_last_over_first_third"] = float(np.mean(last_r) / max(np.mean(first_r), 1e-12))
    return out


def format_table(summary: dict[str, Any]) -> str:
    """Plain-text table: stage, RMS error per axis (mm, ± std), mean stiffness, prediction error."""
    lines = []
    rows = summary["rows"]
    if not rows:
        return ""
    axes = rows[0]["axes"]
    head = f"{'stage':<11}" + "".join(f"{'rms ' + a + ' (mm)':>18}" for a in axes)
    head += f"{'K mean (N/m)':>14}{'f-pred err (N)':>16}{'comps':>7}"
    lines.append(head)
    for r in rows:
        s = f"{r['stage']:<11}"
        for mu, sd in zip(r["rms_error_mean"], r["rms_error_std"]):
            s += f"{1000 * mu:>11.2f} ± {1000 * sd:<5.2f}"
        s += f"{np.mean(r['mean_stiffness']):>14.1f}"
        s += f"{np.mean(r['rms_force_error']):>16.3f}" if r["rms_force_error"] is not None else f"{'-':>16}"
        s += f"{r['n_components']:>7.1f}" if r["n_components"] is not None else f"{'-':>7}"
        lines.append(s)
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# Files
# ----------------------------------------------------------------------------------------------
def save_experiment(result: dict[str, Any], out_dir: str | Path, plots: bool = True) -> dict[str, Path]:
    """Write ``impedance_<task>.json`` (config, table, orderings, timing) and PNG plots into out_dir."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    exp: ExperimentConfig = result["config"]
    summary = summarise(result)
    fields = {"task_config": result["task"], "dt": result["dt"], "table": summary["rows"],
              "orderings": summary["orderings"], "timing_s": result["timing"]}
    paths = {"json": _write_result(out_dir, exp, RESULT_FORMAT, RESULT_VERSION, fields)}
    if plots:
        paths.update(plot_experiment(result, out_dir))
    return paths


def _write_result(out_dir: Path, config, result_format: str, version: int, fields: dict[str, Any]) -> Path:
    """Write ``impedance_<config.task>.json`` into out_dir atomically (`train.io.data.write_json`): the format,
    version, provenance of config.seed and the config as "experiment", then `fields` in their order."""
    doc = {"format": result_format, "version": version, "provenance": provenance(config.seed),
           "experiment": config, **fields}
    return write_json(out_dir / f"impedance_{config.task}.json", doc)


def load_experiment_json(path: str | Path) -> dict[str, Any]:
    """Read a file written by `save_experiment`; refuses anything else with a clear error."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: not a readable JSON file ({err})") from err
    if not isinstance(doc, dict) or doc.get("format") != RESULT_FORMAT:
        raise ValueError(f"{path}: not an fmplan impedance result (format {doc.get('format') if isinstance(doc, dict) else None!r})")
    if not isinstance(doc.get("version"), int) or doc["version"] > RESULT_VERSION:
        raise ValueError(f"{path}: unsupported version {doc.get('version')!r} (this fmplan reads <= {RESULT_VERSION})")
    return doc


STAGE_COLOURS = {
    "high": "black", "low": "tab:pink", "model": "tab:green", "adaptive": "tab:blue", "efferent": "tab:cyan",
    "s2-high": "black", "s2-low": "tab:pink", "s2-reused": "tab:green", "s2-adapted": "tab:blue",
}


def plot_experiment(result: dict[str, Any], out_dir: str | Path) -> dict[str, Path]:
    """PNG plots of trial 0: position tracking, predicted vs measured force, stiffness over time.

    Logged forces are shown zero-phase filtered (`sims.filters.filtfilt` of the raw measurement).
    Polishing gets a second set for surface 2 (``..._surface2_*.png``).
    """
    matplotlib.use("Agg")


    out_dir = Path(out_dir)
    exp: ExperimentConfig = result["config"]
    axes = result["report_axes"]
    stages = result["stages"]
    groups = {"": [n for n in stages if not n.startswith("s2-")]}
    if any(n.startswith("s2-") for n in stages):
        groups["_surface2"] = [n for n in stages if n.startswith("s2-")]
    paths = {}
    fs_log = 1.0 / (result["dt"] * exp.record_every)
    for suffix, names in groups.items():
        names = [n for n in names if stages[n]["log"] is not None]
        if not names:
            continue
        title = f"{exp.task}{' surface 2' if suffix else ''}"
        # tracking
        fig, axs = plt.subplots(len(axes), 1, figsize=(8, 2.4 * len(axes)), sharex=True, squeeze=False)
        ref = stages[names[0]]["log"]
        for i, a in enumerate(axes):
            ax = axs[i, 0]
            ax.plot(ref.t[0], ref.x_ref[0, :, a], color="red", lw=2, label="target")
            for n in names:
                lg = stages[n]["log"]
                ax.plot(lg.t[0], lg.x[0, :, a], color=STAGE_COLOURS.get(n), lw=1, label=n)
            ax.set_ylabel(f"{AXES[a]} (m)")
        axs[0, 0].legend(fontsize=7, ncol=3)
        axs[-1, 0].set_xlabel("time (s)")
        fig.suptitle(f"{title}: position tracking (trial 0)")
        paths[f"tracking{suffix}"] = atomic_save_figure(fig, out_dir / f"impedance_{exp.task}{suffix}_tracking.png", dpi=90)
        plt.close(fig)
        # force prediction
        model_names = [n for n in names if n not in ("high", "low", "s2-high", "s2-low")]
        if model_names:
            fig, axs = plt.subplots(len(axes), len(model_names), figsize=(4.5 * len(model_names), 2.4 * len(axes)),
                                    sharex=True, squeeze=False)
            for j, n in enumerate(model_names):
                lg = stages[n]["log"]
                for i, a in enumerate(axes):
                    ax = axs[i, j]
                    ax.plot(lg.t[0], _zero_phase(lg.force_raw[0, :, a], fs_log), color="black", lw=1, label="measured (filtfilt)")
                    ax.plot(lg.t[0], lg.force_pred[0, :, a], color="tab:orange", lw=1, label="predicted")
                    if j == 0:
                        ax.set_ylabel(f"f{AXES[a]} (N)")
                axs[0, j].set_title(n, fontsize=9)
            axs[0, 0].legend(fontsize=7)
            fig.suptitle(f"{title}: predicted vs measured force (trial 0)")
            paths[f"force{suffix}"] = atomic_save_figure(fig, out_dir / f"impedance_{exp.task}{suffix}_force.png", dpi=90)
            plt.close(fig)
        # stiffness
        fig, axs = plt.subplots(len(axes), 1, figsize=(8, 2.2 * len(axes)), sharex=True, squeeze=False)
        for i, a in enumerate(axes):
            ax = axs[i, 0]
            for n in names:
                lg = stages[n]["log"]
                ax.plot(lg.t[0], lg.stiffness[0, :, a], color=STAGE_COLOURS.get(n), lw=1, label=n)
            ax.set_ylabel(f"K{AXES[a]} (N/m)")
        axs[0, 0].legend(fontsize=7, ncol=3)
        axs[-1, 0].set_xlabel("time (s)")
        fig.suptitle(f"{title}: stiffness (trial 0)")
        paths[f"stiffness{suffix}"] = atomic_save_figure(fig, out_dir / f"impedance_{exp.task}{suffix}_stiffness.png", dpi=90)
        plt.close(fig)
    return paths


def _zero_phase(x: np.ndarray, fs: float, cutoff: float = 20.0) -> np.ndarray:
    """Zero-phase 3rd-order Butterworth of a logged signal (falls back to the raw data if too short)."""
    cutoff = min(cutoff, 0.4 * fs)
    b, a = butter_lowpass(cutoff, fs, order=3)
    if x.shape[0] <= 3 * max(len(a), len(b)):
        return x
    return np.asarray(filtfilt(b, a, x))
