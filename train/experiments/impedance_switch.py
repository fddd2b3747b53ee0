"""Switching contexts without forgetting (issue 29; thesis Sec. 6.3's open limitation).

A run is a sequence of laps, each one trial of the impedance task in one context, the controller's force model
carried from lap to lap (the robot moves from one board, or spring, to the other and back):
- "polishing-switch": the board-polishing sine wave on surface 1 (μ 0.2) and surface 2 (μ 0.5);
- "spring-switch": the spring pull and circle with the spring's stiffness switching between two values.
The default lap order is 1, 1, 2, 2, 1, 2 (contexts 0, 0, 1, 1, 0, 1): each context's first visit is two laps,
learning and then learned. Every lap runs the adaptive stage (eq. 4.2, GMR feed-forward, the model learned
online) over the whole reference, from an empty model at the first lap.

Arms, at equal model capacity (`capacity` component slots in all):
- "single": one IGMM of `capacity` components (today's controller);
- "oracle": a bank of `members` IGMMs of capacity / members each, the true context naming the member that learns
  and predicts (`dynamics.igmm_bank`'s context): the upper bound of a context given to the model;
- "bank": the same bank choosing by itself: responsibilities from the filtered force-prediction NLLs, the
  responsible member learns, a member spawned when none has explained the data for a while.

The measured questions (`summarise`): on the first lap after each switch back to a context seen before, the
tracking RMS against the RMS of the last lap of that context's previous visit (the same reference, so the same
phase), over the whole lap and over its first third (right after the switch); the stiffness likewise; the
force-prediction error. Trials are vmapped (`sims.impedance.batch_trials`), one compiled call per lap.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import matplotlib
import matplotlib.pyplot as plt
import numpy as np

from dynamics import igmm_bank
from dynamics.checks import check_choice, check_int, check_real
from sims import features
from sims import impedance as imp
from sims.ee import EEConfig
from sims.tasks import make_task
from sims.tasks.springs import SpringConfig, SpringTask
from train.experiments.impedance import (
    AXES,
    ExperimentConfig,
    _Runner,
    _segment_rms,
    _third,
    _to_numpy,
    _write_result,
    controller_config,
)
from train.io.data import atomic_save_figure

SWITCH_TASKS = ("polishing-switch", "spring-switch")
SHARED = ("trials", "steps", "ee", "seed", "capacity", "record_every", "chunk", "k_free", "k_max", "slope", "centre",
          "sensor_noise", "ft_sensor", "start_noise")
"""The fields a switch run shares with `ExperimentConfig` (the CLI takes them from its flags)."""
MODELS = ("single", "oracle", "bank")
RESULT_FORMAT = "fmplan.impedance_switch"
RESULT_VERSION = 1

_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SwitchConfig:
    """One switching run.

    task: "polishing-switch" | "spring-switch".  models: the arms (`MODELS`).
    laps: the context of each lap (0: surface 1 / the first spring, 1: surface 2 / the second).
    trials, steps: trials per lap and control steps per lap (2 ms each).  ee: "cartesian" | "arm7".
    seed: PRNG seed of the sensor noise and start offsets (the same trials in every lap and arm).
    capacity: IGMM component slots of every arm in all.  members: the bank's (and oracle's) B.
    spring_stiffness: the two springs' k, N/m.  spring_preload: their pulls at the start, N (`sims.tasks.springs.
      SpringConfig.preload`): (0, −45) with k (150, 450) makes both pull 22.5 N at the circle's height, so that the
      force level does not give the context away, only how the force changes with position.
    temperature: the bank's soft-max temperature, nats of the 3-D force prediction (`dynamics.igmm_bank`).
    window: the bank's NLL filter time constant, control steps.
    spawn_nll: the filtered NLL (nats) above which no member explains the force.
    spawn_after: control steps in a row unexplained before the bank spawns a member.
    record_every, chunk, k_free, k_max, slope, centre, sensor_noise, ft_sensor, start_noise: as
      `train.experiments.impedance.ExperimentConfig`.
    """

    task: str = "polishing-switch"
    models: tuple[str, ...] = MODELS
    laps: tuple[int, ...] = (0, 0, 1, 1, 0, 1)
    trials: int = 16
    steps: int = 3000
    ee: str = "cartesian"
    seed: int = 0
    capacity: int = 8
    members: int = 2
    spring_stiffness: tuple[float, float] = (150.0, 450.0)
    spring_preload: tuple[float, float] = (0.0, 0.0)
    temperature: float = 1.0
    window: float = 100.0
    spawn_nll: float = 10.0
    spawn_after: int = 100
    record_every: int = 5
    chunk: int | None = None
    k_free: float = 100.0
    k_max: float = 1000.0
    slope: float = 1.5
    centre: float = 2.0
    sensor_noise: float = 0.5
    ft_sensor: bool = True
    start_noise: float = 0.005

    def __post_init__(self):
        check_choice("task", self.task, SWITCH_TASKS)
        object.__setattr__(self, "models", tuple(self.models))
        bad = [m for m in self.models if m not in MODELS]
        if not self.models or bad or len(set(self.models)) != len(self.models):
            raise ValueError(f"models must be distinct names of {MODELS}, got {self.models}")
        object.__setattr__(self, "laps", tuple(check_int("laps", c, 0, 1) for c in self.laps))
        if len(self.laps) < 2:
            raise ValueError(f"laps must be at least two contexts, each 0 or 1, got {self.laps}")
        for name in ("members", "capacity"):
            object.__setattr__(self, name, check_int(name, getattr(self, name), 1))
        if self.capacity % self.members:
            raise ValueError(f"capacity ({self.capacity}) must be a multiple of members ({self.members}): equal capacity")
        if len(self.spring_stiffness) != 2:
            raise ValueError(f"spring_stiffness must be two values > 0 N/m, got {self.spring_stiffness}")
        object.__setattr__(self, "spring_stiffness",
                           tuple(check_real("spring_stiffness", k, 0.0, low_open=True) for k in self.spring_stiffness))
        if len(self.spring_preload) != 2:
            raise ValueError(f"spring_preload must be two values (N), got {self.spring_preload}")
        object.__setattr__(self, "spring_preload", tuple(check_real("spring_preload", p) for p in self.spring_preload))
        if self.task == "spring-switch":  # a preload that leaves a spring no rest length is refused here

            for k, p in zip(self.spring_stiffness, self.spring_preload):
                SpringConfig(kind="linear", stiffness=k, preload=p)
        self.base()  # ExperimentConfig's checks of the shared fields
        self.bank_config()  # BankConfig's checks of the bank's

    @classmethod
    def quick(cls, task: str = "spring-switch", **changes) -> "SwitchConfig":
        """Tiny sizes for a smoke run (2 trials × 600 steps a lap)."""
        base = dict(task=task, trials=2, steps=600, record_every=3, window=30.0, spawn_after=30)
        return cls(**{**base, **changes})

    def base(self) -> ExperimentConfig:
        """The impedance experiment whose controller, trials and runner every lap shares."""
        return ExperimentConfig(
            task="polishing" if self.task == "polishing-switch" else "spring", trials=self.trials, steps=self.steps,
            ee=self.ee, seed=self.seed, start_noise=self.start_noise, record_every=self.record_every, chunk=self.chunk,
            efferent=False, k_free=self.k_free, k_max=self.k_max, slope=self.slope, centre=self.centre,
            sensor_noise=self.sensor_noise, capacity=self.capacity, ft_sensor=self.ft_sensor)

    def bank_config(self):
        """The bank of the "oracle" and "bank" arms: members of capacity / members components each."""
        member = imp.default_igmm_config(efferent=False, capacity=self.capacity // self.members)
        return igmm_bank.BankConfig(member, features.IN_IDX, members=self.members, temperature=self.temperature,
                                    window=self.window, spawn_nll=self.spawn_nll, spawn_after=self.spawn_after)


def context_tasks(config: SwitchConfig) -> list:
    """The two contexts' MJX scenes: surfaces 1 and 2, or the springs of `spring_stiffness`."""
    if config.task == "polishing-switch":
        return [make_task("polishing", config.ee, surface=s, trajectory="sine") for s in (1, 2)]

    return [SpringTask(SpringConfig(kind="linear", stiffness=k, preload=p, ee=EEConfig(kind=config.ee)))
            for k, p in zip(config.spring_stiffness, config.spring_preload)]


def arm_config(config: SwitchConfig, task, arm: str, context: int):
    """The adaptive stage's `ImpedanceConfig` of one arm in one context."""
    cfg = controller_config(config.base(), task, "model")
    if arm == "single":
        return cfg
    return dataclasses.replace(cfg, bank=config.bank_config(), context=context if arm == "oracle" else None)


def lap_name(arm: str, lap: int, context: int) -> str:
    return f"{arm}-lap{lap + 1}-c{context + 1}"


def run_switch(config: SwitchConfig, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Every arm through the laps: {"config", "laps": {arm: [{"context", "metrics", "log"} per lap]}, "timing",
    "report_axes", "dt"} (numpy). One compiled call per (arm, lap); the model state carries from lap to lap."""
    tasks = context_tasks(config)
    labels = {lap_name(a, i, c): f"{a}, lap {i + 1}, context {c + 1}" for a in config.models
              for i, c in enumerate(config.laps)}
    runner = _Runner(config.base(), progress, total=len(config.models) * len(config.laps), labels=labels)
    laps: dict[str, list] = {}
    t0 = time.perf_counter()
    try:
        for arm in config.models:
            model_state, laps[arm] = None, []
            for i, c in enumerate(config.laps):
                cfg = arm_config(config, tasks[c], arm, c)
                metrics, log, cs = runner.run(lap_name(arm, i, c), tasks[c], cfg, cfg.params(), model_state)
                model_state = cs.model
                laps[arm].append({"context": c, "metrics": _to_numpy(metrics), "log": _to_numpy(log)})
    finally:
        runner.bar.close()
    _log.info("impedance switch %s: %d arms x %d laps in %.1f s", config.task, len(config.models), len(config.laps),
              time.perf_counter() - t0)
    return {"config": config, "laps": laps, "timing": runner.timing, "report_axes": tuple(tasks[0].report_axes),
            "dt": tasks[0].plant.dt}


def _lap_row(lap: dict, axes) -> dict:
    m = lap["metrics"]
    rms = m.rms_error[:, axes].mean(1)  # (trials,) mean over the reported axes
    last = _segment_rms(lap["log"], axes, "last")
    first = _segment_rms(lap["log"], axes, "first")
    k = m.mean_stiffness[:, axes].mean(1)
    return {"context": lap["context"] + 1, "rms_mm": 1e3 * float(rms.mean()), "rms_mm_std": 1e3 * float(rms.std()),
            "rms_first_third_mm": None if first is None else 1e3 * float(first.mean()),
            "rms_last_third_mm": None if last is None else 1e3 * float(last.mean()),
            "stiffness": float(k.mean()), "stiffness_std": float(k.std()),
            "force_error": float(m.rms_force_error[:, axes].mean()), "components": float(np.mean(m.n_components))}


def summarise(result: dict[str, Any]) -> dict[str, Any]:
    """Per arm and lap: tracking RMS (mm, mean ± std over trials, and of the lap's first and last third), mean
    stiffness (N/m), force-prediction error (N), components. Per return to a context seen before ("returns"): the
    returning lap's RMS over that of the last lap of the context's previous visit ("rms_ratio"), the same for the
    laps' first thirds ("first_third_rms_ratio") and their mean stiffness over the first third."""
    axes = list(result["report_axes"])
    out: dict[str, Any] = {"rows": [], "returns": []}
    for arm, laps in result["laps"].items():
        rows = [_lap_row(lap, axes) for lap in laps]
        for i, r in enumerate(rows):
            out["rows"].append({"arm": arm, "lap": i + 1, **r})
        last_visit: dict[int, int] = {}  # context -> its latest lap
        for i, lap in enumerate(laps):
            c = lap["context"]
            if c in last_visit and laps[i - 1]["context"] != c:  # the first lap of a return
                prev, now = rows[last_visit[c]], rows[i]
                out["returns"].append({
                    "arm": arm, "lap": i + 1, "context": c + 1, "previous_lap": last_visit[c] + 1,
                    "rms_ratio": now["rms_mm"] / prev["rms_mm"],
                    "first_third_rms_ratio": now["rms_first_third_mm"] / prev["rms_first_third_mm"],
                    "stiffness_first_third": _segment_k(lap["log"], axes, "first"),
                    "stiffness_previous_first_third": _segment_k(laps[last_visit[c]]["log"], axes, "first")})
            last_visit[c] = i
    return out


def _segment_k(log, axes, part: str) -> float | None:
    """Mean stiffness over the first or last third of the logged steps, all trials and reported axes, N/m."""
    if log is None:
        return None
    k = log.stiffness[..., axes]
    return float(k[:, _third(k.shape[1], part)].mean())


def format_table(summary: dict[str, Any]) -> str:
    """Plain-text tables: per arm and lap, then the returns."""
    head = (f"{'arm':<7}{'lap':>4}{'ctx':>4}{'rms (mm)':>16}{'first 1/3':>11}{'last 1/3':>10}{'K (N/m)':>10}"
            f"{'f-err (N)':>11}{'comps':>7}")
    lines = [head]
    for r in summary["rows"]:
        lines.append(f"{r['arm']:<7}{r['lap']:>4}{r['context']:>4}{r['rms_mm']:>9.2f} ± {r['rms_mm_std']:<4.2f}"
                     f"{r['rms_first_third_mm']:>11.2f}{r['rms_last_third_mm']:>10.2f}{r['stiffness']:>10.1f}"
                     f"{r['force_error']:>11.3f}{r['components']:>7.1f}")
    lines.append("")
    lines.append(f"{'arm':<7}{'return':>12}{'rms / prev':>12}{'first 1/3 / prev':>18}{'K first 1/3':>13}"
                 f"{'K prev':>9}")
    for r in summary["returns"]:
        lines.append(f"{r['arm']:<7}{'lap ' + str(r['lap']) + ' (c' + str(r['context']) + ')':>12}"
                     f"{r['rms_ratio']:>12.3f}{r['first_third_rms_ratio']:>18.3f}{r['stiffness_first_third']:>13.1f}"
                     f"{r['stiffness_previous_first_third']:>9.1f}")
    return "\n".join(lines)


def save_switch(result: dict[str, Any], out_dir: str | Path, plots: bool = True) -> dict[str, Path]:
    """Write ``impedance_<task>.json`` (config, tables, timing, provenance) and the plot into out_dir."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    config: SwitchConfig = result["config"]
    summary = summarise(result)
    fields = {"rows": summary["rows"], "returns": summary["returns"], "timing_s": result["timing"]}
    paths = {"json": _write_result(out_dir, config, RESULT_FORMAT, RESULT_VERSION, fields)}
    if plots:
        paths["plot"] = plot_switch(result, out_dir / f"impedance_{config.task}.png")
    return paths


def plot_switch(result: dict[str, Any], path: str | Path) -> Path:
    """Tracking error and stiffness across the laps per arm (mean over trials), and the bank's responsibilities
    (trial 0), the laps laid end to end with the switches marked."""
    matplotlib.use("Agg")


    axes = list(result["report_axes"])
    config: SwitchConfig = result["config"]
    banked = [a for a in ("bank", "oracle") if a in result["laps"]]
    fig, ax = plt.subplots(2 + len(banked), 1, figsize=(10, 2.4 * (2 + len(banked))), sharex=True)
    for arm, laps in result["laps"].items():
        t0, ts, es, ks = 0.0, [], [], []
        for lap in laps:
            log = lap["log"]
            t = log.t[0] + t0
            ts.append(t)
            es.append(1e3 * np.sqrt(np.mean(((log.x_ref - log.x)[..., axes]) ** 2, axis=(0, 2))))
            ks.append(log.stiffness[..., axes].mean(axis=(0, 2)))
            t0 = float(t[-1]) + float(log.t[0, 1] - log.t[0, 0])
        ax[0].plot(np.concatenate(ts), np.concatenate(es), lw=0.8, label=arm)
        ax[1].plot(np.concatenate(ts), np.concatenate(ks), lw=0.8, label=arm)
    for row, arm in enumerate(banked, start=2):
        laps, t0 = result["laps"][arm], 0.0
        for lap in laps:
            log = lap["log"]
            t = log.t[0] + t0
            for b in range(log.responsibilities.shape[-1]):
                ax[row].plot(t, log.responsibilities[0, :, b], lw=0.8, color=f"C{b}",
                             label=f"member {b + 1}" if lap is laps[0] else None)
            t0 = float(t[-1]) + float(log.t[0, 1] - log.t[0, 0])
        ax[row].set_ylabel(f"{arm}\nresponsibility")
        ax[row].legend(loc="upper right", fontsize=7)
    t0 = 0.0
    for lap, c in zip(result["laps"][config.models[0]], config.laps):
        for a in ax:
            a.axvline(t0, color="k", lw=0.5, ls=":")
        ax[0].text(t0, ax[0].get_ylim()[1], f" c{c + 1}", va="top", fontsize=7)
        t0 += float(lap["log"].t[0, -1] + lap["log"].t[0, 1] - lap["log"].t[0, 0])
    ax[0].set_ylabel("RMS error (mm)\nover trials, " + "".join(AXES[a] for a in axes))
    ax[1].set_ylabel("stiffness (N/m)")
    ax[-1].set_xlabel("time across laps (s)")
    ax[0].legend(loc="upper right", fontsize=7)
    ax[0].set_title(f"{config.task}: laps {' → '.join(str(c + 1) for c in config.laps)}, {config.trials} trials")
    fig.tight_layout()
    out = atomic_save_figure(fig, path, dpi=110)
    plt.close(fig)
    return out
