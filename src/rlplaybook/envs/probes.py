"""Sanity-probe environments (docs/architecture.md, `rlplaybook probe`), one skill each.

After Andy Jones' probe-environment idea: when an agent fails, run it on envs so small that
the only way to fail is a bug in one named part. Each probe comes in a discrete-action
(Discrete(2)) and a continuous-action (Box [-1, 1]) version; observations are float32 Boxes.

  Constant        one step, obs 0, reward +1              -> the value head learns V = 1
  ObsReward       one step, obs +-1, reward = obs          -> V learns the sign of the obs
  TwoStep         two steps, reward = first obs at the end -> discounting and bootstrapping
  ActionReward    one step, reward for the right action    -> the policy head learns it
  ObsActionReward one step, right action depends on obs    -> the policy conditions on obs

`probe_criterion` states what a solved agent shows (optimal return, value targets) and
`judge_probe` turns an evaluation return (and optionally value estimates) into pass/fail.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from rlplaybook.core.errors import EnvError, unknown

# Continuous probes are rewarded 1 - (a - target)^2: smooth, so a policy gradient sees
# which way to move; the best action earns exactly 1.
CONTINUOUS_TARGET = 0.5


class ProbeEnv(gym.Env):
    """Shared plumbing: action space, one-step episodes, reward for the chosen action."""

    metadata: dict[str, Any] = {"render_modes": []}
    obs_dim = 1
    episode_steps = 1

    def __init__(self, continuous: bool = False):
        self.continuous = continuous
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(self.obs_dim,), dtype=np.float32)
        if continuous:
            self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        else:
            self.action_space = spaces.Discrete(2)
        self.t = 0
        self.obs = np.zeros(self.obs_dim, dtype=np.float32)

    def first_obs(self) -> np.ndarray:
        return np.zeros(self.obs_dim, dtype=np.float32)

    def reward(self, action) -> float:
        raise NotImplementedError

    def action_score(self, action, wanted_sign: float) -> float:
        """+1 / -1 for the right / wrong discrete action (1 if wanted_sign > 0, else 0);
        1 - (a - 0.5 * wanted_sign)^2 for a continuous one."""
        if self.continuous:
            a = float(np.clip(np.asarray(action, dtype=np.float64).reshape(-1)[0], -1.0, 1.0))
            return 1.0 - (a - CONTINUOUS_TARGET * wanted_sign) ** 2
        right = 1 if wanted_sign > 0 else 0
        return 1.0 if int(action) == right else -1.0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.t = 0
        self.obs = self.first_obs()
        return self.obs.copy(), {}

    def step(self, action):
        reward = self.reward(action)
        self.t += 1
        terminated = self.t >= self.episode_steps
        if not terminated:
            self.obs = self.next_obs()
        return self.obs.copy(), float(reward), terminated, False, {}

    def next_obs(self) -> np.ndarray:
        return self.obs


class ProbeConstantEnv(ProbeEnv):
    """One step, obs 0, reward +1: only the value head's fit is tested (V(0) = 1)."""

    def reward(self, action) -> float:
        return 1.0


class ProbeObsRewardEnv(ProbeEnv):
    """One step, obs +-1 at random, reward = obs: V must read the obs (V(+1)=1, V(-1)=-1)."""

    def first_obs(self) -> np.ndarray:
        return np.array([self.np_random.choice([-1.0, 1.0])], dtype=np.float32)

    def reward(self, action) -> float:
        return float(self.obs[0])


class ProbeTwoStepEnv(ProbeEnv):
    """Two steps; obs [cue, step]: a random cue +-1 is shown at step 0 and kept at step 1,
    and the reward (= cue) arrives only at the end of step 1. V([c,1]) = c, V([c,0]) = gamma c:
    a wrong discount or a broken bootstrap shows up in the first-step value."""

    obs_dim = 2
    episode_steps = 2

    def first_obs(self) -> np.ndarray:
        return np.array([self.np_random.choice([-1.0, 1.0]), 0.0], dtype=np.float32)

    def next_obs(self) -> np.ndarray:
        return np.array([self.obs[0], 1.0], dtype=np.float32)

    def reward(self, action) -> float:
        return float(self.obs[0]) if self.t == 1 else 0.0


class ProbeActionRewardEnv(ProbeEnv):
    """One step, obs 0; discrete: action 1 earns +1, action 0 earns -1; continuous: reward
    1 - (a - 0.5)^2. The policy head must move towards the right action."""

    def reward(self, action) -> float:
        return self.action_score(action, wanted_sign=1.0)


class ProbeObsActionRewardEnv(ProbeEnv):
    """One step, obs +-1; discrete: the right action is 1 for obs +1 and 0 for obs -1;
    continuous: reward 1 - (a - 0.5 obs)^2. The policy must condition on the obs."""

    def first_obs(self) -> np.ndarray:
        return np.array([self.np_random.choice([-1.0, 1.0])], dtype=np.float32)

    def reward(self, action) -> float:
        return self.action_score(action, wanted_sign=float(self.obs[0]))


@dataclass(frozen=True)
class ProbeCriterion:
    """What a solved agent shows on a probe.

    `min_return`: the mean evaluation return (deterministic policy) it must reach, or None
    where every policy earns the same and only the values tell (value probes).
    `value_targets`: (observation, V) pairs its critic must match within `value_tolerance`.
    """

    optimal_return: float
    min_return: float | None
    value_targets: tuple[tuple[tuple[float, ...], float], ...] = field(default=())
    value_tolerance: float = 0.15


@dataclass(frozen=True)
class ProbeSpec:
    env_class: type[ProbeEnv]
    kwargs: dict[str, Any]
    skill: str
    pass_criterion: str


SKILLS = {
    "Constant": (ProbeConstantEnv, "value head fits a constant", "V(0) ~ 1"),
    "ObsReward": (ProbeObsRewardEnv, "value depends on obs", "V(+1) ~ 1, V(-1) ~ -1"),
    "TwoStep": (
        ProbeTwoStepEnv,
        "discounting and bootstrapping",
        "V([c,1]) ~ c, V([c,0]) ~ gamma c for c = +-1",
    ),
    "ActionReward": (
        ProbeActionRewardEnv,
        "policy learns the right action",
        "mean eval return ~ 1 (discrete: action 1; continuous: a ~ 0.5)",
    ),
    "ObsActionReward": (
        ProbeObsActionRewardEnv,
        "policy conditions on obs",
        "mean eval return ~ 1 (discrete: action = obs > 0; continuous: a ~ 0.5 obs)",
    ),
}

PROBES: dict[str, ProbeSpec] = {}
for _name, (_cls, _skill, _criterion) in SKILLS.items():
    PROBES[_name] = ProbeSpec(_cls, {"continuous": False}, _skill, _criterion)
    PROBES[_name + "Continuous"] = ProbeSpec(_cls, {"continuous": True}, _skill, _criterion)


def probe_env_id(name: str) -> str:
    return f"rlplaybook/Probe{name}-v0"


def register_probes() -> None:
    """Register every probe as `rlplaybook/Probe<Name>[Continuous]-v0` (idempotent)."""
    for name, spec in PROBES.items():
        env_id = probe_env_id(name)
        if env_id not in gym.registry:
            entry_point = f"{__name__}:{spec.env_class.__name__}"
            # no TimeLimit: episodes always terminate, and a limit equal to the episode
            # length would flag the last step truncated as well as terminated
            gym.register(env_id, entry_point, kwargs=dict(spec.kwargs))


def probe_name(name: str) -> str:
    """The PROBES key for a key or a registered id; EnvError for anything else."""
    base = name.removeprefix("rlplaybook/Probe").removesuffix("-v0")
    if base not in PROBES:
        raise EnvError(unknown("probe", name, PROBES))
    return base


def probe_criterion(name: str, gamma: float = 0.99) -> ProbeCriterion:
    """What a solved agent must show on probe `name` (a PROBES key or its env id)."""
    kind = probe_name(name).removesuffix("Continuous")
    if kind == "Constant":
        return ProbeCriterion(1.0, None, (((0.0,), 1.0),))
    if kind == "ObsReward":
        return ProbeCriterion(0.0, None, (((1.0,), 1.0), ((-1.0,), -1.0)))
    if kind == "TwoStep":
        targets = (
            ((1.0, 1.0), 1.0), ((-1.0, 1.0), -1.0), ((1.0, 0.0), gamma), ((-1.0, 0.0), -gamma),
        )
        return ProbeCriterion(0.0, None, targets)
    # policy probes: deterministic optimum earns 1; discrete near-misses earn -1 per
    # episode and continuous ones 1 - err^2, so 0.95 means "nearly always right"
    return ProbeCriterion(1.0, 0.95)


def judge_probe(
    name: str,
    mean_return: float,
    values: dict[tuple[float, ...], float] | None = None,
    gamma: float = 0.99,
) -> tuple[bool, str]:
    """Pass/fail from an evaluation mean return and, for value probes, V at the target obs.

    `values` maps each target observation (a tuple, as in `probe_criterion`) to the agent's
    V estimate; a value probe without them fails with a message saying what is missing.
    """
    crit = probe_criterion(name, gamma)
    problems = []
    if crit.min_return is not None and mean_return < crit.min_return:
        problems.append(f"mean return {mean_return:.3f} < {crit.min_return} needed")
    if crit.value_targets:
        if values is None:
            if crit.min_return is None:
                problems.append("this probe is judged by V estimates; none were given")
        else:
            for obs, target in crit.value_targets:
                got = values.get(tuple(float(o) for o in obs))
                if got is None:
                    problems.append(f"no V estimate for obs {obs}")
                elif abs(got - target) > crit.value_tolerance:
                    problems.append(f"V{obs} = {got:.3f}, want {target:.3f}")
    if problems:
        return False, f"probe {name} failed: " + "; ".join(problems)
    return True, f"probe {name} passed ({PROBES[probe_name(name)].skill})"
