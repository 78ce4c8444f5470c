"""The extension seam: a section's fields join the flat config namespace, and its env,
agent, callback and backend hooks reach a real run."""

from __future__ import annotations

import json
import sys
import types
from dataclasses import dataclass

import numpy as np
import pytest
import yaml

from rlplaybook.core.agent import AgentWrapper, Transition
from rlplaybook.core.config import param
from rlplaybook.core.errors import ConfigError
from rlplaybook.experiment import extensions, run
from rlplaybook.experiment.callbacks import Callback
from rlplaybook.experiment.extensions import Extension


@dataclass
class ToyConfig:
    toy_bonus: float = param(0.0, "added to every reward the agent sees (0: off)")


class ToyAgent(AgentWrapper):
    def __init__(self, agent, bonus):
        super().__init__(agent)
        self.bonus = bonus
        self.seen: list[float] = []

    def observe(self, t: Transition) -> None:
        shifted = Transition(t.obs, t.action, t.reward + self.bonus, t.next_obs,
                             t.terminated, t.truncated, t.infos)
        self.seen.extend(shifted.reward.tolist())
        super().observe(shifted)

    def state_dict(self):
        return {**super().state_dict(), "toy": {"n": len(self.seen)}}


class EpisodeCounter(Callback):
    def __init__(self):
        self.returns: list[float] = []

    def on_episodes(self, trainer, done, info, returns, lengths):
        assert len(returns) == int(done.sum()) == len(lengths)
        self.returns.extend(returns.tolist())


class Rows:
    def __init__(self):
        self.rows = []

    def write(self, metrics, step):
        self.rows.append((step, dict(metrics)))

    def close(self):
        pass


class ToyExtension(Extension):
    key = "toy"
    Config = ToyConfig
    last = None

    @classmethod
    def enabled(cls, config):
        return config.toy_bonus != 0.0

    def __init__(self, config, spec):
        super().__init__(config, spec)
        self.wrapped_envs: list[tuple[int, bool]] = []
        self.counter = EpisodeCounter()
        self.rows = Rows()
        ToyExtension.last = self

    def wrap_env(self, env, index, training):
        self.wrapped_envs.append((index, training))
        return env

    def wrap_agent(self, agent, obs_space, action_space):
        return ToyAgent(agent, self.config.toy_bonus)

    def callbacks(self):
        return [self.counter]

    def backends(self, run_dir):
        return [self.rows]


@pytest.fixture
def toy(monkeypatch):
    module = types.ModuleType("toy_extension_module")
    module.ToyExtension = ToyExtension
    monkeypatch.setitem(sys.modules, "toy_extension_module", module)
    monkeypatch.setitem(extensions.EXTENSIONS, "toy", "toy_extension_module:ToyExtension")
    ToyExtension.last = None
    return ToyExtension


def test_section_fields_resolve_and_round_trip(toy, tmp_path):
    spec = run.resolve("random", "CartPole-v1", sets={"toy_bonus": "0.5"})
    assert spec.sections["toy"].toy_bonus == 0.5
    assert spec.to_dict()["toy_bonus"] == 0.5
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(spec.to_dict()))
    again = run.resolve(config_file=str(path))
    assert again.sections["toy"].toy_bonus == 0.5


def test_unknown_key_still_names_section_fields(toy):
    with pytest.raises(ConfigError, match="toy_bonus"):
        run.resolve("random", "CartPole-v1", sets={"toy_bonu": 1.0})


def test_disabled_extension_is_not_built(toy, tmp_path):
    run.train(run.resolve("random", "CartPole-v1", flags={"total_steps": 50}),
              str(tmp_path / "r"), console=False)
    assert toy.last is None


def test_hooks_reach_a_real_run(toy, tmp_path):
    spec = run.resolve("random", "CartPole-v1", sets={"toy_bonus": 2.0, "n_envs": 2,
                                                      "eval_episodes": 2},
                       flags={"total_steps": 400})
    summary, run_dir = run.train(spec, str(tmp_path / "r"), console=False)
    ext = toy.last
    assert {(0, True), (1, True)} <= set(ext.wrapped_envs)  # every training env slot
    assert any(not training for _, training in ext.wrapped_envs)  # and the eval env
    assert ext.counter.returns and all(r >= 1 for r in ext.counter.returns)
    assert summary["episodes"] == len(ext.counter.returns)
    assert any("eval/return_mean" in row for _, row in ext.rows.rows)
    config = yaml.safe_load(open(f"{run_dir}/config.yaml"))
    assert config["toy_bonus"] == 2.0
    lines = [json.loads(x) for x in open(f"{run_dir}/metrics.jsonl")]
    assert lines  # the usual backends still run beside the extension's


def test_agent_wrapper_forwards_and_nests_state():
    class Inner:
        name = "inner"
        recurrent = True

        def act(self, obs, deterministic=False, episode_starts=None):
            return np.zeros(len(obs), dtype=np.int64) + (episode_starts is not None)

        def state_dict(self):
            return {"w": 1}

        def load_state_dict(self, s):
            self.loaded = s

    inner = Inner()
    wrapped = ToyAgent(inner, 1.0)
    assert wrapped.name == "inner" and wrapped.recurrent
    assert wrapped.act(np.zeros((3, 1)), True, episode_starts=np.ones(3, bool)).tolist() == [1, 1, 1]
    state = wrapped.state_dict()
    assert state == {"agent": {"w": 1}, "toy": {"n": 0}}
    wrapped.load_state_dict(state)
    assert inner.loaded == {"w": 1}
