"""MPPI's actions for fixed keys, hashed: run it in two checkouts and compare the printed SHA-256.

    python benchmarks/_mppi_bits.py                          # this checkout
    PYTHONPATH=OTHER python benchmarks/_mppi_bits.py         # another one's mppi/ and dynamics/

Three configurations on a small analytic model (deterministic; R = 4 sampled rollouts with risk and early
stopping; periodic actions, eq. 3.9's noise, σ at the input, carried temperature), five decisions each from a
fixed key. The hash covers every action, best cost and warm-start sequence, bit for bit (issue 26: "MPPI's actions
are bit-identical for the same key" across the redesign)."""
import hashlib
import sys
from pathlib import Path

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]  # not ./mppi.py

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import mppi  # noqa: E402
from dynamics.protocol import Prediction  # noqa: E402
from mppi.mppi import MPPI, MPPIConfig  # noqa: E402
from mppi.task import QuadraticTask  # noqa: E402


def model(x, u):
    nxt = x + 0.1 * jnp.concatenate([u, jnp.sin(x[:1]) * u[:1]])
    return Prediction(mean=nxt, var=0.01 + 0.001 * x**2, epistemic=0.02 * jnp.abs(x))

out = hashlib.sha256()
for cfg, task_kw in [
    (MPPIConfig(samples=64, horizon=8, iterations=3), {}),
    (MPPIConfig(samples=64, horizon=8, iterations=4, rollouts=4, risk=0.5, patience=2), {}),
    (MPPIConfig(samples=32, horizon=6, iterations=2, noise_std=None, sigma_at="input", carry_temperature=True),
     {"periodic_actions": True}),
]:
    task = QuadraticTask(state_dim=3, action_dim=2, u_min=(-1.0, -1.0), u_max=(1.0, 1.0), q=(1.0, 1.0, 0.1),
                         r=(0.01, 0.01), gamma=2.0, **task_kw)
    p = MPPI(model, task, cfg)
    st = p.init(jax.random.key(3), goal=jnp.array([1.0, -0.5, 0.0]))
    x = jnp.array([0.0, 0.2, 0.1])
    for _ in range(5):
        u, st, info = p.step(st, x)
        x = model(x, u).mean
        for a in (u, info.best_cost, st.u):
            out.update(np.asarray(a).tobytes())
    print(cfg.rollouts, np.asarray(u), float(info.best_cost))
print("mppi from", Path(mppi.__file__).parent)
print("sha256", out.hexdigest())
