"""Ray env runners: a collector (experiment/collector.py) of W actors x E envs each.

Acme's split: a runner acts and observes, the learner learns. Each runner holds the very same
agent class as a single-process run, built with E envs, and steps them with the very same
`VectorEnvCollector` the Trainer uses in process (act, env step, true final observation, NaN
check, episode accumulators). The Trainer drives `RayCollector` like any collector, so
evaluation, checkpoints, early stop, NaN guards and rollback, alerts, trackers and `--resume`
are the Trainer's, the same as for a local run. One `collect` call is one round:

    1. learner: its acting weights -> ray.put once (the broadcast)
    2. on-policy (ppo, a2c): every runner loads them and fills its rollout buffer (n_steps
       vector steps of act / step / observe on its E envs, V(s_T) bootstraps included);
       the learner stacks the W rollouts side by side (one rollout of W*E envs), hands it to
       `observe_rollout`, and its unchanged `update()` computes GAE with the same weights and
       learns (PPO's or A2C's loss).
       off-policy (dqn, sac, td3): every runner steps `ray_collect_steps` times with `act`
       (random until learning_starts, counted in the run's steps) and returns the
       transitions; the learner observes them step by step and calls `update()` after each,
       as the Trainer does in process. The policy that collected a round is at most one
       round old, which off-policy learning tolerates.

Runner w steps envs seeded `seed + w*E + j`, exactly the seeds a single vector env of W*E
envs would use; its agent is seeded `seed + w*E`. A checkpoint holds each runner's state
(env snapshots, observation, episode accumulators, its agent's acting state and its process's
global RNGs), taken between rounds, so a resumed run continues exactly.

Faults: a runner that dies (its process killed, its node lost) or takes longer than
`ray_timeout` for a round is killed and replaced by a fresh one (new env seeds), and the
round it was collecting is dropped and collected again by the replacement; up to
`ray_restarts` times in a run, then the run stops with an error. Both are counted
(`ray/runner_restarts`, `ray/dropped_rollouts`: a metrics line when it happens, and
summary.json). Observation normalization and recurrent policies are refused (their state
would have to be merged across runners); reward scaling keeps per-runner statistics.
"""

from __future__ import annotations

import sys
import time
from dataclasses import replace
from typing import Any

import numpy as np

from rlplaybook.core.agent import Transition
from rlplaybook.core.errors import ConfigError, EnvError, RLPlaybookError
from rlplaybook.experiment.collector import Collected

TRANSITION_FIELDS = ("obs", "action", "reward", "next_obs", "terminated", "truncated")


def check_distributable(spec: Any) -> None:
    """ConfigError unless `spec` can run with `ray_workers` runners (before anything is written)."""
    from rlplaybook.algos.off_policy import OffPolicyAgent
    from rlplaybook.algos.on_policy import OnPolicyAgent
    from rlplaybook.algos.registry import get_algorithm

    workers, n_envs = spec.trainer.ray_workers, spec.trainer.n_envs
    if workers < 1:
        raise ConfigError(f"--ray-workers {workers} must be at least 1")
    if n_envs % workers:
        raise ConfigError(f"n_envs={n_envs} does not split over --ray-workers {workers}: use a "
                          "multiple of the workers")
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
    if spec.trainer.env_python_only:
        raise ConfigError(f"--ray-workers needs an env other processes can build; this one is "
                          f"{spec.trainer.env_python_only}")
    from rlplaybook.experiment.extensions import Extension, build_extensions

    for ext in build_extensions(spec):  # trackers and alerts ride along; task changes do not yet
        hooks = [h for h in ("wrap_env", "wrap_agent", "callbacks")
                 if getattr(type(ext), h) is not getattr(Extension, h)]
        if hooks:
            raise ConfigError(f"distributed rollouts do not support the {ext.key!r} extension yet "
                              f"(it hooks {', '.join(hooks)}); turn it off for --ray-workers")


def is_on_policy(algo: str) -> bool:
    from rlplaybook.algos.on_policy import OnPolicyAgent
    from rlplaybook.algos.registry import get_algorithm

    return issubclass(get_algorithm(algo), OnPolicyAgent)


def acting_weights(agent: Any) -> dict[str, Any]:
    """What a runner needs to act as `agent` does: tensors only, so each runner keeps its own
    acting RNG (the ActorCritic's extra state; the off-policy generators are not modules)."""
    import torch

    if hasattr(agent, "take_rollout"):
        return {k: v.detach().cpu() for k, v in agent.net.state_dict().items() if hasattr(v, "detach")}
    return {name: getattr(agent, name).state_dict() for name in agent.checkpointed
            if isinstance(getattr(agent, name), torch.nn.Module)}


class EnvRunner:
    """One Ray actor: E envs stepped by a `VectorEnvCollector`, and an acting copy of the agent.

    `config` is the run's `RunSpec.to_dict()`; runner `worker` of a run with E envs per runner."""

    def __init__(self, config: dict[str, Any], worker: int, envs_per_worker: int,
                 total_envs: int | None = None) -> None:
        import torch

        from rlplaybook.experiment.collector import VectorEnvCollector
        from rlplaybook.experiment.run import build_agent, make_train_envs, resolve

        torch.set_num_threads(1)
        sets = {k: v for k, v in config.items() if k not in ("algo", "env", "ray_workers")}
        spec = resolve(config["algo"], config["env"], sets=sets)
        seed = spec.trainer.seed + worker * envs_per_worker
        self.spec = replace(spec, trainer=replace(spec.trainer, n_envs=envs_per_worker, seed=seed))
        self.worker, self.envs_per_worker = worker, envs_per_worker
        self.total_envs = total_envs or envs_per_worker  # agent.steps advance by all runners' envs
        self.agent = build_agent(self.spec, extensions=[])
        self.collector = VectorEnvCollector(make_train_envs(self.spec, extensions=[]))
        self.collector.start(seed, None)

    def start(self, seed: int, state: dict[str, Any] | None) -> str | None:
        """Reset the envs with `seed` (env j: seed + j), then restore `state()` if given;
        returns why the envs could not be restored exactly, or None."""
        from rlplaybook.experiment.trainer import set_global_rng_state

        refused = self.collector.start(seed, None if state is None else state["envs"])
        if state is not None:
            self.agent.load_state_dict(state["agent"])
            set_global_rng_state(state["rng"])
        return refused

    def state(self) -> dict[str, Any]:
        from rlplaybook.experiment.trainer import global_rng_state

        return {"envs": self.collector.state_dict(), "agent": self.agent.state_dict(),
                "rng": global_rng_state()}

    def collect(self, weights: dict[str, Any], steps_done: int) -> dict[str, Any]:
        """On-policy: one full rollout with the broadcast weights."""
        agent = self.agent
        missing, unexpected = agent.net.load_state_dict(weights, strict=False)
        assert not unexpected and all(k.endswith("_extra_state") for k in missing), (missing, unexpected)
        agent.steps = steps_done  # schedules read the run's progress
        returns, lengths, nonfinite, steps = [], [], 0, 0
        start = time.perf_counter()
        while not agent.buffer.full:
            item = self.collector.step(agent)
            steps += 1
            if item.transition is not None:
                agent.observe(item.transition)
            else:
                nonfinite += 1
            if len(item.returns):
                returns.extend(item.returns.tolist())
                lengths.extend(item.lengths.tolist())
        return {"rollout": agent.take_rollout(), "returns": returns, "lengths": lengths,
                "nonfinite": nonfinite, "vector_steps": steps, "seconds": time.perf_counter() - start}

    def collect_transitions(self, weights: dict[str, Any], steps_done: int, n_steps: int) -> list[tuple]:
        """Off-policy: `n_steps` vector steps with the broadcast networks; per step the
        transition's arrays (None where it was not finite) and the episodes that ended."""
        agent = self.agent
        for name, state in weights.items():
            getattr(agent, name).load_state_dict(state)
        agent.steps = steps_done  # random actions until learning_starts, schedules by progress
        out = []
        for _ in range(n_steps):
            item = self.collector.step(agent)
            t = item.transition
            out.append((None if t is None else tuple(getattr(t, k) for k in TRANSITION_FIELDS),
                        item.returns, item.lengths))
            agent.steps += self.total_envs
        return out

    def pid(self) -> int:
        import os

        return os.getpid()

    def node(self) -> str:
        """The id of the Ray node this runner lives on (summary.json `distributed/runner_nodes`)."""
        from rlplaybook.distributed.local_ray import ray_node_id

        return ray_node_id()

    def close(self) -> None:
        self.collector.close()


def _runner_error(worker: int, exc: BaseException) -> RLPlaybookError:
    """What a runner raised (our own one-line errors as they are), or one line naming it."""
    cause = getattr(exc, "cause", None)
    if isinstance(cause, RLPlaybookError):
        return cause
    text = " ".join(str(cause or exc).split())
    return EnvError(f"Ray runner {worker} failed: {text[:300]}")


def _map_leaves(obj: Any, fn: Any) -> Any:
    """`fn` applied to every leaf of nested dicts, lists and tuples."""
    if isinstance(obj, dict):
        return {k: _map_leaves(v, fn) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_map_leaves(v, fn) for v in obj)
    return fn(obj)


def _writable(leaf: Any) -> Any:
    """Ray hands numpy arrays back read-only (zero-copy from its object store): a copy."""
    return leaf.copy() if isinstance(leaf, np.ndarray) and not leaf.flags.writeable else leaf


def _picklable(leaf: Any) -> Any:
    """A checkpoint's runner state, ready for Ray: torch cannot pickle its unsigned tensors
    (numpy's RNG keys are uint32), which travel as the numpy arrays they were saved from."""
    import torch

    if isinstance(leaf, torch.Tensor) and leaf.dtype in (torch.uint16, torch.uint32, torch.uint64):
        return leaf.numpy()
    return leaf


def _concat(parts: list[Any], axis: int) -> Any:
    if parts[0] is None:
        return None
    if isinstance(parts[0], dict):
        return {k: np.concatenate([p[k] for p in parts], axis=axis) for k in parts[0]}
    return np.concatenate(parts, axis=axis)


class RayCollector:
    """The Trainer's collector for `ray_workers` W > 0: W `EnvRunner` actors, n_envs/W envs each."""

    envs = None  # no env in this process: extensions that set env attributes are refused

    def __init__(self, spec: Any, address: str | None = None) -> None:
        check_distributable(spec)
        import ray

        from rlplaybook.distributed.local_ray import ray_init

        t = spec.trainer
        self.workers, self.n_envs = t.ray_workers, t.n_envs
        self.envs_per_worker = t.n_envs // t.ray_workers
        self.on_policy = is_on_policy(spec.algo)
        self.collect_steps, self.timeout = t.ray_collect_steps, t.ray_timeout
        self.max_restarts = t.ray_restarts
        self.started_ray = not ray.is_initialized()
        self.ray = ray_init(address)
        self.config = spec.to_dict()
        self.seed = t.seed
        self.restarts = 0
        self.dropped = 0
        self.collect_seconds = 0.0
        self._actor = self.ray.remote(num_cpus=1)(EnvRunner)
        self.runners: list[Any] = []
        self.nodes: list[str] = []  # runner w's Ray node id: where it was placed
        try:
            self.runners = [self._new_runner(w) for w in range(self.workers)]
            for w, runner in enumerate(self.runners):  # built: env or config errors surface here
                try:
                    self.nodes.append(self.ray.get(runner.node.remote()))
                except RLPlaybookError:
                    raise
                except Exception as exc:  # noqa: BLE001 - a Ray error: one line, not its traceback
                    raise _runner_error(w, exc) from None
        except BaseException:
            self.close()
            raise

    def _new_runner(self, worker: int) -> Any:
        return self._actor.remote(self.config, worker, self.envs_per_worker, self.n_envs)

    # ---- the collector protocol ---------------------------------------------------------
    def start(self, seed: int, state: dict[str, Any] | None) -> str | None:
        runner_states: list[Any] = [None] * self.workers
        refused: list[str] = []
        if state is not None:
            saved = state.get("runners")
            if saved is None or len(saved) != self.workers:
                refused.append(state.get("refused") or (
                    f"the checkpoint's envs were collected by {len(saved or [])} Ray runners, "
                    f"not {self.workers}"))
            else:
                runner_states = _map_leaves(list(saved), _picklable)
                self.restarts, self.dropped = int(state["restarts"]), int(state["dropped"])
        E = self.envs_per_worker
        results = self.ray.get([r.start.remote(seed + w * E, runner_states[w])
                                for w, r in enumerate(self.runners)])
        refused += [f"runner {w}: {why}" for w, why in enumerate(results) if why is not None]
        return "; ".join(refused) if refused else None

    def collect(self, agent: Any) -> list[Collected]:
        start = time.perf_counter()
        weights = self.ray.put(acting_weights(agent))
        steps_done = int(agent.steps)
        if self.on_policy:
            results, faults = self._round(lambda r: r.collect.remote(weights, steps_done), steps_done)
            items = [self._rollout_item(results)]
        else:
            results, faults = self._round(
                lambda r: r.collect_transitions.remote(weights, steps_done, self.collect_steps), steps_done)
            items = self._transition_items(results)
        if faults:
            items[0].metrics = {"ray/runner_restarts": self.restarts, "ray/dropped_rollouts": self.dropped}
        self.collect_seconds += time.perf_counter() - start
        return items

    def state_dict(self) -> dict[str, Any]:
        states = _map_leaves(self.ray.get([r.state.remote() for r in self.runners]), _writable)
        return {"runners": states, "restarts": self.restarts, "dropped": self.dropped}

    def summary(self) -> dict[str, Any]:
        return {"distributed/workers": self.workers, "distributed/envs_per_worker": self.envs_per_worker,
                "distributed/nodes": len(set(self.nodes)), "distributed/runner_nodes": list(self.nodes),
                "distributed/collect_seconds": self.collect_seconds,
                "ray/runner_restarts": self.restarts, "ray/dropped_rollouts": self.dropped}

    def close(self) -> None:
        for r in self.runners:
            try:
                self.ray.kill(r, no_restart=True)
            except Exception:  # noqa: BLE001 - already gone
                pass
        self.runners = []
        if self.started_ray and self.ray.is_initialized():
            self.ray.shutdown()

    # ---- one round, with dead or hung runners replaced ----------------------------------
    def _round(self, call: Any, steps_done: int) -> tuple[list[Any], int]:
        from ray.exceptions import GetTimeoutError, RayActorError, RayTaskError

        pending = {w: call(r) for w, r in enumerate(self.runners)}
        results: list[Any] = [None] * self.workers
        faults = 0
        while pending:
            refs = list(pending.values())
            ready, _ = self.ray.wait(refs, num_returns=len(refs), timeout=self.timeout)
            ready = set(ready)
            for w, ref in list(pending.items()):
                if ref in ready:
                    try:
                        results[w] = self.ray.get(ref)
                        del pending[w]
                        continue
                    except RayTaskError as exc:  # the runner raised: an env or config error
                        raise _runner_error(w, exc) from None
                    except (RayActorError, GetTimeoutError) as exc:
                        why = f"died ({type(exc).__name__})"
                else:
                    why = f"took longer than ray_timeout={self.timeout:g}s"
                self._replace(w, why, steps_done)
                faults += 1
                pending[w] = call(self.runners[w])
        return results, faults

    def _replace(self, worker: int, why: str, steps_done: int) -> None:
        if self.restarts >= self.max_restarts:
            raise EnvError(f"Ray runner {worker} {why} at step {steps_done}, after {self.restarts} "
                           f"runner restart(s) (allowed: ray_restarts={self.max_restarts}); stopping")
        try:
            self.ray.kill(self.runners[worker], no_restart=True)
        except Exception:  # noqa: BLE001 - already gone
            pass
        self.restarts += 1
        self.dropped += 1
        runner = self._new_runner(worker)
        self.runners[worker] = runner
        # fresh envs with seeds no runner used at this step; the round's ray_timeout counts
        # from here, not from the actor's start (a process importing torch)
        seed = self.seed + steps_done + self.restarts * self.n_envs + worker * self.envs_per_worker
        try:
            self.ray.get(runner.start.remote(seed, None), timeout=max(120.0, self.timeout))
            self.nodes[worker] = self.ray.get(runner.node.remote(), timeout=max(120.0, self.timeout))
        except Exception as exc:  # noqa: BLE001 - any failure to start is the run's end
            raise EnvError(f"Ray runner {worker} {why} at step {steps_done}, and its replacement "
                           f"did not start: {' '.join(str(exc).split())[:300]}") from None
        print(f"rlplaybook: Ray runner {worker} {why} at step {steps_done}; replaced it "
              f"({self.restarts} of ray_restarts={self.max_restarts}); its round is collected again",
              file=sys.stderr, flush=True)

    def _rollout_item(self, results: list[dict[str, Any]]) -> Collected:
        rollouts = [r["rollout"] for r in results]
        rows = {name: _concat([r["rows"][name] for r in rollouts], axis=1) for name in rollouts[0]["rows"]}
        next_obs = _concat([r["next_obs"] for r in rollouts], axis=0)
        return Collected(sum(r["vector_steps"] for r in results) * self.envs_per_worker,
                         rollout={"rows": rows, "next_obs": next_obs},
                         returns=np.asarray([x for r in results for x in r["returns"]], dtype=np.float64),
                         lengths=np.asarray([x for r in results for x in r["lengths"]], dtype=np.int64),
                         nonfinite=sum(r["nonfinite"] for r in results))

    def _transition_items(self, results: list[list[tuple]]) -> list[Collected]:
        items = []
        for t in range(self.collect_steps):
            steps = [r[t] for r in results]  # runner order: env order
            returns = np.concatenate([s[1] for s in steps])
            lengths = np.concatenate([s[2] for s in steps])
            if any(s[0] is None for s in steps):  # one runner's step was not finite: skip it all
                items.append(Collected(self.n_envs, returns=returns, lengths=lengths, nonfinite=1))
                continue
            fields = [_concat([s[0][i] for s in steps], axis=0) for i in range(len(TRANSITION_FIELDS))]
            items.append(Collected(self.n_envs, Transition(*fields, {}), returns=returns, lengths=lengths))
        return items
