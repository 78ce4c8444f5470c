"""The transition pipeline: reward-changing plug-ins as ordered transforms of the transition
stream before the agent's `observe`.

Each vector step reaches the agent as one `Transition` (obs, action, reward, next_obs,
terminated, truncated, infos, with a leading n_envs axis). A `TransitionTransform`
(core/streams.py, where the plug-ins can import it) takes it and returns it with `reward` or
an extra reward stream (`reward_int`, `cost`) changed, and reports its own metrics. Every
enabled transform sits in one `TransitionPipeline`, the outermost agent wrapper, applied in
`ORDER`:

    constraint (r - lambda c, or c as `cost`)  ->  bonus (+ beta r_int, or `reward_int`)  ->  shaping

Why this order: the constraint defines the task the learner is scored on (r - lambda c), the
bonus explores for that task, so `reward/intrinsic_share` compares the bonus with it, and
potential-based shaping goes last because it leaves the optimal policy unchanged whatever
reward it is added to (Ng et al. 1999), here the whole reward the learner sees. It is also
the order in which the agent wrappers these transforms replace saw each step, so runs
reproduce bit for bit. Acting is never transformed: evaluation sees no bonus, shaping or
penalty.

The cross-section checks of the streams live in `check_streams`, run by `resolve` before
anything is written: the algorithm can learn each stream its config switches on
(`reward_streams`), and an enabled extension produces it (`Extension.produces`).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from rlplaybook.algos.registry import get_algorithm
from rlplaybook.core.agent import AgentWrapper, Transition
from rlplaybook.core.streams import TransitionTransform
from rlplaybook.core.streams import check_streams as check_stream_requirements
from rlplaybook.experiment.extensions import extension_classes

# the transforms' keys, first applied first; each key is also the transform's checkpoint key
ORDER: tuple[str, ...] = ("constraint", "bonus", "shaping")


class TransitionPipeline(AgentWrapper):
    """The agent behind the ordered transforms. Checkpoint state: `{"agent": inner, <key>:
    transform state, ...}`."""

    def __init__(self, agent: Any, transforms: Iterable[TransitionTransform] = ()) -> None:
        super().__init__(agent)
        self.transforms: list[TransitionTransform] = []
        for transform in transforms:
            self.add(transform)

    def add(self, transform: TransitionTransform) -> None:
        if transform.key not in ORDER:
            raise ValueError(f"transform {transform.key!r} has no place in ORDER {ORDER}")
        if any(t.key == transform.key for t in self.transforms):
            raise ValueError(f"the pipeline already has a {transform.key!r} transform")
        self.transforms.append(transform)
        self.transforms.sort(key=lambda t: ORDER.index(t.key))

    def stage(self, key: str) -> TransitionTransform:
        """The transform with this key (KeyError naming the stages there are)."""
        for t in self.transforms:
            if t.key == key:
                return t
        raise KeyError(f"no {key!r} stage in this pipeline (it has {[t.key for t in self.transforms]})")

    def transform(self, t: Transition) -> Transition:
        for stage in self.transforms:
            t = stage(t)
        return t

    def observe(self, t: Transition) -> None:
        self.agent.observe(self.transform(t))

    def accounting(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for stage in reversed(self.transforms):  # last stage first: the key order of older runs
            out.update(stage.metrics())
        return out

    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), **{t.key: t.state_dict() for t in self.transforms}}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        if any(t.key not in state for t in self.transforms):
            state = unnest_legacy_state(state)
        super().load_state_dict(state)
        for t in self.transforms:
            t.load_state_dict(state[t.key])


# Before the pipeline each plug-in was its own AgentWrapper, its state beside the inner one's:
# {"agent": {"agent": {"agent": inner, "exploration": B}, "param_noise": P}, "constraint": C}.
LEGACY_KEYS = {"constraint": "constraint", "exploration": "bonus", "shaping": "shaping"}
LEGACY_WRAPPERS = ("param_noise",)  # other wrappers that nested the same way (kept, in order)


def unnest_legacy_state(state: Mapping[str, Any]) -> dict[str, Any]:
    """A checkpoint written before the pipeline, in the pipeline's layout (so old runs still
    evaluate and resume)."""
    own: dict[str, Any] = {}
    kept: list[tuple[str, Any]] = []
    node: Any = state
    while isinstance(node, Mapping) and len(node) == 2 and "agent" in node:
        (key,) = set(node) - {"agent"}
        if key in LEGACY_KEYS:
            own[LEGACY_KEYS[key]] = node[key]
        elif key in LEGACY_WRAPPERS:
            kept.append((key, node[key]))
        else:
            break
        node = node["agent"]
    for key, value in reversed(kept):
        node = {"agent": node, key: value}
    return {"agent": node, **own}


def add_transform(agent: Any, transform: TransitionTransform) -> TransitionPipeline:
    """`agent`'s pipeline with `transform` in its place; made around `agent` if it has none.
    Extensions call this from `wrap_agent` (so the pipeline stays the outermost wrapper)."""
    if isinstance(agent, TransitionPipeline):
        agent.add(transform)
        return agent
    return TransitionPipeline(agent, [transform])


def wrap_inside(agent: Any, wrap: Any) -> Any:
    """Apply `wrap` (an agent wrapper that is not a transform, e.g. parameter noise) inside
    the pipeline, which stays the outermost wrapper."""
    if isinstance(agent, TransitionPipeline):
        agent.agent = wrap(agent.agent)
        return agent
    return wrap(agent)


def check_streams(spec: Any) -> None:
    """The run's cross-section checks, in `resolve`: every reward stream the algorithm's config
    switches on can be learned by it and is produced by an enabled extension (one message
    each, core/streams.py)."""
    produced: set[str] = set()
    for key, cls in extension_classes().items():
        config = spec.sections.get(key)
        if config is not None and cls.enabled(config):
            produced |= cls.produces(config)
    check_stream_requirements(get_algorithm(spec.algo), spec.agent, produced)
