"""The bank of IGMMs (issue 29): responsibilities from filtered prediction NLLs, the responsible member learns,
spawning and recycling within the capacity, a bank of one is the single IGMM, vmap over trials.

Data: a 3-D stream X = [s1, s2, f] whose force f = a·s1 + b (+ 0.02 noise) depends on the context (a, b), as a
surface or a spring changes the force the controller feels."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import multivariate_normal

from dynamics import igmm
from dynamics import igmm_bank as bank

CFG = igmm.IGMMConfig(dim=3, capacity=8, sigma_init=(0.3, 0.3, 0.3))
IN = (0, 1)
CONTEXTS = {"A": (1.0, 0.0), "B": (-1.0, 0.0), "C": (0.0, 1.0), "D": (0.0, -1.0)}


def stream(key, name: str, n: int) -> jnp.ndarray:
    a, b = CONTEXTS[name]
    s = jax.random.uniform(key, (n, 2), minval=-1, maxval=1)
    f = a * s[:, :1] + b + 0.02 * jax.random.normal(jax.random.fold_in(key, 1), (n, 1))
    return jnp.concatenate([s, f], -1)


def sequence(*parts: tuple[str, int], seed: int = 0) -> jnp.ndarray:
    return jnp.concatenate([stream(jax.random.key(seed * 100 + i), name, n) for i, (name, n) in enumerate(parts)])


def trace(config: bank.BankConfig, xs, state=None):
    """Run the bank over xs; per step the responsibilities, filtered NLLs, active mask, usage and member counts."""
    def step(s, x):
        s = bank._update(s, x, config, None)
        return s, (bank.responsibilities(s, config), s.nll, s.active, s.usage, s.members.count)
    return jax.jit(lambda s, xs: jax.lax.scan(step, s, xs))(bank.init(config) if state is None else state, xs)


def tip_error(predict, name: str) -> float:
    """Mean |f̂ − f| of a predictor s -> f̂ on fresh data of one context."""
    x = stream(jax.random.key(999), name, 200)
    return float(jnp.mean(jnp.abs(jax.vmap(predict)(x[:, :2])[:, 0] - x[:, 2])))


def test_responsibilities_sum_to_one_follow_the_lower_error_and_only_the_responsible_learns():
    """Two members fitted on contexts A and B; a stream of A. The filtered NLL is the recursion of the scores,
    each −log N(f; GMR mean, GMR cov) (scipy's density as the oracle); r = softmax(−L/τ) sums to 1 and goes to
    the A member, which alone learns."""
    config = bank.BankConfig(CFG, IN, members=2, temperature=1.0, window=10.0)
    fitted = [igmm.fit(igmm.init(CFG), stream(jax.random.key(k), name, 400), CFG) for k, name in ((1, "A"), (2, "B"))]
    state = bank.init(config)._replace(members=jax.tree_util.tree_map(lambda *a: jnp.stack(a), *fitted),
                                       active=jnp.array([True, True]))
    xs = stream(jax.random.key(3), "A", 60)
    _, (r, nll, _, _, _) = trace(config, xs, state)
    np.testing.assert_allclose(np.asarray(r).sum(-1), 1.0, rtol=1e-6)
    assert float(r[-1, 0]) > 0.999 and float(r[5, 0]) > 0.9
    # the oracle: scores of the first datum under both (untrained-by-it) members, then the filter recursion
    first = []
    for m in fitted:
        mean, cov = igmm.conditional(m, xs[0, :2], IN)
        first.append(-multivariate_normal.logpdf(np.asarray(xs[0, 2:]), np.asarray(mean), np.asarray(cov)))
    np.testing.assert_allclose(np.asarray(nll[0]), first, rtol=1e-4, atol=1e-4)  # a member's first score as it is
    np.testing.assert_allclose(np.asarray(r[0]), np.exp(-np.array(first)) / np.exp(-np.array(first)).sum(), atol=1e-6)
    # the next step: A (responsible) has learned x0, B has not; L ← L + α (ℓ − L), α = 1 − exp(−1/window)
    after = [igmm.update(fitted[0], xs[0], CFG), fitted[1]]
    second = []
    for m in after:
        mean, cov = igmm.conditional(m, xs[1, :2], IN)
        second.append(-multivariate_normal.logpdf(np.asarray(xs[1, 2:]), np.asarray(mean), np.asarray(cov)))
    alpha = 1 - np.exp(-1 / config.window)
    np.testing.assert_allclose(np.asarray(nll[1]), np.array(first) + alpha * (np.array(second) - first), rtol=1e-4)
    end = bank.fit(state, xs, config)
    for f in igmm.IGMMState._fields:  # B explained nothing: untouched; A learned all 60 data
        np.testing.assert_array_equal(np.asarray(getattr(end.members, f)[1]), np.asarray(getattr(fitted[1], f)))
    assert int(end.members.count[0]) == 400 + 60 and int(end.members.count[1]) == 400


def test_a_bank_of_one_is_the_single_igmm_exactly():
    config = bank.BankConfig(CFG, IN, members=1, spawn_nll=0.0, spawn_after=1)  # spawning on: it cannot fire
    xs = sequence(("A", 300), ("B", 300), ("A", 200))
    one = bank.fit(bank.init(config), xs, config)
    single = igmm.fit(igmm.init(CFG), xs, CFG)
    for f in igmm.IGMMState._fields:
        np.testing.assert_array_equal(np.asarray(getattr(one.members, f)[0]), np.asarray(getattr(single, f)))
    assert int(one.spawned) == 0
    q = jnp.array([0.4, -0.3])
    a, b = bank.predict(one, q, config), igmm.predict(single, q, IN)
    np.testing.assert_array_equal(np.asarray(a.mean), np.asarray(b.mean))
    np.testing.assert_array_equal(np.asarray(a.var), np.asarray(b.var))
    assert float(a.epistemic[0]) == 0.0


SPAWNING = bank.BankConfig(CFG, IN, members=3, temperature=1.0, window=20.0, spawn_nll=2.0, spawn_after=50)


def test_a_context_seen_before_is_taken_back_without_a_spawn_and_without_forgetting():
    """A → B → A: one spawn (for B); on the return the A member is responsible again, and predicts A as well as
    at the end of its first visit, while the single IGMM of the same capacity has forgotten A."""
    first = bank.fit(bank.init(SPAWNING), sequence(("A", 600), ("B", 600)), SPAWNING)
    assert int(first.spawned) == 1 and np.asarray(first.active).tolist() == [True, True, False]
    member_a = jax.tree_util.tree_map(lambda a: a[0], first.members)
    err_a_before = tip_error(lambda s: igmm._predict(member_a, s, IN, (2,))[0], "A")
    _, (r, _, active, _, _) = trace(SPAWNING, sequence(("A", 300), seed=5), first)
    assert int(active.sum(-1).max()) == 2  # no spawn on the return
    assert float(r[100:, 0].min()) > 0.99
    again = bank.fit(first, sequence(("A", 300), seed=5), SPAWNING)
    err_bank = tip_error(lambda s: bank._predict(again, s, SPAWNING).mean, "A")
    assert err_bank <= 1.1 * err_a_before + 1e-3, (err_bank, err_a_before)
    single = igmm.fit(igmm.init(CFG), sequence(("A", 600), ("B", 600)), CFG)
    err_single = tip_error(lambda s: igmm._predict(single, s, IN, (2,))[0], "A")
    assert err_single > 5 * err_a_before, (err_single, err_a_before)  # one IGMM forgets A on B


def test_spawning_and_recycling_respect_the_capacity():
    """A (900) → B (500) → C (600) → D (600) with 3 slots: spawns for B and C fill them, D recycles the least used
    member that is not responsible when it fires, and no more than 3 members are ever active."""
    xs = sequence(("A", 900), ("B", 500), ("C", 600), ("D", 600))
    end, (r, _, active, usage, counts) = trace(SPAWNING, xs)
    assert int(active.sum(-1).max()) == 3 and int(end.spawned) == 3
    reset = np.nonzero(np.diff(np.asarray(counts), axis=0) < 0)  # a member whose count fell: recycled
    assert len(reset[0]) == 1
    t, slot = int(reset[0][0]) + 1, int(reset[1][0])
    assert t >= 2000  # during D
    winner = int(np.argmax(np.asarray(r[t - 1])))
    others = [b for b in range(3) if b != winner]
    assert slot == min(others, key=lambda b: float(usage[t - 1, b]))
    assert slot != winner and int(counts[-1, 0]) >= 900  # A's member, the most used, survives
    assert float(r[-1, slot]) > 0.99  # the recycled member now holds D


def test_the_vmapped_bank_equals_a_loop_over_trials():
    xs = jnp.stack([sequence(("A", 300), ("B", 300), seed=s) for s in range(3)])
    fit = jax.jit(jax.vmap(lambda x: jax.lax.scan(lambda s, d: (bank._update(s, d, SPAWNING, None), None),
                                                  bank.init(SPAWNING), x)[0]))
    batched = fit(xs)
    for i in range(3):
        one = bank.fit(bank.init(SPAWNING), xs[i], SPAWNING)
        for a, b in zip(jax.tree_util.tree_leaves(one), jax.tree_util.tree_leaves(batched)):
            np.testing.assert_allclose(np.asarray(b[i], np.float64), np.asarray(a, np.float64), rtol=1e-4, atol=1e-5)


def test_bad_settings_and_input_are_refused():
    for kw, msg in (({"members": 0}, "members"), ({"temperature": 0.0}, "temperature"),
                    ({"window": float("nan")}, "window"), ({"spawn_nll": float("inf")}, "spawn_nll"),
                    ({"spawn_after": 0}, "spawn_after"), ({"spawn_nll": 2.0, "score_cap": 1.0}, "score_cap"),
                    ({"in_idx": (0, 1, 2)}, "in_idx")):
        with pytest.raises(ValueError, match=msg):
            bank.BankConfig(**{"igmm": CFG, "in_idx": IN, **kw})
    state = bank.init(SPAWNING)
    with pytest.raises(ValueError, match="shape"):
        bank.update(state, jnp.zeros(2), SPAWNING)
    with pytest.raises(ValueError, match="finite|NaN"):
        bank.update(state, jnp.array([0.0, np.nan, 0.0]), SPAWNING)
    with pytest.raises(ValueError, match="s_in"):
        bank.predict(state, jnp.zeros(3), SPAWNING)


def test_the_oracle_context_picks_the_member_that_learns_and_predicts():
    """With context c the member c alone learns (the others untouched) and the prediction is its own."""
    config = bank.BankConfig(CFG, IN, members=2)
    a, b = stream(jax.random.key(1), "A", 200), stream(jax.random.key(2), "B", 200)
    state = bank.init(config)
    for x in a[:50]:
        state = bank.update(state, x, config, context=0)
    for x in b[:50]:
        state = bank.update(state, x, config, context=1)
    assert np.asarray(state.members.count).tolist() == [50, 50] and bool(state.active.all())
    single = igmm.fit(igmm.init(CFG), b[:50], CFG)
    for f in igmm.IGMMState._fields:
        np.testing.assert_allclose(np.asarray(getattr(state.members, f)[1], float), np.asarray(getattr(single, f), float),
                                   rtol=1e-5, atol=1e-6)
    q = jnp.array([0.5, 0.0])
    np.testing.assert_allclose(np.asarray(bank.predict(state, q, config, context=1).mean),
                               np.asarray(igmm.predict(single, q, IN).mean), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="context"):
        bank.update(state, a[0], config, context=2)


def test_step_with_its_cached_predictive_equals_update_then_predict():
    """`step` scores each datum with the predictive cached at the previous query: the same as `update` then
    `predict` (a spawn included: A then B with spawning on), at one GMR per member instead of two."""
    xs = sequence(("A", 150), ("B", 150))
    run = jax.jit(lambda s, xs: jax.lax.scan(
        lambda c, a: bank._step(c, a[0], a[1][:2], SPAWNING, None, None, jnp.bool_(True)), s, (xs[:-1], xs[1:])))
    end, preds = run(bank.init(SPAWNING), xs)

    def two(c, a):
        c = bank._update(c, a[0], SPAWNING, None)
        return c, bank._predict(c, a[1][:2], SPAWNING)

    ref_end, ref = jax.jit(lambda s, xs: jax.lax.scan(two, s, (xs[:-1], xs[1:])))(bank.init(SPAWNING), xs)
    assert int(ref_end.spawned) == 1 and int(end.spawned) == 1
    np.testing.assert_allclose(np.asarray(preds.mean), np.asarray(ref.mean), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.asarray(end.nll), np.asarray(ref_end.nll), rtol=1e-4, atol=1e-4)
    frozen, _ = bank.step(end, xs[0], xs[1, :2], SPAWNING, learn=False)  # learn=False: only the cache moves
    np.testing.assert_array_equal(np.asarray(frozen.members.means), np.asarray(end.members.means))
    assert int(frozen.count) == int(end.count)
