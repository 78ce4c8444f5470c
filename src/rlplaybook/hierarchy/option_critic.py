"""Option-critic, tabular (Bacon, Harb & Precup 2017, Algorithm 1; docs/hierarchical.md).

Options are learned, not given: n_options intra-option policies pi_w(a|s) = softmax(theta[w, s] /
temperature), terminations beta_w(s) = sigmoid(vartheta[w, s]), and a policy over options
epsilon-greedy in Q_Omega. After each step (s, w, a, r, s'):

    U(s', w)      = (1 - beta_w(s')) Q_Omega(s', w) + beta_w(s') max_w' Q_Omega(s', w')
    delta         = r + gamma U(s', w) - Q_U(s, w, a)                  (no gamma U if s' ends it)
    Q_U(s, w, a)  += alpha_critic delta                                 (the critic)
    Q_Omega(s, w) += alpha_critic (r + gamma U(s', w) - Q_Omega(s, w))  (intra-option Q-learning)
    theta[w, s]   += alpha_policy (onehot(a) - pi_w(.|s)) (Q_U(s, w, a) - Q_Omega(s, w))  (thm 1, baseline)
    vartheta[w, s'] -= alpha_termination grad beta_w(s') (Q_Omega(s', w) - V_Omega(s') + xi)  (thm 2)

with V_Omega(s') = max_w Q_Omega(s', w). xi > 0 (the termination regulariser) makes an
option keep going unless another is better by more than xi. With n_options = 1 this is a
flat one-step actor-critic (softmax actor, Q critic, V baseline): the baseline of the
transfer comparison.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from rlplaybook.core.agent import AgentBase, Transition
from rlplaybook.core.config import param, validate
from rlplaybook.core.errors import CheckpointError, EnvError
from rlplaybook.tabular.learners import flat_step, int_batch


@dataclass
class OptionCriticConfig:
    """Defaults: the tabular Four Rooms settings of Bacon, Harb & Precup 2017 as we read them
    (4 options, gamma 0.99, critic step 0.5, intra-option and termination steps 0.25,
    epsilon 0.01, temperature 0.01); xi = 0 there (their regulariser is an Atari setting)."""

    n_options: int = param(4, "number of options learned (1 = flat actor-critic)", min=1, max=1024)
    gamma: float = param(0.99, "discount factor", min=0.0, max=1.0)
    alpha_critic: float = param(0.5, "step size of Q_U and Q_Omega", min=0.0, max=1.0, min_exclusive=True)
    alpha_policy: float = param(0.25, "step size of the intra-option policies' logits",
                                min=0.0, max=100.0, min_exclusive=True)
    alpha_termination: float = param(0.25, "step size of the termination logits", min=0.0, max=100.0)
    epsilon: float = param(0.01, "policy over options: probability of a uniform random option",
                           min=0.0, max=1.0)
    temperature: float = param(0.01, "softmax temperature of the intra-option policies",
                               min=1e-6, max=1e6)
    xi: float = param(0.0, "termination regulariser added to the advantage in the termination "
                           "gradient (Bacon et al. use 0.01 on Atari)", min=-1.0, max=1.0)


def softmax(logits: np.ndarray, temperature: float) -> np.ndarray:
    z = logits / temperature
    z = z - z.max(axis=-1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=-1, keepdims=True)


class OptionCritic(AgentBase):
    """Tabular option-critic for Discrete observations and actions."""

    name: ClassVar[str] = "option-critic"
    Config: ClassVar[type] = OptionCriticConfig
    trainer_defaults: ClassVar[dict[str, Any]] = {"n_envs": 1, "total_steps": 200_000}
    per_episode_logging: ClassVar[bool] = True

    def __init__(self, config: Any, obs_space: Any, action_space: Any, n_envs: int, seed: int,
                 total_steps: int = 0):
        self.check_spaces(obs_space, action_space)
        self.config = validate(config)
        S, A, O = int(obs_space.n), int(action_space.n), int(config.n_options)
        self.n_states, self.n_actions, self.n_options, self.n_envs = S, A, O, n_envs
        self.rng = np.random.default_rng(seed)
        self.theta = np.zeros((O, S, A))  # intra-option policy logits
        self.vartheta = np.zeros((O, S))  # termination logits: beta = 1/2 to start
        self.Q_U = np.zeros((S, O, A))
        self.Q_Omega = np.zeros((S, O))
        self.current = np.full(n_envs, -1, dtype=np.int64)
        self.duration = np.zeros(n_envs, dtype=np.int64)
        self.steps = 0
        self.usage = np.zeros(O, dtype=np.int64)
        self.ended_durations: list[int] = []
        self.terminations = 0
        self.report_steps = 0
        self.report: dict[str, float] = {}
        self.last_td_error = 0.0

    @classmethod
    def check_spaces(cls, obs_space: Any, action_space: Any) -> None:
        from gymnasium.spaces import Discrete

        if not isinstance(action_space, Discrete) or int(action_space.start) != 0:
            raise EnvError(f"option-critic cannot use action space {action_space}: it needs a Discrete(n) "
                           "action space starting at 0 (intra-option policies are softmaxes over actions)")
        if not isinstance(obs_space, Discrete) or int(obs_space.start) != 0:
            raise EnvError(f"option-critic cannot use observation space {obs_space}: this tabular "
                           "option-critic needs Discrete(n) observations starting at 0 (a table per state); "
                           "deep-option-critic takes any observation space")

    # -- the parts -------------------------------------------------------------------------

    def beta(self, options: np.ndarray, states: np.ndarray) -> np.ndarray:
        return 1.0 / (1.0 + np.exp(-self.vartheta[options, states]))

    def pi(self, options: np.ndarray, states: np.ndarray) -> np.ndarray:
        return softmax(self.theta[options, states], self.config.temperature)

    def _choose(self, states: np.ndarray) -> np.ndarray:
        Q = self.Q_Omega[states]
        ties = np.where(Q == Q.max(axis=1, keepdims=True), self.rng.random(Q.shape), -1.0)
        chosen = np.argmax(ties, axis=1)
        explore = self.rng.random(states.size) < self.config.epsilon
        if explore.any():
            chosen[explore] = self.rng.integers(0, self.n_options, size=int(explore.sum()))
        return chosen

    def _sample(self, probs: np.ndarray) -> np.ndarray:
        cumulative = probs.cumsum(axis=1)
        return (self.rng.random((probs.shape[0], 1)) > cumulative).sum(axis=1).clip(max=self.n_actions - 1)

    def act(self, obs: Any, deterministic: bool = False) -> np.ndarray:
        states = int_batch(obs)
        if deterministic or states.size != self.n_envs:
            # greedy and memoryless: the best option's most likely action in each state
            best = np.argmax(self.Q_Omega[states], axis=1)
            return np.argmax(self.theta[best, states], axis=1)
        fresh = self.current < 0
        if fresh.any():
            self.current[fresh] = self._choose(states[fresh])
            self.duration[fresh] = 0
        return self._sample(self.pi(self.current, states))

    # -- learning --------------------------------------------------------------------------

    def observe(self, transition: Transition) -> None:
        cfg = self.config
        s, a, s2, r, terminated, done = flat_step(transition)
        if (self.current < 0).any():  # observe without act (a hand-made transition)
            idle = self.current < 0
            self.current[idle] = self._choose(s[idle])
        w = self.current
        self.steps += s.size
        self.duration += 1
        np.add.at(self.usage, w, 1)

        # critic: Q_U and Q_Omega towards r + gamma U(s', w)
        beta_next = self.beta(w, s2)
        V_next = self.Q_Omega[s2].max(axis=1)
        U = (1.0 - beta_next) * self.Q_Omega[s2, w] + beta_next * V_next
        target = r + cfg.gamma * np.where(terminated, 0.0, U)
        delta = target - self.Q_U[s, w, a]
        np.add.at(self.Q_U, (s, w, a), cfg.alpha_critic * delta)
        np.add.at(self.Q_Omega, (s, w), cfg.alpha_critic * (target - self.Q_Omega[s, w]))
        self.last_td_error = float(np.abs(delta).mean())

        # intra-option policy gradient with Q_Omega as baseline; the step is taken on the
        # logits theta / temperature, whose log-softmax gradient is onehot(a) - pi (so the
        # temperature sharpens the policy without also multiplying the step by 1 / temperature)
        probs = self.pi(w, s)
        grad = -probs
        grad[np.arange(s.size), a] += 1.0
        advantage = self.Q_U[s, w, a] - self.Q_Omega[s, w]
        np.add.at(self.theta, (w, s), cfg.alpha_policy * advantage[:, None] * grad)

        # termination gradient at s' (not where the episode ended: nothing follows there)
        live = ~terminated
        advantage_next = self.Q_Omega[s2, w] - V_next + cfg.xi
        step = cfg.alpha_termination * beta_next * (1.0 - beta_next) * advantage_next
        np.add.at(self.vartheta, (w[live], s2[live]), -step[live])

        stops = self.rng.random(s.size) < self.beta(w, s2)
        ending = stops | done
        if ending.any():
            self.ended_durations.extend(self.duration[ending].tolist())
            self.terminations += int((stops & ~done).sum())
            self.current[ending] = -1
        self.report_steps += s.size
        if done.any():
            self._make_report()

    def _make_report(self) -> None:
        steps = max(self.report_steps, 1)
        self.report = {
            "options/duration_mean": float(np.mean(self.ended_durations)) if self.ended_durations else 0.0,
            "options/termination_rate": self.terminations / steps,
            **{f"options/usage/{i}": float(n) / steps for i, n in enumerate(self.usage)},
        }
        self.usage[:] = 0
        self.ended_durations, self.terminations, self.report_steps = [], 0, 0

    def update(self) -> dict[str, float] | None:
        """Learning happens in `observe`; this reports the option statistics of the episodes
        finished since the previous report."""
        return {"td/error": self.last_td_error, "explore/epsilon": float(self.config.epsilon), **self.report}

    # -- checkpoints -----------------------------------------------------------------------

    def _arrays(self) -> dict[str, np.ndarray]:
        return {"theta": self.theta, "vartheta": self.vartheta, "Q_U": self.Q_U, "Q_Omega": self.Q_Omega,
                "current": self.current, "duration": self.duration, "usage": self.usage}

    def state_dict(self) -> dict[str, Any]:
        state: dict[str, Any] = {k: v.copy() for k, v in self._arrays().items()}
        state.update(steps=int(self.steps), rng=self.rng.bit_generator.state,
                     ended_durations=list(self.ended_durations), terminations=int(self.terminations),
                     report_steps=int(self.report_steps), report=dict(self.report))
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        missing = [k for k in (*self._arrays(), "steps", "rng") if k not in state]
        if missing:
            raise CheckpointError(f"option-critic checkpoint is missing {', '.join(missing)}")
        for key, current in self._arrays().items():
            value = np.asarray(state[key])
            if value.shape != current.shape:
                raise CheckpointError(f"option-critic checkpoint {key!r} has shape {value.shape}, expected "
                                      f"{current.shape} (a different env or n_options?)")
            current[...] = value.astype(current.dtype)
        self.steps = int(np.asarray(state["steps"]))
        self.rng.bit_generator.state = state["rng"]
        self.ended_durations = [int(v) for v in state.get("ended_durations", [])]
        self.terminations = int(np.asarray(state.get("terminations", 0)))
        self.report_steps = int(np.asarray(state.get("report_steps", 0)))
        self.report = {k: float(v) for k, v in state.get("report", {}).items()}
