"""Gradients through fmplan: differentiate a closed loop, tune a stiffness law, check by FD.

fmplan's forward models, planners and simulated trials are pure JAX, so an E-MDN rollout cost, a whole
closed-loop push episode and a batch of MJX impedance trials are differentiable functions of their inputs
and parameters. The pieces here are what notebooks/02 and 03 and tests/test_gradients.py use (the gradient
refinement of a plan is `mppi.refine`'s):

- `closed_loop` / `mean_distances` / `mean_final_distance`: N decisions of an MPPI planner against a pure `step_fn` (the
  "reality"; `mean_step(model)` plays it with a model's mean), a fixed number of pushes and no early stop
  (an episode that ends when the goal is reached is a discontinuous function of the parameters).
  With `patience = 0` (fixed MPPI iterations, `lax.scan`) the outcome is differentiable w.r.t.
  `MPPIParams` (λ, the noise) and the task's cost parameters (γ, Q, R) through the softmax update (eq. 3.7–3.8), but only piecewise:
  eq. 3.13's λ switch (δ > 0) and periodic action wrapping are jumps, and at λ far below the spread of
  the sampled costs the weights are nearly an argmax, so the outcome is rough and its exact pointwise
  gradient large and erratic (measured in notebooks/02). Use δ = 0, clipped actions and λ of the order
  of the costs' spread where the gradient is to mean a sensitivity.
- `descend`: projected Adam with per-parameter step sizes over a NamedTuple of parameters, one call of a
  given (compiled) value-and-gradient function per step, e.g. on `sims.impedance.stiffness_objective` (the
  stiffness law's loss over batched MJX trials) kept valid by `sims.impedance.project_stiffness`. The optimiser loop runs in Python —
  each step is one compiled batched call — so that the same compiled gradient also serves the
  finite-difference check (compiling the gradient of a spring trial takes ~30-40 s of CPU on the
  2-core machine; a second compile would double that).
- `central_difference`, `directional_difference`, `fd_check`, `relative_error`: finite-difference checks.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Mapping, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from dynamics.checks import check_int_at_least
from dynamics.protocol import as_prediction


# ---------------------------------------------------------------------------------------------------
# Finite differences
# ---------------------------------------------------------------------------------------------------
def relative_error(value: float, reference: float, floor: float = 1e-30) -> float:
    """|value − reference| / |reference| (reference floored at `floor`), as a float."""
    value, reference = float(value), float(reference)
    return abs(value - reference) / max(abs(reference), floor)


def central_difference(fn: Callable[[Any], Any], params: NamedTuple, name: str, h: float):
    """(fn(p + h e) − fn(p − h e)) / 2h for the scalar field `name` of the NamedTuple `params`.

    fn: params -> () or an array (of a tuple the first entry is taken, recursively, so a value-and-gradient
    function works too, with or without `has_aux`). Returns a float for a scalar fn, else an ndarray of
    fn's shape (float64).
    """
    if not h > 0:
        raise ValueError(f"h must be > 0, got {h}")
    if not hasattr(params, "_replace") or name not in params._fields:
        raise ValueError(f"params must be a NamedTuple with field {name!r}, got {type(params).__name__}")
    base = getattr(params, name)
    if base is None:
        raise ValueError(f"params.{name} is None")
    up = _value(fn(params._replace(**{name: base + h})))
    down = _value(fn(params._replace(**{name: base - h})))
    d = (up - down) / (2.0 * h)
    return float(d) if d.shape == () else d


def directional_difference(fn: Callable[[Any], Any], x, direction, h: float) -> float:
    """(fn(x + h v) − fn(x − h v)) / 2h: the central-difference derivative of fn along v (arrays)."""
    if not h > 0:
        raise ValueError(f"h must be > 0, got {h}")
    x, v = jnp.asarray(x), jnp.asarray(direction, jnp.asarray(x).dtype)
    if x.shape != v.shape:
        raise ValueError(f"direction must have the shape of x {x.shape}, got {v.shape}")
    return (_scalar(fn(x + h * v)) - _scalar(fn(x - h * v))) / (2.0 * h)


def fd_check(fn: Callable[[Any], Any], grads: NamedTuple, params: NamedTuple, steps: Mapping[str, float]) -> dict:
    """Compare the gradient fields `grads.<name>` with central differences of fn at `params`.

    steps: {field name: h}. Returns {name: {"grad", "fd", "h", "rel_error"}} (floats), rel_error =
    |grad − fd| / |fd|.
    """
    out = {}
    for name, h in steps.items():
        g = float(np.asarray(getattr(grads, name)))
        fd = central_difference(fn, params, name, h)
        if not isinstance(fd, float):
            raise ValueError(f"fd_check needs a scalar fn, got shape {fd.shape}")
        out[name] = {"grad": g, "fd": fd, "h": float(h), "rel_error": relative_error(g, fd)}
    return out


def _value(v) -> np.ndarray:
    while isinstance(v, tuple):  # (value, grads) or ((value, aux), grads): the value
        v = v[0]
    return np.asarray(v, np.float64)


def _scalar(v) -> float:
    a = _value(v)
    if a.shape != ():
        raise ValueError(f"fn must return a scalar, got shape {a.shape}")
    return float(a)


# ---------------------------------------------------------------------------------------------------
# Closed loop: differentiable w.r.t. the planner's parameters
# ---------------------------------------------------------------------------------------------------
class ClosedLoop(NamedTuple):
    """states: (N + 1, dx) poses (states[0] = start); actions: (N, du); best_cost: (N,) per decision."""

    states: Any
    actions: Any
    best_cost: Any


def mean_step(model_fn: Callable) -> Callable:
    """A deterministic `step_fn(x (dx,), u (du,)) -> (dx,)` from a forward model: its predicted mean."""
    return lambda x, u: as_prediction(model_fn(x, u)).mean


def closed_loop(planner, step_fn: Callable, start, goal, key, params, pushes: int, cost=None) -> ClosedLoop:
    """`pushes` decisions of `planner` (an `MPPI`) from `start` (dx,) towards `goal` (dx,), each applied to
    `step_fn(x, u) -> x'` (pure). No early stop. params: `MPPIParams`; cost: the task's cost parameters
    (default the task's). Pure; vmap it over episodes, grad it w.r.t. `params` or `cost` (γ, Q, R) when
    `planner.config.patience == 0` (a `lax.while_loop` has no reverse-mode gradient; see the module doc
    for where the gradient is meaningful)."""
    check_int_at_least("pushes", pushes, 1, numpy=False)
    start = jnp.asarray(start, jnp.float32)
    state0 = planner.init(key, goal=goal, params=params, cost=cost)

    def body(carry, _):
        x, state = carry
        u, state, info = planner.step_pure(state, x, params)
        x_next = jnp.asarray(step_fn(x, u), jnp.float32)
        return (x_next, state), (x_next, u, info.best_cost)

    _, (xs, us, best) = jax.lax.scan(body, (start, state0), None, length=pushes)
    return ClosedLoop(jnp.concatenate([start[None], xs]), us, best)


def distances_to_goal(states, goal):
    """Distance (m) of every pose's position from the goal's: states (..., N + 1, dx), goal (..., dx) ->
    (..., N + 1). Smooth at zero (a 1e-12 m² floor), so its gradient is finite everywhere."""
    d = states[..., :, :2] - jnp.asarray(goal)[..., None, :2]
    return jnp.sqrt(jnp.sum(d * d, axis=-1) + 1e-12)


def final_distance(states, goal):
    """Distance (m) of the last pose from the goal (`distances_to_goal` at the end): (..., N + 1, dx) -> (...)."""
    return distances_to_goal(states, goal)[..., -1]


def mean_distances(planner, step_fn: Callable, starts, goals, keys, params, pushes: int, cost=None):
    """Mean over E episodes of the distance to the goal after n = 0..pushes closed-loop decisions:
    starts, goals (E, dx), keys (E,) PRNG keys -> (pushes + 1,) m. Pure; `jax.jacrev` it w.r.t. `params`
    or `cost` for the sensitivity of the outcome after every number of pushes at once."""
    loops = jax.vmap(lambda s, g, k: closed_loop(planner, step_fn, s, g, k, params, pushes, cost))(starts, goals, keys)
    return jnp.mean(distances_to_goal(loops.states, jnp.asarray(goals, jnp.float32)), axis=0)


def mean_final_distance(planner, step_fn: Callable, starts, goals, keys, params, pushes: int, cost=None):
    """Mean over E episodes of `final_distance` after `pushes` closed-loop decisions -> (): the last entry of
    `mean_distances`, the scalar to `jax.grad` for a sensitivity."""
    return mean_distances(planner, step_fn, starts, goals, keys, params, pushes, cost)[-1]


# ---------------------------------------------------------------------------------------------------
# Projected Adam (the stiffness law's objective and projection are `sims.impedance`'s)
# ---------------------------------------------------------------------------------------------------
class Descent(NamedTuple):
    """params: the lowest-loss iterate; loss: its loss (float); losses: (steps + 1,) loss of every iterate
    (index 0: the start); trajectory: list of the iterates (steps + 1 NamedTuples of numpy values)."""

    params: Any
    loss: float
    losses: np.ndarray
    trajectory: list


def descend(value_and_grad: Callable, params0, steps: int, step_sizes, project: Callable | None = None,
            b1: float = 0.9, b2: float = 0.999) -> Descent:
    """Projected Adam: p ← project(p − step_sizes ⊙ adam_direction(∇loss)), `steps` times.

    value_and_grad: params -> (loss (), grads like params) — typically `jax.jit(jax.value_and_grad(...))`,
    compiled once and shared with finite-difference checks; with `has_aux` ((loss, aux), grads) works too. step_sizes: a pytree like params (per-parameter
    step, in the parameter's units: Adam's direction is ~±1 per coordinate, so a step size is roughly how
    far that parameter moves per iteration). project: params -> params (e.g. `sims.impedance.project_stiffness`).
    Each step is one call of value_and_grad; the step itself is a jitted optax update.
    """
    check_int_at_least("steps", steps, 0, numpy=False)
    project = (lambda p: p) if project is None else project
    opt = optax.scale_by_adam(b1=b1, b2=b2)

    @jax.jit
    def update(params, grads, state):
        direction, state = opt.update(grads, state, params)
        new = jax.tree_util.tree_map(lambda p, d, s: p - s * d, params, direction, step_sizes)
        return project(new), state

    params = project(params0)
    state = opt.init(params)
    losses, trajectory = [], []
    for _ in range(steps + 1):
        value, grads = value_and_grad(params)
        loss = _scalar(value)
        if not math.isfinite(loss):
            raise FloatingPointError(f"loss became {loss} at iterate {len(losses)}")
        losses.append(loss)
        trajectory.append(jax.tree_util.tree_map(np.asarray, params))
        if len(losses) <= steps:
            params, state = update(params, grads, state)
    best = int(np.argmin(losses))
    return Descent(trajectory[best], losses[best], np.asarray(losses), trajectory)


