"""`fmplan tune`: choose a planner's traced parameters on H1 (push or two-link) by random, grid or CMA-ES search,
scored on held-out start/goal pairs (`mppi.tune`), on the systems of `train.experiments.systems`."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

from train.cli.commands import PLANNERS, add_force_flag

HELP = "tune a planner's traced parameters on H1 (push or two-link): random/grid/CMA-ES, held-out score"
_log = logging.getLogger(__name__)

METHODS = ("random", "grid", "cmaes")
SYSTEMS = ("push", "two-link")  # train.experiments.systems.SYSTEMS (kept here: --help imports no experiment)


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


def parse_space(specs, planner: str) -> dict:
    """{name: (lo, hi)} from name=lo:hi specs (default `DEFAULT_SPACE[planner]`); ValueError on a bad spec."""
    if not specs:
        from mppi.tune import DEFAULT_SPACE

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
    from train.cli.config import Part, Schema

    return Schema("tune", [Part("", TuneConfig())],
                  choices={"system": SYSTEMS, "planner": PLANNERS, "method": METHODS})


def add_arguments(p) -> None:
    schema().add_arguments(p)
    p.add_argument("--out", default="tune-out", help="folder for tune.json and config.toml")
    add_force_flag(p, "the files it writes in --out")


def run(args) -> int:
    from dynamics.checks import check_int_at_least
    from train.cli.config import build, config_path, write_config
    from train.io.data import check_output_dir, write_json

    cfg = build(TuneConfig(), args.config_values)
    for name in ("budget", "grid", "generations", "episodes", "held_out"):
        v = getattr(cfg, name)
        check_int_at_least(f"--{name.replace('_', '-')}", v, 1, numpy=False)
    if cfg.population < 4:
        raise ValueError(f"--population must be >= 4, got {cfg.population}")
    space = parse_space(cfg.param, cfg.planner)
    if (cfg.model or cfg.data) and cfg.system != "push":
        raise ValueError(f"--model / --data are for --system push (two-link fits its own model), got {cfg.system!r}")
    if cfg.model and not cfg.data:
        raise ValueError("--model needs --data too: the held-out score's lower bound is the longest of its pushes")
    from train.experiments.systems import build_system, check_space_on

    check_space_on(cfg.system, cfg.planner, space)
    check_output_dir(args.out, args.force, files=("tune.json", "config.toml"))

    import jax

    from mppi.tune import check_space, default_values, episodes_objective, make_planner, tune
    from train.io.provenance import provenance

    given = None
    if cfg.model or cfg.data:  # the files are read and checked before any work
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
    defaults = default_values(planner, list(space))
    result = tune(objective, space, key, method=cfg.method, budget=cfg.budget, grid=cfg.grid,
                  generations=cfg.generations, population=cfg.population, held_out=held, defaults=defaults,
                  seed=cfg.seed)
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
