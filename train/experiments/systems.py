"""The two H1 systems that any planner of the family is tuned and measured on (`fmplan tune`, `fmplan sweep`'s
checks, benchmarks/planners.py): the push world with its lesioned E-MDN and the two-link arm with its own, each
with its task, preset planner shapes, tuning and held-out start/goal pairs across the hazard, and a lower bound
on the steps any controller could need."""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import numpy as np

from dynamics.checks import check_choice
from mppi.tune import check_space, planner_for_checks
from sims import two_link
from train.experiments import push_scenario as ps
from train.experiments import two_link as tl
from train.experiments.tasks import two_link_task
from train.experiments.two_link import TwoLinkSetup

SYSTEMS = ("push", "two-link")

QUICK = {"n_data": 300, "fit_epochs": 20}  # smoke-test sizes of either system's data and fit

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
    """`push_system` or `two_link_system` by name. model (push only): a `push_scenario.LesionModel` with its
    data set (`push_scenario.given_model`: from a checkpoint and/or a data set) instead of collecting and fitting."""
    check_choice("system", name, SYSTEMS)
    if name == "push":
        return push_system(episodes, held_out, seed, quick, model=model)
    if model is not None:
        raise ValueError(f"a given model is for the push system; {name} fits its own")
    return two_link_system(episodes, held_out, seed, quick)


def check_space_on(system: str, planner: str, space: dict) -> None:
    """`mppi.tune.check_space` of `space` for `planner` on `system` before its data are collected and its model
    fitted (issue 31: a bad --param was refused after 25-33 s): on the planner of the system's task and preset
    shapes (`mppi.tune.planner_for_checks`: the names and ranges do not depend on the model)."""
    check_choice("system", system, SYSTEMS)
    if system == "push":
        setup = ps.PushSetup(progress=False)
        task, base = setup.task(ps.h1_world(setup)), setup.planner()
    else:
        task, base = two_link_task(gamma=1.0), TwoLinkSetup().planner  # γ's value: the fitted model's, later
    check_space(planner_for_checks(planner, task, base), space)
