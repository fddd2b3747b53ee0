"""The two-link arm's residual encoding (train.experiments.two_link.ArmEncoding) against its equations.

Synthetic transitions only (no fit, no rollouts): the least-squares map against numpy's lstsq, the residual
and its inverse against the docstring's formulas, the features, serialisation, and the refusal of bad input.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from dynamics.data import Dataset
from dynamics.encoding import encoding_from_dict, encoding_to_dict
from train.experiments import two_link as tl
from train.experiments.two_link import ArmEncoding, arm_basis

DT, ALPHA = 0.1, 0.055
N = 64  # one size of data throughout: each new shape costs JAX a compilation


def _data(n: int = N, seed: int = 0) -> Dataset:
    """n random transitions: q in [−π, π), q̇ in ±5 rad/s, τ in ±3 N·m, x_next = x + a random change."""
    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.uniform(-np.pi, np.pi, (n, 2)), rng.uniform(-5, 5, (n, 2))], -1)
    u = rng.uniform(-3, 3, (n, 2))
    dx = np.concatenate([rng.normal(0, 0.3, (n, 2)), rng.normal(0, 1.0, (n, 2))], -1)
    return Dataset(*(a.astype(np.float32) for a in (x, u, x + dx)))


def _shear_target(data: Dataset) -> np.ndarray:
    """(Δq − dt q̇ − α Δq̇, Δq̇) in float64, by hand: the target W is fitted to."""
    x, xn = np.asarray(data.x, np.float64), np.asarray(data.x_next, np.float64)
    d = xn - x
    return np.concatenate([d[:, :2] - DT * x[:, 2:] - ALPHA * d[:, 2:], d[:, 2:]], -1)


# -- the basis and its least-squares weights ---------------------------------------------------------------------


def test_linear_basis_is_qdot_torque_one():
    x, u = np.array([0.3, -1.2, 2.0, -0.5]), np.array([1.5, -2.5])
    np.testing.assert_allclose(np.asarray(arm_basis("linear", x, u)), [2.0, -0.5, 1.5, -2.5, 1.0], rtol=1e-6)
    assert np.asarray(arm_basis("none", x, u)).shape == (0,)


def test_physics_basis_terms_match_the_docstring():
    q1, q2, qd1, qd2, t1, t2 = 0.3, -1.2, 2.0, -0.5, 1.5, -2.5
    c, s = np.cos(q2), np.sin(q2)
    want = [qd1, qd2, t1, t2, c * qd1, c * qd2, c * t1, c * t2, c, c * c * qd1, c * c * qd2, c * c * t1, c * c * t2,
            s * qd1**2, s * qd2**2, s * qd1 * qd2, 1.0]
    got = np.asarray(arm_basis("physics", np.array([q1, q2, qd1, qd2]), np.array([t1, t2])))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("basis", ["linear", "physics"])
def test_fitted_weights_equal_numpy_lstsq(basis):
    data = _data()
    enc = ArmEncoding.fitted(data, ridge=0.0, basis=basis)
    phi = np.asarray(arm_basis(basis, data.x, data.u), np.float64)
    w_ref, *_ = np.linalg.lstsq(phi, _shear_target(data), rcond=None)
    w = np.asarray(enc.weights)
    assert w.shape == (phi.shape[1], 4)
    np.testing.assert_allclose(w, w_ref, rtol=1e-4, atol=1e-4 * np.abs(w_ref).max())


def test_default_ridge_stays_at_lstsq():
    data = _data()
    phi = np.asarray(arm_basis("linear", data.x, data.u), np.float64)
    w_ref, *_ = np.linalg.lstsq(phi, _shear_target(data), rcond=None)
    np.testing.assert_allclose(np.asarray(ArmEncoding.fitted(data, basis="linear").weights), w_ref,
                               rtol=1e-3, atol=1e-5)


def test_fitted_recovers_a_known_linear_map_and_leaves_no_residual():
    """Data whose shear target is exactly W φ: fitted finds W, and to_local of the data is ~0."""
    rng = np.random.default_rng(1)
    w_true = rng.normal(0, 0.1, (5, 4))
    base = _data(seed=2)
    x, u = np.asarray(base.x, np.float64), np.asarray(base.u, np.float64)
    y = np.asarray(arm_basis("linear", x, u), np.float64) @ w_true  # the target: (δq, Δq̇)
    dqd = y[:, 2:]
    dq = y[:, :2] + DT * x[:, 2:] + ALPHA * dqd
    data = Dataset(*(a.astype(np.float32) for a in (x, u, x + np.concatenate([dq, dqd], -1))))
    enc = ArmEncoding.fitted(data, ridge=0.0, basis="linear")
    np.testing.assert_allclose(np.asarray(enc.weights), w_true, atol=2e-4)
    resid = np.asarray(enc.to_local(data.x, data.u, np.asarray(data.x_next) - np.asarray(data.x)))
    assert np.abs(resid).max() < 2e-4  # float32 round-off of values ~1


def test_fitted_without_a_basis_has_no_weights():
    enc = ArmEncoding.fitted(_data(), trig=(1,))
    assert enc.basis == "none" and enc.weights == () and enc.trig == (1,)


def test_accurate_encoding_is_the_linear_basis_with_cos_sin_q2():
    enc = ArmEncoding.fitted(_data(), **tl.ACCURATE_ENCODING)
    assert (enc.basis, enc.trig, np.asarray(enc.weights).shape) == ("linear", (1,), (5, 4))


# -- delta / compose, to_local / from_local ----------------------------------------------------------------------


def test_delta_and_compose_round_trip():
    data = _data()
    enc = ArmEncoding()
    d = np.asarray(enc.delta(data.x, data.x_next))
    np.testing.assert_array_equal(d, np.asarray(data.x_next) - np.asarray(data.x))
    np.testing.assert_allclose(np.asarray(enc.compose(data.x, d)), data.x_next, rtol=0, atol=1e-6)


def test_to_local_is_the_shear_minus_the_fixed_map():
    data = _data()
    enc = ArmEncoding.fitted(data, basis="linear")
    d = np.asarray(data.x_next) - np.asarray(data.x)
    want = _shear_target(data) - np.asarray(arm_basis("linear", data.x, data.u), np.float64) @ np.asarray(
        enc.weights)
    np.testing.assert_allclose(np.asarray(enc.to_local(data.x, data.u, d)), want, atol=1e-5)


@pytest.mark.parametrize("basis", ["none", "linear", "physics"])
def test_from_local_inverts_to_local(basis):
    data = _data()
    enc = ArmEncoding.fitted(data, basis=basis, trig=(0, 1))
    d = np.asarray(data.x_next) - np.asarray(data.x)
    local = enc.to_local(data.x, data.u, d)
    back, _ = enc.from_local(data.x, data.u, local, np.ones_like(d))
    np.testing.assert_allclose(np.asarray(back), d, rtol=1e-5, atol=1e-5)


def test_from_local_maps_the_variance_by_the_shear():
    """var Δq = v_q + α² v_q̇ (the shear's unit-Jacobian map, independent entries); var Δq̇ = v_q̇; W φ adds none."""
    data = _data()
    enc = ArmEncoding.fitted(data, basis="linear", alpha=0.2)
    var = np.random.default_rng(3).uniform(0.1, 2.0, (N, 4)).astype(np.float32)
    _, v = enc.from_local(data.x, data.u, np.zeros((N, 4), np.float32), var)
    v = np.asarray(v)
    np.testing.assert_allclose(v[:, :2], var[:, :2] + 0.04 * var[:, 2:], rtol=1e-6)
    np.testing.assert_allclose(v[:, 2:], var[:, 2:], rtol=1e-6)


def test_from_local_variance_matches_a_sampled_shear():
    """The mapped variance is that of samples pushed through the inverse map (local entries independent)."""
    rng = np.random.default_rng(4)
    enc = ArmEncoding(alpha=0.5)
    x, u = np.array([0.1, 0.2, 1.0, -1.0], np.float32), np.zeros(2, np.float32)
    sd = np.array([0.1, 0.2, 0.3, 0.4])
    local = (rng.normal(size=(200_000, 4)) * sd).astype(np.float32)
    back, _ = enc.from_local(x, u, local, np.zeros_like(local))
    _, v = enc.from_local(x, u, np.zeros(4, np.float32), (sd**2).astype(np.float32))
    np.testing.assert_allclose(np.var(np.asarray(back), 0), np.asarray(v), rtol=0.02)


# -- features ----------------------------------------------------------------------------------------------------


def test_features_are_state_then_cos_sin_of_trig_then_torque():
    enc = ArmEncoding(trig=(1, 0))
    x, u = np.array([0.3, -1.2, 2.0, -0.5]), np.array([1.5, -2.5])
    want = [0.3, -1.2, 2.0, -0.5, np.cos(-1.2), np.cos(0.3), np.sin(-1.2), np.sin(0.3), 1.5, -2.5]
    f = np.asarray(enc.features(x, u))
    assert enc.feature_dim == 10 == f.shape[-1]
    np.testing.assert_allclose(f, want, rtol=1e-6)


def test_features_broadcast_a_shared_action():
    enc = ArmEncoding(trig=(1,))
    x = np.asarray(_data().x)
    f = np.asarray(enc.features(x, np.array([1.0, 2.0])))
    assert f.shape == (N, 8)
    np.testing.assert_allclose(f[:, -2:], np.tile([1.0, 2.0], (N, 1)))
    np.testing.assert_allclose(f[:, 4] ** 2 + f[:, 5] ** 2, 1.0, rtol=1e-6)


# -- serialisation -----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kw", [{}, {"trig": (1,), "basis": "linear"}, {"basis": "physics", "alpha": 0.0}])
def test_dict_round_trip_through_json_gives_an_equal_encoding(kw):
    enc = ArmEncoding.fitted(_data(), **kw)
    back = encoding_from_dict(json.loads(json.dumps(encoding_to_dict(enc))))
    assert isinstance(back, ArmEncoding) and back == enc
    assert encoding_to_dict(enc)["name"] == "two-link"


# -- refusals ----------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kw, match", [
    ({"trig": (4,)}, "trig"), ({"trig": (1, 1)}, "trig"), ({"dt": -0.1}, "dt"), ({"alpha": float("nan")}, "alpha"),
    ({"basis": "cubic"}, "basis"), ({"basis": "linear"}, "needs its weights"),
    ({"basis": "linear", "weights": ((0.0,) * 4,) * 4}, "5 rows of 4"),
    ({"basis": "linear", "weights": ((0.0,) * 3,) * 5}, "5 rows of 4"),
    ({"basis": "linear", "weights": ((float("inf"),) + (0.0,) * 3,) * 5}, "finite"),
    ({"weights": ((0.0,) * 4,)}, "0 rows"),
])
def test_constructor_refuses_bad_arguments(kw, match):
    with pytest.raises(ValueError, match=match):
        ArmEncoding(**kw)


def test_fitted_refuses_wrong_shapes():
    d = _data()
    bad = [Dataset(d.x[:, :3], d.u, d.x_next[:, :3]), Dataset(d.x, d.u[:, :1], d.x_next),
           Dataset(d.x, d.u[:N // 2], d.x_next), Dataset(d.x, d.u, d.x_next[:N // 2]),
           Dataset(d.x[0], d.u[0], d.x_next[0])]
    for data in bad:
        with pytest.raises(ValueError, match=r"dataset(\.x|\.u)? (must have shape|shapes disagree)"):
            ArmEncoding.fitted(data, basis="linear")


@pytest.mark.parametrize("field", ["x", "u", "x_next"])
def test_fitted_refuses_non_finite_data(field):
    d = _data()._asdict()
    d[field] = np.array(d[field])
    d[field][3, 1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        ArmEncoding.fitted(Dataset(**d), basis="linear")


def test_fitted_refuses_a_torque_that_never_varies():
    """τ1 constant is a copy of the constant term: Φ has rank 4 < 5 and W is not determined."""
    d = _data()
    u = np.array(d.u)
    u[:, 0] = 1.0
    with pytest.raises(ValueError, match="rank 4"):
        ArmEncoding.fitted(d._replace(u=u), basis="linear")


def test_fitted_refuses_fewer_transitions_than_basis_functions():
    with pytest.raises(ValueError, match="at least 17 transitions"):
        ArmEncoding.fitted(_data(16), basis="physics")


def test_fitted_refuses_a_bad_ridge():
    for ridge in (-1e-6, float("nan")):
        with pytest.raises(ValueError, match="ridge"):
            ArmEncoding.fitted(_data(), ridge=ridge, basis="linear")
