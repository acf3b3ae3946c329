"""The two-pulse acceleration profile of eq. (7): both relations, vectorised.

``exact`` is the phase-plane solution for the equivalent single pendulum (docs/DESIGN.md
section 4): two equal pulses of length t_alpha, the second starting half a period
pi/omega_v after the first, so that the second pulse cancels the swing the first one
started. ``paper`` is the relation as printed: a = v/(2 t_alpha - t_beta), second pulse
t_alpha - t_beta long, sin(beta/2 + alpha) = 2 sin(beta/2). It does not null the swing even
on the single pendulum; it is kept so the paper's method can be compared as published.

The functions broadcast over numpy arrays so the PSO evaluates a whole swarm at once, and
take plain floats for the shaper: one implementation for both uses.

``pair_blocks`` gives the pulses as rectangles at the pair's acceleration: one per pulse, or,
for cranes whose second mode no whole pulse length cancels within a_max (tables with
``second_mode = "zv"``), each pulse cut into the blocks of ``mode_null_blocks``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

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


NULL_PHASE_ITERATIONS = 52  # bisection on a phase in [0, 2 pi]: to 1.4e-15 rad


def _on_phase_of(phi: Any, k: Any, asin: Callable[[Any], Any], sin: Callable[[Any], Any]) -> Any:
    """L(phi) of ``mode_null_blocks``: the on-time, in phase, of the cut pulse ending at
    2 pi k + phi (numpy arrays or plain floats, by the functions given)."""
    return 2.0 * math.pi * k + phi - 2.0 * (k + 1) * asin(sin(0.5 * phi) / (k + 1))


def _null_phase(on_phase: FloatArray, k: FloatArray) -> FloatArray:
    """phi with L(phi) = on_phase, by bisection (L rises with phi on [0, 2 pi])."""
    if on_phase.size == 1:  # the shaper's one pulse: plain floats, 30x less than numpy here
        target, periods = float(on_phase.flat[0]), float(k.flat[0])
        low, high = 0.0, 2.0 * math.pi
        for _ in range(NULL_PHASE_ITERATIONS):
            mid = 0.5 * (low + high)
            if _on_phase_of(mid, periods, math.asin, math.sin) >= target:
                high = mid
            else:
                low = mid
        return np.full_like(on_phase, high)
    lo, hi = np.zeros_like(on_phase), np.full_like(on_phase, 2.0 * np.pi)
    for _ in range(NULL_PHASE_ITERATIONS):
        middle = 0.5 * (lo + hi)
        up = _on_phase_of(middle, k, np.arcsin, np.sin) >= on_phase
        hi, lo = np.where(up, middle, hi), np.where(up, lo, middle)
    return hi


def mode_null_blocks(on_time: ArrayLike, period: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Starts and widths (..., B) of the shortest pulse that is on (at one fixed acceleration)
    for ``on_time`` in total and leaves a mode of ``period`` at rest; unused blocks have
    width 0.

    In the mode's phase (theta = omega t), a pulse on over the set S leaves the mode at rest
    iff the integral of exp(-i theta) over S vanishes. With S inside [0, Theta],
    Theta = 2 pi k + phi, that integral over the whole of [0, Theta] has magnitude
    2 |sin(phi / 2)|, and the gaps G = [0, Theta] minus S must cancel it. The phases in
    [0, phi] occur k + 1 times in [0, Theta], the others k times, and for a given measure the
    gaps cancel most by sitting at the same phase in every period: a gap of half-width w
    centred on phase phi / 2 in each of the k + 1 periods, sin(w) = sin(phi / 2) / (k + 1)
    (the centre phi / 2 is where the cancelling direction points). So the on-time is
    L(phi) = 2 pi k + phi - 2 (k + 1) w(phi), which rises with phi from 2 pi k to
    2 pi (k + 1): phi is found by bisection, and no shorter pulse within the acceleration
    exists. k = 0 is the ZV step on the mode (two halves of the pulse half a period apart,
    phi = pi + L / 2); a whole number of periods has no gap (the unsplit pulse).
    The blocks: [0, phi/2 - w], then between consecutive gaps, then [2 pi k + phi/2 + w,
    2 pi k + phi]: symmetric about the middle, k + 2 in all.
    """
    on, per = np.broadcast_arrays(
        np.asarray(on_time, dtype=np.float64), np.asarray(period, dtype=np.float64)
    )
    omega = 2.0 * np.pi / per
    on_phase = omega * on
    k = np.floor(on_phase / (2.0 * np.pi) + 1e-12)
    phi, kk = _null_phase(on_phase, k)[..., None], k[..., None]
    w = np.arcsin(np.sin(0.5 * phi) / (kk + 1))
    j = np.arange(int(k.max(initial=0.0)) + 2, dtype=np.float64)
    starts = np.where(j == 0, 0.0, 2.0 * np.pi * (j - 1) + 0.5 * phi + w)
    ends = np.where(j == kk + 1, 2.0 * np.pi * kk + phi, 2.0 * np.pi * j + 0.5 * phi - w)
    used = j <= kk + 1
    widths = np.where(used, np.maximum(ends - starts, 0.0), 0.0)
    return np.where(used, starts, 0.0) / omega[..., None], widths / omega[..., None]


def pair_blocks(pulses: PulsePair, period2: ArrayLike | None) -> tuple[FloatArray, FloatArray]:
    """Both pulses as rectangles at ``pulses.accel``: starts and widths (..., B).

    ``period2`` None: each pulse one rectangle. Otherwise each pulse is cut into the blocks
    of ``mode_null_blocks`` for the second mode's period, so that it cancels that mode at
    any pulse length; the second pulse's blocks follow ``start2`` as the whole pulse does,
    which keeps the first mode cancelled too (pulses half its period apart, same shape).
    """
    if period2 is None:
        starts = np.stack(np.broadcast_arrays(np.zeros_like(pulses.start2), pulses.start2), -1)
        return starts, np.stack([pulses.width1, pulses.width2], axis=-1)
    starts, widths = mode_null_blocks(np.stack([pulses.width1, pulses.width2]), period2)
    return (
        np.concatenate([starts[0], starts[1] + np.asarray(pulses.start2)[..., None]], axis=-1),
        np.concatenate([widths[0], widths[1]], axis=-1),
    )


def first_pulse_end(starts: FloatArray, widths: FloatArray) -> FloatArray:
    """Where the first pulse's last block ends, from ``pair_blocks`` (its first half)."""
    half = starts.shape[-1] // 2
    return np.max(starts[..., :half] + widths[..., :half], axis=-1)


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
