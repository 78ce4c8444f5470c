"""The Trainer: the one env loop every algorithm runs in.

It steps the vector env, keeps episode statistics, hands transitions to the agent, asks it
to update, logs what the update returns, and fires evaluation / checkpoint / stop events on
env-step boundaries. Algorithms never write any of this themselves.
"""

from __future__ import annotations

import os
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch

from rlplaybook.core.agent import Agent, Transition
from rlplaybook.core.config import param
from rlplaybook.experiment.callbacks import Callback
from rlplaybook.experiment.checkpoint import (
    checkpoint_files,
    save_checkpoint,
    step_checkpoint_name,
)
from rlplaybook.experiment.evaluation import eval_seed, evaluate
from rlplaybook.track.logger import Logger
from rlplaybook.track.progress import Progress


@dataclass
class TrainerConfig:
    """Fields shared by every algorithm; their names are a contract (DESIGN.md)."""

    seed: int = param(0, "seed for envs, numpy and torch", min=0)
    total_steps: int = param(100_000, "env steps to train, all envs together (--steps)", min=1)
    n_envs: int = param(1, "parallel envs in the vector env", min=1, max=4096)
    vectorization: Literal["sync", "async"] = param("sync", "vector env kind (async: subprocesses)")
    eval_every: int = param(0, "env steps between evaluations (0: only the final one)", min=0)
    eval_episodes: int = param(10, "greedy episodes per evaluation", min=1)
    checkpoint_every: int = param(0, "env steps between checkpoints (0: only the final)", min=0)
    keep_checkpoints: int = param(3, "step checkpoints kept on disk (oldest deleted)", min=1)
    stop_at_return: float | None = param(None, "stop once an evaluation mean reaches this")
    env_kwargs: dict = param({}, "keyword arguments passed to the env constructor")
    frame_stack: int = param(1, "stack the last N observations (1: off)", min=1, max=64)
    episode_window: int = param(20, "recent episodes behind episode/return_mean", min=1)
    tensorboard: bool = param(True, "also write TensorBoard event files to tb/")
    progress: Literal["auto", "on", "off"] = param("auto", "live progress bar (auto: on a tty)")
    torch_threads: int = param(1, "torch intra-op threads (1 is fastest for small nets)", min=1)


class Trainer:
    def __init__(
        self,
        agent: Agent,
        envs: Any,
        config: TrainerConfig,
        env_id: str,
        logger: Logger | None = None,
        run_dir: str | None = None,
        callbacks: Sequence[Callback] = (),
        checkpoint_meta: dict[str, Any] | None = None,
        eval_wrap: Any = None,
    ) -> None:
        self.agent = agent
        self.envs = envs
        self.config = config
        self.env_id = env_id
        self.logger = logger or Logger()
        self.run_dir = run_dir
        self.callbacks = list(callbacks)
        self.checkpoint_meta = dict(checkpoint_meta or {})
        self.eval_wrap = eval_wrap  # extensions' wrappers for the evaluation env
        self.n_envs = envs.num_envs
        self.steps = 0
        self.episodes = 0
        self.recent_returns: deque[float] = deque(maxlen=config.episode_window)
        self.recent_lengths: deque[int] = deque(maxlen=config.episode_window)
        self.last_eval: dict[str, float] | None = None
        self.stop_reason: str | None = None
        self.wall_offset = 0.0  # wall-clock of earlier sessions when resumed
        self._diagnostics: dict[str, float] = {}
        self._start = time.perf_counter()

    # ---- the loop -------------------------------------------------------------------
    def train(self) -> dict[str, Any]:
        cfg, agent, envs = self.config, self.agent, self.envs
        torch.set_num_threads(cfg.torch_threads)
        per_episode = getattr(agent, "per_episode_logging", False)
        self._start = time.perf_counter()
        self._steps_at_start = self.steps
        progress = Progress(cfg.total_steps, cfg.progress, initial=self.steps)
        for cb in self.callbacks:
            cb.on_start(self)
        next_event = self._next_event()
        episode_cbs = [cb for cb in self.callbacks
                       if type(cb).on_episodes is not Callback.on_episodes]

        obs, _ = envs.reset(seed=cfg.seed + self.steps)
        ep_return = np.zeros(self.n_envs, dtype=np.float64)
        ep_length = np.zeros(self.n_envs, dtype=np.int64)
        while self.steps < cfg.total_steps and self.stop_reason is None:
            action = agent.act(obs)
            next_obs, reward, terminated, truncated, info = envs.step(action)
            done = terminated | truncated
            any_done = done.any()
            real_next = _with_final_obs(next_obs, info, done) if any_done else next_obs
            agent.observe(Transition(obs, action, reward, real_next, terminated, truncated, info))
            ep_return += reward
            ep_length += 1
            self.steps += self.n_envs
            if any_done:
                for i in np.flatnonzero(done):
                    self._episode_done(float(ep_return[i]), int(ep_length[i]), per_episode)
                for cb in episode_cbs:
                    cb.on_episodes(self, done, info, ep_return[done], ep_length[done])
                ep_return[done] = 0.0
                ep_length[done] = 0
                progress.update(self.steps, self.recent_returns[-1])
            metrics = agent.update()
            if metrics is not None:
                if per_episode:  # tabular: diagnostics ride along with the next episode line
                    self._diagnostics = metrics
                else:
                    self._log_update(metrics)
                    progress.update(self.steps)
            obs = next_obs
            if self.steps >= next_event:
                for cb in self.callbacks:
                    cb.on_steps(self)
                next_event = self._next_event()
        progress.close()
        for cb in self.callbacks:
            cb.on_end(self)
        return self.summary()

    # ---- bookkeeping ----------------------------------------------------------------
    def _episode_done(self, ret: float, length: int, per_episode: bool) -> None:
        self.episodes += 1
        self.recent_returns.append(ret)
        self.recent_lengths.append(length)
        if per_episode:
            self.logger.log({"episode/return": ret, "episode/len": length, **self._diagnostics},
                            self.steps)

    def episode_stats(self) -> dict[str, float]:
        if not self.recent_returns:
            return {}
        r = np.asarray(self.recent_returns, dtype=np.float64)
        return {
            "episode/return_mean": float(r.mean()),
            "episode/return_median": float(np.median(r)),
            "episode/return_std": float(r.std()),
            "episode/len_mean": float(np.mean(self.recent_lengths)),
        }

    def wall_clock(self) -> float:
        return self.wall_offset + time.perf_counter() - self._start

    def fps(self) -> float:
        elapsed = time.perf_counter() - self._start
        return (self.steps - self._steps_at_start) / elapsed if elapsed > 0 else 0.0

    def _log_update(self, metrics: dict[str, float]) -> None:
        row = {**metrics, **self.episode_stats(), "time/fps": self.fps(),
               "time/wall_clock": self.wall_clock()}
        self.logger.log(row, self.steps)

    def _next_event(self) -> int:
        due = [cb.next_due(self) for cb in self.callbacks]
        return min([d for d in due if d is not None], default=1 << 62)

    # ---- services the callbacks use -------------------------------------------------
    def evaluate(self, episodes: int | None = None) -> dict[str, float]:
        result = evaluate(
            self.agent,
            self.env_id,
            episodes or self.config.eval_episodes,
            seed=eval_seed(self.config.seed),
            env_kwargs=self.config.env_kwargs,
            frame_stack=self.config.frame_stack,
            wrap=self.eval_wrap,
        )
        result["time/wall_clock"] = self.wall_clock()
        self.last_eval = result
        self.logger.log(result, self.steps)
        return result

    def state_dict(self) -> dict[str, Any]:
        return {
            "steps": self.steps,
            "episodes": self.episodes,
            "recent_returns": list(self.recent_returns),
            "recent_lengths": list(self.recent_lengths),
            "wall_clock": self.wall_clock(),
            "torch_rng": torch.get_rng_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.steps = int(state["steps"])
        self.episodes = int(state["episodes"])
        self.recent_returns.extend(float(x) for x in state["recent_returns"])
        self.recent_lengths.extend(int(x) for x in state["recent_lengths"])
        self.wall_offset = float(state["wall_clock"])
        torch.set_rng_state(state["torch_rng"])

    def save_checkpoint(self, final: bool = False) -> str | None:
        if self.run_dir is None:
            return None
        folder = os.path.join(self.run_dir, "checkpoints")
        name = "final.pt" if final else step_checkpoint_name(self.steps)
        path = os.path.join(folder, name)
        payload = {
            **self.checkpoint_meta,
            "steps": self.steps,
            "agent": self.agent.state_dict(),
            "trainer": self.state_dict(),
        }
        save_checkpoint(path, payload)
        if not final:
            for old in checkpoint_files(folder)[: -self.config.keep_checkpoints]:
                os.unlink(old)
        return path

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        if self.last_eval is not None:
            out.update({k: v for k, v in self.last_eval.items() if k.startswith("eval/")})
        out.update(self.episode_stats())
        out.update({
            "time/steps": self.steps,
            "time/wall_clock": self.wall_clock(),
            "time/fps": self.fps(),
            "episodes": self.episodes,
        })
        if self.stop_reason:
            out["stop_reason"] = self.stop_reason
        return out


def _with_final_obs(next_obs: Any, info: dict, done: np.ndarray) -> Any:
    """Put the true final observations (SAME_STEP autoreset) where episodes ended."""
    final = info.get("final_obs")
    if final is None:
        return next_obs
    if isinstance(next_obs, dict):
        out = {k: v.copy() for k, v in next_obs.items()}
        for i in np.flatnonzero(done):
            for k in out:
                out[k][i] = final[i][k]
        return out
    out = next_obs.copy()
    for i in np.flatnonzero(done):
        out[i] = final[i]
    return out

