"""n-step transitions (Ape-X, Rainbow): one-step experience of lockstep envs folded into
(s_t, a_t, R_t, s_{t+n}) with R_t = sum_{k<n} gamma^k r_{t+k}, which a learner bootstraps with
gamma^n. A deviation from the thesis's one-step ADFQ (Eq 4.9), for users who want values to
propagate n times as far per target copy.

Episode ends keep every transition exact without a per-row discount. A termination inside the
window ends every transition still open in that env, terminal with its partial sum, so nothing
is bootstrapped. A time-limit truncation emits the transition that is exactly n steps long and
drops the younger ones (n - 1 per truncated episode): they would need gamma^k, k < n. The
actor records the steps and weights version of the action at s_t.
"""

from __future__ import annotations

from collections import deque

import numpy as np

__all__ = ["NStepWindow"]


class NStepWindow:
    """Per-env windows of the last n one-step transitions of ``num_envs`` lockstep envs.

    Args:
        n: steps per transition (1 passes every transition through unchanged).
        gamma: the per-step discount of the rewards' sum.
        num_envs: envs stepped together.

    Raises:
        ValueError: for n < 1 or gamma outside (0, 1].
    """

    def __init__(self, n: int, gamma: float, num_envs: int) -> None:
        if n < 1:
            raise ValueError(f"n_step: must be >= 1 (got {n})")
        if not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma: must be in (0, 1] (got {gamma})")
        self.n = n
        self.discounts = gamma ** np.arange(n, dtype=np.float64)
        # Per env, oldest first: (obs, action, version, reward) of each open transition's
        # first step; the rewards of the later entries complete the earlier ones.
        self._open: list[deque[tuple[np.ndarray, int, int, float]]] = [
            deque() for _ in range(num_envs)
        ]
        self.dropped = 0

    def push(
        self,
        obs: np.ndarray,
        actions: list[int],
        rewards: list[float],
        next_obs: np.ndarray,
        terms: list[bool],
        truncs: list[bool],
        version: int,
    ) -> tuple[np.ndarray, list[int], list[float], np.ndarray, list[bool], list[bool], list[int]]:
        """One step of every env in; the transitions it completes out.

        Args:
            obs, next_obs: [E, *obs]. actions, rewards, terms, truncs: E each. version: the
                weights version that chose these actions.

        Returns:
            (obs [M, *obs], actions, n-step rewards, next obs [M, *obs], terminated,
            truncated, versions), M >= 0, env by env, oldest first within an env.
        """
        rows: list[tuple] = []

        def emit(i: int, terminated: bool, truncated: bool) -> None:
            window = self._open[i]
            total = float(np.dot([entry[3] for entry in window], self.discounts[: len(window)]))
            start_obs, action, start_version, _ = window.popleft()
            rows.append(
                (start_obs, action, total, next_obs[i], terminated, truncated, start_version)
            )

        for i in range(len(actions)):
            # The caller hands over fresh arrays every step (the one-step path keeps them too).
            self._open[i].append((obs[i], int(actions[i]), int(version), float(rewards[i])))
            if terms[i]:
                while self._open[i]:
                    emit(i, True, False)
                continue
            if len(self._open[i]) == self.n:
                emit(i, False, bool(truncs[i]))
            if truncs[i]:
                self.dropped += len(self._open[i])
                self._open[i].clear()
        if not rows:
            empty = np.empty((0, *obs.shape[1:]), dtype=obs.dtype)
            return empty, [], [], empty.copy(), [], [], []
        starts, acts, totals, nexts, ends, cuts, versions = map(list, zip(*rows, strict=True))
        return np.stack(starts), acts, totals, np.stack(nexts), ends, cuts, versions
