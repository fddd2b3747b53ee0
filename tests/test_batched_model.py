"""The model call over the sample batch: `batched` models are called once on the batch, per-item models are
vmapped, and small-fan-in products become multiply-adds (`small_dots`) with the same values and gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dynamics.layers import small_dots
from dynamics.protocol import Prediction, batched, predict_batch

K1, K2, K3 = jax.random.split(jax.random.key(0), 3)
W1 = jax.random.normal(K1, (5, 4, 32)) / 2.0  # 5 members, fan-in 4 (small), 32 hidden
W2 = jax.random.normal(K2, (5, 32, 3)) / 6.0  # fan-in 32 (a real dot)


def user_model(x, u):
    """A per-sample ensemble as a user writes it: x (3,), u (1,) -> Prediction (3,)."""
    h = jnp.tanh(jnp.einsum("i,mij->mj", jnp.concatenate([x, u]), W1))
    d = jnp.einsum("mi,mij->mj", h, W2)
    return Prediction(x + d.mean(0), d.var(0), d.var(0))


def user_batched(x, u):
    """Its twin on a batch, member-major: x (B, 3), u (B, 1)."""
    h = jnp.tanh(jnp.einsum("bi,mij->mbj", jnp.concatenate([x, u], -1), W1))
    d = jnp.einsum("mbi,mij->mbj", h, W2)
    return Prediction(x + d.mean(0), d.var(0), d.var(0))


def test_small_dots_keeps_values_and_gradients_and_replaces_only_small_products():
    x = jax.random.normal(K3, (9, 3))
    u = jax.random.uniform(jax.random.fold_in(K3, 1), (9, 1))
    f = jax.vmap(user_model)
    ref, fast = f(x, u), jax.jit(small_dots(f))(x, u)
    for a, b in zip(ref, fast):
        np.testing.assert_allclose(b, a, rtol=1e-5, atol=1e-6)
    g = jax.grad(lambda x: jnp.sum(small_dots(f)(x, u).mean ** 2))(x)
    g0 = jax.grad(lambda x: jnp.sum(f(x, u).mean ** 2))(x)
    np.testing.assert_allclose(g, g0, rtol=1e-4, atol=1e-6)
    dots = lambda fn: str(jax.make_jaxpr(fn)(x, u)).count("dot_general")  # noqa: E731
    assert dots(f) == 2 and dots(small_dots(f)) == 1  # the fan-in-4 layer as multiply-adds, the 32 one a dot


def test_batched_and_per_item_models_give_the_same_prediction_and_plan():
    from mppi import MPPI, MPPIConfig
    from mppi.task import QuadraticTask

    x = jax.random.normal(K3, (16, 3))
    u = jax.random.uniform(K3, (16, 1))
    a, b = predict_batch(user_model, x, u), predict_batch(batched(user_batched), x, u)
    for p, q in zip(a, b):
        np.testing.assert_allclose(q, p, rtol=1e-5, atol=1e-6)
    task = QuadraticTask(state_dim=3, action_dim=1, u_min=(0.0,), u_max=(1.0,), u_init=(0.5,), q=(1.0, 1.0, 0.0),
                         r=(0.1,), gamma=5.0, uncertainty="epistemic")
    cfg = MPPIConfig(samples=64, horizon=5, iterations=2)
    x0, goal = jnp.array([0.2, -0.1, 0.0]), jnp.array([1.0, 1.0, 0.0])
    acts = []
    for model in (user_model, batched(user_batched)):
        planner = MPPI(model, task, cfg)
        act, _, info = planner.step(planner.init(jax.random.key(3), goal=goal), x0)
        acts.append((float(act[0]), float(info.best_cost)))
    assert acts[0] == pytest.approx(acts[1], rel=1e-4, abs=1e-5)


def test_a_batched_model_of_the_wrong_shape_is_refused():
    with pytest.raises(ValueError, match="next states of shape"):
        predict_batch(batched(lambda x, u: x[:1]), jnp.zeros((4, 3)), jnp.zeros((4, 1)))
    with pytest.raises(ValueError, match="callable"):
        batched(3)
