"""The contact-rich push world (sims.push_contact): its physics, its two backends, and `collect` on it."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sims.push import Circle, Patch, PushConfig, collect, push_geometry
from sims.push_contact import CONTACT_FRICTION, PushContactWorld, contact_forces

CONFIG = PushConfig(friction=CONTACT_FRICTION)
# four pushes: a centred one on a turned box, two off-centre, one near a corner
X = np.array([[5.0, 5.0, 0.7], [3.0, 4.0, 0.7], [6.0, 2.0, -2.0], [5.0, 5.0, 1.0]], np.float32)
U = np.array([[0.125], [0.3], [0.55], [0.9]], np.float32)


@pytest.fixture(scope="module")
def world():
    return PushContactWorld(CONFIG)


@pytest.fixture(scope="module")
def native(world):
    return world.native_push(X, U)


def test_centred_push_translates_along_its_direction_without_turning(native):
    pose = native[0][0]
    move = pose[:2] - X[0, :2]
    c, s = math.cos(0.7), math.sin(0.7)
    direction = np.array([-s, c])  # side 0 is pushed along the box's +y
    assert np.linalg.norm(move) > 0.2
    assert abs(float(move @ direction) - np.linalg.norm(move)) < 1e-3 * np.linalg.norm(move)
    assert abs(float(pose[2] - 0.7)) < 1e-3


def test_off_centre_pushes_turn_the_box_the_way_their_offset_says(native):
    offset = np.asarray(push_geometry(U[1:], CONFIG.box_size).offset)
    turn = np.angle(np.exp(1j * (native[0][1:, 2] - X[1:, 2])))
    assert np.all(np.abs(turn) > 0.05)
    np.testing.assert_array_equal(np.sign(turn), np.sign(offset))  # offset > 0: counter-clockwise


def test_pusher_and_table_contact_forces_lie_in_their_friction_cones(world):
    for u in (0.3, 0.125):
        f = contact_forces(world, X[1], np.array([u], np.float32))
        assert f["normal"].size > 50  # in touch most of the push
        assert np.all(f["normal"] >= 0)
        ratio = np.linalg.norm(f["tangent"], axis=1) / np.maximum(f["normal"], 1e-12)
        assert np.all(ratio <= f["mu"] * (1 + 1e-6))
        if u == 0.3:  # the off-centre push slides along the side: on the cone's surface
            assert ratio.max() > 0.95 * f["mu"]
        for name in ("table_normal", "table_tangent"):
            assert f[name].size
        t_ratio = np.linalg.norm(f["table_tangent"], axis=1) / np.maximum(f["table_normal"], 1e-12)
        assert np.all(t_ratio <= CONTACT_FRICTION * (1 + 1e-6))


def test_native_and_mjx_agree(world, native):
    # float32 MJX against float64 native: near the friction limit (1 N against 0.78 N) small force differences
    # grow in the travel; measured 2.4 cm of 0.50 m on the turned centred push, <= 5 mm on the others
    pose, fell = world.mjx_push(X, U)
    np.testing.assert_allclose(pose[:, :2], native[0][:, :2], atol=0.05)
    travel = lambda p: np.linalg.norm(p[:, :2] - X[:, :2], axis=1)  # noqa: E731
    np.testing.assert_allclose(travel(pose), travel(native[0]), rtol=0.1)
    dtheta = np.angle(np.exp(1j * (pose[:, 2] - native[0][:, 2])))
    assert np.abs(dtheta).max() < 0.1
    assert not fell.any() and not native[1].any()


def test_step_is_a_pure_jax_function_under_jit_and_vmap(world, native):
    pose = jax.jit(jax.vmap(world.step))(jnp.asarray(X), jnp.asarray(U))
    np.testing.assert_array_equal(np.asarray(pose), native[0])  # same numbers as the host call


def test_collect_runs_on_it_with_lesions_and_is_reproducible(world):
    lesion = Circle((5.0, 5.0), 2.0)
    a = collect(world, jax.random.key(3), 48, lesions=(lesion,))
    b = collect(world, jax.random.key(3), 48, lesions=(lesion,))
    np.testing.assert_array_equal(np.asarray(a.x_next), np.asarray(b.x_next))
    assert not np.any(np.asarray(lesion.contains(a.x)))
    travel = np.linalg.norm(np.asarray(a.x_next[:, :2] - a.x[:, :2]), axis=1)
    assert np.all(travel > 0.01) and np.all(travel < 1.5)


def test_a_push_into_a_hole_stops_in_it(world):
    holed = PushContactWorld(CONFIG.replace(holes=(Circle((5.0, 5.3), 0.1),)))
    pose, fell = holed.native_push(np.array([[5.0, 5.0, 0.0]], np.float32), np.array([[0.125]], np.float32))
    assert fell[0]
    assert abs(pose[0, 1] - 5.2) < 0.02  # stopped where the centre crossed the hole's edge
    assert bool(holed.in_hole(pose[0]))


def test_bad_configs_are_refused():
    with pytest.raises(ValueError, match="friction patches"):
        PushContactWorld(CONFIG.replace(regions=(Patch(Circle((1.0, 1.0), 1.0), 0.2),)))
    with pytest.raises(ValueError, match="backend"):
        PushContactWorld(CONFIG, backend="gpu")
    with pytest.raises(ValueError, match="timestep"):
        PushContactWorld(CONFIG, timestep=0.0)
    with pytest.raises(ValueError, match="shape"):
        PushContactWorld(CONFIG).step(jnp.zeros(2), jnp.zeros(1))
