"""The Python façade for the common case: train on any env, load the result, predict.

    import rlplaybook
    summary = rlplaybook.train("ppo", MyEnv, steps=50_000, run_dir="runs/my", seed=0, lr=3e-4)
    agent = rlplaybook.load("runs/my")
    action = agent.predict(obs)          # one observation in, one action out
    actions = agent.predict(batch)       # (N, ...) in, (N, ...) out

Everything here is `experiment.run` (resolve, train, resume, load_run) with the config
fields as keyword arguments; the run directory is an ordinary one, so `rlplaybook eval`
and `train --resume` work on it whenever its env can be rebuilt from config.yaml (an id,
`module:EnvId`, or an Env class / factory importable from a module; see envs/sources.py).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces

from rlplaybook.core.errors import ConfigError, EnvError


def train(algo: str, env: Any, steps: int | None = None, run_dir: str | None = None,
          seed: int | None = None, *, overwrite: bool = False, console: bool = True,
          config: str | None = None, **config_fields: Any) -> dict[str, Any]:
    """Train `algo` on `env` (an id string, an Env subclass, an Env instance or a zero-argument
    factory); returns the summary (summary.json's contents) plus `run_dir`.

    `config_fields` are any trainer, algorithm or extension fields (`lr=3e-4`, `n_envs=4`,
    `env_wrappers=[...]`), checked like `--set`; `config` is a YAML file of fields."""
    from rlplaybook.experiment import run

    spec = run.resolve(algo, env, config, config_fields, {"seed": seed, "total_steps": steps})
    summary, run_dir = run.train(spec, run_dir, overwrite=overwrite, console=console)
    return {**summary, "run_dir": run_dir}


def resume(run_dir: str, steps: int | None = None, *, env: Any = None, console: bool = True,
           allow_config_change: bool = False) -> dict[str, Any]:
    """Continue `run_dir` from its last checkpoint (to `steps` in total, if given). `env`: the
    Python object a Python-only run was trained on (see `load`)."""
    from rlplaybook.experiment import run

    if env is not None:
        run.bind_run_env(run_dir, env)
    summary, run_dir = run.resume(run_dir, total_steps=steps, console=console,
                                  allow_config_change=allow_config_change)
    return {**summary, "run_dir": run_dir}


def load(run_dir: str, *, env: Any = None, checkpoint: str | None = None) -> Policy:
    """The trained agent of `run_dir` (latest checkpoint, or `checkpoint`), ready to predict;
    `run_dir` may also be a file written by `rlplaybook export`.

    A run trained on a Python object that no other process can import (config.yaml's
    `env_python_only` says why) needs that object again: `load(run_dir, env=MyEnv)`."""
    import os

    from rlplaybook.experiment import run

    if os.path.isfile(run_dir):
        from rlplaybook.experiment.export import load_model

        spec, agent, model = load_model(run_dir, env)
        return Policy(spec, agent, int(model["steps"]), None)
    spec, agent, ckpt = run.load_run(run_dir, checkpoint, env)
    return Policy(spec, agent, int(ckpt.get("steps", 0)), run_dir)


class Policy:
    """A loaded agent: `predict` greedy actions, `make_env` an env like the run's, `evaluate`.

    `predict` takes observations as the run's envs produce them: after `drop_obs_keys`,
    `env_wrappers` and `frame_stack` (`make_env()` builds such an env)."""

    def __init__(self, spec: Any, agent: Any, steps: int, run_dir: str | None = None) -> None:
        from rlplaybook.experiment import run

        self.spec, self.agent, self.steps, self.run_dir = spec, agent, steps, run_dir
        from rlplaybook.envs.sources import TupleAsDict

        env = run.make_single_env(spec)
        try:
            self.observation_space, self.action_space = env.observation_space, env.action_space
            self._tuple_keys: list[str] | None = None  # the env's own obs is a Tuple (Blackjack)
            layer = env
            while hasattr(layer, "env"):
                if isinstance(layer, TupleAsDict):
                    self._tuple_keys = layer.keys
                layer = layer.env
        finally:
            env.close()
        self._started: int | None = None  # recurrent agents: batch size of the running memory
        self._rng = np.random.default_rng(spec.trainer.seed)  # predict(deterministic=False) draws

    def make_env(self, **make_kwargs: Any) -> Any:
        """One env as the run builds it (e.g. `render_mode="human"`)."""
        from rlplaybook.envs.make import make_env
        from rlplaybook.envs.sources import env_options

        t = self.spec.trainer
        return make_env(self.spec.env, **env_options(t), **make_kwargs)

    def reset(self) -> None:
        """Forget a recurrent agent's memory (the next `predict` starts new episodes)."""
        self._started = None

    def predict(self, obs: Any, deterministic: bool = True, episode_start: Any = None) -> Any:
        """Greedy action for one observation (returns one action: an int for Discrete), or
        actions for a batch with a leading axis (returns an array of them).

        Recurrent agents keep their memory between calls; pass `episode_start=True` (per
        row for a batch) where an episode begins, or call `reset()`. An env whose own
        observation is a Tuple may be given the tuple (of arrays, for a batch) too."""
        if self._tuple_keys is not None and isinstance(obs, tuple):
            obs = dict(zip(self._tuple_keys, obs))
        single = _is_single(self.observation_space, obs)
        batch = _batched(self.observation_space, obs, single)
        n = _batch_size(self.observation_space, batch)
        kwargs: dict[str, Any] = {}
        if getattr(self.agent, "recurrent", False):
            if episode_start is None:
                starts = np.full(n, self._started != n)
            else:
                starts = np.broadcast_to(np.asarray(episode_start, dtype=bool), (n,)).copy()
            self._started = n
            kwargs["episode_starts"] = starts
        if deterministic:
            actions = self.agent.act(batch, deterministic=True, **kwargs)
        else:  # the training act would move the loaded agent's normaliser and pending transition
            if not hasattr(self.agent, "act_sampled"):
                raise ConfigError(f"predict(deterministic=False) is not available for {self.spec.algo}: "
                                  "sampled actions are offered by ppo, a2c and reinforce")
            actions = self.agent.act_sampled(batch, self._rng, **kwargs)
        actions = np.asarray(actions)
        if not single:
            return actions
        if isinstance(self.action_space, spaces.Discrete):
            return int(actions[0])
        return actions[0]

    def evaluate(self, episodes: int | None = None, deterministic: bool | None = None) -> dict[str, Any]:
        """Evaluation on the run's evaluation seeds (what `rlplaybook eval` prints): greedy or
        sampled as `deterministic` says (None: the run's `eval_deterministic`)."""
        from rlplaybook.envs.sources import env_options
        from rlplaybook.experiment.evaluation import eval_seed, evaluate
        from rlplaybook.experiment.run import env_wrap

        t = self.spec.trainer
        result = evaluate(self.agent, self.spec.env, episodes or t.eval_episodes,
                          seed=eval_seed(t.seed), wrap=env_wrap(self.spec, False),
                          deterministic=t.eval_deterministic if deterministic is None else deterministic,
                          **env_options(t))
        result["time/steps"] = self.steps
        return result

    def __repr__(self) -> str:
        return (f"Policy({self.spec.algo} on {self.spec.env!r}, step {self.steps}, "
                f"obs {self.observation_space}, actions {self.action_space})")


def _shape_error(space: Any, shape: tuple, key: str | None = None) -> EnvError:
    where = f" key {key!r}" if key is not None else ""
    want = tuple(space.shape) if space.shape is not None else ()
    return EnvError(f"observation{where} of shape {shape} is neither one observation {want} nor a "
                    f"batch (N, {', '.join(map(str, want))}{',' if len(want) == 1 else ''}) of space {space}")


def _is_single(space: Any, obs: Any) -> bool:
    if isinstance(space, spaces.Dict):
        if not isinstance(obs, Mapping):
            raise EnvError(f"observation is a {type(obs).__name__}; this agent observes a Dict "
                           f"with keys {list(space.spaces)}")
        missing = [k for k in space.spaces if k not in obs]
        if missing:
            raise EnvError(f"observation has no key {missing[0]!r} (keys: {list(space.spaces)})")
        verdicts = {_is_single(sub, obs[k]) for k, sub in space.spaces.items()}
        if len(verdicts) != 1:
            raise EnvError("observation keys disagree on whether this is one observation or a batch")
        return verdicts.pop()
    shape = np.shape(obs)
    want = tuple(space.shape) if space.shape is not None else ()
    if shape == want:
        return True
    if shape[1:] == want and len(shape) == len(want) + 1:
        return False
    raise _shape_error(space, shape)


def _batched(space: Any, obs: Any, single: bool) -> Any:
    if isinstance(space, spaces.Dict):
        return {k: _batched(sub, obs[k], single) for k, sub in space.spaces.items()}
    arr = np.asarray(obs, dtype=space.dtype)
    return arr[None] if single else arr


def _batch_size(space: Any, batch: Any) -> int:
    if isinstance(space, spaces.Dict):
        return len(next(iter(batch.values())))
    return len(batch)
