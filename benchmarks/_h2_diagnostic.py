"""H2 diagnostic (not a speed benchmark): calibration of H2's GP and E-MDN on held-out reality pushes, and
H2's arms with R = 1 rollout instead of the preset's R sampled ones. Same setup, keys and pairs as
`fmplan push --experiment h2`. Prints lines; see benchmarks/RESULTS.md ("H2 and H3 with the push encoding").

    python benchmarks/_h2_diagnostic.py
"""

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np

from sims import PushWorld
from sims.push import collect
from train.experiments.push_scenario import (PushSetup, collect_data, make_planner, random_pairs, run_batch,
                                             train_emdn, train_gp)

setup = PushSetup(progress=False)
key = jax.random.key(setup.seed)
reality = PushWorld(replace(setup.world, friction=setup.h2_friction))
k_data, k_emdn, k_gp, k_pairs, k_ep = (jax.random.fold_in(key, i) for i in (11, 12, 13, 14, 15))
ds = collect_data(reality, setup, k_data)
emdn, params, _ = train_emdn(ds, setup, k_emdn)
gp, _ = train_gp(ds, setup, k_gp)
models = {"GP": gp, "E-MDN": emdn.bind(params)}
test = collect(reality, jax.random.fold_in(key, 16), 256)
x, u, xn = (jnp.asarray(a) for a in (test.x, test.u, test.x_next))
for name, fn in models.items():
    p = fn(x, u)
    err = np.abs(np.asarray(p.mean[:, :2] - xn[:, :2]))
    sd = np.sqrt(np.asarray(p.var[:, :2]))
    z = err / sd
    print(f"{name}: |err| xy mean {err.mean():.4f} m, predicted σ xy mean {sd.mean():.4f} m, "
          f"median |z| {np.median(z):.2f} (0.67 if calibrated), σθ {np.sqrt(np.asarray(p.var[:, 2])).mean():.4f}")
cfg, task = setup.planner(sigma_at="input"), setup.task(reality, gamma=0.0)
starts, goals = random_pairs(setup, k_pairs)
for R in (cfg.rollouts, 1):
    for name, fn in models.items():
        if name == "GP" and R != 1:
            continue
        res = run_batch(reality, make_planner(fn, task, replace(cfg, rollouts=R)), setup, starts, goals, k_ep)
        st = np.asarray(res.steps)[np.asarray(res.success)]
        print(f"{name} R={R}: success {np.mean(np.asarray(res.success)):.0%}, pushes {st.mean():.2f} {st.tolist()}")
