"""H1 on a system no chapter of the thesis has: a planar two-link arm reaching round a hazard disc.

The arm (`sims.two_link`, MJCF in `sims/assets/two_link.xml`) is stepped by MJX (`sims.MJXWorld`, 0.1 s a
step); the E-MDN (on `ArmEncoding`: the step as a residual of its known structure) is fitted to random
transitions with a *lesion* — no data where the end-effector is within `lesion_radius` of the hazard's centre —
and MPPI plans on the reaching task (`train.experiments.tasks.two_link_task`) with γ > 0 (by default γ = `sigma_cost` / the
model's σ inside the lesion) and with γ = 0 on start/goal pairs whose straight line crosses the hazard. The
hazard is in no cost: the planner meets it only through the model's uncertainty where the data are missing. As in the
push world's H1: success (end-effector within the task's `reach_tol` = 5 cm of the goal's) and hazard
(failure) rates over the episodes, with 95 % Wilson intervals. Optionally a third arm plans γ = 0 on the
true physics (`MJXWorld.forward_model()`): it separates what the task and planner do from what the model does.

The settings (`TwoLinkSetup` defaults) were tuned on 16 episodes, γ's rule checked at 64; what was measured is in
the comments at the numbers. `fmplan two-link` runs it.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from dynamics.checks import INT32_MAX, check_choice, check_positive_int, check_seed
from dynamics.emdn import EMDN, LEGACY
from dynamics.encoding import register_encoding
from mppi import MPPI, MPPIConfig, run_episodes, summarize
from sims import two_link
from sims.mjx_world import collect
from sims.push import Circle
from train.experiments.tasks import two_link_task
from train.fitting.emdn import LEGACY_FIT, FitConfig, check_dataset, fit
from train.io.data import write_json
from train.io.provenance import provenance
from train.logs import bars_enabled, stage
from train.stats import with_intervals

RESULT_FORMAT = "fmplan.two-link-experiment"
RESULT_VERSION = 1
RESULT_FILE = "two_link_h1.json"

ACCURATE_FIT = {"max_epochs": 1000, "patience": 1000, "schedule": "cosine", "batch_size": 100, "beta_nll": 0.5}
"""`train.fitting.emdn.FitConfig` arguments of the most accurate two-link fit measured (issue 18): Adam at 1e-2 cosine-decayed
over 1000 epochs, no early stop (each member's best-validation parameters kept), batch 100, β-NLL 0.5."""

ARM_BASES = ("none", "linear", "physics")
"""`ArmEncoding.basis`: the fixed least-squares part of the step (`arm_basis`)."""


def _broadcast(x, u):
    """x (..., 4), u (..., 2) as float32 with their leading axes broadcast."""
    x, u = jnp.asarray(x, jnp.float32), jnp.asarray(u, jnp.float32)
    lead = jnp.broadcast_shapes(x.shape[:-1], u.shape[:-1])
    return jnp.broadcast_to(x, lead + (4,)), jnp.broadcast_to(u, lead + (2,))


def basis_size(name: str) -> int:
    """k, the number of functions of `arm_basis(name, ...)`."""
    return arm_basis(name, np.zeros(4), np.zeros(2)).shape[-1]


def arm_basis(name: str, x, u):
    """The functions φ(x, u) (..., k) whose least-squares combination `ArmEncoding` takes out of the step.

    "linear": (q̇1, q̇2, τ1, τ2, 1). "physics": the terms in which the arm's step is linear given the elbow
    angle, c = cos q2, s = sin q2: (q̇, τ, c q̇, c τ, c, c² q̇, c² τ, s q̇1², s q̇2², s q̇1 q̇2, 1), 17
    functions (a rigid two-link arm's mass matrix is affine in c, its velocity terms s · products of q̇).
    "none": ().
    """
    x, u = _broadcast(x, u)
    lead = x.shape[:-1]
    qd, one = x[..., 2:], jnp.ones(lead + (1,), jnp.float32)
    if name == "none":
        return jnp.zeros(lead + (0,), jnp.float32)
    if name == "linear":
        return jnp.concatenate([qd, u, one], -1)
    c, s = jnp.cos(x[..., 1:2]), jnp.sin(x[..., 1:2])
    return jnp.concatenate([qd, u, c * qd, c * u, c, c * c * qd, c * c * u, s * qd**2, s * qd[..., :1] * qd[..., 1:],
                            one], -1)


@register_encoding
@dataclass(frozen=True)
class ArmEncoding:
    """The arm's step as a residual of known structure: E-MDN features and output frame (`dynamics.encoding.Encoding`).

    The model predicts what a fixed affine map of the change leaves (unit Jacobian: densities are equal),

        δ = (Δq − dt q̇ − α Δq̇, Δq̇) − W φ(x, u),
        from_local: Δq̇ = δq̇ + (Wφ)q̇,  Δq = δq + (Wφ)q + dt q̇ + α Δq̇,  var Δq = v_q + α² v_q̇,

    φ = `arm_basis(basis, x, u)` and W (k × 4) its least-squares weights on the training data (`fitted`).
    Features: (q1, q2, q̇1, q̇2), then (cos, sin) of each state entry in `trig`, then u; the prior reads the
    raw (q, q̇) (plain dims 0-3, feature entries 0-3).

    dt: s (q̇ dt is taken out of Δq; 0: not).  alpha: s, the share of Δq̇ taken out of Δq (MuJoCo's
    semi-implicit Euler over N substeps: dt (N + 1) / (2N) at a constant acceleration).  trig: state entries
    whose (cos, sin) are added to the features.  basis: `ARM_BASES`.  weights: W, k rows of 4 (() for "none").
    """

    name: ClassVar[str] = "two-link"
    state_dim: ClassVar[int] = 4
    action_dim: ClassVar[int] = 2
    angle_dims: ClassVar[tuple[int, ...]] = ()
    plain_dims: ClassVar[tuple[int, ...]] = (0, 1, 2, 3)

    dt: float = 0.1
    alpha: float = 0.055
    trig: tuple[int, ...] = ()
    basis: str = "none"
    weights: tuple[tuple[float, ...], ...] = ()

    def __post_init__(self):
        object.__setattr__(self, "trig", tuple(int(d) for d in self.trig))
        object.__setattr__(self, "weights", tuple(tuple(float(w) for w in row) for row in self.weights))
        if not all(0 <= d < 4 for d in self.trig) or len(set(self.trig)) != len(self.trig):
            raise ValueError(f"trig must be distinct state entries in [0, 4), got {self.trig}")
        for name in ("dt", "alpha"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be >= 0 and finite, got {v}")
        check_choice("basis", self.basis, ARM_BASES)
        k = basis_size(self.basis)
        if self.weights and (len(self.weights) != k or any(len(r) != 4 for r in self.weights)):
            raise ValueError(f"weights must be {k} rows of 4 for basis {self.basis!r}, got {len(self.weights)} rows")
        if k and not self.weights:
            raise ValueError(f"basis {self.basis!r} needs its weights: build it with ArmEncoding.fitted(data, ...)")
        if not np.all(np.isfinite(np.asarray(self.weights, np.float64))):
            raise ValueError("weights must be finite")

    @classmethod
    def fitted(cls, data, ridge: float = 1e-6, **kw) -> "ArmEncoding":
        """The encoding with W fitted by ridge least squares (float64, ridge × mean diag of ΦᵀΦ) to the shear
        target of `data` (a `Dataset`: x (n, 4), u (n, 2), x_next (n, 4)).

        Refuses (ValueError) data of other shapes, non-finite data, a negative or non-finite ridge, and a basis
        the data cannot determine: fewer rows than its k functions, or Φ (n, k) of rank < k (e.g. a torque
        that never varies, a copy of the constant term).
        """
        kw.pop("weights", None)
        enc = cls(**{**kw, "basis": "none"})
        if not (np.isfinite(ridge) and ridge >= 0):
            raise ValueError(f"ridge must be >= 0 and finite, got {ridge}")

        x, u, xn = check_dataset(data, 4, 2)  # float32 (n, 4), (n, 2), (n, 4), finite, n >= 1
        basis = kw.get("basis", "none")
        k = basis_size(basis)
        if k == 0:
            return enc
        if len(x) < k:
            raise ValueError(f"basis {basis!r} has {k} functions: it needs at least {k} transitions, got {len(x)}")
        y = np.asarray(enc.to_local(x, u, xn - x), np.float64)
        phi = np.asarray(arm_basis(basis, x, u), np.float64)
        rank = np.linalg.matrix_rank(phi)
        if rank < k:
            raise ValueError(f"the data do not determine basis {basis!r}: its {k} functions have rank {rank} "
                             "on them (an input that never varies?)")
        g = phi.T @ phi
        w = np.linalg.solve(g + ridge * np.mean(np.diag(g)) * np.eye(len(g)), phi.T @ y)
        return cls(**{**kw, "weights": tuple(map(tuple, w))})

    @property
    def feature_dim(self) -> int:
        return 6 + 2 * len(self.trig)

    def features(self, x, u):
        x, u = _broadcast(x, u)
        t = x[..., list(self.trig)]
        return jnp.concatenate([x, jnp.cos(t), jnp.sin(t), u], -1)

    def feature_index(self, dims):
        return tuple(int(d) for d in dims)

    def delta(self, x, x_next):
        return jnp.asarray(x_next) - jnp.asarray(x)

    def compose(self, x, delta):
        return jnp.asarray(x) + jnp.asarray(delta)

    def _fixed(self, x, u):
        """W φ(x, u) (..., 4); zeros without a basis."""
        if not self.weights:
            return 0.0
        return arm_basis(self.basis, x, u) @ jnp.asarray(self.weights, jnp.float32)

    def to_local(self, x, u, delta):
        d = jnp.asarray(delta)
        dq = d[..., :2] - self.dt * jnp.asarray(x)[..., 2:] - self.alpha * d[..., 2:]
        return jnp.concatenate([dq, d[..., 2:]], -1) - self._fixed(x, u)

    def from_local(self, x, u, local, var):
        local, var = jnp.asarray(local) + self._fixed(x, u), jnp.asarray(var)
        dq = local[..., :2] + self.dt * jnp.asarray(x)[..., 2:] + self.alpha * local[..., 2:]
        vq = var[..., :2] + self.alpha**2 * var[..., 2:]
        return jnp.concatenate([dq, local[..., 2:]], -1), jnp.concatenate([vq, var[..., 2:]], -1)

    def to_dict(self) -> dict:
        return {"dt": self.dt, "alpha": self.alpha, "trig": list(self.trig), "basis": self.basis,
                "weights": [list(r) for r in self.weights]}


ACCURATE_ENCODING = {"trig": (1,), "basis": "linear"}
"""`ArmEncoding.fitted` arguments of the most accurate two-link E-MDN measured that keeps a wide lesion contrast
(issue 18; `accurate_emdn`): q̇ dt and 0.055 Δq̇ out of Δq, a least-squares map of (q̇, τ, 1) out of the step, and
(cos q2, sin q2) among the features. With `ACCURATE_FIT`, seed 0: tip error 0.037 mm (the GP's 0.135 mm), NLL
−27.5 (−21.0), σ inside/outside 23 but σ inside 0.0027 rad, 7× below `ACCURATE_FIT`'s alone, so H1 sets γ from
each fit's σ (`TwoLinkSetup.sigma_cost`). `TwoLinkSetup`'s default (encoding "arm"); benchmarks/RESULTS.md,
"Two-link candidates, sixth session"."""


def accurate_emdn(data, **encoding):
    """`EMDN(4, 2)` on the arm's `ArmEncoding`, fitted to `data` (a `Dataset`) with `ACCURATE_ENCODING` (or the
    given arguments); fit it with `FitConfig(**ACCURATE_FIT)`."""
    return EMDN(4, 2, encoding=ArmEncoding.fitted(data, **(encoding or ACCURATE_ENCODING)), **LEGACY)


# The planner, tuned on 16 episodes: horizon 10 (1 s) and 15 gave the same rates at γ = 800 on four seeds (hazard
# 0/16 each; success 13, 16, 15-16, 16 of 16), so the cheaper 10; 256 samples, noise 1.0 N·m or λ = 10 were no
# better at γ = 600-1000 (more time-outs).
PLANNER = MPPIConfig(samples=128, horizon=10, iterations=3, noise_std=1.5, temperature=1.0)


@dataclass(frozen=True)
class TwoLinkSetup:
    """Sizes and settings of the two-link H1 (SI units: m, rad, s, N·m).

    Args:
      episodes: start/goal pairs (each arm runs all of them).
      max_steps: decisions per episode, 0.1 s each (60: 6 s; a successful reach takes 1.5-2.5 s).
      pair_radius: m, starts and goals lie on this circle round the hazard's centre, opposite each other.
      lesion_radius: m, no training data where the end-effector is this close to the hazard's centre
        (hazard radius 0.15 m < lesion_radius < pair_radius).
      n_data: random lesion-free transitions (states from `sims.two_link.sample_states`, torques uniform in
        ±3 N·m).
      encoding: the E-MDN's output frame. "arm" (default): `ArmEncoding` with `ACCURATE_ENCODING` (the step as a
        residual of q̇ dt, 0.055 Δq̇ and a least-squares map of (q̇, τ, 1); (cos q2, sin q2) among the features),
        fitted with `ACCURATE_FIT`'s schedule; "none": plain `EMDN(4, 2)` at `FitConfig`'s defaults (the model
        before issue 18: `encoding="none", fit_epochs=300, gamma=800`).
      fit_epochs: cap on the E-MDN's training epochs (`fit_config`).
      prior_dims: the state entries the E-MDN's randomized prior sees (`EMDN.prior_dims`). None (default):
        EMDN's default, every non-angle entry (here all four), whose additive basis finds the lesion's pair
        (q1, q2) in the data itself.
      gamma: the uncertainty weight γ of the averse arm, cost per rad of σ per step (σ = √(Σ epistemic
        variance of the predicted q1, q2)). None (default): `sigma_cost` / σ̄, σ̄ the fitted model's mean σ
        inside the lesion (`resolve_gamma`).
      sigma_cost: γσ̄, the uncertainty cost of a step inside the lesion, when `gamma` is None.
      planner: the MPPI settings (`PLANNER`).
      physics_arm: also run γ = 0 on the true physics model (costs ~3× an E-MDN arm).
      seed: the one seed of data, fit, pairs and episodes.
    """

    episodes: int = 64
    max_steps: int = 60
    pair_radius: float = 0.35
    lesion_radius: float = 0.3
    n_data: int = 4000
    # issue 18: the plain EMDN(4, 2), 300 epochs at FitConfig's defaults, gave a held-out tip error of 0.72-0.83 mm
    # (the GP 0.135 mm); "arm" with ACCURATE_FIT (1000 cosine epochs, batch 100, β-NLL 0.5) 0.037-0.039 mm on seeds
    # 0-1, NLL -27.5 against the GP's -21.0, σ inside/outside 14-23 (benchmarks/RESULTS.md, "Two-link candidates")
    encoding: str = "arm"
    fit_epochs: int = 1000
    # EMDN(4, 2)'s default prior (the additive basis: a 4-D RBF plus the 25 × 25 spline over the pair whose data
    # have a hole, here (q1, q2)): σ inside/outside the lesion 12.4, 10.1, 8.8, 12.0 on seeds 0-3. The 4-D RBF
    # alone gave 0.95-1.2 (and γ = 0, 40, 200 the same 31 % success / 69 % hazard); prior_dims=(0, 1), the
    # spline over (q1, q2) alone, 11, 5.8, 6.6, 8.7 (40 nodes a dim: 30, but a sharper σ edge, more hazards).
    prior_dims: tuple[int, ...] | None = None
    # γσ has to outweigh the tip cost 20·d² (5 a step at d = 0.5 m). The plain model's σ inside the lesion was
    # 0.008-0.016 rad seed to seed, and γ = 800 (γσ̄ 6-13) kept it out of the hazard on seeds 0-3; the arm model's
    # σ̄ is 0.0016-0.0027 rad and moves more with the seed, so no fixed γ serves seeds 0-2. In units of σ̄, at 64
    # episodes: γσ̄ = 9 let 10.9 % into the hazard on seed 2 (16 episodes had shown none), 11 gave success / hazard
    # 76.6 / 0, 100 / 0 and 90.6 / 3.1 % on seeds 0 / 1 / 2, within the intervals of the plain model at γ = 800
    # (78.1 / 0, 100 / 0, 96.9 / 1.6); 14 kept seed 2 out (87.5 / 0) but timed out 38 % on seed 0 (16 episodes).
    # Measured in benchmarks/RESULTS.md ("The two-link default, seventh session").
    gamma: float | None = None
    sigma_cost: float = 11.0
    planner: MPPIConfig = PLANNER
    physics_arm: bool = False
    seed: int = 0

    def __post_init__(self):
        for name in ("episodes", "max_steps", "n_data", "fit_epochs"):
            check_positive_int(name, getattr(self, name), INT32_MAX, numpy=False)
        object.__setattr__(self, "seed", check_seed("seed", self.seed))
        if not 0 < two_link.HAZARD.radius < self.lesion_radius < self.pair_radius:
            raise ValueError(f"need hazard radius < lesion_radius < pair_radius, got {two_link.HAZARD.radius}, "
                             f"{self.lesion_radius}, {self.pair_radius}")
        far = float(np.hypot(*two_link.HAZARD.center)) + self.pair_radius
        if far > sum(two_link.LINK_LENGTHS):
            raise ValueError(f"pair_radius {self.pair_radius} puts goals out of reach ({far:.2f} m > "
                             f"{sum(two_link.LINK_LENGTHS)} m)")
        if self.gamma is not None and not (np.isfinite(self.gamma) and self.gamma >= 0):
            raise ValueError(f"gamma must be >= 0 and finite (or None: sigma_cost / σ inside the lesion), got {self.gamma}")
        if not (np.isfinite(self.sigma_cost) and self.sigma_cost > 0):
            raise ValueError(f"sigma_cost must be > 0 and finite, got {self.sigma_cost}")
        check_choice("encoding", self.encoding, ("arm", "none"))
        if not isinstance(self.planner, MPPIConfig):
            raise ValueError(f"planner must be an MPPIConfig, got {type(self.planner).__name__}")
        if self.prior_dims is not None:
            object.__setattr__(self, "prior_dims", tuple(int(d) for d in self.prior_dims))

            EMDN(4, 2, **{**LEGACY, "prior_dims": self.prior_dims})  # the model's own check (state (q, q̇): 4, τ: 2)

    @classmethod
    def quick(cls, **kw) -> "TwoLinkSetup":
        """16 episodes (the tuning size) on the full-size data and model: ~2 min on 2 shared cores."""
        return cls(**{"episodes": 16, **kw})

    def replace(self, **kw) -> "TwoLinkSetup":
        return replace(self, **kw)

    def fit_config(self, progress: bool = False):
        """The E-MDN's `train.fitting.emdn.FitConfig`: "arm": `ACCURATE_FIT` over `fit_epochs` epochs (cosine decay, no
        early stop); "none": at most `fit_epochs` epochs; both with `train.fitting.emdn.LEGACY_FIT`, every other setting
        the default."""
        if self.encoding == "arm":
            return FitConfig(**{**LEGACY_FIT, **ACCURATE_FIT, "max_epochs": self.fit_epochs,
                                "patience": self.fit_epochs}, progress=progress)
        return FitConfig(max_epochs=self.fit_epochs, progress=progress, **LEGACY_FIT)


def lesion(setup: TwoLinkSetup) -> Circle:
    """The end-effector disc (m) left out of the training data, round the hazard."""
    return Circle(two_link.HAZARD.center, setup.lesion_radius)


def crossing_pairs(setup: TwoLinkSetup, key) -> tuple[np.ndarray, np.ndarray]:
    """Start and goal states (E, 4) at rest whose end-effectors' straight line crosses the hazard's centre.

    The end-effectors are at c + r(cos φ, sin φ) and c − r(cos φ, sin φ), c the hazard's centre and r the
    `pair_radius` (m), φ uniform in [π/4, 3π/4] and, every other episode, that plus π (so that starts lie
    on either side and the arm has to pass on either side); joint angles by inverse kinematics, elbow +1.
    """
    c = np.asarray(two_link.HAZARD.center)
    phi = np.asarray(jax.random.uniform(key, (setup.episodes,), minval=0.25 * np.pi, maxval=0.75 * np.pi))
    phi = phi + np.pi * (np.arange(setup.episodes) % 2)
    d = setup.pair_radius * np.stack([np.cos(phi), np.sin(phi)], -1)
    q_start = np.asarray(two_link.inverse_kinematics(c + d))
    q_goal = np.asarray(two_link.inverse_kinematics(c - d))
    zeros = np.zeros_like(q_start)
    return (np.concatenate([q_start, zeros], -1).astype(np.float32),
            np.concatenate([q_goal, zeros], -1).astype(np.float32))


def collect_data(setup: TwoLinkSetup, key, world=None):
    """`setup.n_data` random transitions of the arm, none with the end-effector in the lesion: a `Dataset`."""
    world = two_link.two_link_world() if world is None else world
    return collect(world, key, setup.n_data, sampler=two_link.sample_states, lesions=[lesion(setup)],
                   lesion_features=two_link.end_effector)


def fit_model(setup: TwoLinkSetup, key, progress: bool = False):
    """Lesioned data and the E-MDN fitted to them: (world, data, model, params, history).

    The model is `EMDN(4, 2, **LEGACY)` (with `prior_dims=setup.prior_dims` where given), on `ArmEncoding.fitted(data,
    **ACCURATE_ENCODING)` for `setup.encoding` "arm", every other argument its default, fitted with
    `setup.fit_config()`; history is `train.fitting.emdn.fit`'s (its "seconds" the fit's wall time).
    """
    world = two_link.two_link_world()
    k_data, k_fit = jax.random.split(key)
    with stage(f"collect {setup.n_data} random arm transitions outside the lesion", "train.experiments"):
        data = collect_data(setup, k_data, world)
    kw = dict(LEGACY) if setup.prior_dims is None else {**LEGACY, "prior_dims": setup.prior_dims}
    if setup.encoding == "arm":
        kw["encoding"] = ArmEncoding.fitted(data, **ACCURATE_ENCODING)
    model = EMDN(world.state_dim, world.action_dim, **kw)
    with stage(f"fit the arm's E-MDN ({setup.fit_epochs} epochs at most)", "train.experiments") as info:
        params, history = fit(model, data, k_fit, setup.fit_config(progress))
        info["epochs"] = history.get("epochs")
    return world, data, model, params, history


def lesion_contrast(model_fn, setup: TwoLinkSetup, key, n: int = 4096) -> dict:
    """The model's epistemic σ (rad) inside the lesion and outside it, and their ratio.

    σ = √(Σ epistemic variance of the predicted q1, q2) (the task's σ), averaged over n random states
    (`sims.two_link.sample_states`) and torques, split by whether the end-effector is in the lesion.
    Returns {"inside", "outside", "ratio", "n_inside", "n_outside"}.
    """
    kx, ku = jax.random.split(key)
    x = two_link.sample_states(kx, n)
    u = jax.random.uniform(ku, (n, 2), minval=-3.0, maxval=3.0)
    sigma = np.sqrt(np.asarray(model_fn(x, u).epistemic)[:, :2].sum(-1))
    inside = np.asarray(lesion(setup).contains(two_link.end_effector(x)))
    out = {"inside": float(sigma[inside].mean()), "outside": float(sigma[~inside].mean())}
    out["ratio"] = out["inside"] / out["outside"] if out["outside"] > 0 else float("nan")
    out.update(n_inside=int(inside.sum()), n_outside=int((~inside).sum()))
    return out


def resolve_gamma(setup: TwoLinkSetup, model_fn, key) -> tuple[float, dict]:
    """The averse arm's γ and the model's `lesion_contrast` (scored with `key`): `setup.gamma` where set, else
    γ = `setup.sigma_cost` / σ̄, σ̄ the mean epistemic σ (rad) inside the lesion, so that a step inside the
    lesion costs `sigma_cost` whatever the fit's σ scale (the experiment knows where its data are missing)."""
    contrast = lesion_contrast(model_fn, setup, key)
    if setup.gamma is not None:
        return float(setup.gamma), contrast
    inside = contrast["inside"]
    if not (np.isfinite(inside) and inside > 0):
        raise ValueError(f"cannot set γ = sigma_cost / σ inside the lesion: σ inside is {inside} (no state fell in "
                         "the lesion, or the model has no epistemic spread there); give gamma")
    return float(setup.sigma_cost / inside), contrast


def held_out(setup: TwoLinkSetup, world, key, n: int = 1000):
    """n transitions of the arm from `sims.two_link.sample_states` outside the lesion (a `Dataset`): the held-out
    data of `one_step_error` and benchmarks/push_accuracy.py."""
    return collect(world, key, n, sampler=two_link.sample_states, lesions=[lesion(setup)],
                   lesion_features=two_link.end_effector)


def one_step_error(model_fn, world, setup: TwoLinkSetup, key, n: int = 1000) -> dict:
    """How well the model's mean predicts one step (0.1 s) of the arm, on n held-out lesion-free transitions.

    Returns {"tip_error_m": mean ‖p(x̂') − p(x')‖ of the end-effector (m), "tip_travel_m": mean ‖p(x') − p(x)‖
    over the same steps (m), "test_transitions": n}.
    """
    test = held_out(setup, world, key, n)
    tip = two_link.end_effector
    pred = model_fn(test.x, test.u).mean
    return {"tip_error_m": float(jnp.mean(jnp.linalg.norm(tip(pred) - tip(test.x_next), axis=-1))),
            "tip_travel_m": float(jnp.mean(jnp.linalg.norm(tip(test.x_next) - tip(test.x), axis=-1))),
            "test_transitions": int(n)}


def run_arm(setup: TwoLinkSetup, world, model_fn, starts, goals, key, gamma: float, planner: MPPI | None = None):
    """Closed-loop episodes of MPPI on `model_fn` with uncertainty weight `gamma`, the world being the
    reality: an `mppi.runner.EpisodeResult`. Pass `planner` to reuse one (and its compiled episodes)."""
    task = two_link_task(gamma=float(gamma))
    planner = MPPI(model_fn, task, setup.planner) if planner is None else planner
    cost = planner.task.default_params()._replace(gamma=jnp.asarray(gamma, jnp.float32))
    return run_episodes(world.step, planner, starts, goals, key, setup.max_steps, cost=cost, measure_planning=False,
                        log=logging.getLogger("train.experiments").info)


def _stats(label: str, gamma: float, res) -> dict:
    detail = {"success": np.asarray(res.success).tolist(), "failed": np.asarray(res.failed).tolist(),
              "steps": np.asarray(res.steps).tolist()}
    return {"label": label, "gamma": float(gamma)} | with_intervals(summarize(res)) | {"episodes_detail": detail}


def h1(setup: TwoLinkSetup = TwoLinkSetup(), out: str | Path | None = None, key=None) -> dict:
    """H1 on the two-link arm: MPPI with γ (`resolve_gamma`: `setup.gamma`, or `setup.sigma_cost` / σ inside the
    lesion) against γ = 0 on pairs across the hazard.

    Returns a JSON-able dict: "setup", "model" (E-MDN arguments, data size, fit epochs and seconds), "gamma" (the
    averse arm's) and "gamma_rule", "task",
    "arms" ({"averse", "no_uncertainty_cost"[, "physics_no_uncertainty_cost"]}: each with success_rate,
    failure_rate (the hazard), timeout_rate, their *_ci95 Wilson intervals, steps_success_mean (steps to
    goal, 0.1 s each), the per-episode outcomes), "hazard_reduction" (γ = 0's hazard rate minus γ > 0's),
    "lesion_contrast" (`lesion_contrast`), "one_step" (`one_step_error`), "wall_s". Given `out`, also
    writes `out/two_link_h1.json`.
    """
    t0 = time.perf_counter()
    key = jax.random.key(setup.seed) if key is None else key
    k_model, k_pairs, k_ep, k_eval = (jax.random.fold_in(key, i) for i in range(4))
    world, data, model, params, history = fit_model(setup, k_model, progress=bars_enabled("train.experiments"))
    f = model.bind(params)
    gamma, contrast = resolve_gamma(setup, f, k_eval)
    starts, goals = crossing_pairs(setup, k_pairs)
    task = two_link_task(gamma=gamma)
    planner = MPPI(f, task, setup.planner)  # both arms: one compiled batch, γ is traced
    runs = [("averse", f"MPPI on the E-MDN, γ = {gamma:.4g}", gamma, f, planner),
            ("no_uncertainty_cost", "MPPI on the E-MDN, γ = 0", 0.0, f, planner)]
    if setup.physics_arm:
        runs.append(("physics_no_uncertainty_cost", "MPPI on the true physics, γ = 0", 0.0, world.forward_model(),
                     None))
    arms = {}
    for name, label, g, model_fn, plan in runs:
        with stage(f"{label}: {setup.episodes} episodes of {setup.max_steps} steps at most", "train.experiments") as info:
            arms[name] = _stats(label, g, run_arm(setup, world, model_fn, starts, goals, k_ep, g, plan))
            info["success"] = f"{arms[name]['success_rate']:.0%}"

    result = {
        "format": RESULT_FORMAT, "version": RESULT_VERSION, "experiment": "two-link h1", "setup": asdict(setup),
        "provenance": provenance(setup.seed),
        "model": {"kind": "emdn", "config": model.config_dict(), "n_data": int(data.x.shape[0]),
                  "fit": asdict(setup.fit_config()), "fit_s": float(history["seconds"]),
                  "epochs": int(history["epochs"])},
        "gamma": gamma,
        "gamma_rule": "setup.gamma" if setup.gamma is not None else
                      f"sigma_cost / σ inside the lesion = {setup.sigma_cost:g} / {contrast['inside']:.4g} rad",
        "task": {k: getattr(task, k) for k in ("w_tip", "w_vel", "r", "w_terminal", "reach_tol", "uncertainty",
                                               "uncertainty_dims")},
        "arms": arms,
        "hazard_reduction": arms["no_uncertainty_cost"]["failure_rate"] - arms["averse"]["failure_rate"],
        "lesion_contrast": contrast,
        "one_step": one_step_error(f, world, setup, jax.random.fold_in(k_eval, 1)),
    }
    result["wall_s"] = time.perf_counter() - t0
    if out is not None:
        write_json(Path(out) / RESULT_FILE, result)
    return result
