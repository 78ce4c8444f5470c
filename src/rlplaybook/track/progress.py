"""Live progress bar: steps, steps/s and the latest return (tqdm, on stderr)."""

from __future__ import annotations

import sys


class Progress:
    def __init__(self, total: int, mode: str = "auto", initial: int = 0) -> None:
        enabled = mode == "on" or (mode == "auto" and sys.stderr.isatty())
        self._bar = None
        if enabled:
            from tqdm import tqdm

            self._bar = tqdm(total=total, initial=initial, unit="step", dynamic_ncols=True,
                             smoothing=0.1, mininterval=0.5)
        self._shown = initial
        self._latest: float | None = None

    def update(self, steps: int, latest_return: float | None = None) -> None:
        if self._bar is None:
            return
        if latest_return is not None and latest_return != self._latest:
            self._latest = latest_return
            self._bar.set_postfix_str(f"return={latest_return:.4g}", refresh=False)
        self._bar.update(steps - self._shown)
        self._shown = steps

    def write(self, text: str) -> None:
        if self._bar is not None:
            self._bar.write(text, file=sys.stderr)
        else:
            print(text, file=sys.stderr)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
