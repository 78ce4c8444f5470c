"""Evaluation on a separate vector env with fixed seeds, so every evaluation of a run sees
the same start states and differences between evaluations are the agent's.

Greedy by default (`act(deterministic=True)`). `deterministic=False` (the trainer field
`eval_deterministic=false`) samples actions from the policy through the agent's `act_sampled(obs,
rng)` with a generator of its own, seeded from the evaluation seed: repeatable, and it moves no
training state or RNG, so a run trains the same whichever mode evaluates it. Why an option:
a greedy policy can loop where the policy it learnt does not (MiniGrid, docs/atari.md). Every
result says which mode produced it (`eval/deterministic`).

`evaluate` is the one place that decides which episodes count (a quota per env, so the
result does not depend on which env finishes first). Whatever else an evaluation reports
about those episodes comes through an `EvalObserver`: it names a per-step info key to sum
over each counted episode and turns the sums into metrics of the same result (the
constraint extension's `eval/cost_return`).

A Trainer evaluates many times with the same seed: `EvalEnvs` keeps its env set between
evaluations instead of building one each time (k + 1 `gym.make` calls per evaluation: model
and ROM loads for MuJoCo and Atari), and starts every evaluation from a plain-data snapshot taken right after
the first `reset(seed)`, so a wrapper that keeps state across episodes cannot make a later
evaluation see other start states than a freshly built env would (envs whose state is not
plain data are reset with the seed again instead)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from rlplaybook.core.errors import ConfigError
from rlplaybook.envs.make import make_vec_env
from rlplaybook.experiment.guards import finite_checker, zero_non_finite

# an evaluation episode of an env without its own time limit ends here
EVAL_TIME_LIMIT = 10_000
EVAL_SEED_OFFSET = 1_000_000  # evaluation episodes never share seeds with training ones
# sampled evaluation draws from SeedSequence((seed, SAMPLING_STREAM)): a stream apart from the
# env's own (gymnasium seeds an env's np_random from SeedSequence(seed))
SAMPLING_STREAM = 0x5A3D


def eval_seed(seed: int) -> int:
    return seed + EVAL_SEED_OFFSET


def sampling_rng(seed: int) -> np.random.Generator:
    """The generator a sampled evaluation with env seed `seed` draws its actions from."""
    return np.random.default_rng(np.random.SeedSequence((seed, SAMPLING_STREAM)))


def check_sampled_evaluation(agent: Any, algo: str | None = None) -> None:
    """ConfigError unless `agent` (an instance or class) can act sampled for evaluation."""
    if not hasattr(agent, "act_sampled"):
        from rlplaybook.algos.registry import algorithm_names, get_algorithm

        name = algo or getattr(agent, "name", type(agent).__name__)
        able = [n for n in algorithm_names() if hasattr(get_algorithm(n), "act_sampled")]
        raise ConfigError(f"eval_deterministic=false: {name} has no sampled evaluation policy "
                          f"(allowed with: {', '.join(able)}); use eval_deterministic=true")


class EvalObserver:
    """Sums `info[info_key]` over each counted evaluation episode; `metrics(sums, prefix)`
    turns the per-episode sums (in the order the episodes were counted) into result keys."""

    info_key: str = ""

    def metrics(self, sums: np.ndarray, prefix: str) -> dict[str, float]:
        raise NotImplementedError


def _step_values(info: dict, key: str, done: np.ndarray) -> np.ndarray:
    """info[key] per env for this step. An env whose episode just ended reports its last
    step under info["final_info"] (SAME_STEP autoreset: `info` already holds the reset's)."""
    out = np.zeros(len(done))
    for source, rows in ((info, ~done), (info.get("final_info", {}), done)):
        if key in source:
            present = np.asarray(source.get(f"_{key}", np.ones(len(done), bool)), dtype=bool) & rows
            out[present] = np.asarray(source[key], dtype=np.float64)[present]
    return out


class EvalEnvs:
    """The evaluation env set of one run, built on first use and kept (module docstring);
    `make_vec_env`'s arguments. `close()` releases it (a later evaluation builds it again)."""

    def __init__(self, env_id: str, env_kwargs: dict | None = None, frame_stack: int = 1,
                 wrap: Callable[[Any, int], Any] | None = None, env_imports: Sequence[str] = (),
                 env_wrappers: Sequence[Any] = (), drop_obs_keys: Sequence[str] = (),
                 atari_wrappers: str = "auto", vectorization: str = "auto") -> None:
        self.env_id = env_id
        self.options = dict(env_kwargs=env_kwargs, frame_stack=frame_stack, wrap=wrap,
                            env_imports=env_imports, env_wrappers=env_wrappers,
                            drop_obs_keys=drop_obs_keys, atari_wrappers=atari_wrappers,
                            vectorization=vectorization)
        self.envs: Any = None
        self._start: tuple[int, list[Any], Any] | None = None  # (seed, snapshots, first obs)

    def start(self, n_envs: int, seed: int, remember: bool = True) -> tuple[Any, Any]:
        """(envs, first observation) of `n_envs` envs as `reset(seed=seed)` leaves them
        (`remember=False`: an env set used once, so no snapshot is taken)."""
        if self.envs is None or self.envs.num_envs != n_envs:
            self.close()
            self.envs = make_vec_env(self.env_id, n_envs, default_time_limit=EVAL_TIME_LIMIT,
                                     training=False, **self.options)
        if self._start is not None and self._start[0] == seed:
            self.envs.call("restore_snapshot", self._start[1])
            return self.envs, _copy(self._start[2])
        obs, _ = self.envs.reset(seed=seed)
        snaps = list(self.envs.call("snapshot")) if remember and hasattr(self.envs, "call") else []
        captured = len(snaps) == n_envs and all("state" in snap for snap in snaps)
        self._start = (seed, [snap["state"] for snap in snaps], _copy(obs)) if captured else None
        return self.envs, obs

    def close(self) -> None:
        if self.envs is not None:
            self.envs.close()
        self.envs, self._start = None, None


def _copy(obs: Any) -> Any:
    return {k: v.copy() for k, v in obs.items()} if isinstance(obs, dict) else obs.copy()


def evaluate(
    agent: Any,
    env_id: str,
    episodes: int,
    seed: int,
    env_kwargs: dict | None = None,
    max_parallel: int = 8,
    frame_stack: int = 1,
    wrap: Callable[[Any, int], Any] | None = None,
    prefix: str = "eval",
    observers: Sequence[EvalObserver] = (),
    env_imports: Sequence[str] = (),
    env_wrappers: Sequence[Any] = (),
    drop_obs_keys: Sequence[str] = (),
    atari_wrappers: str = "auto",
    deterministic: bool = True,
    vectorization: str = "auto",
    env_set: EvalEnvs | None = None,
) -> dict[str, float]:
    """Greedy episodes (`deterministic=False`: actions sampled from the policy, see the module
    docstring); metrics under `prefix/` (held-out evaluations use their own).
    `env_imports`, `env_wrappers`, `drop_obs_keys`: the run's trainer fields of those names
    (`envs.sources.env_options(cfg)`), so the evaluation env is built like the training one.
    `env_set`: a kept `EvalEnvs` to evaluate on (its own build arguments then replace
    `env_id` ... `vectorization`); without one, an env set is built and closed here."""
    rng = None
    if not deterministic:
        check_sampled_evaluation(agent)
        rng = sampling_rng(seed)
    k = min(episodes, max_parallel)
    quota = np.array([episodes // k + (i < episodes % k) for i in range(k)])
    own = env_set is None
    if own:
        env_set = EvalEnvs(env_id, env_kwargs, frame_stack, wrap, env_imports, env_wrappers,
                           drop_obs_keys, atari_wrappers, vectorization)
    try:
        envs, obs = env_set.start(k, seed, remember=not own)
        returns: list[float] = []
        lengths: list[int] = []
        successes: list[float] = []
        finished = np.zeros(k, dtype=np.int64)
        ep_return = np.zeros(k)
        ep_length = np.zeros(k, dtype=np.int64)
        recurrent = getattr(agent, "recurrent", False)  # memory must reset per episode
        starts = np.ones(k, dtype=bool)
        obs_ok = finite_checker(envs.single_observation_space)
        nan_steps = 0
        keys = sorted({o.info_key for o in observers})
        running = {key: np.zeros(k) for key in keys}  # this episode's sum, per env
        sums: dict[str, list[float]] = {key: [] for key in keys}  # per counted episode
        while not (finished >= quota).all():
            memory = {"episode_starts": starts} if recurrent else {}
            if rng is None:
                action = agent.act(obs, deterministic=True, **memory)
            else:
                action = agent.act_sampled(obs, rng, **memory)
            obs, reward, terminated, truncated, info = envs.step(action)
            if not np.isfinite(reward).all():  # guarded as in training: zeroed and counted
                nan_steps += 1
                reward = np.nan_to_num(reward, nan=0.0, posinf=0.0, neginf=0.0)
            if obs_ok is not None and not obs_ok(obs):
                nan_steps += 1
                obs = zero_non_finite(obs)
            starts = terminated | truncated
            ep_return += reward
            ep_length += 1
            for key in keys:
                running[key] += _step_values(info, key, starts)
            for i in np.flatnonzero(starts):
                if finished[i] < quota[i]:
                    returns.append(float(ep_return[i]))
                    lengths.append(int(ep_length[i]))
                    for key in keys:
                        sums[key].append(float(running[key][i]))
                    final_info = info.get("final_info", {})
                    if "is_success" in final_info:
                        successes.append(float(final_info["is_success"][i]))
                    finished[i] += 1
                ep_return[i] = 0.0
                ep_length[i] = 0
                for key in keys:
                    running[key][i] = 0.0
    finally:
        if own:
            env_set.close()
    r = np.asarray(returns)
    out = {
        f"{prefix}/return_mean": float(r.mean()) if r.size else float("nan"),
        f"{prefix}/return_std": float(r.std()) if r.size else float("nan"),
        f"{prefix}/len_mean": float(np.mean(lengths)) if lengths else float("nan"),
        f"{prefix}/episodes": int(r.size),
        f"{prefix}/deterministic": bool(deterministic),  # which policy produced the numbers
    }
    if successes:
        out[f"{prefix}/success_rate"] = float(np.mean(successes))
    if nan_steps:
        out[f"{prefix}/nan_count"] = nan_steps
    for observer in observers:
        out.update(observer.metrics(np.asarray(sums[observer.info_key]), prefix))
    return out
