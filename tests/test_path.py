"""Algorithm 2 (uncertainty-averse path): lowers summed σ across a high-σ disc, stays on the table."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

from mppi.path import PathConfig, gridded, optimize_path, respace, smooth_noise_factor

CENTER = np.array([5.0, 5.0])
RADIUS = 1.5


def disc_sigma(p):
    """Analytic σ: 1 inside a disc of radius 1.5 m at (5, 5), 0.02 outside, smooth over ~0.1 m."""
    d = jnp.linalg.norm(p - jnp.asarray(CENTER, p.dtype), axis=-1)
    return 0.02 + jax.nn.sigmoid((RADIUS - d) / 0.1)


def dense(points, n=400):
    """Points along the polyline (for distance checks)."""
    seg = np.linspace(0, 1, n)[:, None]
    return np.concatenate([a + seg * (b - a) for a, b in zip(points[:-1], points[1:])])


TABLE = ((0.0, 0.0), (10.0, 10.0))  # m: where positions may lie (a task's position_bounds)
CFG = PathConfig(waypoints=20, samples=48, iterations=40)  # no bounds of its own: they come with each call


@pytest.fixture(scope="module")
def crossing():
    start, goal = jnp.array([1.5, 5.3]), jnp.array([8.5, 4.7])
    return start, goal, *optimize_path(disc_sigma, start, goal, CFG, jax.random.key(0), bounds=TABLE)


def test_lowers_summed_uncertainty_of_a_path_crossing_the_disc(crossing):
    start, goal, wp, info = crossing
    wp = np.asarray(wp)
    line = np.linspace(np.asarray(start), np.asarray(goal), CFG.waypoints)
    line_sum = float(np.sum(disc_sigma(jnp.asarray(line))))
    assert float(info.initial_sigma_sum) == pytest.approx(line_sum, rel=1e-5)
    assert float(info.sigma_sum) == pytest.approx(float(np.sum(disc_sigma(jnp.asarray(wp)))), rel=1e-5)
    assert float(info.sigma_sum) < 0.15 * line_sum  # the straight line crosses ~3 m of σ = 1
    # the path itself, not just its waypoints, goes round the disc
    assert np.min(np.linalg.norm(dense(wp) - CENTER, axis=-1)) > RADIUS - 0.05
    np.testing.assert_allclose(wp[0], start)
    np.testing.assert_allclose(wp[-1], goal)
    assert float(info.length) < 2.0 * np.linalg.norm(np.asarray(goal - start))


def test_keeps_waypoints_inside_the_table():
    # a bump of σ next to the bottom edge: the short way round would leave the table
    def edge_sigma(p):
        d2 = jnp.sum((p - jnp.array([5.0, 1.0], p.dtype)) ** 2, axis=-1)
        return 0.02 + jnp.exp(-d2 / (2 * 1.0**2))

    start, goal = jnp.array([1.0, 0.8]), jnp.array([9.0, 0.8])
    own = PathConfig(waypoints=20, samples=48, iterations=40, lo=TABLE[0], hi=TABLE[1])  # bounds of its own
    assert own == CFG.with_bounds(TABLE) and own.with_bounds(((0.0, 0.0), (1.0, 1.0))) is own
    wp, info = optimize_path(edge_sigma, start, goal, own, jax.random.key(1))
    inner = np.asarray(wp[1:-1])
    assert np.all(inner >= 0.3 - 1e-6) and np.all(inner <= 10.0 - 0.3 + 1e-6)
    assert float(info.sigma_sum) < 0.5 * float(info.initial_sigma_sum)
    assert np.max(inner[:, 1]) > 2.5  # it went over the top


def test_same_key_same_path(crossing):
    start, goal, wp, _ = crossing
    again, _ = optimize_path(disc_sigma, start, goal, CFG, jax.random.key(0), bounds=TABLE)
    other, _ = optimize_path(disc_sigma, start, goal, CFG, jax.random.key(7), bounds=TABLE)
    np.testing.assert_array_equal(np.asarray(wp), np.asarray(again))
    assert not np.array_equal(np.asarray(wp), np.asarray(other))


def test_flat_uncertainty_keeps_the_straight_line():
    start, goal = jnp.array([2.0, 2.0]), jnp.array([8.0, 6.0])
    wp, info = optimize_path(lambda p: jnp.full(p.shape[:-1], 0.1), start, goal, CFG, jax.random.key(0), bounds=TABLE)
    line = np.linspace(np.asarray(start), np.asarray(goal), CFG.waypoints)
    np.testing.assert_allclose(np.asarray(wp), line, atol=1e-5)  # nothing to gain: the best path is the first
    assert float(info.length) == pytest.approx(float(np.linalg.norm(np.asarray(goal - start))), rel=1e-5)


def test_respace_spaces_points_evenly_on_the_polyline():
    pts = jnp.array([[0.0, 0.0], [0.1, 0.0], [3.0, 0.0], [3.0, 1.0]])  # length 4
    out = np.asarray(respace(pts))  # at arc lengths 0, 4/3, 8/3, 4
    np.testing.assert_allclose(out, [[0, 0], [4 / 3, 0], [8 / 3, 0], [3, 1]], atol=1e-5)


def test_smooth_noise_is_stomp_covariance():
    n = 8
    L = smooth_noise_factor(n)
    A = np.zeros((n + 2, n))
    for i in range(n):
        A[i, i], A[i + 1, i], A[i + 2, i] = 1.0, -2.0, 1.0
    cov = np.linalg.inv(A.T @ A)
    np.testing.assert_allclose(L @ L.T, cov / cov.diagonal().max(), atol=1e-6)


def test_gridded_interpolates_bilinearly():
    f = lambda p: 2.0 * p[..., 0] - 3.0 * p[..., 1] + 1.0  # noqa: E731  (bilinear: reproduced exactly)
    g = gridded(f, *TABLE, nodes=(11, 21))
    pts = jnp.array([[0.0, 0.0], [3.3, 7.7], [9.99, 0.01], [5.0, 5.0]])
    np.testing.assert_allclose(np.asarray(g(pts)), np.asarray(f(pts)), atol=1e-4)
    np.testing.assert_allclose(np.asarray(g(jnp.array([[12.0, -1.0]]))), [f(jnp.array([10.0, 0.0]))], atol=1e-4)  # clamped
    d = gridded(disc_sigma, *TABLE)  # a curved function: within the cell's variation
    assert np.max(np.abs(np.asarray(d(pts)) - np.asarray(disc_sigma(pts)))) < 0.1


def test_gridded_smoothing_is_a_gaussian_blur():
    step = lambda p: jnp.where(p[..., 0] > 5.0, 1.0, 0.0)  # noqa: E731
    g = gridded(step, *TABLE, nodes=(201, 11), smooth=0.5)
    x = np.array([4.0, 5.0, 5.5, 6.0])
    got = np.asarray(g(jnp.stack([jnp.asarray(x), jnp.full(4, 3.0)], -1)))
    # the blurred step is the normal CDF of the signed distance to the edge (the grid puts the edge within 0.05 m)
    np.testing.assert_allclose(got, scipy.stats.norm.cdf((x - 5.0) / 0.5), atol=0.05)
    flat = gridded(lambda p: jnp.full(p.shape[:-1], 0.3), *TABLE, smooth=0.8)
    np.testing.assert_allclose(np.asarray(flat(jnp.array([[0.0, 0.0], [9.9, 5.0]]))), 0.3, atol=1e-6)


def test_bad_input_fails_clearly():
    key = jax.random.key(0)
    with pytest.raises(ValueError, match=r"goal must lie within the bounds"):
        optimize_path(disc_sigma, jnp.array([1.0, 1.0]), jnp.array([11.0, 5.0]), CFG, key, bounds=TABLE)
    with pytest.raises(ValueError, match="start must be finite"):
        optimize_path(disc_sigma, jnp.array([jnp.nan, 1.0]), jnp.array([5.0, 5.0]), CFG, key, bounds=TABLE)
    with pytest.raises(ValueError, match=r"start must have shape \(2,\)"):
        optimize_path(disc_sigma, jnp.zeros(3), jnp.array([5.0, 5.0]), CFG, key, bounds=TABLE)
    with pytest.raises(ValueError, match="the path needs bounds"):  # no table default any more
        optimize_path(disc_sigma, jnp.array([1.0, 1.0]), jnp.array([5.0, 5.0]), CFG, key)
    with pytest.raises(ValueError, match="give both lo and hi"):
        PathConfig(lo=(0.0, 0.0))
    with pytest.raises(ValueError, match="must be non-empty"):
        PathConfig(lo=(0.0, 0.0), hi=(0.5, 10.0))  # less the 0.3 m margin on both sides
    with pytest.raises(ValueError, match="waypoints must be an int >= 3"):
        PathConfig(waypoints=2)
    with pytest.raises(ValueError, match="samples"):
        PathConfig(samples=0)
    with pytest.raises(ValueError, match="objective"):
        PathConfig(objective="max")
