"""Fuzz the CLI: random `--set` values and random YAML configs for every kind of field, a few
hundred cases; each must exit 0 (trained) or 2 with one `rlplaybook: error:` line, never a
traceback. Cases are drawn from a fixed seed, so a failure reproduces by its case number.

Each case runs `cli.main` in a forked child (torch already imported, so a case costs
milliseconds to start) with a time limit: a legal but enormous setting (say n_epochs=10**6)
is allowed to be slow, and such cases are counted, not failed."""

import io
import json
import multiprocessing
import random
import traceback

import pytest
import yaml

from rlplaybook.cli import main
from rlplaybook.core.config import fields_of
from rlplaybook.experiment.extensions import extension_classes
from rlplaybook.experiment.trainer import TrainerConfig

CASES = 240
TIME_LIMIT = 20.0
TARGETS = [("ppo", "CartPole-v1"), ("a2c", "CartPole-v1"), ("reinforce", "CartPole-v1"),
           ("dqn", "CartPole-v1"), ("sac", "Pendulum-v1"), ("td3", "Pendulum-v1"),
           ("q-learning", "CliffWalking-v1"), ("ppo", "Pendulum-v1")]
VALUES = ["-1", "0", "1", "3", "0.5", "-0.5", "1e9", "2147483647", "1e300", "-1e300", "nan", "inf",
          "-inf", "", "null", "true", "no", "abc", "[]", "[1, 2]", "[-3]", "[0]", "{a: 1}", "{}",
          "'", "[", "1,2,3", "ppo", "~", "0x10", "1_000", " ", "\x00", "caf\u00e9", "*a", "&a 1",
          "!!python/object:os.system", "[[1]]", "{lr: 1}", "1e-8", "64", "tanh", "sync", "async"]
YAML_VALUES = [-1, 0, 1, 0.5, 1e300, float("nan"), float("inf"), None, True, "abc", [], [1, 2],
               [-3], {"a": 1}, {}, "1,2", [[1]], {"nested": {"deep": [1, {"x": None}]}}]
SAFE = ["--set", "progress=off", "--set", "tensorboard=false", "--set", "eval_episodes=1"]


def all_keys(algo):
    from rlplaybook.algos.registry import get_algorithm

    # ray_* fields start a Ray cluster (tens of seconds, and processes a killed case would
    # orphan); their ranges are checked by the same param() bounds as every other field
    keys = [k for k in fields_of(TrainerConfig) if not k.startswith("ray_")]
    keys += list(fields_of(get_algorithm(algo).Config))
    for ext in extension_classes().values():
        keys += list(fields_of(ext.Config))
    return sorted(keys) + ["no_such_key", "algo", "env", "LR", ""]


def make_case(number, folder):
    rng = random.Random(f"fuzz-{number}")
    algo, env = rng.choice(TARGETS)
    keys = all_keys(algo)
    args = ["train", algo, "--env", env, "--steps", str(rng.choice([1, 64, 200])),
            "--run-dir", f"{folder}/case{number}", *SAFE]
    for _ in range(rng.randint(1, 3)):
        args += ["--set", f"{rng.choice(keys)}={rng.choice(VALUES)}"]
    if rng.random() < 0.3:
        doc = {rng.choice(keys): rng.choice(YAML_VALUES) for _ in range(rng.randint(1, 3))}
        path = f"{folder}/case{number}.yaml"
        text = yaml.safe_dump(doc) if rng.random() < 0.8 else rng.choice(
            ["[1, 2]", "just text", "a: [", "{a: *x}", "--- !!binary AAAA", "\t: x", "a: 1\na: 2"])
        with open(path, "w", encoding="utf-8") as fh:
            fh.write(text)
        args += ["--config", path]
    return args


def _child(args, conn):
    import contextlib
    import sys

    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            code = main(args)
        conn.send({"code": code, "stderr": err.getvalue()})
    except BaseException:  # noqa: BLE001 - what escapes main is exactly what we look for
        conn.send({"code": None, "stderr": err.getvalue(), "traceback": traceback.format_exc()})
    finally:
        conn.close()
        sys.stdout.flush()


def run_case(args):
    ctx = multiprocessing.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(args, child))
    proc.start()
    child.close()
    if not parent.poll(TIME_LIMIT):
        proc.kill()
        proc.join()
        return {"code": "slow"}
    result = parent.recv()
    proc.join(timeout=30)
    return result


@pytest.mark.slow
def test_random_sets_and_configs_never_end_in_a_traceback(tmp_path):
    outcomes = {"trained": 0, "refused": 0, "slow": 0}
    failures = []
    for number in range(CASES):
        args = make_case(number, str(tmp_path))
        result = run_case(args)
        if result["code"] == "slow":
            outcomes["slow"] += 1
            continue
        lines = [line for line in result["stderr"].splitlines()
                 if line.strip() and not line.startswith(("ALERT ", "steps=", "rlplaybook: approximate"))]
        if result["code"] == 0:
            outcomes["trained"] += 1
        elif result["code"] == 2 and len(lines) == 1 and lines[0].startswith("rlplaybook: error: "):
            outcomes["refused"] += 1
        else:
            failures.append(f"case {number}: {json.dumps(args)}\n"
                            f"{result.get('traceback') or result['stderr']}")
    print(outcomes)
    assert not failures, f"{len(failures)} of {CASES} cases failed; first:\n" + "\n".join(failures[:3])
    # the fuzz reaches both sides: some cases train, most are refused, few are merely slow
    assert outcomes["trained"] >= 5 and outcomes["refused"] >= CASES // 2, outcomes
    assert outcomes["slow"] <= CASES // 20, outcomes
