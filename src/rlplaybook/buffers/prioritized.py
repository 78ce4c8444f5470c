"""Prioritized experience replay (Schaul et al. 2016) over a vectorized numpy sum tree.

P(i) = p_i^alpha / sum_k p_k^alpha with p_i = |delta_i| + eps; new transitions get the
largest priority seen so far, so each is replayed at least once soon. Sampling is
stratified (one draw per equal slice of the total mass) and corrected by importance
weights w_i = (N P(i))^-beta / max_j w_j, with beta annealed to 1 by the agent.

The tree is a flat array, root at 1, leaves at [leaf0, 2 leaf0): an update writes the
leaves and recomputes every ancestor level from its children in one numpy op per level
(duplicate indices are harmless: parents are recomputed, never incremented, so there is no
floating-point drift either). A search descends all batch_size values at once.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from rlplaybook.buffers.replay import ReplayBuffer


class SumTree:
    """Sums and minima over `capacity` non-negative leaves, updated and searched in batches."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.depth = max(1, (capacity - 1).bit_length())
        self.leaf0 = 1 << self.depth
        self.sums = np.zeros(2 * self.leaf0, dtype=np.float64)
        self.mins = np.full(2 * self.leaf0, np.inf, dtype=np.float64)

    @property
    def total(self) -> float:
        return float(self.sums[1])

    @property
    def min(self) -> float:
        return float(self.mins[1])

    def update(self, leaves: np.ndarray, values: np.ndarray) -> None:
        nodes = np.asarray(leaves, dtype=np.int64) + self.leaf0
        values = np.asarray(values, dtype=np.float64)
        self.sums[nodes] = values
        self.mins[nodes] = values
        for _ in range(self.depth):
            nodes = nodes >> 1
            left, right = 2 * nodes, 2 * nodes + 1
            self.sums[nodes] = self.sums[left] + self.sums[right]
            self.mins[nodes] = np.minimum(self.mins[left], self.mins[right])

    def find(self, mass: np.ndarray) -> np.ndarray:
        """Leaf i whose prefix-sum interval [S_{i-1}, S_i) holds each value of `mass`."""
        mass = np.array(mass, dtype=np.float64)
        nodes = np.ones(mass.shape, dtype=np.int64)
        for _ in range(self.depth):
            left = 2 * nodes
            left_mass = self.sums[left]
            go_right = mass >= left_mass
            mass -= left_mass * go_right
            nodes = left + go_right
        return nodes - self.leaf0

    def leaves(self, index: np.ndarray) -> np.ndarray:
        return self.sums[np.asarray(index) + self.leaf0]


class PrioritizedReplayBuffer(ReplayBuffer):
    def __init__(self, *args, alpha: float = 0.6, eps: float = 1e-6, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.alpha, self.eps = float(alpha), float(eps)
        self.tree = SumTree(self.capacity)
        self.max_priority = 1.0  # of p^alpha; new transitions enter with it

    def add(self, *args, **kwargs) -> None:
        row = self.pos
        super().add(*args, **kwargs)
        slots = row * self.n_envs + np.arange(self.n_envs)
        self.tree.update(slots, np.full(self.n_envs, self.max_priority))

    def sample_slots(self, batch_size: int, beta: float) -> tuple[np.ndarray, np.ndarray]:
        size = self.size
        if size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        total = self.tree.total
        # stratified: one uniform draw inside each of batch_size equal slices of the mass
        mass = (np.arange(batch_size) + self.rng.random(batch_size)) * (total / batch_size)
        # rounding can put a draw at the very end of the mass, past the last stored leaf
        slots = np.minimum(self.tree.find(mass), size - 1)
        probs = self.tree.leaves(slots) / total
        # importance weights (N P(i))^-beta normalised by the largest, from the smallest p
        min_prob = self.tree.min / total
        weights = (probs / min_prob) ** (-beta)
        return slots, weights.astype(np.float32)

    def update_priorities(self, slots: np.ndarray, td_errors: np.ndarray) -> None:
        """p_i = (|delta_i| + eps)^alpha for the slots just trained on."""
        priorities = (np.abs(np.asarray(td_errors, dtype=np.float64)) + self.eps) ** self.alpha
        self.tree.update(slots, priorities)
        self.max_priority = max(self.max_priority, float(priorities.max()))

    def metrics(self) -> dict[str, float]:
        out = super().metrics()
        if self.size:
            out["replay/prio_mean"] = self.tree.total / self.size
        return out

    def state_dict(self, include_contents: bool = False) -> dict[str, Any]:
        state = super().state_dict(include_contents)
        if include_contents:
            state["contents"]["priorities"] = self.tree.leaves(np.arange(self.size))  # written slots
            state["contents"]["max_priority"] = self.max_priority
        return state

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        super().load_state_dict(state)
        contents = state.get("contents")
        if contents is not None:
            priorities = np.asarray(contents["priorities"], dtype=np.float64)
            self.tree = SumTree(self.capacity)
            written = np.flatnonzero(priorities > 0)
            self.tree.update(written, priorities[written])
            self.max_priority = float(contents["max_priority"])
