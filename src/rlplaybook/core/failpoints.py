"""Crash injection for the kill-point tests: `RLPLAYBOOK_FAILPOINT=POINT[@GLOB][#N]` makes the
process SIGKILL itself the N-th time (default 1st) it reaches POINT for a file matching GLOB.

Points: `before_rename` (an atomic write's temp file is complete, not yet renamed),
`after_rename` (renamed, nothing after it done), `metrics_line` (half a metrics line written).
Unset, each call costs one dict lookup: the writes it guards happen per log event, not per step.
"""

from __future__ import annotations

import fnmatch
import os
import signal
from collections.abc import Callable

_SPEC = os.environ.get("RLPLAYBOOK_FAILPOINT", "")
_hits: dict[str, int] = {}


def _parse(spec: str) -> tuple[str, str, int]:
    spec, _, count = spec.partition("#")
    point, _, glob = spec.partition("@")
    return point, glob or "*", int(count or 1)


def failpoint(point: str, path: str = "", before_kill: Callable[[], None] | None = None) -> None:
    if not _SPEC:
        return
    want, glob, count = _parse(_SPEC)
    if point != want or not fnmatch.fnmatchcase(os.path.basename(path), glob):
        return
    _hits[point] = _hits.get(point, 0) + 1
    if _hits[point] == count:
        if before_kill is not None:
            before_kill()
        os.kill(os.getpid(), signal.SIGKILL)
