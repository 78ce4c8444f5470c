"""Model-predictive control with a learned probabilistic ensemble (PETS-style;
Chua et al. 2018; docs/model_based.md).

    collect `random_steps` env steps with uniform random actions
    loop:
        fit the ensemble to all real data (early stopping on held-out transitions)
        for each real step until the episode ends (or `refit_every` steps):
            plan a_{t:t+H-1} with CEM / MPPI / random shooting on the model, maximizing
                J(a) = mean_i [ sum_k gamma^k (r_hat_i(s_k, a_k) - beta ||sigma_dyn(s_k, a_k)||)
                                + gamma^H V(s_H) ]
            with s_{k+1} = f_i(s_k, a_k): one particle per member (sampled from its Gaussian,
            or its mean with propagation=mean), sigma_dyn = Std_i of the members' means
            execute only a_t, then replan (warm start: the plan shifted one step)

The reward is the ensemble's learned one (reward=learned), or the env's own for the envs in
KNOWN_REWARDS (reward=env). The optional value tail V is an MLP fitted by TD(0) on the
real transitions at each refit (value_tail=true).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
from gymnasium import spaces

from rlplaybook.algos.off_policy import check_continuous
from rlplaybook.buffers.replay import ReplayBuffer
from rlplaybook.core.agent import AgentBase, Transition
from rlplaybook.core.config import param
from rlplaybook.core.errors import EnvError, unknown
from rlplaybook.core.spaces import UnitBox
from rlplaybook.model_based.ensemble import EnsembleConfig, ProbabilisticEnsemble, fit_ensemble, replay_arrays
from rlplaybook.model_based.planners import Planner, PlannerConfig
from rlplaybook.nets.mlp import MLP


def pendulum_reward(obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """Pendulum-v1's reward from (cos th, sin th, th_dot) and the env-unit torque:
    -(th^2 + 0.1 th_dot^2 + 0.001 u^2), th wrapped to [-pi, pi]."""
    th = torch.atan2(obs[..., 1], obs[..., 0])
    u = action[..., 0].clamp(-2.0, 2.0)
    return -(th ** 2 + 0.1 * obs[..., 2] ** 2 + 0.001 * u ** 2)


def unit_to_env(box: UnitBox, unit: torch.Tensor) -> torch.Tensor:
    """UnitBox.to_env for tensors (the known rewards take env-unit actions)."""
    return torch.from_numpy(box.center) + torch.from_numpy(box.scale) * unit


def known_reward_for(env) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
    env_id = getattr(getattr(env, "spec", None), "id", None)
    if env_id not in KNOWN_REWARDS:
        raise EnvError(unknown("env for reward=env (no known reward function)", env_id, KNOWN_REWARDS))
    return KNOWN_REWARDS[env_id]


# env id -> r(obs, env-unit action), for reward=env
KNOWN_REWARDS: dict[str, Callable[[torch.Tensor, torch.Tensor], torch.Tensor]] = {
    "Pendulum-v1": pendulum_reward,
}


@dataclass
class MPCConfig(EnsembleConfig, PlannerConfig):
    gamma: float = param(0.99, "discount of the planned return", min=0.0, max=1.0)
    disagreement_penalty: float = param(0.0, "beta of r - beta ||sigma_dyn|| (seed grid 0, 0.1, 0.3)",
                                        min=0.0)
    propagation: Literal["sample", "mean"] = param("sample", "particles: sample each member's Gaussian "
                                                   "or follow its mean")
    reward: Literal["learned", "env"] = param("learned", "learned reward head, or the env's own "
                                              "(Pendulum-v1)")
    value_tail: bool = param(False, "add gamma^H V(s_H), V fitted by TD(0) on real data")
    value_hidden_sizes: tuple[int, ...] = param((64, 64), "hidden widths of the value tail", min=1, max=16384)
    value_steps: int = param(500, "TD(0) gradient steps per refit of the value tail", min=1)
    value_lr: float = param(1e-3, "Adam learning rate of the value tail", min=0.0, min_exclusive=True)
    random_steps: int = param(200, "env steps of uniformly random actions before the first fit", min=1)
    refit_every: int = param(0, "env steps between model refits (0: whenever an episode ends)", min=0)
    buffer_size: int = param(100_000, "real transitions kept (checkpoints save them all)", min=1)
    replay_in_checkpoint: bool = param(True, "save the real data with checkpoints (refits need it)")

    def __post_init__(self) -> None:
        self.check_model()
        self.check_planner()


class MPC(AgentBase):
    name = "mpc"
    Config = MPCConfig
    trainer_defaults: dict[str, Any] = {"n_envs": 1, "total_steps": 10_000}
    per_episode_logging = False

    @classmethod
    def check_spaces(cls, obs_space, action_space) -> None:
        check_continuous("mpc", obs_space, action_space)
        if not isinstance(obs_space, spaces.Box) or len(obs_space.shape) != 1:
            raise EnvError(f"mpc models flat vector states: needs a 1-D Box observation space, "
                           f"got {obs_space}")

    def __init__(self, config: MPCConfig, obs_space, action_space, n_envs: int, seed: int,
                 total_steps: int = 0) -> None:
        self.config, self.obs_space, self.action_space, self.n_envs = config, obs_space, action_space, n_envs
        self.obs_dim, self.action_dim = obs_space.shape[0], action_space.shape[0]
        self.box = UnitBox(action_space)
        self.rng = np.random.default_rng(seed)
        self.generator = torch.Generator().manual_seed(seed)
        self.buffer = ReplayBuffer(config.buffer_size, n_envs, obs_space,
                                   spaces.Box(-1.0, 1.0, (self.action_dim,), np.float32), seed=seed + 1)
        c = config
        self.model = ProbabilisticEnsemble(self.obs_dim, self.action_dim, c.ensemble_size,
                                           c.model_hidden_sizes, c.model_activation)
        self.model_optimizer = torch.optim.Adam(self.model.parameters(), lr=c.model_lr,
                                                weight_decay=c.model_weight_decay)
        self.value = MLP(self.obs_dim, c.value_hidden_sizes, 1, "relu") if c.value_tail else None
        self.value_optimizer = (torch.optim.Adam(self.value.parameters(), lr=c.value_lr)
                                if self.value is not None else None)
        self.planners = {False: Planner(c, self.action_dim, self.generator),
                         True: Planner(c, self.action_dim, self.generator)}  # training / evaluation
        self.known_reward: Callable | None = None
        self.steps, self.fits, self.steps_at_fit = 0, 0, 0
        self.refit_due = False
        # per env, this episode's rewards and the plan value each step's plan predicted
        self.ep_rewards: list[list[float]] = [[] for _ in range(n_envs)]
        self.ep_plans: list[list[float]] = [[] for _ in range(n_envs)]
        self.last_plan = np.full(n_envs, np.nan)
        self.plan_values: list[float] = []
        self.realized_returns: list[float] = []
        self.plan_seconds: list[float] = []
        self.fallbacks = 0

    def bind_env(self, env) -> None:
        """reward=env: take the env's known reward function (by env id)."""
        if self.config.reward != "env":
            return
        self.known_reward = known_reward_for(env)

    # ---- acting: plan on the model, execute the first action ---------------------------
    def act(self, obs, deterministic: bool = False) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32)
        if not deterministic and self.fits == 0:  # seed: "collect random data" first
            return self.box.to_env(self.rng.uniform(-1, 1, (len(obs), self.action_dim)).astype(np.float32))
        start = time.perf_counter()
        state = torch.from_numpy(obs)
        first, info = self.planners[deterministic].plan(lambda cand: self.score(state, cand), len(obs))
        if not deterministic:
            self.plan_seconds.append(time.perf_counter() - start)
            self.last_plan = info["plan_value"].numpy().astype(np.float64)
            self.fallbacks += int(info["fallback"])
        return self.box.to_env(first.numpy())

    @torch.no_grad()
    def score(self, state: torch.Tensor, cand: torch.Tensor) -> torch.Tensor:
        """Predicted returns [B, N] of candidates [B, N, H, A] from states [B, obs]: every
        member rolls every candidate forward at once ([E, B*N, .] per model step)."""
        c = self.config
        B, N, H, A = cand.shape
        E = self.model.members
        s = state[:, None].expand(B, N, self.obs_dim).reshape(1, B * N, self.obs_dim).expand(E, -1, -1)
        seq = cand.reshape(1, B * N, H, A).expand(E, -1, -1, -1)
        total, discount = torch.zeros(E, B * N), 1.0
        penalize = c.disagreement_penalty > 0
        for k in range(H):  # over the horizon only; candidates and members are batched
            a = seq[:, :, k]
            s_next, r, sigma = self.model.step(s, a, c.propagation == "sample", self.generator,
                                               disagreement=penalize)
            if self.known_reward is not None:
                r = self.known_reward(s, unit_to_env(self.box, a))
            total += discount * (r - c.disagreement_penalty * sigma if penalize else r)
            s, discount = s_next, discount * c.gamma
        if self.value is not None:  # value tail gamma^H V(s_H) (as in Lowrey et al. 2019, POLO)
            total += discount * self.value(s).squeeze(-1)
        return total.mean(0).reshape(B, N)

    # ---- experience -------------------------------------------------------------------
    def observe(self, tr: Transition) -> None:
        self.buffer.add(tr.obs, self.box.to_unit(tr.action), tr.reward, tr.next_obs,
                        tr.terminated, tr.truncated)
        self.steps += self.n_envs
        done = tr.done
        for i in range(self.n_envs):  # per env, not per candidate: n_envs is small
            self.ep_rewards[i].append(float(tr.reward[i]))
            self.ep_plans[i].append(float(self.last_plan[i]))
            if done[i]:
                self.pair_plans_with_outcomes(i)
        self.last_plan[:] = np.nan
        if done.any():
            self.planners[False].reset(torch.from_numpy(done))
        c = self.config
        if self.steps >= c.random_steps:
            if self.fits == 0 or (c.refit_every == 0 and done.any()) or \
                    (c.refit_every > 0 and self.steps - self.steps_at_fit >= c.refit_every):
                self.refit_due = True

    def pair_plans_with_outcomes(self, i: int) -> None:
        """An episode of env i ended: pair each step's predicted H-step return (plan value)
        with the discounted return of the H real steps that followed (cut at the episode end),
        the seed's "plan value vs realized return" diagnostic."""
        c = self.config
        rewards, plans = np.asarray(self.ep_rewards[i]), np.asarray(self.ep_plans[i])
        kernel = c.gamma ** np.arange(c.horizon)
        padded = np.concatenate([rewards, np.zeros(c.horizon - 1)])
        realized = np.correlate(padded, kernel, "valid")  # sum_k gamma^k r_{t+k}, every t at once
        planned = ~np.isnan(plans)
        self.plan_values.extend(plans[planned].tolist())
        self.realized_returns.extend(realized[planned].tolist())
        self.ep_rewards[i], self.ep_plans[i] = [], []

    # ---- learning: refit the model between episodes ------------------------------------
    def update(self) -> dict[str, float] | None:
        if not self.refit_due:
            return None
        self.refit_due = False
        c = self.config
        data = replay_arrays(self.buffer)
        metrics = fit_ensemble(self.model, self.model_optimizer, data, c, self.rng)
        if self.value is not None:
            metrics["mpc/value_loss"] = self.fit_value()
        self.fits += 1
        self.steps_at_fit = self.steps
        metrics.update({"mpc/H": float(c.horizon), "mpc/N": float(c.population),
                        "mpc/elites_M": float(c.elites), "mpc/iters_L": float(c.iterations),
                        "model/refresh_interval": float(c.refit_every)})
        if self.plan_seconds:
            metrics["mpc/plan_ms"] = 1000.0 * float(np.mean(self.plan_seconds))
            metrics["mpc/fallback_rate"] = self.fallbacks / len(self.plan_seconds)
        if self.plan_values:
            metrics["mpc/plan_value"] = float(np.mean(self.plan_values))
            metrics["mpc/realized_return"] = float(np.mean(self.realized_returns))
        self.plan_values, self.plan_seconds, self.realized_returns, self.fallbacks = [], [], [], 0
        return metrics

    def fit_value(self) -> float:
        """TD(0) on real transitions: V(s) <- r + gamma (1 - terminated) V_target(s')."""
        c = self.config
        target = MLP(self.obs_dim, c.value_hidden_sizes, 1, "relu")
        loss = torch.zeros(())
        for step in range(c.value_steps):
            if step % 100 == 0:
                target.load_state_dict(self.value.state_dict())
            batch = self.buffer.sample(min(256, self.buffer.size))
            with torch.no_grad():
                y = batch.rewards + batch.discounts * target(batch.next_obs).squeeze(-1)
            loss = ((self.value(batch.obs).squeeze(-1) - y) ** 2).mean()
            self.value_optimizer.zero_grad()
            loss.backward()
            self.value_optimizer.step()
        return float(loss)

    # ---- persistence ------------------------------------------------------------------
    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"model_optimizer": self.model_optimizer,
                **({"value_optimizer": self.value_optimizer} if self.value_optimizer is not None else {})}

    def state_dict(self) -> dict[str, Any]:
        state = {"model": self.model.state_dict(), "model_optimizer": self.model_optimizer.state_dict(),
                 "rng": self.rng.bit_generator.state, "generator": self.generator.get_state(),
                 "steps": self.steps, "fits": self.fits, "steps_at_fit": self.steps_at_fit,
                 "replay": self.buffer.state_dict(self.config.replay_in_checkpoint)}
        if self.value is not None:
            state["value"] = self.value.state_dict()
            state["value_optimizer"] = self.value_optimizer.state_dict()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.model.load_state_dict(state["model"])
        self.model_optimizer.load_state_dict(state["model_optimizer"])
        self.rng.bit_generator.state = state["rng"]
        self.generator.set_state(state["generator"])
        self.steps, self.fits = int(state["steps"]), int(state["fits"])
        self.steps_at_fit = int(state["steps_at_fit"])
        self.buffer.load_state_dict(state["replay"])
        if self.value is not None:
            self.value.load_state_dict(state["value"])
            self.value_optimizer.load_state_dict(state["value_optimizer"])

