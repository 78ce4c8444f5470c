"""`rlplaybook` command line: parses, calls experiment/, prints. No logic lives here.

Bad input of any kind exits with status 2 and one line on stderr naming the bad value and
what is allowed; nothing is written before the input has been validated.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

from rlplaybook.core.config import describe, parse_set_args
from rlplaybook.core.errors import RLPlaybookError

TRAIN_EXAMPLE = "rlplaybook train ppo --env CartPole-v1 --steps 100000 --set lr=3e-4"


class OneLineParser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse prints usage + message; we want one line
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def field_table(cfg_cls: type, title: str) -> str:
    rows = describe(cfg_cls)
    width = max((len(r[0]) for r in rows), default=10)
    lines = [f"{title}:"]
    for name, tp, default, help_ in rows:
        lines.append(f"  {name:<{width}}  {tp:<18} default {default:<12} {help_}")
    return "\n".join(lines)


def train_epilog(argv: Sequence[str]) -> str:
    from rlplaybook.algos.registry import algorithm_names, get_algorithm
    from rlplaybook.experiment.extensions import extension_classes
    from rlplaybook.experiment.trainer import TrainerConfig

    parts = [field_table(TrainerConfig, "trainer fields (every algorithm; --set key=value)")]
    for key, ext in extension_classes().items():
        parts.append(field_table(ext.Config, f"{key} fields (every algorithm; --set key=value)"))
    named = [a for a in argv if a in algorithm_names()]
    if named:
        cls = get_algorithm(named[0])
        parts.append(field_table(cls.Config, f"{named[0]} fields (--set key=value)"))
    else:
        parts.append("algorithms: " + ", ".join(algorithm_names())
                     + "\n  `rlplaybook train ALGO --help` lists that algorithm's fields")
    parts.append(f"example: {TRAIN_EXAMPLE}")
    return "\n\n".join(parts)


def build_parser(argv: Sequence[str]) -> argparse.ArgumentParser:
    parser = OneLineParser(prog="rlplaybook", description="The reinforcement-learning playbook.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    raw = argparse.RawDescriptionHelpFormatter
    wants_help = "-h" in argv or "--help" in argv

    p = sub.add_parser("train", help="train an agent into a run directory", formatter_class=raw,
                       epilog=train_epilog(argv) if wants_help and argv[:1] == ["train"] else None)
    p.add_argument("algo", nargs="?", help="algorithm name (see `rlplaybook list algos`)")
    p.add_argument("--env", help="gymnasium env id (`rlplaybook list envs`), module:EnvId "
                   "(imports module first) or module:Class / module:factory (an Env subclass or "
                   "zero-argument factory); packages that register ids: --set env_imports=pkg")
    p.add_argument("--seed", type=int, help="seed (trainer field `seed`)")
    p.add_argument("--steps", type=int, help="env steps (trainer field `total_steps`)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field (repeatable)")
    p.add_argument("--config", help="YAML file of config fields")
    p.add_argument("--run-dir", help="where to write the run (default runs/ALGO-ENV-sSEED-TIME)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing run directory")
    p.add_argument("--resume", metavar="RUN_DIR", help="continue RUN_DIR from its last checkpoint")
    p.add_argument("--allow-config-change", action="store_true",
                   help="with --resume: accept a config.yaml edited since the checkpoint (recorded)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--ray-workers", type=int, metavar="W",
                   help="collect with W Ray env runners, n_envs/W envs each (trainer field "
                        "`ray_workers`; ppo, a2c, dqn, sac, td3)")
    p.add_argument("--ray-address", help="Ray cluster for --ray-workers (default: a local Ray)")
    p.add_argument("--dataset", metavar="ID",
                   help="learn offline from Minari dataset ID (trainer field `dataset`; bc, td3bc, iql, "
                        "cql, mopo, morel; --env defaults to the dataset's; --steps counts gradient steps)")
    p.add_argument("--init-from", metavar="RUN_DIR[:PART]",
                   help="warm start from RUN_DIR's weights, PART policy, critic, encoder or all (default); "
                        "spaces must match; an offline learner then fine-tunes online, replay seeded "
                        "with RUN_DIR's dataset (trainer field `init_from`)")

    p = sub.add_parser("collect", help="record a run's agent (or random actions) into a Minari dataset")
    p.add_argument("source", metavar="RUN_DIR|random", help="a run directory (its greedy policy) or 'random'")
    p.add_argument("--env", help="env id (random: required; a run: defaults to, and must be, the run's)")
    p.add_argument("--episodes", type=int, required=True, help="whole episodes to record")
    perturb = p.add_mutually_exclusive_group()
    perturb.add_argument("--noise", type=float, metavar="SIGMA",
                         help="Gaussian action noise, SIGMA x the action half-range (Box actions)")
    perturb.add_argument("--epsilon", type=float, metavar="E", help="a random action with probability E")
    p.add_argument("--out", required=True, metavar="NAMESPACE/NAME-v0",
                   help="dataset id, written under MINARI_DATASETS_PATH (default ~/.minari/datasets)")
    p.add_argument("--seed", type=int, default=0, help="episode i is reset with SEED + i (default 0)")
    p.add_argument("--checkpoint", help="a checkpoint file of RUN_DIR (default: the latest)")
    p.add_argument("--json", action="store_true")

    p = sub.add_parser("eval", help="reload a run's agent and evaluate it (greedy, or sampled as "
                       "the run's eval_deterministic says)")
    p.add_argument("run_dir")
    p.add_argument("--episodes", type=int, help="episodes (default: the run's eval_episodes)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--sampled", dest="deterministic", action="store_false", default=None,
                      help="actions sampled from the policy, seeded from the run's evaluation seed "
                           "(default: the run's eval_deterministic)")
    mode.add_argument("--greedy", dest="deterministic", action="store_true", default=None,
                      help="the greedy action (default: the run's eval_deterministic)")
    p.add_argument("--checkpoint", help="a checkpoint file (default: the latest)")
    p.add_argument("--video", nargs="?", const="", metavar="DIR",
                   help="also record evaluation episodes (greedy, or as --sampled says) to MP4 in DIR "
                        "(default RUN_DIR/videos/, which `rlplaybook report` embeds; needs the video extra)")
    p.add_argument("--video-episodes", type=int, default=1, metavar="N",
                   help="episodes to record with --video (default 1)")
    p.add_argument("--json", action="store_true")

    p = sub.add_parser("export", help="write a run's trained agent to one self-contained file")
    p.add_argument("run_dir")
    p.add_argument("--out", required=True, help="model file (rlplaybook.load reads it)")
    p.add_argument("--checkpoint", help="a checkpoint file (default: the latest)")

    p = sub.add_parser("solve", help="dynamic programming on an env that exposes P",
                       formatter_class=raw,
                       epilog=_solve_epilog() if wants_help and argv[:1] == ["solve"] else None)
    p.add_argument("method", help="value-iteration or policy-iteration")
    p.add_argument("--env", required=True)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--json", action="store_true")

    p = sub.add_parser("bandit", help="k-armed bandit testbed, averaged over runs",
                       formatter_class=raw,
                       epilog=_bandit_epilog() if wants_help and argv[:1] == ["bandit"] else None)
    p.add_argument("--agent", required=True)
    p.add_argument("--arms", type=int, default=10)
    p.add_argument("--runs", type=int, default=2000)
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--nonstationary", action="store_true", help="q* takes a random walk")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--out", help="plot file (default bandit-AGENT.png)")
    p.add_argument("--json", action="store_true", help="print average_reward and optimal_action")

    p = sub.add_parser("plot", help="learning curves of runs with a 95%% CI band")
    p.add_argument("run_dirs", nargs="+")
    p.add_argument("--out", help="PNG file (default RUN_DIR/curve.png)")
    p.add_argument("--key", help="metric to plot (default: the return)")
    p.add_argument("--x", default="steps", help="x axis: steps or episodes (default steps)")
    p.add_argument("--label")

    p = sub.add_parser("list", help="list algorithms, envs or presets")
    p.add_argument("what", nargs="?", default="algos", help="algos, envs or presets")

    p = sub.add_parser("probe", help="run an algorithm on every probe env, report pass/fail")
    p.add_argument("algo")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    _add_platform_parsers(sub)
    p = sub.add_parser("curves", help="success vs difficulty, held-out return, shaped share; option usage")
    p.add_argument("run_dir")
    p.add_argument("--out", help="PNG file (default RUN_DIR/curves.png)")
    return parser


def _add_platform_parsers(sub) -> None:
    p = sub.add_parser("sweep", help="seeds x a config grid, each trial a run directory")
    p.add_argument("algo")
    p.add_argument("--env", required=True)
    p.add_argument("--seeds", type=int, default=5, help="seeds per grid point (default 5)")
    p.add_argument("--seed-start", type=int, default=0, help="first seed (default 0)")
    p.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2",
                   help="values to sweep for a config field (repeatable; brackets keep commas)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a config field for every trial (repeatable)")
    p.add_argument("--config", help="YAML file of config fields for every trial")
    p.add_argument("--steps", type=int, help="env steps per trial")
    p.add_argument("--backend", default="local", help="local (process pool) or ray (default local)")
    p.add_argument("--address", help="Ray cluster address (default: start a local Ray)")
    p.add_argument("--workers", type=int, help="parallel trials (default: the cores)")
    p.add_argument("--cpus-per-trial", type=float, default=1.0, help="Ray CPUs per trial (default 1)")
    p.add_argument("--sweep-dir", help="where to write (default sweeps/ALGO-ENV-TIME); rerun to resume")
    p.add_argument("--json", action="store_true", help="print the manifest as JSON")

    p = sub.add_parser("compare", help="mean/CI/median/IQM table and plots over seeds and methods")
    p.add_argument("paths", nargs="+", metavar="RUN_OR_SWEEP")
    p.add_argument("--out", help="folder for curves.png, profile.png, compare.json")
    p.add_argument("--key", help="metric for the curves (default: the return)")
    p.add_argument("--metric", help="summary metric scored per run (default eval/return_mean)")
    p.add_argument("--x", default="steps", help="x axis: steps or wall (default steps)")
    p.add_argument("--json", action="store_true")

    p = sub.add_parser("report", help="write one self-contained HTML page about a run")
    p.add_argument("run_dir")
    p.add_argument("--out", help="HTML file (default RUN_DIR/report.html)")


def _solve_epilog() -> str:
    from rlplaybook.experiment.solve import SolveConfig

    return field_table(SolveConfig, "fields (--set key=value)")


def _bandit_epilog() -> str:
    from rlplaybook.tabular.bandits import BANDIT_AGENTS

    return "\n\n".join(field_table(cfg, f"agent {name!r} fields") for name, cfg in
                       BANDIT_AGENTS.items())


def cmd_train(args: argparse.Namespace) -> int:
    from rlplaybook.experiment import run

    sets = parse_set_args(args.set)
    if args.allow_config_change and not args.resume:
        raise RLPlaybookError("--allow-config-change goes with --resume RUN_DIR")
    if args.resume:
        if (args.algo or args.env or sets or args.config or args.seed is not None
                or args.ray_workers is not None or args.dataset or args.init_from):
            raise RLPlaybookError("--resume takes only --steps and --ray-address (the run's config.yaml "
                                  "holds the rest)")
        summary, run_dir = run.resume(args.resume, total_steps=args.steps,
                                      allow_config_change=args.allow_config_change,
                                      ray_address=args.ray_address)
    else:
        flags = {"seed": args.seed, "total_steps": args.steps, "ray_workers": args.ray_workers,
                 "dataset": args.dataset, "init_from": args.init_from}
        spec = run.resolve(args.algo, args.env, args.config, sets, flags)
        if args.ray_address and not spec.trainer.ray_workers:  # a cluster named: one runner at least
            spec = run.resolve(args.algo, args.env, args.config, sets, {**flags, "ray_workers": 1})
        summary, run_dir = run.train(spec, args.run_dir, overwrite=args.overwrite,
                                     ray_address=args.ray_address)
    _print_result({**summary, "run_dir": run_dir}, args.json)
    return 0


def cmd_collect(args: argparse.Namespace) -> int:
    from rlplaybook.offline.collect import collect

    result = collect(args.source, args.out, args.episodes, args.env, args.noise, args.epsilon, args.seed,
                     args.checkpoint)
    _print_result(result, args.json)
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    from rlplaybook.core.errors import ConfigError
    from rlplaybook.experiment.run import evaluate_run

    if args.video is None and args.video_episodes != 1:
        raise ConfigError("--video-episodes needs --video")
    video = {}
    if args.video is not None:  # first: an env that cannot render fails before the evaluation
        from rlplaybook.experiment.video import record_videos

        video = record_videos(args.run_dir, args.video or None, args.video_episodes, args.checkpoint,
                              deterministic=args.deterministic)
    result = evaluate_run(args.run_dir, args.episodes, args.checkpoint, deterministic=args.deterministic)
    _print_result({**result, **video}, args.json)
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from rlplaybook.experiment.export import export_run

    print(export_run(args.run_dir, args.out, args.checkpoint))
    return 0


def cmd_solve(args: argparse.Namespace) -> int:
    from rlplaybook.experiment.solve import solve

    result = solve(args.method, args.env, parse_set_args(args.set))
    if args.json:
        print(json.dumps(result))
    else:
        print(f"{args.method} on {args.env}: {result['iterations']} iterations")
        print("V      =", " ".join(f"{v:.3f}" for v in result["V"]))
        print("policy =", " ".join(str(a) for a in result["policy"]))
    return 0


def cmd_bandit(args: argparse.Namespace) -> int:
    from rlplaybook.experiment.solve import bandit

    result = bandit(args.agent, args.arms, args.runs, args.steps, args.seed,
                    args.nonstationary, parse_set_args(args.set),
                    None if args.json else (args.out or f"bandit-{args.agent}.png"))
    if args.json:
        print(json.dumps({k: result[k] for k in ("average_reward", "optimal_action")}))
    else:
        print(f"average reward (last 100 steps): {sum(result['average_reward'][-100:]) / 100:.4f}")
        print(f"optimal action (last 100 steps): {sum(result['optimal_action'][-100:]) / 100:.4f}")
        print(f"plot: {result['plot']}")
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    import os

    from rlplaybook.experiment.plots import plot_runs

    out = args.out or os.path.join(args.run_dirs[0], "curve.png")
    print(plot_runs(args.run_dirs, out, key=args.key, x=args.x, label=args.label))
    return 0


def cmd_list(args: argparse.Namespace) -> int:
    from rlplaybook.algos.registry import algorithm_names
    from rlplaybook.core.errors import ConfigError, unknown

    if args.what == "algos":
        print("\n".join(algorithm_names()))
    elif args.what == "envs":
        from rlplaybook.envs.make import register_envs
        from rlplaybook.envs.sources import listable_env_ids

        register_envs()  # ours; installed env packages (ale_py, minigrid, ...) are imported too
        print("\n".join(listable_env_ids()))
    elif args.what == "presets":
        from importlib import resources

        root = resources.files("rlplaybook.presets")
        for algo_dir in sorted(p for p in root.iterdir() if p.is_dir() and p.name != "__pycache__"):
            for f in sorted(algo_dir.iterdir()):
                if f.name.endswith(".yaml"):
                    print(f"{algo_dir.name}  {f.name[:-5].replace('__', '/')}")
    else:
        raise ConfigError(unknown("list topic", args.what, ["algos", "envs", "presets"]))
    return 0


def cmd_probe(args: argparse.Namespace) -> int:
    from rlplaybook.experiment.probe import run_probes

    results = run_probes(args.algo, seed=args.seed)
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        for r in results:
            mark = "PASS" if r["passed"] else "FAIL"
            print(f"{mark}  {r['probe']:<40} return {r['return']:.3f} (needs {r['criterion']})")
    return 0 if all(r["passed"] for r in results) else 1


def cmd_sweep(args: argparse.Namespace) -> int:
    from rlplaybook.experiment.sweep import parse_grid, sweep

    manifest = sweep(args.algo, args.env, args.seeds, parse_grid(args.grid), args.backend,
                     args.sweep_dir, args.workers, args.address, parse_set_args(args.set), args.steps,
                     args.config, args.seed_start, args.cpus_per_trial)
    counts: dict[str, int] = {}
    for t in manifest["trials"]:
        counts[t["status"]] = counts.get(t["status"], 0) + 1
    if args.json:
        print(json.dumps(manifest, indent=2))
    else:
        for t in manifest["trials"]:
            if t["status"] == "failed":
                print(f"FAILED  {t['name']}: {t.get('error', '')}")
        print(f"sweep {manifest['sweep_dir']}: " + ", ".join(f"{n} {k}" for k, n in sorted(counts.items())))
    return 1 if counts.get("failed") else 0


def cmd_compare(args: argparse.Namespace) -> int:
    from rlplaybook.experiment.compare import compare, format_table

    result = compare(args.paths, args.out, key=args.key, metric=args.metric, x=args.x)
    print(json.dumps(result, indent=2) if args.json else format_table(result))
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from rlplaybook.experiment.report import build_report

    print(build_report(args.run_dir, args.out))
    return 0


def cmd_curves(args: argparse.Namespace) -> int:
    import os

    from rlplaybook.experiment.plots import plot_playbook_curves

    print(plot_playbook_curves(args.run_dir, args.out or os.path.join(args.run_dir, "curves.png")))
    return 0


COMMANDS = {"train": cmd_train, "eval": cmd_eval, "solve": cmd_solve, "bandit": cmd_bandit,
            "plot": cmd_plot, "list": cmd_list, "probe": cmd_probe}
COMMANDS.update(sweep=cmd_sweep, compare=cmd_compare, report=cmd_report)
COMMANDS.update(curves=cmd_curves, export=cmd_export)
COMMANDS.update(collect=cmd_collect)


def _print_result(result: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(result, indent=2))
        return
    for key, value in result.items():
        print(f"{key:<24} {value:.6g}" if isinstance(value, float) else f"{key:<24} {value}")


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = build_parser(argv).parse_args(argv)
        return COMMANDS[args.command](args)
    except RLPlaybookError as exc:
        print(f"rlplaybook: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("rlplaybook: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
