"""Algorithms: one file per family, each a config dataclass + networks + update rule."""
