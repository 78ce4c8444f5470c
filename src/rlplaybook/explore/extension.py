"""The `bonus` extension: intrinsic rewards for any algorithm, by configuration.

    rlplaybook train dqn --env rlplaybook/DeepSea-v0 --set bonus=count --set bonus_beta=0.1

Training transitions reach the agent with r = r_ext + beta_t clip(r_int / sigma, 0, c)
(`explore.wrapper.BonusTransform`, the `bonus` stage of the transition pipeline), or with
the bonus as the `reward_int` stream for an agent that learns it (PPO int_value_head=true);
evaluation never sees the bonus (acting is untouched). With
`visit_heatmap=true` a grid-like env's state visits are drawn to RUN_DIR/visits.png. With
`param_noise=true` PPO collects each rollout with adaptively perturbed policy weights
(`explore.param_noise`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

from rlplaybook.core.agent import innermost
from rlplaybook.core.config import param
from rlplaybook.core.errors import ConfigError
from rlplaybook.core.streams import learned_streams
from rlplaybook.experiment.callbacks import Callback
from rlplaybook.experiment.extensions import Extension
from rlplaybook.experiment.transitions import add_transform, wrap_inside


@dataclass
class BonusConfig:
    bonus: Literal["none", "count", "simhash", "pseudocount", "icm", "rnd"] = param(
        "none", "intrinsic reward added to training rewards (none: off)")
    bonus_beta: float = param(0.1, "scale beta of r = r_ext + beta r_int (suggested: 1e-3 to 1e-1; "
                              "counts 0.1-1)", min=0.0)
    bonus_beta_final: float | None = param(None, "anneal beta to this by the end of the run (None: constant)",
                                           min=0.0)
    bonus_schedule: Literal["linear", "exponential", "cosine"] = param(
        "linear", "shape of the beta annealing when bonus_beta_final is set")
    bonus_normalize: Literal["auto", "std", "off"] = param(
        "auto", "divide r_int by its running std (auto: std for icm/rnd, off for the counts in (0, 1])")
    bonus_clip: float = param(5.0, "clip the (normalised) r_int to [0, this] before mixing", min=0.0,
                              min_exclusive=True)
    count_bins: int = param(0, "bonus=count on a Box observation: count cells of a grid with this many "
                            "bins per dimension over the space's bounds (0: exact values)", min=0,
                            max=1_000_000)
    simhash_bits: int = param(32, "SimHash code length k (also pseudocount's bits for real-valued obs)",
                              min=1, max=512)
    pseudocount_eps: float = param(0.01, "eps in beta / sqrt(N^ + eps)", min=0.0, min_exclusive=True)
    curiosity_eta: float = param(1.0, "eta scaling ICM / RND prediction errors (cancels under std norm)",
                                 min=0.0, min_exclusive=True)
    icm_forward_weight: float = param(0.2, "ICM loss (1 - w) L_inverse + w L_forward (Pathak: 0.2)",
                                      min=0.0, max=1.0)
    icm_feature_dim: int = param(32, "ICM feature width of phi(s)", min=1)
    rnd_output_dim: int = param(64, "RND target / predictor output width", min=1)
    bonus_hidden_sizes: tuple[int, ...] = param((64, 64), "hidden widths of the ICM / RND networks",
                                                min=1, max=16384)
    bonus_lr: float = param(1e-3, "Adam learning rate of the ICM / RND networks", min=0.0,
                            min_exclusive=True)
    bonus_buffer_size: int = param(10_000, "FIFO of recent transitions the ICM / RND nets train on", min=1)
    bonus_batch_size: int = param(128, "minibatch of an ICM / RND gradient step", min=1)
    bonus_train_every: int = param(128, "env steps between ICM / RND training rounds", min=1)
    bonus_gradient_steps: int = param(4, "gradient steps per ICM / RND training round", min=1)
    visit_heatmap: bool = param(False, "draw state visits of a grid-like env to RUN_DIR/visits.png")
    param_noise: bool = param(False, "PPO: act with adaptively perturbed policy weights, new each rollout")
    param_noise_std: float = param(0.1, "initial sigma of the weight noise (Plappert et al.: 0.1)", min=0.0,
                                   min_exclusive=True)
    param_noise_delta: float = param(0.1, "target policy distance: RMS mean-action gap (Box), KL (Discrete)",
                                     min=0.0, min_exclusive=True)
    param_noise_adapt: float = param(1.01, "sigma *= this below delta, /= above (Plappert et al.: 1.01)",
                                     min=1.0, min_exclusive=True)

    def __post_init__(self) -> None:
        if self.bonus_beta_final is not None and self.bonus_schedule == "exponential" and (
                self.bonus_beta <= 0 or self.bonus_beta_final <= 0):
            raise ConfigError(f"bonus_schedule=exponential needs bonus_beta > 0 and bonus_beta_final > 0, "
                              f"got {self.bonus_beta} and {self.bonus_beta_final}")


class HeatmapCallback(Callback):
    def __init__(self, wrapper_holder: BonusExtension) -> None:
        self.holder = wrapper_holder

    def on_end(self, trainer: Any) -> None:
        from rlplaybook.explore.heatmap import save_heatmap

        stage = self.holder.transform
        if trainer.run_dir is not None and stage is not None and stage.visits is not None:
            save_heatmap(stage.visits, stage.grid_shape, f"{trainer.run_dir}/visits.png",
                         title=f"state visits, {trainer.env_id}, {trainer.steps} steps")


class BonusExtension(Extension):
    key = "bonus"
    Config = BonusConfig

    @classmethod
    def enabled(cls, config: BonusConfig) -> bool:
        return config.bonus != "none" or config.visit_heatmap or config.param_noise

    @classmethod
    def produces(cls, config: BonusConfig) -> frozenset[str]:
        return frozenset({"reward_int"}) if config.bonus != "none" else frozenset()

    def __init__(self, config: BonusConfig, spec: Any) -> None:
        super().__init__(config, spec)
        self.transform = None

    def wrap_agent(self, agent: Any, obs_space: Any, action_space: Any) -> Any:
        from rlplaybook.explore.bonuses import make_bonus
        from rlplaybook.explore.heatmap import grid_cells
        from rlplaybook.explore.wrapper import BonusTransform

        c, trainer = self.config, self.spec.trainer
        if c.bonus in ("icm", "rnd") and c.bonus_buffer_size < trainer.n_envs:
            raise ConfigError(f"bonus_buffer_size {c.bonus_buffer_size} is smaller than one vector step "
                              f"(n_envs = {trainer.n_envs}); allowed: >= {trainer.n_envs}")
        cells = None
        if c.visit_heatmap:
            cells = grid_cells(self.spec.env, trainer.env_kwargs, obs_space)
        if c.bonus != "none" or c.visit_heatmap:
            bonus = None if c.bonus == "none" else make_bonus(c, obs_space, action_space, trainer.seed + 7)
            separate = "reward_int" in learned_streams(innermost(agent))
            self.transform = BonusTransform(bonus, c, trainer.total_steps, cells, separate)
            agent = add_transform(agent, self.transform)
        if c.param_noise:  # changes acting, not the transitions: an agent wrapper
            from rlplaybook.explore.param_noise import ParamNoiseAgent

            agent = wrap_inside(agent, lambda inner: ParamNoiseAgent(
                inner, c.param_noise_std, c.param_noise_delta, c.param_noise_adapt, trainer.seed + 11))
        return agent

    def callbacks(self) -> list[Callback]:
        return [HeatmapCallback(self)] if self.config.visit_heatmap else []
