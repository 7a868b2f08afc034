"""Stand-up reward of thesis 3.3: five saturated terms, r = Σ w_i (tanh(c_i(ξ_i − ν_i)) + b_i).

The reward variables (thesis 3.3.1), for step t with action a^(j):

- ξ1 = Σ_k ‖ω(τ_{k+1}) − ω(τ_k)‖ / (τ_{k+1} − τ_k): accumulated torso angular acceleration over the
  control ticks τ_k of the motion and the settle window (rad/s² summed over ticks);
- ξ2 = H_{t+1} − H_t: change of the centre-of-mass height [m];
- ξ3 = |θ_t| − |θ_{t+1}| + c_θ (sgn(θ_{t+1} θ_t) − 1): pitch moved toward 0, minus a penalty for
  crossing to the other side (with a small deadband about 0, ``RewardConfig.sign_deadband``);
- ξ4 = the same for roll φ with c_φ;
- ξ5 = ‖[φ, θ]_goal(a^(j)) − [φ, θ]_{t+1}‖: how far the attitude ended from the action's goal.

The thesis states only the ranges r_1, r_5 ∈ [−1, 0] and r_2…r_4 ∈ [−1, 1]; its constants, like
the thesis code's, are unpublished (docs/reproducing.md, "The stand-up robot: facts from the
sources", section 7). ``RewardConfig`` holds our choices, each with its reason; they are
configurable, not the paper's values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RewardConfig:
    """The constants of the five terms (ours: the thesis's are unpublished).

    Ranges: with w = −0.5 and b = +1, w (tanh(·) + b) spans [−1, 0] (the penalty-only terms 1
    and 5); with w = 1 and b = 0 it spans [−1, 1] (terms 2–4).
    """

    w: tuple[float, float, float, float, float] = (-0.5, 1.0, 1.0, 1.0, -0.5)
    """Weights w_1…w_5: fixed by the thesis's ranges; equal magnitude, no term dominates."""
    b: tuple[float, float, float, float, float] = (1.0, 0.0, 0.0, 0.0, 1.0)
    """Offsets b_1…b_5: fixed by the thesis's ranges."""
    c: tuple[float, float, float, float, float] = (0.002, 15.0, 2.0, 2.0, 3.0)
    """Slopes c_1…c_5. c1 = 0.002: the penalty goes from near 0 to near −1 over ±1000 around
    ν1. c2 = 15 /m: a 10 cm rise (one key-pose step of the 0.45 m robot) gives tanh(1.5) = 0.9.
    c3 = c4 = 2 /rad: a 0.5 rad attitude improvement gives 0.76. c5 = 3 /rad: 0.3 rad off the
    goal attitude costs about half the penalty range above ν5."""
    nu: tuple[float, float, float, float, float] = (1500.0, 0.0, 0.0, 0.0, 0.3)
    """Thresholds ν_1…ν_5. ν1 = 1500 (rad/s² summed over 120 Hz control ticks): our smooth key-pose
    motions accumulate 100–900 and cost under 0.1, while pushes that flip the body or impacts
    accumulate 2000–6000 and cost nearly the full −1 — "small differences ignored, maximum
    penalty above a threshold" (thesis 3.3.2). ξ1 grows with the tick rate, so ν1 and c1 belong
    to ``StandupConfig``'s default control rate. ν2…ν4 = 0: the sign of the change decides
    reward or penalty. ν5 = 0.3 rad: an attitude within a few tenths of the goal costs under a
    quarter of the penalty."""
    c_pitch: float = 0.1
    """c_θ [rad]: crossing pitch zero costs 2 c_θ = 0.2 rad, so 60° → 10° beats 60° → −10° (the
    thesis's example)."""
    c_roll: float = 0.1
    """c_φ [rad], the same for roll."""
    sign_deadband: float = 0.05
    """Angles within ±0.05 rad of zero count as on neither side in the crossing terms of ξ3, ξ4
    (our addition): without it a symmetric motion, whose roll jitters about 0 by 1e-5 rad, would
    pay the full crossing penalty at random, and so would the last step into the upright pose."""


def _same_side(a: float, b: float, deadband: float) -> float:
    """sgn(a·b), except +1 when either angle is within the deadband of zero."""
    if abs(a) < deadband or abs(b) < deadband:
        return 1.0
    return float(np.sign(a * b))


def reward_variables(
    angular_acceleration_sum: float,
    height: tuple[float, float],
    pitch: tuple[float, float],
    roll: tuple[float, float],
    goal_attitude: tuple[float, float],
    config: RewardConfig,
) -> np.ndarray:
    """The five reward variables ξ1…ξ5 ``[5]`` of thesis 3.3.1.

    Args:
        angular_acceleration_sum: ξ1, already accumulated over the step's control ticks.
        height: (H_t, H_{t+1}) COM heights [m].
        pitch: (θ_t, θ_{t+1}) [rad].
        roll: (φ_t, φ_{t+1}) [rad].
        goal_attitude: (φ, θ) goal of the chosen action [rad].
        config: supplies c_θ and c_φ.
    """
    th0, th1 = pitch
    ph0, ph1 = roll
    band = config.sign_deadband
    xi3 = abs(th0) - abs(th1) + config.c_pitch * (_same_side(th1, th0, band) - 1.0)
    xi4 = abs(ph0) - abs(ph1) + config.c_roll * (_same_side(ph1, ph0, band) - 1.0)
    xi5 = math.hypot(goal_attitude[0] - ph1, goal_attitude[1] - th1)
    return np.array([angular_acceleration_sum, height[1] - height[0], xi3, xi4, xi5])


def reward_terms(xi: np.ndarray, config: RewardConfig) -> np.ndarray:
    """r_i = w_i (tanh(c_i (ξ_i − ν_i)) + b_i), ``[5]`` from ``[5]``.

    Raises:
        ValueError: if ``xi`` is not of shape ``[5]``.
    """
    xi = np.asarray(xi, dtype=np.float64)
    if xi.shape != (5,):
        raise ValueError(f"xi: expected shape (5,) (got {xi.shape})")
    w, b, c, nu = (
        np.asarray(v, dtype=np.float64) for v in (config.w, config.b, config.c, config.nu)
    )
    return w * (np.tanh(c * (xi - nu)) + b)
