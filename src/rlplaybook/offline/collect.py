"""`rlplaybook collect`: record a trained agent (a run directory) or uniformly random actions
into a Minari dataset, optionally perturbed: Gaussian noise of `noise` x the action
half-range on Box actions, or a random action with probability `epsilon` (any space).
The recipes of docs/offline.md build the standard family (random, medium, expert,
medium-replay, medium-expert) from these.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import numpy as np
from gymnasium import spaces

from rlplaybook.core.errors import ConfigError
from rlplaybook.offline.datasets import Episode, check_dataset_id, dataset_path, write_dataset


def record_episodes(
    env: Any,
    act: Callable[[np.ndarray], np.ndarray],
    episodes: int,
    seed: int,
    noise: float = 0.0,
    epsilon: float = 0.0,
) -> list[Episode]:
    """`episodes` whole episodes of `act` (one observation -> one action) in `env`, episode i
    reset with seed + i; noise / epsilon perturb the actions as the module says."""
    rng = np.random.default_rng(seed)
    space = env.action_space
    space.seed(seed)
    box = isinstance(space, spaces.Box)
    half = (space.high - space.low) / 2.0 if box else None
    out = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        observations, actions, rewards, terms, truncs = [obs], [], [], [], []
        done = False
        while not done:
            if epsilon and rng.random() < epsilon:
                action = space.sample()
            else:
                action = np.asarray(act(obs))
                if box and noise:
                    action = np.clip(
                        action + noise * half * rng.standard_normal(action.shape), space.low, space.high
                    ).astype(space.dtype)
            obs, reward, terminated, truncated, _ = env.step(action)
            observations.append(obs)
            actions.append(action)
            rewards.append(float(reward))
            terms.append(bool(terminated))
            truncs.append(bool(truncated))
            done = terminated or truncated
        out.append(
            Episode(
                np.asarray(observations),
                np.asarray(actions),
                np.asarray(rewards),
                np.asarray(terms),
                np.asarray(truncs),
                seed=seed + i,
            )
        )
    return out


def collect(
    source: str,
    out: str,
    episodes: int,
    env_id: str | None = None,
    noise: float | None = None,
    epsilon: float | None = None,
    seed: int = 0,
    checkpoint: str | None = None,
) -> dict[str, Any]:
    """Record `episodes` episodes of `source` ('random' or a run directory: its greedy policy)
    into dataset `out`; returns what was written."""
    from rlplaybook.envs.make import make_env

    check_dataset_id(out)
    if episodes < 1:
        raise ConfigError(f"--episodes {episodes}: at least 1 episode is needed")
    if noise is not None and epsilon is not None:
        raise ConfigError("--noise and --epsilon perturb the actions two ways; pass one of them")
    for name, value, high in (("noise", noise, None), ("epsilon", epsilon, 1.0)):
        if value is not None and (value < 0 or (high is not None and value > high)):
            raise ConfigError(f"--{name} {value}: allowed {'[0, 1]' if high else '>= 0'}")
    if os.path.exists(dataset_path(out)):  # before a long recording, not after it
        raise ConfigError(
            f"dataset {out!r} already exists at {dataset_path(out)}; datasets are immutable: "
            "use another name or version (-v1, ...), or delete that folder"
        )
    if source == "random":
        if not env_id:
            raise ConfigError("collect random needs --env ENV_ID")
        env = make_env(env_id)
        space = env.action_space
        space.seed(seed)
        act, algorithm = (lambda _obs: space.sample()), "random"
    else:
        from rlplaybook.envs.sources import env_options
        from rlplaybook.experiment.run import load_run

        spec, agent, _ = load_run(source, checkpoint)
        if env_id and env_id != spec.env:
            raise ConfigError(
                f"--env {env_id!r}: run {source!r} was trained on {spec.env!r}; record it "
                "there (leave --env out)"
            )
        env_id = spec.env
        env = make_env(env_id, **env_options(spec.trainer))
        act, algorithm = (lambda obs: agent.act(obs[None], deterministic=True)[0]), spec.algo
    if noise and not isinstance(env.action_space, spaces.Box):
        env.close()
        raise ConfigError(f"--noise needs Box actions, {env_id} has {env.action_space}; use --epsilon")
    try:
        eps = record_episodes(env, act, episodes, seed, noise or 0.0, epsilon or 0.0)
        perturbed = f", noise {noise}" if noise else f", epsilon {epsilon}" if epsilon else ""
        path = write_dataset(
            out,
            eps,
            env_id,
            env.observation_space,
            env.action_space,
            algorithm,
            f"rlplaybook collect {source} --episodes {episodes}{perturbed} --seed {seed}",
        )
    finally:
        env.close()
    returns = np.array([float(np.sum(ep.rewards)) for ep in eps])
    return {
        "dataset": out,
        "path": path,
        "episodes": len(eps),
        "steps": int(sum(len(ep) for ep in eps)),
        "return_mean": float(returns.mean()),
        "return_std": float(returns.std()),
    }


def merge_datasets(sources: list[str], out: str) -> dict[str, Any]:
    """Dataset `out` holding every episode of `sources` in order (D4RL's medium-expert is
    medium + expert); the sources must share their env and spaces."""
    from rlplaybook.offline.datasets import read_episodes

    episodes, first = [], None
    for source in sources:
        eps, dataset = read_episodes(source)
        spec = dataset.spec.env_spec
        here = (spec.id if spec is not None else None, dataset.observation_space, dataset.action_space)
        if first is not None and here != first:
            raise ConfigError(
                f"dataset {source!r} (env {here[0]}, {here[1]} -> {here[2]}) does not match "
                f"{sources[0]!r} (env {first[0]}, {first[1]} -> {first[2]}); merge datasets of one env"
            )
        first = first or here
        episodes += eps
    assert first is not None, "no sources"
    path = write_dataset(out, episodes, str(first[0]), first[1], first[2], "merged", " + ".join(sources))
    returns = np.array([float(np.sum(ep.rewards)) for ep in episodes])
    return {
        "dataset": out,
        "path": path,
        "episodes": len(episodes),
        "steps": int(sum(len(e) for e in episodes)),
        "return_mean": float(returns.mean()),
        "return_std": float(returns.std()),
    }


def replay_episodes(buffer: Any) -> list[Episode]:
    """A replay buffer's contents (buffers/replay.py: time-major rows per env) as episodes,
    oldest first per env: split where a transition ended an episode; the newest, still
    running, one ends truncated (collection stopped), and a ring that wrapped starts its
    oldest episode part-way through."""
    rows = buffer.rows if buffer.full else buffer.pos
    if rows == 0:
        return []
    order = (np.arange(rows) + (buffer.pos if buffer.full else 0)) % buffer.rows
    episodes = []
    for env in range(buffer.n_envs):
        obs, next_obs = buffer.obs[order, env], buffer.next_obs[order, env]
        actions, rewards = buffer.actions[order, env], buffer.rewards[order, env]
        terminated, dones = buffer.terminated[order, env], buffer.dones[order, env]
        ends = [*np.flatnonzero(dones).tolist(), rows - 1]
        start = 0
        for end in sorted(set(ends)):
            if end < start:
                continue
            steps = slice(start, end + 1)
            truncations = ~terminated[steps]
            truncations[:-1] = False
            terms = terminated[steps].copy()
            terms[:-1] = False
            episodes.append(
                Episode(
                    np.concatenate([obs[steps], next_obs[end : end + 1]]),
                    actions[steps],
                    rewards[steps].astype(np.float64),
                    terms,
                    truncations,
                )
            )
            start = end + 1
    return episodes


def save_replay(
    agent: Any, dataset_id: str, env_id: str, observation_space: Any, action_space: Any, algo: str
) -> dict[str, Any]:
    """Write an off-policy agent's whole replay as dataset `dataset_id` (actions in env units)."""
    buffer = agent.buffer
    episodes = replay_episodes(buffer)
    if isinstance(action_space, spaces.Box) and hasattr(agent, "box"):  # the replay holds [-1, 1]
        for ep in episodes:
            ep.actions = agent.box.to_env(ep.actions)
    path = write_dataset(
        dataset_id,
        episodes,
        env_id,
        observation_space,
        action_space,
        algo,
        f"the replay of an rlplaybook {algo} run ({buffer.size} transitions)",
    )
    return {
        "offline/replay_dataset": dataset_id,
        "offline/replay_path": path,
        "offline/replay_episodes": len(episodes),
    }


def replay_dataset_id(spec: Any) -> str | None:
    """The dataset a run with record_replay=true writes (None: it does not)."""
    if not getattr(spec.agent, "record_replay", False):
        return None
    env = spec.env.replace("/", "-").replace(":", "-")
    default = f"rlplaybook-replay/{spec.algo}-{env}-s{spec.trainer.seed}-v0"
    return spec.agent.record_replay_id or default


def check_record_replay(spec: Any) -> None:
    """Before the run: the id is well formed and free (the dataset is written at its end)."""
    dataset_id = replay_dataset_id(spec)
    if dataset_id is None:
        return
    try:
        check_dataset_id(dataset_id)
    except ConfigError as exc:
        raise ConfigError(f"record_replay_id: {exc}") from None
    if os.path.exists(dataset_path(dataset_id)):
        raise ConfigError(
            f"record_replay: dataset {dataset_id!r} already exists at {dataset_path(dataset_id)}; "
            "set record_replay_id to another name or version"
        )
