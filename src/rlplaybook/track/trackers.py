"""External trackers behind the Logger facade: MLflow and Weights & Biases.

Both log the run's config once at start (MLflow params, W&B config) and every Logger event
as metrics at its env step, with our metric keys unchanged. Each package is imported only
when its backend is built.

- MLflow: a local SQLite store under the run directory by default (`RUN_DIR/mlflow.db`,
  artifacts in `RUN_DIR/mlartifacts`), or any tracking URI given (`http://...`,
  `sqlite:///...`, `databricks`).
- W&B: offline by default (files under `RUN_DIR/wandb/`, `wandb sync` uploads them later);
  `online` when configured (needs `wandb login` or WANDB_API_KEY).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Mapping
from typing import Any

from rlplaybook.core.errors import ConfigError


def _numbers(metrics: Mapping[str, Any]) -> dict[str, float]:
    return {k: float(v) for k, v in metrics.items()
            if isinstance(v, (int, float)) and not isinstance(v, bool)}


def _flat_params(config: Mapping[str, Any]) -> dict[str, str]:
    return {str(k): str(v) for k, v in config.items()}


class MLflowBackend:
    """One MLflow run per rlplaybook run, written through `MlflowClient` (no global state,
    so several runs in one process do not share an active run)."""

    def __init__(self, run_dir: str, config: Mapping[str, Any], tracking_uri: str = "",
                 experiment: str = "rlplaybook", run_name: str | None = None) -> None:
        from mlflow.entities import Metric, Param
        from mlflow.tracking import MlflowClient

        run_dir = os.path.abspath(run_dir)
        self.tracking_uri = tracking_uri or f"sqlite:///{os.path.join(run_dir, 'mlflow.db')}"
        self.client = MlflowClient(tracking_uri=self.tracking_uri)
        found = self.client.get_experiment_by_name(experiment)
        if found is not None:
            experiment_id = found.experiment_id
        else:
            artifacts = None if tracking_uri else "file://" + os.path.join(run_dir, "mlartifacts")
            experiment_id = self.client.create_experiment(experiment, artifact_location=artifacts)
        run = self.client.create_run(experiment_id, run_name=run_name or os.path.basename(run_dir))
        self.run_id = run.info.run_id
        params = [Param(k, v[:6000]) for k, v in _flat_params(config).items()]
        for i in range(0, len(params), 100):  # MLflow takes at most 100 params per batch
            self.client.log_batch(self.run_id, params=params[i:i + 100])
        self._metric = Metric

    def write(self, metrics: Mapping[str, Any], step: int) -> None:
        now = int(time.time() * 1000)
        rows = [self._metric(k, v, now, step) for k, v in _numbers(metrics).items() if math.isfinite(v)]
        for i in range(0, len(rows), 1000):
            self.client.log_batch(self.run_id, metrics=rows[i:i + 1000])

    def close(self) -> None:
        self.client.set_terminated(self.run_id)


WANDB_MODES = ("offline", "online", "disabled")


class WandbBackend:
    def __init__(self, run_dir: str, config: Mapping[str, Any], project: str = "rlplaybook",
                 mode: str = "offline", entity: str | None = None, name: str | None = None) -> None:
        if mode not in WANDB_MODES:
            raise ConfigError(f"wandb_mode {mode!r} is not one of {', '.join(WANDB_MODES)}")
        import wandb

        run_dir = os.path.abspath(run_dir)
        self.run = wandb.init(
            project=project, entity=entity or None, mode=mode, dir=run_dir,
            name=name or os.path.basename(run_dir), config=dict(config), reinit="create_new",
            settings=wandb.Settings(console="off", silent=True, x_disable_stats=True),
        )
        self.run_path = getattr(self.run, "dir", None)

    def write(self, metrics: Mapping[str, Any], step: int) -> None:
        self.run.log(_numbers(metrics), step=step)

    def close(self) -> None:
        self.run.finish()
