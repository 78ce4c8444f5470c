"""Numerical guards, graceful stop and name checks the Trainer and the run builder share.

Non-finite values are caught at the two places they enter a run:

- the env: every vector step the Trainer checks rewards and float observations with one
  vectorized `np.isfinite(x).all()` each; a bad step is not shown to the agent, its values
  are zeroed for acting, and it counts towards `optim/nan_count`;
- the update: the shared optimizer steps (`OnPolicyAgent.gradient_step`, the PPO fast path,
  `nets.flat.finite_step` behind `OffPolicyAgent.step_optimizer` and Dreamer) skip a step
  whose gradient norm is not finite and count it in the agent's `nan_count`; its
  `nan_streak` counts updates in a row that skipped (both members of `core.agent.Agent`).

After `nan_patience` bad env steps or bad updates in a row the Trainer rolls back to the
last step checkpoint with every learning rate times `nan_lr_factor`; when that happens more
than `nan_rollbacks` times the run stops with `NonFiniteError`.
"""

from __future__ import annotations

import hashlib
import os
import re
import signal
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from gymnasium import spaces

from rlplaybook.core.agent import innermost
from rlplaybook.core.errors import ConfigError, EnvError, RLPlaybookError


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


def scale_learning_rates(agent: Any, factor: float, optimizers: bool = True) -> list[str]:
    """Multiply every learning rate the agent uses by `factor`: its `learning_rate_fields()`
    (schedules read them every update) and its `optimizers()` (torch optimizers' param
    groups, FlatAdam's `lr`; not with `optimizers=False`, for a resume, where their state
    dicts already carry the lowered rates). Returns what changed."""
    from rlplaybook.nets.flat import FlatAdam

    inner = innermost(agent)
    changed = []
    for name in inner.learning_rate_fields():
        setattr(inner.config, name, getattr(inner.config, name) * factor)
        changed.append(f"config.{name}")
    for name, optimizer in inner.optimizers().items() if optimizers else ():
        if isinstance(optimizer, FlatAdam):
            optimizer.lr *= factor
        else:
            for group in optimizer.param_groups:
                group["lr"] = group["lr"] * factor
        changed.append(name)
    return changed


class StopSignals:
    """SIGINT/SIGTERM stop the Trainer between steps instead of killing the process.

    - The first signal sets `stop_reason` (through `on_signal`): the step and update in flight
      finish, a checkpoint is written, the run exits 0 with the resume command.
    - An env step that does not return (a hung env of a sync vector env runs in this very
      thread) is bounded: the first signal also arms SIGALRM. If the Trainer is still inside
      `envs.step` `step_timeout` seconds after the signal, the alarm's handler raises
      `EnvStepHung` out of the env's step; the run stops with one line naming the env and its
      step, writes no checkpoint (the env is mid-step) and says which one is intact and how to
      resume. A step still running 1 s after the signal prints one line saying that it waits.
    - A second signal exits at once: one line on stderr, child processes (async env workers)
      terminated, `os._exit(128 + signum)`.

    "Inside `envs.step`" costs the Trainer one attribute write per step: `step_at = steps`
    right before `envs.step`; `steps()` (the Trainer's count) moves on right after it returns.
    The handlers are Python's, so they run wherever the interpreter gets control: in
    `time.sleep`, blocking I/O, Python loops; not inside C code that never returns to it (such
    an env stops only by SIGKILL; `vectorization=async` bounds it with `step_timeout`).
    Installed only in the main thread (signal handlers cannot be set elsewhere); SIGALRM's
    previous handler is put back on exit."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)
    NOTICE_AFTER = 1.0  # seconds after the signal: say that a step is still running
    RETRY = 0.5  # seconds between alarms while no step is running, or after raising

    def __init__(self, on_signal: Callable[[str], None], step_timeout: float | None = None,
                 steps: Callable[[], int] | None = None, run_dir: str | None = None) -> None:
        self.on_signal = on_signal
        self.step_timeout = step_timeout
        self.steps = steps
        self.run_dir = run_dir
        self.step_at = -1  # the Trainer's step count when it last entered envs.step
        self.received: str | None = None
        self.hung: EnvError | None = None
        self._previous: dict[int, Any] = {}
        self._signal_at = 0.0
        self._noticed = False

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def _in_step(self) -> bool:
        return self.steps is not None and self.step_at == self.steps()

    def _handle(self, signum: int, frame: Any) -> None:
        name = signal.Signals(signum).name
        if self.received is not None:
            self._exit_now(signum, name)
        self.received = name
        self._signal_at = time.monotonic()
        if self.step_timeout is not None and self.steps is not None and hasattr(signal, "setitimer"):
            self._previous.setdefault(signal.SIGALRM, signal.signal(signal.SIGALRM, self._alarm))
            signal.setitimer(signal.ITIMER_REAL, min(self.NOTICE_AFTER, self.step_timeout))
        self.on_signal(name)

    def _alarm(self, signum: int, frame: Any) -> None:
        if not self._in_step():  # acting, updating, a callback: the loop stops by itself
            signal.setitimer(signal.ITIMER_REAL, self.RETRY)
            return
        waited = time.monotonic() - self._signal_at
        env, step = _env_step_in(frame) or ("the vector env", f"its step at trainer step {self.steps()}")
        if waited < self.step_timeout:
            if not self._noticed:
                self._noticed = True
                _say(f"rlplaybook: {self.received}: {env} is still in {step}; waiting up to "
                     f"step_timeout={self.step_timeout:g}s for it (send the signal again to exit "
                     f"at once)")
            signal.setitimer(signal.ITIMER_REAL, max(self.step_timeout - waited, 0.001))  # 0 disarms
            return
        signal.setitimer(signal.ITIMER_REAL, self.RETRY)  # again, should the env swallow it
        from rlplaybook.envs.make import EnvStepHung

        self.hung = EnvStepHung(f"{env} hung in {step}: no result {waited:.1f}s after {self.received} "
                                f"(step_timeout={self.step_timeout:g}s)")
        raise self.hung

    def _exit_now(self, signum: int, name: str) -> None:
        import multiprocessing

        for child in multiprocessing.active_children():  # async env workers
            child.terminate()
        where = f" at trainer step {self.steps()}" if self.steps is not None else ""
        _say(f"rlplaybook: second signal ({name}): exiting at once{where} without a checkpoint; "
             f"{resume_hint(self.run_dir)}")
        os._exit(128 + signum)

    def __exit__(self, exc_type: Any, exc: BaseException | None, tb: Any) -> None:
        if signal.SIGALRM in self._previous:
            signal.setitimer(signal.ITIMER_REAL, 0)
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        self._previous = {}
        if self.hung is not None and isinstance(exc, EnvError):
            raise EnvError(f"{exc}; the run stops without a new checkpoint (the env is mid-step): "
                           f"{resume_hint(self.run_dir)}") from None


def resume_hint(run_dir: str | None) -> str:
    """Which checkpoint a stopped run can continue from, and the command."""
    from rlplaybook.experiment.checkpoint import checkpoint_files

    if run_dir is None:
        return "no run directory, so nothing to resume"
    files = checkpoint_files(os.path.join(run_dir, "checkpoints"))
    if not files:
        return f"no checkpoint was written yet (checkpoint_every), so {run_dir} cannot be resumed"
    return f"the last checkpoint, {files[-1]}, is intact; resume with: rlplaybook train --resume {run_dir}"


def _env_step_in(frame: Any) -> tuple[str, str] | None:
    """('env 1 (ID)', 'step 31') when `frame` runs inside a sub-env's step (its EnvSlot)."""
    from rlplaybook.envs.make import EnvSlot

    while frame is not None:
        if frame.f_code is EnvSlot.step.__code__:
            slot = frame.f_locals.get("self")
            return f"env {slot.index} ({slot.env_id})", f"step {slot.env_steps}"
        frame = frame.f_back
    return None


def _say(line: str) -> None:
    """One line on stderr from a signal handler (os.write: print could re-enter a write that
    the signal interrupted)."""
    os.write(2, (line + "\n").encode("utf-8", "replace"))


# The one rule for names that become a path component (run directories, sweep trials,
# video files): `check_name` refuses a bad one, `safe_name` makes one from any text.
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.=-]*")
_NAME_UNSAFE = re.compile(r"[^A-Za-z0-9_.=-]+")
NAME_MAX = 128


def check_name(value: str, what: str = "run name") -> str:
    """A name that becomes one path component: no separators, no `..`, no leading dot or
    dash, printable ASCII letters, digits and `_ . = -` only, at most 128 characters."""
    if (not isinstance(value, str) or not _NAME.fullmatch(value) or ".." in value
            or len(value) > NAME_MAX):
        raise ConfigError(f"{what} {value!r} is not allowed: use letters, digits and _ . = - "
                          f"(no '/', '\\\\', '..', leading '.' or '-'), at most {NAME_MAX} characters")
    return value


def safe_name(text: str, fill: str = "_") -> str:
    """`text` as a name `check_name` accepts: each run of other characters becomes `fill`,
    `..` becomes `.`, what does not start with a letter or digit loses its head, and a name
    longer than 128 characters keeps its start plus 8 hex digits of a hash of the whole text
    (so two long names differing only at the end stay apart)."""
    name = re.sub(r"\.{2,}", ".", _NAME_UNSAFE.sub(fill, text))
    name = re.sub(r"^[^A-Za-z0-9]+", "", name) or "unnamed"
    if len(name) > NAME_MAX:
        digest = hashlib.sha1(text.encode("utf-8", "surrogatepass")).hexdigest()[:8]
        name = f"{name[:NAME_MAX - 9]}-{digest}"
    return check_name(name)
