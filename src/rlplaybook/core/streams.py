"""Reward streams (the reward fields of a `Transition` an agent can learn from) and the
`TransitionTransform` interface of the plug-ins that change them.

Every agent learns `reward`. An algorithm that can learn an extra stream apart from it (its
own value head or critic) names the stream in its class attribute `reward_streams` and
learns it when its config turns the stream's `switch` field on; an extension's transform
produces the stream (experiment/transitions.py). An agent that does not learn a stream gets
it folded into `reward` by the transform instead (r + beta r_int, r - lambda c).

This table is the one place a stream's switch and the refusals about it are spelled: the
check at `resolve` (experiment/transitions.check_streams) and an agent built directly in
Python raise the same one-line messages.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from rlplaybook.core.agent import Transition
from rlplaybook.core.errors import ConfigError


@dataclass(frozen=True)
class RewardStream:
    name: str  # the Transition field
    switch: str  # the algorithm config field that learns it apart (a value head, a critic)
    needs: str  # what the switch needs (the extension that produces it), as the refusal says it


EXTRA_STREAMS: dict[str, RewardStream] = {s.name: s for s in (
    RewardStream("reward_int", "int_value_head",
                 "an intrinsic bonus (allowed: bonus=rnd, icm, count, simhash, pseudocount)"),
    RewardStream("cost", "cost_critic",
                 "a cost limit (set cost_limit=D on an env reporting info['cost'])"),
)}


def declared_streams(agent: Any) -> frozenset[str]:
    """The streams an algorithm (class or instance) can learn: its `reward_streams`."""
    return frozenset(getattr(agent, "reward_streams", ("reward",)))


def learned_streams(agent: Any, config: Any = None) -> frozenset[str]:
    """The streams `agent` learns with `config` (default: the agent's own): `reward`, and each
    declared extra stream whose switch the config turns on."""
    config = getattr(agent, "config", None) if config is None else config
    declared = declared_streams(agent)
    return frozenset({"reward"}) | {s.name for s in EXTRA_STREAMS.values()
                                    if s.name in declared and bool(getattr(config, s.switch, False))}


def missing_stream(name: str) -> str:
    """The refusal for an agent that learns stream `name` when nothing produces it."""
    stream = EXTRA_STREAMS[name]
    return f"{stream.switch}=true needs {stream.needs}"


def check_learnable(cls: type, config: Any) -> None:
    """ConfigError when `config` switches on a stream `cls` cannot learn (e.g. MBPO's config
    inherits SAC's `cost_critic`, but MBPO's update has no cost critic)."""
    algo = getattr(cls, "name", cls.__name__)
    for stream in EXTRA_STREAMS.values():
        if not getattr(config, stream.switch, False) or stream.name in declared_streams(cls):
            continue
        base = next((k for k in cls.__mro__[1:]
                     if hasattr(k, "name") and stream.name in declared_streams(k)), None)
        by = f"is supported by {base.name}, not {algo}" if base is not None else f"is not supported by {algo}"
        raise ConfigError(f"{stream.switch}=true {by} ({algo} cannot learn the {stream.name!r} "
                          "reward stream)")


def check_streams(cls: type, config: Any, produced: frozenset[str] | set[str]) -> None:
    """Every cross-section requirement of the reward streams: the algorithm can learn each
    stream its config switches on, and an enabled extension produces each of them."""
    check_learnable(cls, config)
    missing = [name for name in EXTRA_STREAMS if name in learned_streams(cls, config) - set(produced)]
    if missing:
        raise ConfigError(missing_stream(missing[0]))


class TransitionTransform:
    """One reward-changing stage of the transition pipeline (experiment/transitions.py): it
    takes one vector step and returns it with `reward` or an extra stream changed, keeps its
    own state and reports its own metrics. `changes` names the Transition fields it may
    change, so a reader of the pipeline knows what each stage touches."""

    key: ClassVar[str]  # its place in the pipeline's ORDER and its key in checkpoints
    changes: ClassVar[frozenset[str]]

    def __call__(self, t: Transition) -> Transition:
        raise NotImplementedError

    def metrics(self) -> dict[str, float]:
        """Its metrics since the last call; they join each update the agent reports."""
        return {}

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        pass
