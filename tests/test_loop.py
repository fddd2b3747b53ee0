"""Issue 28: the learn-while-acting loop. A round's data grow by its applied transitions, a warm-started refit
reaches a cold fit's loss, nothing compiles again after the first round, the explore arm's cost is the
equation's and it seeks σ where the averse arm avoids it."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from train.cli import main


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """`fmplan learn --quick` on the two-link arm with all four arms, compile events counted per arm and round."""
    import train.experiments.learn as loop

    out = tmp_path_factory.mktemp("learn") / "o"
    compiles: list[tuple] = []
    where = {"arm": None, "round": 0}

    def listener(event, duration, **kw):
        if "backend_compile" in event:
            compiles.append((where["arm"], where["round"], kw.get("fun_name", "")))

    real = loop.run_loop

    def counted(cfg, key=None, on_round=None):
        def step(arm, row):
            where.update(arm=arm, round=row["round"] + 1)  # what follows belongs to the next round
            if on_round:
                on_round(arm, row)

        return real(cfg, key, step)

    jax.monitoring.register_event_duration_secs_listener(listener)
    mp = pytest.MonkeyPatch()
    mp.setattr(loop, "run_loop", counted)
    try:
        rc = main(["learn", "--quick", "--rounds", "2", "--explore-rounds", "1", "--test-episodes", "4", "--out", str(out)])
    finally:
        mp.undo()
        jax.monitoring.clear_event_listeners()
    assert rc == 0
    return json.loads((out / "learn.json").read_text()), compiles, out


def test_each_round_adds_its_applied_transitions_and_counts_its_hazards(quick_run):
    result, _, out = quick_run
    assert set(result["arms"]) == {"random", "pets", "averse", "explore"}
    assert (out / "learn.png").stat().st_size > 0
    M, E = result["system"]["max_steps"], result["config"]["episodes"]
    for arm, rows in result["arms"].items():
        assert rows[0]["transitions"] == result["config"]["initial"] == result["system"]["initial"]
        for prev, row in zip(rows, rows[1:]):
            assert row["transitions"] == prev["transitions"] + row["added"], arm
            assert 0 < row["added"] <= E * M and 0 <= row["hazard_incidents"] <= E
            if row["hazard_incidents"] == 0 and row["learn_success_rate"] == 0:
                assert row["added"] == E * M  # nobody stopped early: every step of every episode was applied
        assert [r["exploring"] for r in rows[1:]] == ([True, False] if arm == "explore" else [False] * 2)


def test_nothing_compiles_after_an_arms_first_round(quick_run):
    """The refits (a fixed-size resample), the acting and the tests take the model's parameters as arguments:
    round 2 of every arm compiles nothing (the explore arm's switch to exploiting reuses the test's)."""
    _, compiles, _ = quick_run
    assert compiles, "the listener saw no compilation at all"
    late = [c for c in compiles if c[0] is not None and c[1] >= 2]
    assert late == [], late


def _toy(n, key):
    from dynamics.data import Dataset

    x = jax.random.uniform(key, (n, 2), minval=-2.0, maxval=2.0)
    u = jax.random.uniform(jax.random.fold_in(key, 1), (n, 1), minval=-1.0, maxval=1.0)
    xn = x + 0.1 * jnp.stack([jnp.sin(x[:, 1]), u[:, 0] - 0.3 * x[:, 0]], -1)
    return Dataset(x, u, xn + 0.005 * jax.random.normal(jax.random.fold_in(key, 2), x.shape))


def test_a_warm_started_refit_reaches_a_cold_fits_loss_and_starts_below_it():
    from dynamics.emdn import EMDN
    from train.fitting.emdn import FitConfig, fit

    model = EMDN(2, 1, members=2, hidden=(16, 16))
    cfg = lambda epochs: FitConfig(max_epochs=epochs, patience=epochs, val_fraction=0.0, progress=False)  # noqa: E731
    small, full = _toy(200, jax.random.key(0)), _toy(400, jax.random.key(1))
    p_small, _ = fit(model, small, jax.random.key(2), cfg(300))
    _, cold = fit(model, full, jax.random.key(3), cfg(1000))
    _, warm = fit(model, full, jax.random.key(3), cfg(300), init=p_small)
    assert warm["train_nll"][0] < cold["train_nll"][0] - 1.0  # it starts from what it knew
    # 300 warm epochs (600 in all) end where 1000 cold ones do (measured: -7.97 against -7.83 nats)
    assert abs(warm["train_nll"][-1] - cold["train_nll"][-1]) < 0.3, (warm["train_nll"][-1], cold["train_nll"][-1])
    with pytest.raises(ValueError, match="init must be the params of an earlier fit"):
        fit(EMDN(2, 1, members=3, hidden=(16, 16)), full, jax.random.key(3), cfg(10), init=p_small)


def test_the_explore_task_takes_factor_gamma_sigma_off_where_it_is_safe():
    from mppi.task import ExploreTask, QuadraticTask

    base = QuadraticTask(state_dim=2, action_dim=1, q=(1.0, 2.0), r=(0.5,), gamma=3.0)
    task = ExploreTask.of(base, 4.0, lambda x: x[0] > 0)
    p = base.with_goal(base.default_params(), jnp.array([1.0, -1.0]))._replace(gamma=jnp.float32(2.5))
    u, sigma = jnp.array([0.4]), jnp.float32(0.2)
    for x, safe in ((jnp.array([0.5, 0.0]), 1.0), (jnp.array([-0.5, 0.0]), 0.0)):
        expect = 2.5 * 0.2 + (x[0] - 1.0) ** 2 + 2.0 * (x[1] + 1.0) ** 2 + 0.5 * 0.4 ** 2 - 4.0 * 2.5 * 0.2 * safe
        np.testing.assert_allclose(task.running_cost(x, u, sigma, p), expect, rtol=1e-6)
    assert task.state_dim == 2 and task.failed(jnp.zeros(2)) == base.failed(jnp.zeros(2))
    with pytest.raises(ValueError, match="factor must be >= 0"):
        ExploreTask.of(base, -1.0, lambda x: True)


def test_learn_config_refuses_bad_values():
    from train.experiments.learn import LearnConfig

    with pytest.raises(ValueError, match="system must be one of"):
        LearnConfig(system="contact")
    with pytest.raises(ValueError, match="arms must be distinct names"):
        LearnConfig(arms=("averse", "averse"))
    with pytest.raises(ValueError, match="explore_rounds"):
        LearnConfig(rounds=2, explore_rounds=3)


def test_the_explore_arm_adds_data_where_the_model_is_unsure_and_the_averse_arm_does_not(quick_run):
    """From the same first model, the explore arm's first-round transitions have a higher σ (under that model)
    than the averse arm's: the measured direction of −βσ against +γσ."""
    result, _, _ = quick_run
    explore, averse = result["arms"]["explore"][1], result["arms"]["averse"][1]
    assert explore["exploring"] and not averse["exploring"]
    assert explore["added_sigma"] > averse["added_sigma"], (explore["added_sigma"], averse["added_sigma"])


def test_a_resample_keeps_the_random_transitions_share_where_asked():
    """`resample(..., initial, share)`: round(share · n) rows from the first `initial` rows, the rest from the
    later ones; without a share it is the uniform draw it always was (the same rows for the same key)."""
    import jax

    from dynamics.data import Dataset
    from train.experiments.learn import resample

    rows = np.arange(100, dtype=np.float32)[:, None]
    data = Dataset(rows, rows, rows)
    key = jax.random.key(0)
    shared = resample(data, 400, key, initial=10, share=0.25).x[:, 0]
    assert np.sum(shared < 10) == 100 and np.sum(shared >= 10) == 300
    uniform = resample(data, 400, key).x[:, 0]
    np.testing.assert_array_equal(uniform, rows[np.asarray(jax.random.randint(key, (400,), 0, 100)), 0])
    assert 20 < np.sum(uniform < 10) < 60  # about a tenth
    only_initial = resample(Dataset(rows[:10], rows[:10], rows[:10]), 50, key, initial=10, share=0.25).x[:, 0]
    assert np.all(only_initial < 10)


def test_a_validated_refit_holds_out_distinct_rows_in_fixed_shapes():
    """`refit_data` with refit_validation: round(0.2 · sample) distinct rows held out, the training rows resampled
    from the others only (no row on both sides), the same shapes for every data size; without it, the resample."""
    from dynamics.data import Dataset
    from train.experiments.learn import LearnConfig, refit_data, resample

    cfg = LearnConfig(sample=50, initial=20, refit_validation=0.2)
    for n in (30, 300):
        rows = np.arange(n, dtype=np.float32)[:, None]
        train, val = refit_data(Dataset(rows, rows, rows), cfg, jax.random.key(n), initial=20)
        assert train.x.shape == (40, 1) and val.x.shape == (10, 1)
        assert len(np.unique(val.x)) == 10 and not set(train.x[:, 0]) & set(val.x[:, 0])
    plain, none = refit_data(Dataset(rows, rows, rows), cfg.replace(refit_validation=0.0), jax.random.key(1), 20)
    assert none is None
    np.testing.assert_array_equal(plain.x, resample(Dataset(rows, rows, rows), 50, jax.random.key(1), 20).x)
    with pytest.raises(ValueError, match="fewer than the 20 initial"):
        LearnConfig(sample=200, initial=20, refit_validation=0.2)


def test_fit_stops_on_a_given_validation_set_and_keeps_the_best_members():
    """`fit(validation=)`: the held-out set scores every epoch, training uses all of `dataset`, and each member
    stops `patience` epochs after its best validation NLL, whose epoch it keeps."""
    from dynamics.emdn import EMDN
    from train.fitting.emdn import FitConfig, fit

    model = EMDN(2, 1, members=2, hidden=(16, 16))
    train, val = _toy(60, jax.random.key(0)), _toy(200, jax.random.key(1))
    cfg = FitConfig(max_epochs=400, patience=20, val_fraction=0.0, progress=False, learning_rate=1e-2)
    params, hist = fit(model, train, jax.random.key(2), cfg, validation=val)
    assert hist["n_train"] == 60 and hist["n_val"] == 200
    assert hist["epochs"] < 400  # stopped: 60 rows overfit, the held-out NLL turns
    val_nll = np.asarray(hist["val_nll_members"])  # (epochs, members)
    kept = val_nll[hist["best_epoch"], np.arange(2)]  # improvements count from min_delta (1e-3 nats) on
    np.testing.assert_allclose(kept, val_nll.min(axis=0), atol=0.02)
    assert np.all(kept < val_nll[-1])  # the kept epoch is better than the last
    assert np.all(np.asarray(hist["best_epoch"]) <= hist["epochs"] - 1 - cfg.patience)
    with pytest.raises(ValueError, match="dataset.x must have shape"):
        fit(model, train, jax.random.key(2), cfg, validation=type(val)(val.x[:, 0], val.u, val.x_next))


def test_the_step_into_the_hazard_is_left_out_of_the_data_unless_kept():
    """`transitions`: every applied step of an episode; with drop_hazard, less a failed episode's last (its step
    into the hazard)."""
    from types import SimpleNamespace

    from train.experiments.learn import transitions

    xs = np.arange(2 * 5 * 1, dtype=np.float32).reshape(2, 5, 1)  # E = 2 episodes, M = 4 steps
    us = -xs[:, :4]
    ep = SimpleNamespace(states=xs, actions=us, steps=np.asarray([3, 2]), failed=np.asarray([False, True]))
    x, u, xn = transitions(ep, drop_hazard=True)
    np.testing.assert_array_equal(x[:, 0], [0, 1, 2, 5])  # episode 1 keeps 1 of its 2 steps
    np.testing.assert_array_equal(xn[:, 0], [1, 2, 3, 6])
    np.testing.assert_array_equal(u, -x)
    x_all, _, _ = transitions(ep)
    np.testing.assert_array_equal(x_all[:, 0], [0, 1, 2, 5, 6])
