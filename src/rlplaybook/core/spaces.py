"""Spaces helpers shared by the algorithms (numpy only)."""

from __future__ import annotations

from typing import Any

import numpy as np


class UnitBox:
    """Maps actions between the env's Box and the unit box [-1, 1]^d that actors, critics and
    the replay work in (so critic inputs and target noise are scale-free)."""

    def __init__(self, space: Any) -> None:
        low, high = space.low.astype(np.float64), space.high.astype(np.float64)
        self.center = ((high + low) / 2).astype(np.float32)
        self.scale = ((high - low) / 2).astype(np.float32)
        self.low, self.high = space.low, space.high

    def to_env(self, unit: np.ndarray) -> np.ndarray:
        return np.clip(self.center + self.scale * unit, self.low, self.high).astype(np.float32)

    def to_unit(self, action: np.ndarray) -> np.ndarray:
        return np.clip((np.asarray(action, dtype=np.float32) - self.center) / self.scale, -1.0, 1.0)
