"""What a planning problem is: the `Task` that every planner and the episode runner read.

A task owns the problem (after hydrax's `Task`, with fmplan's traced parameters): state and action
dimensions, action bounds and the neutral action, which action and state entries are periodic, how σ is
reduced from a `Prediction`, the running and terminal costs over a traced cost-parameter pytree, when
the goal is reached and when an episode has failed (a hazard). A planner owns only how to search
(`mppi.MPPIConfig`), and a world only what happens (`step(x, u) -> x'`).

Cost parameters are a pytree with a `goal` field (e.g. `CostParams`): the planner keeps them in its
state, the runner moves their goal along Algorithm 2's waypoints, and sweeps vmap over them and
gradients reach them like any other traced argument (γ, Q, R, goal).

Write a task in one of three ways:
- `QuadraticTask(...)`: the thesis's cost γ·σ + eᵀQe + uᵀRu with a goal tolerance and a hazard; the push
  task (`train.experiments.tasks.push_task`) is one;
- `Task.from_costs(running_cost, terminal_cost, state_dim=, action_dim=, ...)`: plain callables
  `running_cost(x, u, sigma) -> ()` and `terminal_cost(x) -> ()`, as pytorch_mppi users write them;
- a subclass that overrides `running_cost`, `terminal_cost`, `reached`, `failed`, `default_params` (and
  `without_uncertainty` for Algorithm 2), as `ReachTask` (an end-effector point to a target, `train.experiments.tasks.two_link_task`'s
  task for the two-link arm) does.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, ClassVar, NamedTuple

import jax.numpy as jnp
from jax import Array

from dynamics.checks import check_choice, check_positive_int, check_real_tuple
from dynamics.protocol import Prediction
from mppi.costs import UNCERTAINTY_KINDS, pose_error, quadratic, uncertainty


class GoalParams(NamedTuple):
    """The cost parameters of a task whose costs read only the goal. goal: (dx,)."""

    goal: Array


class CostParams(NamedTuple):
    """Traced parameters of `QuadraticTask` (sweep or differentiate any of them).

    goal: (dx,) target state; gamma: () uncertainty weight γ (cost per unit σ); q: (dx,) diagonal state
    weights; r: (du,) diagonal action weights.
    """

    goal: Array
    gamma: Array
    q: Array
    r: Array


def _dims(name: str, dims, size: int) -> tuple[int, ...]:
    out = tuple(int(d) for d in dims)
    if len(set(out)) != len(out) or not all(0 <= d < size for d in out):
        raise ValueError(f"{name} must be distinct indices in 0..{size - 1}, got {dims}")
    return out


@dataclasses.dataclass(frozen=True, eq=False)
class Task:
    """A planning problem over states x (dx,) and actions u (du,); subclass it or use `from_costs`.

    Args:
      state_dim, action_dim: dx, du.
      u_min, u_max: (du,) action bounds (None: unbounded); with `periodic_actions` one period [u_min, u_max).
      u_init: (du,) the neutral action that fills a shifted plan (default: the middle of the bounds, or 0).
      periodic_actions: the actions are points of a circle (the push world's u walks the box's perimeter):
        samples and updates wrap round instead of being clipped.
      angle_dims: state entries that are angles (rad): errors to the goal are wrapped to (−π, π].
      uncertainty, uncertainty_dims: σ = sqrt(Σ_dims var) of the "epistemic" or "total" variance of a
        `Prediction` (`mppi.costs.uncertainty`).
      position_dims: the two state entries that are a position on a plane (m), for Algorithm 2's path and
        its waypoints; None if the task has none.
      position_bounds: ((lo_x, lo_y), (hi_x, hi_y)) m, where positions may lie (the table); starts and goals
        are checked against it, and Algorithm 2's path stays inside it.
    """

    state_dim: int
    action_dim: int
    u_min: tuple[float, ...] | None = None
    u_max: tuple[float, ...] | None = None
    u_init: tuple[float, ...] | None = None
    periodic_actions: bool = False
    angle_dims: tuple[int, ...] = ()
    uncertainty: str = "epistemic"
    uncertainty_dims: tuple[int, ...] | None = None
    position_dims: tuple[int, int] | None = None
    position_bounds: tuple[tuple[float, float], tuple[float, float]] | None = None
    # cost-parameter field -> (low, high, low_open, high_open, what): the values a sweep or search may give it
    # (`mppi.search.limits`; a field not named here: >= 0)
    COST_LIMITS: ClassVar[dict[str, tuple]] = {}

    def __post_init__(self):
        setf = lambda name, v: object.__setattr__(self, name, v)  # noqa: E731
        for name in ("state_dim", "action_dim"):
            check_positive_int(name, getattr(self, name), numpy=False)
        dx, du = self.state_dim, self.action_dim
        for name in ("u_min", "u_max"):
            if getattr(self, name) is not None:
                setf(name, check_real_tuple(name, getattr(self, name), du))
        lo = self.u_min if self.u_min is not None else (-math.inf,) * du
        hi = self.u_max if self.u_max is not None else (math.inf,) * du
        if not all(a < b for a, b in zip(lo, hi)):
            raise ValueError(f"u_min must be < u_max, got u_min={self.u_min}, u_max={self.u_max}")
        if self.u_init is None:
            mid = tuple(0.5 * (a + b) if math.isfinite(a) and math.isfinite(b) else
                        (a if math.isfinite(a) else (b if math.isfinite(b) else 0.0)) for a, b in zip(lo, hi))
            setf("u_init", tuple(min(max(m, a), b) for m, a, b in zip(mid, lo, hi)))
        else:
            setf("u_init", check_real_tuple("u_init", self.u_init, du))
        if self.periodic_actions and (self.u_min is None or self.u_max is None):
            raise ValueError("periodic_actions needs finite u_min and u_max (one period)")
        if not all(a <= v <= b for a, v, b in zip(lo, self.u_init, hi)) or (
                self.periodic_actions and not all(v < b for v, b in zip(self.u_init, hi))):
            raise ValueError(f"u_init must lie within [u_min, u_max], got {self.u_init}")
        setf("angle_dims", _dims("angle_dims", self.angle_dims, dx))
        check_choice("uncertainty", self.uncertainty, UNCERTAINTY_KINDS)
        if self.uncertainty_dims is not None:
            dims = _dims("uncertainty_dims", self.uncertainty_dims, dx)
            if not dims:
                raise ValueError("uncertainty_dims must not be empty (None: all)")
            setf("uncertainty_dims", dims)
        if self.position_dims is not None:
            dims = _dims("position_dims", self.position_dims, dx)
            if len(dims) != 2:
                raise ValueError(f"position_dims must name 2 state entries, got {self.position_dims}")
            setf("position_dims", dims)
        if self.position_bounds is not None:
            try:
                (x0, y0), (x1, y1) = self.position_bounds
                b = ((float(x0), float(y0)), (float(x1), float(y1)))
            except (TypeError, ValueError) as err:
                raise ValueError(f"position_bounds must be ((x0, y0), (x1, y1)), got {self.position_bounds!r}") from err
            if not all(math.isfinite(v) for v in b[0] + b[1]) or not (b[0][0] < b[1][0] and b[0][1] < b[1][1]):
                raise ValueError(f"position_bounds must be finite with lo < hi, got {b}")
            if self.position_dims is None:
                raise ValueError("position_bounds needs position_dims")
            setf("position_bounds", b)

    # ------------------------------------------------------------------ what subclasses override
    def default_params(self) -> Any:
        """The cost-parameter pytree with its defaults; it must have a `goal` (dx,) field."""
        return GoalParams(goal=jnp.zeros((self.state_dim,), jnp.float32))

    def running_cost(self, x: Array, u: Array, sigma: Array, params: Any) -> Array:
        """Cost of reaching x (dx,) by action u (du,) where the model's σ is sigma (): -> ()."""
        return jnp.zeros((), jnp.float32)

    def terminal_cost(self, x: Array, params: Any) -> Array:
        """Cost of ending a plan at x (dx,): -> ()."""
        return jnp.zeros((), jnp.float32)

    def reached(self, x: Array, goal: Array) -> Array:
        """Whether x (dx,) has reached goal (dx,): () bool. The default never does (episodes time out)."""
        return jnp.asarray(False)

    def failed(self, x: Array) -> Array:
        """Whether x (dx,) is a failure that ends an episode (a hazard): () bool. Default: never."""
        return jnp.asarray(False)

    def without_uncertainty(self, params: Any) -> Any:
        """The same costs with the uncertainty term off (Algorithm 2's follower, eq. 3.15)."""
        raise NotImplementedError(f"{type(self).__name__} does not say how to turn its uncertainty cost off "
                                  "(needed by Algorithm 2's waypoint follower): override without_uncertainty")

    # ------------------------------------------------------------------ shared helpers
    def sigma(self, pred: Prediction) -> Array:
        """σ of a prediction (..., dx) -> (...), by this task's `uncertainty` and `uncertainty_dims`."""
        return uncertainty(pred, self.uncertainty, self.uncertainty_dims)

    def error(self, x: Array, goal: Array) -> Array:
        """x − goal with the angle entries wrapped to (−π, π]. (..., dx) -> (..., dx)."""
        return pose_error(x, goal, self.angle_dims)

    def with_goal(self, params: Any, goal: Array) -> Any:
        """params with its goal replaced by goal (dx,)."""
        return params._replace(goal=goal)

    def position(self, x: Array) -> Array:
        """The planar position of x: (..., dx) -> (..., 2) (needs `position_dims`)."""
        if self.position_dims is None:
            raise ValueError(f"{type(self).__name__} has no position_dims")
        return x[..., jnp.asarray(self.position_dims)]

    @staticmethod
    def from_costs(running_cost: Callable, terminal_cost: Callable | None = None, **fields) -> "Task":
        """A task from plain callables: running_cost(x (dx,), u (du,), sigma ()) -> (), terminal_cost(x) -> ()
        (or None). fields: the `Task` fields (state_dim and action_dim are required)."""
        if not callable(running_cost):
            raise ValueError(f"running_cost must be callable, got {type(running_cost).__name__}")
        if terminal_cost is not None and not callable(terminal_cost):
            raise ValueError(f"terminal_cost must be callable or None, got {type(terminal_cost).__name__}")
        missing = [k for k in ("state_dim", "action_dim") if k not in fields]
        if missing:
            raise ValueError(f"a task from plain costs needs {' and '.join(missing)}: "
                             f"MPPI(model, running_cost, terminal_cost, config, state_dim=..., action_dim=...)")
        return CallableTask(running=running_cost, terminal=terminal_cost, **fields)


@dataclasses.dataclass(frozen=True, eq=False)
class CallableTask(Task):
    """A `Task` whose costs are plain callables (see `Task.from_costs`); they see no traced parameters."""

    running: Callable | None = None
    terminal: Callable | None = None
    done: Callable | None = None

    def running_cost(self, x, u, sigma, params):
        return self.running(x, u, sigma)

    def terminal_cost(self, x, params):
        return jnp.zeros((), x.dtype) if self.terminal is None else self.terminal(x)

    def reached(self, x, goal):
        return jnp.asarray(False) if self.done is None else jnp.asarray(self.done(x, goal), bool)

    def without_uncertainty(self, params):
        raise NotImplementedError("a task from plain costs cannot turn its uncertainty cost off; write a Task")


@dataclasses.dataclass(frozen=True, eq=False)
class QuadraticTask(Task):
    """The thesis's cost (eq. 3.11, 3.12) with a goal tolerance and an optional hazard.

    running(x, u, σ) = γ·σ + eᵀQe + uᵀRu,   terminal(x) = eᵀQe,   e = x − goal (angles wrapped),
    with γ, Q = diag(q), R = diag(r) and the goal from the traced `CostParams`.

    Args (beyond `Task`'s):
      q: (dx,) default state weights; r: (du,) default action weights; gamma: default γ ≥ 0.
      reach_dims: state entries tested for success (default: `position_dims`, else all); reach_tol > 0:
        success when ‖e[reach_dims]‖ ≤ reach_tol (units of those entries).
      hazard: x (dx,) -> () bool, a failure that ends an episode (e.g. the box in a hole), or None.
    """

    q: tuple[float, ...] | None = None
    r: tuple[float, ...] | None = None
    gamma: float = 0.0
    reach_dims: tuple[int, ...] | None = None
    reach_tol: float = 0.25
    hazard: Callable | None = None
    COST_LIMITS: ClassVar[dict[str, tuple]] = {
        "gamma": (0.0, math.inf, False, True, "the uncertainty weight γ"),
        "q": (0.0, math.inf, False, True, "the state cost Q"),
        "r": (0.0, math.inf, False, True, "the action cost R"),
    }

    def __post_init__(self):
        super().__post_init__()
        setf = lambda name, v: object.__setattr__(self, name, v)  # noqa: E731
        dx, du = self.state_dim, self.action_dim
        setf("q", check_real_tuple("q", 1.0 if self.q is None else self.q, dx))
        setf("r", check_real_tuple("r", 0.0 if self.r is None else self.r, du))
        if any(v < 0 for v in self.q + self.r):
            raise ValueError(f"q and r must be >= 0, got q={self.q}, r={self.r}")
        if not (math.isfinite(float(self.gamma)) and float(self.gamma) >= 0):
            raise ValueError(f"gamma must be >= 0 and finite, got {self.gamma}")
        setf("gamma", float(self.gamma))
        dims = self.reach_dims if self.reach_dims is not None else (self.position_dims or tuple(range(dx)))
        setf("reach_dims", _dims("reach_dims", dims, dx))
        if not (math.isfinite(float(self.reach_tol)) and float(self.reach_tol) > 0):
            raise ValueError(f"reach_tol must be > 0 and finite, got {self.reach_tol}")
        setf("reach_tol", float(self.reach_tol))
        if self.hazard is not None and not callable(self.hazard):
            raise ValueError(f"hazard must be callable or None, got {type(self.hazard).__name__}")

    def default_params(self) -> CostParams:
        f = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
        return CostParams(goal=jnp.zeros((self.state_dim,), jnp.float32), gamma=f(self.gamma), q=f(self.q), r=f(self.r))

    def running_cost(self, x, u, sigma, params: CostParams):
        e = self.error(x, params.goal.astype(x.dtype))
        return params.gamma * sigma + quadratic(e, params.q) + quadratic(u, params.r)

    def terminal_cost(self, x, params: CostParams):
        return quadratic(self.error(x, params.goal.astype(x.dtype)), params.q)

    def reached(self, x, goal):
        e = self.error(x, goal)[..., jnp.asarray(self.reach_dims)]
        return jnp.linalg.norm(e, axis=-1) <= self.reach_tol

    def failed(self, x):
        return jnp.asarray(False) if self.hazard is None else jnp.asarray(self.hazard(x), bool)

    def without_uncertainty(self, params: CostParams) -> CostParams:
        return params._replace(gamma=jnp.zeros_like(params.gamma))


@dataclasses.dataclass(frozen=True, eq=False)
class ExploreTask(Task):
    """A task's costs with an exploration bonus where it is safe: running(x, u, σ) = base.running(x, u, σ) −
    factor·γ·σ·safe(x), γ the base's traced uncertainty weight (`params.gamma`). Where `safe(x)` holds (outside
    a hazard's margin) the σ weight is (1 − factor)·γ, so a factor above 1 makes the planner seek the model's σ,
    the states its data do not cover; near the hazard the base's +γσ keeps it averse. The explore half of an
    explore/exploit schedule (`train.experiments.learn`); success, failure and the terminal cost are the base's, and γ stays
    a traced parameter. Build it with `ExploreTask.of(base, factor, safe)`.

    Args (beyond `Task`'s, which are the base's): base: the task explored (its params have a `gamma`); factor:
    ≥ 0; safe: x (dx,) -> () bool.
    """

    base: Task | None = None
    factor: float = 0.0
    safe: Callable | None = None

    @classmethod
    def of(cls, base: Task, factor: float, safe: Callable) -> "ExploreTask":
        common = {f.name: getattr(base, f.name) for f in dataclasses.fields(Task)}
        return cls(**common, base=base, factor=factor, safe=safe)

    def __post_init__(self):
        super().__post_init__()
        if not isinstance(self.base, Task):
            raise ValueError(f"base must be a Task, got {type(self.base).__name__}")
        if "gamma" not in getattr(self.base.default_params(), "_fields", ()):
            raise ValueError(f"the base task's params have no gamma to scale ({type(self.base).__name__})")
        if not (math.isfinite(float(self.factor)) and float(self.factor) >= 0):
            raise ValueError(f"factor must be >= 0 and finite, got {self.factor}")
        if not callable(self.safe):
            raise ValueError(f"safe must be callable x -> bool, got {type(self.safe).__name__}")
        object.__setattr__(self, "factor", float(self.factor))

    def default_params(self):
        return self.base.default_params()

    def running_cost(self, x, u, sigma, params):
        bonus = self.factor * params.gamma * sigma * jnp.asarray(self.safe(x), sigma.dtype)
        return self.base.running_cost(x, u, sigma, params) - bonus

    def terminal_cost(self, x, params):
        return self.base.terminal_cost(x, params)

    def reached(self, x, goal):
        return self.base.reached(x, goal)

    def failed(self, x):
        return self.base.failed(x)

    def without_uncertainty(self, params):
        return self.base.without_uncertainty(params)

    def with_goal(self, params, goal):
        return self.base.with_goal(params, goal)


class ReachParams(NamedTuple):
    """Traced parameters of `ReachTask`. goal: (dx,) goal state (its end-effector point is the target);
    gamma: () uncertainty weight; w_tip: () weight on the squared end-effector distance (1/m²);
    w_vel: () weight on the squared velocities; r: (du,) diagonal action weights."""

    goal: Array
    gamma: Array
    w_tip: Array
    w_vel: Array
    r: Array


@dataclasses.dataclass(frozen=True, eq=False)
class ReachTask(Task):
    """Bring an end-effector point to a target without entering a hazard.

    running(x, u, σ) = γ·σ + w_tip·‖tip(x) − tip(goal)‖² + w_vel·‖x[velocity_dims]‖² + uᵀRu,
    terminal(x)      = w_terminal · (w_tip·‖tip(x) − tip(goal)‖² + w_vel·‖x[velocity_dims]‖²),
    success when ‖tip(x) − tip(goal)‖ ≤ reach_tol (m), failure when hazard(x).

    Args (beyond `Task`'s): tip: x (..., dx) -> (..., 2) the end-effector point (m); velocity_dims: state
    entries that are velocities; gamma, w_tip, w_vel, r: defaults of `ReachParams`; w_terminal: static
    multiplier of the terminal cost; reach_tol: m; hazard: x (dx,) -> () bool or None.
    """

    tip: Callable | None = None
    velocity_dims: tuple[int, ...] = ()
    gamma: float = 0.0
    w_tip: float = 1.0
    w_vel: float = 0.0
    r: tuple[float, ...] | None = None
    w_terminal: float = 1.0
    reach_tol: float = 0.05
    hazard: Callable | None = None

    def __post_init__(self):
        super().__post_init__()
        if not callable(self.tip):
            raise ValueError(f"tip must be a callable x -> (..., 2), got {self.tip!r}")
        r = (0.0,) * self.action_dim if self.r is None else tuple(float(v) for v in self.r)
        if len(r) != self.action_dim or any(v < 0 for v in r):
            raise ValueError(f"r must be {self.action_dim} numbers >= 0, got {self.r}")
        object.__setattr__(self, "r", r)
        for name in ("gamma", "w_tip", "w_vel", "w_terminal"):
            if not float(getattr(self, name)) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not float(self.reach_tol) > 0:
            raise ValueError(f"reach_tol must be > 0, got {self.reach_tol}")

    def default_params(self) -> ReachParams:
        f = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
        return ReachParams(goal=jnp.zeros((self.state_dim,), jnp.float32), gamma=f(self.gamma),
                           w_tip=f(self.w_tip), w_vel=f(self.w_vel), r=f(self.r))

    def _state_cost(self, x, p: ReachParams):
        d = self.tip(x) - self.tip(p.goal.astype(x.dtype))
        v = x[..., jnp.asarray(self.velocity_dims)] if self.velocity_dims else jnp.zeros((1,), x.dtype)
        return p.w_tip * jnp.sum(d * d, -1) + p.w_vel * jnp.sum(v * v, -1)

    def running_cost(self, x, u, sigma, p: ReachParams):
        return p.gamma * sigma + self._state_cost(x, p) + jnp.sum(p.r * u * u, -1)

    def terminal_cost(self, x, p: ReachParams):
        return self.w_terminal * self._state_cost(x, p)

    def reached(self, x, goal):
        return jnp.linalg.norm(self.tip(x) - self.tip(goal), axis=-1) <= self.reach_tol

    def failed(self, x):
        return jnp.asarray(False) if self.hazard is None else jnp.asarray(self.hazard(x), bool)

    def without_uncertainty(self, p: ReachParams) -> ReachParams:
        return p._replace(gamma=jnp.zeros_like(p.gamma))
