"""Push-planning experiments of the thesis's Chapter 3 (hypotheses H1–H3), as batched closed-loop episodes.

- **H1** — penalising the model's uncertainty avoids high-risk regions. A hole (the box must not enter it)
  lies inside the lesion (a disc of the table with no training data); start/goal pairs sit on a circle
  round the lesion, opposite each other, so every straight line crosses the hole. Algorithm 1 with γ > 0
  and with γ = 0 runs on the same pairs: success rate (goal reached within `pos_tol`) and hole rate.
- **H2** — a model learned from data of *reality* plans better than a mis-specified physics model.
  Reality is a push world whose table friction differs from the physics model's configuration; the
  physics model, a GP and an E-MDN (both trained on pushes of reality) plan with the same MPPI (γ = 0:
  there is no lesion; H2 is about the accuracy of the prediction); pushes to goal, success rate and each
  model's one-push position error on held-out pushes of reality.
- **H3** — Algorithm 2 (a low-uncertainty path first, then MPPI with γ = 0 following its waypoints)
  against Algorithm 1 (γ > 0) on the H1 problem: planning time per push, MPPI iterations per push (both
  with the early stop on), pushes to goal, success and hole rates. With `reality="contact"` (`h3_contact`):
  the same two algorithms in the contact world, each with H2's E-MDN and GP, on H2's pairs, with the thesis
  preset's patience: iterations to converge per push (mean, histogram) and time per push.

Each experiment returns a JSON-able dict and, given a folder, writes `<name>.json` and PNGs
(`train.experiments.push_plots`). All episodes of one setting run in one compiled call
(`mppi.runner.run_episodes`). The scenario — sizes, worlds, pairs, models, planners — is
`train.experiments.push_scenario`; the task and the planner presets ("tuned", "thesis") are
`train.experiments.tasks`.
"""

from __future__ import annotations

import logging
from contextlib import nullcontext
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mppi.mppi import MPPIConfig
from mppi.runner import summarize
from sims.push import PushWorld, collect
from train.experiments.push_plots import contrast_episode, heat_grid, plot_episodes
from train.experiments.push_scenario import (
    LesionModel,
    PushSetup,
    RealityModels,
    crossing_pairs,
    fit_friction,
    h1_world,
    lesion_model,
    lesion_region,
    make_planner,
    path_sigma_fn,
    random_pairs,
    reality_models,
    run_batch,
)
from train.experiments.tasks import thesis_preset
from train.io.data import write_json
from train.io.provenance import provenance
from train.logs import progress, stage
from train.stats import bootstrap_mean_interval, with_intervals

_log = logging.getLogger(__name__)
RESULT_FORMAT = "fmplan.push-experiment"
RESULT_VERSION = 2
EXPERIMENTS = ("h1", "h2", "h3")


@dataclass(frozen=True)
class PlannedSetup(PushSetup):
    """A `PushSetup` that also pins the planner: `planner_settings`, a full `mppi.MPPIConfig` (None: the
    preset's), under the experiments' own overrides (H2's sigma_at, H3's early stop). `fmplan push` runs it,
    so that every planner field can be set from a flag or a config file."""

    planner_settings: MPPIConfig | None = None

    def planner(self, **overrides):
        if self.planner_settings is None:
            return super().planner(**overrides)
        return replace(self.planner_settings, **overrides)


def _stats(label: str, res) -> dict:
    """One arm of an experiment: its label, the summary with intervals and the per-episode outcomes of an
    `EpisodeResult`. Every experiment's result holds its arms under "arms", {name: this}."""
    detail = {"success": np.asarray(res.success).tolist(), "failed": np.asarray(res.failed).tolist(),
              "steps": np.asarray(res.steps).tolist()}
    return {"label": label} | with_intervals(summarize(res)) | {"episodes_detail": detail}


def _header(name: str, setup: PushSetup, planner_cfg, task) -> dict:
    cost = {k: getattr(task, k) for k in ("gamma", "q", "r", "uncertainty", "uncertainty_dims", "reach_tol")}
    return {"format": RESULT_FORMAT, "version": RESULT_VERSION, "experiment": name, "setup": asdict(setup),
            "planner": asdict(planner_cfg), "task": cost, "provenance": provenance(setup.seed)}


def _arms(name: str, arms, setup: PushSetup):
    """(arm name, arm) pairs of an experiment under a progress bar over its arms (off with -q or no terminal)."""
    items = list(arms.items() if isinstance(arms, dict) else arms)
    return progress(items, desc=f"{name} arms ({setup.episodes} episodes each)", unit="arm")


def _arm(name: str, label: str, setup: PushSetup, episodes: int | None = None):
    """The start and end lines of one arm's batch of episodes."""
    return stage(f"{name} arm {label!r}: {episodes or setup.episodes} episodes x {setup.max_pushes} pushes", _log)


def write_result(folder: Path | None, name: str, result: dict, reality: str = "push") -> dict:
    """Write `<name>.json` (strict JSON) into folder (if given), with the planner fields the experiment set itself
    (`planner_overrides`); returns the result with them."""
    result = {**result, "planner_overrides": planner_overrides(name, reality)}
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
        write_json(folder / f"{name}.json", result)
    return result


# ------------------------------------------------------------------------------------------------- H1
def h1(setup: PushSetup = PushSetup(), out: str | Path | None = None, key=None, model: LesionModel | None = None,
       *, sigma_range: tuple[float, float] | None = None, runs_out: dict | None = None) -> dict:
    """H1: Algorithm 1 with γ > 0 vs γ = 0 on pairs whose straight line crosses the hole.

    `shown_episode` in the result: the episode h1.png highlights (`contrast_episode`: γ > 0 reached the goal
    where γ = 0 fell in, where there is one). sigma_range: (vmin, vmax) of the σ map's colours (a report's
    one scale). runs_out: a dict filled with what is not JSON — each arm's `EpisodeResult` ("averse",
    "no_uncertainty_cost"), "starts", "goals", "world", "sigma_grid" (`heat_grid`) — for videos."""
    key = jax.random.key(setup.seed) if key is None else key
    folder = Path(out) if out is not None else None
    model = lesion_model(setup, key) if model is None else model
    f = model.forward()
    world = h1_world(setup)
    cfg, task = setup.planner(), setup.task(world)
    planner = make_planner(f, task, cfg)
    starts, goals = crossing_pairs(setup, jax.random.fold_in(key, 2))
    k_ep = jax.random.fold_in(key, 3)
    costs = [(f"Algorithm 1, γ = {task.gamma:g}", None),
             ("Algorithm 1, γ = 0", task.without_uncertainty(task.default_params()))]
    runs = []
    for label, cost in _arms("H1", costs, setup):
        with _arm("H1", label, setup) as info:
            runs.append(run_batch(world, planner, setup, starts, goals, k_ep, cost=cost))
            info["success"] = f"{float(np.mean(np.asarray(runs[-1].success))):.0%}"
    averse, blind = runs
    shown = contrast_episode(averse, blind)
    result = _header("h1", setup, cfg, task)
    result.update(
        model={"kind": "emdn", "fit_s": model.fit_s, "epochs": model.epochs, "n_data": setup.n_data},
        gamma=task.gamma,
        arms={"averse": _stats(f"Algorithm 1, γ = {task.gamma:g}", averse),
              "no_uncertainty_cost": _stats("Algorithm 1, γ = 0", blind)},
    )
    arms = result["arms"]
    result["success_gain"] = arms["averse"]["success_rate"] - arms["no_uncertainty_cost"]["success_rate"]
    result["shown_episode"] = shown
    grid = heat_grid(f, world.config.table_size) if folder is not None or runs_out is not None else None
    if folder is not None:
        plot_episodes(folder / "h1.png", grid,
                      [(f"Algorithm 1, γ = {task.gamma:g}", averse), ("Algorithm 1, γ = 0", blind)],
                      world, lesion_region(setup), highlight=shown, sigma_range=sigma_range)
        result["figures"] = ["h1.png"]
    if runs_out is not None:
        runs_out.update(averse=averse, no_uncertainty_cost=blind, starts=starts, goals=goals, world=world, sigma_grid=grid)
    return write_result(folder, "h1", result)


# ------------------------------------------------------------------------------------------------- H3
# H3's early stop of a decision. The thesis's Algorithm 1 breaks its iteration loop "if ΔS no change for some
# iterations together" and gives no count, tolerance or cap; these are fmplan's. The simple-world H3 stops
# after 2 iterations within 1 % + 0.1 of the previous best cost (cap 10); the contact H3 takes the patience
# of the thesis preset (`train.experiments.tasks.thesis_preset`: 3, itself fmplan's reading of "some iterations").
H3_EARLY_STOP = dict(patience=2, tol=0.01, atol=0.1, iterations=10)


def h3_contact_early_stop() -> dict:
    """The contact H3's early stop: `H3_EARLY_STOP` with the thesis preset's patience and iteration cap."""
    thesis = thesis_preset().config
    return H3_EARLY_STOP | {"patience": thesis.patience, "iterations": thesis.iterations}


def _latency_runs(world, planner, setup: PushSetup, starts, goals, k_ep, unc, label: str) -> list:
    """The first `h3_latency_episodes` pairs run one episode at a time (planning timed by the replay): the
    thesis's measure of time per push of one box. -> their `EpisodeResult`s."""
    n = min(setup.h3_latency_episodes, len(starts))
    runs = []
    with _arm("H3", f"{label}, one episode at a time (latency)", setup, n) if n else nullcontext():
        for e in range(n):
            runs.append(run_batch(world, planner, setup, starts[e:e + 1], goals[e:e + 1],
                                  jax.random.fold_in(k_ep, 100 + e), uncertainty_fn=unc, measure_planning=True))
    return runs


def h3(setup: PushSetup = PushSetup(), out: str | Path | None = None, key=None, model: LesionModel | None = None,
       *, sigma_range: tuple[float, float] | None = None, runs_out: dict | None = None) -> dict:
    """H3: Algorithm 1 (γ > 0) vs Algorithm 2 + waypoint-following MPPI (γ = 0) on the H1 problem.

    Both planners stop a decision early once the best cost has changed by < 1 % + 0.1 for 2 iterations (cap 10),
    so iterations and time per push show how hard each decision is. Timing (wall clock, after compiling):
    planning is measured by replaying the recorded decisions without the world (`mppi.runner`), Algorithm
    2's path optimisation included. `batch_*` figures are amortised over a vmapped batch of all episodes
    (where a decision waits for the slowest episode's early stop); `latency_*` run `h3_latency_episodes`
    episodes one at a time, the thesis's measure (seconds per push of one box). `shown_episode`: the episode
    h3.png highlights (Algorithm 2 reached the goal where Algorithm 1 did not, where there is one);
    sigma_range and runs_out (arms "algorithm_1", "algorithm_2"): as in `h1`.
    """
    key = jax.random.key(setup.seed) if key is None else key
    if setup.reality == "contact":
        return h3_contact(setup, out, key)
    folder = Path(out) if out is not None else None
    model = lesion_model(setup, key) if model is None else model
    f = model.forward()
    world = h1_world(setup)
    cfg, task = setup.planner(**H3_EARLY_STOP), setup.task(world)
    planner = make_planner(f, task, cfg)
    starts, goals = crossing_pairs(setup, jax.random.fold_in(key, 2))
    k_ep = jax.random.fold_in(key, 4)
    with stage("H3: Algorithm 2's uncertainty map (101 x 101 positions)", _log):
        sigma_map, map_s = path_sigma_fn(f, world.config.table_size, smooth=setup.path_margin)
    arms = {"algorithm_1": (f"Algorithm 1, γ = {task.gamma:g}", None),
            "algorithm_2": ("Algorithm 2 + waypoint MPPI (γ = 0)", sigma_map)}
    result = _header("h3", setup, cfg, task)
    result["arms"] = {}
    runs = {}
    for name, (label, unc) in _arms("H3", arms, setup):
        with _arm("H3", label, setup) as info:
            res = run_batch(world, planner, setup, starts, goals, k_ep, uncertainty_fn=unc, measure_planning=True)
            info["success"] = f"{float(np.mean(np.asarray(res.success))):.0%}"
        runs[name] = res
        s = _stats(label, res)
        lat = [one.planning_time_s / setup.max_pushes
               for one in _latency_runs(world, planner, setup, starts, goals, k_ep, unc, label)]
        s["latency_per_step_s"] = float(np.mean(lat)) if lat else float("nan")
        s["latency_episodes"] = len(lat)
        result["arms"][name] = s
    result.update(
        uncertainty_map_s=map_s,
        timing_note=("planning_time_s: wall time of a compiled replay of all decisions on the recorded poses "
                     "(no world), after compilation; planning_time_per_step_s = planning_time_s / (episodes × "
                     "max_pushes) over the vmapped batch; latency_per_step_s: the same for single episodes run "
                     "one at a time (mean over latency_episodes), per decision slot (decisions after the end of "
                     "an episode are computed too). Algorithm 2's path optimisation is inside both; the σ map it "
                     "interpolates is built once per model (uncertainty_map_s) and not included."),
    )
    a1, a2 = result["arms"]["algorithm_1"], result["arms"]["algorithm_2"]
    a, b = a1["latency_per_step_s"], a2["latency_per_step_s"]
    result["latency_ratio_alg1_over_alg2"] = a / b if b > 0 else float("nan")
    a, b = a1["planning_time_per_step_s"], a2["planning_time_per_step_s"]
    result["batch_time_ratio_alg1_over_alg2"] = a / b if b > 0 else float("nan")
    shown = result["shown_episode"] = contrast_episode(runs["algorithm_2"], runs["algorithm_1"])
    grid = heat_grid(f, world.config.table_size) if folder is not None or runs_out is not None else None
    if folder is not None:
        plot_episodes(folder / "h3.png", grid,
                      [(f"Algorithm 1, γ = {task.gamma:g}", runs["algorithm_1"]),
                       ("Algorithm 2 + MPPI (γ = 0)", runs["algorithm_2"])], world, lesion_region(setup),
                      highlight=shown, sigma_range=sigma_range)
        result["figures"] = ["h3.png"]
    if runs_out is not None:  # the arms' EpisodeResults etc., as in h1
        runs_out.update(runs, starts=starts, goals=goals, world=world, sigma_grid=grid)
    return write_result(folder, "h3", result)


def convergence(res, iterations: int) -> dict:
    """How many iterations the decisions of an `EpisodeResult` took under an early stop capped at `iterations`,
    over the applied pushes (decisions after an episode's end are left out): mean, median, min, max,
    histogram {"1": n, ..., "P": n}, capped_rate (the share that ran to the cap: converged on the last
    iteration or not at all), and the 95 % bootstrap interval of the episodes' mean iterations per push."""
    it, steps = np.asarray(res.iterations), np.asarray(res.steps)
    applied = np.arange(it.shape[-1])[None, :] < steps[:, None]
    done = it[applied]
    if done.size == 0:
        return {"iterations_histogram": {}, "capped_rate": float("nan")}
    counts = np.bincount(done, minlength=iterations + 1)
    per_episode = [float(it[e, :steps[e]].mean()) for e in range(len(steps)) if steps[e] > 0]
    return {"iterations_mean": float(done.mean()), "iterations_median": float(np.median(done)),
            "iterations_min": int(done.min()), "iterations_max": int(done.max()),
            "iterations_histogram": {str(k): int(counts[k]) for k in range(1, len(counts))},
            "capped_rate": float(np.mean(done == iterations)),
            "episode_iterations_mean_ci95": bootstrap_mean_interval(per_episode)}


def _latency_stats(runs, iterations_per_push: float) -> dict:
    """Planning time of one-episode runs: latency_per_step_s (per decision slot, as `h3`), latency_per_iteration_s
    (planning time / all iterations of the episode's decisions) and latency_per_push_s (that times the arm's
    mean iterations per applied push: the time to converge on one push), means over the runs."""
    nan = float("nan")
    if not runs:
        return {"latency_per_step_s": nan, "latency_per_iteration_s": nan, "latency_per_push_s": nan,
                "latency_episodes": 0}
    per_slot = [r.planning_time_s / np.asarray(r.iterations).shape[-1] for r in runs]
    per_iter = [r.planning_time_s / max(int(np.asarray(r.iterations).sum()), 1) for r in runs]
    return {"latency_per_step_s": float(np.mean(per_slot)), "latency_per_iteration_s": float(np.mean(per_iter)),
            "latency_per_push_s": float(np.mean(per_iter)) * iterations_per_push, "latency_episodes": len(runs),
            "latency_detail_s": [float(r.planning_time_s) for r in runs]}


H3_CONTACT_MODELS = ("emdn", "gp")


def contact_comparison(a1: dict, a2: dict) -> dict:
    """`h3_contact`'s "comparison" of one model: Algorithm 1's iterations and latencies per push and per decision
    slot over Algorithm 2's, from the two arms' statistics a1, a2 (NaN where Algorithm 2's is missing or 0)."""
    ratio = lambda k: a1.get(k, float("nan")) / a2[k] if a2.get(k, 0) > 0 else float("nan")  # noqa: E731
    return {"iterations_ratio_alg1_over_alg2": ratio("iterations_mean"),
            "latency_per_push_ratio_alg1_over_alg2": ratio("latency_per_push_s"),
            "latency_per_step_ratio_alg1_over_alg2": ratio("latency_per_step_s")}


def h3_contact(setup: PushSetup = PushSetup(reality="contact"), out: str | Path | None = None, key=None,
               learned: RealityModels | None = None, models: tuple[str, ...] = H3_CONTACT_MODELS,
               algorithms: tuple[int, ...] = (1, 2)) -> dict:
    """H3 on the contact reality: Algorithm 1 (γ > 0) vs Algorithm 2 + waypoint MPPI (γ = 0), each with the
    E-MDN and with the GP of H2 (trained on `n_data` lesion-free pushes of `sims.push_contact`), on H2's
    `h2_episodes` start/goal pairs (same keys, so the same pairs and models as `h2` of this setup).

    Every decision stops early (`h3_contact_early_stop`: 3 iterations within 1 % + 0.1 of the previous best
    cost, cap 10). Per arm (arms "<model>_algorithm_<1|2>", model "emdn" or "gp"): success and pushes to goal
    (Wilson and bootstrap intervals), `convergence` (iterations per push: mean, histogram, ...) over the
    batch of all pairs, and planning latency from `h3_latency_episodes` pairs run one at a time
    (`_latency_stats`; the batch's planning is not replayed). "comparison": per model, Algorithm 1's
    iterations and latency per push over Algorithm 2's. Figures h3_emdn.png, h3_gp.png (σ of that model).
    learned: H2's data and models (`reality_models`, made here if not given). models: which of "emdn" and "gp"
    to plan with (both by default; the GP's arms cost ~60x the E-MDN's at 500 points). algorithms: which of
    the two arms to run for each model (both by default; "comparison" and the figure need both), so that a
    long arm can be run on its own and its result joined to the others' (same setup, same keys).
    """
    key = jax.random.key(setup.seed) if key is None else key
    if setup.reality != "contact":
        raise ValueError(f"h3_contact needs setup.reality == 'contact', got {setup.reality!r}")
    models = tuple(models)
    if not models or len(set(models)) != len(models) or not set(models) <= set(H3_CONTACT_MODELS):
        raise ValueError(f"models must be distinct names from {H3_CONTACT_MODELS}, got {models!r}")
    algorithms = tuple(algorithms)
    if not algorithms or len(set(algorithms)) != len(algorithms) or not set(algorithms) <= {1, 2}:
        raise ValueError(f"algorithms must be distinct numbers from (1, 2), got {algorithms!r}")
    folder = Path(out) if out is not None else None
    learned = reality_models(setup, key, log=_log.name) if learned is None else learned
    reality = learned.reality
    task_world = PushWorld(reality.config)  # the task needs the table and holes only
    stop = h3_contact_early_stop()
    cfg, task = setup.planner(**stop), setup.task(task_world)
    starts, goals = random_pairs(setup, jax.random.fold_in(key, 14))  # H2's pairs
    k_ep = jax.random.fold_in(key, 15)
    result = _header("h3", setup, cfg, task)
    result.update(reality="contact", contact_world=_contact_world(reality), early_stop=stop, n_data=setup.n_data,
                  models={"emdn": {"fit_s": learned.fit_s["emdn"], "epochs": learned.emdn_epochs},
                          "gp": {"fit_s": learned.fit_s["gp"], "points": setup.gp_points}},
                  arms={}, comparison={}, uncertainty_map_s={}, shown_episode={})
    names = {"emdn": "E-MDN", "gp": "GP"}
    figures = []
    forward = {"emdn": learned.forward, "gp": lambda: learned.gp}
    for m, f in _arms("H3", {m: forward[m]() for m in models}, setup):
        planner = make_planner(f, task, cfg)
        with stage(f"H3: Algorithm 2's uncertainty map of the {names[m]} (101 x 101 positions)", _log):
            sigma_map, result["uncertainty_map_s"][m] = path_sigma_fn(f, reality.config.table_size,
                                                                      smooth=setup.path_margin)
        labels = {1: (f"{names[m]}, Algorithm 1, γ = {task.gamma:g}", None),
                  2: (f"{names[m]}, Algorithm 2 + waypoint MPPI (γ = 0)", sigma_map)}
        arms = {alg: labels[alg] for alg in algorithms}
        runs = {}
        for alg, (label, unc) in arms.items():
            with _arm("H3", label, setup, setup.h2_episodes) as info:
                res = run_batch(reality, planner, setup, starts, goals, k_ep, uncertainty_fn=unc)
                info["success"] = f"{float(np.mean(np.asarray(res.success))):.0%}"
            runs[alg] = res
            s = _stats(label, res) | {"model": m, "algorithm": alg}
            steps = np.asarray(res.steps)[np.asarray(res.success)]
            s["steps_success_ci95"] = bootstrap_mean_interval(steps)
            s |= convergence(res, cfg.iterations)
            s["episodes_detail"]["iterations"] = np.asarray(res.iterations).tolist()
            s |= _latency_stats(_latency_runs(reality, planner, setup, starts, goals, k_ep, unc, label),
                                s.get("iterations_mean", float("nan")))
            result["arms"][f"{m}_algorithm_{alg}"] = s
            write_result(folder, "h3", result | {"complete": False}, "contact")  # what is done so far, in case of a stop
        if len(runs) < 2:
            continue
        result["comparison"][m] = contact_comparison(*(result["arms"][f"{m}_algorithm_{alg}"] for alg in (1, 2)))
        shown = result["shown_episode"][m] = contrast_episode(runs[2], runs[1])
        if folder is not None:
            plot_episodes(folder / f"h3_{m}.png", heat_grid(f, reality.config.table_size),
                          [(labels[1][0], runs[1]), (labels[2][0], runs[2])], task_world, highlight=shown)
            figures.append(f"h3_{m}.png")
    result["timing_note"] = (
        "latency_*: single episodes run one at a time (the first latency_episodes pairs), planning timed by a "
        "compiled replay of their decisions without the world, after compilation; latency_per_step_s = planning "
        "time / decision slots (max_pushes; slots after an episode's end are computed too), "
        "latency_per_iteration_s = planning time / the iterations of all those decisions, latency_per_push_s = "
        "latency_per_iteration_s x the arm's iterations_mean (time to converge on one applied push). Algorithm "
        "2's path optimisation is inside the planning time; its σ map (uncertainty_map_s) is not.")
    if figures:
        result["figures"] = figures
    return write_result(folder, "h3", result | {"complete": len(algorithms) == 2}, "contact")


# ------------------------------------------------------------------------------------------------- H2
def h2(setup: PushSetup = PushSetup(), out: str | Path | None = None, key=None,
       learned: RealityModels | None = None) -> dict:
    """H2: mis-specified physics vs GP and E-MDN trained on reality's pushes (`setup.reality`).

    "simplified": reality is the simplified world with `h2_friction`, the physics model the same world with
    the default friction. "contact": reality is `sims.push_contact.PushContactWorld` (a pusher body, MuJoCo
    contacts), and there are two physics models, the simplified world with the default friction and with its
    friction fitted (bisection) to the mean travel of reality's training pushes. learned: the reality's data
    and fitted models (`reality_models(setup, key)`, made here if not given).
    """
    key = jax.random.key(setup.seed) if key is None else key
    folder = Path(out) if out is not None else None
    learned = reality_models(setup, key, log=_log.name) if learned is None else learned
    reality, ds = learned.reality, learned.data
    contact = setup.reality == "contact"
    # the physics model: the setup's configuration (other friction); settle 0.4 s instead of 1 s (the box
    # is at rest after < 0.3 s, see sims.push), which cuts its cost per prediction by 30 % and changes nothing
    physics_cfg = replace(setup.world, settle_time=0.4)
    physics = PushWorld(physics_cfg).forward_model()
    k_pairs, k_ep = (jax.random.fold_in(key, i) for i in (14, 15))
    models = {f"physics (friction {setup.world.friction:g})" if contact else "physics (mis-specified friction)": physics}
    extra = {}
    if contact:
        travel = float(np.linalg.norm(np.asarray(ds.x_next[:, :2] - ds.x[:, :2]), axis=-1).mean())
        with stage("H2: fit the physics model's friction to reality's mean travel", _log) as info:
            n = min(512, setup.n_data)
            mu, fitted_travel = fit_friction(physics_cfg, ds.x[:n], ds.u[:n], travel)
            info["friction"] = f"{mu:.4f}"
        models[f"physics (friction fitted: {mu:.3f})"] = PushWorld(replace(physics_cfg, friction=mu)).forward_model()
        extra = {"reality": "contact", "reality_mean_travel_train_m": travel, "fitted_friction": mu,
                 "fitted_mean_travel_m": fitted_travel, "contact_world": _contact_world(reality)}
    # γ = 0: no lesion here; H2 is about how well each model predicts reality. The same planner for all
    # models; for a physics model (zero variance) its R sampled rollouts would all be the same rollout,
    # so it runs with R = 1, which gives identical costs at 1/R of the cost (~130 MJX steps a prediction).
    # The task needs the table and the holes only: the simplified world of reality's configuration.
    cfg, task = setup.planner(sigma_at="input"), setup.task(PushWorld(reality.config), gamma=0.0)
    starts, goals = random_pairs(setup, k_pairs)
    physics_fns = list(models.values())
    models |= {"GP (reality data)": learned.gp, "E-MDN (reality data)": learned.forward()}
    results, rows = {}, []
    for name, fn in _arms("H2", models, setup):
        planner = make_planner(fn, task, replace(cfg, rollouts=1) if fn in physics_fns else cfg)
        with _arm("H2", name, setup, setup.h2_episodes) as info:
            res = run_batch(reality, planner, setup, starts, goals, k_ep)
            info["success"] = f"{float(np.mean(np.asarray(res.success))):.0%}"
        results[name] = res
        rows.append((name, _stats(name, res)))
    test = collect(reality, jax.random.fold_in(key, 16), 256)
    errors = one_step_errors(models, test)
    result = _header("h2", setup, cfg, task)
    result.update(
        reality_friction=reality.config.friction, physics_model_friction=setup.world.friction,
        one_step_error_m=errors, fit_s=dict(learned.fit_s), gp_points=setup.gp_points,
        arms={name: s for name, s in rows}, **extra,
    )
    if folder is not None:
        grid = heat_grid(learned.forward(), reality.config.table_size)
        plot_episodes(folder / "h2.png", grid, list(results.items()), reality)
        result["figures"] = ["h2.png"]
    return write_result(folder, "h2", result)


def _contact_world(reality) -> dict:
    return {"pusher_friction": reality.pusher_friction, "pusher_mass": reality.pusher_mass,
            "timestep": reality.timestep}


def one_step_errors(models: dict, test) -> dict:
    """Mean one-push position error (m) of each model's mean prediction on held-out pushes of reality
    (x (n, 3), u (n, 1), x_next (n, 3)), and the mean travel of those pushes."""
    x, u, xn = (jnp.asarray(a) for a in (test.x, test.u, test.x_next))
    out = {"reality_mean_travel_m": float(np.linalg.norm(np.asarray(xn[:, :2] - x[:, :2]), axis=-1).mean()),
           "test_pushes": int(x.shape[0])}
    for name, fn in models.items():
        pred = np.asarray(fn(x, u).mean)
        out[name] = float(np.linalg.norm(pred[:, :2] - np.asarray(xn[:, :2]), axis=-1).mean())
    return out


# ------------------------------------------------------------------------------------------------- run
def planner_overrides(name: str, reality: str = "push") -> dict:
    """The planner fields experiment `name` sets itself, whatever the configured planner says: H2 plans with
    σ at the input (`sigma_at="input"`; the physics arms with one rollout), H3 with its early stop
    (`H3_EARLY_STOP`, or `h3_contact_early_stop` on the contact reality). `fmplan push` refuses a flag for one of
    these fields, and every result records them under "planner_overrides"."""
    if name == "h2":
        return {"sigma_at": "input"}
    if name == "h3":
        return h3_contact_early_stop() if reality == "contact" else dict(H3_EARLY_STOP)
    return {}


def run_experiments(names, setup: PushSetup = PushSetup(), out: str | Path | None = None, key=None) -> dict:
    """Run the named experiments (subset of "h1", "h2", "h3"), sharing the lesion E-MDN of H1 and H3 and, with
    `setup.reality == "contact"`, H2's data and models with H3 (`h3_contact`)."""
    names = list(names)
    bad = [n for n in names if n not in EXPERIMENTS]
    if bad or not names:
        raise ValueError(f"experiments must be among {EXPERIMENTS}, got {names}")
    key = jax.random.key(setup.seed) if key is None else key
    results = {}
    contact_h3 = setup.reality == "contact" and "h3" in names
    lesioned = {"h1"} | (set() if contact_h3 else {"h3"})
    model = lesion_model(setup, key) if lesioned & set(names) else None
    learned = reality_models(setup, key, log=_log.name) if contact_h3 and "h2" in names else None
    for name in names:
        with stage(f"experiment {name.upper()}", _log):
            if name == "h1" or (name == "h3" and not contact_h3):
                results[name] = (h1 if name == "h1" else h3)(setup, out, key, model=model)
            else:
                results[name] = (h2 if name == "h2" else h3_contact)(setup, out, key, learned=learned)
    return results
