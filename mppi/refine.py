"""Gradient refinement of a plan: projected Adam on a control sequence's rollout cost.

The planners' rollouts are pure JAX, so a control sequence's cost under the model and task
(`mppi.mppi.MPPI.trajectory_cost_pure`, eq. 3.6) is a differentiable function of the controls. `refine_plan`
descends it from the plan MPPI returns (`MPPIInfo.controls`), keeping the iterates within the task's action
bounds; `projected_descent` is the optimiser (optax Adam, one `lax.scan`) for any cost. notebooks/02 uses both.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import optax

from dynamics.checks import check_int_at_least, check_real


class Refined(NamedTuple):
    """controls: (T, du) the lowest-cost iterate; cost: () its cost; history: (steps + 1,) the cost of every
    iterate (index 0: the start, so history[0] is the cost of the sequence that was refined)."""

    controls: Any
    cost: Any
    history: Any


def projected_descent(cost_fn: Callable, x0, steps: int, learning_rate: float,
                      project: Callable | None = None) -> Refined:
    """Adam (optax) on cost_fn(x) -> (), each iterate mapped back by `project` (e.g. a clip to bounds).
    Pure; one lax.scan. x0: array of any shape. Returns the best iterate seen (`Refined`)."""
    _check_steps(steps, learning_rate)
    project = (lambda x: x) if project is None else project
    opt = optax.adam(learning_rate)
    value_and_grad = jax.value_and_grad(cost_fn)
    x0 = project(jnp.asarray(x0, jnp.float32))

    def body(carry, _):
        x, state, best_x, best_c = carry
        c, g = value_and_grad(x)
        better = c < best_c
        best_x = jnp.where(better, x, best_x)
        best_c = jnp.where(better, c, best_c)
        updates, state = opt.update(g, state, x)
        x = project(optax.apply_updates(x, updates))
        return (x, state, best_x, best_c), c

    carry0 = (x0, opt.init(x0), x0, jnp.asarray(jnp.inf, jnp.float32))
    (x, _, best_x, best_c), costs = jax.lax.scan(body, carry0, None, length=steps)
    c_last = cost_fn(x)
    best_x = jnp.where(c_last < best_c, x, best_x)
    best_c = jnp.minimum(c_last, best_c)
    return Refined(best_x, best_c, jnp.concatenate([costs, c_last[None]]))


def refine_plan(planner, x0, controls, goal, key, cost=None, steps: int = 50, learning_rate: float = 0.02) -> Refined:
    """Refine a control sequence by projected Adam on its rollout cost under `planner`'s model and task.

    planner: `mppi.MPPI`; x0: (dx,) start; controls: (T, du) e.g. `MPPIInfo.controls`; goal: (dx,); key: the
    rollout key (fixed, so a sampled cost is a deterministic function of the controls); cost: the task's
    cost parameters (default the task's). The iterates stay within the task's action bounds: clipped, or
    wrapped round for periodic actions (as MPPI itself does). Pure and jittable (steps and learning_rate
    are Python numbers). Returns `Refined` (history[0] = the cost of `controls`).
    """
    task = planner.task
    if task.periodic_actions:
        project = planner.wrap
    else:
        lo = -jnp.inf if task.u_min is None else jnp.asarray(task.u_min, jnp.float32)
        hi = jnp.inf if task.u_max is None else jnp.asarray(task.u_max, jnp.float32)
        project = lambda u: jnp.clip(u, lo, hi)  # noqa: E731
    cost = planner.default_cost(goal) if cost is None else task.with_goal(cost, jnp.asarray(goal, jnp.float32))

    def objective(u):
        return planner.trajectory_cost_pure(x0, u, cost, key)

    return projected_descent(objective, controls, steps, learning_rate, project)


def _check_steps(steps, learning_rate) -> None:
    check_int_at_least("steps", steps, 1, numpy=False)
    check_real("learning_rate", learning_rate, 0.0, low_open=True)
