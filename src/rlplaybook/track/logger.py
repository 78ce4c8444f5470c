"""The Logger facade: algorithms and the Trainer hand it flat dicts keyed by our fixed metric
names (`episode/return_mean`, `ppo/approx_kl`, ...; docs/architecture.md, "Logging");
backends decide where they go.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Callable, Mapping
from typing import IO, Any, Protocol

from rlplaybook.core.failpoints import failpoint

STEP_KEY = "time/steps"


class Backend(Protocol):
    def write(self, metrics: Mapping[str, Any], step: int) -> None: ...

    def close(self) -> None: ...


def _plain(value: Any) -> Any:
    """numpy/torch scalars -> python numbers so every backend sees the same values."""
    if hasattr(value, "item"):
        value = value.item()
    return value


def read_jsonl(path: str, warn: bool = True) -> list[dict[str, Any]]:
    """Every JSON object line of a file written by JsonlBackend-style appends; a line that is
    not one (cut short by a crash, edited by hand) is skipped and named on stderr."""
    rows = []
    bad = []
    with open(path, encoding="utf-8", errors="replace") as fh:
        for number, line in enumerate(fh, 1):
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                row = None
            if isinstance(row, dict):
                rows.append(row)
            elif line.strip():
                bad.append(number)
    if bad and warn:
        print(f"rlplaybook: {path}: skipped {len(bad)} line(s) that are not JSON objects: "
              f"line {', '.join(map(str, bad[:10]))}{' ...' if len(bad) > 10 else ''}",
              file=sys.stderr, flush=True)
    return rows


def strict_json(value: Any) -> Any:
    """`value` with NaN and +-inf as null, so json.dumps(allow_nan=False) always succeeds and
    the file is JSON any parser reads (summary.json)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    return value


def count_lines(path: str) -> int:
    with open(path, "rb") as fh:
        return sum(chunk.count(b"\n") for chunk in iter(lambda: fh.read(1 << 20), b""))


class JsonlBackend:
    """One JSON object per log event, always with `time/steps`; flushed line by line so a
    crash loses at most the line being written."""

    def __init__(self, path: str, mode: str = "a") -> None:
        self.path = path
        # lines in the file: a checkpoint records it, so resume cuts the file back exactly
        self.lines = count_lines(path) if mode == "a" and os.path.isfile(path) else 0
        self._fh: IO[str] = open(path, mode, encoding="utf-8")

    def write(self, metrics: Mapping[str, Any], step: int) -> None:
        row = {STEP_KEY: step, **metrics}
        line = json.dumps(row, allow_nan=True) + "\n"
        failpoint("metrics_line", self.path, lambda: (self._fh.write(line[: len(line) // 2]),
                                                       self._fh.flush()))
        self._fh.write(line)
        self._fh.flush()
        self.lines += 1

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()


class TensorBoardBackend:
    """Scalars to `tb/` event files (torch's SummaryWriter, imported only when used)."""

    def __init__(self, log_dir: str) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self._writer = SummaryWriter(log_dir=log_dir)

    def write(self, metrics: Mapping[str, Any], step: int) -> None:
        for key, value in metrics.items():
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                self._writer.add_scalar(key, value, step)

    def close(self) -> None:
        self._writer.flush()
        self._writer.close()


CONSOLE_KEYS = (
    "episode/return_mean",
    "eval/return_mean",
    "ppo/approx_kl",
    "ppo/entropy",
    "explained_variance",
    "time/fps",
)


class ConsoleBackend:
    """A compact line at most every `every_s` seconds (evaluations always), so the console
    stays readable while every value still reaches the files."""

    def __init__(
        self,
        every_s: float = 5.0,
        keys: tuple[str, ...] = CONSOLE_KEYS,
        print_fn: Callable[[str], None] | None = None,
    ) -> None:
        self.every_s = every_s
        self.keys = keys
        self._last = -math.inf
        self._print = print_fn or (lambda s: print(s, file=sys.stderr))

    def write(self, metrics: Mapping[str, Any], step: int) -> None:
        now = time.monotonic()
        if "eval/return_mean" not in metrics and now - self._last < self.every_s:
            return
        self._last = now
        parts = [f"steps={step}"]
        for key in self.keys:
            if key in metrics and isinstance(metrics[key], (int, float)):
                parts.append(f"{key}={metrics[key]:.4g}")
        if len(parts) > 1:
            self._print("  ".join(parts))

    def close(self) -> None:
        pass


class Logger:
    """Fan-out to backends. `log` is called once per update or evaluation, never per step."""

    def __init__(self, backends: list[Backend] | None = None) -> None:
        self.backends: list[Backend] = list(backends or [])

    def add_backend(self, backend: Backend) -> None:
        self.backends.append(backend)

    @property
    def jsonl_lines(self) -> int | None:
        """Lines in the run's metrics.jsonl so far (None: no such backend)."""
        for backend in self.backends:
            if isinstance(backend, JsonlBackend):
                return backend.lines
        return None

    def log(self, metrics: Mapping[str, Any], step: int) -> None:
        plain = {k: _plain(v) for k, v in metrics.items() if k != STEP_KEY}
        for backend in self.backends:
            backend.write(plain, int(step))

    def close(self) -> None:
        for backend in self.backends:
            backend.close()

    @classmethod
    def for_run(
        cls, run_dir: str, tensorboard: bool, console: bool = True, append: bool = False
    ) -> Logger:
        backends: list[Backend] = [
            JsonlBackend(os.path.join(run_dir, "metrics.jsonl"), "a" if append else "w")
        ]
        if tensorboard:
            backends.append(TensorBoardBackend(os.path.join(run_dir, "tb")))
        if console:
            backends.append(ConsoleBackend())
        return cls(backends)
