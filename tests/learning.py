"""The learning tests' one judge: train on fixed seeds for the whole budget, read each run's
*final* greedy evaluation, assert the median and a floor no seed may fall below.

A user runs a preset to the end on their own seed and reads the last number, so that is what
is judged: no `stop_at_return` (a transient peak is not a result), seeds fixed in the test
(never picked after seeing results), and every seed's value in the failure message.

    from learning import assert_learns
    assert_learns("dqn", "CartPole-v1", seeds=(0, 1, 2), steps=50_000, median=475, floor=400)

`tests/` is on sys.path because `tests/conftest.py` lives there (pytest's rootdir-relative
"prepend" import mode), so test files anywhere under it import this module by name.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from collections.abc import Mapping, Sequence
from typing import Any

from rlplaybook.experiment import run

QUIET = {"tensorboard": False, "progress": "off", "alerts": False}


def final_summaries(algo: str, env: str, *, seeds: Sequence[int], steps: int,
                    sets: Mapping[str, Any] | None = None,
                    keys: Sequence[str] = ("eval/return_mean",)) -> list[dict[str, Any]]:
    """The final summary of one full-budget run per seed (preset + `sets`), for tests that judge
    several keys of the same runs (a cost and a return); `keys` are the ones printed."""
    sets = {**QUIET, **(sets or {})}
    if sets.get("stop_at_return") is not None:
        raise ValueError("learning tests judge the end of the budget; stop_at_return is for benchmarks")
    summaries = []
    with tempfile.TemporaryDirectory(prefix=f"learn-{algo}-") as root:
        for seed in seeds:
            spec = run.resolve(algo, env, sets=sets, flags={"seed": seed, "total_steps": steps})
            start = time.perf_counter()
            summary, _ = run.train(spec, f"{root}/s{seed}", console=False)
            assert summary["time/steps"] >= steps and "stop_reason" not in summary, (seed, summary)
            summaries.append(summary)
            shown = ", ".join(f"{key} {float(summary[key]):.3f}" for key in keys)
            print(f"{algo} {env} seed {seed}: {shown} after {summary['time/steps']} steps, "
                  f"{time.perf_counter() - start:.0f} s")
    return summaries


def final_evaluations(algo: str, env: str, *, seeds: Sequence[int], steps: int,
                      sets: Mapping[str, Any] | None = None, key: str = "eval/return_mean") -> list[float]:
    """`key` of the final evaluation of one full-budget run per seed (preset + `sets`)."""
    return [float(summary[key]) for summary in
            final_summaries(algo, env, seeds=seeds, steps=steps, sets=sets, keys=(key,))]


def judged(values: Sequence[float], median: float, floor: float, higher_is_better: bool = True) -> str | None:
    """None when the median and every value clear their bounds; else what failed."""
    mid, worst = statistics.median(values), (min(values) if higher_is_better else max(values))
    ok_mid = mid >= median if higher_is_better else mid <= median
    ok_floor = worst >= floor if higher_is_better else worst <= floor
    if ok_mid and ok_floor:
        return None
    cmp = ">=" if higher_is_better else "<="
    return (f"final values {[round(v, 3) for v in values]}: median {mid:.3f} (want {cmp} {median}), "
            f"worst {worst:.3f} (want {cmp} {floor})")


def assert_learns(algo: str, env: str, *, seeds: Sequence[int] = (0, 1, 2), steps: int, median: float,
                  floor: float, sets: Mapping[str, Any] | None = None,
                  key: str = "eval/return_mean") -> list[float]:
    """Median of the final `key` over `seeds` >= `median`, and no seed below `floor`."""
    assert len(seeds) >= 3 and floor <= median
    values = final_evaluations(algo, env, seeds=seeds, steps=steps, sets=sets, key=key)
    failure = judged(values, median, floor)
    assert failure is None, f"{algo} on {env}, {steps} steps, seeds {tuple(seeds)}: {failure}"
    return values


def assert_does_not_learn(algo: str, env: str, *, seeds: Sequence[int] = (0, 1, 2), steps: int,
                          median: float, ceiling: float, sets: Mapping[str, Any] | None = None,
                          key: str = "eval/return_mean") -> list[float]:
    """The control arm: median of the final `key` <= `median` and no seed above `ceiling`."""
    assert len(seeds) >= 3 and ceiling >= median
    values = final_evaluations(algo, env, seeds=seeds, steps=steps, sets=sets, key=key)
    failure = judged(values, median, ceiling, higher_is_better=False)
    assert failure is None, f"{algo} on {env}, {steps} steps, seeds {tuple(seeds)}: {failure}"
    return values
