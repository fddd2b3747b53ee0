"""`fmplan demo`: the main job on embedded defaults, from data to a report folder.

Stages (each a call a user would make; every number in the report comes from them):
1. collect lesioned random pushes in the MJX push world and fit the E-MDN (`train.experiments.push.lesion_model`);
2. its uncertainty heat map over the table, with the lesion contrast (`train.viz.report`);
3. H1: Algorithm 1 with and without the uncertainty cost on start/goal pairs across the hole;
4. H3: Algorithm 1 against Algorithm 2 (path optimiser + waypoint MPPI);
5. one impedance task (the linear spring) through the four stages (`train.experiments.impedance`);
6. episode videos (`train.viz.render`): an H1 start with γ > 0 beside γ = 0, an Algorithm-2 episode with its
   path, an impedance trial — MuJoCo's renderer where OpenGL can be had, else top-down matplotlib.
The folder gets index.html and index.md (text, tables, figures, videos), results.json (every number
shown), the dataset, each experiment's own JSON and PNGs, the GIFs and each shown episode as
`<name>.episode.npz` (`fmplan view` replays it). Every σ map of the report shares one colour scale.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from train.experiments.impedance import STAGE_LABELS, ExperimentConfig, run_experiment, save_experiment, summarise
from train.experiments.push import PushSetup, h1, h3
from train.experiments.push_scenario import h1_world, lesion_model, lesion_region
from train.io.checkpoint import save_model
from train.io.data import check_output_dir, prepare_output_dir, save_dataset
from train.io.provenance import provenance
from train.logs import progress, stage
from train.viz.plots import plot_dataset
from train.viz.render import impedance_episode, push_episode, render_video, save_episode
from train.viz.report import lesion_contrast, plot_uncertainty_map, uncertainty_map
from train.viz.report_doc import ReportDoc, Section


@dataclass(frozen=True)
class DemoSizes:
    """How big the demo's runs are: the push setup and the impedance experiment.

    quick: small sizes (about 2 minutes on 2 cores); seed: of everything random in the demo.
    """

    quick: bool = False
    seed: int = 0

    def push_setup(self):
        # h3_latency_episodes=0: the report gives H3's batch planning time per push; timing single episodes
        # one at a time (`fmplan push h3`) would compile two more programs per arm
        setup = PushSetup.quick(seed=self.seed) if self.quick else PushSetup(
            episodes=32, max_pushes=40, n_data=2500, fit_epochs=300, seed=self.seed, progress=False)
        return setup.replace(h3_latency_episodes=0)

    def impedance(self):
        if self.quick:
            return ExperimentConfig.quick("spring", seed=self.seed)
        return ExperimentConfig(task="spring", trials=16, steps=3000, efferent=False, seed=self.seed)


def prepare_folder(out: str | Path, force: bool):
    """The report folder, checked and cleared (`train.io.data.prepare_output_dir`): an existing non-empty folder
    needs `force`, and then only the files its `.fmplan-manifest.json` lists (what an earlier fmplan run wrote)
    are removed; a folder holding anything else is refused, naming those files. Returns the folder's new
    `train.io.data.Manifest` (enter it while writing, so that every file written is listed)."""
    return prepare_output_dir(out, force)


class Demo:
    """The demo's stages over one report document and folder (state: the trained model, the setup)."""

    def __init__(self, folder: Path, sizes: DemoSizes):
        self.folder, self.sizes = folder, sizes
        self.doc = ReportDoc("fmplan demo: uncertainty-averse push planning and variable impedance")
        self.doc.results["quick"] = sizes.quick
        self.setup = sizes.push_setup()
        self.model = None
        self.sigma_range = None  # (vmin, vmax): the one σ colour scale of every figure and video
        self.pending_videos: list[dict] = []  # episodes to render, and the section that shows each

    # 1 -------------------------------------------------------------------------------------------
    def data_and_model(self):
        t0 = time.perf_counter()
        self.model = lesion_model(self.setup)
        seconds = time.perf_counter() - t0
        ds, lesion, world = self.model.dataset, lesion_region(self.setup), h1_world(self.setup)
        save_dataset(self.folder / "data.npz", ds, {"config": world.config.to_json(), "lesions": [lesion.to_json()],
                                                    "seed": self.setup.seed})
        save_model(self.folder / "model.ckpt", self.model.model, self.model.params,
                   {"data": "data.npz", "seed": self.setup.seed, "epochs": self.model.epochs})
        plot_dataset(ds, world.config, [lesion], self.folder / "data.png")
        travel = np.linalg.norm(np.asarray(ds.x_next[:, :2] - ds.x[:, :2]), axis=-1)
        r = self.doc.results["data"] = {
            "pushes": int(ds.x.shape[0]), "travel_mean_m": float(travel.mean()), "travel_min_m": float(travel.min()),
            "travel_max_m": float(travel.max()), "lesion": lesion.to_json(), "collect_and_fit_s": seconds,
            "fit_s": self.model.fit_s, "epochs": self.model.epochs, "members": self.model.model.members}
        sec = self.doc.add(Section(
            "1. Lesioned push data and the E-MDN",
            f"{r['pushes']} random pushes of a 0.2 kg box (1 N for 1 s) in the MJX push world, none starting in "
            f"the lesion (grey); an ensemble of {r['members']} mixture density networks fitted to them in "
            f"{r['fit_s']:.1f} s ({r['epochs']} epochs)."))
        sec.tables.append((["pushes", "travel mean m", "min m", "max m", "fit s", "epochs"],
                           [[r["pushes"], r["travel_mean_m"], r["travel_min_m"], r["travel_max_m"], r["fit_s"], r["epochs"]]]))
        sec.figures.append(("data.png", "start -> end of each push; the lesion is grey"))
        sec.text += (" The data are in data.npz and the fitted model in model.ckpt (`fmplan heatmap --model "
                     "model.ckpt --data data.npz`, `train.io.checkpoint.load_model`).")

    # 2 -------------------------------------------------------------------------------------------
    def heatmap(self):
        f = self.model.forward()
        # dims (x, y): the σ that the planners and every other map of the report show (one quantity, one scale)
        umap = uncertainty_map(f, grid=(30, 30) if self.sizes.quick else (50, 50))  # σ of the position, m
        lesion = lesion_region(self.setup)
        epi = lesion_contrast(umap, [lesion], "epistemic")
        tot = lesion_contrast(umap, [lesion], "total")
        self.sigma_range = (float(np.min(umap.epistemic)), float(np.max(umap.epistemic)))
        plot_uncertainty_map(umap, self.folder / "heatmap.png", kind="epistemic", data=self.model.dataset,
                             lesions=[lesion], config=h1_world(self.setup).config, vmin=self.sigma_range[0],
                             vmax=self.sigma_range[1], title="epistemic σ of the predicted position (x, y)")
        self.doc.results["heatmap"] = {"epistemic": epi, "total": tot}
        self.doc.results["sigma_scale"] = {"vmin": self.sigma_range[0], "vmax": self.sigma_range[1],
                                           "quantity": "epistemic σ of (x, y) in m, mean over 8 pushes x 4 headings"}
        sec = self.doc.add(Section(
            "2. Where the model does not know",
            "Mean epistemic σ (members' disagreement) and predictive σ* of the predicted position (x, y) over the "
            "table, averaged over a fixed set of pushes and headings. The ratio is the mean inside the lesion over "
            "the mean outside it. Every map of this report colours this epistemic σ on the same scale, "
            f"{self.sigma_range[0]:.3g} to {self.sigma_range[1]:.3g} m (viridis)."))
        sec.tables.append((["score", "inside lesion", "outside", "ratio"],
                           [["epistemic σ", epi["inside"], epi["outside"], epi["ratio"]],
                            ["predictive σ*", tot["inside"], tot["outside"], tot["ratio"]]]))
        sec.figures.append(("heatmap.png", "epistemic uncertainty of the E-MDN, data arrows, lesion and hole"))

    # 3 -------------------------------------------------------------------------------------------
    def h1(self):
        runs: dict = {}
        res = h1(self.setup, out=self.folder, model=self.model, sigma_range=self.sigma_range, runs_out=runs)
        a, b = res["arms"]["averse"], res["arms"]["no_uncertainty_cost"]
        keep = ("success_rate", "failure_rate", "timeout_rate", "steps_success_mean", "planning_time_per_step_s")
        self.doc.results["h1"] = {"gamma": res["gamma"], "averse": {k: a.get(k) for k in keep},
                                  "no_uncertainty_cost": {k: b.get(k) for k in keep}, "episodes": self.setup.episodes}
        sec = self.doc.add(Section(
            "3. H1: does the uncertainty cost keep the box out of the hole?",
            f"{self.setup.episodes} start/goal pairs on opposite sides of the lesion, whose straight line "
            f"crosses the hole at its centre; Algorithm 1 with γ = {res['gamma']:g} and with γ = 0."))
        sec.tables.append((["planner", "success", "hole", "timeout", "pushes (successes)"],
                           [[f"γ = {res['gamma']:g}", _pct(a["success_rate"]), _pct(a["failure_rate"]), _pct(a["timeout_rate"]),
                             a["steps_success_mean"]],
                            ["γ = 0", _pct(b["success_rate"]), _pct(b["failure_rate"]), _pct(b["timeout_rate"]),
                             b["steps_success_mean"]]]))
        e = res["shown_episode"]
        sec.figures += [(name, f"H1 trajectories over the uncertainty map; episode {e} bold")
                        for name in res.get("figures", [])]
        self._push_video(sec, "h1_episode", runs, e, [("averse", f"γ = {res['gamma']:g}"), ("no_uncertainty_cost", "γ = 0")],
                         "H1, episode {e}: one start and goal with γ = {g} (left) and γ = 0 (right)", res["gamma"])

    # 4 -------------------------------------------------------------------------------------------
    def h3(self):
        runs: dict = {}
        res = h3(self.setup, out=self.folder, model=self.model, sigma_range=self.sigma_range, runs_out=runs)
        rows, keep = [], ("success_rate", "failure_rate", "steps_success_mean", "planning_time_per_step_s")
        self.doc.results["h3"] = {}
        for name, s in res["arms"].items():
            self.doc.results["h3"][name] = {k: s.get(k) for k in keep}
            rows.append([s["label"], _pct(s["success_rate"]), _pct(s["failure_rate"]), s["steps_success_mean"],
                         s["planning_time_per_step_s"]])
        sec = self.doc.add(Section(
            "4. H3: Algorithm 1 against Algorithm 2",
            "Algorithm 2 first optimises a low-uncertainty path (path integral over waypoints), then MPPI with "
            "γ = 0 follows it. Planning time per push is the compiled batch's planning time per decision."))
        sec.tables.append((["planner", "success", "hole", "pushes (successes)", "planning s / push"], rows))
        e = res["shown_episode"]
        sec.figures += [(name, f"H3 trajectories; episode {e} bold, with Algorithm 2's path") for name in res.get("figures", [])]
        self._push_video(sec, "h3_algorithm_2", runs, e, [("algorithm_2", "Algorithm 2")],
                         "H3, episode {e}: Algorithm 2 follows its low-uncertainty path (white)")

    # 5 -------------------------------------------------------------------------------------------
    def impedance(self):
        exp = self.sizes.impedance()
        result = run_experiment(exp, progress=None)
        paths = save_experiment(result, self.folder)
        summary = summarise(result)
        table_rows, res_rows = [], {}
        for row in summary["rows"]:
            res_rows[row["stage"]] = {k: row[k] for k in ("label", "axes", "rms_error_mean", "rms_error_std",
                                                         "mean_stiffness", "rms_force_error")}
            table_rows.append([row["label"], *(f"{1e3 * v:.2f} ± {1e3 * sd:.2f}" for v, sd in
                                               zip(row["rms_error_mean"], row["rms_error_std"])),
                               float(np.mean(row["mean_stiffness"])),
                               "" if row["rms_force_error"] is None else float(np.mean(row["rms_force_error"]))])
        axes = summary["rows"][0]["axes"] if summary["rows"] else []
        self.doc.results["impedance"] = {"task": exp.task, "trials": exp.trials, "steps": exp.steps, "stages": res_rows,
                                         "orderings": _plain(summary["orderings"]), "axes": axes}
        sec = self.doc.add(Section(
            "5. Variable impedance on a spring: the four stages",
            f"Cartesian end-effector pulling a spring and drawing a circle, {exp.trials} trials x {exp.steps} steps "
            "of 2 ms per stage, all trials of a stage in one vmapped MJX call. RMS tracking error in mm (mean ± std "
            "over trials) and mean stiffness in N/m."))
        header = ["stage", *[f"RMS {a} mm" for a in axes], "mean K N/m", "force prediction RMS N"]
        sec.tables.append((header, table_rows))
        sec.figures += [(Path(p).name, f"impedance: {k}") for k, p in paths.items() if str(p).endswith(".png")]
        ep = impedance_episode(result, "adaptive", trial=0, label=STAGE_LABELS["adaptive"])
        ep.meta["label"] = "stage 4, trial 0"
        self.pending_videos.append({"section": sec, "name": f"impedance_{exp.task}", "episodes": {"adaptive": ep},
                                    "caption": f"{exp.task}, stage 4 (model, adaptive stiffness), trial 0: the effector "
                                               "on the spring, its trail (blue) and the reference (red)", "index": 0})

    # 6 -------------------------------------------------------------------------------------------
    def _push_video(self, sec, name, runs, e, arms, caption, gamma=None):
        """Queue push episode e of each (arm, label) of `runs` (an experiment's runs_out) as one video."""
        eps = {arm: push_episode(runs[arm], e, runs["world"], goal=runs["goals"][e], label=label,
                                 sigma_grid=runs["sigma_grid"], lesion=lesion_region(self.setup), goal_tol=self.setup.pos_tol)
               for arm, label in arms}
        self.pending_videos.append({"section": sec, "name": name, "episodes": eps, "index": int(e),
                                    "caption": caption.format(e=int(e), g=f"{gamma:g}" if gamma is not None else "")})

    def videos(self):
        """Render the queued episodes (one GIF each, panels side by side), save each episode for `fmplan view`,
        and show the GIFs in their sections."""
        out = self.doc.results["videos"] = {}
        vmin, vmax = self.sigma_range or (None, None)
        size = (320, 320) if self.sizes.quick else (400, 400)
        push_frames = 1 if self.sizes.quick else 3  # frames drawn per push (quick: the test suite's size)
        for v in self.pending_videos:
            eps = v["episodes"]
            files = []
            for arm, ep in eps.items():
                files.append(f"{v['name']}_{arm}.episode.npz" if len(eps) > 1 else f"{v['name']}.episode.npz")
                save_episode(self.folder / files[-1], ep)
            push = next(iter(eps.values())).world == "push"
            path, renderer, frames = render_video(self.folder / f"{v['name']}.gif", list(eps.values()), size=size,
                                                  frames_per_step=push_frames if push else 1, hold=8, vmin=vmin, vmax=vmax)
            outcomes = {arm: ep.meta.get("outcome") for arm, ep in eps.items()}
            out[v["name"]] = {"file": path.name, "renderer": renderer, "frames": frames, "episode": v["index"],
                              "outcomes": outcomes, "episode_files": files}
            told = ", ".join(f"{ep.label} {_OUTCOME_WORDS[ep.meta['outcome']]}" for ep in eps.values()
                             if ep.meta.get("outcome") in _OUTCOME_WORDS)
            how = "MuJoCo's renderer" if renderer.startswith("mujoco") else "top-down matplotlib (no OpenGL here)"
            parts = [v["caption"], told, f"drawn by {how}", "replay: " + ", ".join(f"fmplan view {f}" for f in files)]
            v["section"].figures.append((path.name, "; ".join(p for p in parts if p)))


_OUTCOME_WORDS = {"success": "reached the goal", "failed": "fell into the hole", "timeout": "ran out of pushes"}


def _pct(rate: float) -> str:
    """A rate (fraction) as a percentage for the report's tables."""
    return f"{100 * float(rate):.1f} %"


def _plain(v):
    """numpy scalars/arrays (nested in dicts) to plain floats/lists for results.json."""
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if hasattr(v, "tolist"):
        return np.asarray(v).tolist()
    return v


def run_demo(out: str | Path = "fmplan-report", quick: bool = False, force: bool = False, seed: int = 0,
             write_config: Callable[[Path, DemoSizes], Any] | None = None) -> Path:
    """Run every stage and write the report into the folder `out` (see `prepare_folder` for `force`; every file
    written is listed in its manifest as it is written); returns the path of index.html. write_config(path,
    sizes): writes the run's configuration there (`fmplan demo` passes its config.toml writer), last, inside the
    manifest.

    Replacing an earlier report (`force`), the new one is built in a hidden folder beside `out` and swapped in
    only when it is complete (`_swap_in`): a run stopped or failed half-way leaves the old report as it was."""
    out = check_output_dir(out, force, fresh=True)
    if not (out.is_dir() and any(out.iterdir())):
        with prepare_folder(out, force) as manifest:
            return _run(manifest.folder, quick, seed, write_config)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.fmplan-new-", dir=out.parent))
    try:
        with prepare_folder(staging, False) as manifest:
            _run(manifest.folder, quick, seed, write_config)
        return _swap_in(staging, out, force) / "index.html"
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _swap_in(staging: Path, out: Path, force: bool) -> Path:
    """Remove what fmplan wrote in `out` (`prepare_folder`: listed files only), then move the complete report in
    `staging` into it file by file (same file system: renames)."""
    prepare_folder(out, force)
    for f in sorted(p for p in staging.rglob("*") if p.is_file()):
        dest = out / f.relative_to(staging)
        dest.parent.mkdir(parents=True, exist_ok=True)
        os.replace(f, dest)
    return out


def _run(folder: Path, quick: bool, seed: int, write_config: Callable[[Path, DemoSizes], Any] | None = None) -> Path:
    sizes = DemoSizes(quick=quick, seed=seed)
    demo = Demo(folder, sizes)
    demo.doc.results["provenance"] = provenance(seed)
    stages = [("data + E-MDN", demo.data_and_model), ("uncertainty map", demo.heatmap), ("H1 episodes", demo.h1),
              ("H3 episodes", demo.h3), ("impedance, 4 stages", demo.impedance), ("episode videos", demo.videos)]
    t0 = time.perf_counter()
    timings = {}
    with progress(stages, desc="fmplan demo", unit="stage") as bar:
        for name, fn in bar:
            bar.set_postfix_str(name)
            t = time.perf_counter()
            with stage(f"demo: {name}", "train.experiments.demo"):
                fn()
            timings[name] = time.perf_counter() - t
    if write_config is not None:
        write_config(folder / "config.toml", sizes)
    demo.doc.results["stage_s"] = timings
    demo.doc.results["wall_s"] = time.perf_counter() - t0
    sec = demo.doc.add(Section("Run", f"Wall time {demo.doc.results['wall_s']:.0f} s"
                                      f"{' (--quick sizes)' if quick else ''}."))
    sec.tables.append((["stage", "seconds"], [[k, v] for k, v in timings.items()]))
    return demo.doc.write(folder)
