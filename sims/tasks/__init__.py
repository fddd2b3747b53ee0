"""Impedance tasks (springs, board polishing, porridge stirring) as batched MJX scenes."""
