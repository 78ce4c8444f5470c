"""A run directory is owned: what may be written into, replaced or locked, and by whom.

- `check_target(path, overwrite)` decides, before anything is written, whether a run may go
  to `path`: a new or empty folder always; a folder that holds a run of ours only with
  `--overwrite`; anything else (a user's files, `.`, `~`, `/`, a symlink with `--overwrite`)
  is refused with the entries that are in the way named.
- `remove_run_files(path)` deletes only the entries a run writes (RUN_ENTRIES), never the
  folder itself nor anything it does not recognise.
- `RunLock` is an exclusive lock held for the run's life: `flock` on `RUN_DIR/.lock`, which
  the kernel drops when the holder dies, with the holder's pid and host written inside for
  the refusal message and for stale locks on file systems where `flock` is not shared.
"""

from __future__ import annotations

import errno
import fcntl
import fnmatch
import json
import os
import shutil
import socket
import time
from typing import Any

import yaml

from rlplaybook.core.errors import ConfigError

LOCK_NAME = ".lock"
# what a run (and the commands that write beside it: plot, curves, report) may create
RUN_FILES = ("config.yaml", "metrics.jsonl", "summary.json", "alerts.jsonl", "mlflow.db",
             "curve.png", "curves.png", "visits.png", "report.html", LOCK_NAME, "*heatmap*.png",
             ".tmp-*")
RUN_DIRS = ("checkpoints", "tb", "wandb", "mlartifacts")
CHECKPOINT_FILES = ("step_*.pt", "final.pt", ".tmp-*")


class RunDirError(ConfigError):
    """A run directory cannot be used, replaced or locked."""


def _matches(name: str, patterns: tuple[str, ...]) -> bool:
    return any(fnmatch.fnmatchcase(name, p) for p in patterns)


def _shown(names: list[str], limit: int = 5) -> str:
    return ", ".join(names[:limit]) + (f" and {len(names) - limit} more" if len(names) > limit else "")


def foreign_entries(path: str) -> list[str]:
    """Entries of `path` that no run writes (folders end in '/'), sorted."""
    out = []
    for entry in sorted(os.scandir(path), key=lambda e: e.name):
        if entry.is_dir(follow_symlinks=False):
            if entry.name not in RUN_DIRS:
                out.append(entry.name + "/")
            elif entry.name == "checkpoints":
                out += [f"checkpoints/{n}" for n in sorted(os.listdir(entry.path))
                        if not _matches(n, CHECKPOINT_FILES)]
        elif not _matches(entry.name, RUN_FILES) or entry.is_symlink():
            out.append(entry.name)
    return out


def holds_run(path: str) -> bool:
    """config.yaml naming an algorithm and env, beside metrics.jsonl or checkpoints/."""
    config = os.path.join(path, "config.yaml")
    if not os.path.isfile(config) or not (os.path.isfile(os.path.join(path, "metrics.jsonl"))
                                          or os.path.isdir(os.path.join(path, "checkpoints"))):
        return False
    try:
        with open(config, encoding="utf-8") as fh:
            head = yaml.safe_load(fh.read(1 << 20))
    except (OSError, yaml.YAMLError, UnicodeDecodeError):
        return False
    return isinstance(head, dict) and "algo" in head and "env" in head


def _protected(path: str) -> str | None:
    real = os.path.realpath(path)
    cwd = os.path.realpath(os.getcwd())
    if real == os.path.realpath(os.sep):
        return "the file system root"
    if real == os.path.realpath(os.path.expanduser("~")):
        return "your home folder"
    if real == cwd or cwd.startswith(real.rstrip(os.sep) + os.sep):
        return "the current folder or one above it"
    return None


def check_target(path: str, overwrite: bool) -> bool:
    """Raise RunDirError unless a run may be written to `path`; True when an old run of ours
    is there and will be replaced (`remove_run_files` after the lock is taken)."""
    if os.path.islink(path) and overwrite:
        raise RunDirError(f"run directory {path!r} is a symbolic link to "
                          f"{os.path.realpath(path)!r}; --overwrite never follows links: pass the "
                          "real folder or a new one")
    if not os.path.exists(path):
        return False
    if not os.path.isdir(path):
        raise RunDirError(f"run directory {path!r} exists and is not a folder")
    entries = os.listdir(path)
    if not entries:
        return False
    if not holds_run(path):
        raise RunDirError(f"run directory {path!r} is not empty and holds no run "
                          f"({_shown(sorted(entries))}); pick a new or empty folder")
    if not overwrite:
        raise RunDirError(f"run directory {path!r} already holds a run; pass --overwrite to replace "
                          f"it or --resume {path} to continue it")
    where = _protected(path)
    if where is not None:
        raise RunDirError(f"--overwrite refuses {path!r}: it is {where}")
    foreign = foreign_entries(path)
    if foreign:
        raise RunDirError(f"--overwrite refuses {path!r}: besides the run it holds "
                          f"{_shown(foreign)}, which no run writes; move them or pick another folder")
    holder = RunLock.holder(path)
    if holder is not None:
        raise RunDirError(f"run directory {path!r} is in use by {holder}; --overwrite would delete "
                          "a live run")
    return True


def remove_run_files(path: str) -> None:
    """Delete what a run wrote in `path` (not the lock, not the folder, nothing foreign)."""
    foreign = foreign_entries(path)
    if foreign:  # appeared since check_target: still never ours to delete
        raise RunDirError(f"--overwrite refuses {path!r}: it holds {_shown(foreign)}, which no run writes")
    for entry in os.scandir(path):
        if entry.name == LOCK_NAME:
            continue
        if entry.is_dir(follow_symlinks=False):
            shutil.rmtree(entry.path)
        else:
            os.unlink(entry.path)


def remove_temp_files(path: str) -> list[str]:
    """Orphan `.tmp-*` files a killed write left in the run and its checkpoints/ (call with
    the lock held, so no live writer's temp file is touched)."""
    removed = []
    for folder in (path, os.path.join(path, "checkpoints")):
        if os.path.isdir(folder):
            for name in os.listdir(folder):
                if name.startswith(".tmp-"):
                    os.unlink(os.path.join(folder, name))
                    removed.append(name)
    return removed


class RunLock:
    """`with RunLock(run_dir):` holds the run directory exclusively, or raises RunDirError."""

    def __init__(self, run_dir: str) -> None:
        self.run_dir = run_dir
        self.path = os.path.join(run_dir, LOCK_NAME)
        self._fd: int | None = None

    @staticmethod
    def _describe(info: dict[str, Any]) -> str:
        since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(info.get("started", 0)))
        return f"pid {info.get('pid')} on host {info.get('host')!r} (since {since})"

    @staticmethod
    def _read(path: str) -> dict[str, Any]:
        try:
            with open(path, encoding="utf-8") as fh:
                info = json.loads(fh.read(4096) or "{}")
        except (OSError, ValueError):
            return {}
        return info if isinstance(info, dict) else {}

    @classmethod
    def holder(cls, run_dir: str) -> str | None:
        """Who holds the lock of `run_dir` now (None: nobody)."""
        path = os.path.join(run_dir, LOCK_NAME)
        try:
            fd = os.open(path, os.O_RDONLY)
        except OSError:
            return None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            fcntl.flock(fd, fcntl.LOCK_UN)
        except OSError:
            return cls._describe(cls._read(path))
        finally:
            os.close(fd)
        info = cls._read(path)
        if info.get("pid") and info.get("host") != socket.gethostname():
            return cls._describe(info)
        return None

    def acquire(self) -> RunLock:
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                raise
            raise RunDirError(f"run directory {self.run_dir!r} is in use by "
                              f"{self._describe(self._read(self.path))}; wait for it to finish or "
                              "use another --run-dir") from None
        stale = self._read(self.path)
        host = socket.gethostname()
        if stale.get("host") not in (None, host) and stale.get("pid"):
            # flock is not shared across hosts on every file system: a lock written on
            # another machine may still be live, and only that machine can tell
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)
            raise RunDirError(f"run directory {self.run_dir!r} is locked by {self._describe(stale)}; "
                              f"if that run is gone, delete {self.path}")
        # same host and the flock was free: any pid written here is a dead holder's
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps({"pid": os.getpid(), "host": host, "started": time.time()}).encode())
        os.fsync(fd)
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is None:
            return
        # the file stays (unlinking a locked file lets two later writers lock two inodes)
        os.ftruncate(self._fd, 0)
        fcntl.flock(self._fd, fcntl.LOCK_UN)
        os.close(self._fd)
        self._fd = None

    def __enter__(self) -> RunLock:
        return self.acquire() if self._fd is None else self

    def __exit__(self, *exc: object) -> None:
        self.release()
