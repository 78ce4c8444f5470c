"""What the benchmarks that run whole trainings share: one run to its end in a scratch
directory (a stopped run is refused, not recorded), its evaluation curve, and a results file
updated record by record, so a benchmark killed halfway keeps every run it finished."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path


@dataclass
class FinishedRun:
    summary: dict  # summary.json
    rows: list[dict]  # metrics.jsonl
    alerts: list[dict]  # alerts.jsonl (empty when none fired)
    total_steps: int  # the budget it ran to


def train_to_end(algo: str, env: str, sets: dict, flags: dict | None = None) -> FinishedRun:
    """One run to the end of its budget; RuntimeError if it stopped early (SIGTERM, a NaN
    streak): its numbers would describe a truncated run."""
    from rlplaybook.experiment import run

    spec = run.resolve(algo, env, sets=sets, flags=flags or {})
    with tempfile.TemporaryDirectory(prefix=f"bench-{algo}-") as root:
        summary, run_dir = run.train(spec, f"{root}/run", console=False)
        if "stop_reason" in summary:
            raise RuntimeError(f"{algo} {env} {flags or ''} stopped early: {summary['stop_reason']}")
        alerts_file = Path(run_dir) / "alerts.jsonl"
        alerts = [json.loads(line) for line in alerts_file.open()] if alerts_file.exists() else []
        rows = [json.loads(line) for line in open(Path(run_dir) / "metrics.jsonl")]
    return FinishedRun(summary, rows, alerts, spec.trainer.total_steps)


def eval_curve(rows: Iterable[dict]) -> list[list[float]]:
    """[env step, mean evaluation return] at every evaluation of a run."""
    return [[r["time/steps"], round(r["eval/return_mean"], 2)] for r in rows if "eval/return_mean" in r]


class ResultsFile:
    """A JSON list of records, one per (whatever `key` says) run: `upsert` replaces records
    with the same key, keeps the rest (sorted by key, or in the order they came with
    sort=False) and writes the file whole (write-then-rename, so an interrupted write leaves
    the previous file)."""

    def __init__(self, path: Path, key: Callable[[dict], tuple], sort: bool = True) -> None:
        self.path, self.key, self.sort = Path(path), key, sort

    def load(self) -> list[dict]:
        return json.loads(self.path.read_text()) if self.path.exists() else []

    def upsert(self, records: Iterable[dict]) -> list[dict]:
        new = list(records)
        replaced = {self.key(r) for r in new}
        merged = [r for r in self.load() if self.key(r) not in replaced] + new
        if self.sort:
            merged.sort(key=self.key)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(json.dumps(merged, indent=1) + "\n")
        os.replace(tmp, self.path)
        return merged
