"""The two-pulse acceleration profile of eq. (7): both relations, vectorised.

``exact`` is the phase-plane solution for the equivalent single pendulum (docs/DESIGN.md
section 4): two equal pulses of length t_alpha, the second starting half a period
pi/omega_v after the first, so that the second pulse cancels the swing the first one
started. ``paper`` is the relation as printed: a = v/(2 t_alpha - t_beta), second pulse
t_alpha - t_beta long, sin(beta/2 + alpha) = 2 sin(beta/2). It does not null the swing even
on the single pendulum; it is kept so the paper's method can be compared as published.

The functions broadcast over numpy arrays so the PSO evaluates a whole swarm at once, and
take plain floats for the shaper: one implementation for both uses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PulsePair:
    """Pulse 1 on [0, width1], pulse 2 on [start2, start2 + width2], acceleration per unit step."""

    width1: FloatArray
    start2: FloatArray
    width2: FloatArray
    accel: FloatArray
    feasible: NDArray[np.bool_]

    @property
    def duration(self) -> FloatArray:
        return self.start2 + self.width2


def exact_pulses(l_v: ArrayLike, t_alpha: ArrayLike, g: float) -> PulsePair:
    """Zero-residual pulses for a pendulum of length l_v (feasible: t_alpha <= pi/omega_v)."""
    l_v = np.asarray(l_v, dtype=np.float64)
    t_alpha = np.asarray(t_alpha, dtype=np.float64)
    half_period = np.pi * np.sqrt(l_v / g)
    return PulsePair(
        width1=t_alpha,
        start2=half_period,
        width2=t_alpha,
        accel=0.5 / t_alpha,
        feasible=(t_alpha > 0) & (t_alpha <= half_period),
    )


def paper_pulses(l_v: ArrayLike, t_alpha: ArrayLike, g: float) -> PulsePair:
    """The relations of eq. (7) as printed (feasible per Algorithm 1: 0 < t_beta < t_alpha)."""
    l_v = np.asarray(l_v, dtype=np.float64)
    t_alpha = np.asarray(t_alpha, dtype=np.float64)
    omega = np.sqrt(g / l_v)
    alpha = omega * t_alpha
    # sin(b/2 + a) = 2 sin(b/2)  <=>  tan(b/2) = sin(a) / (2 - cos(a)); principal branch.
    beta = 2.0 * np.arctan2(np.sin(alpha), 2.0 - np.cos(alpha))
    t_beta = beta / omega
    feasible = (t_beta > 0) & (t_beta < t_alpha)
    with np.errstate(divide="ignore", invalid="ignore"):
        accel = np.where(feasible, 1.0 / (2.0 * t_alpha - t_beta), np.nan)
    return PulsePair(
        width1=t_alpha,
        start2=t_alpha + t_beta,
        width2=t_alpha - t_beta,
        accel=accel,
        feasible=feasible,
    )


def _ramp_and_area(t: FloatArray, start: FloatArray | float, width: FloatArray):
    """clip(t - start, 0, width) and its time integral, broadcast (len(t), batch)."""
    rise = np.clip(t - start, 0.0, width)
    return rise, 0.5 * rise * rise + width * np.maximum(t - start - width, 0.0)


def pulse_motion(t: FloatArray, pulses: PulsePair, dv: float) -> tuple[FloatArray, FloatArray]:
    """Trolley velocity dv * s(t) and displacement for a batch of pulse pairs (len(t), batch)."""
    tc = t[:, None]
    v1, x1 = _ramp_and_area(tc, 0.0, pulses.width1)
    v2, x2 = _ramp_and_area(tc, pulses.start2, pulses.width2)
    gain = dv * pulses.accel
    return gain * (v1 + v2), gain * (x1 + x2)
