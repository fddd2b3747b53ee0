"""Aid (not a CI benchmark): native MuJoCo (`mujoco.rollout`) vs MJX `vmap(step)` for `sims.mjx_world.collect`.

Prints seconds per batch of transitions (compile separately) and the largest native-vs-MJX difference, for
the two-link arm (no constraint rows) and a box sliding and tumbling on a plane (contacts). Run: `python
benchmarks/_mjx_world_collect.py`; the figures are quoted in `sims.mjx_world.collect`'s docstring.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from sims.mjx_world import MJXWorld, native_step
from sims.two_link import sample_states, two_link_world

BOX_XML = """
<mujoco><option timestep="0.005"/>
  <worldbody><geom type="plane" size="2 2 0.1"/>
    <body pos="0 0 0.1"><freejoint name="free"/><geom type="box" size="0.05 0.05 0.05" mass="0.2"/></body>
  </worldbody>
  <actuator><motor joint="free" gear="1 0 0 0 0 0" ctrlrange="-1 1"/></actuator>
</mujoco>"""


def timed(fn, reps=3):
    best = float("inf")
    for _ in range(reps):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - t0)
    return best, out


def compare(name, world, x, u):
    f = world.batched_step()
    t0 = time.perf_counter()
    jax.block_until_ready(f(x, u))
    compile_s = time.perf_counter() - t0
    t_mjx, y_mjx = timed(lambda: f(x, u))
    t_nat, y_nat = timed(lambda: native_step(world, x, u))
    err = float(np.max(np.abs(np.asarray(y_mjx) - y_nat)))
    steps = x.shape[0] * world.substeps
    med = float(np.median(np.max(np.abs(np.asarray(y_mjx) - y_nat), axis=1)))
    print(f"{name:10s} n={x.shape[0]:6d}  mjx {t_mjx:7.3f} s ({steps / t_mjx:9.0f} steps/s, compile {compile_s:5.1f} s)"
          f"  native {t_nat:7.3f} s ({steps / t_nat:9.0f} steps/s)  |diff| max {err:.2e} median {med:.2e}")


def main():
    print(jax.devices()[0].platform, "threads: native 1")
    arm = two_link_world()
    for n in (1024, 4096, 16384):
        key = jax.random.PRNGKey(n)
        x = sample_states(key, n)
        u = jax.random.uniform(jax.random.fold_in(key, 1), (n, 2), jnp.float32, -3, 3)
        compare("two_link", arm, x, u)
    box = MJXWorld(BOX_XML, substeps=20)
    for n in (256, 1024):
        qpos = np.tile(np.array([0, 0, 0.05, 1, 0, 0, 0], np.float32), (n, 1))
        qpos[:, :2] = np.random.default_rng(0).uniform(-1, 1, (n, 2))
        qvel = np.zeros((n, 6), np.float32)  # sliding and tumbling: contacts open and close
        qvel[:, :2] = np.random.default_rng(1).uniform(-1, 1, (n, 2))
        qvel[:, 3:] = np.random.default_rng(2).uniform(-3, 3, (n, 3))
        x = jnp.asarray(np.concatenate([qpos, qvel], 1))
        u = jax.random.uniform(jax.random.PRNGKey(n), (n, 1), jnp.float32, -1, 1)
        compare("box_plane", box, x, u)


if __name__ == "__main__":
    main()
