"""On-policy training with Ray env runners: W workers x E envs each, one learner.

Acme's split: the runner is an actor (acts, observes), the learner learns. Each runner holds
the very same agent class as a single-process run, built with E envs, so acting, the rollout
buffer and GAE are the library's own code. Per iteration:

    1. learner: theta -> ray.put once (the weights broadcast)
    2. every runner: load theta; n_steps vector steps of act / env.step / observe on its
       E envs; GAE on its own rows with V_theta (the same theta the learner holds, so the
       advantages equal what the learner would compute); return the rollout arrays
    3. learner: the W rollouts side by side = one rollout of W*E envs; learn() (PPO's or
       A2C's loss, unchanged); log; next iteration

Off-policy algorithms (dqn, sac, td3) use the same runners for collection only: each
iteration the learner broadcasts its networks (modules only: each runner keeps its own
random generators), every runner steps its E envs `collect_steps` times with `act` (random
until `learning_starts`, counted in the run's steps) and returns the transitions; the
learner feeds them to its replay step by step and calls `update()` after each, as the
Trainer would. The policy that collected a batch is at most one iteration old, which
off-policy learning tolerates.

Runner w steps envs seeded `seed + w*E + j`, exactly the seeds a single vector env of W*E
envs would use. Observation normalization and recurrent policies are refused (their state
would have to be merged across runners); reward scaling keeps per-runner statistics.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import replace
from typing import Any

import numpy as np

from rlplaybook.core.agent import Transition
from rlplaybook.core.errors import ConfigError

ROLLOUT_FIELDS = ("obs", "actions", "rewards", "terminated", "truncated", "values", "log_probs",
                  "truncation_values", "advantages", "returns", "deltas", "action_masks")


def check_distributable(spec: Any) -> None:
    from rlplaybook.algos.off_policy import OffPolicyAgent
    from rlplaybook.algos.on_policy import OnPolicyAgent
    from rlplaybook.algos.registry import get_algorithm

    cls = get_algorithm(spec.algo)
    on_policy = issubclass(cls, OnPolicyAgent) and cls.uses_rollout_buffer
    if not (on_policy or issubclass(cls, OffPolicyAgent)):
        raise ConfigError(f"distributed rollouts support ppo, a2c (rollouts) and dqn, sac, td3 "
                          f"(collection), not {spec.algo!r}")
    if getattr(spec.agent, "her", False):
        raise ConfigError("distributed rollouts do not support her=true yet (relabelling needs whole "
                          "episodes in one replay)")
    for key in ("normalize_obs", "recurrent"):
        if getattr(spec.agent, key, False):
            raise ConfigError(f"distributed rollouts do not support {key}=true yet (its state lives "
                              "in each runner)")
    from rlplaybook.experiment.extensions import Extension, build_extensions

    for ext in build_extensions(spec):  # trackers and alerts ride along; task changes do not yet
        hooks = [h for h in ("wrap_env", "wrap_agent", "callbacks")
                 if getattr(type(ext), h) is not getattr(Extension, h)]
        if hooks:
            raise ConfigError(f"distributed rollouts do not support the {ext.key!r} extension yet "
                              f"(it hooks {', '.join(hooks)}); turn it off for --ray-workers")


def _with_envs(spec: Any, n_envs: int, seed: int) -> Any:
    return replace(spec, trainer=replace(spec.trainer, n_envs=n_envs, seed=seed))


class EnvRunner:
    """One Ray actor: E envs and an acting copy of the agent."""

    def __init__(self, config: dict[str, Any], worker: int, envs_per_worker: int) -> None:
        import torch

        from rlplaybook.experiment.run import build_agent, make_train_envs, resolve

        torch.set_num_threads(1)
        sets = {k: v for k, v in config.items() if k not in ("algo", "env")}
        spec = resolve(config["algo"], config["env"], sets=sets)
        self.spec = _with_envs(spec, envs_per_worker, spec.trainer.seed + worker * envs_per_worker)
        self.agent = build_agent(self.spec, extensions=[])
        self.envs = make_train_envs(self.spec, extensions=[])
        self.obs, _ = self.envs.reset(seed=self.spec.trainer.seed)
        self.ep_return = np.zeros(envs_per_worker)
        self.ep_length = np.zeros(envs_per_worker, dtype=np.int64)

    def step(self, returns: list, lengths: list) -> Transition:
        """One vector step with the Trainer's conventions (true final obs swapped in; finished
        episodes' returns and lengths appended)."""
        from rlplaybook.experiment.trainer import _with_final_obs

        obs = self.obs
        action = self.agent.act(obs)
        next_obs, reward, terminated, truncated, info = self.envs.step(action)
        done = terminated | truncated
        real_next = _with_final_obs(next_obs, info, done) if done.any() else next_obs
        self.ep_return += reward
        self.ep_length += 1
        if done.any():
            returns.extend(self.ep_return[done].tolist())
            lengths.extend(self.ep_length[done].tolist())
            self.ep_return[done] = 0.0
            self.ep_length[done] = 0
        self.obs = next_obs
        return Transition(obs, action, reward, real_next, terminated, truncated, info)

    def collect(self, weights: dict[str, Any], steps_done: int) -> dict[str, Any]:
        """On-policy: one full rollout with the broadcast weights, GAE'd, back to the learner."""
        agent = self.agent
        missing, unexpected = agent.net.load_state_dict(weights, strict=False)
        assert not unexpected and all(k.endswith("_extra_state") for k in missing), (missing, unexpected)
        agent.steps = steps_done  # schedules read the run's progress
        returns, lengths = [], []
        start = time.perf_counter()
        while not agent.buffer.full:
            agent.observe(self.step(returns, lengths))
        buf = agent.buffer
        c = agent.config
        buf.compute_returns_and_advantages(agent.predict_values(agent._last_next_obs), c.gamma,
                                           c.gae_lambda)
        out = {f: None if getattr(buf, f) is None else getattr(buf, f).copy() for f in ROLLOUT_FIELDS}
        buf.reset()
        return {"rollout": out, "returns": returns, "lengths": lengths,
                "seconds": time.perf_counter() - start}

    def collect_transitions(self, weights: dict[str, Any], steps_done: int, n_steps: int) -> dict[str, Any]:
        """Off-policy: `n_steps` vector steps with the broadcast networks; the transitions back."""
        agent = self.agent
        for name, state in weights.items():
            getattr(agent, name).load_state_dict(state)
        agent.steps = steps_done  # random actions until learning_starts, schedules by progress
        fields = ("obs", "action", "reward", "next_obs", "terminated", "truncated")
        rows: dict[str, list] = {k: [] for k in fields}
        returns, lengths = [], []
        for _ in range(n_steps):
            t = self.step(returns, lengths)
            for key in fields:
                rows[key].append(getattr(t, key))
            agent.steps += self.spec.trainer.n_envs
        return {"transitions": {k: _stack_time(v) for k, v in rows.items()}, "returns": returns,
                "lengths": lengths}

    def close(self) -> None:
        self.envs.close()


def _stack_time(values: list[Any]) -> Any:
    if isinstance(values[0], dict):
        return {k: np.stack([v[k] for v in values]) for k in values[0]}
    return np.stack(values)


def _stack(rollouts: list[dict[str, Any]], field: str) -> Any:
    parts = [r[field] for r in rollouts]
    if parts[0] is None:
        return None
    if isinstance(parts[0], dict):
        return {k: np.concatenate([p[k] for p in parts], axis=1) for k in parts[0]}
    return np.concatenate(parts, axis=1)  # [n_steps, envs]: runners side by side


class DistributedPPO:
    """The learner side: runners as Ray actors, one agent with W*E envs' worth of rollout."""

    def __init__(self, spec: Any, workers: int, envs_per_worker: int, address: str | None = None) -> None:
        if workers < 1 or envs_per_worker < 1:
            raise ConfigError(f"workers ({workers}) and envs_per_worker ({envs_per_worker}) must be >= 1")
        check_distributable(spec)
        from rlplaybook.distributed.local_ray import ray_init
        from rlplaybook.experiment.run import build_agent

        self.ray = ray_init(address)
        self.spec = _with_envs(spec, workers * envs_per_worker, spec.trainer.seed)
        self.learner = build_agent(self.spec, extensions=[])
        remote = self.ray.remote(num_cpus=1)(EnvRunner)
        config = spec.to_dict()
        self.runners = [remote.remote(config, w, envs_per_worker) for w in range(workers)]
        self.steps = 0
        self.steps_per_iteration = workers * envs_per_worker * spec.agent.n_steps

    def iteration(self) -> dict[str, Any]:
        ray, learner = self.ray, self.learner
        start = time.perf_counter()
        # tensors only: each runner keeps its own act_rng (the net's extra state), else every
        # runner would draw the same action noise
        weights = ray.put({k: v.detach().cpu() for k, v in learner.net.state_dict().items()
                           if hasattr(v, "detach")})
        results = ray.get([r.collect.remote(weights, self.steps) for r in self.runners])
        collect_s = time.perf_counter() - start
        buf = learner.buffer
        for field in ROLLOUT_FIELDS:
            stacked = _stack([r["rollout"] for r in results], field)
            if stacked is None:
                continue
            if isinstance(stacked, dict):
                for k, v in stacked.items():
                    buf.obs[k][:] = v
            else:
                getattr(buf, field)[:] = stacked
        buf.pos, buf.ready = buf.n_steps, True
        batch = buf.n_steps * buf.n_envs
        self.steps += batch
        learner.steps = self.steps
        metrics = learner.learn()
        buf.reset()
        learner.updates += 1
        returns = [x for r in results for x in r["returns"]]
        lengths = [x for r in results for x in r["lengths"]]
        return {"metrics": metrics, "returns": returns, "lengths": lengths, "collect_s": collect_s,
                "iteration_s": time.perf_counter() - start, "steps": batch}

    def close(self) -> None:
        for r in self.runners:
            self.ray.kill(r)


class DistributedOffPolicy:
    """Off-policy learner fed by Ray runners' transitions (W runners x E envs)."""

    def __init__(self, spec: Any, workers: int, envs_per_worker: int, address: str | None = None,
                 collect_steps: int = 64) -> None:
        if workers < 1 or envs_per_worker < 1 or collect_steps < 1:
            raise ConfigError(f"workers ({workers}), envs_per_worker ({envs_per_worker}) and "
                              f"collect_steps ({collect_steps}) must be >= 1")
        check_distributable(spec)
        import torch

        from rlplaybook.distributed.local_ray import ray_init
        from rlplaybook.experiment.run import build_agent

        self.ray = ray_init(address)
        self.spec = _with_envs(spec, workers * envs_per_worker, spec.trainer.seed)
        self.learner = build_agent(self.spec, extensions=[])
        self.modules = [n for n in self.learner.checkpointed
                        if isinstance(getattr(self.learner, n), torch.nn.Module)]
        remote = self.ray.remote(num_cpus=1)(EnvRunner)
        config = spec.to_dict()
        self.runners = [remote.remote(config, w, envs_per_worker) for w in range(workers)]
        self.collect_steps = collect_steps
        self.steps_per_iteration = workers * envs_per_worker * collect_steps
        self.steps = 0

    def iteration(self) -> dict[str, Any]:
        ray, learner = self.ray, self.learner
        start = time.perf_counter()
        weights = ray.put({n: getattr(learner, n).state_dict() for n in self.modules})
        results = ray.get([r.collect_transitions.remote(weights, self.steps, self.collect_steps)
                           for r in self.runners])
        collect_s = time.perf_counter() - start
        batch = {k: _stack([r["transitions"] for r in results], k)
                 for k in ("obs", "action", "reward", "next_obs", "terminated", "truncated")}
        metrics: dict[str, float] = {}
        for t in range(self.collect_steps):
            step = {k: ({kk: vv[t] for kk, vv in v.items()} if isinstance(v, dict) else v[t])
                    for k, v in batch.items()}
            learner.observe(Transition(step["obs"], step["action"], step["reward"], step["next_obs"],
                                       step["terminated"], step["truncated"], {}))
            out = learner.update()
            if out is not None:
                metrics = out
        self.steps = learner.steps
        return {"metrics": metrics, "returns": [x for r in results for x in r["returns"]],
                "lengths": [x for r in results for x in r["lengths"]], "collect_s": collect_s,
                "iteration_s": time.perf_counter() - start, "steps": self.steps_per_iteration}

    def close(self) -> None:
        for r in self.runners:
            self.ray.kill(r)


def make_distributed(spec: Any, workers: int, envs_per_worker: int, address: str | None = None) -> Any:
    from rlplaybook.algos.on_policy import OnPolicyAgent
    from rlplaybook.algos.registry import get_algorithm

    check_distributable(spec)
    if issubclass(get_algorithm(spec.algo), OnPolicyAgent):
        return DistributedPPO(spec, workers, envs_per_worker, address)
    return DistributedOffPolicy(spec, workers, envs_per_worker, address)


def train_distributed(spec: Any, run_dir: str, workers: int, envs_per_worker: int,
                      address: str | None = None, console: bool = False) -> dict[str, Any]:
    """Train to `spec.trainer.total_steps` with Ray runners; writes metrics.jsonl, final
    evaluation and final.pt like an ordinary run, so `rlplaybook eval/report/compare` read it."""

    import yaml

    from rlplaybook.envs.sources import env_options
    from rlplaybook.experiment.checkpoint import atomic_write_text, save_checkpoint
    from rlplaybook.experiment.evaluation import eval_seed, evaluate
    from rlplaybook.experiment.extensions import build_extensions
    from rlplaybook.experiment.run import _checkpoint_meta, _write_summary, peak_rss_mb
    from rlplaybook.track.logger import Logger

    trainer = make_distributed(spec, workers, envs_per_worker, address)
    os.makedirs(run_dir, exist_ok=True)
    atomic_write_text(os.path.join(run_dir, "config.yaml"),
                      yaml.safe_dump(trainer.spec.to_dict(), sort_keys=False))
    logger = Logger.for_run(run_dir, spec.trainer.tensorboard, console=console)
    extensions = build_extensions(spec)
    for ext in extensions:
        for backend in ext.backends(run_dir):
            logger.add_backend(backend)
    window: list[float] = []
    start = time.perf_counter()
    collect_s = 0.0
    episodes = 0
    iterations = math.ceil(spec.trainer.total_steps / trainer.steps_per_iteration)
    try:
        for _ in range(iterations):
            out = trainer.iteration()
            collect_s += out["collect_s"]
            episodes += len(out["returns"])
            window = (window + out["returns"])[-spec.trainer.episode_window:]
            elapsed = time.perf_counter() - start
            row = {**out["metrics"], "time/fps": trainer.steps / elapsed, "time/wall_clock": elapsed,
                   "distributed/collect_fps": out["steps"] / out["collect_s"]}
            if window:
                row.update({"episode/return_mean": float(np.mean(window)),
                            "episode/return_median": float(np.median(window))})
            logger.log(row, trainer.steps)
        result = evaluate(trainer.learner, spec.env, spec.trainer.eval_episodes,
                          seed=eval_seed(spec.trainer.seed), **env_options(spec.trainer))
        logger.log(result, trainer.steps)
        save_checkpoint(os.path.join(run_dir, "checkpoints", "final.pt"),
                        {**_checkpoint_meta(trainer.spec), "steps": trainer.steps,
                         "agent": trainer.learner.state_dict(),
                         "trainer": {"steps": trainer.steps, "episodes": episodes, "recent_returns": window,
                                     "recent_lengths": [], "wall_clock": time.perf_counter() - start}})
    finally:
        logger.close()
        trainer.close()
    wall = time.perf_counter() - start
    summary = {**{k: v for k, v in result.items() if k.startswith("eval/")},
               "episode/return_mean": float(np.mean(window)) if window else float("nan"),
               "time/steps": trainer.steps, "time/wall_clock": wall, "time/fps": trainer.steps / wall,
               "distributed/workers": workers, "distributed/envs_per_worker": envs_per_worker,
               "distributed/collect_seconds": collect_s, "episodes": episodes,
               "memory/peak_rss_mb": peak_rss_mb()}
    for ext in extensions:
        summary.update(ext.summary())
    _write_summary(run_dir, summary)
    return summary


def train_on_ray(spec: Any, run_dir: str | None, workers: int, address: str | None = None,
                 overwrite: bool = False) -> tuple[dict[str, Any], str]:
    """`rlplaybook train ... --ray-workers W`: the run's n_envs split over W runners, into a
    run directory owned and locked by the same rules as a local run (experiment/rundir.py)."""
    from rlplaybook.experiment.run import default_run_dir
    from rlplaybook.experiment.rundir import RunLock, check_target, remove_run_files

    if workers < 1:
        raise ConfigError(f"--ray-workers {workers} must be at least 1")
    n_envs = spec.trainer.n_envs
    if n_envs % workers:
        raise ConfigError(f"n_envs={n_envs} does not split over --ray-workers {workers}: use a "
                          "multiple of the workers")
    check_distributable(spec)
    run_dir = run_dir or default_run_dir(spec)
    replacing = check_target(run_dir, overwrite)
    import ray

    os.makedirs(run_dir, exist_ok=True)
    started_here = not ray.is_initialized()
    try:
        with RunLock(run_dir):
            if replacing:
                remove_run_files(run_dir)
            return train_distributed(spec, run_dir, workers, n_envs // workers, address), run_dir
    finally:
        if started_here:
            ray.shutdown()
