"""Learning while acting: the model-based loop (act, add the transitions, refit, plan again) with four
exploration arms at an equal interaction budget (issue 28).

Every arm starts from the same small data set (`LearnConfig.initial` random transitions that leave the
system's lesion out: the hole or hazard the data do not cover) and the same first fit. Each round then, per arm:

1. **act**: `episodes` closed-loop episodes in the reality (the world with its hazard) from start/goal pairs
   across the hazard, in one compiled call, by the arm's policy:
   - "random": uniform random actions (as the thesis collects its data);
   - "pets": MPPI on the current model with γ = 0 (the PETS loop: exploration through sampling alone);
   - "averse": MPPI with the uncertainty cost γσ (Algorithm 1);
   - "explore": for the first `explore_rounds` rounds MPPI on `mppi.task.ExploreTask` (σ weight (1 − f)·γ
     outside the hazard's margin, f = `explore_factor`, +γσ inside it: it seeks the model's σ where that is
     safe), then as "averse";
2. **add** every applied transition to the arm's data set; an episode that enters the hazard is a *hazard
   incident* (it ends there);
3. **refit** the arm's E-MDN, warm-started from its last parameters (`train.fitting.emdn.fit(init=...)`), for
   `refit_epochs` epochs on a resample of `sample` rows (with replacement) of the whole data set: the fit's
   shapes never change, so the refit is compiled once for every round and arm;
4. **test** the model on `test_episodes` held-out pairs (the same for every arm and round) with the arm's
   exploit policy (γ = 0 for "pets", γσ for the others): success and hazard rates with Wilson intervals.

The policies' episodes take the model's parameters as a traced argument (the planner is built inside the
compiled call), so acting and testing compile once per policy, not once per round. The offline reference
(`offline=True`): the experiment's own model on its full data set (2500 pushes, 4000 arm transitions),
tested on the same pairs.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from dynamics.checks import check_choice, check_int, check_real, check_seed
from dynamics.data import Dataset
from dynamics.emdn import EMDN, LEGACY
from mppi.mppi import MPPI
from mppi.runner import make_episode_batch
from mppi.task import ExploreTask
from sims import two_link
from sims.push import PushWorld
from train.experiments import push_scenario as ps
from train.experiments import two_link as tl
from train.experiments.tasks import two_link_task
from train.fitting.emdn import LEGACY_FIT, FitConfig, fit
from train.stats import wilson_interval

_log = logging.getLogger(__name__)

ARMS = ("random", "pets", "averse", "explore")
SYSTEMS = ("two-link", "push")


@dataclasses.dataclass(frozen=True)
class LearnConfig:
    """The loop's sizes and arms.

    system: "two-link" (H1 on the arm: its hazard disc, 0.1 s steps) or "push" (H1: the hole in the lesion).
    arms: which of `ARMS` run. rounds: act-add-refit rounds. episodes: learning episodes per round and arm.
    test_episodes: held-out episodes per test point. initial: lesioned random transitions every arm starts from.
    sample: rows a refit trains on (a resample of the whole data set, with replacement). initial_share: the
    fraction of those rows drawn from the `initial` random transitions, the rest from the episodes' (None: uniform
    over all, so the random data's share falls as the episodes' grow; `resample`). drop_hazard: leave each failed
    episode's last step, the step into the hazard, out of the data (`transitions`). first_epochs: epochs of
    the first (cold) fit. refit_epochs: epochs of each warm-started refit. refit_learning_rate: Adam's step size in
    a refit (None: the system's fit setting, as the first fit; at the push fit's 1e-2 the test success swung
    from 90 % to 8 % between rounds, at 1e-3 it climbed: benchmarks/RESULTS.md). refit_validation: the share of a
    refit's `sample` rows held out of its training (distinct rows of the data; `refit_data`) for early stopping,
    each member keeping its best-validation parameters (0: none, all refit_epochs). refit_patience: epochs
    without a better validation NLL after which a member stops. explore_factor: the explore arm's
    σ bonus outside the margin, in units of γ (`mppi.task.ExploreTask`: σ weight (1 − factor)·γ there).
    rescale_gamma: each round, γ = γ₀σ̄₀ / σ̄ with σ̄ the current model's mean σ inside the lesion (the first
    model's γ₀σ̄₀ kept as the cost of a step there, as `TwoLinkSetup.sigma_cost` sets γ once); False: γ₀ in
    every round, although σ shrinks as the data grow. explore_rounds: rounds the explore arm explores before
    it exploits (None: half the rounds). margin (m): the explore arm seeks σ only farther than this from the
    hazard's edge. offline: also fit and test the experiment's offline model. seed: everything random derives
    from it.
    """

    system: str = "two-link"
    arms: tuple[str, ...] = ARMS
    rounds: int = 10
    episodes: int = 16
    test_episodes: int = 64
    initial: int = 500
    sample: int = 2000
    initial_share: float | None = None
    drop_hazard: bool = False
    first_epochs: int = 300
    refit_epochs: int = 100
    refit_learning_rate: float | None = 1e-3
    refit_validation: float = 0.0
    refit_patience: int = 10
    explore_factor: float = 3.0
    rescale_gamma: bool = True
    explore_rounds: int | None = None
    margin: float = 0.1
    offline: bool = True
    seed: int = 0

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        check_choice("system", self.system, SYSTEMS)
        arms = tuple(self.arms)
        if not arms or any(a not in ARMS for a in arms) or len(set(arms)) != len(arms):
            raise ValueError(f"arms must be distinct names of {ARMS}, got {self.arms!r}")
        set_("arms", arms)
        for name, low in (("rounds", 1), ("episodes", 1), ("test_episodes", 1), ("initial", 2), ("sample", 2),
                          ("first_epochs", 1), ("refit_epochs", 1), ("refit_patience", 1)):
            set_(name, check_int(name, getattr(self, name), low))
        set_("explore_factor", check_real("explore_factor", self.explore_factor, 0.0))
        if self.refit_learning_rate is not None:
            set_("refit_learning_rate", check_real("refit_learning_rate", self.refit_learning_rate, 0.0, low_open=True))
        set_("margin", check_real("margin", self.margin, 0.0))
        set_("refit_validation", check_real("refit_validation", self.refit_validation, 0.0, 1.0, high_open=True))
        n_val = round(self.refit_validation * self.sample)
        if n_val and not (n_val < self.initial and n_val < self.sample):
            raise ValueError(f"refit_validation holds out {n_val} rows of each refit's {self.sample}; it must leave "
                             f"rows to train on and be fewer than the {self.initial} initial transitions")
        if self.initial_share is not None:
            set_("initial_share", check_real("initial_share", self.initial_share, 0.0, 1.0))
        if self.explore_rounds is not None:
            set_("explore_rounds", check_int("explore_rounds", self.explore_rounds, 0, self.rounds))
        set_("seed", check_seed("seed", self.seed))

    @property
    def exploring(self) -> int:
        """The rounds the explore arm explores: `explore_rounds`, or half the rounds (at least 1) where None."""
        return max(1, self.rounds // 2) if self.explore_rounds is None else self.explore_rounds

    def replace(self, **kw) -> "LearnConfig":
        return dataclasses.replace(self, **kw)


class LoopSystem(NamedTuple):
    """What the loop needs of a system. world_step: x, u -> x' (the reality, its hazard included); task: the
    averse task (γ of the system's rule); gamma: that γ; planner: the MPPIConfig; max_steps per episode;
    model: the E-MDN (one object for every fit, so its compiled fit is shared); fit_config: its FitConfig
    (epochs replaced per fit); initial: the lesioned data set every arm starts from; params0: the first fit's
    params; pairs(n, key) -> starts, goals (n, dx) across the hazard; safe: x -> bool, outside the hazard's
    margin; lesion_x: (n, dx) states inside the lesion (where σ̄ is measured); offline: () -> (model, params,
    transitions, γ) of the experiment's offline model and the γ its experiment plans with."""

    name: str
    world_step: Callable
    task: Any
    gamma: float
    planner: Any
    max_steps: int
    model: Any
    fit_config: Any
    initial: Any
    params0: dict
    pairs: Callable
    safe: Callable
    lesion_x: Any
    offline: Callable


# ----------------------------------------------------------------------------------------------- systems
def _fit(model, data, key, config, epochs: int, init=None, learning_rate: float | None = None, validation=None,
         patience: int | None = None):
    """`train.fitting.emdn.fit` for `epochs` epochs, warm-started from init, at `learning_rate` (None: config's).
    Without `validation`, all the epochs (a fixed cost a round); with it (a held-out `Dataset`), each member stops
    after `patience` epochs without a better validation NLL and keeps its best-validation parameters."""
    cfg = dataclasses.replace(config, max_epochs=epochs, patience=epochs if patience is None else patience,
                              val_fraction=0.0, progress=False,
                              learning_rate=config.learning_rate if learning_rate is None else learning_rate)
    return fit(model, data, key, cfg, init=init, validation=validation)


def two_link_system(cfg: LearnConfig, key) -> LoopSystem:
    """H1 on the two-link arm (`train.experiments.two_link`): lesioned random transitions, the arm encoding fitted
    once on them, γ = sigma_cost / σ̄ inside the lesion of the first fit; pairs across the hazard."""
    setup = tl.TwoLinkSetup(seed=cfg.seed)
    world = two_link.two_link_world()
    k_data, k_fit, k_gamma, k_off = jax.random.split(key, 4)
    data0 = tl.collect_data(setup.replace(n_data=cfg.initial), k_data, world)
    model = EMDN(world.state_dim, world.action_dim, **LEGACY,
                 encoding=tl.ArmEncoding.fitted(data0, **tl.ACCURATE_ENCODING))
    fit_config = setup.fit_config()
    params0, _ = _fit(model, data0, k_fit, fit_config, cfg.first_epochs)
    gamma, _ = tl.resolve_gamma(setup, model.bind(params0), k_gamma)
    c, r = jnp.asarray(two_link.HAZARD.center), two_link.HAZARD.radius + cfg.margin

    def pairs(n, k):
        return tl.crossing_pairs(setup.replace(episodes=n), k)

    def offline():  # the experiment's model and its own γ rule (sigma_cost / σ̄ inside the lesion)
        _, data, m, params, _ = tl.fit_model(setup, k_off)
        return m, params, int(data.x.shape[0]), tl.resolve_gamma(setup, m.bind(params), k_gamma)[0]

    xs = two_link.sample_states(jax.random.fold_in(k_gamma, 1), 8192)
    inside = np.asarray(tl.lesion(setup).contains(two_link.end_effector(xs)))
    return LoopSystem("two-link", world.step, two_link_task(gamma=gamma), gamma, setup.planner, setup.max_steps,
                      model, fit_config, data0, params0, pairs,
                      lambda x: jnp.linalg.norm(two_link.end_effector(x) - c) > r, np.asarray(xs)[inside], offline)


def push_system(cfg: LearnConfig, key) -> LoopSystem:
    """H1 on the push world (`train.experiments.push_scenario`): lesioned random pushes, the push E-MDN, the
    tuned preset's γ; the reality is the world with the hole at the lesion's centre; pairs across the hole."""
    setup = ps.PushSetup(seed=cfg.seed, progress=False)
    reality = ps.h1_world(setup)
    k_data, k_fit, k_off = jax.random.split(key, 3)
    data0 = ps.collect_data(PushWorld(setup.world), setup.replace(n_data=cfg.initial), k_data,
                            lesions=(ps.lesion_region(setup),))
    model = ps.push_emdn(setup.world)
    fit_config = FitConfig(**LEGACY_FIT)
    params0, _ = _fit(model, data0, k_fit, fit_config, cfg.first_epochs)
    task = setup.task(reality)
    c, r = jnp.asarray(setup.lesion.center), setup.hole_radius + cfg.margin

    def pairs(n, k):
        return ps.crossing_pairs(setup.replace(episodes=n), k)

    def offline():  # H1's model and γ
        m = ps.lesion_model(setup, k_off)
        return m.model, m.params, int(m.dataset.x.shape[0]), float(task.gamma)

    rng = np.random.default_rng(cfg.seed)
    rho, phi = setup.lesion.radius * np.sqrt(rng.uniform(size=2048)), rng.uniform(0, 2 * np.pi, 2048)
    lesion_x = np.stack([setup.lesion.center[0] + rho * np.cos(phi), setup.lesion.center[1] + rho * np.sin(phi),
                         rng.uniform(-np.pi, np.pi, 2048)], -1).astype(np.float32)
    return LoopSystem("push", reality.step, task, float(task.gamma), setup.planner(), setup.max_pushes, model,
                      fit_config, data0, params0, pairs, lambda x: jnp.linalg.norm(x[:2] - c) > r, lesion_x, offline)


def build_system(cfg: LearnConfig, key) -> LoopSystem:
    """The `LoopSystem` of cfg.system."""
    return (two_link_system if cfg.system == "two-link" else push_system)(cfg, key)


# ----------------------------------------------------------------------------------------------- episodes
def planner_episodes(system: LoopSystem, task) -> Callable:
    """jit(fn(model_params, starts, goals, keys, cost) -> mppi.runner.EpisodeBatch): MPPI on the system's E-MDN
    with these (traced) parameters on `task`, the episodes vmapped; compiled once for every round."""
    def run(mp, starts, goals, keys, cost):
        planner = MPPI(lambda x, u: system.model.predict(mp, x, u), task, system.planner)
        batch = make_episode_batch(system.world_step, planner, system.max_steps)
        return batch(starts, goals, keys, planner.default_params(), cost)

    return jax.jit(run)


class RandomEpisodes(NamedTuple):
    states: Any  # (E, M + 1, dx)
    actions: Any  # (E, M, du)
    steps: Any  # (E,)
    failed: Any  # (E,)
    success: Any  # (E,)


def random_episodes(system: LoopSystem) -> Callable:
    """jit(fn(starts, keys) -> RandomEpisodes): uniform random actions within the task's bounds from each start,
    in the reality, until the hazard or max_steps."""
    task, M = system.task, system.max_steps
    lo, hi = jnp.asarray(task.u_min, jnp.float32), jnp.asarray(task.u_max, jnp.float32)

    def episode(x0, key):
        def step(carry, k):
            x, done, n = carry
            u = jax.random.uniform(k, lo.shape, jnp.float32, lo, hi)
            xn = jnp.where(done, x, system.world_step(x, u))
            hit = task.failed(xn) & ~done
            return (xn, done | hit, n + (~done).astype(jnp.int32)), (xn, jnp.where(done, jnp.nan, u), hit)

        (_, _, n), (xs, us, hits) = jax.lax.scan(step, (x0, jnp.asarray(False), jnp.int32(0)),
                                                 jax.random.split(key, M))
        return RandomEpisodes(jnp.concatenate([x0[None], xs]), us, n, jnp.any(hits), jnp.asarray(False))

    return jax.jit(jax.vmap(episode))


def transitions(ep, drop_hazard: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The applied transitions of a batch of episodes: (x, u, x_next) of each episode's first `steps` steps;
    with `drop_hazard`, less the last step of an episode that failed (its step into the hazard: the box
    stopped by the hole, the arm in its disc). Kept by default: on the push, leaving it out made the loop
    worse (benchmarks/RESULTS.md, "Learning while acting"), as the stopped pushes teach the model the hole."""
    xs, us, steps = np.asarray(ep.states), np.asarray(ep.actions), np.asarray(ep.steps)
    failed = np.asarray(ep.failed)
    kept = steps - failed.astype(steps.dtype) if drop_hazard else steps
    parts = [(xs[e, :s], us[e, :s], xs[e, 1:s + 1]) for e, s in enumerate(kept) if s > 0]
    if not parts:
        dx, du = xs.shape[-1], us.shape[-1]
        return np.zeros((0, dx), np.float32), np.zeros((0, du), np.float32), np.zeros((0, dx), np.float32)
    return tuple(np.concatenate(p).astype(np.float32) for p in zip(*parts))


def _added_sigma(sigma_fn, params, ep) -> float:
    """The mean σ (sigma_fn(params, x, u), the task's) of a batch's applied transitions, evaluated on all
    E × M decision slots (one shape: one compile) and averaged over the applied ones."""
    xs, us, steps = np.asarray(ep.states)[:, :-1], np.asarray(ep.actions), np.asarray(ep.steps)
    applied = np.arange(xs.shape[1])[None, :] < steps[:, None]
    if not applied.any():
        return 0.0
    sig = np.asarray(sigma_fn(params, xs.reshape(-1, xs.shape[-1]), np.nan_to_num(us).reshape(-1, us.shape[-1])))
    return float(sig[applied.ravel()].mean())


def resample(data, n: int, key, initial: int | None = None, share: float | None = None, rows=None):
    """n rows of `data` drawn with replacement (a `Dataset`): the refit's fixed-size sample. Drawn from the row
    indices `rows` (default: all), uniformly, or, with `share`, round(share · n) of them from those among the first
    `initial` rows (the random transitions) and the rest from the later ones (all uniformly while either part is
    empty)."""
    rows = np.arange(data.x.shape[0]) if rows is None else np.asarray(rows)
    first, later = (rows, rows[:0]) if initial is None else (rows[rows < initial], rows[rows >= initial])
    if share is None or first.size == 0 or later.size == 0:
        idx = rows[np.asarray(jax.random.randint(key, (n,), 0, rows.size))]
    else:
        k_a, k_b = jax.random.split(key)
        m = int(round(share * n))
        idx = np.concatenate([first[np.asarray(jax.random.randint(k_a, (m,), 0, first.size))],
                              later[np.asarray(jax.random.randint(k_b, (n - m,), 0, later.size))]])
    return Dataset(*(np.asarray(a)[idx] for a in data))


def refit_data(data, cfg: "LearnConfig", key, initial: int):
    """The rows of a refit: (training `Dataset` of cfg.sample rows, validation `Dataset` or None). With
    cfg.refit_validation, round(refit_validation · sample) distinct rows of `data` are held out and the
    training rows (sample less those) are resampled from the others, so that no row is on both sides and the
    shapes stay fixed as the data grow (no recompilation)."""
    n_val = int(round(cfg.refit_validation * cfg.sample))
    if not n_val:
        return resample(data, cfg.sample, key, initial, cfg.initial_share), None
    k_val, k_train = jax.random.split(key)
    perm = np.asarray(jax.random.permutation(k_val, data.x.shape[0]))
    train = resample(data, cfg.sample - n_val, k_train, initial, cfg.initial_share, rows=perm[n_val:])
    return train, Dataset(*(np.asarray(a)[perm[:n_val]] for a in data))


# ----------------------------------------------------------------------------------------------- the loop
def _rates(success, failed) -> dict:
    s, f, n = int(np.sum(success)), int(np.sum(failed)), int(np.size(success))
    return {"success_rate": s / n, "success_ci95": list(wilson_interval(s, n)), "hazard_rate": f / n,
            "hazard_ci95": list(wilson_interval(f, n)), "episodes": n}


def run_loop(cfg: LearnConfig, key=None, on_round: Callable | None = None) -> dict:
    """The loop of every arm in `cfg` (see the module's docstring) -> a JSON-able dict: "config", "system"
    (γ, β, max steps, initial transitions), "arms" {arm: [one row per round: round, transitions,
    hazard_incidents, learn_episodes, added_sigma (the mean σ, under the model that acted, of the transitions it
    added), test success/hazard rates with intervals, fit_nll, act_s, fit_s, test_s]},
    round 0 the first fit's test; "offline" (the offline model's transitions and test rates), "wall_s".
    on_round(arm, row): called after each round (progress)."""
    t_start = time.perf_counter()
    key = jax.random.key(cfg.seed) if key is None else key
    k_sys, k_test, k_learn = jax.random.split(key, 3)
    system = build_system(cfg, k_sys)
    test_starts, test_goals = (jnp.asarray(a) for a in system.pairs(cfg.test_episodes, jax.random.fold_in(k_test, 0)))
    test_keys = jax.random.split(jax.random.fold_in(k_test, 1), cfg.test_episodes)
    averse_run = planner_episodes(system, system.task)
    explore_run = planner_episodes(system, ExploreTask.of(system.task, cfg.explore_factor, system.safe)) \
        if "explore" in cfg.arms else None
    random_run = random_episodes(system) if "random" in cfg.arms else None
    sigma_fn = jax.jit(lambda p, x, u: system.task.sigma(system.model.predict(p, x, u)))
    lesion_x = jnp.asarray(system.lesion_x)
    task = system.task
    lesion_u = jax.random.uniform(jax.random.fold_in(k_test, 2), (lesion_x.shape[0], task.action_dim), jnp.float32,
                                  jnp.asarray(task.u_min), jnp.asarray(task.u_max))

    def sigma_inside(params) -> float:
        return float(jnp.mean(sigma_fn(params, lesion_x, lesion_u)))

    sigma0 = sigma_inside(system.params0)
    sigma_cost = system.gamma * sigma0  # γ₀σ̄₀: what a step inside the lesion costs under the first model

    def cost_of(arm, sigma):
        """(the task's cost params for this arm's policy, γ): γ = 0 for pets; γ₀σ̄₀ / σ̄ with rescale_gamma, σ̄ = sigma
        the model's mean σ inside the lesion (`sigma_inside`, as its test measured it)."""
        p = task.default_params()
        if arm == "pets":
            return task.without_uncertainty(p), 0.0
        gamma = sigma_cost / max(sigma, 1e-12) if cfg.rescale_gamma else system.gamma
        return p._replace(gamma=jnp.asarray(gamma, jnp.float32)), float(gamma)

    def test(params, arm):
        sigma = sigma_inside(params)
        c, gamma = cost_of(arm, sigma)
        ep = averse_run(params, test_starts, test_goals, test_keys, c)
        return {**_rates(ep.success, ep.failed), "gamma": gamma, "sigma_inside": sigma}

    out = {"arms": {}}
    for a_i, arm in enumerate(cfg.arms):
        data = system.initial
        params = system.params0
        t0 = time.perf_counter()
        rows = [{"round": 0, "transitions": int(data.x.shape[0]), "hazard_incidents": 0, "learn_episodes": 0,
                 **test(params, arm), "test_s": time.perf_counter() - t0}]
        if on_round:
            on_round(arm, rows[-1])
        for r in range(1, cfg.rounds + 1):
            k_round = jax.random.fold_in(jax.random.fold_in(k_learn, a_i), r)
            starts, goals = (jnp.asarray(a) for a in system.pairs(cfg.episodes, jax.random.fold_in(k_round, 0)))
            keys = jax.random.split(jax.random.fold_in(k_round, 1), cfg.episodes)
            t0 = time.perf_counter()
            c, _ = cost_of(arm, rows[-1]["sigma_inside"])  # params is the model the last row tested
            if arm == "random":
                ep = random_run(starts, keys)
            elif arm == "explore" and r <= cfg.exploring:
                ep = explore_run(params, starts, goals, keys, c)
            else:
                ep = averse_run(params, starts, goals, keys, c)
            x, u, xn = transitions(ep, cfg.drop_hazard)
            act_s = time.perf_counter() - t0
            sigma = _added_sigma(sigma_fn, params, ep)
            data = Dataset(*(np.concatenate([np.asarray(a), b]) for a, b in zip(data, (x, u, xn))))
            t0 = time.perf_counter()
            sample, validation = refit_data(data, cfg, jax.random.fold_in(k_round, 2), int(system.initial.x.shape[0]))
            params, hist = _fit(system.model, sample, jax.random.fold_in(k_round, 3), system.fit_config,
                                cfg.refit_epochs, init=params, learning_rate=cfg.refit_learning_rate,
                                validation=validation, patience=cfg.refit_patience if validation else None)
            fit_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            rows.append({"round": r, "transitions": int(data.x.shape[0]), "added": int(x.shape[0]),
                         "hazard_incidents": int(np.sum(np.asarray(ep.failed))), "learn_episodes": cfg.episodes,
                         "learn_success_rate": float(np.mean(np.asarray(ep.success))), "added_sigma": sigma,
                         "exploring": arm == "explore" and r <= cfg.exploring, **test(params, arm),
                         "fit_nll": hist["train_nll"][-1], "fit_epochs": hist["epochs"], "act_s": act_s, "fit_s": fit_s,
                         "test_s": time.perf_counter() - t0})
            if on_round:
                on_round(arm, rows[-1])
        out["arms"][arm] = rows
    if cfg.offline:
        t0 = time.perf_counter()
        model, params, n, gamma = system.offline()
        ep = planner_episodes(system._replace(model=model), task)(
            params, test_starts, test_goals, test_keys, task.default_params()._replace(gamma=jnp.float32(gamma)))
        out["offline"] = {"transitions": n, "gamma": gamma, **_rates(ep.success, ep.failed),
                          "seconds": time.perf_counter() - t0}
    out["system"] = {"name": system.name, "gamma": system.gamma, "sigma_inside_first": sigma0,
                     "sigma_cost": sigma_cost, "max_steps": system.max_steps,
                     "initial": int(system.initial.x.shape[0]), "samples": system.planner.samples,
                     "horizon": system.planner.horizon}
    out["config"] = dataclasses.asdict(cfg)
    out["wall_s"] = time.perf_counter() - t_start
    return out


def first_reaching(rows: list[dict], target: float) -> dict | None:
    """The first round whose test success reaches `target` (its row), or None."""
    return next((r for r in rows if r["success_rate"] >= target), None)


def summary(result: dict) -> dict:
    """Per arm: hazard incidents while learning (all rounds), final test success, and the transitions at which
    the test success first reached the offline model's (None: never), with their share of its transitions."""
    off = result.get("offline")
    out = {}
    for arm, rows in result["arms"].items():
        s = {"hazard_incidents": sum(r["hazard_incidents"] for r in rows),
             "final_success_rate": rows[-1]["success_rate"],
             "final_transitions": rows[-1]["transitions"]}
        if off:
            hit = first_reaching(rows, off["success_rate"])
            s["transitions_to_offline_success"] = hit["transitions"] if hit else None
            s["share_of_offline_transitions"] = hit["transitions"] / off["transitions"] if hit else math.nan
        out[arm] = s
    return out
