"""The default E-MDN on systems of the model zoo (issue 25), as a user fits it: `EMDN(dx, du, angle_dims=...)` and
`FitConfig()`, 2000 random transitions outside the lesion, 500 held out (`sims.zoo`).

Each test bounds the held-out one-step error against an oracle computed here, the least-squares affine model of
the change in (x, u) (numpy's lstsq, the same inputs), and against the error measured in benchmarks/RESULTS.md
("A forward model for any system"), and asks the lesion ratio (epistemic σ inside / outside) to be >= 2.
The metrics are benchmarks/model_zoo.py's own (`evaluate`), so the test and the zoo table measure alike.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import jax
import numpy as np
import pytest

from dynamics import EMDN
from dynamics.encoding import StateCoding
from sims import zoo
from train.fitting.emdn import FitConfig, fit


def _zoo_bench():
    spec = importlib.util.spec_from_file_location(
        "fmplan_bench_model_zoo", Path(__file__).resolve().parents[1] / "benchmarks" / "model_zoo.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def linear_error(zsys, train, test, dims) -> float:
    """Held-out one-step error of the least-squares affine map of the default features (and 1) to Δ."""
    c = StateCoding(zsys.state_dim, zsys.action_dim, zsys.angle_dims)
    feats = lambda d: np.concatenate([np.asarray(c.features(d.x, d.u)), np.ones((len(d.x), 1))], -1)  # noqa: E731
    w = np.linalg.lstsq(feats(train), np.asarray(c.delta(train.x, train.x_next)), rcond=None)[0]
    pred = c.compose(test.x, feats(test) @ w)
    return float(np.mean(np.linalg.norm(np.asarray(c.delta(pred, test.x_next))[:, dims], axis=-1)))


# system: the largest held-out error accepted (about 2x the zoo's, RESULTS.md), and the largest share of the
# linear model's error (measured: pendulum 0.0003 of 0.058, 0.5 %; two-link 0.0011 of 0.106, 1 %; chain 0.168 of
# 0.297, 57 %)
BOUNDS = {"pendulum": (6e-4, 0.02), "two_link": (0.003, 0.03), "chain": (0.3, 0.75)}


@pytest.mark.parametrize("name", sorted(BOUNDS))
def test_default_emdn_is_accurate_and_sees_the_lesion_on_a_zoo_system(name):
    bench = _zoo_bench()
    zsys = zoo.system(name)
    train, test = zoo.zoo_data(zsys, jax.random.key(0), 2000, 500)
    probes = zoo.lesion_probes(zsys, jax.random.key(1), 500)
    rollouts = zoo.rollout_data(zsys, jax.random.key(2), 50, 20)
    model = EMDN(zsys.state_dim, zsys.action_dim, angle_dims=zsys.angle_dims, encoding=zsys.encoding)
    params, _ = fit(model, train, jax.random.key(100), FitConfig(progress=False))
    r = bench.evaluate(model.bind(params), zsys, train, test, probes, rollouts)
    dims = list(bench.ERROR_DIMS.get(name, range(zsys.state_dim)))
    max_err, max_share = BOUNDS[name]
    lin = linear_error(zsys, train, test, dims)
    assert r["err"] <= max_err, r
    assert r["err"] <= max_share * lin, (r["err"], lin)
    assert r["ratio"] >= 2.0, r
    assert np.isfinite(r["nll"]) and np.isfinite(r["open_loop"])
