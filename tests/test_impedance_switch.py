"""The bank of IGMMs in the impedance controller and the context-switching laps (issue 29).

A bank of one in the controller is the single-IGMM controller to float32 rounding (XLA fuses the larger program
differently: 1 ulp seen in a 300-step trial); the oracle's responsibilities are
its context; the switch run's laps carry the model, and its summary compares each return with the previous
visit's last lap."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dynamics import igmm_bank
from sims import features
from sims import impedance as imp
from train.experiments import impedance_switch as sw


@pytest.fixture(scope="module")
def spring_task():
    from sims.tasks.springs import SpringConfig, SpringTask

    return SpringTask(SpringConfig(kind="linear"))


def test_a_bank_of_one_in_the_controller_is_the_single_igmm_controller(spring_task):
    single = imp.ImpedanceConfig(sensor_noise=0.3, igmm=imp.default_igmm_config(capacity=4))
    one = dataclasses.replace(single, bank=igmm_bank.BankConfig(single.igmm, features.IN_IDX, members=1,
                                                                spawn_nll=0.0, spawn_after=1))
    out = []
    for cfg in (single, one):
        trial = jax.jit(imp.make_trial(spring_task, cfg, 300, record_every=3))
        out.append(trial(cfg.params(), jax.random.PRNGKey(0), jnp.array([0.01, -0.01, 0.0])))
    (m1, log1, cs1), (m2, log2, cs2) = out
    for a, b in zip(jax.tree_util.tree_leaves(m1), jax.tree_util.tree_leaves(m2)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-7)
    for f in ("x", "force", "force_pred", "stiffness", "command"):
        np.testing.assert_allclose(np.asarray(getattr(log1, f)), np.asarray(getattr(log2, f)), rtol=1e-6, atol=1e-6)
    assert float(np.abs(np.asarray(log1.force_pred)).max()) > 0.5  # the model learned and predicts the spring
    assert log1.responsibilities is None and np.all(np.asarray(log2.responsibilities) == 1.0)
    for f in cs1.model._fields:
        np.testing.assert_allclose(np.asarray(getattr(cs1.model, f), np.float64),
                                   np.asarray(getattr(cs2.model.members, f))[0].astype(np.float64), rtol=1e-3, atol=1e-4)


def test_bank_settings_are_checked_against_the_layout():
    cfg = imp.default_igmm_config(capacity=4)
    with pytest.raises(ValueError, match="needs a bank"):
        imp.ImpedanceConfig(igmm=cfg, context=0)
    bank = igmm_bank.BankConfig(cfg, features.IN_IDX, members=2)
    with pytest.raises(ValueError, match="context must be"):
        imp.ImpedanceConfig(igmm=cfg, bank=bank, context=2)
    with pytest.raises(ValueError, match="layout"):
        imp.ImpedanceConfig(igmm=cfg, bank=igmm_bank.BankConfig(cfg, (0, 1, 2), members=2))
    for kw, msg in (({"laps": (0,)}, "laps"), ({"laps": (0, 2)}, "laps"), ({"models": ("bank", "bank")}, "models"),
                    ({"capacity": 7, "members": 2}, "multiple"), ({"task": "porridge-switch"}, "task")):
        with pytest.raises(ValueError, match=msg):
            sw.SwitchConfig(**kw)


def test_switch_laps_carry_the_model_and_the_summary_compares_returns(tmp_path):
    config = sw.SwitchConfig.quick("spring-switch", models=("oracle", "bank"), laps=(0, 1, 0), steps=300,
                                   record_every=3, members=2, capacity=4)
    result = sw.run_switch(config)
    oracle, bank = (result["laps"][a] for a in ("oracle", "bank"))
    summary = sw.summarise(result)
    # the model is carried: the oracle's member 1 starts lap 3 learned, and predicts the force better than in lap 1
    err = {r["lap"]: r["force_error"] for r in summary["rows"] if r["arm"] == "oracle"}
    assert err[3] < 0.9 * err[1], err
    # the oracle's responsibilities are its context, one-hot; the bank's sum to 1
    for lap in oracle:
        np.testing.assert_array_equal(np.asarray(lap["log"].responsibilities[..., lap["context"]]), 1.0)
    for lap in bank:
        np.testing.assert_allclose(np.asarray(lap["log"].responsibilities).sum(-1), 1.0, rtol=1e-5)
    assert [(r["arm"], r["lap"]) for r in summary["returns"]] == [("oracle", 3), ("bank", 3)]
    for r in summary["returns"]:
        rows = {x["lap"]: x for x in summary["rows"] if x["arm"] == r["arm"]}
        assert r["rms_ratio"] == pytest.approx(rows[3]["rms_mm"] / rows[1]["rms_mm"])
    paths = sw.save_switch(result, tmp_path)
    assert paths["json"].is_file() and paths["plot"].is_file()
    assert "lap 3 (c1)" in sw.format_table(summary)
