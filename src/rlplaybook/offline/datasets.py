"""Minari datasets (the Farama format: `namespace/name-vN` ids under a local root), read and
written from the local root only: MINARI_DATASETS_PATH, else ~/.minari/datasets. Nothing is
ever downloaded.

Every dataset is checked when it is written and when it is loaded (`check_episodes`): the
spaces fit the env, every row is finite, no episode is empty, and each episode ends with
exactly one terminated or truncated step, its last. A bad dataset is one ConfigError line
naming the episode, the step and the value. A write goes to a temporary root first and is
moved into place whole, so a failure leaves no half-written dataset behind.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import tempfile
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from rlplaybook.core.errors import ConfigError, unknown

# Minari's own id grammar (minari.dataset.minari_dataset.DATASET_ID_RE), ASCII and with the
# version required: checked before any episode is collected, so minari's write never refuses it
ID_PATTERN = re.compile(r"^(?:[-_A-Za-z0-9][-_A-Za-z0-9/]*[-_A-Za-z0-9]/)?[-_A-Za-z0-9]+-v\d+$")
ID_FORM = ("namespace/name-v0 (letters, digits, '_' and '-'; a namespace of at least 2 characters; "
           "ending in -v<version>)")
MAX_SHOWN = 30


@dataclass
class Episode:
    """One episode as Minari stores it: T+1 observations (the last is the final state), T
    actions, rewards and flags."""

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminations: np.ndarray
    truncations: np.ndarray
    seed: int | None = None

    def __len__(self) -> int:
        return len(self.rewards)


@dataclass
class TransitionSet:
    """A dataset flattened to transitions (what offline learners sample from)."""

    dataset_id: str
    env_id: str | None
    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    episode_returns: np.ndarray

    def __len__(self) -> int:
        return len(self.rewards)

    def summary(self) -> dict[str, Any]:
        return {
            "offline/dataset": self.dataset_id,
            "offline/dataset_transitions": len(self),
            "offline/dataset_episodes": len(self.episode_returns),
            "offline/dataset_return_mean": float(self.episode_returns.mean()),
        }


# ---- the local root ----------------------------------------------------------------------
def dataset_root() -> str:
    return os.environ.get("MINARI_DATASETS_PATH") or os.path.join(
        os.path.expanduser("~"), ".minari", "datasets"
    )


def _minari():
    try:
        import minari
    except ImportError:
        raise ConfigError(
            "offline datasets need the minari package: pip install 'rlplaybook[offline]'"
        ) from None
    return minari


def local_dataset_ids() -> list[str]:
    """Every dataset under the local root (a folder holding data/metadata.json)."""
    root, found = dataset_root(), []
    if not os.path.isdir(root):
        return found
    for folder, dirs, _files in os.walk(root):
        dirs[:] = [d for d in dirs if not d.startswith(".")]  # our temporary roots
        if os.path.isfile(os.path.join(folder, "data", "metadata.json")):
            found.append(os.path.relpath(folder, root).replace(os.sep, "/"))
            dirs[:] = []
    return sorted(found)


def check_dataset_id(dataset_id: str) -> None:
    if not isinstance(dataset_id, str) or not ID_PATTERN.match(dataset_id) or ".." in dataset_id:
        raise ConfigError(f"dataset id {dataset_id!r} is not of the form {ID_FORM}")


def dataset_path(dataset_id: str) -> str:
    return os.path.join(dataset_root(), *dataset_id.split("/"))


def require_dataset(dataset_id: str) -> str:
    """The dataset's folder; a malformed or unknown id is a ConfigError listing the local ones."""
    check_dataset_id(dataset_id)
    path = dataset_path(dataset_id)
    if not os.path.isfile(os.path.join(path, "data", "metadata.json")):
        raise ConfigError(
            unknown("dataset", dataset_id, local_dataset_ids() or ["(none)"], MAX_SHOWN)
            + f" under the local root {dataset_root()} (MINARI_DATASETS_PATH; nothing is "
            "downloaded: build one with `rlplaybook collect`)"
        )
    return path


def dataset_env_id(dataset_id: str) -> str:
    """The env a dataset was recorded in (its Minari env_spec), for `train --dataset` without --env."""
    dataset = _load(dataset_id)
    spec = dataset.spec.env_spec
    if spec is None:
        raise ConfigError(f"dataset {dataset_id!r} records no env; pass --env ENV_ID")
    return spec.id


def _load(dataset_id: str):
    path = require_dataset(dataset_id)
    minari = _minari()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return minari.MinariDataset(os.path.join(path, "data"))
    except Exception as exc:  # a corrupt or foreign folder: name it, one line
        raise ConfigError(
            f"dataset {dataset_id!r} at {path} cannot be read: "
            f"{' '.join(str(exc).split())[:200] or type(exc).__name__}"
        ) from None


# ---- checks ------------------------------------------------------------------------------
def check_spaces(
    dataset_id: str,
    observation_space: spaces.Space,
    action_space: spaces.Space,
    env_obs: spaces.Space | None,
    env_act: spaces.Space | None,
    env_id: str,
) -> None:
    for what, have, want in (("observation", observation_space, env_obs), ("action", action_space, env_act)):
        if want is not None and have != want:
            raise ConfigError(
                " ".join(
                    f"dataset {dataset_id!r} has {what} space {have} but env "
                    f"{env_id!r} has {want}; record the dataset in that env".split()
                )
            )
    for what, space in (("observation", observation_space), ("action", action_space)):
        if not isinstance(space, (spaces.Box, spaces.Discrete)):
            raise ConfigError(
                f"dataset {dataset_id!r}: {what} space {space} is not supported (allowed: Box, Discrete)"
            )


def check_episodes(
    dataset_id: str, episodes: Sequence[Episode], action_space: spaces.Space | None = None
) -> None:
    """ConfigError naming the first bad episode / step: empty, misshapen, non-finite, actions
    out of bounds, or terminal flags that do not end the episode exactly once at its end."""
    if not episodes:
        raise ConfigError(f"dataset {dataset_id!r} has no episodes")
    for i, ep in enumerate(episodes):
        where = f"dataset {dataset_id!r} episode {i}"
        n = len(ep.rewards)
        if n == 0:
            raise ConfigError(f"{where} is empty (0 steps); every episode needs at least one step")
        for name, value, want in (
            ("observations", ep.observations, n + 1),
            ("actions", ep.actions, n),
            ("terminations", ep.terminations, n),
            ("truncations", ep.truncations, n),
        ):
            if len(value) != want:
                raise ConfigError(f"{where}: {len(value)} {name} for {n} rewards (want {want})")
        for name, value in (("observation", ep.observations), ("action", ep.actions), ("reward", ep.rewards)):
            values = np.asarray(value, dtype=np.float64).reshape(len(value), -1)
            bad = ~np.isfinite(values).all(axis=1)
            if bad.any():
                step = int(np.flatnonzero(bad)[0])
                raise ConfigError(
                    f"{where} step {step}: non-finite {name} {values[step].tolist()[:8]} "
                    "(every row must be finite)"
                )
        if isinstance(action_space, spaces.Box):
            actions = np.asarray(ep.actions, dtype=np.float64).reshape(n, -1)
            low, high = action_space.low.reshape(-1), action_space.high.reshape(-1)
            out = ~((actions >= low - 1e-6) & (actions <= high + 1e-6)).all(axis=1)
            if out.any():
                step = int(np.flatnonzero(out)[0])
                raise ConfigError(
                    f"{where} step {step}: action {actions[step].tolist()[:8]} is outside the "
                    f"action space bounds [{low.tolist()}, {high.tolist()}]"
                )
        ends = np.asarray(ep.terminations, dtype=bool) | np.asarray(ep.truncations, dtype=bool)
        early = np.flatnonzero(ends[:-1])
        if len(early):
            raise ConfigError(
                f"{where}: terminated/truncated at step {int(early[0])} of {n}; an episode "
                "ends at its first terminated or truncated step (split it there)"
            )
        if not ends[-1]:
            raise ConfigError(
                f"{where}: last step {n - 1} is neither terminated nor truncated; "
                "mark it truncated (time limit or cut) or terminated"
            )


# ---- reading -----------------------------------------------------------------------------
def read_episodes(dataset_id: str) -> tuple[list[Episode], Any]:
    dataset = _load(dataset_id)
    episodes = []
    for ep in dataset.iterate_episodes():
        if isinstance(ep.observations, dict) or isinstance(ep.actions, dict):
            raise ConfigError(f"dataset {dataset_id!r}: Dict observations or actions are not supported yet")
        episodes.append(
            Episode(
                np.asarray(ep.observations),
                np.asarray(ep.actions),
                np.asarray(ep.rewards, dtype=np.float64),
                np.asarray(ep.terminations, dtype=bool),
                np.asarray(ep.truncations, dtype=bool),
            )
        )
    return episodes, dataset


_CACHE: dict[tuple[str, str, float], TransitionSet] = {}


def load_transitions(
    dataset_id: str,
    observation_space: spaces.Space | None = None,
    action_space: spaces.Space | None = None,
    env_id: str = "",
) -> TransitionSet:
    """The dataset as transitions, checked against the env's spaces (None: not checked).
    Cached by path and modification time: a run loads it once for the agent and the collector."""
    path = require_dataset(dataset_id)
    stamp = os.path.getmtime(os.path.join(path, "data", "metadata.json"))
    key = (dataset_id, path, stamp)
    data = _CACHE.get(key)
    if data is None:
        episodes, dataset = read_episodes(dataset_id)
        check_spaces(dataset_id, dataset.observation_space, dataset.action_space, None, None, env_id)
        check_episodes(dataset_id, episodes, dataset.action_space)
        spec = dataset.spec.env_spec
        data = flatten(dataset_id, spec.id if spec is not None else None, episodes)
        data.observation_space, data.action_space = dataset.observation_space, dataset.action_space
        _CACHE.clear()
        _CACHE[key] = data
    check_spaces(
        dataset_id,
        data.observation_space,
        data.action_space,
        observation_space,
        action_space,
        env_id or str(data.env_id),
    )
    return data


def flatten(dataset_id: str, env_id: str | None, episodes: Sequence[Episode]) -> TransitionSet:
    obs = np.concatenate([ep.observations[:-1] for ep in episodes])
    return TransitionSet(
        dataset_id,
        env_id,
        obs=obs,
        actions=np.concatenate([ep.actions for ep in episodes]),
        rewards=np.concatenate([ep.rewards for ep in episodes]).astype(np.float32),
        next_obs=np.concatenate([ep.observations[1:] for ep in episodes]),
        terminated=np.concatenate([ep.terminations for ep in episodes]).astype(bool),
        truncated=np.concatenate([ep.truncations for ep in episodes]).astype(bool),
        episode_returns=np.array([float(np.sum(ep.rewards)) for ep in episodes]),
    )


# ---- writing -----------------------------------------------------------------------------
@contextlib.contextmanager
def _root(path: str) -> Iterator[None]:
    """Minari reads its root from the environment at each call: point it at `path` meanwhile."""
    before = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = path
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = before


def write_dataset(
    dataset_id: str,
    episodes: Sequence[Episode],
    env_id: str,
    observation_space: spaces.Space,
    action_space: spaces.Space,
    algorithm: str,
    description: str,
) -> str:
    """Check, then write `episodes` as Minari dataset `dataset_id` under the local root; returns
    its folder. An existing id is refused (Minari datasets are immutable: bump the version)."""
    check_dataset_id(dataset_id)
    check_spaces(dataset_id, observation_space, action_space, None, None, env_id)
    check_episodes(dataset_id, episodes, action_space)
    final = dataset_path(dataset_id)
    if os.path.exists(final):
        raise ConfigError(
            f"dataset {dataset_id!r} already exists at {final}; datasets are immutable: "
            "use another name or version (-v1, ...), or delete that folder"
        )
    minari = _minari()
    from gymnasium.envs.registration import registry
    from minari.data_collector import EpisodeBuffer

    root = dataset_root()
    os.makedirs(root, exist_ok=True)
    temp_root = tempfile.mkdtemp(prefix=".rlplaybook-write-", dir=root)
    buffers = [
        EpisodeBuffer(
            id=i,
            seed=ep.seed,
            observations=np.asarray(ep.observations),
            actions=np.asarray(ep.actions),
            rewards=list(map(float, ep.rewards)),
            terminations=[bool(x) for x in ep.terminations],
            truncations=[bool(x) for x in ep.truncations],
            infos={},
        )
        for i, ep in enumerate(episodes)
    ]
    env = registry.get(env_id)  # the spec Minari records, so `--dataset` alone finds the env
    try:
        with _root(temp_root), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # Minari warns about optional metadata we leave out
            minari.create_dataset_from_buffers(
                dataset_id,
                buffers,
                env=env,
                observation_space=observation_space,
                action_space=action_space,
                algorithm_name=algorithm,
                author="rlplaybook",
                code_permalink="rlplaybook collect",
                description=description,
            )
        parent = os.path.dirname(final)
        os.makedirs(parent, exist_ok=True)
        # Minari's namespace metadata (namespace_metadata.json), then the dataset itself
        src_ns = os.path.join(temp_root, *dataset_id.split("/")[:-1])
        for name in os.listdir(src_ns) if src_ns != temp_root else ():
            if name.endswith(".json") and not os.path.exists(os.path.join(parent, name)):
                shutil.copy2(os.path.join(src_ns, name), os.path.join(parent, name))
        os.rename(os.path.join(temp_root, *dataset_id.split("/")), final)
    finally:
        shutil.rmtree(temp_root, ignore_errors=True)
    return final
