"""Experience storage: the on-policy rollout buffer (GAE) for PPO / A2C."""

from rlplaybook.buffers.rollout import RolloutBatch, RolloutBuffer, explained_variance

__all__ = ["RolloutBatch", "RolloutBuffer", "explained_variance"]
