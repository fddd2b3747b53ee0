"""Planners over any forward model: MPPI (Algorithm 1), the path optimiser (Algorithm 2), tasks, closed-loop episodes.

A `Task` says what the problem is (dimensions, bounds, costs over traced parameters, success and
failure); `MPPI(model, task, config)` plans on it; `run_episodes` joins a world, a planner and its task.
Imports `dynamics`' protocol and helpers only: a world reaches a planner as a forward-model function.
"""

from dynamics._version import __version__
from mppi.costs import pose_error, quadratic, uncertainty
from mppi.mppi import MPPI, MPPIConfig, MPPIInfo, MPPIParams, MPPIState, adapt_temperature, sample_weights
from mppi.path import PathConfig, PathInfo, gridded, optimize_path
from mppi.runner import EpisodeBatch, EpisodeResult, make_episode, make_episode_batch, run_episodes, summarize
from mppi.task import CallableTask, CostParams, GoalParams, QuadraticTask, Task

__all__ = [
    "__version__",
    "MPPI", "MPPIConfig", "MPPIInfo", "MPPIParams", "MPPIState", "adapt_temperature", "sample_weights",
    "Task", "QuadraticTask", "CallableTask", "CostParams", "GoalParams",
    "PathConfig", "PathInfo", "gridded", "optimize_path",
    "EpisodeBatch", "EpisodeResult", "make_episode", "make_episode_batch", "run_episodes", "summarize",
    "pose_error", "quadratic", "uncertainty",
]
