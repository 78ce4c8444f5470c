"""Anti-aliased numpy drawing for the pixel envs: discs and capsules (thick line segments).

A frame of `size` x `size` pixels spans the world square [-1, 1]^2, row 0 at the top (y = 1).
An intensity is 1 within `radius` of the shape, falls linearly to 0 over one pixel at the rim,
and is 0 beyond, so a sub-pixel move still changes the image: what a world model or a CNN
needs to read positions and speeds from frames. Functions of the size, not objects on the
env, so an env's exact-resume snapshot (envs/snapshot.py) holds only its state.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np


@lru_cache(maxsize=16)
def pixel_centres(size: int) -> tuple[np.ndarray, np.ndarray]:
    """The world x (columns) and y (rows) of every pixel centre, [size, size] each, read-only."""
    centres = (np.arange(size) + 0.5) * (2.0 / size) - 1.0
    cols, rows = np.meshgrid(centres, centres[::-1])
    cols.flags.writeable = rows.flags.writeable = False
    return cols, rows


def capsule(size: int, start: np.ndarray, end: np.ndarray, radius: float) -> np.ndarray:
    """Intensity of the segment start -> end thickened by `radius` (world units); start == end
    draws a disc."""
    cols, rows = pixel_centres(int(size))
    px_per_unit = size / 2.0
    delta = np.asarray(end, dtype=np.float64) - start
    length_sq = float(delta @ delta)
    if length_sq > 0.0:  # the closest point of the segment to each pixel centre
        t = np.clip(((cols - start[0]) * delta[0] + (rows - start[1]) * delta[1]) / length_sq, 0.0, 1.0)
        dist_px = np.hypot(cols - (start[0] + t * delta[0]), rows - (start[1] + t * delta[1])) * px_per_unit
    else:
        dist_px = np.hypot(cols - start[0], rows - start[1]) * px_per_unit
    return np.clip(radius * px_per_unit + 0.5 - dist_px, 0.0, 1.0)


def disc(size: int, centre: np.ndarray, radius: float) -> np.ndarray:
    return capsule(size, centre, centre, radius)
