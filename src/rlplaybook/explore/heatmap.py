"""State-visit heatmaps for grid-like envs: where exploration went (docs/exploration.md)."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from rlplaybook.core.errors import EnvError


def grid_shape_of(env: Any) -> tuple[int, int] | None:
    """(rows, cols) of a grid env: its `grid_shape`, or toy-text's `nrow` / `ncol`, or `shape`."""
    base = getattr(env, "unwrapped", env)
    for names in (("grid_shape",), ("nrow", "ncol"), ("shape",)):
        values = [getattr(base, n, None) for n in names]
        if all(v is not None for v in values):
            shape = tuple(values[0]) if len(names) == 1 else tuple(values)
            if len(shape) == 2:
                return int(shape[0]), int(shape[1])
    return None


def grid_cells(env_id: str, env_kwargs: dict, obs_space: spaces.Space):
    """(obs batch -> cell indices, grid shape) for a grid-like env, else EnvError."""
    from rlplaybook.envs.make import make_env

    env = make_env(env_id, env_kwargs)
    try:
        shape = grid_shape_of(env)
    finally:
        env.close()
    n = None if shape is None else shape[0] * shape[1]
    if isinstance(obs_space, spaces.Discrete) and int(obs_space.n) == n:
        return (lambda obs: np.asarray(obs, dtype=np.int64).reshape(-1) - int(obs_space.start)), shape
    if isinstance(obs_space, spaces.Box) and obs_space.shape == (n,):  # one-hot cells
        return (lambda obs: np.asarray(obs).argmax(axis=1)), shape
    raise EnvError(f"visit_heatmap needs a grid-like env (Discrete cells or one-hot Box with a grid "
                   f"shape); {env_id!r} has observations {obs_space}")


def save_heatmap(visits: np.ndarray, shape: tuple[int, int], path: str, title: str = "") -> str:
    """log(1 + visits) per cell as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid = np.asarray(visits, dtype=np.float64).reshape(shape)
    fig, ax = plt.subplots(figsize=(1 + 0.4 * shape[1], 1 + 0.4 * shape[0]))
    image = ax.imshow(np.log1p(grid), cmap="viridis")
    fig.colorbar(image, ax=ax, label="log(1 + visits)")
    ax.set_title(title, fontsize=8)
    ax.set_xlabel("column")
    ax.set_ylabel("row")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
