"""Shared by the reliability tests: CLI subprocesses and metrics comparison."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import torch

WALL_CLOCK = {"time/wall_clock", "time/fps"}
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONHASHSEED": "0"}


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "rlplaybook.cli", *args]


def start(*args: str, **kwargs) -> subprocess.Popen:
    return subprocess.Popen(cli(*args), env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, **kwargs)


def run_cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(cli(*args), env=ENV, capture_output=True, text=True, timeout=timeout)


def metric_rows(run_dir: str) -> list[dict]:
    with open(os.path.join(run_dir, "metrics.jsonl"), encoding="utf-8") as fh:
        rows = [json.loads(line) for line in fh]
    return [{k: v for k, v in r.items() if k not in WALL_CLOCK} for r in rows]


def assert_same_state(a, b, path="") -> None:
    """Tensors bit-equal (NaN where NaN), plain data equal; wall-clock ignored."""
    if isinstance(a, dict):
        assert set(a) == set(b), f"{path}: keys {set(a) ^ set(b)}"
        for k in a:
            if k != "wall_clock":
                assert_same_state(a[k], b[k], f"{path}/{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same_state(x, y, f"{path}[{i}]")
    elif isinstance(a, torch.Tensor):
        torch.testing.assert_close(a, b, rtol=0, atol=0, equal_nan=True, msg=path)
    elif isinstance(a, float) and a != a:
        assert b != b, path
    else:
        assert a == b, f"{path}: {a!r} != {b!r}"


def final_checkpoint(run_dir: str) -> dict:
    return torch.load(os.path.join(run_dir, "checkpoints", "final.pt"), weights_only=True)
