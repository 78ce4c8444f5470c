"""The transition pipeline: shaping, bonus and Lagrangian penalty as ordered transforms of the
transition stream before `observe`, the reward streams agents declare, the one place the
cross-section checks live, and the pipeline's checkpoint state (resume, older layouts)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from gymnasium import spaces

from rlplaybook.algos.registry import algorithm_names, get_algorithm
from rlplaybook.core.agent import AgentWrapper, Transition, innermost
from rlplaybook.core.config import apply_overrides, validate
from rlplaybook.core.errors import ConfigError
from rlplaybook.core.streams import EXTRA_STREAMS, TransitionTransform, learned_streams, missing_stream
from rlplaybook.experiment import extensions, run
from rlplaybook.experiment.checkpoint import load_checkpoint, save_checkpoint
from rlplaybook.experiment.transitions import ORDER, TransitionPipeline, add_transform, unnest_legacy_state
from rlplaybook.explore.extension import BonusConfig
from rlplaybook.explore.param_noise import ParamNoiseAgent
from rlplaybook.explore.wrapper import BonusTransform
from rlplaybook.safe.lagrange import LagrangeMultiplier
from rlplaybook.safe.wrapper import LagrangianTransform
from rlplaybook.shaping.extension import ShapingConfig, ShapingTransform

SRC = Path(__file__).resolve().parents[2] / "src" / "rlplaybook"
QUIET = {"tensorboard": False, "progress": "off", "eval_episodes": 2}


class Recorder:
    name = "recorder"

    def __init__(self, metrics=None):
        self.seen: list[Transition] = []
        self.metrics = metrics

    def act(self, obs, deterministic=False):
        return np.zeros(len(obs), dtype=np.int64)

    def observe(self, t):
        self.seen.append(t)

    def update(self):
        return self.metrics

    def state_dict(self):
        return {"n": len(self.seen)}

    def load_state_dict(self, state):
        pass


class ConstantBonus:
    def __init__(self, value):
        self.value = value

    def reward(self, obs, action, next_obs):
        return np.full(len(obs), self.value)

    def metrics(self):
        return {}

    def state_dict(self):
        return {}

    def load_state_dict(self, state):
        pass


def bonus_config(**sets):
    return validate(apply_overrides(BonusConfig(), {"bonus": "count", **sets}))


def stages(lam=0.5, bonus=2.0, beta=0.25):
    """One transform of each kind, with numbers easy to follow by hand."""
    constraint = LagrangianTransform(LagrangeMultiplier(1.0, 0.1, init=lam), n_envs=2, episodes_per_update=10)
    exploration = BonusTransform(ConstantBonus(bonus), bonus_config(bonus_beta=beta), total_steps=100)
    shaping = ShapingTransform(lambda obs: np.asarray(obs, np.float64).reshape(-1), 0.5,
                               ShapingConfig(shaping="function", shaping_alpha=1.0, shaping_schedule="constant"),
                               total_steps=100)
    return constraint, exploration, shaping


def step(reward=(1.0, -1.0), cost=(1.0, 0.0), obs=(2.0, 4.0), nxt=(6.0, 8.0)):
    n = len(reward)
    return Transition(np.asarray(obs), np.zeros(n, np.int64), np.asarray(reward, np.float64), np.asarray(nxt),
                      np.zeros(n, bool), np.zeros(n, bool), {"cost": np.asarray(cost, np.float64)})


# ---- the order ------------------------------------------------------------------------------
def test_the_order_is_constraint_then_bonus_then_shaping_whatever_order_they_are_added_in():
    assert ORDER == ("constraint", "bonus", "shaping")
    for permutation in ([0, 1, 2], [2, 1, 0], [1, 2, 0]):
        built = stages()
        agent = Recorder()
        for i in permutation:
            agent = add_transform(agent, built[i])
        assert isinstance(agent, TransitionPipeline) and [t.key for t in agent.transforms] == list(ORDER)
        assert not isinstance(agent.agent, TransitionPipeline)  # one pipeline, not one per stage


def test_each_stage_sees_the_reward_the_stages_before_it_left():
    constraint, exploration, shaping = stages(lam=0.5, bonus=2.0, beta=0.25)
    inner = Recorder(metrics={"x/loss": 0.0})
    agent = TransitionPipeline(inner, [shaping, exploration, constraint])
    agent.observe(step())
    penalised = np.array([1.0 - 0.5 * 1.0, -1.0])  # r - lambda c
    mixed = penalised + 0.25 * 2.0  # + beta clip(r_int, 0, 5)
    shaped = 0.5 * np.array([6.0, 8.0]) - np.array([2.0, 4.0])  # gamma Phi(s') - Phi(s), alpha 1
    np.testing.assert_array_equal(inner.seen[-1].reward, mixed + shaped)  # bit for bit, in this order
    m = agent.update()
    assert m["reward/ext_mean"] == pytest.approx(penalised.mean())  # the bonus saw the penalised reward
    assert m["shaping/true_reward_mean"] == pytest.approx(mixed.mean())  # shaping saw the mixed one
    assert m["cost/rate"] == pytest.approx(0.5) and m["lagrange/lambda"] == pytest.approx(0.5)
    assert list(m)[:2] == ["x/loss", "shaping/alpha"]  # the agent's own metrics first, then each stage's


def test_streams_an_agent_learns_are_passed_apart_and_the_reward_is_left_alone():
    constraint = LagrangianTransform(LagrangeMultiplier(1.0, 0.1, init=0.5), 2, 10, separate=True)
    exploration = BonusTransform(ConstantBonus(2.0), bonus_config(bonus_beta=0.25), 100, separate=True)
    inner = Recorder()
    TransitionPipeline(inner, [exploration, constraint]).observe(step())
    t = inner.seen[-1]
    np.testing.assert_array_equal(t.reward, [1.0, -1.0])
    np.testing.assert_array_equal(t.reward_int, [0.5, 0.5])
    np.testing.assert_array_equal(t.cost, [1.0, 0.0])


def test_no_metrics_are_reported_between_the_agents_updates():
    constraint, exploration, shaping = stages()
    agent = TransitionPipeline(Recorder(metrics=None), [constraint, exploration, shaping])
    agent.observe(step())
    assert agent.update() is None
    assert exploration.sums[2] == 2  # kept for the next update that reports


def test_every_transform_declares_its_key_in_the_order_and_the_fields_it_changes():
    fields = {"reward", *EXTRA_STREAMS}
    for stage in stages():
        assert isinstance(stage, TransitionTransform)
        assert stage.key in ORDER and stage.changes <= fields
    with pytest.raises(ValueError, match="already has"):
        TransitionPipeline(Recorder(), [stages()[0], stages()[0]])


# ---- a real run's agent -----------------------------------------------------------------------
ALL = {"shaping": "value", "bonus": "count", "cost_limit": 0.5, "param_noise": True, "n_envs": 2,
       "n_steps": 32, "batch_size": 32, "n_epochs": 1}


def test_a_run_gets_one_outermost_pipeline_in_order_with_other_wrappers_inside(monkeypatch):
    spec = run.resolve("ppo", "rlplaybook/Hazard-v0", sets={**ALL, **QUIET}, flags={"total_steps": 128})
    agent = run.build_agent(spec)
    assert isinstance(agent, TransitionPipeline) and [t.key for t in agent.transforms] == list(ORDER)
    assert isinstance(agent.agent, ParamNoiseAgent)  # acting noise is not a transform: inside
    assert not any(isinstance(a, TransitionPipeline) for a in chain(agent.agent))
    # the extensions' own order does not decide the pipeline's
    monkeypatch.setattr(extensions, "EXTENSIONS", dict(reversed(list(extensions.EXTENSIONS.items()))))
    again = run.build_agent(spec)
    assert [t.key for t in again.transforms] == list(ORDER) and isinstance(again.agent, ParamNoiseAgent)


def chain(agent):
    while isinstance(agent, AgentWrapper):
        yield agent
        agent = agent.agent


def test_an_agent_that_learns_a_stream_gets_it_and_holds_the_multiplier():
    spec = run.resolve("ppo", "rlplaybook/Hazard-v0",
                       sets={"bonus": "count", "int_value_head": True, "cost_limit": 0.5, "cost_critic": True,
                             **QUIET}, flags={"total_steps": 128})
    agent = run.build_agent(spec)
    constraint, exploration = agent.transforms
    assert learned_streams(innermost(agent)) == {"reward", "reward_int", "cost"}
    assert constraint.separate and exploration.separate
    assert innermost(agent).multiplier is constraint.multiplier
    plain = run.build_agent(run.resolve("ppo", "rlplaybook/Hazard-v0", sets={"bonus": "count", "cost_limit": 0.5,
                                                                             **QUIET}))
    assert not any(stage.separate for stage in plain.transforms)  # folded into the reward


# ---- declarations and the one place of the cross-section checks ----------------------------------
def test_algorithms_declare_the_streams_they_learn_and_their_switches_turn_them_on():
    declared = {name: get_algorithm(name).reward_streams for name in ("ppo", "sac", "mbpo")}
    assert declared == {"ppo": {"reward", "reward_int", "cost"}, "sac": {"reward", "cost"}, "mbpo": {"reward"}}
    for name in algorithm_names():  # every algorithm learns the reward; extra streams only by declaration
        cls = get_algorithm(name)
        assert learned_streams(cls, cls.Config()) == {"reward"}
        assert set(getattr(cls, "reward_streams", {"reward"})) <= {"reward", *EXTRA_STREAMS}
        assert not hasattr(cls, "check_run")  # cross-section checks live in check_streams alone
    on = SimpleNamespace(int_value_head=True, cost_critic=True)
    assert learned_streams(get_algorithm("ppo"), on) == {"reward", "reward_int", "cost"}
    assert learned_streams(get_algorithm("sac"), on) == {"reward", "cost"}


@pytest.mark.parametrize("algo, env, sets, message", [
    ("ppo", "rlplaybook/DeepSea-v0", {"int_value_head": True}, missing_stream("reward_int")),
    ("ppo", "rlplaybook/DeepSea-v0", {"int_value_head": True, "visit_heatmap": True}, missing_stream("reward_int")),
    ("ppo", "rlplaybook/Hazard-v0", {"cost_critic": True}, missing_stream("cost")),
    ("ppo", "rlplaybook/Hazard-v0", {"cost_critic": True, "bonus": "count"}, missing_stream("cost")),
    ("sac", "rlplaybook/PointHazard-v0", {"cost_critic": True}, missing_stream("cost")),
    ("mbpo", "rlplaybook/PointHazard-v0", {"cost_critic": True}, "cost_critic=true is supported by sac, not mbpo"),
    ("mbpo", "rlplaybook/PointHazard-v0", {"cost_critic": True, "cost_limit": 1.0},
     "cost_critic=true is supported by sac, not mbpo"),
])
def test_cross_section_requirements_are_refused_at_resolve(algo, env, sets, message):
    with pytest.raises(ConfigError) as err:
        run.resolve(algo, env, sets=sets)
    assert message in str(err.value) and "\n" not in str(err.value)


def test_satisfied_requirements_resolve():
    run.resolve("ppo", "rlplaybook/Hazard-v0", sets={"int_value_head": True, "bonus": "rnd",
                                                     "cost_critic": True, "cost_limit": 1.0})
    run.resolve("sac", "rlplaybook/PointHazard-v0", sets={"cost_critic": True, "cost_limit": 1.0})


def test_an_agent_built_without_resolve_says_the_same_as_resolve():
    ppo, sac, mbpo = (get_algorithm(name) for name in ("ppo", "sac", "mbpo"))
    box = spaces.Box(-1.0, 1.0, (2,), np.float32)
    t = Transition(np.zeros((1, 2), np.float32), np.zeros((1, 2), np.float32), np.zeros(1), np.zeros((1, 2), np.float32),
                   np.zeros(1, bool), np.zeros(1, bool), {})
    agent = sac(validate(apply_overrides(sac.Config(), {"cost_critic": True})), box, box, 1, 0)
    with pytest.raises(ConfigError) as err:
        agent.observe(t)
    assert str(err.value) == missing_stream("cost")
    with pytest.raises(ConfigError, match="is supported by sac, not mbpo"):
        mbpo(validate(apply_overrides(mbpo.Config(), {"cost_critic": True})), box, box, 1, 0)
    heads = ppo(validate(apply_overrides(ppo.Config(), {"int_value_head": True})), box, spaces.Discrete(2), 1, 0)
    obs = np.zeros((1, 2), np.float32)
    with pytest.raises(ConfigError) as err:
        heads.observe(Transition(obs, heads.act(obs), np.zeros(1), obs, np.zeros(1, bool), np.zeros(1, bool), {}))
    assert str(err.value) == missing_stream("reward_int")


@pytest.mark.parametrize("fragment", ["a cost limit (set cost_limit", "an intrinsic bonus (allowed",
                                      "is supported by"])
def test_each_refusal_is_spelled_once_in_the_library(fragment):
    hits = [str(p.relative_to(SRC)) for p in sorted(SRC.rglob("*.py"))
            for _ in range(p.read_text(encoding="utf-8").count(fragment))]
    assert hits == ["core/streams.py"]  # the algorithms and the resolve-time check import it from there


# ---- checkpoints -----------------------------------------------------------------------------------
def feed(agent, steps, rng):
    out = []
    for i in range(steps):
        done = rng.random(2) < 0.3
        t = step(reward=rng.normal(size=2), cost=rng.integers(0, 2, 2).astype(float),
                 obs=rng.integers(0, 5, 2).astype(float), nxt=rng.integers(0, 5, 2).astype(float))
        cost = t.infos["cost"]  # SAME_STEP autoreset: an ended episode's last cost is in final_info
        infos = {"cost": np.where(done, 0.0, cost), "final_info": {"cost": np.where(done, cost, 0.0), "_cost": done}}
        agent.observe(Transition(t.obs, t.action, t.reward, t.next_obs, done, np.zeros(2, bool), infos))
        out.append(agent.agent.seen[-1].reward.copy())
        if i % 5 == 4:
            agent.agent.metrics = {"x/loss": float(i)}
            out.append(agent.update())
    return out


def test_a_pipeline_restored_mid_episode_continues_exactly(tmp_path):
    def build():
        constraint, exploration, shaping = stages()
        constraint.episodes_per_update = 3
        return TransitionPipeline(Recorder(), [constraint, exploration, shaping])

    rng = np.random.default_rng(0)
    reference = build()
    feed(reference, 12, rng)
    save_checkpoint(str(tmp_path / "c.pt"), {"agent": reference.state_dict()})  # as the Trainer saves it
    state = rng.bit_generator.state
    expected = feed(reference, 20, rng)

    restored = build()
    restored.load_state_dict(load_checkpoint(str(tmp_path / "c.pt"))["agent"])
    rng.bit_generator.state = state
    got = feed(restored, 20, rng)
    assert len(got) == len(expected)
    for a, b in zip(got, expected):
        if isinstance(a, dict):
            assert a == b
        else:
            np.testing.assert_array_equal(a, b)


def test_a_checkpoint_from_before_the_pipeline_loads():
    legacy = {"agent": {"agent": {"agent": {"agent": {"n": 3}, "shaping": {"steps": 7}},
                                  "exploration": {"env_steps": 5}},
                        "param_noise": {"sigma": 0.2}},
              "constraint": {"pending": [1.0]}}
    assert unnest_legacy_state(legacy) == {
        "agent": {"agent": {"n": 3}, "param_noise": {"sigma": 0.2}},
        "constraint": {"pending": [1.0]}, "bonus": {"env_steps": 5}, "shaping": {"steps": 7}}
    constraint, exploration, shaping = stages()
    agent = TransitionPipeline(Recorder(), [constraint, exploration, shaping])
    agent.load_state_dict({"agent": {"agent": {"agent": {"n": 3}, "shaping": {"steps": 7}},
                                     "exploration": {"env_steps": 5, "bonus": {}}},
                           "constraint": {"pending": [1.0], "multiplier": {"value": 0.25, "updates": 2}}})
    assert (shaping.steps, exploration.env_steps, constraint.pending) == (7, 5, [1.0])
    assert constraint.lam == 0.25


@pytest.mark.slow
def test_a_run_with_every_transform_resumes_exactly(tmp_path):
    """Shaping, a count bonus, the constraint and parameter noise: a run resumed from a
    checkpoint taken mid-rollout ends as the uninterrupted one (the same as SIGKILL after it)."""
    sets = {**ALL, **QUIET, "checkpoint_every": 200, "keep_checkpoints": 5, "eval_every": 256,
            "lagrange_episodes": 1, "seed": 4}
    spec = run.resolve("ppo", "rlplaybook/Hazard-v0", sets=sets, flags={"total_steps": 512})
    _, reference = run.train(spec, str(tmp_path / "reference"), console=False)
    _, killed = run.train(spec, str(tmp_path / "killed"), console=False)
    os.remove(os.path.join(killed, "checkpoints", "final.pt"))
    os.remove(os.path.join(killed, "summary.json"))
    assert "step_000000000400.pt" in os.listdir(os.path.join(killed, "checkpoints"))  # mid-rollout
    run.resume(killed, console=False)

    def rows(path):
        lines = [json.loads(x) for x in open(os.path.join(path, "metrics.jsonl"))]
        return [{k: v for k, v in r.items() if k not in ("time/wall_clock", "time/fps")} for r in lines]

    assert rows(killed) == rows(reference)
    a = torch.load(os.path.join(reference, "checkpoints", "final.pt"), weights_only=True)["agent"]
    b = torch.load(os.path.join(killed, "checkpoints", "final.pt"), weights_only=True)["agent"]
    flat_a, flat_b = {}, {}
    flatten(a, flat_a)
    flatten(b, flat_b)
    assert flat_a.keys() == flat_b.keys()
    for key, value in flat_a.items():
        if isinstance(value, torch.Tensor):
            torch.testing.assert_close(value, flat_b[key], rtol=0, atol=0, msg=key)
        else:
            assert value == flat_b[key], key


def flatten(x, out, path=""):
    if isinstance(x, dict):
        for k, v in x.items():
            flatten(v, out, f"{path}/{k}")
    elif isinstance(x, (list, tuple)):
        for i, v in enumerate(x):
            flatten(v, out, f"{path}[{i}]")
    else:
        out[path] = x
