"""Annealing schedules for epsilon, temperature, learning rates and entropy coefficients."""

from __future__ import annotations

import math

SCHEDULES = ("constant", "linear", "exponential", "cosine")


def anneal(kind: str, start: float, end: float, progress: float) -> float:
    """Value at `progress` in [0, 1] (clipped) going from `start` to `end`.

    exponential interpolates geometrically, start * (end / start) ** progress, which is the
    per-step form eps_t = eps_0 * d**t with d = (end / start) ** (1 / decay_steps).
    """
    p = min(max(progress, 0.0), 1.0)
    if kind == "constant":
        return start
    if kind == "linear":
        return start + (end - start) * p
    if kind == "exponential":
        if start <= 0 or end <= 0:
            raise ValueError(f"exponential schedule needs positive start and end, got {start}, {end}")
        return start * (end / start) ** p
    if kind == "cosine":
        return end + (start - end) * 0.5 * (1.0 + math.cos(math.pi * p))
    raise ValueError(f"unknown schedule {kind!r} (allowed: {', '.join(SCHEDULES)})")
