"""From a config to a finished run directory: resolve, build, train, resume, evaluate.

Config layers, later wins: dataclass defaults < the algorithm's trainer defaults < the
shipped preset for (algo, env) < --config FILE < --set key=value < explicit flags.
Everything is validated before the run directory is created, so a bad input leaves
nothing behind.
"""

from __future__ import annotations

import json
import os
import random
import re
import shutil
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

import numpy as np
import torch
import yaml

from rlplaybook.algos.registry import get_algorithm
from rlplaybook.core.config import apply_overrides, fields_of, load_yaml, to_dict, validate
from rlplaybook.core.errors import CheckpointError, ConfigError, unknown
from rlplaybook.envs.make import check_env_id, make_env, make_vec_env
from rlplaybook.experiment.callbacks import Callback, CheckpointCallback, EvalCallback
from rlplaybook.experiment.checkpoint import atomic_write_text, latest_checkpoint, load_checkpoint
from rlplaybook.experiment.evaluation import eval_seed, evaluate
from rlplaybook.experiment.extensions import build_extensions, extension_classes
from rlplaybook.experiment.trainer import Trainer, TrainerConfig
from rlplaybook.track.logger import STEP_KEY, Logger

TOP_LEVEL_KEYS = ("algo", "env")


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
    data = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    return dict(data)


def resolve(
    algo: str | None = None,
    env: str | None = None,
    config_file: str | None = None,
    sets: Mapping[str, Any] | None = None,
    flags: Mapping[str, Any] | None = None,
) -> RunSpec:
    file_data = load_yaml(config_file) if config_file else {}
    file_algo, file_env = file_data.pop("algo", None), file_data.pop("env", None)
    if algo and file_algo and algo != file_algo:
        raise ConfigError(f"config file {config_file!r} is for algorithm {file_algo!r}, not {algo!r}")
    algo = algo or file_algo
    if not algo:
        raise ConfigError("no algorithm given: name one, e.g. `rlplaybook train ppo --env ...`")
    cls = get_algorithm(algo)
    env = env or file_env
    if not env:
        raise ConfigError("no env given: pass --env ENV_ID (see `rlplaybook list envs`)")
    check_env_id(env)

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
        (f"preset {algo}/{preset_name(env)}", load_preset(algo, env)),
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
    trainer = validate(apply_overrides(TrainerConfig(), trainer_values))
    agent_cfg = validate(apply_overrides(cls.Config(), agent_values))
    sections = {key: validate(apply_overrides(cfg_cls(), section_values[key]))
                for key, cfg_cls in section_classes.items()}
    spec = RunSpec(algo, env, trainer, agent_cfg, sections)
    if hasattr(cls, "check_run"):  # cross-section requirements (e.g. a value head needs a bonus)
        cls.check_run(spec)
    return spec


def env_wrap(spec: RunSpec, training: bool, extensions: Sequence[Any] | None = None):
    """`wrap(env, index)` applying every enabled extension's env wrappers (None: none)."""
    exts = build_extensions(spec) if extensions is None else extensions
    if not exts:
        return None

    def wrap(env: Any, index: int) -> Any:
        for ext in exts:
            env = ext.wrap_env(env, index, training)
        return env

    return wrap


def make_train_envs(spec: RunSpec, extensions: Sequence[Any] | None = None) -> Any:
    return make_vec_env(spec.env, spec.trainer.n_envs, spec.trainer.env_kwargs,
                        spec.trainer.vectorization, frame_stack=spec.trainer.frame_stack,
                        wrap=env_wrap(spec, True, extensions), step_timeout=spec.trainer.step_timeout)


def build_agent(spec: RunSpec, extensions: Sequence[Any] | None = None) -> Any:
    """Check the env's spaces suit the algorithm, then construct the agent (seeded) and
    wrap it in the enabled extensions' agent wrappers."""
    cls = get_algorithm(spec.algo)
    exts = build_extensions(spec) if extensions is None else extensions
    probe = make_env(spec.env, spec.trainer.env_kwargs, spec.trainer.frame_stack)
    wrap = env_wrap(spec, True, exts)
    if wrap is not None:
        probe = wrap(probe, 0)
    try:
        cls.check_spaces(probe.observation_space, probe.action_space)
        # thread count first: initialisation results depend on it, not only speed
        torch.set_num_threads(spec.trainer.torch_threads)
        torch.manual_seed(spec.trainer.seed)
        np.random.seed(spec.trainer.seed % 2**32)
        random.seed(spec.trainer.seed)  # checkpointed with the others, so resume is exact
        agent = cls(spec.agent, probe.observation_space, probe.action_space,
                    spec.trainer.n_envs, spec.trainer.seed, total_steps=spec.trainer.total_steps)
        if hasattr(agent, "bind_env"):  # HER relabels with the env's own compute_reward
            agent.bind_env(probe)
        for ext in exts:
            agent = ext.wrap_agent(agent, probe.observation_space, probe.action_space)
        return agent
    finally:
        probe.close()


_UNSAFE_NAME = re.compile(r"[^A-Za-z0-9_.-]+")


def default_run_dir(spec: RunSpec, root: str = "runs") -> str:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    env = _UNSAFE_NAME.sub("-", spec.env)
    return os.path.join(root, f"{spec.algo}-{env}-s{spec.trainer.seed}-{stamp}")


def _checkpoint_meta(spec: RunSpec) -> dict[str, Any]:
    return {"algo": spec.algo, "env": spec.env, "config": spec.to_dict(),
            "spaces": spaces_signature(spec)}


def spaces_signature(spec: RunSpec) -> str:
    """The env's observation and action spaces as text: a checkpoint only fits the same."""
    env = make_env(spec.env, spec.trainer.env_kwargs, spec.trainer.frame_stack)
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
) -> tuple[dict[str, Any], str]:
    """Train `spec` into a fresh run directory; returns (summary, run_dir)."""
    run_dir = run_dir or default_run_dir(spec)
    if os.path.exists(os.path.join(run_dir, "config.yaml")):
        if not overwrite:
            raise ConfigError(
                f"run directory {run_dir!r} already holds a run; pass --overwrite to replace "
                f"it or --resume {run_dir} to continue it"
            )
    extensions = build_extensions(spec)
    agent = build_agent(spec, extensions)
    envs = make_train_envs(spec, extensions)
    if os.path.exists(run_dir) and overwrite:
        shutil.rmtree(run_dir)
    os.makedirs(run_dir, exist_ok=True)
    atomic_write_text(os.path.join(run_dir, "config.yaml"),
                      yaml.safe_dump(spec.to_dict(), sort_keys=False))
    logger = Logger.for_run(run_dir, spec.trainer.tensorboard, console=console)
    return _run(spec, agent, envs, logger, run_dir, callbacks, extensions), run_dir


def resume(
    run_dir: str,
    total_steps: int | None = None,
    callbacks: Sequence[Callback] = (),
    console: bool = True,
) -> tuple[dict[str, Any], str]:
    """Continue a run from its latest checkpoint (optionally to a new step budget)."""
    config_path = os.path.join(run_dir, "config.yaml")
    if not os.path.isfile(config_path):
        raise ConfigError(f"--resume {run_dir!r}: no config.yaml there, so it is not a run")
    spec = resolve(config_file=config_path, flags={"total_steps": total_steps})
    extensions = build_extensions(spec)
    agent = build_agent(spec, extensions)
    ckpt = load_checkpoint(latest_checkpoint(run_dir), algo=spec.algo)
    _check_compatible(ckpt, spec)
    agent.load_state_dict(ckpt["agent"])
    _truncate_metrics(os.path.join(run_dir, "metrics.jsonl"), int(ckpt["steps"]))
    envs = make_train_envs(spec, extensions)
    if total_steps is not None:
        atomic_write_text(config_path, yaml.safe_dump(spec.to_dict(), sort_keys=False))
    logger = Logger.for_run(run_dir, spec.trainer.tensorboard, console=console, append=True)
    return _run(spec, agent, envs, logger, run_dir, callbacks, extensions, ckpt["trainer"]), run_dir


def _run(spec, agent, envs, logger, run_dir, callbacks, extensions,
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
    trainer = Trainer(agent, envs, trainer_cfg, spec.env, logger, run_dir, all_callbacks,
                      checkpoint_meta=_checkpoint_meta(spec),
                      eval_wrap=env_wrap(spec, False, extensions))
    if trainer_state is not None:
        trainer.load_state_dict(trainer_state)
    try:
        summary = trainer.train()
    finally:
        envs.close()
        logger.close()
    for ext in extensions:
        summary.update(ext.summary())
    summary["memory/peak_rss_mb"] = peak_rss_mb()
    atomic_write_text(os.path.join(run_dir, "summary.json"), json.dumps(summary, indent=2) + "\n")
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


def _truncate_metrics(path: str, steps: int) -> None:
    """Drop metric lines written after the checkpoint, so a resumed run has no duplicates."""
    if not os.path.isfile(path):
        return
    keep = []
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            try:
                row = json.loads(line)
            except json.JSONDecodeError:  # a line cut short by a crash
                continue
            if row.get(STEP_KEY, 0) <= steps:
                keep.append(line if line.endswith("\n") else line + "\n")
    atomic_write_text(path, "".join(keep))


def load_run(run_dir: str, checkpoint: str | None = None) -> tuple[RunSpec, Any, dict[str, Any]]:
    """(spec, agent with trained weights, checkpoint) for a finished or running run."""
    config_path = os.path.join(run_dir, "config.yaml")
    if not os.path.isfile(config_path):
        raise ConfigError(f"{run_dir!r} is not a run directory (no config.yaml)")
    spec = resolve(config_file=config_path)
    agent = build_agent(spec)
    ckpt = load_checkpoint(checkpoint or latest_checkpoint(run_dir), algo=spec.algo)
    _check_compatible(ckpt, spec)
    agent.load_state_dict(ckpt["agent"])
    return spec, agent, ckpt


def evaluate_run(run_dir: str, episodes: int | None = None,
                 checkpoint: str | None = None) -> dict[str, Any]:
    """Reload the saved agent and evaluate it greedily on the run's evaluation seeds."""
    spec, agent, ckpt = load_run(run_dir, checkpoint)
    result = evaluate(agent, spec.env, episodes or spec.trainer.eval_episodes,
                      seed=eval_seed(spec.trainer.seed), env_kwargs=spec.trainer.env_kwargs,
                      frame_stack=spec.trainer.frame_stack, wrap=env_wrap(spec, False))
    result["time/steps"] = int(ckpt["steps"])
    return result
