"""`rlplaybook probe ALGO`: train briefly on every probe env the algorithm's spaces allow and
judge each from the greedy evaluation return and, for value probes, the agent's V(s).

An algorithm states its probe budget and settings in the class attribute `probe_settings`
(config overrides, `total_steps` included); agents that can estimate values expose
`predict_values(obs) -> np.ndarray`.
"""

from __future__ import annotations

import tempfile
from typing import Any

import numpy as np

from rlplaybook.algos.registry import get_algorithm
from rlplaybook.core.errors import EnvError
from rlplaybook.envs.probes import PROBES, judge_probe, probe_criterion, probe_env_id
from rlplaybook.experiment import run

DEFAULT_PROBE_STEPS = 5_000


def applicable_probes(algo: str) -> list[str]:
    """Probe names whose spaces the algorithm accepts (discrete and/or continuous)."""
    cls = get_algorithm(algo)
    names = []
    for name, spec in PROBES.items():
        env = spec.env_class(**spec.kwargs)
        try:
            cls.check_spaces(env.observation_space, env.action_space)
        except EnvError:
            continue
        finally:
            env.close()
        names.append(name)
    return names


def run_probe(algo: str, name: str, seed: int = 0, overrides: dict[str, Any] | None = None) -> dict:
    cls = get_algorithm(algo)
    settings = {"tensorboard": False, "progress": "off", "total_steps": DEFAULT_PROBE_STEPS,
                **getattr(cls, "probe_settings", {}), **(overrides or {})}
    spec = run.resolve(algo, probe_env_id(name), sets=settings, flags={"seed": seed})
    with tempfile.TemporaryDirectory(prefix="rlplaybook-probe-") as tmp:
        summary, run_dir = run.train(spec, tmp + "/run", console=False)
        _, agent, _ = run.load_run(run_dir)
    gamma = getattr(spec.agent, "gamma", 0.99)
    crit = probe_criterion(name, gamma)
    values = None
    if crit.value_targets and hasattr(agent, "predict_values"):
        obs = np.array([o for o, _ in crit.value_targets], dtype=np.float32)
        estimates = agent.predict_values(obs)
        values = {tuple(float(x) for x in o): float(v) for (o, _), v in zip(crit.value_targets, estimates)}
    passed, message = judge_probe(name, summary["eval/return_mean"], values, gamma)
    return {
        "probe": probe_env_id(name),
        "passed": passed,
        "return": summary["eval/return_mean"],
        "values": values,
        "criterion": PROBES[name].pass_criterion,
        "message": message,
        "steps": summary["time/steps"],
    }


def run_probes(algo: str, seed: int = 0) -> list[dict]:
    return [run_probe(algo, name, seed) for name in applicable_probes(algo)]
