"""Sweeps: seeds x a grid of config values, each trial an ordinary run directory.

    SWEEP_DIR/sweep.json            manifest: algo, env, seeds, grid, and per trial its
                                    overrides, run_dir, status (pending, running, done,
                                    failed, skipped), error and summary
    SWEEP_DIR/trials/<name>/        a normal run directory (config.yaml, metrics.jsonl, ...)

Every trial's config is resolved before anything is written, so a bad key or value fails the
whole sweep at once. A trial that fails while running is reported and the others go on.
Running the same sweep again skips the trials that finished (their summary.json exists) and
retries the rest.

Backends: `local` runs trials in a process pool sized to the cores (or `workers`); `ray`
submits each trial as a Ray task with `cpus_per_trial` CPUs on the cluster at `address` (a
local Ray whose every service listens on 127.0.0.1 only, dashboard off, when none is given);
a Ray trial's manifest entry names the node it ran on (`node`).
"""

from __future__ import annotations

import itertools
import json
import os
import sys
import time
import traceback
from collections.abc import Mapping, Sequence
from typing import Any

from rlplaybook.core.errors import ConfigError, unknown
from rlplaybook.experiment.checkpoint import atomic_write_text
from rlplaybook.experiment.guards import safe_name

BACKENDS = ("local", "ray")
MANIFEST = "sweep.json"


def split_values(text: str) -> list[str]:
    """`a,b,[1,2],{x: 1}` -> ['a', 'b', '[1,2]', '{x: 1}']: commas inside brackets stay."""
    out, depth, cur = [], 0, []
    for ch in text:
        if ch in "[{(":
            depth += 1
        elif ch in "]})":
            depth -= 1
        if ch == "," and depth == 0:
            out.append("".join(cur).strip())
            cur = []
        else:
            cur.append(ch)
    out.append("".join(cur).strip())
    return out


def parse_grid(pairs: Sequence[str]) -> dict[str, list[str]]:
    grid: dict[str, list[str]] = {}
    for pair in pairs:
        key, sep, values = pair.partition("=")
        key = key.strip()
        if not sep or not key or not values.strip():
            raise ConfigError(f"--grid expects key=v1,v2,..., got {pair!r}")
        if key in grid:
            raise ConfigError(f"--grid names {key!r} twice")
        if key == "seed":
            raise ConfigError("--grid cannot vary 'seed'; use --seeds N")
        vals = split_values(values)
        if any(not v for v in vals):
            raise ConfigError(f"--grid {key}: empty value in {values!r}")
        grid[key] = vals
    return grid


def trial_name(overrides: Mapping[str, str], seed: int) -> str:
    parts = [f"{k}={v}" for k, v in overrides.items()] + [f"s{seed}"]
    return safe_name("-".join(parts))


def plan_trials(algo: str, env: str, seeds: Sequence[int], grid: Mapping[str, Sequence[str]],
                sets: Mapping[str, Any] | None = None, steps: int | None = None,
                config_file: str | None = None) -> list[dict[str, Any]]:
    """Every (grid point, seed) as a trial; each resolved now so bad input fails up front."""
    from rlplaybook.experiment.run import resolve

    keys = list(grid)
    trials = []
    for combo in itertools.product(*(grid[k] for k in keys)):
        overrides = dict(zip(keys, combo))
        for seed in seeds:
            resolve(algo, env, config_file, {**(sets or {}), **overrides},
                    {"seed": seed, "total_steps": steps})
            trials.append({"name": trial_name(overrides, seed), "seed": seed,
                           "overrides": overrides, "status": "pending"})
    return trials


def run_trial(algo: str, env: str, config_file: str | None, sets: dict[str, Any], seed: int,
              steps: int | None, run_dir: str, torch_threads: int = 1) -> dict[str, Any]:
    """One trial in a worker process: train into run_dir; failures come back as data."""
    start = time.perf_counter()
    try:
        from rlplaybook.experiment.run import resolve, train

        # trials stay quiet: the sweep prints per-trial status; alerts still reach alerts.jsonl
        spec = resolve(algo, env, config_file, {"progress": "off", "alert_print": False, **sets},
                       {"seed": seed, "total_steps": steps})
        summary, _ = train(spec, run_dir, overwrite=True, console=False)
        return {"status": "done", "summary": summary, "seconds": time.perf_counter() - start}
    except Exception as exc:  # noqa: BLE001 - a trial's failure is reported, the sweep goes on
        last = traceback.format_exception_only(type(exc), exc)[-1].strip()
        return {"status": "failed", "error": last, "seconds": time.perf_counter() - start}


def default_sweep_dir(algo: str, env: str, root: str = "sweeps") -> str:
    return os.path.join(root, safe_name(f"{algo}-{env}-{time.strftime('%Y%m%d-%H%M%S')}", fill="-"))


def _write_manifest(sweep_dir: str, manifest: dict[str, Any]) -> None:
    atomic_write_text(os.path.join(sweep_dir, MANIFEST), json.dumps(manifest, indent=2) + "\n")


def load_manifest(sweep_dir: str) -> dict[str, Any]:
    path = os.path.join(sweep_dir, MANIFEST)
    if not os.path.isfile(path):
        raise ConfigError(f"{sweep_dir!r} is not a sweep directory (no {MANIFEST})")
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)


class Status:
    """Per-trial live status: a tqdm bar over trials on a tty, and one line per finished trial."""

    def __init__(self, total: int, quiet: bool = False) -> None:
        self.quiet = quiet
        self.bar = None
        if not quiet and sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, unit="trial", dynamic_ncols=True)
        self.done = 0
        self.total = total

    def line(self, text: str) -> None:
        if self.quiet:
            return
        if self.bar is not None:
            self.bar.write(text, file=sys.stderr)
        else:
            print(text, file=sys.stderr, flush=True)

    def finished(self, trial: dict[str, Any], running: int) -> None:
        self.done += 1
        if trial["status"] == "done":
            s = trial.get("summary", {})
            score = s.get("eval/return_mean", s.get("episode/return_mean"))
            tail = f"eval/return_mean={score:.4g}" if isinstance(score, (int, float)) else ""
        else:
            tail = trial.get("error", "")
        self.line(f"[{self.done}/{self.total}] {trial['status']:<7} {trial['name']}  {tail}  "
                  f"({trial.get('seconds', 0.0):.1f}s; {running} left)")
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix_str(f"left={running}", refresh=False)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def sweep(
    algo: str,
    env: str,
    seeds: int = 5,
    grid: Mapping[str, Sequence[str]] | None = None,
    backend: str = "local",
    sweep_dir: str | None = None,
    workers: int | None = None,
    address: str | None = None,
    sets: Mapping[str, Any] | None = None,
    steps: int | None = None,
    config_file: str | None = None,
    seed_start: int = 0,
    cpus_per_trial: float = 1.0,
    quiet: bool = False,
) -> dict[str, Any]:
    """Run (or continue) a sweep; returns the manifest."""
    if backend not in BACKENDS:
        raise ConfigError(unknown("sweep backend", backend, BACKENDS))
    if seeds < 1:
        raise ConfigError(f"--seeds {seeds} must be at least 1")
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers {workers} must be at least 1")
    if cpus_per_trial <= 0:
        raise ConfigError(f"--cpus-per-trial {cpus_per_trial} must be positive")
    if address and backend != "ray":
        raise ConfigError(f"--address {address!r} needs --backend ray")
    grid = dict(grid or {})
    sets = dict(sets or {})
    seed_list = list(range(seed_start, seed_start + seeds))
    trials = plan_trials(algo, env, seed_list, grid, sets, steps, config_file)
    sweep_dir = sweep_dir or default_sweep_dir(algo, env)
    previous: dict[str, Any] = {}
    if os.path.isfile(os.path.join(sweep_dir, MANIFEST)):
        old = load_manifest(sweep_dir)
        if (old.get("algo"), old.get("env")) != (algo, env):
            raise ConfigError(f"sweep directory {sweep_dir!r} holds a sweep of {old.get('algo')} on "
                              f"{old.get('env')}, not {algo} on {env}")
        previous = {t["name"]: t for t in old.get("trials", [])}
    os.makedirs(os.path.join(sweep_dir, "trials"), exist_ok=True)
    for t in trials:
        t["run_dir"] = os.path.join("trials", t["name"])
        summary_path = os.path.join(sweep_dir, t["run_dir"], "summary.json")
        if os.path.isfile(summary_path):
            with open(summary_path, encoding="utf-8") as fh:
                t.update(status="skipped", summary=json.load(fh))
            t["seconds"] = previous.get(t["name"], {}).get("seconds", 0.0)
    manifest = {"algo": algo, "env": env, "seeds": seed_list, "grid": grid, "sets": sets,
                "steps": steps, "config_file": config_file, "backend": backend, "trials": trials}
    _write_manifest(sweep_dir, manifest)

    todo = [t for t in trials if t["status"] == "pending"]
    status = Status(len(todo), quiet)
    skipped = len(trials) - len(todo)
    if skipped:
        status.line(f"sweep {sweep_dir}: {skipped} finished trial(s) skipped, {len(todo)} to run")
    jobs = [(t, (algo, env, config_file, {**sets, **t["overrides"]}, t["seed"], steps,
                 os.path.join(sweep_dir, t["run_dir"]))) for t in todo]
    runner = _run_local if backend == "local" else _run_ray
    try:
        runner(jobs, manifest, sweep_dir, status, workers, address, cpus_per_trial)
    finally:
        status.close()
        _write_manifest(sweep_dir, manifest)
    manifest["sweep_dir"] = sweep_dir
    return manifest


def _record(trial: dict[str, Any], result: dict[str, Any], manifest, sweep_dir, status, running) -> None:
    trial.update(result)
    _write_manifest(sweep_dir, manifest)
    status.finished(trial, running)


def _run_local(jobs, manifest, sweep_dir, status, workers, address, cpus_per_trial) -> None:
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    if not jobs:
        return
    workers = min(workers or os.cpu_count() or 1, len(jobs))
    # spawn: a fresh interpreter per worker, so no torch/thread state is forked mid-flight
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
        pending = {}
        for trial, args in jobs:
            pending[pool.submit(run_trial, *args)] = trial
            trial["status"] = "running"
        _write_manifest(sweep_dir, manifest)
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                trial = pending.pop(fut)
                try:
                    result = fut.result()
                except Exception as exc:  # noqa: BLE001 - the worker process itself died
                    result = {"status": "failed", "error": f"worker died: {exc!r}"}
                _record(trial, result, manifest, sweep_dir, status, len(pending))


def ray_init(address: str | None = None, num_cpus: int | None = None) -> Any:
    """Connect to the Ray cluster at `address`, or start a local one whose every service
    listens on 127.0.0.1 only, dashboard off (`distributed/local_ray.py`)."""
    from rlplaybook.distributed.local_ray import ray_init as init

    return init(address, num_cpus)


def _run_ray(jobs, manifest, sweep_dir, status, workers, address, cpus_per_trial) -> None:
    if not jobs:
        return
    import ray as ray_module

    started_here = not ray_module.is_initialized()
    ray = ray_init(address, num_cpus=workers)
    try:
        _ray_wait_all(ray, jobs, manifest, sweep_dir, status, cpus_per_trial)
    finally:
        if started_here:
            ray.shutdown()


def _ray_trial(*args: Any) -> dict[str, Any]:
    """`run_trial` as a Ray task; its result (the manifest's trial) names the node it ran on."""
    from rlplaybook.distributed.local_ray import ray_node_id

    return {**run_trial(*args), "node": ray_node_id()}


def _ray_wait_all(ray, jobs, manifest, sweep_dir, status, cpus_per_trial) -> None:
    remote = ray.remote(num_cpus=cpus_per_trial, max_retries=0)(_ray_trial)
    # run directories as absolute paths: Ray workers start in their own working directory
    pending = {}
    for trial, args in jobs:
        args = (*args[:6], os.path.abspath(args[6]))
        if args[2]:
            args = (args[0], args[1], os.path.abspath(args[2]), *args[3:])
        pending[remote.remote(*args)] = trial
        trial["status"] = "running"
    _write_manifest(sweep_dir, manifest)
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        for ref in ready:
            trial = pending.pop(ref)
            try:
                result = ray.get(ref)
            except Exception as exc:  # noqa: BLE001 - the task or its worker died
                result = {"status": "failed", "error": f"ray task failed: {type(exc).__name__}: {exc}"}
            _record(trial, result, manifest, sweep_dir, status, len(pending))
