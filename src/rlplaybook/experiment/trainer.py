"""The Trainer: the one training loop every algorithm runs in.

It drives a collector (experiment/collector.py: the in-process vector env, or Ray env
runners), keeps episode statistics, hands transitions to the agent, asks it to update, logs
what the update returns, guards against NaN/inf, and fires evaluation / checkpoint / stop
events on env-step boundaries. Algorithms never write any of this themselves.
"""

from __future__ import annotations

import os
import random
import sys
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch

from rlplaybook.core.agent import Agent, innermost
from rlplaybook.core.config import param
from rlplaybook.core.errors import EnvError
from rlplaybook.core.threads import set_threads
from rlplaybook.experiment.callbacks import Callback
from rlplaybook.experiment.checkpoint import (
    checkpoint_files,
    load_checkpoint,
    save_checkpoint,
    step_checkpoint_name,
)
from rlplaybook.experiment.collector import Collector, VectorEnvCollector
from rlplaybook.experiment.evaluation import EvalEnvs, eval_seed, evaluate
from rlplaybook.experiment.guards import (
    NonFiniteError,
    StopSignals,
    scale_learning_rates,
)
from rlplaybook.track.logger import Logger
from rlplaybook.track.progress import Progress


@dataclass
class TrainerConfig:
    """Fields shared by every algorithm; their names are a contract (DESIGN.md)."""

    seed: int = param(0, "seed for envs, numpy and torch", min=0)
    total_steps: int = param(100_000, "env steps to train, all envs together (--steps)", min=1)
    n_envs: int = param(1, "parallel envs in the vector env", min=1, max=4096)
    vectorization: Literal["auto", "sync", "async", "native"] = param(
        "auto", "vector env backend: sync (in process), async (subprocesses), native (gymnasium's "
        "vectorised implementation: CartPole), auto (native where the env has one, n_envs >= 2 and "
        "no wrapper needs sub-envs, else sync; the same episodes either way; envs/make.py)")
    eval_every: int = param(0, "env steps between evaluations (0: only the final one)", min=0)
    eval_episodes: int = param(10, "episodes per evaluation", min=1)
    eval_deterministic: bool = param(True, "evaluate the greedy action; false: actions sampled from "
                                     "the policy with a generator seeded from the evaluation seed "
                                     "(ppo, a2c, reinforce; training is unaffected either way)")
    checkpoint_every: int = param(0, "env steps between checkpoints (0: only the final)", min=0)
    keep_checkpoints: int = param(3, "step checkpoints kept on disk (oldest deleted)", min=1)
    stop_at_return: float | None = param(None, "stop once an evaluation mean reaches this")
    env_kwargs: dict = param({}, "keyword arguments passed to the env constructor")
    env_imports: tuple[str, ...] = param((), "modules imported before the env id is looked up "
                                         "(packages that register ids on import: ale_py, minigrid, ...)")
    env_wrappers: tuple[Any, ...] = param((), "wrappers applied to every env in order, after "
                                          "drop_obs_keys: 'module:Wrapper' or {name: 'module:Wrapper', "
                                          "kwargs: {...}}")
    drop_obs_keys: tuple[str, ...] = param((), "keys removed from a Dict observation (e.g. MiniGrid's "
                                           "text 'mission')")
    env_python_only: str = param("", "set by the Python API when the env was a Python object no other "
                                 "process can import: why (such a run reloads only in Python, passing "
                                 "the same env again)")
    frame_stack: int = param(1, "stack the last N observations (1: off)", min=1, max=64)
    atari_wrappers: Literal["auto", "off"] = param(
        "auto", "the standard Atari stack on ALE ids (auto; docs/atari.md): no-op reset, frame skip 4 "
        "with max-pooling, 84x84 grey, 4 frames stacked, FIRE reset; life loss ends an episode and "
        "rewards are clipped in training only. off: the raw env")
    episode_window: int = param(20, "recent episodes behind episode/return_mean", min=1)
    tensorboard: bool = param(True, "also write TensorBoard event files to tb/")
    progress: Literal["auto", "on", "off"] = param("auto", "live progress bar (auto: on a tty)")
    # bounded: OpenMP allocates per thread up front, and 2**31 of them abort the process
    torch_threads: int = param(1, "torch intra-op threads and numpy BLAS threads (1 is fastest for "
                               "small nets)", min=1, max=1024)
    step_timeout: float = param(300.0, "seconds an async env worker may take for one step, and a "
                                "sync env step after SIGINT/SIGTERM, before the run stops with an "
                                "error", min=0.0, min_exclusive=True)
    nan_patience: int = param(5, "non-finite env steps or skipped updates in a row before rolling "
                              "back to the last checkpoint", min=1)
    nan_lr_factor: float = param(0.5, "learning rates are multiplied by this on each rollback",
                                 min=0.0, max=1.0, min_exclusive=True)
    nan_rollbacks: int = param(1, "rollbacks allowed before a non-finite run stops with an error",
                               min=0)
    dataset: str = param("", "Minari dataset id to learn from offline (--dataset; offline algorithms: "
                         "bc, td3bc, iql, cql, mopo, morel); total_steps then counts gradient steps")
    init_from: str = param("", "warm start from a run's weights: RUN_DIR[:policy|critic|encoder|all] "
                           "(--init-from; experiment/transfer.py)")
    ray_workers: int = param(0, "Ray env-runner actors that collect the experience, n_envs/ray_workers "
                             "envs each (0: the in-process vector env; --ray-workers)", min=0, max=4096)
    ray_collect_steps: int = param(64, "with ray_workers, off-policy: vector steps each runner collects "
                                   "per round (on-policy: a rollout of n_steps)", min=1)
    ray_timeout: float = param(300.0, "seconds a Ray runner may take for one round before it counts "
                               "as hung and is restarted", min=0.0, min_exclusive=True)
    ray_restarts: int = param(3, "dead or hung Ray runners restarted (their round dropped and "
                              "collected again) before the run stops with an error", min=0)


class Trainer:
    def __init__(
        self,
        agent: Agent,
        envs: Any,  # a vector env, or a Collector (experiment/collector.py)
        config: TrainerConfig,
        env_id: str,
        logger: Logger | None = None,
        run_dir: str | None = None,
        callbacks: Sequence[Callback] = (),
        checkpoint_meta: dict[str, Any] | None = None,
        eval_wrap: Any = None,
        eval_observers: Sequence[Any] = (),
    ) -> None:
        self.agent = agent
        self.collector: Collector = envs if hasattr(envs, "collect") else VectorEnvCollector(envs)
        self.envs = self.collector.envs  # in-process vector env (callbacks set_attr on it), or None
        self.config = config
        self.env_id = env_id
        self.logger = logger or Logger()
        self.run_dir = run_dir
        self.callbacks = list(callbacks)
        self.checkpoint_meta = dict(checkpoint_meta or {})
        self.eval_wrap = eval_wrap  # extensions' wrappers for the evaluation env
        self.eval_observers = list(eval_observers)  # what extensions sum over eval episodes
        self.n_envs = self.collector.n_envs
        self.steps = 0
        self.episodes = 0
        self.recent_returns: deque[float] = deque(maxlen=config.episode_window)
        self.recent_lengths: deque[int] = deque(maxlen=config.episode_window)
        self.last_eval: dict[str, float] | None = None
        self.stop_reason: str | None = None
        self.wall_offset = 0.0  # wall-clock of earlier sessions when resumed
        self._diagnostics: dict[str, float] = {}
        self._start = time.perf_counter()
        # the collector's state from a checkpoint (env snapshots, observation, episode
        # accumulators), applied when training starts
        self._env_state: dict[str, Any] | None = None
        self.env_nan_count = 0  # env steps with NaN/inf rewards or observations
        self.rollbacks = 0
        self.interrupted: str | None = None
        self._eval_envs: EvalEnvs | None = None

    # ---- the loop -------------------------------------------------------------------
    def train(self) -> dict[str, Any]:
        try:
            return self._train()
        finally:
            self.close_eval_envs()

    def close_eval_envs(self) -> None:
        """Release the kept evaluation envs (a later `evaluate` builds them again)."""
        if self._eval_envs is not None:
            self._eval_envs.close()
            self._eval_envs = None

    def _train(self) -> dict[str, Any]:
        cfg, agent, collector = self.config, self.agent, self.collector
        set_threads(cfg.torch_threads)
        per_episode = getattr(agent, "per_episode_logging", False)
        self._start = time.perf_counter()
        self._steps_at_start = self.steps
        progress = Progress(cfg.total_steps, cfg.progress, initial=self.steps)
        for cb in self.callbacks:
            cb.on_start(self)
        next_event = self._next_event()
        episode_cbs = [cb for cb in self.callbacks
                       if type(cb).on_episodes is not Callback.on_episodes]
        self._start_envs()
        bad_env_steps = 0  # in a row
        with StopSignals(self._on_signal, cfg.step_timeout, lambda: self.steps, self.run_dir) as stop:
            while self.steps < cfg.total_steps and self.stop_reason is None:
                stop.step_at = self.steps  # a stop signal bounds a step that hangs (step_timeout)
                try:  # one vector step in process, or one round of every Ray runner
                    batch = collector.collect(agent)
                except EnvError as exc:
                    raise EnvError(f"{exc} (trainer step {self.steps})") from exc.__cause__
                rolled_back = False
                for item in batch:
                    self.steps += item.steps
                    if item.nonfinite:  # not shown to the agent (the collector zeroed it)
                        bad_env_steps += item.nonfinite
                        self.env_nan_count += item.nonfinite
                    else:
                        bad_env_steps = 0
                    if item.transition is not None:
                        agent.observe(item.transition)
                    elif item.rollout is not None:  # collected and observed by a remote runner
                        agent.observe_rollout(item.rollout)
                    if len(item.returns):
                        for ret, length in zip(item.returns, item.lengths):
                            self._episode_done(float(ret), int(length), per_episode)
                        if item.done is not None:
                            for cb in episode_cbs:
                                cb.on_episodes(self, item.done, item.info, item.returns, item.lengths)
                        progress.update(self.steps, self.recent_returns[-1])
                    if item.metrics:
                        self.logger.log(item.metrics, self.steps)
                    observed = item.transition is not None or item.rollout is not None
                    metrics = agent.update() if observed else None
                    if metrics is not None:
                        if per_episode:  # tabular: diagnostics ride along with the next episode line
                            self._diagnostics = metrics
                        else:
                            self._log_update(metrics)
                            progress.update(self.steps)
                    nan_streak = agent.nan_streak  # the agent contract guarantees it (core/agent.py)
                    if bad_env_steps >= cfg.nan_patience or nan_streak >= cfg.nan_patience:
                        self._roll_back(bad_env_steps)
                        bad_env_steps = 0
                        rolled_back = True
                        break
                if rolled_back:
                    for cb in self.callbacks:
                        cb.on_start(self)
                    next_event = self._next_event()
                    continue
                if self.steps >= next_event:  # between two collect calls: the collector's state is whole
                    for cb in self.callbacks:
                        cb.on_steps(self)
                    next_event = self._next_event()
        progress.close()
        if self.interrupted:
            path = self.save_checkpoint()
            where = f"checkpoint {path}" if path else "no run directory, so no checkpoint"
            self.stop_reason = f"interrupted by {self.interrupted} at step {self.steps}"
            print(f"rlplaybook: {self.stop_reason}; wrote {where}"
                  + (f"; resume with: rlplaybook train --resume {self.run_dir}" if path else ""),
                  file=sys.stderr, flush=True)
            return self.summary()
        for cb in self.callbacks:
            cb.on_end(self)
        return self.summary()

    def _on_signal(self, name: str) -> None:
        self.interrupted = name
        self.stop_reason = self.stop_reason or f"interrupted by {name}"

    def _start_envs(self) -> None:
        """Start the collector: reset its envs; a resumed or rolled-back run then puts back
        each env's saved state and the observation it was about to act on."""
        state, self._env_state = self._env_state, None
        refused = self.collector.start(self.config.seed + self.steps, state)
        if refused is not None:
            print(f"rlplaybook: approximate resume, envs restarted with new seeds: {refused}",
                  file=sys.stderr, flush=True)

    def _roll_back(self, bad_env_steps: int) -> None:
        cfg = self.config
        what = (f"{bad_env_steps} env steps in a row with NaN/inf rewards or observations"
                if bad_env_steps >= cfg.nan_patience else
                f"{self.agent.nan_streak} updates in a row with NaN/inf gradients")
        if self.rollbacks >= cfg.nan_rollbacks:
            raise NonFiniteError(f"{what} at step {self.steps}, after {self.rollbacks} rollback(s) "
                                 f"with learning rates x{cfg.nan_lr_factor:g}; stopping (allowed: "
                                 f"nan_rollbacks={cfg.nan_rollbacks})")
        folder = os.path.join(self.run_dir, "checkpoints") if self.run_dir else ""
        files = checkpoint_files(folder) if folder else []
        if not files:
            raise NonFiniteError(f"{what} at step {self.steps} and no step checkpoint to roll back "
                                 f"to (set checkpoint_every); stopping")
        ckpt = load_checkpoint(files[-1])
        nan_total, rollbacks = self.nan_count(), self.rollbacks
        self.agent.load_state_dict(ckpt["agent"])
        self.load_state_dict(ckpt["trainer"])
        self.rollbacks = rollbacks + 1  # the checkpoint predates this rollback
        innermost(self.agent).nan_streak = 0  # a fresh start from the checkpoint
        changed = scale_learning_rates(self.agent, cfg.nan_lr_factor)
        self.env_nan_count = nan_total - self.agent.nan_count
        self._start_envs()
        self.logger.log({"optim/nan_count": self.nan_count(), "optim/rollbacks": self.rollbacks,
                         "optim/lr_factor": cfg.nan_lr_factor ** self.rollbacks}, self.steps)
        print(f"rlplaybook: {what}; rolled back to {os.path.basename(files[-1])} (step {self.steps}) "
              f"with learning rates x{cfg.nan_lr_factor:g} ({', '.join(changed) or 'none found'})",
              file=sys.stderr, flush=True)

    def nan_count(self) -> int:
        """optim/nan_count: skipped env steps plus skipped optimizer steps."""
        return self.env_nan_count + int(self.agent.nan_count)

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
        row = {**metrics, **self.episode_stats(), "optim/nan_count": self.nan_count(),
               "time/fps": self.fps(), "time/wall_clock": self.wall_clock()}
        self.logger.log(row, self.steps)

    def _next_event(self) -> int:
        due = [cb.next_due(self) for cb in self.callbacks]
        return min([d for d in due if d is not None], default=1 << 62)

    # ---- services the callbacks use -------------------------------------------------
    def evaluate(self, episodes: int | None = None) -> dict[str, float]:
        from rlplaybook.envs.sources import env_options

        if self._eval_envs is None:  # built once, kept between evaluations (evaluation.py)
            self._eval_envs = EvalEnvs(self.env_id, wrap=self.eval_wrap, **env_options(self.config))
        result = evaluate(self.agent, self.env_id, episodes or self.config.eval_episodes,
                          seed=eval_seed(self.config.seed), observers=self.eval_observers,
                          deterministic=self.config.eval_deterministic, env_set=self._eval_envs)
        result["time/wall_clock"] = self.wall_clock()
        self.last_eval = result
        self.logger.log(result, self.steps)
        return result

    def state_dict(self) -> dict[str, Any]:
        """Counters, every global RNG, and the envs' exact state (plain-data snapshots of
        each sub-env, the observation being acted on, the episode accumulators)."""
        state = {
            "steps": self.steps,
            "episodes": self.episodes,
            "recent_returns": list(self.recent_returns),
            "recent_lengths": list(self.recent_lengths),
            "wall_clock": self.wall_clock(),
            "torch_rng": torch.get_rng_state(),
            "numpy_rng": _numpy_global_state(),
            "python_rng": random.getstate(),
            "diagnostics": dict(self._diagnostics),
            "env_nan_count": self.env_nan_count,
            "rollbacks": self.rollbacks,  # resume lowers the config learning rates again
            "metrics_lines": self.logger.jsonl_lines,  # resume cuts metrics.jsonl back to these
            "last_eval": (None if self.last_eval is None else  # the summary's eval/ part
                          {k: v for k, v in self.last_eval.items() if not k.startswith("time/")}),
            "env": self.collector.state_dict(),  # env snapshots, obs, accumulators
            "callbacks": {cb.state_key: cb.state_dict() for cb in self.callbacks if cb.state_key},
        }
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.steps = int(state["steps"])
        self.episodes = int(state["episodes"])
        self.recent_returns.clear()
        self.recent_lengths.clear()
        self.recent_returns.extend(float(x) for x in state["recent_returns"])
        self.recent_lengths.extend(int(x) for x in state["recent_lengths"])
        self.wall_offset = float(state["wall_clock"])
        torch.set_rng_state(state["torch_rng"])
        if "numpy_rng" in state:
            np.random.set_state(_numpy_global_from(state["numpy_rng"]))
        if "python_rng" in state:
            random.setstate(_python_rng_from(state["python_rng"]))
        self._diagnostics = dict(state.get("diagnostics", {}))
        self.env_nan_count = int(state.get("env_nan_count", 0))
        self.rollbacks = int(state.get("rollbacks", 0))
        last_eval = state.get("last_eval")
        self.last_eval = dict(last_eval) if last_eval is not None else None
        self._env_state = state.get("env", {"snapshots": None, "refused": "an older checkpoint"})
        saved = state.get("callbacks", {})
        for cb in self.callbacks:
            if cb.state_key and cb.state_key in saved:
                cb.load_state_dict(saved[cb.state_key])

    def save_checkpoint(self, final: bool = False, summary: dict[str, Any] | None = None) -> str | None:
        """A step checkpoint, or final.pt with the run's summary (so a crash before
        summary.json is written loses nothing: resume writes it from here)."""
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
        if summary is not None:
            payload["summary"] = summary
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
        out.update(self.collector.summary())
        out.update({
            "time/steps": self.steps,
            "time/wall_clock": self.wall_clock(),
            "time/fps": self.fps(),
            "episodes": self.episodes,
        })
        if self.stop_reason:
            out["stop_reason"] = self.stop_reason
        return out


def _numpy_global_state() -> dict[str, Any]:
    name, keys, pos, has_gauss, cached = np.random.get_state()
    return {"name": name, "keys": keys, "pos": int(pos), "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached)}


def _numpy_global_from(state: dict[str, Any]) -> tuple:
    keys = state["keys"]
    keys = keys.numpy() if isinstance(keys, torch.Tensor) else np.asarray(keys)
    return (str(state["name"]), keys.astype(np.uint32), int(state["pos"]), int(state["has_gauss"]),
            float(state["cached_gaussian"]))


def _python_rng_from(state: Any) -> tuple:
    version, internal, gauss = state
    return int(version), tuple(int(x) for x in internal), gauss


def global_rng_state() -> dict[str, Any]:
    """torch's, numpy's and Python's global RNG states as checkpointable plain data (a Ray
    env runner's, which a SAC policy samples from; the Trainer's own are in its state_dict)."""
    return {"torch_rng": torch.get_rng_state(), "numpy_rng": _numpy_global_state(),
            "python_rng": random.getstate()}


def set_global_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch_rng"])
    np.random.set_state(_numpy_global_from(state["numpy_rng"]))
    random.setstate(_python_rng_from(state["python_rng"]))
