"""Finite MDPs <S, A, P, R, gamma> (Sutton & Barto 2018, ch. 3) held as one stacked sparse matrix.

P(s' | s, a) is stored as a single CSR matrix of shape [S * A, S] whose row `s * A + a` is
the distribution over next states. One sparse mat-vec `P @ V` then gives the expected next
value of every (s, a) pair at once, and `.reshape(S, A)` turns it into a Q table, so no
dynamic-programming routine ever loops over states in Python.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order

from rlplaybook.core.errors import ConfigError, EnvError

ROW_SUM_TOL = 1e-6


class MDP:
    """A finite MDP with dense or sparse dynamics.

    Args:
        P: transition probabilities, either a dense array [S, A, S'] or a sequence of A
            matrices (scipy.sparse or dense) of shape [S, S'], one per action.
        R: expected immediate reward R(s, a), shape [S, A].
        gamma: discount in [0, 1].
        terminal: optional bool mask [S] of absorbing terminal states (value 0).

    Attributes:
        transition_matrix: CSR [S * A, S], row `s * A + a` holds P(. | s, a).
        R: read-only [S, A] float64.
        terminal: read-only [S] bool (all False when none were given).
        sink_state: index of the "episode over" state added by `from_transitions`, else None.
    """

    def __init__(self, P: Any, R: Any, gamma: float, terminal: Any = None):
        self.transition_matrix, self.n_states, self.n_actions = _stack_transitions(P)
        _check_probabilities(self.transition_matrix, self.n_actions)
        self.R = _check_rewards(R, self.n_states, self.n_actions)
        self.gamma = _check_gamma(gamma)
        self.terminal = _check_terminal(terminal, self)
        self.sink_state: int | None = None
        if self.gamma == 1.0:
            _check_terminals_reachable(self)

    # -- construction from tabular environments -------------------------------------------

    @classmethod
    def from_transitions(
        cls, table: Mapping | Sequence, n_states: int, n_actions: int, gamma: float = 0.99
    ) -> MDP:
        """Build from a toy-text table `table[s][a] = [(prob, s', reward, terminated), ...]`.

        Episode ends are modelled exactly: every transition flagged `terminated` is sent to
        one extra absorbing sink state (index `n_states`, reward 0, marked terminal) instead
        of its listed s'. The reward of that last step is kept and nothing follows it, so
        V(s) is precisely the expected return of an agent acting from s in the env. Marking
        the listed s' terminal instead would be wrong whenever that state is also entered
        without termination (possible in general tables), so we never alter real states.
        States 0..n_states-1 keep the env's numbering; slice `[:n_states]` for env arrays.
        """
        sink = n_states
        rows, cols, probs = [], [], []
        R = np.zeros((n_states + 1, n_actions))
        for s in range(n_states):  # parsing a Python dict; DP itself never loops over states
            for a in range(n_actions):
                try:
                    outcomes = table[s][a]
                except (KeyError, IndexError, TypeError):
                    outcomes = None
                if not outcomes:
                    raise ConfigError(
                        f"transition table has no outcomes for state {s}, action {a} "
                        f"(states 0..{n_states - 1}, actions 0..{n_actions - 1})"
                    )
                for prob, next_state, reward, terminated in outcomes:
                    nxt = int(next_state)
                    if not 0 <= nxt < n_states:
                        raise ConfigError(
                            f"transition table entry for state {s}, action {a} names next state "
                            f"{nxt}, outside 0..{n_states - 1}"
                        )
                    rows.append(s * n_actions + a)
                    cols.append(sink if terminated else nxt)
                    probs.append(float(prob))
                    R[s, a] += float(prob) * float(reward)
        # the sink loops on itself under every action with zero reward
        rows.extend(sink * n_actions + a for a in range(n_actions))
        cols.extend([sink] * n_actions)
        probs.extend([1.0] * n_actions)
        shape = ((n_states + 1) * n_actions, n_states + 1)
        stacked = sp.csr_array((np.asarray(probs), (np.asarray(rows), np.asarray(cols))), shape=shape)
        terminal = np.zeros(n_states + 1, dtype=bool)
        terminal[sink] = True
        mdp = cls(_Stacked(stacked, n_actions), R, gamma, terminal=terminal)
        mdp.sink_state = sink
        return mdp

    @classmethod
    def from_gymnasium(cls, env: Any, gamma: float = 0.99) -> MDP:
        """Build from a toy-text env exposing `env.unwrapped.P` (FrozenLake, CliffWalking,
        Taxi, our GridWorld and Chain). See `from_transitions` for how episode ends map."""
        inner = getattr(env, "unwrapped", env)
        table = getattr(inner, "P", None)
        env_name = getattr(getattr(env, "spec", None), "id", None) or type(inner).__name__
        if not isinstance(table, (Mapping, Sequence)):
            raise EnvError(
                f"env {env_name!r} has no transition table: MDP.from_gymnasium needs "
                "`env.unwrapped.P` as a dict s -> a -> [(prob, next_state, reward, terminated)] "
                "(toy-text envs such as FrozenLake-v1, CliffWalking-v1, Taxi-v4 have one)"
            )
        n_states = getattr(env.observation_space, "n", None)
        n_actions = getattr(env.action_space, "n", None)
        if n_states is None or n_actions is None:
            raise EnvError(
                f"env {env_name!r} has spaces {env.observation_space} / {env.action_space}; "
                "MDP.from_gymnasium needs Discrete observation and action spaces"
            )
        return cls.from_transitions(table, int(n_states), int(n_actions), gamma)

    # -- Bellman pieces --------------------------------------------------------------------

    def q_values(self, V: np.ndarray) -> np.ndarray:
        """Q(s, a) = R(s, a) + gamma * sum_s' P(s' | s, a) V(s'), [S, A] (the Bellman backup;
        Sutton & Barto 2018, ch. 3)."""
        Q = self.transition_matrix @ (self.gamma * np.asarray(V, dtype=np.float64))
        Q += self.R.ravel()  # in place: one [S * A] buffer per backup
        return Q.reshape(self.n_states, self.n_actions)

    def policy_model(self, pi: np.ndarray) -> tuple[sp.csr_array, np.ndarray]:
        """(P_pi [S, S], R_pi [S]) with P_pi(s'|s) = sum_a pi(a|s) P(s'|s,a), R_pi likewise.

        `pi` is a stochastic policy [S, A] or a deterministic one [S] of action ints.
        """
        S, A = self.n_states, self.n_actions
        pi = self.check_policy(pi)
        if pi.ndim == 1:
            rows = np.arange(S) * A + pi
            return self.transition_matrix[rows], self.R[np.arange(S), pi]
        # mixing matrix W [S, S*A] with W[s, s*A + a] = pi(a|s), so P_pi = W @ P
        mixing = sp.csr_array((pi.ravel(), np.arange(S * A), np.arange(0, S * A + 1, A)), shape=(S, S * A))
        return (mixing @ self.transition_matrix).tocsr(), np.einsum("sa,sa->s", pi, self.R)

    def check_policy(self, pi: Any) -> np.ndarray:
        """Validate a policy: [S] action ints or [S, A] rows of probabilities summing to 1."""
        S, A = self.n_states, self.n_actions
        pi = np.asarray(pi)
        if pi.shape == (S,) and np.issubdtype(pi.dtype, np.integer):
            if pi.size and (pi.min() < 0 or pi.max() >= A):
                s = int(np.flatnonzero((pi < 0) | (pi >= A))[0])
                raise ConfigError(f"policy[{s}] = {pi[s]} is not an action in 0..{A - 1}")
            return pi.astype(np.int64)
        if pi.shape != (S, A):
            raise ConfigError(
                f"policy has shape {pi.shape}; expected [S, A] = {(S, A)} probabilities "
                f"or [S] = ({S},) action ints"
            )
        pi = pi.astype(np.float64)
        if (pi < 0).any() or not np.isfinite(pi).all():
            s, a = np.argwhere((pi < 0) | ~np.isfinite(pi))[0]
            raise ConfigError(f"policy[{s}, {a}] = {pi[s, a]} is not a probability >= 0")
        sums = pi.sum(axis=1)
        bad = np.flatnonzero(np.abs(sums - 1.0) > ROW_SUM_TOL)
        if bad.size:
            raise ConfigError(
                f"policy row {bad[0]} sums to {sums[bad[0]]:.6g}; each row pi(.|s) must sum to 1"
            )
        return pi

    def dense_P(self) -> np.ndarray:
        """P as a dense [S, A, S] array (small MDPs only: tests, brute force, printing)."""
        return self.transition_matrix.toarray().reshape(self.n_states, self.n_actions, self.n_states)

    def __repr__(self) -> str:
        return (
            f"MDP(n_states={self.n_states}, n_actions={self.n_actions}, gamma={self.gamma}, "
            f"nnz={self.transition_matrix.nnz}, terminal={int(self.terminal.sum())})"
        )


def random_mdp(
    n_states: int,
    n_actions: int = 4,
    n_successors: int = 4,
    gamma: float = 0.99,
    seed: int = 0,
) -> MDP:
    """A random sparse MDP: each (s, a) moves to `n_successors` uniform random states with
    random probabilities; rewards ~ U[0, 1). Built without any loop (benchmarks, tests)."""
    rng = np.random.default_rng(seed)
    n_rows = n_states * n_actions
    next_states = rng.integers(0, n_states, size=n_rows * n_successors, dtype=np.int64)
    probs = rng.random((n_rows, n_successors)) + 1e-3  # keep every listed successor reachable
    probs /= probs.sum(axis=1, keepdims=True)
    stacked = sp.csr_array(
        (probs.ravel(), next_states.astype(np.int32), np.arange(0, n_rows * n_successors + 1, n_successors)),
        shape=(n_rows, n_states),
    )
    rewards = rng.random((n_states, n_actions))
    return MDP(_Stacked(stacked, n_actions), rewards, gamma)


# -- validation helpers ---------------------------------------------------------------------


class _Stacked:
    """Internal: an already stacked [S*A, S] CSR matrix (skips re-stacking, not validation)."""

    def __init__(self, matrix: sp.csr_array, n_actions: int):
        self.matrix, self.n_actions = matrix, n_actions


def _stack_transitions(P: Any) -> tuple[sp.csr_array, int, int]:
    if isinstance(P, _Stacked):
        stacked, A = P.matrix, P.n_actions
        S = stacked.shape[1]
    elif isinstance(P, (list, tuple)):
        stacked, S, A = _stack_per_action(P)
    else:
        if sp.issparse(P):
            raise ConfigError(
                f"P is one sparse matrix of shape {P.shape}; pass a list of A sparse [S, S] "
                "matrices (one per action) or a dense [S, A, S] array"
            )
        dense = np.asarray(P, dtype=np.float64)
        if dense.ndim != 3 or dense.shape[0] != dense.shape[2] or dense.shape[0] == 0:
            raise ConfigError(
                f"P has shape {dense.shape}; expected a dense [S, A, S] array (axis 0 and "
                "axis 2 both S) or a list of A sparse [S, S] matrices"
            )
        S, A = dense.shape[0], dense.shape[1]
        if not np.isfinite(dense).all():
            raise ConfigError("P contains NaN or inf; probabilities must be finite")
        stacked = sp.csr_array(dense.reshape(S * A, S))  # row s*A + a by C order
    if stacked.shape != (S * A, S):
        raise ConfigError(f"stacked P has shape {stacked.shape}; expected {(S * A, S)}")
    stacked = stacked.astype(np.float64)
    stacked.sum_duplicates()  # canonical CSR: sorted, unique columns (faster mat-vec)
    if not np.isfinite(stacked.data).all():
        raise ConfigError("P contains NaN or inf; probabilities must be finite")
    stacked.eliminate_zeros()
    return stacked, S, A


def _stack_per_action(P: Sequence) -> tuple[sp.csr_array, int, int]:
    A = len(P)
    if A == 0:
        raise ConfigError("P is an empty list; expected A >= 1 matrices of shape [S, S]")
    mats = []
    for a, Pa in enumerate(P):
        Pa = sp.csr_array(Pa if sp.issparse(Pa) else np.asarray(Pa, dtype=np.float64))
        if Pa.ndim != 2 or Pa.shape[0] != Pa.shape[1]:
            raise ConfigError(f"P[{a}] has shape {Pa.shape}; each action's matrix must be [S, S]")
        if mats and Pa.shape != mats[0].shape:
            raise ConfigError(
                f"P[{a}] has shape {Pa.shape} but P[0] has {mats[0].shape}; all actions need [S, S]"
            )
        mats.append(Pa)
    S = mats[0].shape[0]
    # vstack orders rows a*S + s; permute to s*A + a so Q reshapes to [S, A] directly
    by_action = sp.vstack(mats, format="csr")
    order = (np.arange(S)[:, None] + S * np.arange(A)[None, :]).ravel()
    return sp.csr_array(by_action[order]), S, A


def _check_rewards(R: Any, S: int, A: int) -> np.ndarray:
    R = np.array(R, dtype=np.float64)
    if R.shape != (S, A):
        raise ConfigError(f"R has shape {R.shape}; expected [S, A] = {(S, A)} to match P")
    if not np.isfinite(R).all():
        s, a = np.argwhere(~np.isfinite(R))[0]
        raise ConfigError(f"R[{s}, {a}] = {R[s, a]} is not finite")
    R.flags.writeable = False
    return R


def _check_gamma(gamma: Any) -> float:
    try:
        g = float(gamma)
    except (TypeError, ValueError):
        raise ConfigError(f"gamma = {gamma!r} is not a number; allowed: a float in [0, 1]") from None
    if not 0.0 <= g <= 1.0:  # also rejects NaN
        raise ConfigError(f"gamma = {gamma!r} is outside the allowed range [0, 1]")
    return g


def _row_to_pair(row: int, A: int) -> tuple[int, int]:
    return divmod(int(row), A)


def _check_probabilities(stacked: sp.csr_array, A: int) -> None:
    data = stacked.data
    if data.size and data.min() < 0:
        k = int(np.argmax(data < 0))
        row = int(np.searchsorted(stacked.indptr, k, side="right") - 1)
        s, a = _row_to_pair(row, A)
        raise ConfigError(
            f"P[s={s}, a={a}, s'={stacked.indices[k]}] = {data[k]:.6g} is negative; "
            "probabilities must be >= 0"
        )
    sums = np.asarray(stacked.sum(axis=1)).ravel()
    bad = np.flatnonzero(np.abs(sums - 1.0) > ROW_SUM_TOL)
    if bad.size:
        s, a = _row_to_pair(bad[0], A)
        raise ConfigError(
            f"P[s={s}, a={a}, :] sums to {sums[bad[0]]:.6g}; each row P(.|s, a) must sum to 1 "
            f"(tolerance {ROW_SUM_TOL:g})"
        )


def _check_terminal(terminal: Any, mdp: MDP) -> np.ndarray:
    S, A = mdp.n_states, mdp.n_actions
    if terminal is None:
        mask = np.zeros(S, dtype=bool)
        mask.flags.writeable = False
        return mask
    mask = np.asarray(terminal)
    if mask.shape != (S,) or mask.dtype != bool:
        raise ConfigError(
            f"terminal has shape {mask.shape} and dtype {mask.dtype}; expected a bool mask [{S}]"
        )
    mask = mask.copy()
    states = np.flatnonzero(mask)
    if states.size:
        rows = (states[:, None] * A + np.arange(A)[None, :]).ravel()
        stay = np.asarray(mdp.transition_matrix[rows, np.repeat(states, A)]).ravel()
        bad = np.flatnonzero(np.abs(stay - 1.0) > ROW_SUM_TOL)
        if bad.size:
            s, a = _row_to_pair(rows[bad[0]], A)
            raise ConfigError(
                f"terminal state {s} is not absorbing: P[s={s}, a={a}, s'={s}] = {stay[bad[0]]:.6g}, "
                "must be 1 under every action"
            )
        rewards = mdp.R[states]
        if (rewards != 0).any():
            i, a = np.argwhere(rewards != 0)[0]
            raise ConfigError(
                f"terminal state {states[i]} has reward R[{states[i]}, {a}] = {rewards[i, a]:g}; "
                "terminal states end the episode and must have zero reward"
            )
    mask.flags.writeable = False
    return mask


def unreachable_from_terminal(successors: sp.csr_array, terminal: np.ndarray) -> np.ndarray:
    """States with no path to any terminal state in the graph `successors` [S, S] (> 0 = edge).

    One breadth-first search over the reversed graph from a virtual node wired to every
    terminal state (scipy's C BFS, no Python loop over states).
    """
    S = successors.shape[0]
    coo = successors.tocoo()
    keep = coo.data > 0
    terminals = np.flatnonzero(terminal)
    # reversed edges s' -> s, plus virtual node S -> each terminal
    rows = np.concatenate([coo.col[keep], np.full(terminals.size, S)])
    cols = np.concatenate([coo.row[keep], terminals])
    graph = sp.csr_array((np.ones(rows.size), (rows, cols)), shape=(S + 1, S + 1))
    reached = np.zeros(S + 1, dtype=bool)
    reached[breadth_first_order(graph, S, directed=True, return_predecessors=False)] = True
    return np.flatnonzero(~reached[:S])


def _check_terminals_reachable(mdp: MDP) -> None:
    # gamma = 1: the undiscounted Bellman operator has a unique finite fixed point only for
    # stochastic-shortest-path problems, where absorbing zero-reward terminals exist and some
    # policy reaches them from every state (Bertsekas & Tsitsiklis 1991). Without that, a
    # reward cycle makes values infinite and value iteration never settles.
    if not mdp.terminal.any():
        raise ConfigError(
            "gamma = 1.0 needs absorbing terminal states (pass terminal=mask) so returns stay "
            "finite; allowed otherwise: gamma in [0, 1)"
        )
    S, A = mdp.n_states, mdp.n_actions
    stacked = mdp.transition_matrix
    owner = np.repeat(np.arange(S * A) // A, np.diff(stacked.indptr))
    union = sp.csr_array((stacked.data, (owner, stacked.indices)), shape=(S, S))
    stuck = unreachable_from_terminal(union, mdp.terminal)
    if stuck.size:
        raise ConfigError(
            f"gamma = 1.0 but state {stuck[0]} cannot reach any terminal state "
            f"({stuck.size} such states); returns could be infinite, use gamma < 1"
        )
