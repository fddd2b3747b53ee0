"""Planners over any forward model: the sampling family (MPPI's Algorithm 1, KMPPI, CEM, iCEM, predictive
sampling, SMPPI), the path optimiser (Algorithm 2), tasks, closed-loop episodes, autotuning.

A `Task` says what the problem is (dimensions, bounds, costs over traced parameters, success and
failure); a planner (`MPPI(model, task, config)`, `KMPPI`, `CEM`, `ICEM`, `PredictiveSampling`, `SMPPI`) plans on
it through the shared core (`mppi.core`); `run_episodes` joins a world, any planner and its task;
`mppi.tune` chooses a planner's traced parameters. Imports `dynamics`' protocol and helpers only: a world
reaches a planner as a forward-model function.
"""

from dynamics._version import __version__
from mppi.cem import CEM, CEMConfig, CEMParams
from mppi.core import Planner, rollout_costs
from mppi.costs import pose_error, quadratic, uncertainty
from mppi.icem import ICEM, ICEMConfig, ICEMParams
from mppi.kmppi import KMPPI, KMPPIConfig
from mppi.mppi import MPPI, MPPIConfig, MPPIInfo, MPPIParams, MPPIState, adapt_temperature, sample_weights
from mppi.path import PathConfig, PathInfo, gridded, optimize_path
from mppi.planner import PlannerBase, PlannerInfo, PlannerState, SamplingConfig, SearchConfig
from mppi.predictive_sampling import PredictiveSampling, PSParams
from mppi.refine import Refined, projected_descent, refine_plan
from mppi.runner import EpisodeBatch, EpisodeResult, make_episode, make_episode_batch, run_episodes, summarize
from mppi.smppi import SMPPI, SMPPIConfig, SMPPIParams
from mppi.task import CallableTask, CostParams, GoalParams, QuadraticTask, ReachParams, ReachTask, Task

__all__ = [
    "__version__",
    "MPPI", "MPPIConfig", "MPPIInfo", "MPPIParams", "MPPIState", "adapt_temperature", "sample_weights",
    "CEM", "CEMConfig", "CEMParams", "ICEM", "ICEMConfig", "ICEMParams", "KMPPI", "KMPPIConfig",
    "PredictiveSampling", "PSParams",
    "SMPPI", "SMPPIConfig", "SMPPIParams", "SearchConfig", "SamplingConfig", "PlannerBase", "PlannerState",
    "PlannerInfo", "Planner",
    "rollout_costs",
    "Task", "QuadraticTask", "CallableTask", "CostParams", "GoalParams", "ReachTask", "ReachParams",
    "PathConfig", "PathInfo", "gridded", "optimize_path", "Refined", "projected_descent", "refine_plan",
    "EpisodeBatch", "EpisodeResult", "make_episode", "make_episode_batch", "run_episodes", "summarize",
    "pose_error", "quadratic", "uncertainty",
]
