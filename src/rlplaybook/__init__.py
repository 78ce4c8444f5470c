"""rlplaybook: the reinforcement-learning playbook as one library.

Layers (lower never imports higher): core -> envs, tabular -> nets, buffers -> algos ->
track -> experiment -> cli. See docs/architecture.md.

The façade (`train`, `load`, `resume`; rlplaybook/api.py) imports nothing until it is
called, so `import rlplaybook` stays cheap (and `import rlplaybook.tabular` torch-free):

    summary = rlplaybook.train("ppo", "CartPole-v1", steps=50_000, run_dir="runs/cp", seed=0)
    agent = rlplaybook.load("runs/cp")
    action = agent.predict(obs)
"""

from __future__ import annotations

__version__ = "0.1.0"
__all__ = ["load", "resume", "train"]


def train(algo: str, env: object, steps: int | None = None, run_dir: str | None = None,
          seed: int | None = None, **config_fields: object) -> dict[str, object]:
    """Train `algo` on `env` (an id, an Env subclass, an Env instance or a zero-argument
    factory) into `run_dir`; returns the summary plus `run_dir`. Keyword arguments are config
    fields (`lr=3e-4`, `n_envs=4`), checked like `--set` (see `rlplaybook.api.train`)."""
    from rlplaybook.api import train as _train

    return _train(algo, env, steps, run_dir, seed, **config_fields)


def load(run_dir: str, *, env: object = None, checkpoint: str | None = None) -> object:
    """The trained agent of `run_dir` as a `rlplaybook.api.Policy`: `predict(obs)` takes one
    observation or a batch and returns the greedy action(s) in the same shape convention.
    `env`: the Python object a Python-only run was trained on."""
    from rlplaybook.api import load as _load

    return _load(run_dir, env=env, checkpoint=checkpoint)


def resume(run_dir: str, steps: int | None = None, *, env: object = None,
           **options: object) -> dict[str, object]:
    """Continue `run_dir` from its last checkpoint (see `rlplaybook.api.resume`)."""
    from rlplaybook.api import resume as _resume

    return _resume(run_dir, steps, env=env, **options)
