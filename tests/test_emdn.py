"""E-MDN ensemble: eqs. 3.2–3.5 against numpy, the randomized prior, training, and the thesis setting."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from dynamics.emdn import HOLE_FRACTION, EMDN, ensemble_moments, hole_pair, mixture_moments, mixture_nll
from dynamics.encoding import StateCoding, wrap_angle
from train.fitting.emdn import FINAL_LR_FRACTION, FitConfig, adversarial_inputs, fit, member_losses, optimizer, training_loss


class Data:
    """A Dataset-like triple (x, u, x_next)."""

    def __init__(self, x, u, x_next):
        self.x, self.u, self.x_next = x, u, x_next


def toy_push(n, seed=0):
    """Position-independent pushes: the box moves 0.3 m in direction θ + 2πu and turns 0.2 sin(4πu)."""
    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.uniform(0, 10, (n, 2)), rng.uniform(-np.pi, np.pi, (n, 1))], 1).astype(np.float32)
    u = rng.uniform(0, 1, (n, 1)).astype(np.float32)
    a = x[:, 2] + 2 * np.pi * u[:, 0]
    xn = x.copy()
    xn[:, 0] += 0.3 * np.cos(a) + 0.01 * rng.normal(size=n)
    xn[:, 1] += 0.3 * np.sin(a) + 0.01 * rng.normal(size=n)
    xn[:, 2] = np.angle(np.exp(1j * (x[:, 2] + 0.2 * np.sin(4 * np.pi * u[:, 0]))))
    return Data(x, u, xn.astype(np.float32))


def prepared(model, ds, seed=0):
    """init + data normalisation + conditioned prior, in one compiled call (untrained networks)."""

    @jax.jit
    def run(x, u, xn):
        p = model.init(jax.random.PRNGKey(seed))
        p = model.with_normalisation(p, x, u, xn)
        return model.condition_prior(p, x, jax.random.PRNGKey(seed + 1))

    return run(ds.x, ds.u, ds.x_next)


@pytest.fixture(scope="module")
def small():
    """A 3-member, 2-component model with data normalisation and a conditioned prior (untrained nets)."""
    model = EMDN(3, 1, members=3, components=2, hidden=(16,), angle_dims=(2,), prior_dims=(0, 1), prior_nodes=8)
    ds = toy_push(200)
    return model, prepared(model, ds), ds


@pytest.fixture(scope="module")
def small_push():
    """`small` with the push world's encoding (push-frame output)."""
    from sims.push import PushEncoding

    model = EMDN(3, 1, members=3, components=2, hidden=(16,), prior_nodes=8, encoding=PushEncoding())
    ds = toy_push(200)
    return model, prepared(model, ds), ds


# ------------------------------------------------------------------------------------ equations
def test_mixture_and_ensemble_moments_match_numpy_eqs_3_4_3_5():
    rng = np.random.default_rng(0)
    M, B, K, d = 4, 6, 3, 2
    logits, mu = rng.normal(size=(M, B, K)), rng.normal(size=(M, B, K, d))
    sigma = rng.uniform(0.1, 2.0, (M, B, K, d))
    pi = np.exp(logits) / np.exp(logits).sum(-1, keepdims=True)
    mean_m = np.einsum("mbk,mbkd->mbd", pi, mu)
    var_m = np.einsum("mbk,mbkd->mbd", pi, sigma**2 + mu**2) - mean_m**2
    got_mean_m, got_var_m = mixture_moments(jnp.asarray(logits), jnp.asarray(mu), jnp.asarray(sigma))
    np.testing.assert_allclose(got_mean_m, mean_m, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(got_var_m, var_m, rtol=1e-5, atol=1e-6)

    mu_star = mean_m.mean(0)  # eq. 3.4
    var_star = (var_m + mean_m**2).mean(0) - mu_star**2  # eq. 3.5
    mean, var, epi = ensemble_moments(jnp.asarray(mean_m), jnp.asarray(var_m))
    np.testing.assert_allclose(mean, mu_star, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(var, var_star, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(epi, mean_m.var(0), rtol=1e-5, atol=1e-6)


def test_predict_is_eq_3_5_of_the_members_raw_outputs(small):
    model, p, ds = small
    x, u = ds.x[:7], ds.u[:7]
    out = model.outputs(p, model.encode(p, x, u))
    logits, mu, sigma = (np.asarray(a, np.float64) for a in out)
    s, c = np.asarray(p["norm"]["out_std"]), np.asarray(p["norm"]["out_mean"])
    pi = np.exp(logits) / np.exp(logits).sum(-1, keepdims=True)
    mean_m = np.einsum("mbk,mbkd->mbd", pi, mu * s + c)
    second = np.einsum("mbk,mbkd->mbd", pi, (sigma * s) ** 2 + (mu * s + c) ** 2)
    mu_star = mean_m.mean(0)
    var_star = second.mean(0) - mu_star**2
    pred = model.predict(p, x, u)
    expect = x + mu_star
    expect[:, 2] = np.angle(np.exp(1j * expect[:, 2]))
    np.testing.assert_allclose(pred.mean, expect, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(pred.var, var_star, rtol=1e-3, atol=1e-6)
    np.testing.assert_allclose(pred.epistemic, mean_m.var(0), rtol=1e-3, atol=1e-7)


@pytest.mark.parametrize("basis", ["spline", "rbf", "fourier", "additive"])
def test_fused_member_evaluation_equals_the_per_member_training_path(basis):
    angles = () if basis == "additive" else (2,)  # additive: a pair of prior dims, (x, y) and θ here
    model = EMDN(3, 1, members=3, components=2, hidden=(8,), angle_dims=angles, prior_basis=basis,
                 prior_nodes=8, rbf_centres=32, fourier_features=16)
    ds = toy_push(100, seed=4)
    p = prepared(model, ds)
    h = model.encode(p, ds.x[:9], ds.u[:9])
    fused = model.outputs(p, h)
    single = jax.vmap(model.member_apply, in_axes=(0, 0, None, None))(p["net"], p["fixed"], p["norm"], h)
    for a, b in zip(fused, single):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)


def test_one_component_member_is_a_gaussian():
    model = EMDN(3, 1, members=1, components=1, hidden=(8,), angle_dims=(2,), prior_basis="none",
                 activation="tanh")  # un-normalised: SiLU's unbounded outputs put the log density at 1e6, past float32
    p = model.init(jax.random.PRNGKey(3))
    ds = toy_push(5, seed=1)
    pred = model.predict(p, ds.x, ds.u)
    assert np.allclose(pred.epistemic, 0.0)
    delta = np.asarray(StateCoding(3, 1, (2,)).delta(ds.x, ds.x_next))
    mean_delta = np.asarray(StateCoding(3, 1, (2,)).delta(ds.x, pred.mean))
    expect = stats.norm.logpdf(delta, mean_delta, np.sqrt(np.asarray(pred.var))).sum(-1)
    np.testing.assert_allclose(model.log_prob(p, ds.x, ds.u, ds.x_next), expect, rtol=1e-4, atol=1e-4)


def test_mixture_nll_is_log_sum_exp_of_weighted_gaussians():
    rng = np.random.default_rng(1)
    logits, mu, sigma = rng.normal(size=3), rng.normal(size=(3, 2)), rng.uniform(0.5, 2, (3, 2))
    y = rng.normal(size=2)
    pi = np.exp(logits) / np.exp(logits).sum()
    dens = sum(pi[k] * np.prod(stats.norm.pdf(y, mu[k], sigma[k])) for k in range(3))
    assert float(mixture_nll(logits, mu, sigma, y)) == pytest.approx(-np.log(dens), rel=1e-5)
    far = float(mixture_nll(logits, mu, sigma * 1e-3, y + 50.0))  # log-sum-exp: no underflow to inf
    assert np.isfinite(far) and far > 1e6


def test_nll_gradient_is_finite_also_far_from_the_data(small):
    model, p, ds = small
    h = model.encode(p, ds.x[:16], ds.u[:16])
    y = model.encode_target(p, ds.x[:16], ds.x_next[:16]) * 100.0  # targets far outside the mixture
    net0 = jax.tree_util.tree_map(lambda a: a[0], p["net"])
    fixed0 = jax.tree_util.tree_map(lambda a: a[0], p["fixed"])
    g = jax.jit(jax.grad(lambda n: jnp.mean(model.member_nll(n, fixed0, p["norm"], h, y))))(net0)
    leaves = jax.tree_util.tree_leaves(g)
    assert all(bool(jnp.all(jnp.isfinite(a))) for a in leaves)
    assert sum(float(jnp.sum(jnp.abs(a))) for a in leaves) > 0


# ---------------------------------------------------------------------------- shapes and sampling
def test_predict_broadcasts_leading_axes_and_matches_items(small):
    model, p, ds = small
    x = jnp.asarray(ds.x[:4])[:, None, :]  # (4, 1, 3)
    u = jnp.asarray(ds.u[:5])[None, :, :]  # (1, 5, 1)
    pred = model.predict(p, x, u)
    assert pred.mean.shape == pred.var.shape == pred.epistemic.shape == (4, 5, 3)
    one = model.predict(p, x[2, 0], u[0, 3])
    np.testing.assert_allclose(pred.mean[2, 3], one.mean, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(pred.var[2, 3], one.var, rtol=1e-5, atol=1e-7)
    assert bool(jnp.all((pred.mean[..., 2] > -math.pi) & (pred.mean[..., 2] <= math.pi)))
    fm = jax.jit(model.bind(p))
    np.testing.assert_allclose(fm(x, u).mean, pred.mean, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("fixture", ["small", "small_push"])
def test_sample_moments_match_prediction(fixture, request):
    model, p, ds = request.getfixturevalue(fixture)
    x, u = jnp.asarray([4.0, 6.0, 0.3]), jnp.asarray([0.3])
    n = 40000
    xs = model.sample(p, jax.random.PRNGKey(5), jnp.broadcast_to(x, (n, 3)), jnp.broadcast_to(u, (n, 1)))
    pred = model.predict(p, x, u)
    d = np.asarray(StateCoding(3, 1, (2,)).delta(x, xs))
    dm = np.asarray(StateCoding(3, 1, (2,)).delta(x, pred.mean))
    sd = np.sqrt(np.asarray(pred.var))
    np.testing.assert_allclose(d.mean(0), dm, atol=4 * sd.max() / np.sqrt(n) + 1e-3)
    np.testing.assert_allclose(d.std(0), sd, rtol=0.03)
    # a fixed member draws from that member only
    mean_m, _ = model.member_moments(p, x, u)
    x1 = model.sample(p, jax.random.PRNGKey(6), jnp.broadcast_to(x, (n, 3)), jnp.broadcast_to(u, (n, 1)), member=1)
    d1 = np.asarray(StateCoding(3, 1, (2,)).delta(x, x1))
    np.testing.assert_allclose(d1.mean(0), mean_m[1], atol=0.02 * sd.max() + 1e-3)
    again = model.sample(p, jax.random.PRNGKey(5), jnp.broadcast_to(x, (n, 3)), jnp.broadcast_to(u, (n, 1)))
    np.testing.assert_array_equal(again, xs)


def test_angle_change_is_wrapped_in_encoding():
    c = StateCoding(3, 1, (2,))
    d = c.delta(jnp.array([0.0, 0.0, 3.1]), jnp.array([0.0, 0.0, -3.1]))
    assert float(d[2]) == pytest.approx(2 * math.pi - 6.2, abs=1e-5)
    assert float(c.compose(jnp.array([0.0, 0.0, 3.1]), d)[2]) == pytest.approx(-3.1, abs=1e-5)
    f = c.features(jnp.array([1.0, 2.0, math.pi / 2]), jnp.array([0.5]))
    np.testing.assert_allclose(f, [1.0, 2.0, 0.0, 1.0, 0.5], atol=1e-6)
    assert float(wrap_angle(jnp.array(-math.pi))) == pytest.approx(math.pi)


# ------------------------------------------------------------------------------------- encodings
def _rotations(model, x, u):
    """cos ψ, sin ψ of the push encoding's frame, read from its raw features."""
    f = np.asarray(model.coding.features(x, u), np.float64)
    return f[:, 2], f[:, 3]


@pytest.mark.parametrize("components", [2, 1])
def test_predict_with_an_encoding_combines_the_members_world_frame_moments(small_push, components):
    """Per member the world-frame mixture of its components N(R μ_k, R diag(σ_k²) Rᵀ): its mean and the diagonal
    of its covariance; then eqs. 3.4-3.5 over the members (K = 1 takes a shorter path)."""
    model, p, ds = small_push
    if components == 1:
        model = dataclasses.replace(model, components=1)
        p = prepared(model, ds)
    x, u = ds.x[:7], ds.u[:7]
    out = model.outputs(p, model.encode(p, x, u))
    logits, mu, sigma = (np.asarray(a, np.float64) for a in out)
    s, c = np.asarray(p["norm"]["out_std"]), np.asarray(p["norm"]["out_mean"])
    pi = np.exp(logits) / np.exp(logits).sum(-1, keepdims=True)
    loc, sd = mu * s + c, sigma * s  # (M, B, K, 3) each component, local frame
    cs, sn = (a[:, None] for a in _rotations(model, x, u))  # (B, 1)
    mu_w = np.stack([cs * loc[..., 0] - sn * loc[..., 1], sn * loc[..., 0] + cs * loc[..., 1], loc[..., 2]], -1)
    var_w = np.stack([cs**2 * sd[..., 0] ** 2 + sn**2 * sd[..., 1] ** 2, sn**2 * sd[..., 0] ** 2 + cs**2 * sd[..., 1] ** 2,
                      sd[..., 2] ** 2], -1)  # diag(R diag(σ²) Rᵀ) of each component
    mean_m = np.einsum("mbk,mbkd->mbd", pi, mu_w)
    var_m = np.einsum("mbk,mbkd->mbd", pi, var_w + mu_w**2) - mean_m**2
    got_mean_m, got_var_m = model.member_moments(p, x, u)
    np.testing.assert_allclose(got_mean_m, mean_m, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(got_var_m, var_m, rtol=1e-3, atol=1e-6)
    pred = model.predict(p, x, u)
    expect = x + mean_m.mean(0)
    expect[:, 2] = np.angle(np.exp(1j * expect[:, 2]))
    np.testing.assert_allclose(pred.mean, expect, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(pred.epistemic, mean_m.var(0), rtol=1e-3, atol=1e-7)
    np.testing.assert_allclose(pred.var, var_m.mean(0) + mean_m.var(0), rtol=1e-3, atol=1e-6)


def test_log_prob_with_an_encoding_is_the_world_frame_mixture_density(small_push):
    """log p(x') = log Σ_mk π_mk/M N(Δ; R μ_mk, R diag(σ_mk²) Rᵀ): a rotation changes no density."""
    model, p, ds = small_push
    x, u, xn = ds.x[:5], ds.u[:5], ds.x_next[:5]
    out = model.outputs(p, model.encode(p, x, u))
    logits, mu, sigma = (np.asarray(a, np.float64) for a in out)
    s, c = np.asarray(p["norm"]["out_std"], np.float64), np.asarray(p["norm"]["out_mean"], np.float64)
    mu, sd = mu * s + c, sigma * s
    delta = np.asarray(model.coding.delta(x, xn), np.float64)
    cs, sn = _rotations(model, x, u)
    expect = []
    for b in range(len(x)):
        R = np.eye(3)
        R[:2, :2] = [[cs[b], -sn[b]], [sn[b], cs[b]]]
        terms = []
        for m in range(model.members):
            logpi = logits[m, b] - np.log(np.exp(logits[m, b]).sum())
            for k in range(model.components):
                cov = R @ np.diag(sd[m, b, k] ** 2) @ R.T
                terms.append(logpi[k] + stats.multivariate_normal.logpdf(delta[b], R @ mu[m, b, k], cov))
        expect.append(np.logaddexp.reduce(terms) - np.log(model.members))
    np.testing.assert_allclose(model.log_prob(p, x, u, xn), expect, rtol=1e-4, atol=1e-3)


def test_encoding_is_validated_and_round_trips_by_name():
    from dynamics.encoding import encoding_from_dict, encoding_to_dict
    from sims.push import PushEncoding

    enc = PushEncoding((0.4, 0.2), heading=False)
    model = EMDN(3, 1, encoding=enc)
    assert model.angle_dims == (2,) and model.prior_dims == (0, 1) and model.prior_basis == "spline"
    assert model.config_dict()["encoding"] == {"name": "push", "config": {"box_size": [0.4, 0.2], "heading": False}}
    assert EMDN(**model.config_dict()) == model
    assert EMDN(3, 1, angle_dims=(2,)).config_dict()["encoding"] is None
    assert encoding_from_dict(encoding_to_dict(StateCoding(4, 2, (1,)))) == StateCoding(4, 2, (1,))
    with pytest.raises(ValueError, match="encoding is for state_dim 3, action_dim 1"):
        EMDN(4, 1, encoding=enc)
    with pytest.raises(ValueError, match="differ from the encoding's"):
        EMDN(3, 1, angle_dims=(1,), encoding=enc)
    with pytest.raises(ValueError, match="must be a dynamics.encoding.Encoding"):
        EMDN(3, 1, encoding=object())
    with pytest.raises(ValueError, match="unknown encoding 'nope'"):
        EMDN(3, 1, encoding={"name": "nope", "config": {}})
    model = EMDN(3, 1, members=2, hidden=(4,), prior_nodes=6, encoding=enc)
    ds = toy_push(30)
    p = prepared(model, ds)
    with pytest.raises(ValueError, match="needs the actions u"):
        model.encode_target(p, ds.x, ds.x_next)


# ------------------------------------------------------------------------------ randomized prior
def test_prior_conditioning_is_the_ridge_solution(small):
    model, p, ds = small
    pos = jnp.asarray(ds.x[:, :2])
    w, node = model._spline_basis(pos, p["norm"])
    B = np.zeros((len(pos), model.basis_size))
    np.add.at(B, (np.arange(len(pos))[:, None], np.asarray(node)), np.asarray(w))
    W = np.asarray(p["fixed"]["prior"][0], np.float64)
    lam = model.prior_ridge
    L = -np.linalg.solve(B.T @ B + lam * np.eye(B.shape[1]), B.T @ B @ W)
    np.testing.assert_allclose(p["fixed"]["table"][0], W + L, rtol=1e-3, atol=1e-3)
    np.testing.assert_allclose(np.sum(np.asarray(w) ** 2, -1), 1.0, rtol=1e-5)  # unit prior variance


def test_conditioned_prior_vanishes_at_data_and_keeps_its_spread_in_a_gap():
    model = EMDN(3, 1, members=32, hidden=(4,), angle_dims=(2,), prior_dims=(0, 1), prior_nodes=25, prior_ridge=1e-3)
    ds = toy_push(2500, seed=2)
    keep = np.linalg.norm(ds.x[:, :2] - 5.0, axis=1) > 1.5
    ds = Data(ds.x[keep], ds.u[keep], ds.x_next[keep])
    p = prepared(model, ds)
    g = jax.vmap(model.prior_term, in_axes=(0, None, None))
    at_data = np.asarray(g(p["fixed"], p["norm"], jnp.asarray(ds.x[:200, :2])))
    centre = np.asarray(g(p["fixed"], p["norm"], jnp.asarray([[5.0, 5.0], [5.3, 4.8]])))
    assert np.sqrt(np.mean(at_data**2)) < 0.1  # cancelled where there are data
    assert 0.7 < np.std(centre) < 1.3  # ~ N(0, 1) across members in the gap


def test_rbf_prior_conditioning_is_the_ridge_solution_and_has_unit_variance():
    model = EMDN(4, 1, members=2, hidden=(4,), prior_basis="rbf", rbf_centres=64, prior_perturb=True)
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (150, 4)).astype(np.float32)
    ds = Data(x, rng.uniform(-1, 1, (150, 1)).astype(np.float32), x + 0.1)
    p = prepared(model, ds)
    B = np.asarray(model._rbf_basis(jnp.asarray(x), p["norm"]), np.float64)  # (n, J)
    np.testing.assert_allclose(np.sum(B**2, -1), 1.0, rtol=1e-5)  # unit prior variance, at the data ...
    far = np.asarray(model._rbf_basis(jnp.full((1, 4), 50.0), p["norm"]))
    np.testing.assert_allclose(np.sum(far**2, -1), 1.0, rtol=1e-5)  # ... and far from them (no underflow)
    # the perturbed targets of member m: eps with the key that `prepared` passed
    eps = math.sqrt(model.prior_ridge) * jax.random.normal(jax.random.PRNGKey(1), (2, 150, 4), jnp.float32)
    for m in range(2):
        W = np.asarray(p["fixed"]["prior"][m], np.float64)
        L = -np.linalg.solve(B.T @ B + model.prior_ridge * np.eye(64), B.T @ (B @ W + np.asarray(eps[m])))
        table = np.asarray(p["fixed"]["table"][m], np.float64)
        np.testing.assert_allclose(table, W + L, atol=1e-2)  # float32 normal equations
        np.testing.assert_allclose(B @ table, B @ (W + L), atol=1e-3)  # the prior at the data


def _tube_data(n, seed=0):
    """n states uniform in [−1, 1]^4 less a tube |(x1, x3) − (0.2, −0.3)| < 0.35 (all x0, x2), u ∈ [−1, 1]."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 1, (3 * n, 4))
    x = x[np.hypot(x[:, 1] - 0.2, x[:, 3] + 0.3) > 0.35][:n].astype(np.float32)
    return Data(x, rng.uniform(-1, 1, (n, 1)).astype(np.float32), x + 0.1)


def test_hole_pair_finds_the_pair_of_dims_that_a_tube_lesion_empties():
    x = _tube_data(3000).x
    z = (x - x.min(0)) / (x.max(0) - x.min(0))
    pair, hole = hole_pair(jnp.asarray(z), 22)
    assert tuple(np.asarray(pair)) == (1, 3)
    # the tube's cross-section: π 0.35² / 2² ≈ 9.6 % of the (x1, x3) square, less its boundary cells
    assert 0.05 < float(hole) < 0.1
    full = np.random.default_rng(1).uniform(0, 1, (3000, 4)).astype(np.float32)  # no hole: chance level
    assert abs(float(hole_pair(jnp.asarray(full), 22)[1])) < 2e-3 < HOLE_FRACTION


def test_additive_prior_is_the_ridge_solution_and_its_pair_spline_keeps_the_tube_uncertain():
    model = EMDN(4, 1, members=2, hidden=(4,), rbf_centres=64, prior_basis="additive")  # 25² pair nodes
    ds = _tube_data(1500)
    p = prepared(model, ds)
    assert tuple(np.asarray(p["norm"]["pair"])) == (1, 3) and float(p["norm"]["pair_weight"]) == 1.0
    B = np.asarray(model._dense_basis(jnp.asarray(ds.x), p["norm"]), np.float64)  # (n, 64 + 625)
    assert B.shape == (1500, 64 + 25**2)
    np.testing.assert_allclose(np.sum(B**2, -1), 2.0, rtol=1e-5)  # g_rbf + g_pair: unit variance each
    for m in range(2):
        W = np.asarray(p["fixed"]["prior"][m], np.float64)
        L = -np.linalg.solve(B.T @ B + model.prior_ridge * np.eye(B.shape[1]), B.T @ (B @ W))
        np.testing.assert_allclose(np.asarray(p["fixed"]["table"][m], np.float64), W + L, atol=1e-2)
    # in the tube (any x0, x2) the members' priors keep their spread; at the data they vanish
    rng = np.random.default_rng(5)
    tube = np.stack([rng.uniform(-1, 1, 200), 0.2 + 0.1 * rng.normal(size=200), rng.uniform(-1, 1, 200),
                     -0.3 + 0.1 * rng.normal(size=200)], -1).astype(np.float32)
    g = lambda x: np.asarray(jax.vmap(model.prior_term, in_axes=(0, None, None))(p["fixed"], p["norm"], jnp.asarray(x)))
    assert np.std(g(tube)) > 0.3 > 10 * np.std(g(ds.x)), (np.std(g(tube)), np.std(g(ds.x)))
    # data without a hole switch the pair spline off: the rbf basis alone
    ball, _ = lesioned_system(4, 600)
    q = prepared(model, ball)
    assert float(q["norm"]["pair_weight"]) == 0.0


def test_default_prior_basis_is_the_spline_on_two_prior_dims_and_additive_beyond():
    from sims import PushEncoding

    push = EMDN(3, 1, encoding=PushEncoding())  # an encoding's prior reads its non-angle entries: the position
    assert push.prior_basis == "spline" and push.basis_size == 25**2 and push.prior_dims == (0, 1)
    assert push.config_dict()["prior_basis"] == "spline"
    raw = EMDN(3, 1, angle_dims=(2,))  # the default coding's prior reads every entry, θ as its wrapped value
    assert raw.prior_dims == (0, 1, 2) and raw.prior_basis == "additive"
    assert EMDN(3, 1, angle_dims=(2,), prior_dims=(0, 1)).prior_basis == "spline"
    assert EMDN(1, 0).prior_basis == "spline"
    for d in (3, 4, 6):
        assert EMDN(d, 1).prior_basis == "additive" and EMDN(d, 1).basis_size == 128 + 25**2
    assert EMDN(6, 1, prior_dims=(0, 3)).prior_basis == "spline"
    pendulum = EMDN(2, 1, angle_dims=(0,))  # (q, q̇): a lesion in q is seen
    assert pendulum.prior_dims == (0, 1) and pendulum.prior_basis == "spline"
    with pytest.raises(ValueError, match="prior_dims must be state entries"):
        EMDN(3, 1, encoding=PushEncoding(), prior_dims=(2,))
    with pytest.raises(ValueError, match="must not repeat"):
        EMDN(3, 1, prior_dims=(0, 0))
    with pytest.raises(ValueError, match="spline nodes is too many"):
        EMDN(3, 1, prior_basis="spline")


# ------------------------------------------------------------------------------------- training
def test_training_loss_is_the_sum_over_members_of_their_mean_mixture_nll():
    model = EMDN(2, 1, members=2, components=2, hidden=(4,), prior_nodes=6)
    rng = np.random.default_rng(7)
    x = rng.uniform(-1, 1, (40, 2)).astype(np.float32)
    p = prepared(model, Data(x, rng.uniform(-1, 1, (40, 1)).astype(np.float32), x + rng.normal(0, 0.1, x.shape).astype(np.float32)))
    h = jnp.asarray(rng.normal(size=(2, 3, model.coding.feature_dim)), jnp.float32)  # (M, B, F)
    y = jnp.asarray(rng.normal(size=(2, 3, 2)), jnp.float32)  # (M, B, dx)
    outs = jax.jit(jax.vmap(model.member_apply, in_axes=(0, 0, None, 0)))(p["net"], p["fixed"], p["norm"], h)
    expect = []
    for m in range(2):  # scipy: -mean_b log sum_k pi_k prod_d N(y_d | mu_kd, sigma_kd)
        logits, mu, sigma = (np.asarray(a[m], np.float64) for a in outs)
        pi = np.exp(logits) / np.exp(logits).sum(-1, keepdims=True)
        dens = np.sum(pi * np.prod(stats.norm.pdf(np.asarray(y[m])[:, None, :], mu, sigma), -1), -1)  # (B,)
        expect.append(-np.mean(np.log(dens)))
    losses = jax.jit(member_losses, static_argnums=0)
    loss = jax.jit(training_loss, static_argnums=0)
    np.testing.assert_allclose(losses(model, p["net"], p["fixed"], p["norm"], h, y), expect, rtol=1e-5)
    total, per_member = loss(model, p["net"], p["fixed"], p["norm"], h, y)
    np.testing.assert_allclose(per_member, expect, rtol=1e-5)
    assert float(total) == pytest.approx(sum(expect), rel=1e-5)
    # adversarial training adds the loss at h + step · sign(grad): a zero step counts the clean loss twice
    total2, _ = loss(model, p["net"], p["fixed"], p["norm"], h, y, jnp.zeros(model.coding.feature_dim))
    assert float(total2) == pytest.approx(2 * sum(expect), rel=1e-5)


def test_beta_nll_and_precomputed_prior_against_their_equations():
    """β-NLL (K = 1): Σ_d stop_grad(σ_d^2β) · (½ z_d² + log σ_d + ½ log 2π), batch mean; the fixed parts from
    `EMDN.offsets` (prior + [h, 1] A) passed in give the computed loss (the fit's shortcut)."""
    model = EMDN(2, 1, members=2, hidden=(4,), prior_nodes=6)  # K = 1, the spline prior
    rng = np.random.default_rng(8)
    x = rng.uniform(-1, 1, (40, 2)).astype(np.float32)
    p = prepared(model, Data(x, rng.uniform(-1, 1, (40, 1)).astype(np.float32), x + rng.normal(0, 0.1, x.shape).astype(np.float32)))
    h = jnp.asarray(rng.normal(size=(2, 3, model.coding.feature_dim)), jnp.float32)
    y = jnp.asarray(rng.normal(size=(2, 3, 2)), jnp.float32)
    _, mu, sigma = (np.asarray(a, np.float64)[..., 0, :] for a in
                    jax.vmap(model.member_apply, in_axes=(0, 0, None, 0))(p["net"], p["fixed"], p["norm"], h))
    per_dim = 0.5 * ((np.asarray(y) - mu) / sigma) ** 2 + np.log(sigma) + 0.5 * np.log(2 * np.pi)
    losses = jax.jit(member_losses, static_argnums=(0, 6))  # static: β = 0 is the plain NLL's code path
    want = np.mean(np.sum(sigma ** (2 * 0.5) * per_dim, -1), -1)  # β = 0.5
    np.testing.assert_allclose(losses(model, p["net"], p["fixed"], p["norm"], h, y, 0.5), want, rtol=1e-5)
    plain = losses(model, p["net"], p["fixed"], p["norm"], h, y)
    np.testing.assert_allclose(plain, np.mean(np.sum(per_dim, -1), -1), rtol=1e-5)  # β = 0: the plain NLL
    # member m's fixed part at its own batch: row m of offsets at h[m], the prior plus the linear residual's part
    g = jnp.stack([model.offsets(p, h[m])[m] for m in range(2)])
    assert float(jnp.max(jnp.abs(model.prior_means(p, h)))) > 1e-3  # the prior is there to be added
    lin = np.asarray(p["norm"]["linear"])
    np.testing.assert_allclose(g - jnp.stack([model.prior_means(p, h[m])[m] for m in range(2)]),
                               np.asarray(h) @ lin[:-1] + lin[-1], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(member_losses(model, p["net"], p["fixed"], p["norm"], h, y, prior=g), plain, rtol=1e-5)
    with pytest.raises(ValueError, match="beta_nll"):
        FitConfig(beta_nll=1.5)


def test_adversarial_inputs_step_along_the_gradient_sign():
    h = jnp.array([[0.5, -1.0], [2.0, 0.0]])
    step = jnp.array([0.1, 0.2])
    adv = adversarial_inputs(lambda hh: jnp.sum(hh**2 * jnp.array([1.0, -1.0])), h, step)
    # ∂/∂h = (2h₀, −2h₁): signs (+, +) and (+, 0) -> sign(0) = 0 leaves an input where it is
    np.testing.assert_allclose(adv, [[0.6, -0.8], [2.1, 0.0]], rtol=1e-6)


def test_fit_history_and_determinism_on_tiny_data():
    model = EMDN(3, 1, members=2, hidden=(8,), angle_dims=(2,), prior_dims=(0, 1), prior_nodes=6)
    ds = toy_push(120, seed=3)
    cfg = FitConfig(max_epochs=6, batch_size=32, patience=50, progress=False, bootstrap=True)
    p1, h1 = fit(model, ds, jax.random.PRNGKey(0), cfg)
    p2, h2 = fit(model, ds, jax.random.PRNGKey(0), cfg)
    assert h1["epochs"] == 6 and len(h1["train_nll"]) == len(h1["val_nll"]) == 6
    assert h1["n_train"] + h1["n_val"] == 120 and h1["n_val"] == 12
    assert np.all(np.isfinite(h1["train_nll"])) and h1["train_nll"][-1] < h1["train_nll"][0]
    for a, b in zip(jax.tree_util.tree_leaves(p1), jax.tree_util.tree_leaves(p2)):
        np.testing.assert_array_equal(a, b)


def test_cosine_schedule_steps_adam_by_the_cosine_decayed_rate():
    """Under a constant gradient Adam's bias-corrected step is exactly −lr_t, so the updates read the schedule:
    lr_t = lr (α + (1 − α) (1 + cos(π t / T)) / 2), T = max_epochs × steps per epoch, α = FINAL_LR_FRACTION."""
    config = FitConfig(learning_rate=0.1, max_epochs=4, schedule="cosine")
    opt, steps, T = optimizer(config, 5), 30, 4 * 5
    params = jnp.zeros(())
    state = opt.init(params)
    got = []
    for _ in range(steps):
        u, state = opt.update(jnp.ones(()), state, params)
        got.append(float(u))
    t = np.minimum(np.arange(steps), T)
    want = -0.1 * (FINAL_LR_FRACTION + (1 - FINAL_LR_FRACTION) * 0.5 * (1 + np.cos(np.pi * t / T)))
    np.testing.assert_allclose(got, want, rtol=1e-4)
    constant = optimizer(FitConfig(learning_rate=0.1), 5)
    np.testing.assert_allclose(float(constant.update(jnp.ones(()), constant.init(params), params)[0]), -0.1, rtol=1e-5)
    with pytest.raises(ValueError, match="schedule must be one of"):
        FitConfig(schedule="linear")


def test_a_second_fit_of_the_same_shapes_compiles_nothing():
    model = EMDN(3, 1, members=2, hidden=(8,), angle_dims=(2,), prior_dims=(0, 1), prior_nodes=6)  # as in the test above: its
    cfg = FitConfig(max_epochs=6, batch_size=32, patience=50, progress=False, bootstrap=True)  # compiles serve
    fit(model, toy_push(120, seed=5), jax.random.PRNGKey(0), cfg)
    compiles = []

    def listen(event, seconds, **kw):
        if event == "/jax/core/compile/backend_compile_duration":
            compiles.append(kw)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        fit(EMDN(3, 1, members=2, hidden=(8,), angle_dims=(2,), prior_dims=(0, 1), prior_nodes=6), toy_push(120, seed=6),
            jax.random.PRNGKey(1), cfg)  # an equal model, other data and key
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    assert compiles == []


def test_ensemble_grows_uncertain_outside_the_cubic_toy_data():
    """Lakshminarayanan et al. 2017, Fig. 1: y = x³ + ε, ε ~ N(0, 3²), 20 points on [−4, 4]."""
    rng = np.random.default_rng(0)
    xs = rng.uniform(-4, 4, (20, 1)).astype(np.float32)
    ys = xs**3 + 3.0 * rng.normal(size=(20, 1)).astype(np.float32)
    model = EMDN(1, 0, members=5, hidden=(50,), prior_basis="none")
    ds = Data(xs, np.zeros((20, 0), np.float32), xs + ys)  # the state change is y
    cfg = FitConfig(max_epochs=2000, batch_size=20, val_fraction=0.0, learning_rate=1e-2, progress=False,
                    adversarial=True)
    p, _ = fit(model, ds, jax.random.PRNGKey(0), cfg)
    grid = jnp.linspace(-7, 7, 141)[:, None]
    sd = np.sqrt(np.asarray(model.predict(p, grid, jnp.zeros((141, 0))).var[:, 0]))
    g = np.asarray(grid[:, 0])
    inside, outside = sd[np.abs(g) <= 4].mean(), sd[np.abs(g) >= 6].mean()
    assert outside > 2.0 * inside
    assert sd[g >= 6].mean() > sd[(g >= 4) & (g < 5)].mean()  # and keeps growing on the right


# -------------------------------------------------------------------------------------- bad input
def test_bad_input_is_refused_with_clear_errors(small):
    model, p, ds = small
    with pytest.raises(ValueError, match="members must be >= 1"):
        EMDN(3, 1, members=0)
    with pytest.raises(ValueError, match="prior_basis"):
        EMDN(3, 1, prior_basis="wavelet")
    with pytest.raises(ValueError, match="x must have shape"):
        model.predict(p, jnp.zeros((4, 2)), jnp.zeros((4, 1)))
    with pytest.raises(ValueError, match="u must be finite"):
        model.predict(p, jnp.zeros((4, 3)), jnp.full((4, 1), jnp.nan))
    with pytest.raises(ValueError, match="broadcast"):
        model.predict(p, jnp.zeros((4, 3)), jnp.zeros((3, 1)))
    bad = Data(ds.x.copy(), ds.u, ds.x_next)
    bad.x[3, 1] = np.nan
    with pytest.raises(ValueError, match="dataset.x must be finite"):
        fit(model, bad, jax.random.PRNGKey(0), FitConfig(progress=False))
    with pytest.raises(ValueError, match="empty"):
        fit(model, Data(ds.x[:0], ds.u[:0], ds.x_next[:0]), jax.random.PRNGKey(0), FitConfig(progress=False))
    with pytest.raises(ValueError, match=r"dataset.u must have shape \(n, 1\)"):
        fit(model, Data(ds.x, np.zeros((200, 2), np.float32), ds.x_next), jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="batch_size must be an int > 0"):
        FitConfig(batch_size=0)


# ------------------------------------------------------------------------------ thesis setting
# The thesis setting (2500 lesioned pushes, the push experiments' E-MDN) on held-out pushes: tests/test_demo.py,
# on the model that `fmplan demo --quick` fits (the same setting), so that it is fitted once in the suite.


# ------------------------------------------------------------------------------ any state size
def lesioned_system(d, n, seed=0, fraction=0.1):
    """x' = x + 0.1 tanh(A x + B u) + 0.005 ε on the cube [−1, 1]^d less the ball around 0 holding
    `fraction` of its volume (the lesion); u ∈ [−1, 1]. Returns (Data, lesion radius)."""
    rng = np.random.default_rng(1000 + d)
    A, B = rng.normal(size=(d, d)) / math.sqrt(d), rng.normal(size=(1, d))
    radius = 2.0 * (fraction * math.gamma(d / 2 + 1) / math.pi ** (d / 2)) ** (1.0 / d)
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 1, (4 * n, d))
    x = x[np.linalg.norm(x, axis=1) > radius][:n]
    u = rng.uniform(-1, 1, (n, 1))
    xn = x + 0.1 * np.tanh(x @ A + u @ B) + 0.005 * rng.normal(size=x.shape)
    return Data(*(a.astype(np.float32) for a in (x, u, xn))), radius


def ball_states(d, n, radius, seed):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 1, (int(4 * n * 2**d / (math.pi ** (d / 2) / math.gamma(d / 2 + 1) * radius**d)) + n, d))
    return x[np.linalg.norm(x, axis=1) <= radius][:n].astype(np.float32)


def mean_epistemic_sigma(fm, x, seed):
    u = np.random.default_rng(seed).uniform(-1, 1, (len(x), 1)).astype(np.float32)
    return float(np.mean(np.sqrt(np.sum(np.asarray(fm(x, u).epistemic), -1))))


@pytest.mark.parametrize("d, kw", [(3, {}), (6, {"rbf_centres": 1024})])  # 4-D: the zoo tests (test_model_zoo.py)
def test_default_emdn_fits_any_state_size_and_is_unsure_inside_a_lesion(d, kw):
    """EMDN(d, 1) with default arguments (the additive prior: an RBF over all d dims, its pair spline off as the
    ball leaves no hole in any 2-D projection) on 2000 transitions around a ball lesion holding 10 % of the
    cube. In 6-D the default's 128 centres put none deeper than one data spacing inside the ball (its σ there
    0.0021 against 0.0032 outside): a round lesion in 6 dims needs rbf_centres=1024 (the default before issue
    25, which costs held-out accuracy on the model zoo: benchmarks/RESULTS.md)."""
    from scipy.spatial import cKDTree

    n = 2000
    full, radius = lesioned_system(d, n + 500)
    train = Data(full.x[:n], full.u[:n], full.x_next[:n])
    held_out = full.x[n:]  # states of the training distribution, outside the lesion
    model = EMDN(d, 1, **kw)
    assert model.prior_basis == "additive"
    params, history = fit(model, train, jax.random.PRNGKey(0), FitConfig(max_epochs=100, progress=False))
    # it fits: far better than a constant Gaussian on held-out transitions
    c = StateCoding(d, 1)
    d_tr = np.asarray(c.delta(train.x, train.x_next))
    d_te = np.asarray(c.delta(held_out, full.x_next[n:]))
    baseline = -stats.norm.logpdf(d_te, d_tr.mean(0), d_tr.std(0)).sum(-1).mean()
    nll = -float(jnp.mean(model.log_prob(params, held_out, full.u[n:], full.x_next[n:])))
    assert nll < baseline - 3.0, (nll, baseline)
    # and it is unsure where there are no data
    fm = jax.jit(model.bind(params))
    spacing = float(np.mean(cKDTree(train.x).query(train.x, k=2)[0][:, 1]))
    outside = mean_epistemic_sigma(fm, held_out, 2)
    deep = mean_epistemic_sigma(fm, ball_states(d, 500, radius - spacing, 1), 2)
    assert deep >= 3.0 * outside, (deep, outside)
    assert float(params["norm"]["pair_weight"]) == 0.0
    if d <= 4:
        assert mean_epistemic_sigma(fm, ball_states(d, 500, radius, 1), 2) >= 3.0 * outside


def test_linear_residual_is_numpys_least_squares_and_the_member_mean_adds_it():
    """with_normalisation's A = lstsq([h, 1], t) (numpy, float64; the ridge 1e-6 is below the test's tolerance), s the
    residual's std; a member's mean is [h, 1] A + s · f_θ(h) (+ its prior), its σ s · σ_θ(h)."""
    ds = toy_push(400, seed=3)
    model = EMDN(3, 1, members=2, hidden=(8,), angle_dims=(2,), prior_basis="none")
    assert model.residual == "linear" and model.activation == "silu"  # the defaults
    p = prepared(model, ds)
    h = np.asarray(model.encode(p, ds.x, ds.u), np.float64)
    t = np.asarray(model.encode_target(p, ds.x, ds.x_next), np.float64)
    a = np.concatenate([h, np.ones((len(h), 1))], -1)
    A = np.linalg.lstsq(a, t, rcond=None)[0]
    np.testing.assert_allclose(p["norm"]["linear"], A, rtol=1e-3, atol=1e-4)
    np.testing.assert_allclose(p["norm"]["res_std"], np.maximum(np.std(t - a @ A, 0), 1e-3), rtol=1e-3)
    _, mu, sigma = model.outputs(p, jnp.asarray(h[:5], jnp.float32))
    _, mu0, sigma0 = jax.vmap(model._trunk, in_axes=(0, None))(p["net"], jnp.asarray(h[:5], jnp.float32))
    s = np.asarray(p["norm"]["res_std"])
    np.testing.assert_allclose(mu, (a[:5] @ A)[:, None, :] + s * np.asarray(mu0), rtol=1e-3, atol=1e-4)
    np.testing.assert_allclose(sigma, s * np.asarray(sigma0), rtol=1e-5)


def test_centred_prior_sums_to_zero_over_members_and_leaves_the_mean_to_the_networks():
    """prior_centred (default): the members' W_m sum to 0, each of unit variance (√(M/(M−1)) scaling), so the
    ensemble mean is the networks' (plus the linear part) alone, while the spread keeps the prior."""
    ds = toy_push(600, seed=4)
    keep = np.linalg.norm(ds.x[:, :2] - 5.0, axis=1) > 2.5  # a gap round (5, 5), a few spline cells wide
    ds = Data(ds.x[keep], ds.u[keep], ds.x_next[keep])
    model = EMDN(3, 1, members=4, hidden=(8,), angle_dims=(2,), prior_dims=(0, 1), prior_nodes=16)
    p = prepared(model, ds)
    W = np.asarray(p["fixed"]["prior"])
    np.testing.assert_allclose(W.sum(0), 0.0, atol=1e-4)
    assert np.var(W) == pytest.approx(1.0, rel=0.1)
    q = jnp.asarray([[5.0, 5.0, 0.3], [2.0, 8.0, 0.3]]), jnp.asarray([[0.4], [0.4]])
    plain = dataclasses.replace(model, prior_scale=0.0)
    with_prior, without = model.predict(p, *q), plain.predict(p, *q)
    np.testing.assert_allclose(with_prior.mean, without.mean, rtol=1e-5, atol=1e-5)
    assert float(jnp.sum(with_prior.epistemic[0])) > 3 * float(jnp.sum(without.epistemic[0]))  # in the gap
    legacy = EMDN(3, 1, members=4, hidden=(8,), angle_dims=(2,), prior_dims=(0, 1), prior_nodes=16, prior_centred=False)
    assert abs(float(np.asarray(prepared(legacy, ds)["fixed"]["prior"]).sum(0).std())) > 0.5


def test_prior_reads_an_angle_by_its_wrapped_value():
    """A prior dim that is an angle: `_position` recovers atan2(sin, cos) from the features, equal to
    `raw_position`'s wrapped state entry, also for states one turn away."""
    ds = toy_push(200, seed=5)
    model = EMDN(3, 1, members=2, hidden=(4,), angle_dims=(2,))
    assert model.prior_dims == (0, 1, 2)
    p = prepared(model, ds)
    x = np.asarray(ds.x[:20]).copy()
    x[:10, 2] += 2 * np.pi  # unwrapped, as MJX leaves a hinge
    pos = model._position(p["norm"], model.encode(p, x, ds.u[:20]))
    np.testing.assert_allclose(pos, model.raw_position(x), atol=1e-5)
    np.testing.assert_allclose(pos[:, 2], wrap_angle(x[:, 2]), atol=1e-5)
