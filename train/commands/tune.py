"""`fmplan tune`: choose a planner's traced parameters on H1 (push or two-link) by random, grid or CMA-ES search,
scored on held-out start/goal pairs (`mppi.tune`). Also home of the two systems' builders for any planner
(`push_system`, `two_link_system`), which benchmarks/planners.py measures the family on."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any, Callable, NamedTuple

from train.commands import add_force_flag

HELP = "tune a planner's traced parameters on H1 (push or two-link): random/grid/CMA-ES, held-out score"
_log = logging.getLogger(__name__)

SYSTEMS = ("push", "two-link")
PLANNERS = ("mppi", "kmppi", "cem", "icem", "ps", "smppi")  # mppi.tune.planner_classes (fmplan sweep's too)
METHODS = ("random", "grid", "cmaes")


@dataclass(frozen=True)
class TuneConfig:
    """The search of `fmplan tune` (the planner's shapes are the system's preset: see `mppi.tune.make_planner`)."""

    system: str = field(default="push", metadata={"help": "push (H1, the push E-MDN) or two-link (H1 on the arm)"})
    planner: str = field(default="mppi", metadata={"help": "mppi, kmppi, cem, icem, ps or smppi"})
    method: str = field(default="cmaes", metadata={"help": "random, grid or cmaes"})
    param: tuple[str, ...] = field(default=(), metadata={
        "help": "name=lo:hi, a traced field of the planner's params (e.g. noise_std, temperature, adapt, smoothing, "
                "beta) or of the task's cost (gamma); default: the planner's noise_std and temperature/smoothing"})
    budget: int = field(default=32, metadata={"help": "random: draws"})
    grid: int = field(default=4, metadata={"help": "grid: values per parameter"})
    generations: int = field(default=4, metadata={"help": "cmaes: generations"})
    population: int = field(default=8, metadata={"help": "cmaes: parameter sets per generation"})
    episodes: int = field(default=32, metadata={"help": "tuning episodes per parameter set"})
    held_out: int = field(default=64, metadata={"help": "held-out episodes for the final score (other pairs and keys)"})
    model: str | None = field(default=None, metadata={
        "help": "push: a model checkpoint (fmplan train: E-MDN or GP of the push pose) instead of collecting and "
                "fitting 2500 pushes; needs --data (its pushes bound the score)", "path": True})
    data: str | None = field(default=None, metadata={
        "help": "push: a data set (fmplan collect): the E-MDN is fitted to it instead of 2500 collected pushes",
        "path": True})
    seed: int = 0


QUICK = {"n_data": 300, "fit_epochs": 20}  # smoke-test sizes of either system's data and fit

DEFAULT_SPACE = {  # planner -> {name: (lo, hi)} when no --param is given
    "mppi": {"noise_std": (0.05, 1.0), "temperature": (0.1, 10.0)},
    "kmppi": {"noise_std": (0.05, 1.0), "temperature": (0.1, 10.0)},
    "cem": {"noise_std": (0.05, 1.0), "smoothing": (0.0, 0.9)},
    "icem": {"noise_std": (0.05, 1.0), "beta": (0.0, 4.0)},
    "ps": {"noise_std": (0.05, 1.0)},
    "smppi": {"noise_std": (0.05, 1.0), "temperature": (0.1, 10.0)},
}


class System(NamedTuple):
    """One H1 problem for any planner. world_step: x, u -> x'; model: the planner's forward model; task; base:
    the preset `mppi.MPPIConfig` (shapes and noise); starts/goals and held_starts/held_goals: (E, dx) tuning and
    held-out pairs; max_steps; lower_bound: (starts, goals) -> (E,) fewest steps any controller could need;
    meta: what it is."""

    world_step: Callable
    model: Callable
    task: Any
    base: Any
    starts: Any
    goals: Any
    held_starts: Any
    held_goals: Any
    max_steps: int
    lower_bound: Callable
    meta: dict


def push_system(episodes: int = 64, held_out: int = 64, seed: int = 0, quick: bool = False, model=None) -> System:
    """H1 on the push world: the experiments' lesioned push E-MDN (`train.experiments.push_scenario`), the
    tuned preset's task (γ = 200) and shapes, pairs across the hole. Lower bound: ceil((‖goal − start‖ −
    pos_tol) / the longest single push in the model's 2500 training pushes). quick: 300 pushes, 20 epochs
    (a smoke test, not the experiment's model). model: a `push_scenario.LesionModel` with its `dataset`
    (`push_scenario.given_model`) instead of collecting and fitting."""
    import jax
    import numpy as np

    from train.experiments import push_scenario as ps

    setup = ps.PushSetup(episodes=episodes, seed=seed, progress=False, **(QUICK if quick else {}))
    if model is not None and model.dataset is None:
        raise ValueError("the push system's score needs the model's pushes: give the data set too")
    model = ps.lesion_model(setup) if model is None else model
    world = ps.h1_world(setup)
    key = jax.random.key(seed)
    starts, goals = ps.crossing_pairs(setup, jax.random.fold_in(key, 2))
    hs, hg = ps.crossing_pairs(setup.replace(episodes=held_out), jax.random.fold_in(key, 102))
    ds = model.dataset
    longest = float(np.max(np.linalg.norm(np.asarray(ds.x_next)[:, :2] - np.asarray(ds.x)[:, :2], axis=1)))

    def lower_bound(s, g):
        d = np.linalg.norm(np.asarray(g)[:, :2] - np.asarray(s)[:, :2], axis=1)
        return np.maximum(0.0, np.ceil((d - setup.pos_tol) / longest))

    meta = {"system": "push", "max_steps": setup.max_pushes, "longest_push_m": longest, "pos_tol": setup.pos_tol,
            "n_data": int(ds.x.shape[0]), "gamma": float(setup.task(world).gamma), "preset": setup.preset}
    return System(world.step, model.forward(), setup.task(world), setup.planner(), starts, goals, hs, hg,
                  setup.max_pushes, lower_bound, meta)


def two_link_system(episodes: int = 64, held_out: int = 64, seed: int = 0, quick: bool = False) -> System:
    """H1 on the two-link arm (`train.experiments.two_link`): its lesioned E-MDN, task (γ = 800) and planner
    shapes, pairs across the hazard. Lower bound: ceil((end-effector distance − reach_tol) / the longest
    one-step (0.1 s) end-effector travel in the model's 4000 random training transitions) — an empirical
    bound: no step of the data moved the tip further. quick: 300 transitions, 20 epochs (a smoke test)."""
    import jax
    import numpy as np

    from sims import two_link
    from train.experiments import two_link as tl
    from train.tasks import two_link_task

    setup = tl.TwoLinkSetup(episodes=episodes, seed=seed, **(QUICK if quick else {}))
    key = jax.random.key(seed)
    k_model, k_pairs = jax.random.fold_in(key, 0), jax.random.fold_in(key, 1)
    world, data, model, params, _ = tl.fit_model(setup, k_model)
    starts, goals = tl.crossing_pairs(setup, k_pairs)
    hs, hg = tl.crossing_pairs(setup.replace(episodes=held_out), jax.random.fold_in(key, 101))
    tip = two_link.end_effector
    longest = float(np.max(np.linalg.norm(np.asarray(tip(data.x_next)) - np.asarray(tip(data.x)), axis=1)))
    gamma, _ = tl.resolve_gamma(setup, model.bind(params), jax.random.fold_in(key, 3))  # as h1 sets it
    task = two_link_task(gamma=gamma)

    def lower_bound(s, g):
        d = np.linalg.norm(np.asarray(tip(jax.numpy.asarray(g))) - np.asarray(tip(jax.numpy.asarray(s))), axis=1)
        return np.maximum(0.0, np.ceil((d - task.reach_tol) / longest))

    meta = {"system": "two-link", "max_steps": setup.max_steps, "longest_tip_step_m": longest,
            "reach_tol": task.reach_tol, "n_data": setup.n_data, "gamma": gamma}
    return System(world.step, model.bind(params), task, setup.planner, starts, goals, hs, hg, setup.max_steps,
                  lower_bound, meta)


def build_system(name: str, episodes: int, held_out: int, seed: int, quick: bool = False, model=None) -> System:
    """`push_system` or `two_link_system` by name (model: push only, as `push_system` takes it)."""
    if name not in SYSTEMS:
        raise ValueError(f"system must be one of {SYSTEMS}, got {name!r}")
    if name == "push":
        return push_system(episodes, held_out, seed, quick, model=model)
    if model is not None:
        raise ValueError("a given model is for the push system; two-link fits its own")
    return two_link_system(episodes, held_out, seed, quick)


def parse_space(specs, planner: str) -> dict:
    """{name: (lo, hi)} from name=lo:hi specs (default `DEFAULT_SPACE[planner]`); ValueError on a bad spec."""
    if not specs:
        return dict(DEFAULT_SPACE[planner])
    space = {}
    for spec in specs:
        name, sep, rest = spec.partition("=")
        parts = rest.split(":")
        try:
            if not sep or len(parts) != 2:
                raise ValueError
            lo, hi = float(parts[0]), float(parts[1])
        except ValueError:
            raise ValueError(f"tune spec {spec!r}: expected name=lo:hi") from None
        space[name.strip()] = (lo, hi)
    return space


def schema():
    from train.config import Part, Schema

    return Schema("tune", [Part("", TuneConfig())],
                  choices={"system": SYSTEMS, "planner": PLANNERS, "method": METHODS})


def add_arguments(p) -> None:
    schema().add_arguments(p)
    p.add_argument("--out", default="tune-out", help="folder for tune.json and config.toml")
    add_force_flag(p, "the files it writes in --out")


def run(args) -> int:
    from train.config import build, config_path, write_config
    from train.data import check_output_dir, write_json

    cfg = build(TuneConfig(), args.config_values)
    for name in ("budget", "grid", "generations", "episodes", "held_out"):
        v = getattr(cfg, name)
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be an int >= 1, got {v!r}")
    if cfg.population < 4:
        raise ValueError(f"--population must be >= 4, got {cfg.population}")
    space = parse_space(cfg.param, cfg.planner)
    if (cfg.model or cfg.data) and cfg.system != "push":
        raise ValueError(f"--model / --data are for --system push (two-link fits its own model), got {cfg.system!r}")
    if cfg.model and not cfg.data:
        raise ValueError("--model needs --data too: the held-out score's lower bound is the longest of its pushes")
    check_space_early(cfg.system, cfg.planner, space)
    check_output_dir(args.out, args.force, files=("tune.json", "config.toml"))

    import jax

    from mppi.tune import check_space, episodes_objective, make_planner, tune
    from train.provenance import provenance
    from train.sweep import run_sweep

    given = None
    if cfg.model or cfg.data:
        from train.experiments.push_scenario import PushSetup, given_model

        given = given_model(PushSetup(seed=cfg.seed, progress=False), cfg.model, cfg.data)
    system = build_system(cfg.system, cfg.episodes, cfg.held_out, cfg.seed, model=given)
    planner = make_planner(cfg.planner, system.model, system.task, system.base)
    key = jax.random.key(cfg.seed)
    objective = episodes_objective(system.world_step, planner, system.starts, system.goals, jax.random.fold_in(key, 3),
                                   system.max_steps, list(space))
    held = episodes_objective(system.world_step, planner, system.held_starts, system.held_goals,
                              jax.random.fold_in(key, 103), system.max_steps, list(space))
    check_space(planner, space)  # a bad range is refused before the search
    defaults = _defaults(planner, list(space))
    result = tune(objective, space, key, method=cfg.method, budget=cfg.budget, grid=cfg.grid,
                  generations=cfg.generations, population=cfg.population, held_out=held, defaults=defaults,
                  sweep=lambda fn, table, k: run_sweep(fn, table, k), seed=cfg.seed)
    doc = {"format": "fmplan.tune", "version": 1, "config": {**cfg.__dict__, "param": list(cfg.param)},
           "space": {k: list(v) for k, v in space.items()}, "system": system.meta, "defaults": defaults,
           **result.to_dict(), "provenance": provenance(cfg.seed)}
    write_json(f"{args.out}/tune.json", doc)
    write_config(config_path(args.out, folder=True), schema(), [cfg])
    h, d = result.held_out, result.default_held_out
    print(f"tune {cfg.planner} on {cfg.system} ({cfg.method}, {result.evaluations} evaluations, {result.wall_s:.0f} s):")
    print("  best: " + ", ".join(f"{k} = {v:.4g}" for k, v in result.best.items()) + f"  (tuning score {result.best_score:.3f})")
    print(f"  held-out ({cfg.held_out} episodes): tuned score {h['score']:.3f}, success {h['success_rate']:.1%}, "
          f"hazard {h['failure_rate']:.1%}; defaults score {d['score']:.3f}, success {d['success_rate']:.1%}, "
          f"hazard {d['failure_rate']:.1%}")
    print(f"  -> {args.out}/tune.json")
    return 0


def check_space_early(system: str, planner: str, space: dict) -> None:
    """`mppi.tune.check_space` before the system's data are collected and its model fitted (issue 31: a bad
    --param was refused after 25-33 s), on the planner of the system's task and preset shapes
    (`mppi.tune.planner_for_checks`: the names and ranges do not depend on the model)."""
    from mppi.tune import check_space, planner_for_checks

    if system == "push":
        from train.experiments import push_scenario as ps

        setup = ps.PushSetup(progress=False)
        task, base = setup.task(ps.h1_world(setup)), setup.planner()
    else:
        from train.experiments.two_link import TwoLinkSetup
        from train.tasks import two_link_task

        task, base = two_link_task(gamma=1.0), TwoLinkSetup().planner  # γ's value: the fitted model's, later
    check_space(planner_for_checks(planner, task, base), space)


def _defaults(planner, names) -> dict:
    """{name: the planner's (or task's) default value} (the first entry of a vector field)."""
    import numpy as np

    p, c = planner.default_params(), planner.default_cost()
    out = {}
    for n in names:
        tree = p if n in p._fields else (c if n in getattr(c, "_fields", ()) else None)
        if tree is not None:
            out[n] = float(np.ravel(np.asarray(getattr(tree, n)))[0])
    return out
