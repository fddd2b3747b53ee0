"""Planners over any forward model: MPPI (Algorithm 1), path optimiser (Algorithm 2), costs, closed-loop episodes.

Imports `dynamics.protocol` only: a world reaches a planner as a forward-model function.
"""
