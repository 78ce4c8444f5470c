"""`rlplaybook export RUN --out model.pt`: a trained agent as one self-contained file.

The file holds what acting needs and nothing of training's bookkeeping: the algorithm, the
env id, the fully resolved config (normalisation statistics and network sizes included,
since they are part of the agent's state), the spaces it was trained on, and the agent's
state. It is an ordinary checkpoint (`torch.load(weights_only=True)`, so loading runs no
code) marked `kind: model`; `rlplaybook.load("model.pt")` rebuilds the agent from it
without the run directory.
"""

from __future__ import annotations

import os
from typing import Any

from rlplaybook.core.errors import CheckpointError, ConfigError
from rlplaybook.experiment.checkpoint import load_checkpoint, save_checkpoint

MODEL_KIND = "model"


def export_run(run_dir: str, out: str, checkpoint: str | None = None) -> str:
    """Write the agent of `run_dir` (latest checkpoint, or `checkpoint`) to `out`."""
    from rlplaybook.experiment.run import load_run

    if os.path.isdir(out):
        raise ConfigError(f"--out {out!r} is a folder; name the model file, e.g. {out}/model.pt")
    spec, _, ckpt = load_run(run_dir, checkpoint)  # checks the checkpoint fits the config
    save_checkpoint(out, {"kind": MODEL_KIND, "algo": spec.algo, "env": spec.env,
                          "config": spec.to_dict(), "spaces": ckpt["spaces"],
                          "steps": int(ckpt["steps"]), "agent": ckpt["agent"]})
    return out


def load_model(path: str, env: Any = None) -> tuple[Any, Any, dict[str, Any]]:
    """(spec, agent, model data) from an exported file; `env`: the Python object a
    Python-only run was trained on."""
    from rlplaybook.envs.sources import bind_env
    from rlplaybook.experiment.run import _check_compatible, build_agent, load_agent_state, resolve

    data = load_checkpoint(path)
    if data.get("kind") != MODEL_KIND:
        raise CheckpointError(f"{path!r} is a training checkpoint, not an exported model: load its "
                              "run directory, or write a model with `rlplaybook export RUN --out FILE`")
    config = dict(data["config"])
    algo, env_id = config.pop("algo"), config.pop("env")
    if env is not None:
        bind_env(env_id, env)
    spec = resolve(algo, env_id, sets=config, dataset_needed=False)
    agent = build_agent(spec, dataset=False)
    _check_compatible(data, spec)
    load_agent_state(agent, data, path)
    return spec, agent, data
