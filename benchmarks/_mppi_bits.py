"""MPPI's actions for fixed keys, as bytes: run in two checkouts, compare the hashes."""
import hashlib
import jax, jax.numpy as jnp, numpy as np
from dynamics.protocol import Prediction
from mppi.mppi import MPPI, MPPIConfig
from mppi.task import QuadraticTask

def model(x, u):
    nxt = x + 0.1 * jnp.concatenate([u, jnp.sin(x[:1]) * u[:1]])
    return Prediction(mean=nxt, var=0.01 + 0.001 * x**2, epistemic=0.02 * jnp.abs(x))

out = hashlib.sha256()
for cfg, task_kw in [
    (MPPIConfig(samples=64, horizon=8, iterations=3), {}),
    (MPPIConfig(samples=64, horizon=8, iterations=4, rollouts=4, risk=0.5, patience=2), {}),
    (MPPIConfig(samples=32, horizon=6, iterations=2, noise_std=None, sigma_at="input", carry_temperature=True), {"periodic_actions": True}),
]:
    task = QuadraticTask(state_dim=3, action_dim=2, u_min=(-1.0, -1.0), u_max=(1.0, 1.0), q=(1.0, 1.0, 0.1),
                         r=(0.01, 0.01), gamma=2.0, **task_kw)
    p = MPPI(model, task, cfg)
    st = p.init(jax.random.key(3), goal=jnp.array([1.0, -0.5, 0.0]))
    x = jnp.array([0.0, 0.2, 0.1])
    for _ in range(5):
        u, st, info = p.step(st, x)
        x = model(x, u).mean
        out.update(np.asarray(u).tobytes()); out.update(np.asarray(info.best_cost).tobytes())
        out.update(np.asarray(st.u).tobytes())
    print(cfg.rollouts, np.asarray(u), float(info.best_cost))
print("sha256", out.hexdigest())
