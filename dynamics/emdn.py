"""Ensemble of mixture density networks (E-MDN): a forward model p(x_{t+1} | x_t, u_t) with uncertainty.

Thesis Section 3.2.1 (Arruda et al.): each of M members is an MDN (Bishop) whose outputs are the K
mixture weights (softmax), means and diagonal standard deviations (bounded exp) of eq. 3.2; the
ensemble is the uniform mixture of eq. 3.3, summarised by μ* (eq. 3.4) and σ*² (eq. 3.5).

Encoding (see `dynamics.encoding`): by default (`StateCoding`) the input is (x, u) with every angle as
(cos, sin), normalised by the training data's mean/std, and the output is the normalised state *change* Δ,
angle changes wrapped. An `Encoding` passed as `encoding` replaces both: its own features, and an output
frame δ = Rᵀ(x, u) Δ (R orthogonal). Each member's mixture is then over δ; in the world frame its component k
is N(R μ_k, R diag(σ_k²) Rᵀ), whose mixture gives the member's mean and the diagonal of its covariance, and
eqs. 3.4–3.5 combine the members' world-frame moments, so the epistemic part is the spread of the members'
world-frame means.

The member's mean (residual "linear", the default): a least-squares affine map of the normalised features,
fitted in closed form before training, plus the network's output times the std of what that map leaves
(`linear_residual`): t̂ = [h, 1] A + s ⊙ f_θ(h), σ = s ⊙ σ_θ(h). A smooth system's small step is mostly
linear in (x, u), and the network then spends its capacity, and its σ bounds, on the rest.

Where-data-is-missing uncertainty: a *randomized prior function* (Osband et al. 2018) over the prior
dims p of the state (default: every entry, an angle by its wrapped value; with an `Encoding`, its non-angle
entries, e.g. the push world's position). Member m's
component means get the extra term β·g_m(p), in units of the data's output std, with

    g_m(p) = b(p)ᵀ (W_m + L_m),   W_m ~ N(0, I) a random prior (J × dx),
    L_m = −(BᵀB + λI)⁻¹ Bᵀ(B W_m + ε_m),

b(p) a fixed basis of J functions of p with Σ_j b_j(p)² = 1, B the n × J basis matrix at the training
positions and ε_m = 0 (or ~ N(0, λ) with `prior_perturb`: then g_m is an exact posterior sample of the
Bayesian linear model g = bᵀw, w ~ N(0, I), observed as 0 with noise variance λ at the data). So g_m is
≈ 0 near the data and keeps its unit prior spread where there are none, and the members' means disagree
by ≈ β output stds inside a lesion. `condition_prior` solves L in closed form, once, before training.
The members' W_m are drawn centred (`prior_centred`, the default): Σ_m g_m = 0, so the ensemble mean is the
networks' and the prior only spreads the members, also where its conditioning leaves a residual between the
data (the box's edge, a lesion's rim), which would otherwise bias the mean.

Bases (`prior_basis`, default "auto": "spline" for at most `MAX_SPLINE_DIMS` prior dims, "additive" beyond):
"spline" — tensor cubic B-splines on a grid of `prior_nodes` per dim spanning the training positions
(prior_nodes^P nodes: the push world's 25² = 625); "rbf" — `rbf_centres` Gaussian bumps on a scrambled
Halton set over the data's box, of width ℓ = rbf_width · J^(−1/P) box sides (`EMDN._rbf_basis`), whose
size does not grow with P; "additive" — the rbf basis plus a 2-D spline of prior_nodes² nodes over the pair
of prior dims in whose projection the data leave the largest hole (`hole_pair`, chosen when the
normalisation is set; the spline is off where no pair has a hole of `HOLE_FRACTION` of its cells), so
g = g_rbf + g_pair: the rbf sees a lesion that is round in all P dims, the pair spline one that is narrow in
two dims and spans the others (the two-link arm's disc of end-effector positions: a tube in the joint angles
at every velocity, which J < n bumps over all P dims cannot resolve); "fourier" — `fourier_features` random Fourier features of lengthscale
`prior_lengthscale` (a global basis); "none" — the plain ensemble of the thesis. The local bases keep a
lesion's functions untouched by the data around it.

flax API: linen. Members are stacked by `jax.vmap` over `init`/`apply` with an explicit params
pytree, which gives one fused call over the member axis (the first layer becomes one GEMM over all
members, later layers batched GEMMs), serialises with `flax.serialization`, and keeps `predict`
a pure function of (params, x, u). nnx would need split/merge around every vmap for the same result.
"""

# Measured (benchmarks/train_emdn.py, benchmarks/emdn_lesion.py, benchmarks/model_zoo.py; figures in
# benchmarks/RESULTS.md). The defaults since issue 25 (SiLU, residual "linear", rbf_centres 128, rbf_width 0.2,
# prior_ridge 1e-4, prior_centred, angles in the prior) were set on the model zoo; the points below are older
# (`LEGACY`'s settings):
# - A plain deep ensemble whose data do not depend on position is as unsure inside a lesion as outside:
#   inside/outside epistemic σ ≈ 1.0 on 2500 MJX pushes around a lesion of radius 1.5 m.
# - Fitting the head L by Adam jointly with the networks (Osband's recipe) instead of in closed form, on
#   the same data (K = 1): the head stayed far from the optimum, the outside σ doubled (0.63 vs 0.33) and
#   the validation NLL was 1.8 nats worse than the plain ensemble's.
# - With the closed-form head, 256 random Fourier features gave a ratio of only 1.2 (a global basis lets
#   the data around a lesion predict the prior inside it); the local spline gives ≈ 3–4 on the push world.
# - On 3-, 4-, 6-D synthetic systems (2500 transitions, a ball lesion of 10 % of the volume) a spline over
#   two of the dims gives 1.2, 0.94, 0.82 (the lesion's projection has data), the plain ensemble 1.07,
#   0.96, 0.83; see RESULTS.md for the rbf figures that set rbf_centres and rbf_width.
# - Two-link arm (4-D state, a lesion that is a tube in (q1, q2)): rbf 1.2, a spline over every pair of dims
#   added to the rbf 1.2 (16 nodes a dim) and 2.0 (25 nodes: J = 4774 > n, the prior no longer vanishes
#   between the data: 12 mm one-step error); the data's hole pair (additive) 12.4, as a spline over (q1, q2).

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from scipy.stats import qmc

from dynamics import layers
from dynamics.checks import check_bool, check_choice, check_finite, check_int, check_last_dim, check_real
from dynamics.compile import cached
from dynamics.encoding import Encoding, Normaliser, StateCoding, encoding_to_dict, resolve_encoding, wrap_angle
from dynamics.protocol import ForwardModel, Prediction


class MemberOutput(NamedTuple):
    """Raw mixture parameters of the members in normalised output units (of the encoding's output frame).

    logits: (M, ..., K)   unnormalised log mixture weights
    mu:     (M, ..., K, dy) component means
    sigma:  (M, ..., K, dy) component standard deviations (> 0)
    """

    logits: Array
    mu: Array
    sigma: Array


ACTIVATIONS = {"tanh": jnp.tanh, "silu": jax.nn.silu}
"""`EMDN.activation`: the hidden layers' non-linearity."""

RESIDUALS = ("none", "linear")
"""`EMDN.residual`: what the networks' output is added to (`EMDN.with_normalisation`)."""

RESIDUAL_RIDGE = 1e-6
"""Ridge of the least-squares linear part, relative to the mean diagonal of its Gram matrix."""


class _MLP(nn.Module):
    """One member's trunk: hidden layers (tanh or SiLU), then a linear layer with K·(1 + 2·dy) outputs."""

    hidden: tuple[int, ...]
    components: int
    out_dim: int
    activation: str = "tanh"

    @nn.compact
    def __call__(self, h):
        act = ACTIVATIONS[self.activation]
        for width in self.hidden:
            h = act(nn.Dense(width, dot_general=layers.dot_general)(h))
        k, d = self.components, self.out_dim
        out = nn.Dense(k * (1 + 2 * d))(h)
        logits = out[..., :k]
        mu = out[..., k : k + k * d].reshape(out.shape[:-1] + (k, d))
        raw_sigma = out[..., k + k * d :].reshape(out.shape[:-1] + (k, d))
        return logits, mu, raw_sigma


def _jit_method(model: "EMDN", name: str, *args):
    """Call model.<name>(*args) compiled: one `jax.jit` per (model, name) in `dynamics.compile`."""
    return cached(model, name, lambda: jax.jit(getattr(model, name)))(*args)


PRIOR_BASES = ("spline", "rbf", "additive", "fourier", "none")
"""The explicit choices of `EMDN.prior_basis`; the default "auto" picks one of them (see `EMDN`)."""

MAX_SPLINE_DIMS = 2
"""Most prior dims for which "auto" picks the tensor spline (25^P nodes; 25^3 is too many for the J × J solve)."""


LEGACY = {"activation": "tanh", "residual": "none", "rbf_centres": 1024, "rbf_width": 0.35, "prior_ridge": 1e-3,
          "prior_centred": False}
"""`EMDN`'s defaults before issue 25 changed them, with which the push and two-link experiments were measured
(they pass these; benchmarks/RESULTS.md "A forward model for any system"), and which a checkpoint written
before the fields "activation" and "residual" existed has."""

AUTO_BASIS = "additive"
"""What "auto" picks beyond `MAX_SPLINE_DIMS` prior dims."""

HOLE_FRACTION = 0.01
"""The additive basis's pair spline is on where the data leave at least this share of a pair's cells empty
(beyond the share a uniform spread would leave by chance)."""


def hole_pair(z: Array, cells: int) -> tuple[Array, Array]:
    """The pair of dims in whose 2-D projection the data leave the largest hole.

    Args:
      z: (n, P) positions in their box [0, 1]^P, P >= 2.
      cells: cells per dim of the grid the projections are counted on; fewer where the data are too few for
        ~8 points a cell (g = clip(floor(√(n / 8)), 2, cells)).

    Returns:
      (pair (2,) int32, hole ()): the pair (i, j) with the largest excess empty share, and that share,
      hole = (empty cells / g²) − exp(−n / g²) (the second term: the share a uniform spread of n points leaves
      empty by chance).
    """
    n, P = z.shape
    g = int(min(cells, max(2, math.isqrt(n // 8))))
    c = jnp.clip(jnp.floor(z * g).astype(jnp.int32), 0, g - 1)
    pairs = list(itertools.combinations(range(P), 2))
    empty = jnp.stack([jnp.mean(jnp.zeros((g * g,), jnp.int32).at[c[:, i] * g + c[:, j]].add(1) == 0)
                       for i, j in pairs])
    best = jnp.argmax(empty)
    return jnp.asarray(pairs, jnp.int32)[best], empty[best] - math.exp(-n / g**2)


def _tensor_spline(t: Array, n: int) -> tuple[Array, Array]:
    """Tensor cubic B-spline weights at grid coordinates t: (..., P) (node i at t = i) of an n^P grid.

    Returns (w (..., 4^P), node (..., 4^P)): the non-zero weights, divided by their root sum of squares (a
    prior Σ_j w_j W_j, W ~ N(0, 1), has unit variance on the grid; off it the weights fall to zero), and their
    flat node indices.
    """
    i = jnp.floor(t)
    f = t - i
    w1 = jnp.stack([(1 - f) ** 3, 3 * f**3 - 6 * f**2 + 4, -3 * f**3 + 3 * f**2 + 3 * f + 1, f**3], -1) / 6.0
    nodes = i[..., None].astype(jnp.int32) + jnp.arange(-1, 3)  # (..., P, 4)
    w1 = jnp.where((nodes >= 0) & (nodes < n), w1, 0.0)
    nodes = jnp.clip(nodes, 0, n - 1)
    w, flat = w1[..., 0, :], nodes[..., 0, :]
    for d in range(1, t.shape[-1]):  # tensor product over the P dims (static, small)
        # explicit sizes, not -1: a batch of no queries (0, ...) has no size to infer from
        w = (w[..., :, None] * w1[..., d, None, :]).reshape(w.shape[:-1] + (w.shape[-1] * w1.shape[-1],))
        flat = (flat[..., :, None] * n + nodes[..., d, None, :]).reshape(
            flat.shape[:-1] + (flat.shape[-1] * nodes.shape[-1],))
    return w * jax.lax.rsqrt(jnp.sum(w**2, axis=-1, keepdims=True) + 1e-12), flat


@functools.lru_cache(maxsize=16)
def _halton_centres(n: int, dim: int) -> np.ndarray:
    """n points of a scrambled Halton sequence in [0, 1]^dim, float32 (n, dim); fixed seed, so always the same."""
    return qmc.Halton(dim, scramble=True, seed=0).random(n).astype(np.float32)


def linear_residual(h: Array, t: Array) -> dict:
    """The least-squares affine map of normalised features to normalised targets, and what it leaves.

    Args:
      h: (n, F) normalised features; t: (n, dy) normalised targets.

    Returns:
      {"linear": A (F + 1, dy), "res_std": s (dy,)}: A = argmin |[h, 1] A − t|² + ρ |A|², ρ = `RESIDUAL_RIDGE` ×
      the mean diagonal of the Gram matrix, solved by Cholesky; s the standard deviation of the residual
      t − [h, 1] A per output (floored at 1e-3: a target the map explains exactly keeps a scale to learn in).
    """
    a = jnp.concatenate([h, jnp.ones(h.shape[:-1] + (1,), h.dtype)], -1)
    g = a.T @ a
    g = g + RESIDUAL_RIDGE * jnp.mean(jnp.diag(g)) * jnp.eye(g.shape[0], dtype=g.dtype)
    A = jax.scipy.linalg.cho_solve((jnp.linalg.cholesky(g), True), a.T @ t)
    return {"linear": A, "res_std": jnp.maximum(jnp.std(t - a @ A, axis=0), 1e-3)}


def mixture_moments(logits: Array, mu: Array, sigma: Array) -> tuple[Array, Array]:
    """Mean and variance of a diagonal Gaussian mixture.

    logits: (..., K), mu, sigma: (..., K, d) -> mean (..., d), var (..., d):
    mean = Σ_k π_k μ_k,  var = Σ_k π_k (σ_k² + (μ_k − mean)²).
    """
    pi = jax.nn.softmax(logits, axis=-1)[..., None]
    mean = jnp.sum(pi * mu, axis=-2)
    var = jnp.sum(pi * (sigma**2 + (mu - mean[..., None, :]) ** 2), axis=-2)
    return mean, var


def ensemble_moments(mean_m: Array, var_m: Array) -> tuple[Array, Array, Array]:
    """Combine members' moments as eqs. 3.4–3.5, members on axis 0.

    mean_m, var_m: (M, ..., d) -> (μ*, σ*², epistemic), each (..., d), where
    μ* = mean_m μ_m,  σ*² = mean_m(σ_m² + μ_m²) − μ*²  (computed as mean_m σ_m² + epistemic),
    epistemic = mean_m (μ_m − μ*)², the (population) variance of the members' means.
    """
    mean = jnp.mean(mean_m, axis=0)
    epistemic = jnp.mean((mean_m - mean) ** 2, axis=0)
    return mean, jnp.mean(var_m, axis=0) + epistemic, epistemic


def mixture_nll(logits: Array, mu: Array, sigma: Array, y: Array) -> Array:
    """Negative log-likelihood of y: (..., d) under a diagonal mixture (..., K[, d]), via log-sum-exp -> (...)."""
    z = (y[..., None, :] - mu) / sigma
    log_n = -0.5 * jnp.sum(z**2 + 2.0 * jnp.log(sigma) + math.log(2.0 * math.pi), axis=-1)
    return -jax.nn.logsumexp(jax.nn.log_softmax(logits, axis=-1) + log_n, axis=-1)


@dataclasses.dataclass(frozen=True)
class EMDN:
    """An ensemble of M mixture density networks over (x, u) -> x_next, with a randomized prior.

    Args:
      state_dim, action_dim: dx, du.
      members: M >= 1.  components: K >= 1 per member.  hidden: hidden layer widths (at least one layer, each >= 1).
      activation: the hidden layers' non-linearity, "tanh" or "silu" (`ACTIVATIONS`).
      residual: "none", or "linear": the networks learn what a least-squares affine map of the normalised
        features leaves of the normalised target, t ≈ [h, 1] A + s ⊙ r(h), A fitted in closed form before
        training and s the residual's standard deviation (`with_normalisation`); σ bounds and a component's σ
        are in units of s. With a smooth system's small step most of Δ is linear in (x, u).
      angle_dims: state entries that are angles (push world: (2,)).
      prior_basis: basis b(p) of the head + randomized prior over the prior dims (module docstring):
        "auto" (default; resolved on construction: "spline" for at most 2 prior dims, else "additive"),
        "spline", "rbf", "additive", "fourier" or "none" (the plain ensemble).
      prior_scale: β >= 0 (finite), scale of the randomized prior function in output-std units (0: no prior).
      prior_nodes: spline nodes per prior dim, >= 4 (J = prior_nodes^P, at most 8192; "additive": its pair spline's).
      rbf_centres: J >= 1, number of RBF centres (a scrambled Halton set over the data's box).
      rbf_width: > 0, RBF width ℓ in units of the box side per centre, J^(−1/P) (ℓ = rbf_width · J^(−1/P)).
      fourier_features: J >= 1 of the Fourier basis.  prior_lengthscale: > 0, its lengthscale, state units.
      prior_ridge: λ > 0, ridge of the head's least-squares fit to −prior at the training positions, i.e. the
        noise variance of the zero observations that condition the prior (smaller: cancelled more tightly).
      prior_perturb: perturb those zero targets by ε ~ N(0, λ), which makes each member's prior term an
        exact posterior sample (Osband et al.'s noise-perturbed targets); off by default, as it adds spread
        near the data where the networks' own disagreement already measures data noise.
      prior_centred: draw the members' prior weights W_m centred, W_m − mean_m' W_m' scaled by √(M / (M − 1))
        (each still N(0, I) alone): the prior terms then sum to zero over the members, so the ensemble's mean is
        the networks' alone and the prior adds only spread (eq. 3.5), wherever its conditioning leaves a residual.
      prior_dims: the P state entries the basis sees, an angle as its wrapped value (default: every entry with
        the default coding; an encoding's non-angle entries, e.g. the push position, with an encoding).
      min_std, max_std: finite, 0 < min_std < max_std: bounds of a component's σ in normalised output units (log σ
        is squashed).
      encoding: None (default: `StateCoding(state_dim, action_dim, angle_dims)`) or an `Encoding` of the
        same dims (e.g. the push world's `sims.push.PushEncoding`), or its `encoding_to_dict` form; with
        angle_dims left at (), the encoding's are taken.
    """

    state_dim: int
    action_dim: int
    members: int = 5
    components: int = 1
    hidden: tuple[int, ...] = (64, 64)
    activation: str = "silu"
    residual: str = "linear"
    angle_dims: tuple[int, ...] = ()
    prior_basis: str = "auto"
    prior_scale: float = 1.5
    prior_nodes: int = 25
    rbf_centres: int = 128
    rbf_width: float = 0.2
    fourier_features: int = 256
    prior_lengthscale: float = 0.5
    prior_ridge: float = 1e-4
    prior_perturb: bool = False
    prior_centred: bool = True
    prior_dims: tuple[int, ...] | None = None
    min_std: float = 1e-3
    max_std: float = 10.0
    encoding: Encoding | None = None

    def __post_init__(self):
        enc, angles = resolve_encoding(self.encoding, self.state_dim, self.action_dim, self.angle_dims, cast_int=False)
        object.__setattr__(self, "encoding", enc)
        object.__setattr__(self, "angle_dims", angles)  # ints checked by _check_settings
        self._check_settings()
        coding = self.coding  # validates dims
        reads_angles = isinstance(coding, StateCoding)  # its features hold each angle's (cos, sin)
        if self.prior_dims is None:  # every state entry the features let the prior read
            dims = tuple(range(self.state_dim)) if reads_angles else tuple(coding.plain_dims)
        else:
            dims = tuple(int(d) for d in self.prior_dims)
        allowed = tuple(range(self.state_dim)) if reads_angles else tuple(coding.plain_dims)
        for d in dims:
            if d not in allowed:
                raise ValueError(f"prior_dims must be state entries {allowed} (an encoding's prior reads its "
                                 f"non-angle entries only), got {d}")
        if len(set(dims)) != len(dims):
            raise ValueError(f"prior_dims must not repeat, got {dims}")
        if self.prior_basis == "auto":  # the spline where its P-D grid is small, local RBFs beyond
            basis = "none" if not dims else "spline" if len(dims) <= MAX_SPLINE_DIMS else AUTO_BASIS
            object.__setattr__(self, "prior_basis", basis)
        if self.prior_basis != "none" and not dims:
            raise ValueError(f"prior_basis {self.prior_basis!r} needs at least one prior dim")
        if self.prior_basis == "additive" and len(dims) < 2:
            raise ValueError(f"prior_basis 'additive' needs at least two prior dims (its spline is over a pair), got {dims}")
        if self.prior_basis == "spline" and self.prior_nodes ** len(dims) > 8192:
            raise ValueError(f"prior_nodes ** {len(dims)} = {self.prior_nodes ** len(dims)} spline nodes is too many "
                             "(at most 8192: the prior is conditioned by a J x J solve); lower prior_nodes")
        object.__setattr__(self, "prior_dims", dims)

    def _check_settings(self) -> None:
        """Every size, scale and bound in its range (`dynamics.checks`), choices among
        theirs; ints and floats normalised. A degenerate value (σ bounds of inf, a NaN prior scale, no hidden
        layer) would train to NaN or to nothing, so it is refused here rather than found in a checkpoint."""
        try:
            hidden = tuple(self.hidden)
        except TypeError:
            raise ValueError(f"hidden must be a tuple of layer widths, got {self.hidden!r}") from None
        if not hidden:
            raise ValueError("hidden must list at least one hidden layer width (e.g. (64, 64)), got none")
        object.__setattr__(self, "hidden", tuple(check_int("hidden widths", h, 1) for h in hidden))
        object.__setattr__(self, "angle_dims", tuple(check_int("angle_dims", a, 0) for a in self.angle_dims))
        for name, low in (("members", 1), ("components", 1), ("prior_nodes", 4), ("rbf_centres", 1),
                          ("fourier_features", 1)):
            object.__setattr__(self, name, check_int(name, getattr(self, name), low))
        check_choice("activation", self.activation, ACTIVATIONS)
        check_choice("residual", self.residual, RESIDUALS)
        check_choice("prior_basis", self.prior_basis, ("auto",) + PRIOR_BASES)
        object.__setattr__(self, "prior_scale", check_real("prior_scale", self.prior_scale, 0.0))
        for name in ("rbf_width", "prior_lengthscale", "prior_ridge", "min_std", "max_std"):
            object.__setattr__(self, name, check_real(name, getattr(self, name), 0.0, low_open=True))
        if not self.min_std < self.max_std:
            raise ValueError(f"need 0 < min_std < max_std, got {self.min_std}, {self.max_std}")
        for name in ("prior_perturb", "prior_centred"):
            object.__setattr__(self, name, check_bool(name, getattr(self, name)))

    # ----------------------------------------------------------------------------------- structure
    @property
    def coding(self) -> Encoding:
        """The encoding in use: `encoding`, or the default `StateCoding(state_dim, action_dim, angle_dims)`."""
        if self.encoding is not None:
            return self.encoding
        return StateCoding(self.state_dim, self.action_dim, self.angle_dims)

    @property
    def _net(self) -> _MLP:
        return _MLP(self.hidden, self.components, self.state_dim, self.activation)

    @property
    def basis_size(self) -> int:
        """Number of basis functions J of the head/prior (0 for the plain ensemble)."""
        if self.prior_basis == "spline":
            return self.prior_nodes ** len(self.prior_dims)
        if self.prior_basis == "rbf":
            return self.rbf_centres
        if self.prior_basis == "additive":
            return self.rbf_centres + self.prior_nodes**2
        if self.prior_basis == "fourier":
            return self.fourier_features
        return 0

    def config_dict(self) -> dict:
        """JSON-able constructor arguments (round-trips through `EMDN(**d)`); the encoding as
        `encoding_to_dict` writes it (None for the default)."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["encoding"] = None if self.encoding is None else encoding_to_dict(self.encoding)
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}

    # ---------------------------------------------------------------------------------- parameters
    def init(self, key: Array) -> dict:
        """Stacked parameters of all members (identity normalisation, unconditioned prior; `fit` sets
        both from the training data).

        Returns {"net": the trainable MLPs, leading axis M on every leaf; "fixed": unless prior_basis is
        "none", {"prior": W (M, J, dx) ~ N(0, 1), "table": W + L (M, J, dx)} and for "fourier" also
        "omega": (M, P, J), "phase": (M, J); "norm": {"in_mean", "in_std": (F,), "out_mean",
        "out_std": (dx,), "grid_lo", "grid_step": (P,); "additive" also "pair": (2,) int32, "pair_weight": ()}}.
        """
        M, J, P, dy = self.members, self.basis_size, len(self.prior_dims), self.state_dim
        k_net, k_om, k_ph, k_pr = jax.random.split(key, 4)
        dummy = jnp.zeros((self.coding.feature_dim,), jnp.float32)
        net = {"mlp": jax.vmap(lambda k: self._net.init(k, dummy))(jax.random.split(k_net, M))}
        fixed = {}
        if J > 0:
            W = jax.random.normal(k_pr, (M, J, dy), jnp.float32)
            if self.prior_centred and M > 1:  # the members' draws sum to zero, each of unit variance
                W = (W - jnp.mean(W, axis=0)) * math.sqrt(M / (M - 1))
            fixed["prior"] = W
            fixed["table"] = fixed["prior"]
        if self.prior_basis == "fourier":
            fixed["omega"] = jax.random.normal(k_om, (M, P, J), jnp.float32) / self.prior_lengthscale
            fixed["phase"] = jax.random.uniform(k_ph, (M, J), jnp.float32, 0.0, 2.0 * math.pi)
        F = self.coding.feature_dim
        norm = {
            "in_mean": jnp.zeros((F,), jnp.float32),
            "in_std": jnp.ones((F,), jnp.float32),
            "out_mean": jnp.zeros((dy,), jnp.float32),
            "out_std": jnp.ones((dy,), jnp.float32),
            "grid_lo": jnp.zeros((P,), jnp.float32),
            "grid_step": jnp.ones((P,), jnp.float32),
        }
        if self.prior_basis == "additive":
            norm |= {"pair": jnp.arange(2, dtype=jnp.int32), "pair_weight": jnp.zeros((), jnp.float32)}
        if self.residual == "linear":
            norm |= {"linear": jnp.zeros((F + 1, dy), jnp.float32), "res_std": jnp.ones((dy,), jnp.float32)}
        return {"net": net, "fixed": fixed, "norm": norm}

    def with_normalisation(self, params: dict, x: Array, u: Array, x_next: Array) -> dict:
        """Params with "norm" set from data x: (n, dx), u: (n, du), x_next: (n, dx).

        Inputs: the features' mean and std; outputs: those of the local targets δ = to_local(x, u, Δ). The
        spline grid spans the data's position range, with one node spacing to spare each side; the RBF box
        ("grid_lo", "grid_step" = its lower corner and side lengths) is the data's position range; the
        additive basis's pair is `hole_pair`'s on prior_nodes − 3 cells a dim, its weight 1 where the hole
        holds at least `HOLE_FRACTION` of the cells, else 0; with residual "linear", "linear" and "res_std" are
        `linear_residual`'s.
        """
        c = self.coding
        fin = Normaliser.fit(c.features(x, u))
        fout = Normaliser.fit(c.to_local(x, u, c.delta(x, x_next)))
        pos = self.raw_position(x)
        lo, hi = jnp.min(pos, axis=0), jnp.max(pos, axis=0)
        # a prior dim the data do not spread over gets a box of side 1 (its units), as Normaliser.fit keeps a
        # flat column: a box of side 1e-6 would put every other position outside it
        flat = hi - lo <= 1e-6 * jnp.maximum(1.0, jnp.abs(lo))
        span, lo = jnp.where(flat, 1.0, hi - lo), jnp.where(flat, lo - 0.5, lo)  # centred on the data
        if self.prior_basis in ("rbf", "additive"):
            grid_lo, step = lo, jnp.maximum(span, 1e-6)
        else:
            step = jnp.maximum(span / (self.prior_nodes - 3), 1e-6)
            grid_lo = lo - step
        norm = {
            "in_mean": fin.mean,
            "in_std": fin.std,
            "out_mean": fout.mean,
            "out_std": fout.std,
            "grid_lo": grid_lo,
            "grid_step": step,
        }
        if self.prior_basis == "additive":
            pair, hole = hole_pair((pos - grid_lo) / step, self.prior_nodes - 3)
            norm |= {"pair": pair, "pair_weight": (hole >= HOLE_FRACTION).astype(jnp.float32)}
        if self.residual == "linear":
            norm |= linear_residual(fin.apply(c.features(x, u)), fout.apply(c.to_local(x, u, c.delta(x, x_next))))
        return {**params, "norm": norm}

    # ------------------------------------------------------------------------- normalised internals
    def _spline_basis(self, pos: Array, norm: dict) -> tuple[Array, Array]:
        """Tensor cubic B-spline weights at raw positions pos: (..., P) -> (w (..., 4^P), node (..., 4^P)).

        Weights are divided by their root sum of squares, so a prior Σ_j w_j W_j with W ~ N(0, 1) has
        unit variance everywhere on the grid; outside the grid the weights fall to zero.
        """
        return _tensor_spline((pos - norm["grid_lo"]) / norm["grid_step"], self.prior_nodes)

    def _pair_basis(self, pos: Array, norm: dict) -> tuple[Array, Array]:
        """The additive basis's pair spline at raw positions pos: (..., P) -> (w (..., 16), node (..., 16)).

        The 2-D cubic B-spline of `prior_nodes`² nodes over the prior dims norm["pair"] (chosen from the data by
        `hole_pair`), its grid spanning the data's box with one node spacing to spare each side, its weights of
        unit root sum of squares (as `_spline_basis`'s) times norm["pair_weight"] (1, or 0 where the data left no
        hole in any pair); its nodes are numbered from rbf_centres on.
        """
        n, pair = self.prior_nodes, norm["pair"]
        t = (jnp.take(pos, pair, -1) - norm["grid_lo"][pair]) / norm["grid_step"][pair] * (n - 3) + 1.0
        w, node = _tensor_spline(t, n)
        return w * norm["pair_weight"], node + self.rbf_centres

    def _dense_basis(self, pos: Array, norm: dict) -> Array:
        """All J basis functions at raw positions pos: (n, P) -> (n, J) ("rbf" and "additive"; conditioning)."""
        b = self._rbf_basis(pos, norm)
        if self.prior_basis == "additive":
            w, node = self._pair_basis(pos, norm)
            rows = jnp.arange(pos.shape[0])[:, None]
            b = jnp.zeros((pos.shape[0], self.basis_size), jnp.float32).at[rows, node].add(w).at[:, : self.rbf_centres].set(b)
        return b

    def _rbf_basis(self, pos: Array, norm: dict) -> Array:
        """Normalised Gaussian RBF features at raw positions pos: (..., P) -> w (..., J).

        With z = (p − grid_lo) / grid_step the position in the data's box [0, 1]^P and c_j the J centres
        (`rbf_centres`) of a scrambled Halton sequence over that box,

            w_j(p) = exp(−|z − c_j|² / 2ℓ²) / (Σ_k exp(−|z − c_k|² / ℓ²))^½,   ℓ = rbf_width · J^(−1/P),

        ℓ being rbf_width times the side of the cube each centre covers. Σ_j w_j² = 1 everywhere (the prior
        has unit variance, far from the box too, where the nearest centres take over); computed in log space.
        """
        J, P = self.rbf_centres, len(self.prior_dims)
        centres = jnp.asarray(_halton_centres(J, P))  # (J, P), a compile-time constant
        ell = self.rbf_width * J ** (-1.0 / P)
        z = (pos - norm["grid_lo"]) / norm["grid_step"]
        d2 = jnp.sum(z**2, -1, keepdims=True) - 2.0 * z @ centres.T + jnp.sum(centres**2, -1)
        log_b = -0.5 * jnp.maximum(d2, 0.0) / ell**2
        return jnp.exp(log_b - 0.5 * jax.nn.logsumexp(2.0 * log_b, axis=-1, keepdims=True))

    def _basis(self, fixed: dict, norm: dict, pos: Array) -> tuple[Array, Array | None]:
        """ONE member's basis at raw positions pos: (..., P) -> (w (..., S), node (..., S) or None).

        Spline: the S = 4^P non-zero weights and their node indices; RBF and Fourier: all S = J features,
        node None.
        """
        if self.prior_basis in ("rbf", "additive"):
            return self._dense_basis(pos.reshape(-1, pos.shape[-1]), norm).reshape(pos.shape[:-1] + (-1,)), None
        if self.prior_basis == "fourier":
            phi = jnp.cos(pos @ fixed["omega"] + fixed["phase"]) * math.sqrt(2.0 / self.fourier_features)
            return phi, None
        return self._spline_basis(pos, norm)

    def _position(self, norm: dict, h: Array) -> Array:
        """Raw prior-dim positions (..., P) from normalised features h: (..., F); an angle entry as atan2 of its
        (sin, cos) features, in (−π, π] (`raw_position`'s)."""
        raw = lambda i: h[..., i] * norm["in_std"][i] + norm["in_mean"][i]  # noqa: E731
        angles = self.coding.angle_dims
        cols = []
        for d in self.prior_dims:
            if d in angles:
                c, s = self.coding.angle_feature_index(d)
                cols.append(jnp.arctan2(raw(s), raw(c)))
            else:
                cols.append(raw(self.coding.feature_index((d,))[0]))
        return jnp.stack(cols, -1)

    def raw_position(self, x: Array) -> Array:
        """The prior dims of states x: (..., dx) -> (..., P), angle entries wrapped to (−π, π]."""
        pos = jnp.asarray(x, jnp.float32)[..., list(self.prior_dims)]
        wrap = [i for i, d in enumerate(self.prior_dims) if d in self.coding.angle_dims]
        if wrap:
            pos = pos.at[..., jnp.asarray(wrap)].set(wrap_angle(pos[..., jnp.asarray(wrap)]))
        return pos

    def prior_term(self, fixed: dict, norm: dict, pos: Array) -> Array:
        """ONE member's conditioned prior g_m(p) = b(p)ᵀ(W_m + L_m) at raw positions pos: (..., P) -> (..., dx),
        in normalised output units (before the factor β)."""
        if self.prior_basis == "additive":  # the RBF's dense part plus the pair splines' gathered nodes
            w, node = self._pair_basis(pos, norm)
            return (self._rbf_basis(pos, norm) @ fixed["table"][: self.rbf_centres]
                    + jnp.sum(w[..., None] * fixed["table"][node], axis=-2))
        w, node = self._basis(fixed, norm, pos)
        if node is None:
            return w @ fixed["table"]
        return jnp.sum(w[..., None] * fixed["table"][node], axis=-2)

    def condition_prior(self, params: dict, x: Array, key: Array) -> dict:
        """Params whose prior tables are conditioned on the training states x: (n, dx).

        For each member: L = −(BᵀB + λI)⁻¹ Bᵀ(B W + ε), ε ~ N(0, λ) of shape (n, dx), table = W + L, so that
        b(p)ᵀ table is a posterior sample of the prior given zero observations (noise λ) at the training
        positions. Cost O(n·S² + J³) per member. Needs the normalisation set first (spline grid).
        """
        if self.prior_basis == "none":
            return params
        x = jnp.asarray(x, jnp.float32)
        check_last_dim("x", x, self.state_dim)
        pos = self.raw_position(x)
        norm, J, lam = params["norm"], self.basis_size, self.prior_ridge
        eps = math.sqrt(lam) * jax.random.normal(key, (self.members, x.shape[0], self.state_dim), jnp.float32)
        eps = eps if self.prior_perturb else jnp.zeros_like(eps)

        if self.prior_basis in ("rbf", "additive"):  # one basis for all members: one Gram matrix, one factorisation
            B = self._dense_basis(pos, norm)  # (n, J)
            chol = jnp.linalg.cholesky(B.T @ B + lam * jnp.eye(J, dtype=jnp.float32))
            W = params["fixed"]["prior"]  # (M, J, dx)
            rhs = jnp.einsum("nj,mnd->mjd", B, jnp.einsum("nj,mjd->mnd", B, W) + eps)
            L = -jax.vmap(lambda r: jax.scipy.linalg.cho_solve((chol, True), r))(rhs)
            return {**params, "fixed": {**params["fixed"], "table": W + L}}

        def one(fixed, eps_m):
            w, node = self._basis(fixed, norm, pos)
            W = fixed["prior"]
            if node is None:
                gram = w.T @ w
                rhs = w.T @ (w @ W + eps_m)
            else:
                gram = jnp.zeros((J, J), jnp.float32).at[node[:, :, None], node[:, None, :]].add(
                    w[:, :, None] * w[:, None, :]
                )
                target = jnp.sum(w[..., None] * W[node], axis=-2) + eps_m  # (n, dx)
                rhs = jnp.zeros((J, self.state_dim), jnp.float32).at[node].add(w[..., None] * target[:, None, :])
            chol = jnp.linalg.cholesky(gram + lam * jnp.eye(J, dtype=jnp.float32))
            L = -jax.scipy.linalg.cho_solve((chol, True), rhs)
            return {**fixed, "table": W + L}

        fixed = jax.jit(jax.vmap(one))(params["fixed"], eps)
        return {**params, "fixed": fixed}

    def encode(self, params: dict, x: Array, u: Array) -> Array:
        """Normalised input features (..., F) of x: (..., dx), u: (..., du)."""
        n = params["norm"]
        return (self.coding.features(x, u) - n["in_mean"]) / n["in_std"]

    def encode_target(self, params: dict, x: Array, x_next: Array, u: Array | None = None) -> Array:
        """Normalised target (..., dx): the wrapped change x_next − x in the output frame, standardised.

        u: (..., du) the actions, needed with an `encoding` (its output frame depends on them); the default
        coding's frame is the world's and ignores u.
        """
        n, c = params["norm"], self.coding
        if u is None and self.encoding is not None:
            raise ValueError("encode_target needs the actions u with an encoding (its output frame depends on them)")
        return (c.to_local(x, u, c.delta(x, x_next)) - n["out_mean"]) / n["out_std"]

    def _trunk(self, net: dict, h: Array) -> tuple[Array, Array, Array]:
        """ONE member's network alone: logits (..., K), mu (..., K, dx), sigma (..., K, dx)."""
        logits, mu, raw = self._net.apply(net["mlp"], h)
        lo, hi = math.log(self.min_std), math.log(self.max_std)
        return logits, mu, jnp.exp(lo + (hi - lo) * jax.nn.sigmoid(raw))

    def network(self, net: dict, norm: dict, h: Array) -> tuple[Array, Array, Array]:
        """ONE member's network in normalised target units: `_trunk`'s mu and sigma times the residual's std s
        (residual "linear"; unchanged otherwise). -> logits (..., K), mu (..., K, dx), sigma (..., K, dx)."""
        logits, mu, sigma = self._trunk(net, h)
        if self.residual == "linear":
            mu, sigma = mu * norm["res_std"], sigma * norm["res_std"]
        return logits, mu, sigma

    def linear_part(self, norm: dict, h: Array) -> Array:
        """The least-squares affine part [h, 1] A (..., dx) of the normalised target at features h: (..., F)
        (residual "linear"; zeros otherwise)."""
        if self.residual != "linear":
            return jnp.zeros(h.shape[:-1] + (self.state_dim,), jnp.float32)
        A = norm["linear"]
        return h @ A[:-1] + A[-1]

    def offsets(self, params: dict, h: Array, prior: bool = True) -> Array:
        """The fixed part of every member's component means at features h: (..., F) -> (M, ..., dx): the
        randomized prior β g_m (`prior_means`; not with prior=False) plus the linear part (`linear_part`). No
        trainable parameter: `train.fitting.emdn.fit` evaluates it once per training and validation point."""
        if not prior:
            zero = jnp.zeros((self.members,) + h.shape[:-1] + (self.state_dim,), jnp.float32)
            return zero + self.linear_part(params["norm"], h)
        g = self.prior_means(params, h)
        return g + self.linear_part(params["norm"], h) if self.residual == "linear" else g

    @property
    def _has_prior(self) -> bool:
        return self.prior_basis != "none" and self.prior_scale > 0

    def member_apply(self, net: dict, fixed: dict, norm: dict, h: Array) -> tuple[Array, Array, Array]:
        """ONE member's mixture (normalised units) at normalised features h: (..., F).

        net/fixed: that member's slices (no member axis). Returns logits (..., K), mu (..., K, dx),
        sigma (..., K, dx). Meant to be vmapped over the member axis (training does, each member on
        its own batch); `outputs` evaluates all members on shared inputs.
        """
        logits, mu, sigma = self.network(net, norm, h)
        if self._has_prior:
            mu = mu + self.prior_scale * self.prior_term(fixed, norm, self._position(norm, h))[..., None, :]
        if self.residual == "linear":
            mu = mu + self.linear_part(norm, h)[..., None, :]
        return logits, mu, sigma

    def outputs(self, params: dict, h: Array) -> MemberOutput:
        """All members at shared normalised features h: (..., F) -> MemberOutput with leading M.

        One vmapped call of the networks (the member axis fuses into the matrix products), plus `prior_means`.
        """
        logits, mu, sigma = jax.vmap(self.network, in_axes=(0, None, None))(params["net"], params["norm"], h)
        if self._has_prior:
            mu = mu + self.prior_means(params, h)[..., None, :]
        if self.residual == "linear":
            mu = mu + self.linear_part(params["norm"], h)[..., None, :]
        return MemberOutput(logits, mu, sigma)

    def prior_means(self, params: dict, h: Array) -> Array:
        """Every member's randomized-prior term β g_m at shared normalised features h: (..., F) -> (M, ..., dx),
        normalised output units (zeros without a prior). A function of the prior dims' positions alone, no
        trainable parameter in it: `train.fitting.emdn.fit` evaluates it once per training point.

        The spline prior's basis is evaluated once and all members' tables are gathered together.
        """
        fixed, norm = jax.lax.stop_gradient(params["fixed"]), params["norm"]
        if not self._has_prior:
            return jnp.zeros((self.members,) + h.shape[:-1] + (self.state_dim,), jnp.float32)
        pos = self._position(norm, h)
        if self.prior_basis == "spline":
            w, node = self._spline_basis(pos, norm)  # (..., S), shared by the members
            table = jnp.moveaxis(fixed["table"], 0, 1)  # (J, M, dx)
            g = jnp.einsum("...s,...smd->m...d", w, table[node])
        elif self.prior_basis == "rbf":
            g = jnp.einsum("...j,mjd->m...d", self._rbf_basis(pos, norm), fixed["table"])
        elif self.prior_basis == "additive":
            g = jnp.einsum("...j,mjd->m...d", self._rbf_basis(pos, norm), fixed["table"][:, : self.rbf_centres])
            w, node = self._pair_basis(pos, norm)
            g = g + jnp.einsum("...s,...smd->m...d", w, jnp.moveaxis(fixed["table"], 0, 1)[node])
        else:
            g = jax.vmap(self.prior_term, in_axes=(0, None, None))(fixed, norm, pos)
        return self.prior_scale * g

    # ------------------------------------------------------------------------------------- public
    def _check_params(self, params) -> None:
        """Refuse params of another ensemble: each "net" leaf's leading axis is the member count M."""
        try:
            leaves = jax.tree_util.tree_leaves(params["net"])
        except (TypeError, KeyError, IndexError):
            raise ValueError("params must be an E-MDN parameter dict with a 'net' entry (from init or fit)") from None
        sizes = {jnp.shape(a)[0] if jnp.ndim(a) else None for a in leaves}
        if sizes != {self.members}:
            raise ValueError(f"params hold {sorted(sizes, key=str)} member(s) but the model has members={self.members}")

    def _check(self, x, u):
        check_last_dim("x", x, self.state_dim)
        check_last_dim("u", u, self.action_dim)
        check_finite("x", x)
        check_finite("u", u)
        try:
            jnp.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        except ValueError:
            raise ValueError(f"x and u leading axes must broadcast, got {x.shape} and {u.shape}") from None

    def _moments_impl(self, params, x, u):
        out = self.outputs(params, self.encode(params, x, u))
        n = params["norm"]
        if self.encoding is None:  # the world frame: the moments in normalised units, then scaled
            mean, var = mixture_moments(*out)
            return mean * n["out_std"] + n["out_mean"], var * n["out_std"] ** 2
        if self.components == 1:  # one Gaussian per member: rotate its moments
            return self.coding.from_local(x, u, out.mu[..., 0, :] * n["out_std"] + n["out_mean"],
                                          (out.sigma[..., 0, :] * n["out_std"]) ** 2)
        # each component to the world frame first (its covariance is diagonal only in the local frame), then
        # the mixture's moments there: exact diagonal of the world-frame mixture covariance
        mu = out.mu * n["out_std"] + n["out_mean"]
        mu, var = self.coding.from_local(x[..., None, :], u[..., None, :], mu, (out.sigma * n["out_std"]) ** 2)
        return mixture_moments(out.logits, mu, jnp.sqrt(var))

    def _predict_impl(self, params, x, u):
        mean_m, var_m = self._moments_impl(params, x, u)
        mean, var, epi = ensemble_moments(mean_m, var_m)
        return Prediction(self.coding.compose(jnp.broadcast_to(x, mean.shape), mean), var, epi)

    def _sample_impl(self, params, key, x, u, member):
        out = self.outputs(params, self.encode(params, x, u))
        lead = out.logits.shape[1:-1]
        k_m, k_c, k_e = jax.random.split(key, 3)
        if member is None:
            member = jax.random.randint(k_m, lead, 0, self.members)
        member = jnp.broadcast_to(jnp.asarray(member, jnp.int32), lead)

        def take(a):  # a: (M, *lead, ...) -> (*lead, ...), the chosen member's entry
            idx = member.reshape((1,) + lead + (1,) * (a.ndim - 1 - len(lead)))
            return jnp.take_along_axis(a, idx, 0)[0]

        logits, mu, sigma = take(out.logits), take(out.mu), take(out.sigma)
        comp = jax.random.categorical(k_c, logits, axis=-1)
        pick = lambda a: jnp.take_along_axis(a, comp[..., None, None], -2)[..., 0, :]
        mu, sigma = pick(mu), pick(sigma)
        z = mu + sigma * jax.random.normal(k_e, mu.shape, mu.dtype)
        n = params["norm"]
        local = z * n["out_std"] + n["out_mean"]
        delta = self.coding.from_local(x, u, local, jnp.zeros_like(local))[0]
        return self.coding.compose(jnp.broadcast_to(x, delta.shape), delta)

    def _log_prob_impl(self, params, x, u, x_next):
        out = self.outputs(params, self.encode(params, x, u))
        y = self.encode_target(params, x, x_next, u)
        lp_m = -mixture_nll(out.logits, out.mu, out.sigma, y)  # (M, ...)
        lp = jax.nn.logsumexp(lp_m, axis=0) - math.log(self.members)
        return lp - jnp.sum(jnp.log(params["norm"]["out_std"]))

    def member_moments(self, params: dict, x: Array, u: Array) -> tuple[Array, Array]:
        """Each member's mixture mean and variance of the state change, in state units, world frame.

        x: (..., dx), u: (..., du) -> (mean_m, var_m), each (M, ..., dx) (Δ, not the next state):
        the mixture of the components N(R μ_k, R diag(σ_k²) Rᵀ) for the encoding's output frame R (identity by
        default): mean_m = Σ_k π_k R μ_k, var_m = Σ_k π_k (diag(R diag(σ_k²) Rᵀ) + (R μ_k − mean_m)²).
        """
        x, u = jnp.asarray(x, jnp.float32), jnp.asarray(u, jnp.float32)
        self._check(x, u)
        self._check_params(params)
        return _jit_method(self, "_moments_impl", params, x, u)

    def predict(self, params: dict, x: Array, u: Array) -> Prediction:
        """Ensemble prediction of the next state (eqs. 3.4–3.5); leading axes of x and u broadcast.

        x: (..., dx) state, u: (..., du) action -> Prediction(mean, var, epistemic), each (..., dx):
        mean = x + μ* (angles wrapped), var = σ*² (aleatoric + epistemic), epistemic = variance of the
        members' means. Compiled (once per model and shape); also callable inside jit/vmap/grad.
        """
        x, u = jnp.asarray(x, jnp.float32), jnp.asarray(u, jnp.float32)
        self._check(x, u)
        self._check_params(params)
        return _jit_method(self, "_predict_impl", params, x, u)

    def bind(self, params: dict) -> ForwardModel:
        """The ForwardModel (x, u) -> Prediction of these parameters (a closure over params)."""

        def forward(x, u):
            return self.predict(params, x, u)

        return forward

    def sample(self, params: dict, key: Array, x: Array, u: Array, member: Array | None = None) -> Array:
        """Draw next states: a member (uniform, or the given `member` index, broadcasting over the
        leading axes), a component k ~ π, then x + Δ with Δ ~ N(μ_k, σ_k²). -> (..., dx).

        A fixed `member` per rollout gives trajectory sampling with one model per trajectory.
        """
        x, u = jnp.asarray(x, jnp.float32), jnp.asarray(u, jnp.float32)
        self._check(x, u)
        self._check_params(params)
        return _jit_method(self, "_sample_impl", params, key, x, u, member)

    def log_prob(self, params: dict, x: Array, u: Array, x_next: Array) -> Array:
        """Log density of x_next under the ensemble mixture (eq. 3.3) -> (...), in the units of the
        state change (angle changes wrapped); x, x_next: (..., dx), u: (..., du). Evaluated in the
        encoding's output frame, equal to the world frame's density since the frame is a rotation."""
        x, u = jnp.asarray(x, jnp.float32), jnp.asarray(u, jnp.float32)
        x_next = jnp.asarray(x_next, jnp.float32)
        self._check(x, u)
        self._check_params(params)
        check_last_dim("x_next", x_next, self.state_dim)
        check_finite("x_next", x_next)
        return _jit_method(self, "_log_prob_impl", params, x, u, x_next)

    def member_nll(self, net: dict, fixed: dict, norm: dict, h: Array, y: Array) -> Array:
        """ONE member's NLL (normalised units) of targets y: (B, dx) at features h: (B, F) -> (B,)."""
        return mixture_nll(*self.member_apply(net, fixed, norm, h), y)
