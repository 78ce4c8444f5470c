"""From a config to a finished run directory: resolve, build, train, resume, evaluate.

Config layers, later wins: dataclass defaults < the algorithm's trainer defaults < the
shipped preset for (algo, env) < --config FILE < --set key=value < explicit flags.
Everything is validated before the run directory is created, so a bad input leaves
nothing behind.
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import sys
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from importlib import resources
from typing import Any

import numpy as np
import torch
import yaml

from rlplaybook.algos.registry import get_algorithm
from rlplaybook.core.agent import innermost
from rlplaybook.core.config import apply_overrides, fields_of, load_yaml, safe_yaml, to_dict, validate
from rlplaybook.core.errors import CheckpointError, ConfigError, unknown
from rlplaybook.core.threads import set_threads
from rlplaybook.envs.make import check_env_id, check_vectorization, make_env, make_vec_env
from rlplaybook.envs.sources import (
    bind_env,
    check_obs_space,
    env_options,
    env_source,
    parse_wrappers,
    required_imports,
)
from rlplaybook.experiment.callbacks import Callback, CheckpointCallback, EvalCallback
from rlplaybook.experiment.checkpoint import atomic_write_text, latest_checkpoint, load_checkpoint
from rlplaybook.experiment.collector import VectorEnvCollector
from rlplaybook.experiment.evaluation import check_sampled_evaluation, eval_seed, evaluate
from rlplaybook.experiment.extensions import Extension, build_extensions, extension_classes
from rlplaybook.experiment.guards import safe_name, scale_learning_rates
from rlplaybook.experiment.rundir import (
    LOCK_NAME,
    RunLock,
    check_target,
    remove_run_files,
    remove_temp_files,
)
from rlplaybook.experiment.trainer import Trainer, TrainerConfig
from rlplaybook.experiment.transitions import check_streams
from rlplaybook.track.logger import STEP_KEY, Logger, strict_json

TOP_LEVEL_KEYS = ("algo", "env")


class EnvReloadWarning(UserWarning):
    """The run's env is a Python object that only this process can rebuild."""


@dataclass
class RunSpec:
    algo: str
    env: str
    trainer: TrainerConfig
    agent: Any  # the algorithm's Config dataclass
    sections: dict[str, Any] = field(default_factory=dict)  # extension key -> its Config

    def to_dict(self) -> dict[str, Any]:
        out = {"algo": self.algo, "env": self.env, **to_dict(self.trainer), **to_dict(self.agent)}
        for section in self.sections.values():
            out.update(to_dict(section))
        return out


def preset_name(env_id: str) -> str:
    return env_id.replace("/", "__") + ".yaml"


def load_preset(algo: str, env_id: str) -> dict[str, Any]:
    path = resources.files("rlplaybook.presets").joinpath(algo, preset_name(env_id))
    if not path.is_file():
        return {}
    data = safe_yaml(path.read_text(encoding="utf-8"), f"preset {algo}/{preset_name(env_id)}") or {}
    return dict(data)


def resolve(
    algo: str | None = None,
    env: Any = None,
    config_file: str | None = None,
    sets: Mapping[str, Any] | None = None,
    flags: Mapping[str, Any] | None = None,
    dataset_needed: bool = True,
) -> RunSpec:
    """The run's full config from its layers, validated (env id, imports, wrappers included).

    `env` is an id string (`CartPole-v1`, `module:EnvId`, `module:Class`) or, from Python, a
    gymnasium.Env subclass, an Env instance or a zero-argument factory (envs/sources.py: an
    importable class or factory is recorded as `module:QualName`; anything else can only be
    rebuilt in Python, which `env_python_only` records and a warning says). `dataset_needed`:
    whether an offline run's dataset must be on disk (not to evaluate or export a trained run)."""
    file_data = load_yaml(config_file) if config_file else {}
    file_algo, file_env = file_data.pop("algo", None), file_data.pop("env", None)
    if algo and file_algo and algo != file_algo:
        raise ConfigError(f"config file {config_file!r} is for algorithm {file_algo!r}, not {algo!r}")
    algo = algo or file_algo
    if not algo:
        raise ConfigError("no algorithm given: name one, e.g. `rlplaybook train ppo --env ...`")
    cls = get_algorithm(algo)
    env = env if env is not None else file_env
    if env is None:  # an offline run's env is its dataset's (offline/datasets.py)
        env = _dataset_env({**file_data, **dict(sets or {}), **{k: v for k, v in (flags or {}).items()
                                                                if v is not None}}.get("dataset"))
    if env is None or (isinstance(env, str) and not env):
        raise ConfigError("no env given: pass --env ENV_ID (see `rlplaybook list envs`)")
    env, python_only = env_source(env)  # a Python object is registered under a generated id
    preset_env = env.partition(":")[2] if ":" in env else env  # presets are named by the id

    trainer_fields, agent_fields = fields_of(TrainerConfig), fields_of(cls.Config)
    clash = set(trainer_fields) & set(agent_fields)
    assert not clash, f"{algo} config shadows trainer fields {clash}"
    section_classes = {key: ext.Config for key, ext in extension_classes().items()}
    section_of: dict[str, str] = {}  # field name -> extension key
    for key, cfg_cls in section_classes.items():
        for name in fields_of(cfg_cls):
            assert name not in trainer_fields and name not in agent_fields and name not in section_of, (
                f"extension {key!r} field {name!r} clashes with another config field")
            section_of[name] = key
    layers = [
        ("algorithm defaults", getattr(cls, "trainer_defaults", {})),
        (f"preset {algo}/{preset_name(preset_env)}", load_preset(algo, preset_env)),
        (f"config file {config_file}", file_data),
        ("--set", dict(sets or {})),
        ("command-line flags", {k: v for k, v in (flags or {}).items() if v is not None}),
    ]
    trainer_values: dict[str, Any] = {}
    agent_values: dict[str, Any] = {}
    section_values: dict[str, dict[str, Any]] = {key: {} for key in section_classes}
    for source, values in layers:
        for key, value in values.items():
            if key in trainer_fields:
                trainer_values[key] = value
            elif key in agent_fields:
                agent_values[key] = value
            elif key in section_of:
                section_values[section_of[key]][key] = value
            elif key in TOP_LEVEL_KEYS:
                raise ConfigError(f"{key!r} cannot be set from {source}; use the command line")
            else:
                raise ConfigError(
                    unknown(f"config key (from {source}) for {algo}", key,
                            [*trainer_fields, *agent_fields, *section_of])
                )
    if python_only:
        trainer_values["env_python_only"] = python_only
    trainer = validate(apply_overrides(TrainerConfig(), trainer_values))
    imports = required_imports(env, trainer.env_imports)  # ALE/... -> ale_py, recorded
    if imports != trainer.env_imports:
        trainer = replace(trainer, env_imports=imports)
    check_env_id(env, trainer.env_imports, trainer.env_python_only)
    check_vectorization(env, trainer)  # vectorization=native on an env without one: say so now
    check_offline(cls, algo, trainer, dataset_needed)
    if not trainer.eval_deterministic:
        check_sampled_evaluation(cls, algo)
    parse_wrappers(trainer.env_wrappers)  # bad entries: ConfigError now, not in a worker
    if python_only:
        warnings.warn(f"rlplaybook: this run's env is {python_only}; config.yaml records it as "
                      f"{env!r}, so `rlplaybook eval`, `train --resume` and sweeps in another process "
                      "cannot rebuild it: reload it in Python with the same env passed again "
                      "(rlplaybook.load(RUN_DIR, env=...)), or define the Env class or factory at "
                      "module level in an importable module", EnvReloadWarning, stacklevel=2)
    agent_cfg = validate(apply_overrides(cls.Config(), agent_values))
    sections = {key: validate(apply_overrides(cfg_cls(), section_values[key]))
                for key, cfg_cls in section_classes.items()}
    spec = RunSpec(algo, env, trainer, agent_cfg, sections)
    check_streams(spec)  # cross-section: the reward streams the algorithm learns, the extensions produce
    if trainer.ray_workers:  # what Ray runners cannot split is refused before anything is written
        from rlplaybook.distributed.rollouts import check_distributable

        check_distributable(spec)
    return spec


def _dataset_env(dataset: Any) -> str | None:
    if not dataset:
        return None
    from rlplaybook.offline.datasets import dataset_env_id

    return dataset_env_id(str(dataset))


def check_offline(cls: type, algo: str, trainer: TrainerConfig, dataset_needed: bool = True) -> None:
    """An offline algorithm needs a dataset and an online one refuses it (one line each).
    `dataset_needed=False` (loading a trained run to evaluate or export it): the dataset's
    name is kept but it need not be on disk, as nothing is learned from it."""
    from rlplaybook.offline import OFFLINE_ALGORITHMS

    if getattr(cls, "offline", False) and not trainer.dataset and not trainer.init_from:
        raise ConfigError(f"{algo} learns offline from a dataset: pass --dataset NAMESPACE/NAME-v0 "
                          "(build one with `rlplaybook collect`), or --init-from RUN_DIR to fine-tune online")
    if not trainer.dataset:
        return
    if not getattr(cls, "offline", False):
        raise ConfigError(f"--dataset {trainer.dataset!r} needs an offline algorithm (allowed: "
                          f"{', '.join(OFFLINE_ALGORITHMS)}); {algo} learns online")
    if trainer.ray_workers:
        raise ConfigError(f"--dataset {trainer.dataset!r} with ray_workers={trainer.ray_workers}: an offline "
                          "run collects nothing (allowed: ray_workers=0)")
    from rlplaybook.offline.datasets import require_dataset

    if dataset_needed:
        require_dataset(trainer.dataset)  # unknown: the one-line error lists what exists


def env_wrap(spec: RunSpec, training: bool, extensions: Sequence[Any] | None = None):
    """`wrap(env, index)` applying every enabled extension's env wrappers (None: none)."""
    exts = build_extensions(spec) if extensions is None else extensions
    # only extensions that wrap count: any wrap needs sub-envs (no native vector env)
    exts = [ext for ext in exts if type(ext).wrap_env is not Extension.wrap_env]
    if not exts:
        return None

    def wrap(env: Any, index: int) -> Any:
        for ext in exts:
            env = ext.wrap_env(env, index, training)
        return env

    return wrap


def eval_observers(extensions: Sequence[Any]) -> list[Any]:
    return [o for ext in extensions for o in ext.eval_observers()]


def make_train_envs(spec: RunSpec, extensions: Sequence[Any] | None = None) -> Any:
    return make_vec_env(spec.env, spec.trainer.n_envs, vectorization=spec.trainer.vectorization,
                        wrap=env_wrap(spec, True, extensions), step_timeout=spec.trainer.step_timeout,
                        **env_options(spec.trainer))


def make_collector(spec: RunSpec, extensions: Sequence[Any] | None = None,
                   ray_address: str | None = None) -> Any:
    """Where the run's experience comes from (experiment/collector.py): the in-process vector
    env, or `ray_workers` Ray env runners (distributed/, which builds on this module: imported
    only then) on the local loopback Ray or the cluster at `ray_address` / RAY_ADDRESS."""
    if spec.trainer.ray_workers:
        from rlplaybook.distributed.rollouts import RayCollector

        return RayCollector(spec, ray_address)
    if spec.trainer.dataset:  # offline: batches of dataset transitions (offline/collector.py)
        from rlplaybook.offline.collector import DatasetCollector
        from rlplaybook.offline.datasets import load_transitions

        return DatasetCollector(load_transitions(spec.trainer.dataset))
    return VectorEnvCollector(make_train_envs(spec, extensions))


def make_single_env(spec: RunSpec) -> Any:
    """One env built as the run builds each of its envs (imports, wrappers, dropped keys,
    frame stack), without the extensions' wrappers."""
    return make_env(spec.env, **env_options(spec.trainer))


def build_agent(spec: RunSpec, extensions: Sequence[Any] | None = None, dataset: bool = True) -> Any:
    """Check the env's spaces suit the algorithm, then construct the agent (seeded) and
    wrap it in the enabled extensions' agent wrappers. `dataset=False`: an offline run's
    dataset is not read (its weights and state statistics come from a checkpoint)."""
    cls = get_algorithm(spec.algo)
    exts = build_extensions(spec) if extensions is None else extensions
    probe = make_single_env(spec)
    wrap = env_wrap(spec, True, exts)
    try:
        if wrap is not None:
            probe = wrap(probe, 0)
        check_obs_space(probe.observation_space, spec.env)  # Text keys: name the way out
        cls.check_spaces(probe.observation_space, probe.action_space)
        data = None
        if spec.trainer.dataset and dataset:  # checked against the env's spaces before anything is written
            from rlplaybook.offline.datasets import load_transitions

            changing = [ext.key for ext in exts if type(ext).wrap_agent is not Extension.wrap_agent]
            if changing:  # their transforms see an env's transition stream, not a dataset's batches
                raise ConfigError(f"--dataset {spec.trainer.dataset!r}: {', '.join(changing)} change(s) "
                                  "what an online agent learns from; an offline run learns the dataset as "
                                  "it is (turn them off)")

            data = load_transitions(spec.trainer.dataset, probe.observation_space, probe.action_space,
                                    spec.env)
        if getattr(spec.agent, "record_replay", False):  # spaces a dataset can hold, before training
            from rlplaybook.offline.collect import replay_dataset_id
            from rlplaybook.offline.datasets import check_spaces as check_dataset_spaces

            check_dataset_spaces(str(replay_dataset_id(spec)), probe.observation_space, probe.action_space,
                                 None, None, spec.env)
        # thread count first: initialisation results depend on it, not only speed
        set_threads(spec.trainer.torch_threads)
        torch.manual_seed(spec.trainer.seed)
        np.random.seed(spec.trainer.seed % 2**32)
        random.seed(spec.trainer.seed)  # checkpointed with the others, so resume is exact
        try:
            agent = cls(spec.agent, probe.observation_space, probe.action_space,
                        spec.trainer.n_envs, spec.trainer.seed, total_steps=spec.trainer.total_steps)
        except (MemoryError, OverflowError) as exc:  # buffers and nets are sized by the config
            raise ConfigError(f"{spec.algo} with this config does not fit in memory ("
                              f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}); "
                              "lower the sizes (buffer_size, n_steps, n_envs, hidden_sizes, ...)") from None
        if hasattr(agent, "bind_env"):  # HER relabels with the env's own compute_reward
            agent.bind_env(probe)
        if data is not None:  # offline: the dataset's statistics (TD3+BC's state normalisation)
            agent.bind_dataset(data)
        for ext in exts:
            agent = ext.wrap_agent(agent, probe.observation_space, probe.action_space)
        return agent
    finally:
        probe.close()


def default_run_dir(spec: RunSpec, root: str = "runs") -> str:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return os.path.join(root, safe_name(f"{spec.algo}-{spec.env}-s{spec.trainer.seed}-{stamp}", fill="-"))


def _checkpoint_meta(spec: RunSpec) -> dict[str, Any]:
    return {"algo": spec.algo, "env": spec.env, "config": spec.to_dict(),
            "spaces": spaces_signature(spec)}


def spaces_signature(spec: RunSpec) -> str:
    """The env's observation and action spaces as text: a checkpoint only fits the same."""
    env = make_single_env(spec)
    try:
        return f"{env.observation_space!r} -> {env.action_space!r}"
    finally:
        env.close()


def train(
    spec: RunSpec,
    run_dir: str | None = None,
    overwrite: bool = False,
    callbacks: Sequence[Callback] = (),
    console: bool = True,
    ray_address: str | None = None,
) -> tuple[dict[str, Any], str]:
    """Train `spec` into a fresh run directory; returns (summary, run_dir).

    The directory must be new, empty, or (with `overwrite`) hold a run of ours and nothing
    else (`rundir.check_target`); it is locked for the run's life. `ray_address`: the Ray
    cluster of a run with `ray_workers` (default: RAY_ADDRESS, else a local loopback Ray)."""
    run_dir = run_dir or default_run_dir(spec)
    replacing = check_target(run_dir, overwrite)
    if getattr(spec.agent, "record_replay", False):  # its dataset is written at the run's end
        from rlplaybook.offline.collect import check_record_replay

        check_record_replay(spec)
    extensions = build_extensions(spec)
    agent = build_agent(spec, extensions)
    if spec.trainer.init_from:  # before the run directory exists: a mismatch leaves nothing
        warm_start_agent(agent, spec)
    created = not os.path.exists(run_dir)
    os.makedirs(run_dir, exist_ok=True)
    lock = RunLock(run_dir)
    try:
        lock.acquire()
        collector = make_collector(spec, extensions, ray_address)
    except BaseException:
        lock.release()
        if created:  # nothing of the run was written yet: leave no folder behind
            _remove_empty_run_dir(run_dir)
        raise
    try:
        if replacing:
            remove_run_files(run_dir)
        remove_temp_files(run_dir)
        logger = Logger.for_run(run_dir, spec.trainer.tensorboard, console=console)
        atomic_write_text(os.path.join(run_dir, "config.yaml"),
                          yaml.safe_dump(spec.to_dict(), sort_keys=False))
        return _run(spec, agent, collector, logger, run_dir, callbacks, extensions), run_dir
    finally:
        collector.close()
        lock.release()


def warm_start_agent(agent: Any, spec: RunSpec) -> dict[str, Any]:
    """--init-from: the source run's weights (experiment/transfer.py); an offline learner going
    online also gets the source's dataset in its replay."""
    from rlplaybook.experiment.transfer import parse_init_from, seed_replay, warm_start

    parse_init_from(spec.trainer.init_from)
    info = warm_start(agent, spec.trainer.init_from, spaces_signature(spec))
    if info["dataset"] and not spec.trainer.dataset and getattr(innermost(agent), "offline", False):
        from rlplaybook.offline.datasets import load_transitions

        info["seeded"] = seed_replay(agent, load_transitions(info["dataset"]))
    return info


def _remove_empty_run_dir(run_dir: str) -> None:
    lock_path = os.path.join(run_dir, LOCK_NAME)
    if os.path.isfile(lock_path) and os.listdir(run_dir) == [LOCK_NAME]:
        os.unlink(lock_path)
    with contextlib.suppress(OSError):
        os.rmdir(run_dir)


def resume(
    run_dir: str,
    total_steps: int | None = None,
    callbacks: Sequence[Callback] = (),
    console: bool = True,
    allow_config_change: bool = False,
    ray_address: str | None = None,
) -> tuple[dict[str, Any], str]:
    """Continue a run from its latest checkpoint, optionally to a larger step budget.

    Idempotent: a finished run is left as it is (its summary.json rewritten from final.pt
    if a crash lost it). `total_steps` may only extend the run; a config.yaml edited since
    the checkpoint is refused unless `allow_config_change` (then recorded in metrics.jsonl)."""
    config_path = os.path.join(run_dir, "config.yaml")
    if not os.path.isfile(config_path):
        raise ConfigError(f"--resume {run_dir!r}: no config.yaml there, so it is not a run")
    with RunLock(run_dir):
        removed = remove_temp_files(run_dir)
        if removed:
            print(f"rlplaybook: removed {len(removed)} unfinished write(s) left by a crash: "
                  f"{', '.join(removed[:3])}", file=sys.stderr, flush=True)
        saved = resolve(config_file=config_path)
        ckpt_path = latest_checkpoint(run_dir)
        ckpt = load_checkpoint(ckpt_path, algo=saved.algo)
        done, budget = int(ckpt["steps"]), saved.trainer.total_steps
        changes = _config_changes(ckpt.get("config", {}), saved.to_dict())
        if changes and not allow_config_change:
            raise ConfigError(
                f"--resume {run_dir!r}: config.yaml was edited since the checkpoint at step {done} "
                f"({'; '.join(changes[:5])}); undo the edit, or pass --allow-config-change to "
                "resume with it (recorded in metrics.jsonl)")
        target = budget if total_steps is None else total_steps
        if target < max(done, budget if total_steps is not None else done):
            raise ConfigError(
                f"--resume {run_dir!r} --steps {target}: --steps may only extend a run; it is at "
                f"step {done} of total_steps {budget}, so pass more than {max(done, budget)}")
        finished = os.path.basename(ckpt_path) == "final.pt"
        if finished and target == int(ckpt.get("config", {}).get("total_steps", -1)):
            return _already_finished(run_dir, ckpt, console), run_dir
        spec = resolve(config_file=config_path, flags={"total_steps": target})
        extensions = build_extensions(spec)
        agent = build_agent(spec, extensions)
        _check_compatible(ckpt, spec)
        load_agent_state(agent, ckpt, ckpt_path)
        rollbacks = int(ckpt["trainer"].get("rollbacks", 0))
        if rollbacks:  # NaN rollbacks lowered the config learning rates; the optimizers carry theirs
            scale_learning_rates(agent, spec.trainer.nan_lr_factor ** rollbacks, optimizers=False)
        _truncate_metrics(os.path.join(run_dir, "metrics.jsonl"), done,
                          ckpt["trainer"].get("metrics_lines"))
        collector = make_collector(spec, extensions, ray_address)
        try:
            logger = Logger.for_run(run_dir, spec.trainer.tensorboard, console=console, append=True)
            events = {}
            if changes:
                events["event/config_changed"] = "; ".join(changes)
            before = int(ckpt.get("config", {}).get("total_steps", budget))
            if target != before:
                events["event/extended"] = f"total_steps {before} -> {target}"
            if target != budget:
                atomic_write_text(config_path, yaml.safe_dump(spec.to_dict(), sort_keys=False))
            if events:
                logger.log(events, done)
            return _run(spec, agent, collector, logger, run_dir, callbacks, extensions,
                        ckpt["trainer"]), run_dir
        finally:
            collector.close()


def _config_changes(before: Mapping[str, Any], after: Mapping[str, Any]) -> list[str]:
    """'key: old -> new' for every field that differs (total_steps is the budget, which
    --steps extends, not a change of the run; a field the checkpoint does not know is one
    added to the library since, which the run could not have set)."""
    out = []
    for key in sorted(set(before) | set(after)):
        if key == "total_steps" or key not in before:
            continue
        old, new = before.get(key, "(absent)"), after.get(key, "(absent)")
        if old != new:
            out.append(f"{key}: {old!r} -> {new!r}")
    return out


def _already_finished(run_dir: str, ckpt: Mapping[str, Any], console: bool) -> dict[str, Any]:
    summary_path = os.path.join(run_dir, "summary.json")
    summary = ckpt.get("summary")
    try:
        with open(summary_path, encoding="utf-8") as fh:
            on_disk = json.load(fh)
    except (OSError, ValueError):
        on_disk = None
    if on_disk is None:
        if summary is None:
            raise CheckpointError(f"--resume {run_dir!r}: the run is finished but summary.json is "
                                  "missing and final.pt (an older format) does not carry it")
        _write_summary(run_dir, dict(summary))
        note = "; summary.json, lost in a crash, was written again from final.pt"
    else:
        summary, note = on_disk, ""
    if console:
        print(f"rlplaybook: {run_dir} is already finished at step {ckpt['steps']}; nothing to do"
              f"{note} (--steps N with N > {ckpt['steps']} extends it)", file=sys.stderr, flush=True)
    return dict(summary)


def _write_summary(run_dir: str, summary: Mapping[str, Any]) -> None:
    text = json.dumps(strict_json(dict(summary)), indent=2, allow_nan=False) + "\n"
    atomic_write_text(os.path.join(run_dir, "summary.json"), text)


def _run(spec, agent, collector, logger, run_dir, callbacks, extensions,
         trainer_state=None) -> dict[str, Any]:
    trainer_cfg = spec.trainer
    for ext in extensions:
        for backend in ext.backends(run_dir):
            logger.add_backend(backend)
    all_callbacks = [
        EvalCallback(trainer_cfg.eval_every, trainer_cfg.stop_at_return),
        *[cb for ext in extensions for cb in ext.callbacks()],
        *callbacks,
        CheckpointCallback(trainer_cfg.checkpoint_every),
    ]
    trainer = Trainer(agent, collector, trainer_cfg, spec.env, logger, run_dir, all_callbacks,
                      checkpoint_meta=_checkpoint_meta(spec),
                      eval_wrap=env_wrap(spec, False, extensions),
                      eval_observers=eval_observers(extensions))
    if trainer_state is not None:
        trainer.load_state_dict(trainer_state)
    try:
        summary = trainer.train()
        for ext in extensions:
            summary.update(ext.summary())
        summary["memory/peak_rss_mb"] = peak_rss_mb()
        if getattr(spec.agent, "record_replay", False) and not trainer.interrupted:
            from rlplaybook.offline.collect import replay_dataset_id, save_replay

            inner = innermost(agent)
            summary.update(save_replay(inner, replay_dataset_id(spec), spec.env, inner.obs_space,
                                       inner.action_space, spec.algo))
        if not trainer.interrupted:
            trainer.save_checkpoint(final=True, summary=summary)
    finally:
        collector.close()
        logger.close()
    _write_summary(run_dir, summary)
    return summary


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far (ru_maxrss: KiB on Linux, bytes on macOS)."""
    import resource
    import sys

    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return round(peak / (2**20 if sys.platform == "darwin" else 2**10), 1)


def _check_compatible(ckpt: Mapping[str, Any], spec: RunSpec) -> None:
    if ckpt.get("env") != spec.env:
        raise CheckpointError(f"checkpoint was trained on env {ckpt.get('env')!r}, not {spec.env!r}")
    expected = spaces_signature(spec)
    if ckpt.get("spaces") != expected:
        message = f"checkpoint spaces {ckpt.get('spaces')} do not match the env's {expected}"
        raise CheckpointError(" ".join(message.split()))  # array reprs wrap: keep one line


def _truncate_metrics(path: str, steps: int, lines: int | None) -> None:
    """Cut metrics.jsonl back to what it held when the checkpoint was written: its first
    `lines` lines (older checkpoints: every line up to `steps`). A line in the kept part
    that is not JSON is kept as it is and named on stderr; nothing is dropped silently."""
    if not os.path.isfile(path):
        return
    with open(path, encoding="utf-8", errors="replace") as fh:
        all_lines = fh.readlines()
    keep, bad = [], []
    for number, line in enumerate(all_lines, 1):
        try:
            row = json.loads(line) if line.endswith("\n") else None
        except json.JSONDecodeError:
            row = None
        if lines is not None:
            if number > lines:
                break
        elif isinstance(row, dict) and row.get(STEP_KEY, 0) > steps:
            continue
        if not isinstance(row, dict):
            if not line.endswith("\n") and number == len(all_lines):
                continue  # the last line, cut short by the crash: not kept by any checkpoint
            bad.append(number)
        keep.append(line if line.endswith("\n") else line + "\n")
    if lines is not None and len(keep) < lines:
        print(f"rlplaybook: {path} has {len(keep)} lines but the checkpoint at step {steps} was "
              f"written after line {lines}: the file was cut or edited; appending after it",
              file=sys.stderr, flush=True)
    if bad:
        print(f"rlplaybook: {path}: line {', '.join(map(str, bad[:10]))} "
              f"{'is' if len(bad) == 1 else 'are'} not valid JSON (kept as is)",
              file=sys.stderr, flush=True)
    cut = len(all_lines) - len(keep)
    if cut:
        atomic_write_text(path, "".join(keep))


def load_agent_state(agent: Any, ckpt: Mapping[str, Any], path: str) -> None:
    """Load a checkpoint's agent state; tensors of other shapes (a config whose network
    sizes were edited) are a CheckpointError naming the first mismatch."""
    try:
        agent.load_state_dict(ckpt["agent"])
    except (RuntimeError, KeyError, ValueError, TypeError, IndexError) as exc:
        text = " ".join(str(exc).split())
        detail = text.split("size mismatch for ", 1)[-1] if "size mismatch" in text else text
        raise CheckpointError(f"checkpoint {path!r} does not fit this agent: {detail[:300]}") from None


def load_run(run_dir: str, checkpoint: str | None = None,
             env: Any = None) -> tuple[RunSpec, Any, dict[str, Any]]:
    """(spec, agent with trained weights, checkpoint) for a finished or running run.

    `env`: the Python object a Python-only run was trained on (`env_python_only`), bound to
    the run's recorded env id for this process (then `resume` and `evaluate_run` work too)."""
    config_path = os.path.join(run_dir, "config.yaml")
    if not os.path.isfile(config_path):
        raise ConfigError(f"{run_dir!r} is not a run directory (no config.yaml)")
    if env is not None:
        bind_run_env(run_dir, env)
    spec = resolve(config_file=config_path, dataset_needed=False)  # learning nothing: no dataset read
    agent = build_agent(spec, dataset=False)
    path = checkpoint or latest_checkpoint(run_dir)
    ckpt = load_checkpoint(path, algo=spec.algo)
    _check_compatible(ckpt, spec)
    load_agent_state(agent, ckpt, path)
    return spec, agent, ckpt


def bind_run_env(run_dir: str, env: Any) -> None:
    """Register `env` as the env recorded in `run_dir`'s config.yaml (for this process)."""
    data = load_yaml(os.path.join(run_dir, "config.yaml"))
    recorded = data.get("env")
    if not isinstance(recorded, str):
        raise ConfigError(f"{run_dir!r}: config.yaml names no env")
    bind_env(recorded, env)


def evaluate_run(run_dir: str, episodes: int | None = None,
                 checkpoint: str | None = None, env: Any = None,
                 deterministic: bool | None = None) -> dict[str, Any]:
    """Reload the saved agent and evaluate it on the run's evaluation seeds: greedy or
    sampled as `deterministic` says (None: as the run's `eval_deterministic`)."""
    spec, agent, ckpt = load_run(run_dir, checkpoint, env)
    if deterministic is None:
        deterministic = spec.trainer.eval_deterministic
    extensions = build_extensions(spec)
    result = evaluate(agent, spec.env, episodes or spec.trainer.eval_episodes,
                      seed=eval_seed(spec.trainer.seed), wrap=env_wrap(spec, False, extensions),
                      observers=eval_observers(extensions), deterministic=deterministic,
                      **env_options(spec.trainer))
    result["time/steps"] = int(ckpt["steps"])
    return result
