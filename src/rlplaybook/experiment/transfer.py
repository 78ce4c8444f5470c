"""Warm starts: `train ... --init-from RUN_DIR[:policy|critic|encoder|all]` copies another
run's trained weights into the new agent before training, after checking that both runs see
the same observation and action spaces.

What is copied is chosen from the agents' checkpoint state (the Agent contract's
`state_dict`), never by reaching into an algorithm: network states are the top-level
entries holding parameter tensors; a part selects among their tensors by name:

- policy: the acting networks (`actor*`; PPO's `actor_encoder.*` / `encoder.*` /
  `action_head.*` / `log_std`; DQN's Q networks, whose argmax is its policy) and the
  state normalisation statistics of the offline learners;
- critic: `critic*`, `value*`, `cost_q*`; PPO's `critic_encoder.*` / `value_head.*`;
- encoder: tensors under an `encoder` (PPO, DQN, CNN trunks); MLP actor-critics have none;
- all: every network tensor both agents have (optimizers, counters and replay are not
  copied: the new run starts its own).
Tensors of other shapes are a CheckpointError naming the first. Offline-to-online: an
offline learner (bc, td3bc, iql, cql) may run without --dataset when it warm-starts, and its
replay is then seeded with the source run's dataset.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import torch

from rlplaybook.core.agent import innermost
from rlplaybook.core.errors import CheckpointError, ConfigError, unknown
from rlplaybook.experiment.checkpoint import latest_checkpoint, load_checkpoint

PARTS = ("policy", "critic", "encoder", "all")
NORMALISATION = ("obs_mean", "obs_std")


def parse_init_from(value: str) -> tuple[str, str]:
    """'RUN_DIR[:part]' -> (run_dir, part); a part not in PARTS is a ConfigError."""
    run_dir, sep, part = value.rpartition(":")
    if not sep or os.sep in part or not part:  # no part given (or a path with ':' in it)
        run_dir, part = value, "all"
    if part not in PARTS:
        raise ConfigError(unknown("--init-from part", part, PARTS))
    if "\x00" in run_dir:
        raise ConfigError(f"--init-from {value!r}: a path cannot hold a NUL character")
    if not os.path.isfile(os.path.join(run_dir, "config.yaml")):
        raise ConfigError(f"--init-from {value!r}: {run_dir!r} is not a run directory (no config.yaml)")
    return run_dir, part


def in_part(top: str, key: str, part: str) -> bool:
    name = f"{top}.{key}" if key else top
    if part == "all":
        return True
    if part == "encoder":
        return "encoder." in name
    if part == "policy":
        return (
            top.startswith(("actor", "q_net", "target_net"))
            or top in NORMALISATION
            or (top == "net" and key.startswith(("actor_encoder.", "encoder.", "action_head.", "log_std")))
        )
    return top.startswith(("critic", "value", "cost_q")) or (
        top == "net" and key.startswith(("critic_encoder.", "value_head."))
    )


def network_tensors(state: Mapping[str, Any]) -> dict[tuple[str, str], torch.Tensor]:
    """(top-level name, parameter name) -> tensor for every network state in an agent state."""
    out = {}
    for top, value in state.items():
        if isinstance(value, torch.Tensor) and top in NORMALISATION:
            out[(top, "")] = value
        elif isinstance(value, Mapping) and value and "optimizer" not in top:
            tensors = {k: v for k, v in value.items() if not str(k).endswith("_extra_state")}
            if tensors and all(isinstance(v, torch.Tensor) for v in tensors.values()):
                out.update({(top, str(k)): v for k, v in tensors.items()})
    return out


def warm_start(agent: Any, value: str, spaces: str) -> dict[str, Any]:
    """Copy `value`'s part into `agent` (spaces: the new run's signature); returns what was
    copied, and the source run's dataset when it has one."""
    run_dir, part = parse_init_from(value)
    path = latest_checkpoint(run_dir)
    ckpt = load_checkpoint(path)
    if ckpt.get("spaces") != spaces:
        raise CheckpointError(
            " ".join(
                f"--init-from {run_dir!r}: its spaces {ckpt.get('spaces')} differ from "
                f"this run's {spaces}".split()
            )
        )
    inner = innermost(agent)
    state = inner.state_dict()
    saved = ckpt["agent"]
    while isinstance(saved.get("agent"), Mapping):  # extensions' wrappers nest the agent's state
        saved = saved["agent"]
    source = network_tensors(saved)
    target = network_tensors(state)
    chosen = [k for k in target if k in source and in_part(*k, part)]
    if not chosen:
        raise ConfigError(
            f"--init-from {value!r}: the {ckpt.get('algo')} run has no {part} weights this "
            f"{getattr(inner, 'name', '')} agent shares (allowed here: "
            f"{', '.join(p for p in PARTS if any(in_part(*k, p) for k in target if k in source))})"
        )
    for top, key in chosen:
        have, want = source[(top, key)], target[(top, key)]
        if have.shape != want.shape:
            name = f"{top}.{key}" if key else top
            raise CheckpointError(
                f"--init-from {value!r}: {name} has shape {tuple(have.shape)} there and "
                f"{tuple(want.shape)} here (network sizes differ)"
            )
        with torch.no_grad():
            want.copy_(have)
    inner.load_state_dict(state)
    return {
        "run_dir": run_dir,
        "part": part,
        "tensors": len(chosen),
        "dataset": ckpt.get("config", {}).get("dataset", ""),
    }


def seed_replay(agent: Any, data: Any) -> int:
    """Offline-to-online: a dataset's transitions into the agent's replay, n_envs per row
    (a remainder of fewer is left out); returns how many went in."""
    inner = innermost(agent)
    n = inner.n_envs
    rows = min(len(data), inner.buffer.capacity) // n
    for row in range(rows):
        at = slice(row * n, (row + 1) * n)
        inner.buffer.add(
            data.obs[at],
            inner.stored_action(data.actions[at]),
            data.rewards[at],
            data.next_obs[at],
            data.terminated[at],
            data.truncated[at],
        )
    return rows * n
