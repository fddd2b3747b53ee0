from sims.ee import EEConfig
from sims.tasks.polishing import PolishingConfig, PolishingTask
from sims.tasks.porridge import PorridgeConfig, PorridgeTask
from sims.tasks.springs import SpringConfig, SpringTask

"""Impedance tasks (springs, board polishing, porridge stirring) as batched MJX scenes."""

TASK_NAMES = ("spring", "nonlinear-spring", "polishing", "porridge")
EE_KINDS = ("cartesian", "arm7")  # `sims.ee.EEConfig.kind`: the Cartesian end-effector or the 7-DoF arm


def make_task(name: str, ee: str = "cartesian", surface: int = 1, trajectory: str = "sine"):
    """Build the MJX scene of task `name` with end-effector `ee` (polishing: surface and trajectory)."""
    eec = EEConfig(kind=ee)
    if name in ("spring", "nonlinear-spring"):
        return SpringTask(SpringConfig(kind="linear" if name == "spring" else "nonlinear", ee=eec))
    if name == "polishing":
        return PolishingTask(PolishingConfig(surface=surface, trajectory=trajectory, ee=eec))
    if name == "porridge":
        return PorridgeTask(PorridgeConfig(ee=eec))
    raise ValueError(f"task must be one of {TASK_NAMES}, got {name!r}")
