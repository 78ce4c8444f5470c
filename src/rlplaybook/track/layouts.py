"""TensorBoard custom-scalar layouts: the PPO, SAC and model-based dashboards of
docs/platform.md ("Trackers"), panel by panel.

Each panel is a multiline chart whose tags are regular expressions, so one panel serves the
whole family (`(ppo|a2c|reinforce)/entropy`). The layout is written once into `RUN_DIR/tb/`
beside the scalars, with the run's config as text; TensorBoard shows it under "Custom Scalars".
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import yaml

PG = "(ppo|a2c|reinforce)"
CRITIC = "(sac|td3)"

# panel title -> tag regexes, in dashboard order
PPO_LAYOUT: dict[str, list[str]] = {
    "Episode Return (mean & median)": [r"episode/return_mean", r"episode/return_median",
                                       r"eval/return_mean"],
    "Success Rate": [r"episode/success_rate"],
    "Entropy": [rf"{PG}/entropy"],
    "KL to Old Policy": [r"ppo/kl_mean", r"ppo/approx_kl"],
    "Clip Fraction": [r"ppo/clip_fraction"],
    "Policy Loss / Value Loss": [rf"{PG}/policy_loss", rf"{PG}/value_loss"],
    "Explained Variance": [r"explained_variance"],
    "Advantage Stats": [r"adv/mean", r"adv/std"],
    "Grad Norm & LR": [r"optim/grad_norm", r"optim/lr_policy", r"optim/lr_value"],
    "Intrinsic vs Extrinsic": [r"reward/ext_mean", r"reward/int_mean", r"reward/intrinsic_share"],
    "Timing": [r"time/fps", r"time/wall_clock"],
}
SAC_LAYOUT: dict[str, list[str]] = {
    "Episode Return": [r"episode/return_mean", r"eval/return_mean"],
    "Policy Entropy & alpha": [r"sac/policy_entropy", r"sac/alpha"],
    "Policy Std (per-dim mean)": [r"sac/policy_std_mean"],
    "Critic Losses": [rf"{CRITIC}/critic1_loss", rf"{CRITIC}/critic2_loss", r"dqn/loss"],
    "Actor Loss": [rf"{CRITIC}/actor_loss"],
    "Replay Health": [r"replay/size", r"replay/age_mean", r"replay/prio_mean"],
    "Intrinsic vs Extrinsic": [r"reward/ext_mean", r"reward/int_mean", r"reward/intrinsic_share"],
    "Obs/Return Norm": [r"norm/obs_mean", r"norm/obs_std"],
}
MODEL_BASED_LAYOUT: dict[str, list[str]] = {
    "Episode Return": [r"episode/return_mean", r"eval/return_mean"],
    "Model Error": [r"model/one_step_loss", r"model/k_step_loss"],
    "Ensemble Disagreement": [r"model/ensemble_disagreement"],
    "MPC Planning": [r"mpc/plan_value", r"mpc/realized_return"],
    "MPC Budget": [r"mpc/H", r"mpc/N", r"mpc/elites_M", r"mpc/iters_L"],
    "MBPO Mix": [r"mbpo/rollout_K", r"mbpo/imagined_real_ratio"],
    "Dreamer Latent": [r"dreamer/kl", r"dreamer/free_bits"],
    "Imagination Horizon": [r"dreamer/imagination_H"],
    "Safety/Constraints": [r"cost/return", r"cost/rate", r"lagrange/lambda"],
}
LAYOUTS = {"ppo": ("PPO / Actor-Critic", PPO_LAYOUT), "sac": ("SAC", SAC_LAYOUT),
           "model_based": ("Model-Based (MPC / MBPO / Dreamer)", MODEL_BASED_LAYOUT)}
ON_POLICY = ("ppo", "a2c", "reinforce")
OFF_POLICY = ("sac", "td3", "dqn")
# model-based methods; MBPO's policy is SAC, so it gets that dashboard too
MODEL_BASED = {"mpc": ["model_based"], "dreamer": ["model_based"], "mbpo": ["model_based", "sac"]}


def layouts_for(algo: str, choice: str = "auto") -> list[str]:
    """Which dashboards a run gets: its family's under `auto`, all three for an unknown one."""
    if choice == "off":
        return []
    if choice == "all":
        return list(LAYOUTS)
    if choice != "auto":
        return [choice]
    if algo in ON_POLICY:
        return ["ppo"]
    if algo in OFF_POLICY:
        return ["sac"]
    if algo in MODEL_BASED:
        return list(MODEL_BASED[algo])
    return list(LAYOUTS)


def custom_scalar_layout(names: list[str]) -> dict[str, dict[str, list]]:
    """SummaryWriter.add_custom_scalars form: {category: {title: ["Multiline", [regexes]]}}."""
    return {LAYOUTS[n][0]: {title: ["Multiline", tags] for title, tags in LAYOUTS[n][1].items()}
            for n in names}


class LayoutWriter:
    """Writes the layout and the config text once, then nothing: a Logger backend so it shares
    the run's lifetime (the scalars themselves come from the TensorBoard backend)."""

    def __init__(self, log_dir: str, names: list[str], config: Mapping[str, Any]) -> None:
        from torch.utils.tensorboard import SummaryWriter

        os.makedirs(log_dir, exist_ok=True)
        self._writer = SummaryWriter(log_dir=log_dir, filename_suffix=".layout")
        if names:
            self._writer.add_custom_scalars(custom_scalar_layout(names))
        text = yaml.safe_dump(dict(config), sort_keys=False)
        self._writer.add_text("config", "```\n" + text + "```", 0)
        self._writer.flush()

    def write(self, metrics: Mapping[str, Any], step: int) -> None:
        pass

    def close(self) -> None:
        self._writer.close()
