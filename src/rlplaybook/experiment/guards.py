"""Numerical guards, graceful stop and name checks the Trainer and the run builder share.

Non-finite values are caught at the two places they enter a run:

- the env: every vector step the Trainer checks rewards and float observations with one
  vectorized `np.isfinite(x).all()` each; a bad step is not shown to the agent, its values
  are zeroed for acting, and it counts towards `optim/nan_count`;
- the update: the shared optimizer steps (`OnPolicyAgent.gradient_step`, the PPO fast path,
  `OffPolicyAgent.step_optimizer`) skip a step whose gradient norm is not finite and count
  it in `agent.nan_count`; `agent.nan_streak` counts updates in a row that skipped.

After `nan_patience` bad env steps or bad updates in a row the Trainer rolls back to the
last step checkpoint with every learning rate times `nan_lr_factor`; when that happens more
than `nan_rollbacks` times the run stops with `NonFiniteError`.
"""

from __future__ import annotations

import re
import signal
import threading
from collections.abc import Callable
from dataclasses import fields, is_dataclass
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from rlplaybook.core.errors import ConfigError, RLPlaybookError


class NonFiniteError(RLPlaybookError):
    """Training kept producing NaN/inf after rolling back."""


def finite_checker(space: spaces.Space) -> Callable[[Any], bool] | None:
    """A cheap `check(obs) -> bool` for the float parts of a vector env's observations
    (None when no part can be non-finite: integer and boolean spaces)."""
    if isinstance(space, spaces.Box) and np.issubdtype(space.dtype, np.floating):
        return lambda obs: bool(np.isfinite(obs).all())
    if isinstance(space, spaces.Dict):
        keys = [k for k, sub in space.spaces.items()
                if isinstance(sub, spaces.Box) and np.issubdtype(sub.dtype, np.floating)]
        if keys:
            return lambda obs: all(np.isfinite(obs[k]).all() for k in keys)
    return None


def zero_non_finite(obs: Any) -> Any:
    """A copy with NaN/inf replaced by 0, so the agent can act on the next observation."""
    if isinstance(obs, dict):
        return {k: zero_non_finite(v) for k, v in obs.items()}
    if isinstance(obs, np.ndarray) and np.issubdtype(obs.dtype, np.floating):
        return np.where(np.isfinite(obs), obs, 0).astype(obs.dtype)
    return obs


def innermost(agent: Any) -> Any:
    """The algorithm inside any AgentWrapper chain (where counters must be written)."""
    while hasattr(agent, "agent") and not hasattr(type(agent), "Config"):
        agent = agent.agent
    return agent


def scale_learning_rates(agent: Any, factor: float) -> list[str]:
    """Multiply every learning rate the agent uses by `factor`: its config fields named
    `lr` / `*_lr` (on-policy schedules read them every update) and the optimizers it holds
    (torch optimizers' param groups, FlatAdam's `lr`). Returns what was changed."""
    from rlplaybook.nets.flat import FlatAdam

    changed = []
    inner = innermost(agent)
    config = getattr(inner, "config", None)
    if is_dataclass(config):
        for f in fields(config):
            if f.name == "lr" or f.name.endswith("_lr"):
                value = getattr(config, f.name)
                if isinstance(value, float):
                    setattr(config, f.name, value * factor)
                    changed.append(f"config.{f.name}")
    for name, value in vars(inner).items():
        if isinstance(value, FlatAdam):
            value.lr *= factor
            changed.append(name)
        elif isinstance(value, torch.optim.Optimizer):
            for group in value.param_groups:
                group["lr"] = group["lr"] * factor
            changed.append(name)
    return changed


class StopSignals:
    """SIGINT/SIGTERM set `stop_reason` on the trainer instead of killing the process, so
    the current update finishes and a checkpoint is written; a second signal kills as usual.
    Installed only in the main thread (signal handlers cannot be set elsewhere)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, on_signal: Callable[[str], None]) -> None:
        self.on_signal = on_signal
        self.received: str | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        self.received = signal.Signals(signum).name
        for sig, previous in self._previous.items():  # a second signal acts as usual
            signal.signal(sig, previous)
        self.on_signal(self.received)

    def __exit__(self, *exc: Any) -> None:
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        self._previous = {}


_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.=-]*")


def check_name(value: str, what: str = "run name") -> str:
    """A name that becomes one path component: no separators, no `..`, no leading dot or
    dash, printable ASCII letters, digits and `_ . = -` only, at most 128 characters."""
    if (not isinstance(value, str) or not _NAME.fullmatch(value) or ".." in value
            or len(value) > 128):
        raise ConfigError(f"{what} {value!r} is not allowed: use letters, digits and _ . = - "
                          f"(no '/', '\\\\', '..', leading '.' or '-'), at most 128 characters")
    return value
