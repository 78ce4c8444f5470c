"""`behaviour_kl`: the KL trust region to the behaviour policy of IQL and CQL
(offline/behaviour.py): pi_beta fitted by maximum likelihood, KL(pi || pi_beta) held at
epsilon by safe/'s Lagrange multiplier, its three metric keys, exact resume with it on, and
the one-line refusals."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch
from offline_datasets import EXPERT, MIXED

from rlplaybook.core.agent import Transition
from rlplaybook.core.config import apply_overrides
from rlplaybook.core.errors import ConfigError
from rlplaybook.experiment import run
from rlplaybook.offline.behaviour import BehaviourKL, gaussian_kl
from rlplaybook.offline.cql import CQL
from rlplaybook.offline.datasets import load_transitions
from rlplaybook.safe.lagrange import LagrangeMultiplier

QUIET = {
    "tensorboard": False,
    "progress": "off",
    "eval_episodes": 1,
    "hidden_sizes": (16,),
    "batch_size": 32,
    "log_every": 20,
}
WALL_CLOCK = {"time/wall_clock", "time/fps"}
KEYS = {"offline/behaviour_kl", "offline/behaviour_kl_multiplier"}


def rows(run_dir):
    with open(os.path.join(run_dir, "metrics.jsonl")) as fh:
        return [json.loads(line) for line in fh]


def test_gaussian_kl_is_the_closed_form_and_zero_on_itself():
    mean, log_std = torch.tensor([[0.3, -1.0]]), torch.tensor([[-0.5, 0.2]])
    assert float(gaussian_kl(mean, log_std, mean, log_std)) == pytest.approx(0.0, abs=1e-7)
    # one dimension by hand: log(s_b/s) + (s^2 + (m - m_b)^2) / (2 s_b^2) - 1/2
    kl = gaussian_kl(
        torch.tensor([[1.0]]), torch.tensor([[0.0]]), torch.tensor([[0.0]]), torch.tensor([[np.log(2.0)]])
    )
    assert float(kl) == pytest.approx(np.log(2.0) + 2.0 / 8.0 - 0.5, rel=1e-6)


@pytest.mark.parametrize(
    ("algo", "sets", "match"),
    [
        ("cql", {"behaviour_kl": -0.1}, r"'behaviour_kl': value -0\.1 is out of range \[0, inf\)"),
        (
            "iql",
            {"behaviour_kl": 0.1, "behaviour_kl_lr": 0.0},
            r"'behaviour_kl_lr': value 0\.0 is out of range \(0, inf\)",
        ),
        (
            "iql",
            {"behaviour_kl": 0.1, "behaviour_bc_lr": -1.0},
            r"'behaviour_bc_lr': value -1\.0 is out of range \(0, inf\)",
        ),
        (
            "cql",
            {"behaviour_kl": 0.1, "behaviour_bc_steps": 0},
            r"'behaviour_bc_steps': value 0 is out of range \[1, inf\)",
        ),
        ("td3bc", {"behaviour_kl": 0.1}, r"unknown config key \(from --set\) for td3bc 'behaviour_kl'"),
        ("bc", {"behaviour_kl": 0.1}, r"unknown config key \(from --set\) for bc 'behaviour_kl'"),
        ("mopo", {"behaviour_kl": 0.1}, r"unknown config key \(from --set\) for mopo 'behaviour_kl'"),
    ],
)
def test_bad_behaviour_kl_settings_are_one_line_config_errors(algo, sets, match, datasets):
    with pytest.raises(ConfigError, match=match) as err:
        run.resolve(
            algo, None, sets={**QUIET, "dataset": EXPERT, **sets}, flags={"seed": 0, "total_steps": 10}
        )
    assert "\n" not in str(err.value)


def test_only_the_learners_that_take_the_trust_region_list_its_fields():
    from rlplaybook.algos.registry import get_algorithm
    from rlplaybook.core.config import fields_of

    for name in ("iql", "cql"):
        assert {"behaviour_kl", "behaviour_kl_lr", "behaviour_bc_steps"} <= set(fields_of(get_algorithm(name).Config))
    for name in ("bc", "td3bc", "mopo", "morel"):
        assert not any(f.startswith("behaviour_") for f in fields_of(get_algorithm(name).Config)), name


def test_the_multiplier_is_safe_lagrange_multiplier():
    cfg = apply_overrides(CQL.Config(), {"behaviour_kl": 0.2, "hidden_sizes": (8,)})
    agent = CQL(cfg, *_spaces(), 1, 0)
    assert isinstance(agent.behaviour, BehaviourKL)
    assert type(agent.behaviour.multiplier) is LagrangeMultiplier
    assert agent.behaviour.multiplier.cost_limit == 0.2
    assert "behaviour" in agent.checkpointed
    assert CQL(apply_overrides(CQL.Config(), {"hidden_sizes": (8,)}), *_spaces(), 1, 0).behaviour is None


def _spaces():
    from gymnasium import spaces

    return spaces.Box(-8.0, 8.0, (3,), np.float32), spaces.Box(-2.0, 2.0, (1,), np.float32)


@pytest.mark.parametrize("algo", ["iql", "cql"])
def test_a_behaviour_kl_run_logs_its_keys_and_resumes_exactly(algo, datasets, tmp_path):
    sets = {
        **QUIET,
        "dataset": MIXED,
        "checkpoint_every": 60,
        "behaviour_kl": 0.1,
        "behaviour_bc_steps": 30,  # fitting ends before the checkpoint: both phases are resumed
        **({"n_actions": 2} if algo == "cql" else {}),
    }
    whole = run.resolve(algo, None, sets=sets, flags={"seed": 3, "total_steps": 120})
    _, whole_dir = run.train(whole, str(tmp_path / "whole"), console=False)
    half = run.resolve(algo, None, sets=sets, flags={"seed": 3, "total_steps": 60})
    _, half_dir = run.train(half, str(tmp_path / "half"), console=False)
    run.resume(half_dir, total_steps=120, console=False)

    updates = {r["time/steps"]: r for r in rows(whole_dir) if "optim/gradient_steps" in r}
    assert "offline/behaviour_bc_loss" in updates[20] and not KEYS & set(updates[20])
    for step in (40, 60, 80, 100, 120):  # pi_beta frozen: the KL and lambda, no more fitting
        assert KEYS <= set(updates[step]) and "offline/behaviour_bc_loss" not in updates[step]

    def strip(lines):
        return [
            {k: v for k, v in r.items() if k not in WALL_CLOCK and not k.startswith("event/")}
            for r in lines
            if not any(k.startswith("event/") for k in r)
            and not (r["time/steps"] == 60 and "eval/return_mean" in r)
        ]

    assert strip(rows(half_dir)) == strip(rows(whole_dir))


def test_the_multiplier_holds_the_kl_at_epsilon_where_unconstrained_cql_drifts(datasets):
    """CQL on the mixed Pendulum dataset, 32x32 nets, batch 64, 600 gradient steps, pi_beta
    fitted over the first 200, epsilon = 0.1 nats, behaviour_kl_lr = 0.1 (the default).
    Constrained: the logged KL averaged over the last 100 steps must lie within 25% of
    epsilon. Unconstrained (behaviour_kl = 0, the same seed and batches): its KL to the
    constrained run's frozen pi_beta, on 2,000 dataset states, must exceed 2 epsilon.
    Seeds 0, 1, 2, fixed before the first run. Measured (KL constrained, last 100 steps /
    unconstrained): seed 0: 0.090 / 0.48, seed 1: 0.082 / 0.50, seed 2: 0.110 / 0.31."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small nets: threads only add overhead (restored below)
    try:
        check_the_trust_region(load_transitions(MIXED))
    finally:
        torch.set_num_threads(threads)


def check_the_trust_region(data):
    eps, steps = 0.1, 600
    for seed in (0, 1, 2):

        def make(kl, seed=seed):
            torch.manual_seed(seed)
            cfg = apply_overrides(
                CQL.Config(),
                {
                    "hidden_sizes": (32, 32),
                    "batch_size": 64,
                    "log_every": 1,
                    "n_actions": 2,
                    "behaviour_kl": kl,
                    "behaviour_bc_steps": 200,
                },
            )
            return CQL(cfg, data.observation_space, data.action_space, 1, seed)

        held, free = make(eps), make(0.0)
        rng, kls = np.random.default_rng(seed), []
        for _ in range(steps):
            i = rng.integers(0, len(data), 64)
            batch = Transition(
                data.obs[i],
                data.actions[i],
                data.rewards[i],
                data.next_obs[i],
                data.terminated[i],
                data.truncated[i],
            )
            for agent in (held, free):
                agent.observe_rollout(batch)
                metrics = agent.update()
                if agent is held and "offline/behaviour_kl" in metrics:
                    kls.append(metrics["offline/behaviour_kl"])
        b = held.behaviour
        obs = torch.as_tensor(data.obs[:: max(1, len(data) // 2000)], dtype=torch.float32)
        with torch.no_grad():
            free_kl = float(gaussian_kl(*b.gaussian(free.actor, obs), *b.gaussian(b.pi_beta, obs)).mean())
        held_mean = float(np.mean(kls[-100:]))
        assert abs(held_mean - eps) <= 0.25 * eps, (seed, held_mean)
        assert free_kl > 2 * eps, (seed, free_kl)


def test_a_non_finite_kl_leaves_the_multiplier_as_it_was():
    cfg = apply_overrides(CQL.Config(), {"behaviour_kl": 0.2, "hidden_sizes": (8,), "behaviour_bc_steps": 1})
    b = CQL(cfg, *_spaces(), 1, 0).behaviour
    b.multiplier.value = 0.5
    nan = torch.full((4, 1), float("nan"))
    b.penalty(nan, torch.zeros(4, 1), torch.zeros(4, 3))
    assert b.multiplier.value == 0.5 and b.multiplier.updates == 0
