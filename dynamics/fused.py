"""A tanh-MLP ensemble forward model whose whole horizon rollout is one Pallas kernel.

A sampling planner rolls K control sequences out over T steps; through XLA every step is several kernels
(the members' products, the activations, the moments), so on a GPU an MPPI iteration is bound by the
launches, not by its arithmetic (benchmarks/RESULTS.md). `TanhEnsemble.rollout_horizon` runs the T steps
inside one kernel (`jax.experimental.pallas`, Triton on a GPU): each program takes a block of samples,
keeps its states in registers, loops over the steps, evaluates every member and writes the step's
`Prediction`. `mppi.core.rollout_costs` calls `rollout_horizon` when a model has it (and trajectories are
not sampled); the model called per sample (`TanhEnsemble.__call__`, plain XLA) is the reference.

The network of member m (M members, tanh hidden layers of any width, linear output):

.. math::
    f = \\mathrm{features}(x, u),\\quad h_1 = \\tanh(f W^m_1 + b^m_1),
    \\quad h_{l+1} = \\tanh(h_l W^m_{l+1} + b^m_{l+1}),\\quad o^m = h_L W^m_{out} + b^m_{out}

and `head(x, [o^1 … o^M])` maps the members' outputs to the `Prediction` (`residual_head`: the mean of the
members' state changes and their spread). `features` and `head` work on *columns*: tuples of arrays of
equal shape, one per state / action / feature / output entry (inside the kernel a column is the (B,) vector
of a sample block), written with elementwise `jax.numpy` only. The first layer is done as multiply-adds
over the few features, the hidden products as matrix products (tensor cores on a GPU: TF32 with
`precision="default"`, which is also XLA's default for float32 there), the output columns as row sums.
Hidden widths are zero-padded to a power of two ≥ 16 (Triton's block sizes), which changes no value.

On a CPU the kernel runs in Pallas's interpreter (slow; for tests). It is not differentiable (planners
that take `jax.grad` through a rollout must use the per-sample model).
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array, lax
from jax.experimental import pallas as pl

from dynamics.checks import check_choice, check_int_at_least, check_positive_int
from dynamics.protocol import Prediction

PRECISIONS = ("default", "tf32x3", "highest")


def concat_features(xs: tuple, us: tuple) -> tuple:
    """The network's input is (x, u) itself."""
    return tuple(xs) + tuple(us)


def residual_head(scale: float = 1.0) -> Callable:
    """Members' outputs as state changes: x' = x + scale·mean_m(o^m); var = epistemic = var_m(x + scale·o^m).

    Returns head(xs (dx columns), outs (M tuples of ≥ dx columns)) -> (mean, var, epistemic), each dx columns.
    """

    def head(xs, outs):
        M = len(outs)
        mu = [[x + scale * o[i] for o in outs] for i, x in enumerate(xs)]  # mu[i][m]
        mean = tuple(sum(c) / M for c in mu)
        epi = tuple(sum((c_m - mean_i) ** 2 for c_m in c) / M for c, mean_i in zip(mu, mean))
        return mean, epi, epi

    return head


def gaussian_residual_head(scale: float = 0.1, var_scale: float = 1e-3, log_var_range=(-10.0, 2.0)) -> Callable:
    """Members that predict a Gaussian: mean x + scale·o[:dx], variance var_scale·exp(clip(o[dx:2dx])); the
    ensemble's moments (eq. 3.5): mean_m μ, var = max(mean_m(σ² + μ²) − mean², var_m μ), epistemic var_m μ."""
    lo, hi = log_var_range

    def head(xs, outs):
        M, dx = len(outs), len(xs)
        mu = [[x + scale * o[i] for o in outs] for i, x in enumerate(xs)]
        var_m = [[var_scale * jnp.exp(jnp.clip(o[dx + i], lo, hi)) for o in outs] for i in range(dx)]
        mean = tuple(sum(c) / M for c in mu)
        epi = tuple(sum((c_m - mean_i) ** 2 for c_m in c) / M for c, mean_i in zip(mu, mean))
        var = tuple(jnp.maximum(sum(v + c_m * c_m for v, c_m in zip(vs, c)) / M - mean_i * mean_i, e)
                    for vs, c, mean_i, e in zip(var_m, mu, mean, epi))
        return mean, var, epi

    return head


def _pow2(n: int) -> int:
    return max(16, 1 << (int(n) - 1).bit_length())


@dataclasses.dataclass(frozen=True, eq=False)
class TanhEnsemble:
    """An ensemble of tanh MLPs as a forward model, with a fused horizon rollout (`rollout_horizon`).

    Args:
      layers: ((W (M, n_in, n_1), b (M, n_1)), …, (W (M, n_L, n_out), b (M, n_out))): at least two layers,
        all hidden layers tanh, the last linear.
      state_dim, action_dim: dx, du.
      features: columns of x (dx) and u (du) -> the n_in input columns (default `concat_features`).
      head: x columns and the M members' output columns -> (mean, var, epistemic) columns (default
        `residual_head()`).
      block: samples per kernel program (a power of two ≥ 16).
      precision: of the hidden products in the kernel on a GPU: "default" (TF32), "tf32x3" or "highest".
      num_warps: Triton warps per program (GPU only).
      interpret: run the kernel in Pallas's interpreter; None: when the default backend is not a GPU.
    """

    layers: tuple
    state_dim: int
    action_dim: int
    features: Callable = concat_features
    head: Callable = dataclasses.field(default_factory=residual_head)
    block: int = 64
    precision: str = "default"
    num_warps: int = 4
    interpret: bool | None = None

    def __post_init__(self):
        layers = tuple((np.asarray(W, np.float32), np.asarray(b, np.float32)) for W, b in self.layers)
        if len(layers) < 2:
            raise ValueError(f"layers must hold at least two (W, b) pairs, got {len(layers)}")
        M = layers[0][0].shape[0]
        for i, (W, b) in enumerate(layers):
            if W.ndim != 3 or b.shape != (M, W.shape[2]) or W.shape[0] != M:
                raise ValueError(f"layer {i}: W must be (M, n_in, n_out) and b (M, n_out) with M = {M}, got "
                                 f"{W.shape} and {b.shape}")
            if i and W.shape[1] != layers[i - 1][0].shape[2]:
                raise ValueError(f"layer {i} takes {W.shape[1]} inputs, layer {i - 1} gives "
                                 f"{layers[i - 1][0].shape[2]}")
            if not (np.all(np.isfinite(W)) and np.all(np.isfinite(b))):
                raise ValueError(f"layer {i}: weights must be finite")
        for name in ("state_dim", "action_dim"):
            check_positive_int(name, getattr(self, name), numpy=False)
        block = check_int_at_least("block", self.block, 16, numpy=False)
        if block & (block - 1):  # not a power of two
            raise ValueError(f"block must be a power of two >= 16, got {self.block!r}")
        check_choice("precision", self.precision, PRECISIONS)
        x, u = (jnp.zeros(()),) * self.state_dim, (jnp.zeros(()),) * self.action_dim
        n_in = len(self.features(x, u))
        if n_in != layers[0][0].shape[1]:
            raise ValueError(f"features give {n_in} columns, the first layer takes {layers[0][0].shape[1]}")
        object.__setattr__(self, "layers", tuple((jnp.asarray(W), jnp.asarray(b)) for W, b in layers))
        object.__setattr__(self, "_weights", self._padded(layers))

    @property
    def members(self) -> int:
        return self.layers[0][0].shape[0]

    # ------------------------------------------------------------------------------ the XLA reference
    def _columns(self, x: Array, u: Array) -> tuple[tuple, tuple, tuple]:
        """Prediction columns of x (..., dx), u (..., du) through XLA: (mean, var, epistemic) of dx columns."""
        f = jnp.stack(self.features(tuple(jnp.moveaxis(x, -1, 0)), tuple(jnp.moveaxis(u, -1, 0))), -1)
        h = jnp.tanh(jnp.einsum("...i,mij->...mj", f, self.layers[0][0]) + self.layers[0][1])  # (..., M, n_1)
        for W, b in self.layers[1:-1]:
            h = jnp.tanh(jnp.einsum("...mi,mij->...mj", h, W) + b)
        W, b = self.layers[-1]
        o = jnp.einsum("...mi,mij->...mj", h, W) + b  # (..., M, n_out)
        outs = [tuple(jnp.moveaxis(o[..., m, :], -1, 0)) for m in range(self.members)]
        return self.head(tuple(jnp.moveaxis(x, -1, 0)), outs)

    def __call__(self, x: Array, u: Array) -> Prediction:
        """The ensemble's `Prediction` at x (..., dx), u (..., du) (leading axes broadcast), through XLA."""
        x, u = jnp.asarray(x, jnp.float32), jnp.asarray(u, jnp.float32)
        lead = jnp.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        x = jnp.broadcast_to(x, lead + (self.state_dim,))
        u = jnp.broadcast_to(u, lead + (self.action_dim,))
        return Prediction(*(jnp.stack(c, -1) for c in self._columns(x, u)))

    @property
    def per_sample(self) -> Callable:
        """The same model as a plain function (x, u) -> Prediction, without `rollout_horizon`: the XLA path."""
        return lambda x, u: self(x, u)

    # -------------------------------------------------------------------------------- the fused path
    @staticmethod
    def _padded(layers) -> tuple[Array, ...]:
        """Kernel weights: W1 (M, n_in, H1p), b1, hidden W (M, Hp, Hp'), b, the last layer transposed
        (M, n_out, H_Lp) and its bias (M, n_out); hidden widths zero-padded to powers of two ≥ 16."""
        out, prev = [], None
        for i, (W, b) in enumerate(layers):
            last = i == len(layers) - 1
            n_in = W.shape[1] if i == 0 else prev
            n_out = W.shape[2] if last else _pow2(W.shape[2])
            W = np.pad(W, ((0, 0), (0, n_in - W.shape[1]), (0, n_out - W.shape[2])))
            b = np.pad(b, ((0, 0), (0, n_out - b.shape[1])))
            out += [np.swapaxes(W, 1, 2) if last else W, b]
            prev = n_out
        return tuple(jnp.asarray(np.ascontiguousarray(a)) for a in out)

    def rollout_horizon(self, x0: Array, v: Array) -> Prediction:
        """The `Prediction` of every step of B rollouts, mean-propagated, in one kernel.

        Args:
          x0: (B, dx) start states; v: (S, B, du) actions of the S steps.

        Returns `Prediction` of (S, B, dx): step j's prediction at (x_j, v_j), x_{j+1} its mean.
        """
        x0, v = jnp.asarray(x0, jnp.float32), jnp.asarray(v, jnp.float32)
        dx, du = self.state_dim, self.action_dim
        if x0.ndim != 2 or x0.shape[1] != dx or v.ndim != 3 or v.shape[1:] != (x0.shape[0], du):
            raise ValueError(f"rollout_horizon needs x0 (B, {dx}) and v (S, B, {du}), got {x0.shape} and {v.shape}")
        B, S = x0.shape[0], v.shape[0]
        Bp = -(-B // self.block) * self.block
        xT = jnp.pad(x0.T, ((0, 0), (0, Bp - B)))  # (dx, Bp): a sample block of a column is contiguous
        vT = jnp.pad(jnp.transpose(v, (0, 2, 1)), ((0, 0), (0, 0), (0, Bp - B)))  # (S, du, Bp)
        weights = self._weights
        out = jax.ShapeDtypeStruct((S, dx, Bp), jnp.float32)
        interpret = jax.default_backend() != "gpu" if self.interpret is None else self.interpret
        kwargs = {}
        if not interpret:
            from jax.experimental.pallas import triton as pltriton  # the GPU's backend, loaded only there

            kwargs["compiler_params"] = pltriton.CompilerParams(num_warps=self.num_warps, num_stages=1)

        mean, var, epi = pl.pallas_call(
            self._kernel(S, interpret), out_shape=(out, out, out), grid=(Bp // self.block,), interpret=interpret,
            **kwargs)(xT, vT, *weights)
        return Prediction(*(jnp.transpose(a[:, :, :B], (0, 2, 1)) for a in (mean, var, epi)))

    def _kernel(self, S: int, interpret: bool) -> Callable:
        """The kernel body over refs: xT (dx, Bp), vT (S, du, Bp), the `_padded` weights, then the outputs
        mean, var, epistemic (S, dx, Bp); program i owns samples [i·block, (i+1)·block)."""
        dx, du, M, L, blk = self.state_dim, self.action_dim, self.members, len(self.layers), self.block
        n_in, n_out = self.layers[0][0].shape[1], self.layers[-1][0].shape[2]
        precision = None if interpret else {
            "default": None, "highest": lax.Precision.HIGHEST,
            "tf32x3": lax.DotAlgorithmPreset.TF32_TF32_F32_X3}[self.precision]
        features, head = self.features, self.head

        def kernel(x_ref, v_ref, *refs):
            w, (mean_ref, var_ref, epi_ref) = refs[:-3], refs[-3:]
            cols = pl.ds(pl.program_id(0) * blk, blk)

            def member(m, f):
                W1, b1 = w[0], w[1]
                h = b1[m][None, :] + f[0][:, None] * W1[m, 0][None, :]
                for i in range(1, n_in):
                    h = h + f[i][:, None] * W1[m, i][None, :]
                h = jnp.tanh(h)
                for l in range(1, L - 1):
                    h = jnp.tanh(jnp.dot(h, w[2 * l][m], precision=precision) + w[2 * l + 1][m][None, :])
                Wt, bo = w[2 * L - 2], w[2 * L - 1]
                return tuple(jnp.sum(h * Wt[m, i][None, :], axis=1) + bo[m, i] for i in range(n_out))

            def step(t, xs):
                us = tuple(v_ref[t, j, cols] for j in range(du))
                f = features(xs, us)
                mean, var, epi = head(xs, [member(m, f) for m in range(M)])
                for i in range(dx):
                    mean_ref[t, i, cols] = mean[i]
                    var_ref[t, i, cols] = var[i]
                    epi_ref[t, i, cols] = epi[i]
                return tuple(mean)

            lax.fori_loop(0, S, step, tuple(x_ref[i, cols] for i in range(dx)))

        return kernel

