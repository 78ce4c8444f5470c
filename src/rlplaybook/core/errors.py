"""One error type per kind of mistake; every message names the bad value and what is allowed."""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class RLPlaybookError(Exception):
    """Base class: the CLI prints these as one line and exits with status 2."""


class ConfigError(RLPlaybookError, ValueError):
    """A config key, value, type or range is wrong."""


class EnvError(RLPlaybookError, ValueError):
    """An environment id is unknown or its spaces do not suit the algorithm."""


class CheckpointError(RLPlaybookError, ValueError):
    """A checkpoint is missing, truncated, unsafe, or from another algorithm or env."""


class StorageError(RLPlaybookError, OSError):
    """A run's file could not be written (disk full, no permission); what was there is intact."""


def close_matches(value: str, allowed: Iterable[str], n: int = 3) -> list[str]:
    allowed = list(allowed)
    by_lower = {a.lower(): a for a in allowed}
    hits = difflib.get_close_matches(str(value).lower(), list(by_lower), n=n, cutoff=0.5)
    return [by_lower[h] for h in hits]


def unknown(kind: str, value: object, allowed: Iterable[str], limit: int = 30) -> str:
    """Message for an unknown name: "unknown algorithm 'ppp'; did you mean 'ppo'? allowed: ..."."""
    allowed = sorted(set(allowed))
    msg = f"unknown {kind} {value!r}"
    hint = close_matches(str(value), allowed)
    if hint:
        msg += "; did you mean " + " or ".join(repr(h) for h in hint) + "?"
    shown = ", ".join(allowed[:limit]) + (", ..." if len(allowed) > limit else "")
    return msg + f" (allowed: {shown})"
