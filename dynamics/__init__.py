"""Forward models with predictive uncertainty: the `Prediction` contract, E-MDN, GP, IGMM + GMR.

This layer imports nothing else of fmplan; `sims`, `mppi` and `train` build on it.
"""

from dynamics.protocol import ForwardModel, Prediction, as_prediction

__all__ = ["ForwardModel", "Prediction", "as_prediction"]
