"""The Lagrange multiplier of a constrained objective (Altman 1999; Ray et al. 2019; docs/safe_rl.md):

    max_pi  J(pi) - lambda (J_C(pi) - d),        lambda <- [lambda + eta_lambda (J_C - d)]_+

J_C is estimated by the mean cost return of recently finished episodes. The multiplier rises
while the constraint is violated and decays back towards 0 once it holds, so the penalty is
as large as the constraint needs and no larger.
"""

from __future__ import annotations

from typing import Any

import numpy as np


class LagrangeMultiplier:
    def __init__(self, cost_limit: float, lr: float, init: float = 0.0,
                 max_value: float | None = None) -> None:
        self.cost_limit, self.lr, self.max_value = float(cost_limit), float(lr), max_value
        self.value = float(init)
        self.updates = 0

    def update(self, cost_returns) -> float:
        """One projected gradient-ascent step on lambda from a batch of episode cost returns."""
        j_c = float(np.mean(cost_returns))
        self.value = max(0.0, self.value + self.lr * (j_c - self.cost_limit))
        if self.max_value is not None:
            self.value = min(self.value, self.max_value)
        self.updates += 1
        return self.value

    def state_dict(self) -> dict[str, Any]:
        return {"value": self.value, "updates": self.updates}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.value, self.updates = float(state["value"]), int(state["updates"])
