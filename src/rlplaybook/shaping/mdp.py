"""Potential-based shaping of a finite MDP, and why it keeps the optimal policy.

Shaped reward (Ng, Harada & Russell 1999), in expectation over s' ~ P(. | s, a):

    R'(s, a) = R(s, a) + gamma * sum_s' P(s' | s, a) Phi(s') - Phi(s),   Phi(terminal) = 0

Claim: Q'*(s, a) = Q*(s, a) - Phi(s)   (so V'* = V* - Phi and argmax_a is unchanged).
Check that the right side solves the shaped Bellman optimality equation:

    R'(s, a) + gamma sum_s' P(s'|s, a) max_a' [Q*(s', a') - Phi(s')]
  = R(s, a) + gamma sum P Phi(s') - Phi(s) + gamma sum P V*(s') - gamma sum P Phi(s')
  = R(s, a) + gamma sum P V*(s') - Phi(s)
  = Q*(s, a) - Phi(s).

The solution is unique for gamma < 1 (contraction), and for gamma = 1 when terminals are
absorbing with V = 0, which is exactly where Phi(terminal) = 0 is needed: a terminal with
Phi != 0 would pay gamma * Phi(s_T) on entering it and never take it back, so the shaped
return would depend on which terminal an episode ends in, and the optimum could move. (The
seed writes Q'* = Q* + Phi; the sign is the other way, as the derivation and the test show.)

A bonus that is not of the form gamma Phi(s') - Phi(s) (e.g. "+1 for every spin") has no
such cancellation along a trajectory and can change the optimal policy.
"""

from __future__ import annotations

import numpy as np

from rlplaybook.core.errors import ConfigError
from rlplaybook.tabular.mdp import MDP, _Stacked


def shaping_rewards(mdp: MDP, phi: np.ndarray, weight: float = 1.0) -> np.ndarray:
    """F(s, a) = weight * (gamma E[Phi(s')] - Phi(s)), [S, A], with Phi(terminal) forced to 0."""
    phi = np.asarray(phi, dtype=np.float64)
    if phi.shape != (mdp.n_states,):
        raise ConfigError(f"potential has shape {phi.shape}; expected [{mdp.n_states}] (one per state)")
    if not np.isfinite(phi).all():
        raise ConfigError("potential contains NaN or inf; Phi(s) must be finite")
    phi = np.where(mdp.terminal, 0.0, phi)
    expected_next = (mdp.transition_matrix @ phi).reshape(mdp.n_states, mdp.n_actions)
    return weight * (mdp.gamma * expected_next - phi[:, None])


def shape_mdp(mdp: MDP, phi: np.ndarray, weight: float = 1.0) -> MDP:
    """The same dynamics with R' = R + weight (gamma P Phi - Phi)."""
    return with_rewards(mdp, mdp.R + shaping_rewards(mdp, phi, weight))


def add_bonus(mdp: MDP, bonus: np.ndarray) -> MDP:
    """The same dynamics with an arbitrary reward bonus R + bonus(s, a) (not potential-based)."""
    bonus = np.asarray(bonus, dtype=np.float64)
    if bonus.shape != mdp.R.shape:
        raise ConfigError(f"bonus has shape {bonus.shape}; expected [S, A] = {mdp.R.shape}")
    return with_rewards(mdp, mdp.R + np.where(mdp.terminal[:, None], 0.0, bonus))


def with_rewards(mdp: MDP, R: np.ndarray) -> MDP:
    out = MDP(_Stacked(mdp.transition_matrix, mdp.n_actions), R, mdp.gamma, terminal=mdp.terminal.copy())
    out.sink_state = mdp.sink_state
    return out
