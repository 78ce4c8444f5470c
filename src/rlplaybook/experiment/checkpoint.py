"""Checkpoints: written atomically, read back with `torch.load(weights_only=True)`.

A checkpoint holds only tensors and plain Python data (numpy arrays are stored as tensors),
so loading one can never run code: a crafted pickle is refused, not executed.
"""

from __future__ import annotations

import os
import pickle
import tempfile
import zipfile
from typing import Any

import numpy as np
import torch

from rlplaybook.core.errors import CheckpointError, StorageError
from rlplaybook.core.failpoints import failpoint

FORMAT = "rlplaybook-checkpoint-v1"


def _to_saveable(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        # shares memory with the array (saved synchronously), so a large replay is not copied
        return torch.from_numpy(np.ascontiguousarray(obj))
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return {k: _to_saveable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_to_saveable(v) for v in obj)
    return obj


def atomic_write_bytes(path: str, write_fn) -> None:
    """Write via a temp file in the same folder, fsync, then rename over `path`: a reader (or
    a resume after a crash) sees the old file or the new one, never a part. A failed write
    (disk full, no permission) removes its temp file and raises StorageError."""
    folder = os.path.dirname(os.path.abspath(path))
    tmp = None
    try:
        os.makedirs(folder, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=os.path.basename(path))
        with os.fdopen(fd, "wb") as fh:
            write_fn(fh)
            fh.flush()
            os.fsync(fh.fileno())
        failpoint("before_rename", path)
        os.replace(tmp, path)
        tmp = None
        failpoint("after_rename", path)
    except OSError as exc:
        reason = exc.strerror or str(exc) or type(exc).__name__
        raise StorageError(f"could not write {path!r}: {reason} (errno {exc.errno}); the file "
                           "that was there, if any, is intact") from None
    except RuntimeError as exc:  # torch.save wraps the OSError of a full disk in its own
        if "No space left" not in str(exc) and "write" not in str(exc).lower():
            raise
        first = str(exc).splitlines()[0]
        raise StorageError(f"could not write {path!r}: {first}; the file that was there, if any, "
                           "is intact") from None
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)


def atomic_write_text(path: str, text: str) -> None:
    atomic_write_bytes(path, lambda fh: fh.write(text.encode("utf-8")))


def save_checkpoint(path: str, payload: dict[str, Any]) -> None:
    data = {"format": FORMAT, **_to_saveable(payload)}
    atomic_write_bytes(path, lambda fh: torch.save(data, fh))


def load_checkpoint(path: str, algo: str | None = None) -> dict[str, Any]:
    """Load and check a checkpoint; any problem is a CheckpointError naming the file."""
    if not os.path.isfile(path):
        raise CheckpointError(f"checkpoint {path!r} does not exist")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        reason = str(exc).splitlines()[0] if str(exc) else "unpickling failed"
        if "Weights only load failed" in reason:
            reason = "it holds objects other than tensors and plain data, which could run code"
        raise CheckpointError(f"checkpoint {path!r} refused: {reason}") from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise CheckpointError(f"checkpoint {path!r} is truncated or not a checkpoint: {first}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {path!r} is not an rlplaybook checkpoint ({FORMAT})")
    if algo is not None and data.get("algo") != algo:
        raise CheckpointError(
            f"checkpoint {path!r} was written by algorithm {data.get('algo')!r}, not {algo!r}"
        )
    return data


def checkpoint_files(folder: str) -> list[str]:
    """Step checkpoints in `folder`, oldest first (final.pt excluded)."""
    if not os.path.isdir(folder):
        return []
    names = [n for n in os.listdir(folder) if n.startswith("step_") and n.endswith(".pt")]
    return [os.path.join(folder, n) for n in sorted(names)]


def step_checkpoint_name(steps: int) -> str:
    return f"step_{steps:012d}.pt"


def latest_checkpoint(run_dir: str) -> str:
    """The checkpoint with the most env steps (final.pt wins a tie)."""
    folder = os.path.join(run_dir, "checkpoints")
    candidates = [(int(os.path.basename(p)[5:-3]), 0, p) for p in checkpoint_files(folder)]
    final = os.path.join(folder, "final.pt")
    if os.path.isfile(final):
        try:
            steps = int(torch.load(final, map_location="cpu", weights_only=True).get("steps", -1))
        except Exception:  # unreadable: reported properly when it is actually loaded
            steps = -1
        candidates.append((steps, 1, final))
    if not candidates:
        raise CheckpointError(f"run directory {run_dir!r} has no checkpoints to load")
    return max(candidates)[2]
