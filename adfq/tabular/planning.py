"""Exact planning on a known tabular model: policy iteration for Q* (thesis section 2.2.1).

Policy iteration alternates exact policy evaluation (a linear solve of the
Bellman expectation equation) and greedy improvement until the policy is
stable; on a finite MDP it terminates with the optimal Q*. It is the reference
that the RMSE curves of Fig 4.7 and 4.9 are measured against. Terminal states
are absorbing and worth 0 (no bootstrap past them).
"""

from __future__ import annotations

import numpy as np

__all__ = ["policy_iteration", "policy_evaluation", "q_from_values"]

# A new action must beat the current one by more than this to replace it, so
# ties between equally good actions never make the iteration cycle.
_IMPROVE_TOL = 1e-12


def _check(p: np.ndarray, r: np.ndarray, gamma: float, terminal: np.ndarray) -> None:
    if p.ndim != 3 or p.shape[0] != p.shape[2]:
        raise ValueError(f"P: expected shape [S, A, S], got {p.shape}")
    if r.shape != p.shape:
        raise ValueError(f"R: expected shape {p.shape}, got {r.shape}")
    if terminal.shape != (p.shape[0],):
        raise ValueError(f"terminal: expected shape [{p.shape[0]}], got {terminal.shape}")
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma: must be in [0, 1) (got {gamma})")
    if not np.allclose(p.sum(-1), 1.0):
        raise ValueError("P: every P[s, a, :] must sum to 1")


def q_from_values(
    p: np.ndarray, r: np.ndarray, gamma: float, terminal: np.ndarray, values: np.ndarray
) -> np.ndarray:
    """One Bellman backup Q(s, a) = sum_s' P (R + gamma V(s')), with Q = 0 at terminal s.

    Args:
        p: [S, A, S] transition probabilities.
        r: [S, A, S] expected rewards.
        gamma: discount.
        terminal: [S] bool absorbing zero-value states.
        values: [S] state values V.

    Returns:
        [S, A] action values.
    """
    v = np.where(terminal, 0.0, values)
    q = (p * (r + gamma * v[None, None, :])).sum(-1)
    q[terminal] = 0.0
    return q


def policy_evaluation(
    p: np.ndarray, r: np.ndarray, gamma: float, terminal: np.ndarray, policy: np.ndarray
) -> np.ndarray:
    """Exact value V^pi of a deterministic policy, by one linear solve.

    Args:
        p, r, gamma, terminal: the model, as in `policy_iteration`.
        policy: [S] int action per state.

    Returns:
        [S] values (0 at terminal states).

    Raises:
        ValueError: on a shape mismatch or gamma outside [0, 1).
    """
    _check(p, r, gamma, terminal)
    n = p.shape[0]
    if policy.shape != (n,):
        raise ValueError(f"policy: expected shape [{n}], got {policy.shape}")
    states = np.arange(n)
    p_pi = p[states, policy].copy()
    r_pi = (p_pi * r[states, policy]).sum(-1)
    p_pi[:, terminal] = 0.0
    p_pi[terminal] = 0.0
    r_pi[terminal] = 0.0
    return np.linalg.solve(np.eye(n) - gamma * p_pi, r_pi)


def policy_iteration(
    p: np.ndarray,
    r: np.ndarray,
    gamma: float,
    terminal: np.ndarray,
    *,
    max_iter: int = 1000,
) -> np.ndarray:
    """Optimal action values Q* by policy iteration.

    Args:
        p: [S, A, S] transition probabilities P[s, a, s'].
        r: [S, A, S] expected reward R[s, a, s'] of each transition.
        gamma: discount in [0, 1).
        terminal: [S] bool absorbing states worth 0.
        max_iter: bound on improvement rounds.

    Returns:
        [S, A] float64 Q*, 0 at terminal states.

    Raises:
        ValueError: on a shape mismatch, gamma outside [0, 1), or rows of P not summing to 1.
        RuntimeError: if the policy is still changing after max_iter rounds.
    """
    _check(p, r, gamma, terminal)
    policy = np.zeros(p.shape[0], dtype=np.int64)
    states = np.arange(p.shape[0])
    for _ in range(max_iter):
        q = q_from_values(p, r, gamma, terminal, policy_evaluation(p, r, gamma, terminal, policy))
        best = q.argmax(-1)
        better = q[states, best] > q[states, policy] + _IMPROVE_TOL
        if not better.any():
            return q
        policy = np.where(better, best, policy)
    raise RuntimeError(f"policy_iteration: no convergence within max_iter={max_iter} rounds")
