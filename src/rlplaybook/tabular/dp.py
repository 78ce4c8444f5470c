"""Dynamic programming with a known model (Sutton & Barto 2018, ch. 4; docs/tabular.md).

Every sweep is one sparse mat-vec over the stacked [S * A, S] transition matrix plus a max
over a [S, A] view, so 10^6-state MDPs run in tens of milliseconds per sweep.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from rlplaybook.core.errors import ConfigError
from rlplaybook.tabular.mdp import MDP, unreachable_from_terminal

# SuperLU is exact and quick on small systems; above this size fill-in can explode on
# random graphs, so larger evaluations use a Krylov solver (BiCGSTAB) instead.
DIRECT_SOLVE_MAX_STATES = 2000


@dataclass(frozen=True)
class DPResult:
    """V [S], Q [S, A], greedy policy [S] (ints), and the number of sweeps / solves used."""

    V: np.ndarray
    Q: np.ndarray
    policy: np.ndarray
    iterations: int


def row_max(Q: np.ndarray) -> np.ndarray:
    """max_a Q[s, a]; an elementwise maximum across the A columns beats `Q.max(1)` for
    small A because numpy's reduction over a short inner axis is slow."""
    out = Q[:, 0].copy()
    for a in range(1, Q.shape[1]):  # loop over actions, never over states
        np.maximum(out, Q[:, a], out=out)
    return out


def bellman_optimality_backup(mdp: MDP, V: np.ndarray) -> np.ndarray:
    """(T V)(s) = max_a [R(s, a) + gamma sum_s' P(s'|s, a) V(s')]  (Sutton & Barto 2018, eq. 4.1)."""
    return row_max(mdp.q_values(V))


def bellman_expectation_backup(mdp: MDP, V: np.ndarray, pi: np.ndarray) -> np.ndarray:
    """(T_pi V)(s) = sum_a pi(a|s) [R(s, a) + gamma sum_s' P(s'|s, a) V(s')]
    (Sutton & Barto 2018, eq. 4.4)."""
    pi = mdp.check_policy(pi)
    Q = mdp.q_values(V)
    if pi.ndim == 1:
        return Q[np.arange(mdp.n_states), pi]
    return np.einsum("sa,sa->s", pi, Q)


def _result(mdp: MDP, V: np.ndarray, iterations: int) -> DPResult:
    V = np.where(mdp.terminal, 0.0, V)
    Q = mdp.q_values(V)
    return DPResult(V=V, Q=Q, policy=np.argmax(Q, axis=1), iterations=int(iterations))


def policy_evaluation(mdp: MDP, pi: np.ndarray, tol: float = 1e-10, max_iterations: int = 10_000) -> DPResult:
    """V^pi from the linear Bellman expectation equation (I - gamma P_pi) V = R_pi.

    `pi` is [S, A] probabilities or [S] action ints. Small MDPs are solved directly; large
    ones with BiCGSTAB until the Bellman residual ||R_pi + gamma P_pi V - V||_2 <= tol.
    Terminal states are pinned to V = 0. The returned `policy` is greedy w.r.t. Q^pi (one
    policy-improvement step).
    """
    S = mdp.n_states
    P_pi, R_pi = mdp.policy_model(pi)
    live = sp.diags_array((~mdp.terminal).astype(np.float64))
    P_pi = (live @ P_pi).tocsr()  # terminal rows become V(s) = 0
    R_pi = np.where(mdp.terminal, 0.0, R_pi)
    if mdp.gamma == 1.0:
        stuck = unreachable_from_terminal(P_pi, mdp.terminal)
        if stuck.size:
            raise ConfigError(
                f"gamma = 1.0 but the policy never reaches a terminal state from state {stuck[0]} "
                f"({stuck.size} such states), so V^pi is infinite or undefined; use gamma < 1"
            )
    system = (sp.eye_array(S, format="csr") - mdp.gamma * P_pi).tocsr()
    if S <= DIRECT_SOLVE_MAX_STATES:
        V = np.asarray(spla.spsolve(system.tocsc(), R_pi), dtype=np.float64).reshape(S)
        return _result(mdp, V, 1)
    iterations = 0

    def count(_x: np.ndarray) -> None:
        nonlocal iterations
        iterations += 1

    # floor the absolute target at float64 round-off of ||R_pi|| so BiCGSTAB cannot stall
    atol = max(tol, 1e-14 * float(np.linalg.norm(R_pi)))
    V, info = spla.bicgstab(system, R_pi, rtol=0.0, atol=atol, maxiter=max_iterations, callback=count)
    if info != 0:
        residual = float(np.abs(system @ V - R_pi).max())
        warnings.warn(
            f"policy_evaluation: BiCGSTAB stopped after {iterations} iterations with Bellman "
            f"residual {residual:.3g} > tol {tol:g}",
            RuntimeWarning,
            stacklevel=2,
        )
    return _result(mdp, V, iterations)


def policy_iteration(mdp: MDP, tol: float = 1e-10, max_iterations: int = 1000) -> DPResult:
    """Alternate exact evaluation and greedy improvement until the policy is stable.

    Starts from the uniform random policy, which reaches a terminal from every state
    whenever the MDP passed gamma = 1 validation. An action only changes when it beats
    the current one by more than round-off, so ties cannot make the loop cycle.
    """
    S = mdp.n_states
    uniform = np.full((S, mdp.n_actions), 1.0 / mdp.n_actions)
    policy = policy_evaluation(mdp, uniform, tol=tol).policy
    for iteration in range(1, max_iterations + 1):
        result = policy_evaluation(mdp, policy, tol=tol)
        Q = result.Q
        current = Q[np.arange(S), policy]
        best = row_max(Q)
        improves = best > current + 1e-9 * (1.0 + np.abs(best))
        if not improves.any():
            return DPResult(V=result.V, Q=Q, policy=policy, iterations=iteration)
        policy = np.where(improves, np.argmax(Q, axis=1), policy)
    warnings.warn(
        f"policy_iteration: policy still changing after {max_iterations} iterations",
        RuntimeWarning,
        stacklevel=2,
    )
    return DPResult(V=result.V, Q=Q, policy=policy, iterations=max_iterations)


def value_iteration(
    mdp: MDP, tol: float = 1e-8, max_iterations: int = 100_000, V0: np.ndarray | None = None
) -> DPResult:
    """Iterate V <- T V (Bellman optimality backup) until V is within `tol` of V*.

    With d = T V - V and gamma < 1, MacQueen's bounds (Puterman 1994, Thm 6.6.3) give
        T V + gamma/(1-gamma) min(d)  <=  V*  <=  T V + gamma/(1-gamma) max(d),
    so we stop once that bracket is narrower than 2 tol and return its midpoint. The span
    of d shrinks much faster than max|d| on well-mixing MDPs, so random MDPs converge in a
    few dozen sweeps instead of the ~log(tol)/log(gamma) a sup-norm test needs. For
    gamma = 1 (shortest-path problems) the test falls back to max|d| <= tol.
    """
    gamma = mdp.gamma
    V = np.zeros(mdp.n_states) if V0 is None else np.array(V0, dtype=np.float64)
    if V.shape != (mdp.n_states,):
        raise ConfigError(f"V0 has shape {V.shape}; expected [{mdp.n_states}]")
    scale = gamma / (1.0 - gamma) if gamma < 1.0 else None
    for sweep in range(1, max_iterations + 1):
        V_next = bellman_optimality_backup(mdp, V)
        diff = V_next - V
        V = V_next
        if scale is None:
            if np.abs(diff).max() <= tol:
                return _result(mdp, V, sweep)
        else:
            low, high = diff.min(), diff.max()
            if scale * (high - low) <= 2.0 * tol:
                return _result(mdp, V + scale * 0.5 * (low + high), sweep)
    warnings.warn(
        f"value_iteration: not within tol {tol:g} of V* after {max_iterations} sweeps",
        RuntimeWarning,
        stacklevel=2,
    )
    return _result(mdp, V, max_iterations)
