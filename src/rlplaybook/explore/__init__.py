"""Exploration bonuses and intrinsic motivation, plugged into any algorithm by configuration
(`--set bonus=rnd`): `bonuses` (the r_int modules), `wrapper` (mixing, normalisation,
reward accounting), `extension` (the `bonus` config section), `heatmap` (state visits)."""
