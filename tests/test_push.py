"""The MJX push world against the physics it should obey, and `collect` against its contract."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sims.push import (
    GRAVITY,
    Circle,
    Patch,
    PushConfig,
    PushEncoding,
    PushWorld,
    Rect,
    _sample_starts,
    batched_step,
    collect,
    parse_region,
    push_geometry,
)

BATCH = 8  # every push of the default world goes through one compiled batch of this size

CENTRES = (0.125, 0.375, 0.625, 0.875)  # u at the middle of each side of a square box
DIRECTIONS = ((0, 1), (-1, 0), (0, -1), (1, 0))  # box-frame push direction of each side


@pytest.fixture(scope="module")
def world():
    return PushWorld(PushConfig())


@pytest.fixture(scope="module")
def step(world):
    """Pushes of the default world, padded to one batch shape so that it compiles once."""
    batched = batched_step(world)

    def run(x, u):
        n = x.shape[0]
        pad = BATCH - n
        xp = jnp.concatenate([x, jnp.tile(x[:1], (pad, 1))]) if pad else x
        up = jnp.concatenate([u, jnp.tile(u[:1], (pad, 1))]) if pad else u
        return batched(xp, up)[:n]

    return run


def test_centred_push_translates_along_push_direction_without_turning(step):
    theta0 = 0.7
    x = jnp.tile(jnp.array([5.0, 5.0, theta0]), (4, 1))
    u = jnp.array(CENTRES)[:, None]
    xn = np.asarray(step(x, u))
    c, s = math.cos(theta0), math.sin(theta0)
    for i, (dx, dy) in enumerate(DIRECTIONS):
        move = xn[i, :2] - np.asarray(x[i, :2])
        expected_dir = np.array([c * dx - s * dy, s * dx + c * dy])
        assert np.linalg.norm(move) > 0.1
        cross = move[0] * expected_dir[1] - move[1] * expected_dir[0]
        assert abs(cross) < 1e-4 * np.linalg.norm(move)  # parallel to the push
        assert move @ expected_dir > 0  # and along it, into the box
        assert abs(xn[i, 2] - theta0) < 1e-4  # no turn


def test_centred_push_travel_matches_coulomb_friction_equation(world, step):
    """Push phase: a = F/m - mu g for T s; then it slides to rest: d = a T^2 / 2 + (a T)^2 / (2 mu g)."""
    cfg = world.config
    mu, T = cfg.friction, cfg.push_duration
    a = cfg.push_force / cfg.box_mass - mu * GRAVITY
    expected = 0.5 * a * T**2 + (a * T) ** 2 / (2 * mu * GRAVITY)
    xn = np.asarray(step(jnp.array([[5.0, 5.0, 0.0]]), jnp.array([[0.125]])))
    assert xn[0, 1] - 5.0 == pytest.approx(expected, rel=0.03)


def test_off_centre_push_turns_with_the_sign_of_the_lever_arm(step):
    # u = 0.2 hits side 0 (y = -l) right of its centre and pushes +y: r x F > 0, counter-clockwise.
    # u = 0.05 hits it left of the centre: clockwise. Side 2 (pushed -y) mirrors this.
    x = jnp.tile(jnp.array([5.0, 5.0, 0.0]), (4, 1))
    u = jnp.array([[0.2], [0.05], [0.7], [0.55]])
    turn = np.asarray(step(x, u))[:, 2]
    lever_x = np.array([0.09, -0.09, -0.09, 0.09])  # contact x of each push, box frame (side 0.3 m)
    force_y = np.array([1.0, 1.0, -1.0, -1.0])
    torque_sign = np.sign(lever_x * force_y)
    assert np.all(np.sign(turn) == torque_sign)
    assert np.all(np.abs(turn) > 0.05)


def test_frictionless_push_phase_travels_half_a_t_squared():
    cfg = PushConfig(friction=0.0)
    world = PushWorld(cfg)
    traj = np.asarray(jax.jit(world.trajectory)(jnp.array([2.0, 5.0, 0.0]), jnp.array([0.875])))
    travel = traj[cfg.push_steps - 1, 0] - 2.0  # pushed towards +x; pose after 100 steps = 1 s
    expected = 0.5 * (cfg.push_force / cfg.box_mass) * cfg.push_duration**2
    assert travel == pytest.approx(expected, rel=0.02)
    # and with no friction it keeps its push-end speed F/m*T afterwards
    speed = (traj[-1, 0] - traj[-2, 0]) / cfg.dt
    assert speed == pytest.approx(cfg.push_force / cfg.box_mass * cfg.push_duration, rel=1e-3)


def test_slippery_patch_moves_the_box_further(step):
    patch = Patch(Circle((5.0, 5.0), 2.0), 0.40)
    slippery = PushWorld(PushConfig(regions=(patch,)))
    # a push in the patch's centre, and one far outside it (one compiled batch of two for each world)
    x, u = jnp.array([[5.0, 5.0, 0.0], [1.0, 1.0, 0.0]]), jnp.array([[0.125], [0.125]])
    slip, table = jax.jit(jax.vmap(slippery.step))(x, u), step(x, u)
    assert float(slip[0, 1] - 5.0) > 2 * float(table[0, 1] - 5.0)
    np.testing.assert_allclose(slip[1], table[1], atol=1e-5)  # outside the patch: the normal table


def test_box_that_enters_a_hole_stops_there():
    hole = Rect((4.9, 5.05), (5.1, 5.3))
    world = PushWorld(PushConfig(holes=(hole,)))
    res = world.push(jnp.array([5.0, 5.0, 0.0]), jnp.array([0.125]))
    assert bool(res.fell) and bool(world.in_hole(res.pose))
    assert 5.05 <= float(res.pose[1]) < 5.1  # stopped at the rim, not at the 0.16 m it would travel
    assert not bool(world.in_hole(jnp.array([1.0, 1.0, 0.0])))


def test_actions_outside_unit_interval_are_clipped(step):
    x = jnp.tile(jnp.array([5.0, 5.0, 0.0]), (2, 1))
    np.testing.assert_allclose(step(x, jnp.array([[-3.0], [7.0]])), step(x, jnp.array([[0.0], [1.0]])))


@pytest.fixture(scope="module")
def lesioned(world):
    lesion = Circle((5.0, 5.0), 1.5)
    return lesion, collect(world, jax.random.PRNGKey(3), BATCH, [lesion])


def test_collect_shapes_dtypes_and_lesion(lesioned, world):
    lesion, ds = lesioned
    assert ds.x.shape == (BATCH, 3) and ds.u.shape == (BATCH, 1) and ds.x_next.shape == (BATCH, 3)
    assert all(a.dtype == jnp.float32 for a in ds)
    assert not np.any(np.asarray(lesion.contains(ds.x)))
    assert np.all((np.asarray(ds.u) >= 0) & (np.asarray(ds.u) <= 1))
    xy = np.asarray(ds.x[:, :2])
    assert xy.min() > 0 and xy.max() < 10
    # the data are real pushes of this world
    np.testing.assert_allclose(batched_step(world)(ds.x, ds.u), ds.x_next, atol=1e-6)


def test_start_poses_fill_the_table_outside_lesions(world):
    lesion = Circle((5.0, 5.0), 1.5)
    x = np.asarray(_sample_starts(world, jax.random.PRNGKey(0), 20000, [lesion]))
    r = np.hypot(x[:, 0] - 5, x[:, 1] - 5)
    assert r.min() > 1.5
    assert 0.5 < np.mean(x[:, 0] < 5) / np.mean(x[:, 0] > 5) < 1.5  # uniform: balanced halves
    # density outside the lesion is uniform: a ring right outside it holds its area's share
    ring = np.mean((r > 1.5) & (r < 2.0))
    area = math.pi * (2.0**2 - 1.5**2) / ((10 - 0.43) ** 2 - math.pi * 1.5**2)
    assert ring == pytest.approx(area, rel=0.15)
    assert np.all(np.abs(x[:, 2]) <= math.pi)


def test_collect_is_deterministic_by_key(lesioned, world):
    lesion, ds = lesioned
    again = collect(world, jax.random.PRNGKey(3), BATCH, [lesion])
    other = collect(world, jax.random.PRNGKey(4), BATCH, [lesion])
    for a, b in zip(ds, again):
        np.testing.assert_array_equal(a, b)
    assert not np.allclose(ds.x, other.x)


def test_start_poses_avoid_holes():
    world = PushWorld(PushConfig(holes=(Circle((3.0, 3.0), 1.0),)))
    x = _sample_starts(world, jax.random.PRNGKey(0), 5000, ())
    assert not np.any(np.asarray(world.in_hole(x)))


@pytest.mark.parametrize("n", [0, -5, 2.5])
def test_collect_rejects_bad_n(world, n):
    with pytest.raises(ValueError, match="n must be an int > 0"):
        collect(world, jax.random.PRNGKey(0), n)


def test_collect_rejects_lesion_covering_the_table(world):
    with pytest.raises(ValueError, match="cover the whole table"):
        collect(world, jax.random.PRNGKey(0), 10, [Rect((-1, -1), (11, 11))])


def test_step_rejects_nan_and_wrong_shapes(world):
    with pytest.raises(ValueError, match="x must be finite"):
        world.step(jnp.array([jnp.nan, 5.0, 0.0]), jnp.array([0.5]))
    with pytest.raises(ValueError, match=r"x must be one pose of shape \(3,\)"):
        world.step(jnp.zeros(2), jnp.array([0.5]))
    with pytest.raises(ValueError, match=r"u must be one action of shape \(1,\)"):
        world.step(jnp.zeros(3), jnp.zeros(2))


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(box_mass=0.0), "box_mass must be"),
        (dict(dt=float("nan")), "dt must be"),
        (dict(friction=-0.1), "friction must be"),
        (dict(box_size=(20.0, 1.0)), "does not fit"),
        (dict(holes=("circle",)), "holes must hold"),
    ],
)
def test_config_validation(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PushConfig(**kwargs)


def test_regions_validate_and_parse():
    assert parse_region("circle:5,5,1.5") == Circle((5.0, 5.0), 1.5)
    assert parse_region("rect:1,2,3,4") == Rect((1.0, 2.0), (3.0, 4.0))
    for bad in ("circle:5,5", "blob:1,2,3", "circle:a,b,c"):
        with pytest.raises(ValueError, match="region"):
            parse_region(bad)
    with pytest.raises(ValueError, match="radius"):
        Circle((0, 0), -1)
    with pytest.raises(ValueError, match="lo < hi"):
        Rect((2, 2), (1, 3))


def test_config_json_round_trip():
    cfg = PushConfig(friction=0.3, regions=(Patch(Rect((1, 1), (2, 2)), 0.1),), holes=(Circle((5, 5), 0.5),))
    assert PushConfig.from_json(cfg.to_json()) == cfg


def test_forward_model_broadcasts_with_zero_variance(world, step):
    model = world.forward_model()
    x = jnp.tile(jnp.array([5.0, 5.0, 0.0]), (2, 1, 1))
    u = jnp.array([[[0.125], [0.2]]])
    pred = model(x, u)  # (2, 1, 3) with (1, 2, 1) -> (2, 2, 3)
    assert pred.mean.shape == (2, 2, 3)
    np.testing.assert_array_equal(pred.var, 0.0)
    np.testing.assert_array_equal(pred.epistemic, 0.0)
    np.testing.assert_allclose(pred.mean[1], step(jnp.tile(x[0], (2, 1)), u[0]), atol=1e-6)


def test_unrolled_simulation_gives_the_same_pushes(world, step):
    x = jnp.array([[5.0, 5.0, 0.3], [3.0, 6.0, -1.0]])
    u = jnp.array([[0.2], [0.7]])
    unrolled = PushWorld(PushConfig(), unroll=8)  # 200 steps: 25 iterations of 8
    np.testing.assert_allclose(jax.jit(jax.vmap(unrolled.step))(x, u), step(x, u), atol=1e-5)
    with pytest.raises(ValueError, match="unroll must be an int >= 1"):
        PushWorld(PushConfig(), unroll=0)


# ------------------------------------------------------------------------------------ push encoding
def test_push_geometry_walks_the_perimeter_and_gives_the_worlds_push_point(world):
    u = jnp.array([[0.0], [0.125], [0.2], [0.3], [0.625], [0.8], [0.999], [1.0]])
    g = push_geometry(u, (0.3, 0.3))
    np.testing.assert_array_equal(g.side, [0, 0, 0, 1, 2, 3, 3, 0])
    np.testing.assert_allclose(g.offset, [-0.15, 0.0, 0.09, -0.09, 0.0, -0.09, 0.1488, -0.15], atol=1e-5)
    point, direction = world.push_point(u)
    np.testing.assert_array_equal(point, g.point)
    np.testing.assert_array_equal(direction, g.direction)
    # the offset is the contact point's coordinate along the counter-clockwise walk (direction rotated −90°)
    tangent = jnp.stack([g.direction[:, 1], -g.direction[:, 0]], -1)
    np.testing.assert_allclose(jnp.sum(g.point * tangent, -1), g.offset, atol=1e-6)
    # a 0.4 x 0.2 box: sides of 0.4, 0.2, 0.4, 0.2 m
    g = push_geometry(jnp.array([0.1, 0.4, 0.6]), (0.4, 0.2))
    np.testing.assert_array_equal(g.side, [0, 1, 2])
    np.testing.assert_allclose(g.offset, [-0.08, -0.02, -0.08], atol=1e-6)


def test_push_encoding_frame_is_the_push_the_world_makes(step):
    """On MJX pushes: the change is along ψ = θ + φ_side (across it < 1e-4 of the travel), a push at a
    positive offset turns the box counter-clockwise, and from_local inverts to_local with var = diag(R v Rᵀ)."""
    enc = PushEncoding()
    x = jnp.array([[5.0, 5.0, 0.7], [3.0, 6.0, -2.0], [6.0, 4.0, 2.5], [4.0, 4.0, 1.0]] * 2)
    u = jnp.array([[0.05], [0.2], [0.3], [0.45], [0.55], [0.7], [0.8], [0.95]])
    xn = step(x, u)
    local = np.asarray(enc.to_local(x, u, enc.delta(x, xn)))
    assert np.all(local[:, 0] > 0.1)
    assert np.all(np.abs(local[:, 1]) < 1e-4 * local[:, 0])
    g = push_geometry(u, PushConfig().box_size)
    np.testing.assert_array_equal(np.sign(local[:, 2]), np.sign(np.asarray(g.offset)))
    f = np.asarray(enc.features(x, u))
    assert f.shape == (8, enc.feature_dim) == (8, 5)
    c, s = np.cos(np.asarray(x[:, 2])), np.sin(np.asarray(x[:, 2]))
    d = np.asarray(g.direction)
    np.testing.assert_allclose(f[:, :2], x[:, :2])
    np.testing.assert_allclose(f[:, 2:4], np.stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1]], -1), atol=1e-6)
    np.testing.assert_allclose(f[:, 4], g.offset)
    v = np.random.default_rng(0).uniform(0.1, 1.0, (8, 3)).astype(np.float32)
    mean, var = enc.from_local(x, u, local, v)
    np.testing.assert_allclose(mean, enc.delta(x, xn), atol=1e-5)
    for i in range(8):
        R = np.array([[f[i, 2], -f[i, 3]], [f[i, 3], f[i, 2]]])
        np.testing.assert_allclose(var[i, :2], np.diag(R @ np.diag(v[i, :2]) @ R.T), rtol=1e-5)
        assert var[i, 2] == pytest.approx(v[i, 2])
    # extra leading (member) axes broadcast against x and u
    mean_m, _ = enc.from_local(x, u, np.stack([local, 2 * local]), np.stack([v, v]))
    np.testing.assert_allclose(mean_m[1], 2 * np.asarray(mean), atol=1e-5)


def test_push_encoding_options_and_validation():
    assert PushEncoding(heading=False).features(jnp.zeros(3), jnp.array([0.125])).shape == (3,)
    oblong = PushEncoding((0.4, 0.2))
    f = oblong.features(jnp.zeros((2, 3)), jnp.array([[0.1], [0.4]]))
    np.testing.assert_allclose(f[:, -1], [0.1, 0.2])  # depth of the pushed side: ly, then lx
    assert PushEncoding.for_world(PushConfig(box_size=(0.4, 0.2))) == oblong
    assert PushEncoding(**PushEncoding((0.4, 0.2), heading=False).to_dict()) == PushEncoding((0.4, 0.2), False)
    with pytest.raises(ValueError, match="box_size must be > 0"):
        PushEncoding((0.0, 0.3))
    with pytest.raises(ValueError, match="heading must be a bool"):
        PushEncoding(heading=1)
    with pytest.raises(ValueError, match="not a plain feature"):
        PushEncoding().feature_index((2,))
