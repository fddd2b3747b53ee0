"""Incremental GMM (Engel & Heinen 2010) and GMR: equations, recovery, PD covariances, validation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import chi2

from dynamics import igmm

# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------
TRUE_W = np.array([0.3, 0.7])
TRUE_MU = np.array([[-3.0, 2.0], [2.0, -1.0]])
TRUE_SD = np.array([[0.5, 0.3], [0.4, 0.6]])


def two_cluster_samples(n, seed=0):
    rng = np.random.default_rng(seed)
    lab = (rng.random(n) >= TRUE_W[0]).astype(int)
    return (TRUE_MU[lab] + TRUE_SD[lab] * rng.normal(size=(n, 2))).astype(np.float32)


def spd(rng, d, scale=1.0):
    m = rng.normal(size=(d, d))
    return scale * (m @ m.T / d + 0.5 * np.eye(d))


def gauss_conditional(mu, cov, x_in, ii):
    oo = [i for i in range(len(mu)) if i not in ii]
    s_ii, s_oi, s_oo = cov[np.ix_(ii, ii)], cov[np.ix_(oo, ii)], cov[np.ix_(oo, oo)]
    k = s_oi @ np.linalg.inv(s_ii)
    return mu[oo] + k @ (x_in - mu[ii]), s_oo - k @ s_oi.T


CFG2 = igmm.IGMMConfig(dim=2, capacity=8, novelty_p=0.99, sigma_init=1.0)


@pytest.fixture(scope="module")
def fitted2():
    """IGMM after 3000 samples of the known two-component mixture."""
    return igmm.fit(igmm.init(CFG2), two_cluster_samples(3000), CFG2)


# --------------------------------------------------------------------------------------------
# learning
# --------------------------------------------------------------------------------------------
def test_recovers_means_weights_and_spreads_of_a_two_component_mixture(fitted2):
    # IGMM may split a true component into a few pieces; group the learned components by the
    # nearest true mean and moment-match each group
    w = np.asarray(igmm.priors(fitted2), np.float64)
    mu = np.asarray(fitted2.means, np.float64)
    cov = np.asarray(fitted2.covs, np.float64)
    act = w > 0
    assert 2 <= act.sum() <= 4
    group = np.argmin(np.linalg.norm(mu[:, None, :] - TRUE_MU[None], axis=-1), axis=1)
    for k in range(2):
        g = act & (group == k)
        wg = w[g].sum()
        mg = (w[g, None] * mu[g]).sum(0) / wg
        dev = mu[g] - mg
        cg = ((w[g, None, None] * (cov[g] + dev[:, :, None] * dev[:, None, :])).sum(0)) / wg
        assert abs(wg - TRUE_W[k]) < 0.03
        np.testing.assert_allclose(mg, TRUE_MU[k], atol=0.1)
        np.testing.assert_allclose(np.sqrt(np.diag(cg)), TRUE_SD[k], rtol=0.2)
    # and the learned density is close to the true one where the data are
    pts = two_cluster_samples(200, seed=9)
    true_logp = np.log(
        sum(TRUE_W[k] * np.prod(np.exp(-0.5 * ((pts - TRUE_MU[k]) / TRUE_SD[k]) ** 2) / (np.sqrt(2 * np.pi) * TRUE_SD[k]), axis=1) for k in range(2))
    )
    logp = np.asarray(jax.vmap(lambda x: igmm.log_density(fitted2, x))(jnp.asarray(pts)))
    assert np.median(np.abs(logp - true_logp)) < 0.2


def test_update_follows_engel_heinen_equations():
    rng = np.random.default_rng(3)
    cfg = igmm.IGMMConfig(dim=3, capacity=4, novelty_p=0.999, sigma_init=1.0, cov_floor=1e-8)
    xs = np.concatenate([rng.normal(0, 0.7, (30, 3)), rng.normal(4, 0.7, (30, 3))]).astype(np.float32)
    rng.shuffle(xs)
    s = igmm.fit(igmm.init(cfg), xs, cfg)
    act = np.asarray(s.active)
    assert act.sum() >= 2
    top = int(np.argmax(np.asarray(s.sp)))
    x = (np.asarray(s.means[top]) + np.array([0.4, -0.3, 0.5])).astype(np.float32)
    new = igmm.update(s, x, cfg)
    # the same step in float64 numpy, literally as Engel & Heinen write it
    mu, cov, sp, v = (np.asarray(a, np.float64) for a in (s.means, s.covs, s.sp, s.v))
    log_n = np.array(
        [-0.5 * (x - mu[j]) @ np.linalg.solve(cov[j], x - mu[j]) - 0.5 * np.linalg.slogdet(2 * np.pi * cov[j])[1] for j in range(4)]
    )
    d2 = np.array([(x - mu[j]) @ np.linalg.solve(cov[j], x - mu[j]) for j in range(4)])
    assert np.any(d2[act] < chi2.ppf(cfg.novelty_p, 3))  # not novel: an update, no creation
    np.testing.assert_array_equal(np.asarray(new.active), act)
    lp = np.where(act, np.log(np.where(act, sp, 1)) - np.log(sp[act].sum()) + log_n, -np.inf)
    post = np.exp(lp - lp.max())
    post /= post.sum()
    for j in np.flatnonzero(act):
        spj = sp[j] + post[j]
        w = post[j] / spj
        assert (1 - w) ** 2 >= w  # the downdate term does not dominate here
        dmu = w * (x - mu[j])
        mu_new = mu[j] + dmu
        e_star = x - mu_new
        cov_new = (1 - w) * cov[j] + w * np.outer(e_star, e_star) - np.outer(dmu, dmu)
        np.testing.assert_allclose(np.asarray(new.means[j]), mu_new, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(np.asarray(new.covs[j]), cov_new, rtol=1e-4, atol=1e-5)
        assert float(new.sp[j]) == pytest.approx(spj, rel=1e-5)
        assert float(new.v[j]) == v[j] + 1
    np.testing.assert_allclose(np.asarray(igmm.priors(new))[act], (sp + post)[act] / (sp + post)[act].sum(), rtol=1e-5)


def test_far_outlier_creates_a_component_at_the_datum(fitted2):
    n0 = int(igmm.num_components(fitted2))
    x = np.array([30.0, -30.0], np.float32)
    s = igmm.update(fitted2, x, CFG2)
    assert int(igmm.num_components(s)) == n0 + 1
    j = int(np.flatnonzero(np.asarray(s.active) & ~np.asarray(fitted2.active))[0])
    np.testing.assert_allclose(np.asarray(s.means[j]), x)
    np.testing.assert_allclose(np.asarray(s.covs[j]), np.eye(2) * 1.0**2, atol=1e-6)
    assert float(s.sp[j]) == 1.0 and float(s.v[j]) == 1.0
    # the others are left unchanged by a creation
    others = np.asarray(fitted2.active)
    np.testing.assert_array_equal(np.asarray(s.means)[others], np.asarray(fitted2.means)[others])
    np.testing.assert_array_equal(np.asarray(s.sp)[others], np.asarray(fitted2.sp)[others])


def test_first_datum_creates_the_first_component():
    s = igmm.update(igmm.init(CFG2), np.array([1.0, 2.0], np.float32), CFG2)
    assert int(igmm.num_components(s)) == 1
    np.testing.assert_allclose(np.asarray(igmm.priors(s))[0], 1.0)


def test_creation_when_full_replaces_the_weakest_component():
    cfg = igmm.IGMMConfig(dim=1, capacity=2, novelty_p=0.99, sigma_init=0.5, v_min=1000)
    s = igmm.init(cfg)
    for x in [0.0, 0.1, -0.1, 0.05, 10.0]:  # component 0 gathers 4 data, component 1 one
        s = igmm.update(s, np.array([x], np.float32), cfg)
    sp_before = np.asarray(s.sp)
    weakest = int(np.argmin(sp_before))
    s = igmm.update(s, np.array([-20.0], np.float32), cfg)
    assert int(igmm.num_components(s)) == 2
    assert float(s.means[weakest, 0]) == -20.0 and float(s.sp[weakest]) == 1.0
    assert float(s.sp[1 - weakest]) == sp_before[1 - weakest]


def test_pruning_removes_a_starved_component_right_after_v_min():
    cfg = igmm.IGMMConfig(dim=1, capacity=4, novelty_p=0.99, sigma_init=0.5, v_min=20, sp_min=2.0)
    rng = np.random.default_rng(1)
    s = igmm.fit(igmm.init(cfg), rng.normal(0, 0.2, (50, 1)).astype(np.float32), cfg)
    s = igmm.update(s, np.array([8.0], np.float32), cfg)  # starved outlier component
    j = int(np.argmin(np.where(np.asarray(s.active), np.asarray(s.v), np.inf)))
    assert float(s.means[j, 0]) == 8.0
    data = rng.normal(0, 0.2, (20, 1)).astype(np.float32)
    s19 = igmm.fit(s, data[:19], cfg)
    assert bool(s19.active[j]) and float(s19.v[j]) == 20.0 and float(s19.sp[j]) < 1.01
    s20 = igmm.update(s19, data[19], cfg)  # v = 21 > v_min with sp < sp_min
    assert not bool(s20.active[j])
    assert float(igmm.priors(s20)[j]) == 0.0 and float(s20.sp[j]) == 0.0


def _thesis_like_stream(n, seed=0):
    """Noisy [xdot, f_prev, f_now] along a circle with a spring-like force; one axis constant."""
    rng = np.random.default_rng(seed)
    t = np.arange(n + 1) * 0.002
    vel = np.stack([np.cos(2 * t), -np.sin(2 * t), 0 * t], -1) * 0.2
    force = np.stack([5 * np.sin(2 * t), 5 * np.cos(2 * t), 0 * t + 3.0], -1)
    force = force + 0.05 * rng.normal(size=force.shape)
    x = np.concatenate([vel[:-1], force[:-1], force[1:]], axis=-1)
    return (x + 1e-3 * rng.normal(size=x.shape) * (np.arange(9) != 2)).astype(np.float32)


def test_covariances_stay_positive_definite_over_1e4_noisy_updates():
    cfg = igmm.IGMMConfig(dim=9, capacity=8, sigma_init=(0.05,) * 3 + (1.0,) * 6)
    s = igmm.fit(igmm.init(cfg), _thesis_like_stream(10_000), cfg)  # one lax.scan
    act = np.asarray(s.active)
    assert act.sum() >= 1
    u = np.asarray(s.inv_chol, np.float64)
    assert np.all(np.isfinite(u)) and np.all(np.isfinite(np.asarray(s.means)))
    covs = np.linalg.inv(np.swapaxes(u, -1, -2) @ u)[act]
    for c in covs:
        np.testing.assert_allclose(c, c.T, rtol=1e-6, atol=1e-12)
        assert np.linalg.eigvalsh(c).min() > 0
        np.linalg.cholesky(c)
    # every conditional variance Var(x_k | x_<k) = 1/U_kk^2 respects the floor
    cond_var = 1.0 / np.diagonal(u[act], axis1=-2, axis2=-1) ** 2
    assert np.all(cond_var >= np.asarray(cfg.cov_floor) * (1 - 1e-4))
    # the dimension with no spread (z velocity) sits at its floor
    np.testing.assert_allclose(cond_var[:, 2], cfg.cov_floor[2], rtol=1e-2)


def test_young_component_downdate_is_clamped_to_stay_positive_definite():
    cfg = igmm.IGMMConfig(dim=2, capacity=2, novelty_p=0.999, sigma_init=1.0, cov_floor=1e-6)
    s = igmm.update(igmm.init(cfg), np.zeros(2, np.float32), cfg)
    x = np.array([3.5, 0.0], np.float32)  # d^2 = 12.25 < chi2_2(0.999) = 13.8: an update, w = 1/2
    s1 = igmm.update(s, x, cfg)
    assert int(igmm.num_components(s1)) == 1
    w = 0.5
    dmu = w * x
    e_star = x - dmu
    literal = (1 - w) * np.eye(2) + w * np.outer(e_star, e_star) - np.outer(dmu, dmu)
    assert np.linalg.eigvalsh(literal).min() < 0  # E&H's formula would be indefinite here
    c = np.asarray(s1.covs[0], np.float64)
    assert np.linalg.eigvalsh(c).min() > 0
    # the variance along e shrinks by exactly DOWNDATE_KEEP; across it the literal update holds
    np.testing.assert_allclose(c[0, 0], (1 - w) * igmm.DOWNDATE_KEEP, rtol=1e-5)
    np.testing.assert_allclose(c[1, 1], literal[1, 1], rtol=1e-5)
    np.testing.assert_allclose(np.asarray(s1.means[0]), dmu, rtol=1e-6)


# --------------------------------------------------------------------------------------------
# JAX transformations and traced parameters
# --------------------------------------------------------------------------------------------
def test_update_vmaps_over_trials_like_separate_calls():
    xs = two_cluster_samples(60, seed=5).reshape(3, 20, 2)
    batched = jax.jit(jax.vmap(lambda x: igmm._fit(igmm.init(CFG2), x, None, CFG2)))(jnp.asarray(xs))
    for i in range(3):
        one = igmm.fit(igmm.init(CFG2), xs[i], CFG2)
        for a, b in zip(jax.tree_util.tree_leaves(one), jax.tree_util.tree_leaves(batched)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b[i]), rtol=1e-5, atol=1e-6)


def test_novelty_sweep_runs_as_one_vmapped_compile_and_matches_static_config():
    xs = jnp.asarray(two_cluster_samples(200, seed=2))
    base = igmm.default_params(CFG2)
    ps = jnp.array([0.5, 0.9, 0.99, 0.9999], jnp.float32)

    def run(p):
        def body(s, x):
            s2 = igmm._update(s, x, base._replace(novelty_p=p), CFG2)
            return s2, jnp.any(s2.active & (s2.v == 1.0))  # a component was created at this datum
        final, created = jax.lax.scan(body, igmm.init(CFG2), xs)
        return final, jnp.sum(created)

    out, created = jax.jit(jax.vmap(run))(ps)
    static = igmm.fit(igmm.init(CFG2), xs, CFG2)  # novelty_p = 0.99 as a compile-time constant
    np.testing.assert_allclose(np.asarray(out.means[2]), np.asarray(static.means), rtol=1e-4, atol=1e-4)
    np.testing.assert_array_equal(np.asarray(out.active[2]), np.asarray(static.active))
    # a higher novelty probability (a larger ellipsoid) creates fewer components over the stream
    created = np.asarray(created)
    assert np.all(np.diff(created) <= 0) and created[0] > created[-1]


@settings(max_examples=15, deadline=None)
@given(p=st.floats(0.5, 0.9999), dof=st.sampled_from([1, 2, 6, 9, 12]))
def test_chi2_quantile_matches_scipy(p, dof):
    np.testing.assert_allclose(float(igmm.chi2_quantile(p, dof)), chi2.ppf(p, dof), rtol=2e-4)


# --------------------------------------------------------------------------------------------
# GMR
# --------------------------------------------------------------------------------------------
@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 10_000), in_idx=st.sampled_from([(0,), (1, 3), (0, 1, 2), (2, 0)]))
def test_gmr_of_one_gaussian_is_its_closed_form_conditional(seed, in_idx):
    rng = np.random.default_rng(seed)
    d = 4
    mu, cov = rng.normal(size=d), spd(rng, d)
    x_in = rng.normal(size=len(in_idx))
    # a second slot with weight 0 and garbage must be ignored
    means = np.stack([mu, 1e3 * np.ones(d)]).astype(np.float32)
    covs = np.stack([cov, np.eye(d)]).astype(np.float32)
    m, c = igmm.gmr(np.array([0.7, 0.0]), means, covs, x_in.astype(np.float32), in_idx)
    m_ref, c_ref = gauss_conditional(mu, cov, x_in, list(in_idx))
    np.testing.assert_allclose(np.asarray(m), m_ref, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(np.asarray(c), c_ref, rtol=1e-4, atol=1e-5)


def test_gmr_two_components_hand_computed():
    means = np.array([[0.0, 0.0], [2.0, 4.0]], np.float32)
    covs = np.array([[[1.0, 0.5], [0.5, 1.0]], [[1.0, -0.3], [-0.3, 2.0]]], np.float32)
    # x = 1 is equidistant from both input means (unit variances): gates are the weights
    m, c = igmm.gmr(np.array([0.25, 0.75]), means, covs, np.array([1.0]), (0,))
    # component means 0 + 0.5*1 = 0.5 and 4 - 0.3*(1-2) = 4.3; variances 1 - 0.25 and 2 - 0.09
    mean = 0.25 * 0.5 + 0.75 * 4.3
    var = 0.25 * 0.75 + 0.75 * 1.91 + 0.25 * (0.5 - mean) ** 2 + 0.75 * (4.3 - mean) ** 2
    assert float(m[0]) == pytest.approx(3.35, rel=1e-6) and mean == pytest.approx(3.35)
    assert float(c[0, 0]) == pytest.approx(var, rel=1e-5)
    # at x = 0 the gates follow the *marginal* densities: N(0|0,1) / N(0|2,1) = e^2
    m0, _ = igmm.gmr(np.array([0.5, 0.5]), means, covs, np.array([0.0]), (0,))
    h = np.array([np.e**2, 1.0]) / (np.e**2 + 1.0)
    assert float(m0[0]) == pytest.approx(h[0] * 0.0 + h[1] * (4.0 + 0.6), rel=1e-5)


def test_conditional_agrees_with_gmr_on_the_mixture(fitted2):
    w, mu, cov = igmm.mixture(fitted2)
    for x in (-3.0, 0.0, 2.0):
        m1, c1 = igmm.conditional(fitted2, np.array([x], np.float32), (0,))  # cached-factor path
        m2, c2 = igmm.gmr(w, mu, cov, np.array([x], np.float32), (0,))
        np.testing.assert_allclose(np.asarray(m1), np.asarray(m2), rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(np.asarray(c1), np.asarray(c2), rtol=1e-3, atol=1e-4)
        m3, _ = igmm.conditional(fitted2, np.array([x + 1.0], np.float32), (1,))  # through gmr
        m4, _ = igmm.gmr(w, mu, cov, np.array([x + 1.0], np.float32), (1,))
        np.testing.assert_allclose(np.asarray(m3), np.asarray(m4), rtol=1e-5, atol=1e-5)
    # the learned regression follows the clusters: near x = 2 the output is the second mean
    assert float(igmm.predict(fitted2, np.array([2.0], np.float32), (0,)).mean[0]) == pytest.approx(-1.0, abs=0.1)


def test_predict_is_a_prediction_of_the_conditional_and_broadcasts_over_queries(fitted2):
    xs = np.array([[-3.0], [0.0], [2.0]], np.float32)
    pred = igmm.predict(fitted2, xs, (0,))
    assert pred.mean.shape == pred.var.shape == pred.epistemic.shape == (3, 1)
    for i, x in enumerate(xs):
        m, c = igmm.conditional(fitted2, x, (0,))
        np.testing.assert_allclose(pred.mean[i], m, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(pred.var[i], np.diag(c), rtol=1e-5, atol=1e-7)
    np.testing.assert_array_equal(pred.epistemic, 0.0)


def test_predict_with_no_component_returns_zeros_and_the_initial_covariance():
    cfg = igmm.IGMMConfig(dim=5, capacity=3, sigma_init=(0.1, 0.1, 2.0, 3.0, 4.0))
    m, c = igmm.conditional(igmm.init(cfg), np.zeros(2, np.float32), (0, 1))
    np.testing.assert_array_equal(np.asarray(m), np.zeros(3))
    np.testing.assert_allclose(np.asarray(c), np.diag([4.0, 9.0, 16.0]), rtol=1e-6)
    pred = igmm.predict(igmm.init(cfg), np.zeros(2, np.float32), (0, 1))
    np.testing.assert_allclose(pred.var, [4.0, 9.0, 16.0], rtol=1e-6)


def test_thesis_features_predict_the_next_force():
    from sims import features

    cfg = igmm.IGMMConfig(dim=features.FEATURE_DIM, capacity=8, sigma_init=(0.05,) * 3 + (1.0,) * 6)
    xs = _thesis_like_stream(2000, seed=1)
    s = igmm.fit(igmm.init(cfg), xs, cfg)
    # query at a state of the stream: the predicted f_{t+1} is close to the logged one
    k = 1500
    s_t = features.state_vector(xs[k + 1, :3], xs[k + 1, 3:6])
    np.testing.assert_allclose(np.asarray(s_t), xs[k + 1, :6])
    m, c = igmm.conditional(s, s_t, features.IN_IDX)
    assert np.all(np.abs(np.asarray(m) - xs[k + 1, 6:]) < 0.5)
    assert np.all(np.linalg.eigvalsh(np.asarray(c)) > 0)


# --------------------------------------------------------------------------------------------
# a fitted IGMM as a forward model
# --------------------------------------------------------------------------------------------
def _state_of(weights, means, covs):
    """An IGMMState holding exactly this mixture (sp = weights, every slot active)."""
    u = np.linalg.inv(np.linalg.cholesky(covs))  # inverse Cholesky factors, C^-1 = U^T U
    c = len(weights)
    return igmm.IGMMState(jnp.asarray(means, jnp.float32), jnp.asarray(u, jnp.float32),
                          jnp.asarray(weights, jnp.float32), jnp.ones((c,), jnp.float32),
                          jnp.ones((c,), bool), jnp.zeros((), jnp.int32))


def test_igmm_as_forward_model_is_gmr_of_the_next_state_given_x_and_u_by_hand():
    """Two components over [x (1), u (1), x' (2)]: the forward model at (x, u) is the moment-matched
    GMR conditional p(x' | x, u), computed here by hand in numpy."""
    from scipy.stats import multivariate_normal

    rng = np.random.default_rng(3)
    weights = np.array([1.0, 3.0])  # priors 0.25, 0.75
    means = np.array([[0.0, 0.5, 1.0, -1.0], [1.0, -0.5, 2.0, 0.5]])
    covs = np.stack([spd(rng, 4), spd(rng, 4, 0.5)])
    fm = igmm.as_forward_model(_state_of(weights, means, covs), in_idx=(0, 1))
    x = np.array([[0.2], [0.9], [-0.4]], np.float32)
    u = np.array([[0.1], [-0.3], [0.6]], np.float32)
    pred = jax.jit(fm)(x, u)
    assert pred.mean.shape == pred.var.shape == pred.epistemic.shape == (3, 2)
    ii, oo = [0, 1], [2, 3]
    for q in range(3):
        z = np.array([x[q, 0], u[q, 0]], np.float64)
        gate = np.array([w * multivariate_normal.pdf(z, m[ii], c[np.ix_(ii, ii)]) for w, m, c in zip(weights, means, covs)])
        gate /= gate.sum()
        cms, ccovs = zip(*(gauss_conditional(m, c, z, ii) for m, c in zip(means, covs)))
        mean = sum(h * cm for h, cm in zip(gate, cms))
        cov = sum(h * (cc + np.outer(cm - mean, cm - mean)) for h, cm, cc in zip(gate, cms, ccovs))
        np.testing.assert_allclose(pred.mean[q], mean, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(pred.var[q], np.diag(cov), rtol=1e-4, atol=1e-6)
    np.testing.assert_array_equal(pred.epistemic, 0.0)
    # leading axes broadcast: one state, three actions
    np.testing.assert_allclose(fm(x[0], u).mean[0], pred.mean[0], rtol=1e-6)
    # x ‖ u at non-leading dims (through gmr): the state and action are entries 2 and 0
    perm = [1, 2, 0, 3]  # new dims: u, x'_1, x, x'_2
    fm2 = igmm.as_forward_model(_state_of(weights, means[:, perm], covs[:, perm][:, :, perm]), (2, 0))
    np.testing.assert_allclose(fm2(x, u).mean, pred.mean, rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match="dx \\+ du"):
        fm(x, np.zeros((3, 2), np.float32))


# --------------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(dim=2, capacity=0), "capacity"),
        (dict(dim=0), "dim"),
        (dict(dim=2, novelty_p=1.0), "novelty_p"),
        (dict(dim=2, sigma_init=(1.0, 2.0, 3.0)), "sigma_init"),
        (dict(dim=2, sigma_init=-1.0), "sigma_init"),
        (dict(dim=2, v_min=0.5), "v_min"),
        (dict(dim=2, sp_min=0.0), "sp_min"),
        (dict(dim=2, cov_floor=0.0), "cov_floor"),
        (dict(dim=2, sigma_init=0.1, cov_floor=0.5), "cov_floor"),
    ],
)
def test_config_rejects_bad_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        igmm.IGMMConfig(**kwargs)


def test_public_entry_points_reject_bad_input():
    s = igmm.init(CFG2)
    with pytest.raises(ValueError, match="x must be finite"):
        igmm.update(s, np.array([np.nan, 0.0]), CFG2)
    with pytest.raises(ValueError, match=r"x must have shape \(2,\)"):
        igmm.update(s, np.zeros(3), CFG2)
    with pytest.raises(ValueError, match="state does not match"):
        igmm.update(igmm.init(igmm.IGMMConfig(dim=3)), np.zeros(2), CFG2)
    with pytest.raises(ValueError, match="x_in must be finite"):
        igmm.predict(s, np.array([np.inf]), (0,))
    with pytest.raises(ValueError, match="x_in must have shape"):
        igmm.predict(s, np.zeros(2), (0,))
    with pytest.raises(ValueError, match="in_idx"):
        igmm.predict(s, np.zeros(2), (0, 1))
    with pytest.raises(ValueError, match="weights must be >= 0"):
        igmm.gmr(np.array([-1.0, 1.0]), np.zeros((2, 2)), np.stack([np.eye(2)] * 2), np.zeros(1), (0,))
    with pytest.raises(ValueError, match="positive definite"):
        igmm.gmr(np.array([1.0]), np.zeros((1, 2)), -np.eye(2)[None], np.zeros(1), (0,))
    with pytest.raises(ValueError, match="novelty_p"):
        igmm.update(s, np.zeros(2), CFG2, igmm.default_params(CFG2)._replace(novelty_p=jnp.float32(1.5)))


def test_a_traced_non_finite_datum_leaves_the_mixture_unchanged(fitted2):
    f = jax.jit(lambda s, x: igmm.update(s, x, CFG2))  # traced: no ValueError while tracing
    for bad in ([jnp.nan, 0.0], [jnp.inf, 1.0]):
        out = f(fitted2, jnp.array(bad))
        for name in ("means", "inv_chol", "sp", "v", "active"):
            np.testing.assert_array_equal(np.asarray(getattr(out, name)), np.asarray(getattr(fitted2, name)))
        assert int(out.count) == int(fitted2.count) + 1
