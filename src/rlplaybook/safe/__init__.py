"""Constrained (safe) RL with a Lagrange multiplier (docs/safe_rl.md):
`lagrange` (the multiplier), `costs` (reading info["cost"]), `wrapper` (the
penalised reward and the cost accounting), `extension` (the `constraint` config section)."""
