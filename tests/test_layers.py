"""dynamics.layers: the multiply-add product for small fan-in equals XLA's dot, values and gradients."""

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dynamics import layers


@pytest.mark.parametrize("n", [1, 5, 16, 17, 64])
def test_matmul_equals_matrix_product(n):
    kx, kw = jax.random.split(jax.random.PRNGKey(n))
    x = jax.random.normal(kx, (3, 7, n))
    w = jax.random.normal(kw, (n, 9))
    np.testing.assert_allclose(layers.matmul(x, w), np.asarray(x) @ np.asarray(w), rtol=1e-5, atol=1e-5)


def test_gradients_equal_those_of_the_dot():
    kx, kw = jax.random.split(jax.random.PRNGKey(0))
    x, w = jax.random.normal(kx, (11, 5)), jax.random.normal(kw, (5, 8))
    f = lambda m: lambda x, w: jnp.sum(jnp.tanh(m(x, w)) ** 2)  # noqa: E731
    g_small = jax.grad(f(layers.matmul), argnums=(0, 1))(x, w)
    g_dot = jax.grad(f(jnp.matmul), argnums=(0, 1))(x, w)
    for a, b in zip(g_small, g_dot):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)


def test_flax_dense_with_it_has_the_same_parameters_and_outputs():
    x = jax.random.normal(jax.random.PRNGKey(1), (4, 6))
    plain, small = nn.Dense(32), nn.Dense(32, dot_general=layers.dot_general)
    params = plain.init(jax.random.PRNGKey(2), x)
    assert jax.tree_util.tree_structure(params) == jax.tree_util.tree_structure(small.init(jax.random.PRNGKey(2), x))
    np.testing.assert_allclose(small.apply(params, x), plain.apply(params, x), rtol=1e-5, atol=1e-6)
    # vmapped over an ensemble axis of the parameters, as the E-MDN does
    stacked = jax.tree_util.tree_map(lambda a: jnp.stack([a, 2 * a]), params)
    np.testing.assert_allclose(jax.vmap(small.apply, (0, None))(stacked, x),
                               jax.vmap(plain.apply, (0, None))(stacked, x), rtol=1e-5, atol=1e-6)


def test_other_contractions_fall_back_to_the_dot():
    a, b = jnp.ones((2, 3, 4)), jnp.ones((2, 4, 5))
    dims = (((2,), (1,)), ((0,), (0,)))  # a batched product: not the dense-layer pattern
    np.testing.assert_allclose(layers.dot_general(a, b, dims), jax.lax.dot_general(a, b, dims))


def test_bad_shapes_fail_clearly():
    with pytest.raises(ValueError, match="matmul needs"):
        layers.matmul(jnp.ones((3, 4)), jnp.ones((5, 2)))
