"""Constrained (safe) RL with a Lagrange multiplier (seed §"Safe Exploration with
Constraints"): `lagrange` (the multiplier), `costs` (reading info["cost"]), `wrapper` (the
penalised reward and the cost accounting), `extension` (the `constraint` config section)."""
