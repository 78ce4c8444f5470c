"""The k-armed Gaussian testbed (Sutton & Barto ch. 2), vectorized over independent runs.

Every array has a leading `runs` axis, so one Python loop over *steps* plays all runs at
once: 2000 runs x 1000 steps takes about a second.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from rlplaybook.core.config import apply_overrides, param
from rlplaybook.core.errors import ConfigError, unknown
from rlplaybook.tabular import exploration as explore

# -- agent parameters (the CLI lists these fields and defaults) ----------------------------


@dataclass
class EpsilonGreedyParams:
    epsilon: float = param(0.1, "probability of pulling a uniform random arm (0 = greedy)", min=0.0, max=1.0)
    alpha: float = param(0.0, "constant step size; 0 = sample average (step 1/n)", min=0.0, max=1.0)
    q_init: float = param(0.0, "initial estimate Q_0 of every arm", min=-1e6, max=1e6)


@dataclass
class BoltzmannParams:
    temperature: float = param(
        0.2, "softmax temperature tau (lower = greedier)", min=0.0, max=1e6, min_exclusive=True
    )
    alpha: float = param(0.0, "constant step size; 0 = sample average (step 1/n)", min=0.0, max=1.0)
    q_init: float = param(0.0, "initial estimate Q_0 of every arm", min=-1e6, max=1e6)


@dataclass
class UCBParams:
    c: float = param(2.0, "confidence coefficient c of the bonus c sqrt(ln t / n(a))", min=0.0, max=1e6)
    alpha: float = param(0.0, "constant step size; 0 = sample average (step 1/n)", min=0.0, max=1.0)


@dataclass
class OptimisticParams:
    q_init: float = param(5.0, "optimistic initial estimate Q_0 (well above any q*)", min=-1e6, max=1e6)
    epsilon: float = param(0.0, "probability of a uniform random arm on top of optimism", min=0.0, max=1.0)
    alpha: float = param(
        0.1,
        "constant step size (sample averages would wash optimism out at once)",
        min=0.0,
        max=1.0,
        min_exclusive=True,
    )


@dataclass
class GradientParams:
    alpha: float = param(0.1, "step size of the preference update", min=0.0, max=100.0, min_exclusive=True)
    baseline: bool = param(True, "subtract the average reward so far from each reward (lower variance)")


BANDIT_AGENTS: dict[str, type] = {
    "epsilon-greedy": EpsilonGreedyParams,
    "boltzmann": BoltzmannParams,
    "ucb": UCBParams,
    "optimistic": OptimisticParams,
    "gradient": GradientParams,
}


# -- testbed ---------------------------------------------------------------------------------


class GaussianTestbed:
    """`runs` independent k-armed bandits: q*(a) ~ N(0, 1), reward ~ N(q*(a), reward_std^2).

    With `nonstationary=True` every q* takes an independent N(0, walk_std^2) step after
    each pull (S&B exercise 2.5). `q_star` [runs, arms] overrides the random draw.
    """

    def __init__(
        self,
        arms: int,
        runs: int,
        rng: np.random.Generator,
        nonstationary: bool = False,
        q_star: Any = None,
        reward_std: float = 1.0,
        walk_std: float = 0.01,
    ):
        self.rng = rng
        self.q_star = (
            rng.standard_normal((runs, arms)) if q_star is None else np.array(q_star, dtype=np.float64)
        )
        if self.q_star.shape != (runs, arms):
            raise ConfigError(f"q_star has shape {self.q_star.shape}; expected [runs, arms] = {(runs, arms)}")
        self.runs, self.arms = runs, arms
        self.nonstationary, self.reward_std, self.walk_std = nonstationary, reward_std, walk_std
        self._rows = np.arange(runs)

    def pull(self, actions: np.ndarray) -> np.ndarray:
        """One reward per run for the chosen arms, then the random walk if nonstationary."""
        noise = self.rng.standard_normal(self.runs)  # drawn every step: same noise for any agent
        rewards = self.q_star[self._rows, actions] + self.reward_std * noise
        if self.nonstationary:
            self.q_star += self.walk_std * self.rng.standard_normal(self.q_star.shape)
        return rewards

    def optimal_arms(self) -> np.ndarray:
        return np.argmax(self.q_star, axis=1)


class ActionValueEstimates:
    """Q_{n+1} = Q_n + step (R - Q_n), step = 1/n (sample average) or a constant alpha."""

    def __init__(self, runs: int, arms: int, q_init: float = 0.0, alpha: float = 0.0):
        self.Q = np.full((runs, arms), float(q_init))
        self.N = np.zeros((runs, arms))
        self.alpha = alpha
        self._rows = np.arange(runs)

    def update(self, actions: np.ndarray, rewards: np.ndarray) -> None:
        rows = self._rows
        self.N[rows, actions] += 1
        step = self.alpha if self.alpha > 0 else 1.0 / self.N[rows, actions]
        self.Q[rows, actions] += step * (rewards - self.Q[rows, actions])


class _GradientBandit:
    """H(a) += alpha (R - baseline)(1[a = A] - pi(a)), pi = softmax(H)  (S&B eq. 2.12)."""

    def __init__(self, runs: int, arms: int, params: GradientParams):
        self.H = np.zeros((runs, arms))
        self.params = params
        self.average_reward = np.zeros(runs)
        self.t = 0
        self._rows = np.arange(runs)

    def select(self, t: int, rng: np.random.Generator) -> np.ndarray:
        self.pi = explore.boltzmann_probs(self.H, 1.0)
        return explore.sample_categorical(self.pi, rng)

    def update(self, actions: np.ndarray, rewards: np.ndarray) -> None:
        self.t += 1
        if self.params.baseline:
            # R-bar excludes the current reward, with R-bar_1 = R_1 (S&B section 2.8)
            baseline = rewards if self.t == 1 else self.average_reward
            self.average_reward = self.average_reward + (rewards - self.average_reward) / self.t
        else:
            baseline = 0.0
        advantage = (rewards - baseline)[:, None]
        one_hot = np.zeros_like(self.H)
        one_hot[self._rows, actions] = 1.0
        self.H += self.params.alpha * advantage * (one_hot - self.pi)


def run_bandit(
    agent: str,
    arms: int = 10,
    runs: int = 2000,
    steps: int = 1000,
    seed: int = 0,
    nonstationary: bool = False,
    **params: Any,
) -> dict[str, np.ndarray]:
    """Play `runs` independent bandits for `steps` pulls with one agent.

    Returns `average_reward` [steps] (mean over runs) and `optimal_action` [steps] (the
    fraction of runs that pulled the arm with the highest q* at that step). The same seed
    gives every agent the same q* draws and reward noise, so agents compare fairly.
    """
    if agent not in BANDIT_AGENTS:
        raise ConfigError(unknown("bandit agent", agent, BANDIT_AGENTS))
    cfg = apply_overrides(BANDIT_AGENTS[agent](), params, source=f"bandit agent {agent!r}")
    for key, value, low in (("arms", arms, 2), ("runs", runs, 1), ("steps", steps, 1)):
        if not isinstance(value, (int, np.integer)) or value < low:
            raise ConfigError(f"run_bandit {key} = {value!r}; allowed: an int >= {low}")
    testbed_seed, agent_seed = np.random.SeedSequence(seed).spawn(2)
    testbed = GaussianTestbed(arms, runs, np.random.default_rng(testbed_seed), nonstationary)
    rng = np.random.default_rng(agent_seed)

    if agent == "gradient":
        learner: Any = _GradientBandit(runs, arms, cfg)
        select = learner.select
    else:
        learner = ActionValueEstimates(runs, arms, getattr(cfg, "q_init", 0.0), cfg.alpha)
        if agent == "boltzmann":

            def select(t, rng):
                return explore.boltzmann(learner.Q, cfg.temperature, rng)
        elif agent == "ucb":

            def select(t, rng):
                return explore.ucb(learner.Q, learner.N, t, cfg.c, rng)
        else:  # epsilon-greedy and optimistic

            def select(t, rng):
                return explore.epsilon_greedy(learner.Q, cfg.epsilon, rng)

    average_reward = np.empty(steps)
    optimal_action = np.empty(steps)
    for step in range(steps):
        actions = select(step + 1, rng)  # t counts pulls from 1 (UCB's ln t)
        optimal_action[step] = np.mean(actions == testbed.optimal_arms())
        rewards = testbed.pull(actions)
        average_reward[step] = rewards.mean()
        learner.update(actions, rewards)
    return {"average_reward": average_reward, "optimal_action": optimal_action}
