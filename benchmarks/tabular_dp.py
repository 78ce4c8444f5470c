"""Value iteration on random sparse MDPs: rlplaybook vs one scipy mat-vec vs mdptoolbox-hiive.

    python benchmarks/tabular_dp.py [--sizes 100000 1000000] [--sweeps 50]

Each MDP has 4 actions and 4 random successors per (s, a), gamma = 0.99. Per-sweep times
come from a fixed number of sweeps; "solve" runs to our default tol (||V - V*|| <= 1e-8).

mdptoolbox-hiive (optional: `pip install mdptoolbox-hiive`) is skipped when missing. Its
ValueIteration constructor precomputes an iteration bound with a Python loop over states
that slices a column of every P[a] (O(S * nnz)): 24 s at 10^4 states, hours beyond. For the
per-sweep comparison we therefore skip only that bound (`_boundIter`) and time `run()`
for a fixed `max_iter`; the bound's cost is reported where it fits (--setup-max-states).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
import warnings
from pathlib import Path

import numpy as np
import scipy
import scipy.sparse as sp

from rlplaybook.tabular import random_mdp, value_iteration

RESULTS = Path(__file__).resolve().parent / "results" / "tabular_dp.json"


def timed(fn, repeats: int = 1) -> float:
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats


def toolbox_available() -> bool:
    try:
        import hiive.mdptoolbox.mdp  # noqa: F401
    except ImportError:
        return False
    return True


def toolbox_inputs(mdp):
    """mdptoolbox wants one [S, S] matrix per action: rows a::A of our stacked matrix."""
    A = mdp.n_actions
    return [sp.csr_matrix(mdp.transition_matrix[a::A]) for a in range(A)], np.asarray(mdp.R)


def bench_toolbox(mdp, sweeps: int, with_setup: bool) -> dict:
    import hiive.mdptoolbox.mdp as tb

    class FixedSweeps(tb.ValueIteration):
        def _boundIter(self, epsilon):  # keep max_iter as given (see module docstring)
            pass

    P, R = toolbox_inputs(mdp)
    out: dict = {}
    # epsilon tiny so run() does exactly max_iter sweeps
    vi = FixedSweeps(P, R, mdp.gamma, epsilon=1e-300, max_iter=sweeps, skip_check=True)
    out["toolbox_seconds_per_sweep"] = timed(vi.run) / sweeps
    if with_setup:
        start = time.perf_counter()
        vi = tb.ValueIteration(P, R, mdp.gamma, epsilon=0.01, skip_check=True)
        out["toolbox_setup_seconds"] = time.perf_counter() - start
        start = time.perf_counter()
        vi.run()
        out["toolbox_solve_seconds"] = time.perf_counter() - start
        out["toolbox_solve_sweeps"] = int(vi.iter)
    return out


def bench_size(n_states: int, sweeps: int, use_toolbox: bool, setup_max_states: int) -> dict:
    row: dict = {"states": n_states, "actions": 4, "successors": 4, "gamma": 0.99}
    start = time.perf_counter()
    mdp = random_mdp(n_states, n_actions=4, n_successors=4, gamma=0.99, seed=0)
    row["build_seconds"] = time.perf_counter() - start
    row["nnz"] = int(mdp.transition_matrix.nnz)

    start = time.perf_counter()
    solved = value_iteration(mdp, tol=1e-8)
    row["solve_seconds"] = time.perf_counter() - start
    row["solve_sweeps"] = solved.iterations

    with warnings.catch_warnings():  # tol=0 never converges: exactly `sweeps` sweeps
        warnings.simplefilter("ignore", RuntimeWarning)
        fixed = timed(lambda: value_iteration(mdp, tol=0.0, max_iterations=sweeps))
    row["seconds_per_sweep"] = fixed / sweeps
    row["sweeps_per_second"] = 1.0 / row["seconds_per_sweep"]

    V = solved.V.copy()
    matrix = mdp.transition_matrix
    row["matvec_seconds"] = timed(lambda: matrix @ V, repeats=sweeps)
    row["sweep_over_matvec"] = row["seconds_per_sweep"] / row["matvec_seconds"]

    if use_toolbox:
        row.update(bench_toolbox(mdp, sweeps, with_setup=n_states <= setup_max_states))
        row["speedup_per_sweep_vs_toolbox"] = row["toolbox_seconds_per_sweep"] / row["seconds_per_sweep"]
    return row


def fmt(value, spec: str) -> str:
    return "n/a" if value is None else format(value, spec)


def markdown(rows: list[dict]) -> str:
    head = (
        "| states | nnz | build s | solve s (sweeps) | s / sweep | sweeps / s | 1 mat-vec s "
        "| sweep / mat-vec | mdptoolbox s / sweep | speed-up / sweep | mdptoolbox setup + solve s |\n"
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n"
    )
    lines = []
    for r in rows:
        setup = r.get("toolbox_setup_seconds")
        setup_text = (
            f"{setup:.2f} + {r['toolbox_solve_seconds']:.3f} ({r['toolbox_solve_sweeps']})"
            if setup is not None
            else "skipped (O(S·nnz) setup)"
        )
        lines.append(
            f"| {r['states']:,} | {r['nnz']:,} | {r['build_seconds']:.2f} "
            f"| {r['solve_seconds']:.3f} ({r['solve_sweeps']}) | {r['seconds_per_sweep']:.4f} "
            f"| {r['sweeps_per_second']:.1f} | {r['matvec_seconds']:.4f} | {r['sweep_over_matvec']:.2f}x "
            f"| {fmt(r.get('toolbox_seconds_per_sweep'), '.4f')} "
            f"| {fmt(r.get('speedup_per_sweep_vs_toolbox'), '.2f')}x | {setup_text} |"
        )
    return head + "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000, 1_000_000])
    parser.add_argument("--sweeps", type=int, default=50, help="fixed sweeps for per-sweep timing")
    parser.add_argument(
        "--setup-max-states", type=int, default=10_000, help="largest S for mdptoolbox's full setup"
    )
    parser.add_argument("--no-toolbox", action="store_true", help="skip mdptoolbox-hiive")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()

    use_toolbox = not args.no_toolbox and toolbox_available()
    if not args.no_toolbox and not use_toolbox:
        print("mdptoolbox-hiive not installed: skipping it (pip install mdptoolbox-hiive)")
    rows = [bench_size(n, args.sweeps, use_toolbox, args.setup_max_states) for n in args.sizes]
    table = markdown(rows)
    print(table)
    report = {
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "scipy": scipy.__version__,
        },
        "sweeps_timed": args.sweeps,
        "rows": rows,
        "markdown": table,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
