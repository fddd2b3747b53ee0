"""Experiments of the thesis: push planning (H1-H3) and variable impedance (four stages)."""
