"""Planning with options on a known MDP: exact multi-time option models and SMDP value
iteration (Sutton, Precup & Singh 1999, sections 3-4; docs/hierarchical.md).

The multi-time model of option o (section 4 of the paper) is, in matrix form with
P_pi / r_pi the one-step model under o's policy and c = 1 - beta the continuation
probability on arrival (0 at terminal states, which end everything):

    R_o = r_pi + gamma P_pi diag(c) R_o              ->  R_o = (I - gamma P_pi diag(c))^-1 r_pi
    P_o = gamma P_pi diag(1 - c) + gamma P_pi diag(c) P_o
        ->  P_o = (I - gamma P_pi diag(c))^-1 gamma P_pi diag(1 - c)

so P_o(s, s') already carries the discount E[gamma^k] of the option's random duration k.
Both come from one batched dense solve over all options (S is ~10^2 here). SMDP value
iteration is then V <- max_{o in O(s)} [R_o(s) + sum_s' P_o(s, s') V(s')].
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from rlplaybook.core.errors import ConfigError
from rlplaybook.hierarchy.options import Option, stack
from rlplaybook.tabular.mdp import MDP


@dataclass(frozen=True)
class OptionModels:
    """R [S, O] expected discounted reward until termination; P [S, O, S] discounted
    termination-state distribution; available [S, O] (initiation sets)."""

    R: np.ndarray
    P: np.ndarray
    available: np.ndarray


@dataclass(frozen=True)
class SMDPResult:
    """V [S], Q [S, O] (-inf where o is not available), greedy option per state [S] (-1 where
    none is available), sweeps used, and sup-norm change of each sweep."""

    V: np.ndarray
    Q: np.ndarray
    policy: np.ndarray
    sweeps: int
    deltas: np.ndarray


def option_models(mdp: MDP, options: list[Option]) -> OptionModels:
    """Exact multi-time models of every option (the closed forms in the module docstring)."""
    S, A, gamma = mdp.n_states, mdp.n_actions, mdp.gamma
    if options and options[0].n_states != S:
        raise ConfigError(f"options cover {options[0].n_states} states but the MDP has {S} "
                          "(build them with the MDP's n_states, which counts its sink state)")
    if gamma >= 1.0:
        raise ConfigError(f"gamma = {gamma} for option models; allowed: gamma < 1 (an option "
                          "that never terminates would have an unbounded model)")
    available, policy, termination = stack(options, A)
    # one-step model under each option's policy: P_pi[o] = sum_a pi_o(a|s) P(.|s,a)
    P = mdp.dense_P()  # [S, A, S]
    P_pi = np.einsum("osa,sax->osx", policy, P)
    r_pi = np.einsum("osa,sa->os", policy, mdp.R)
    cont = (1.0 - termination.T) * ~mdp.terminal  # [O, S]
    system = np.eye(S)[None] - gamma * P_pi * cont[:, None, :]
    rhs = np.concatenate([r_pi[:, :, None], gamma * P_pi * (1.0 - cont)[:, None, :]], axis=2)
    try:
        solved = np.linalg.solve(system, rhs)
    except np.linalg.LinAlgError:
        raise ConfigError("an option model is singular (an option that never terminates under "
                          "gamma); check the options' termination probabilities") from None
    R = solved[:, :, 0].T.copy()  # [S, O]
    P_o = np.ascontiguousarray(solved[:, :, 1:].transpose(1, 0, 2))  # [S, O, S]
    return OptionModels(R=R, P=P_o, available=available & ~mdp.terminal[:, None])


def smdp_q_values(models: OptionModels, V: np.ndarray) -> np.ndarray:
    """Q(s, o) = R_o(s) + sum_s' P_o(s, s') V(s'), -inf where o cannot start."""
    S, O = models.R.shape
    Q = models.R + (models.P.reshape(S * O, S) @ V).reshape(S, O)
    return np.where(models.available, Q, -np.inf)


def smdp_value_iteration(mdp: MDP, options: list[Option] | OptionModels, tol: float = 1e-6,
                         max_sweeps: int = 100_000) -> SMDPResult:
    """Synchronous SMDP value iteration from V = 0 until a sweep changes V by at most `tol`
    (sup norm). A sweep costs one [S*O, S] mat-vec. States where no option can start (the
    terminal ones) keep V = 0."""
    if not tol > 0:
        raise ConfigError(f"tol = {tol!r}; allowed: a float > 0")
    models = options if isinstance(options, OptionModels) else option_models(mdp, options)
    V = np.zeros(mdp.n_states)
    live = models.available.any(axis=1)
    deltas = []
    for _ in range(max_sweeps):
        Q = smdp_q_values(models, V)
        V_next = np.where(live, Q.max(axis=1, initial=-np.inf, where=models.available), 0.0)
        delta = float(np.abs(V_next - V).max())
        deltas.append(delta)
        V = V_next
        if delta <= tol:
            break
    else:
        warnings.warn(f"smdp_value_iteration: change {deltas[-1]:.3g} > tol {tol:g} after "
                      f"{max_sweeps} sweeps", RuntimeWarning, stacklevel=2)
    Q = smdp_q_values(models, V)
    return SMDPResult(V=V, Q=Q, policy=greedy_options(Q, models.available), sweeps=len(deltas),
                      deltas=np.asarray(deltas))


def greedy_options(Q: np.ndarray, available: np.ndarray) -> np.ndarray:
    """argmax over the available options per state; -1 where none is available."""
    masked = np.where(available, Q, -np.inf)
    return np.where(available.any(axis=1), np.argmax(masked, axis=1), -1)


def interruption_policy(Q: np.ndarray, options: list[Option], n_actions: int) -> np.ndarray:
    """The Markov primitive policy pi(a|s) = pi_{o*(s)}(a|s), o*(s) = argmax_o Q(s, o):
    re-choosing the greedy option at every step ("interruption", section 5 of the paper,
    which never does worse than running the greedy options to termination). States with no
    available option (terminal) act uniformly; their value is 0 whatever they do."""
    available, policy, _ = stack(options, n_actions)
    best = greedy_options(Q, available)
    S = available.shape[0]
    pi = np.full((S, n_actions), 1.0 / n_actions)
    live = best >= 0
    pi[live] = policy[best[live], np.flatnonzero(live)]
    return pi


def option_policy_values(models: OptionModels, mu: np.ndarray) -> np.ndarray:
    """V^mu of the policy over options mu [S] (each option run to termination): the linear
    SMDP equation V = R_mu + P_mu V; states with mu = -1 have V = 0."""
    S = models.R.shape[0]
    live = mu >= 0
    pick = np.where(live, mu, 0)
    R_mu = np.where(live, models.R[np.arange(S), pick], 0.0)
    P_mu = models.P[np.arange(S), pick] * live[:, None]
    return np.linalg.solve(np.eye(S) - P_mu, R_mu)
