"""dynamics.fused: the one-kernel horizon rollout of a tanh ensemble against the XLA path (Pallas interpreter)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dynamics.fused import TanhEnsemble, gaussian_residual_head, residual_head
from mppi import core
from mppi.mppi import MPPI, MPPIConfig
from mppi.task import QuadraticTask

M = 3


def _layers(seed, sizes):
    rng = np.random.default_rng(seed)
    return tuple((rng.normal(size=(M, a, b)) / np.sqrt(a), 0.3 * rng.normal(size=(M, b)))
                 for a, b in zip(sizes[:-1], sizes[1:]))


def push_features(xs, us):
    """The push MLP's input (x/10, y/10, cos θ, sin θ, u), as columns."""
    x, y, th = xs
    return (x / 10.0, y / 10.0, jnp.cos(th), jnp.sin(th), us[0])


@pytest.fixture(scope="module")
def user():
    """A 3 × (24, 24) ensemble on push features (hidden width padded to 32 inside the kernel), block 16."""
    layers = _layers(0, (5, 24, 24, 3))
    return TanhEnsemble(layers, 3, 1, features=push_features, head=residual_head(), block=16)


def _scan_reference(model, x0, v):
    def body(x, u):
        p = model(x, u)
        return p.mean, p

    return jax.lax.scan(body, x0, v)[1]


def test_call_is_the_user_written_einsum_model(user):
    (W1, b1), (W2, b2), (W3, b3) = user.layers
    x = jax.random.normal(jax.random.key(1), (7, 3))
    u = jax.random.uniform(jax.random.key(2), (7, 1))

    def einsum_model(x, u):  # the ensemble as a user writes it per sample (benchmarks/mppi_vs_torch.py)
        f = jnp.stack([x[0] / 10, x[1] / 10, jnp.cos(x[2]), jnp.sin(x[2]), u[0]])
        h = jnp.tanh(jnp.einsum("i,mij->mj", f, W1) + b1)
        h = jnp.tanh(jnp.einsum("mi,mij->mj", h, W2) + b2)
        d = jnp.einsum("mi,mij->mj", h, W3) + b3
        return x + d.mean(0), d.var(0)

    mean, var = jax.jit(jax.vmap(einsum_model))(x, u)
    p = jax.jit(user)(x, u)
    np.testing.assert_allclose(p.mean, mean, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(p.epistemic, var, rtol=1e-4, atol=1e-7)
    np.testing.assert_allclose(p.var, var, rtol=1e-4, atol=1e-7)


def test_kernel_rollout_equals_the_scan_of_the_model(user):
    B, S = 37, 6  # B not a multiple of the block: padded samples are dropped
    x0 = jax.random.normal(jax.random.key(3), (B, 3)) * 3.0
    v = jax.random.uniform(jax.random.key(4), (S, B, 1))
    got = jax.jit(user.rollout_horizon)(x0, v)
    ref = _scan_reference(user, x0, v)
    for a, b in zip(got, ref):
        assert a.shape == (S, B, 3)
        np.testing.assert_allclose(a, b, rtol=2e-5, atol=2e-5 * float(jnp.max(jnp.abs(b))))
    assert float(jnp.min(ref.epistemic)) > 0.0  # the members disagree: the comparison is not of zeros


def test_kernel_gaussian_head():
    layers = _layers(5, (4, 16, 16, 6))
    model = TanhEnsemble(layers, 3, 1, head=gaussian_residual_head(scale=0.1), block=16)
    x0 = jax.random.normal(jax.random.key(6), (16, 3))
    v = jax.random.uniform(jax.random.key(7), (3, 16, 1))
    got, ref = jax.jit(model.rollout_horizon)(x0, v), _scan_reference(model, x0, v)
    np.testing.assert_allclose(got.mean, ref.mean, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(got.epistemic, ref.epistemic, rtol=1e-4, atol=1e-8)
    # var = mean_m(σ² + μ²) − mean²: float32 cancellation at |μ|² ~ 1, σ² ~ 1e-3
    np.testing.assert_allclose(got.var, ref.var, rtol=0, atol=1e-6 * float(jnp.max(ref.mean ** 2)) + 1e-7)


def test_mppi_costs_through_the_fused_rollout_equal_the_xla_path(user):
    task = QuadraticTask(state_dim=3, action_dim=1, u_min=(0.0,), u_max=(1.0,), u_init=(0.5,), angle_dims=(2,),
                         q=(1.0, 1.0, 0.1), r=(0.17,), gamma=5.0)
    cfg = MPPIConfig(samples=32, horizon=4, iterations=2)
    x0, goal = jnp.array([2.0, 5.0, 0.3]), jnp.array([6.5, 0.5, 0.0])
    v = jax.random.uniform(jax.random.key(8), (32, 4, 1))
    cost = core.resolve_cost(task, goal=goal)
    costs = [jax.jit(MPPI(m, task, cfg).rollout_costs)(x0, v, cost, jax.random.key(0)) for m in (user, user.per_sample)]
    np.testing.assert_allclose(costs[0], costs[1], rtol=1e-5)
    assert float(jnp.std(costs[1])) > 0.0


def test_kernel_lowers_to_triton_for_a_gpu(user):
    """The kernel's Triton lowering (each op's rule, power-of-two shapes) runs here without a GPU."""
    gpu = dataclasses.replace(user, interpret=False)
    lowered = jax.jit(gpu.rollout_horizon).trace(jnp.zeros((37, 3)), jnp.zeros((6, 37, 1)))
    text = lowered.lower(lowering_platforms=("cuda",)).as_text()
    assert text.count("custom_call @__gpu$xla.gpu.triton") == 1


def test_bad_configurations_are_refused(user):
    layers = _layers(9, (4, 16, 6))
    with pytest.raises(ValueError, match="block must be a power of two"):
        TanhEnsemble(layers, 3, 1, block=24)
    with pytest.raises(ValueError, match="layer 1 takes"):
        TanhEnsemble((layers[0], _layers(10, (8, 6))[0]), 3, 1)
    with pytest.raises(ValueError, match="features give 4 columns"):
        TanhEnsemble(_layers(11, (5, 16, 6)), 3, 1)
    with pytest.raises(ValueError, match="precision"):
        TanhEnsemble(layers, 3, 1, precision="bf16")
    with pytest.raises(ValueError, match="rollout_horizon needs"):
        user.rollout_horizon(jnp.zeros((4, 2)), jnp.zeros((3, 4, 1)))
