"""The experiment platform's extensions: trackers (TensorBoard layouts, MLflow, W&B) and alerts.

Both only add Logger backends (`backends(run_dir)`), so they work with every algorithm and
cost a plain run nothing beyond the rules' dictionary look-ups per logged update.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Literal

from rlplaybook.core.config import param
from rlplaybook.experiment.extensions import Extension
from rlplaybook.track.alerts import AlertsBackend, AlertsConfig, build_rules, policy_info
from rlplaybook.track.logger import read_jsonl


@dataclass
class TrackingConfig:
    tb_layouts: Literal["auto", "ppo", "sac", "model_based", "all", "off"] = param(
        "auto", "TensorBoard custom-scalar dashboards in tb/ (auto: the algorithm family's)")
    mlflow: bool = param(False, "also log to MLflow")
    mlflow_uri: str = param("", "MLflow tracking URI (empty: SQLite store RUN_DIR/mlflow.db)")
    mlflow_experiment: str = param("rlplaybook", "MLflow experiment name")
    wandb: bool = param(False, "also log to Weights & Biases")
    wandb_mode: Literal["offline", "online"] = param("offline", "W&B mode (offline: RUN_DIR/wandb/)")
    wandb_project: str = param("rlplaybook", "W&B project")
    wandb_entity: str = param("", "W&B entity (team or user; empty: your default)")


class TrackingExtension(Extension):
    key = "tracking"
    Config = TrackingConfig

    @classmethod
    def enabled(cls, config: TrackingConfig) -> bool:
        return config.tb_layouts != "off" or config.mlflow or config.wandb

    def backends(self, run_dir: str) -> list[Any]:
        cfg, spec = self.config, self.spec
        config = spec.to_dict()
        out: list[Any] = []
        if cfg.tb_layouts != "off" and spec.trainer.tensorboard:
            from rlplaybook.track.layouts import LayoutWriter, layouts_for

            out.append(LayoutWriter(os.path.join(run_dir, "tb"), layouts_for(spec.algo, cfg.tb_layouts),
                                    config))
        if cfg.mlflow:
            from rlplaybook.track.trackers import MLflowBackend

            out.append(MLflowBackend(run_dir, config, cfg.mlflow_uri, cfg.mlflow_experiment))
        if cfg.wandb:
            from rlplaybook.track.trackers import WandbBackend

            out.append(WandbBackend(run_dir, config, cfg.wandb_project, cfg.wandb_mode,
                                    cfg.wandb_entity or None))
        return out


class AlertsExtension(Extension):
    key = "alerts"
    Config = AlertsConfig

    @classmethod
    def enabled(cls, config: AlertsConfig) -> bool:
        return config.alerts

    def __init__(self, config: AlertsConfig, spec: Any) -> None:
        super().__init__(config, spec)
        self.backend: AlertsBackend | None = None

    def _action_space(self) -> Any:
        """The entropy rule judges by the policy's kind: read the action space off a probe env
        (not through wrap_agent, which Ray runs do not call and which would bar alerts from
        --ray-workers)."""
        from rlplaybook.envs.make import make_env

        trainer = self.spec.trainer
        try:
            from rlplaybook.envs.sources import env_options

            env = make_env(self.spec.env, **env_options(trainer))
        except Exception:  # any failure: an unknown kind leaves the entropy rule its relative test
            return None
        try:
            return env.action_space
        finally:
            env.close()

    def backends(self, run_dir: str) -> list[Any]:
        print_fn = None if self.config.alert_print else (lambda line: None)
        agent_config = self.spec.agent
        policy = policy_info(self._action_space(), agent_config)
        rules = build_rules(self.config, self.spec.trainer.total_steps, policy,
                            getattr(agent_config, "target_kl", None))
        self.backend = AlertsBackend(rules, run_dir, print_fn)
        metrics = os.path.join(run_dir, "metrics.jsonl")
        if os.path.isfile(metrics) and os.path.getsize(metrics):  # a resumed run
            self.backend.replay(read_jsonl(metrics, warn=False))
        return [self.backend]

    def summary(self) -> dict[str, Any]:
        return self.backend.summary() if self.backend is not None else {}
