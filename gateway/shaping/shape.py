"""A transition shape: how a unit velocity step is spread over time.

Every anti-sway method here turns a velocity step dv into dv * s(t), where s goes from 0
to 1: monotonically for the pulse methods, with short braking stretches (s falling) for
the minimum-time ones (``monotone`` says which, and ``OnlineShaper`` never sums two
transitions of a shape that is not). The shape is stored as segments of linearly varying
acceleration (rectangles for pulse profiles, ramps for the triangular smoother) plus
jumps (the unshaped step). That one representation serves the offline plan (vectorised
numpy over a time grid), the simulation (velocity samples) and the control loop (a scalar
evaluation every cycle without allocating arrays).

A robust profile has hundreds of segments, and the control loop evaluates every active
transition every 20 ms, so a shape is not evaluated segment by segment: at construction the
time axis is cut at every segment start and end, and on each piece (where the same segments
are active) s(t) is a quadratic with precomputed coefficients. Evaluation is then a bisection
over the knots plus a few float operations, whatever the number of segments.
"""

from __future__ import annotations

import bisect
import itertools
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class Segment:
    """Acceleration per unit step varying linearly from a0 to a1 over [t0, t0 + duration]."""

    t0: float
    duration: float
    a0: float
    a1: float

    @property
    def area(self) -> float:
        return 0.5 * (self.a0 + self.a1) * self.duration


@dataclass(frozen=True)
class TransitionShape:
    """s(t) for one unit velocity step; ``jumps`` are (time, fraction) steps.

    A jump at tj is left-continuous: s(tj) is the value before it, so a velocity sampled at
    the moment of the command still shows the old speed and the step falls in the next
    interval, where an integrator sees it as an acceleration.
    """

    segments: tuple[Segment, ...]
    jumps: tuple[tuple[float, float], ...] = ()
    # Piecewise-quadratic form of the segments' part (see the module docstring): on
    # [knot_i, knot_i+1), s = base_i + tau (accel_i + jerk_i tau / 2), tau = t - knot_i.
    _knots: list[float] = field(init=False, repr=False, compare=False)
    _pieces: list[tuple[float, float, float]] = field(init=False, repr=False, compare=False)
    _jump_times: list[float] = field(init=False, repr=False, compare=False)
    _jump_sums: list[float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        total = sum(seg.area for seg in self.segments) + sum(dv for _, dv in self.jumps)
        if abs(total - 1.0) > 1e-9:
            raise ValueError(f"a transition shape must reach 1, reaches {total}")
        if any(seg.duration <= 0 for seg in self.segments):
            raise ValueError("segments need a positive duration")
        knots, pieces = _quadratic_pieces(self.segments)
        jumps = sorted(self.jumps)
        object.__setattr__(self, "_knots", knots)
        object.__setattr__(self, "_pieces", pieces)
        object.__setattr__(self, "_jump_times", [tj for tj, _ in jumps])
        object.__setattr__(self, "_jump_sums", list(itertools.accumulate(dv for _, dv in jumps)))

    @property
    def monotone(self) -> bool:
        """s never falls: no segment brakes (a sum of such shapes stays between targets)."""
        return all(seg.a0 >= 0.0 and seg.a1 >= 0.0 for seg in self.segments)

    @property
    def duration(self) -> float:
        """Time from the first to the last change of velocity."""
        ends = [seg.t0 + seg.duration for seg in self.segments] + [t for t, _ in self.jumps]
        return max(ends)

    def value(self, t: float) -> float:
        """s(t), scalar: O(log n) and allocation-free (the control loop calls this)."""
        s = 0.0
        i = bisect.bisect_right(self._knots, t) - 1
        if i >= 0:
            base, accel, jerk = self._pieces[i]
            tau = t - self._knots[i]
            s = base + tau * (accel + 0.5 * jerk * tau)
        done = bisect.bisect_left(self._jump_times, t)  # jumps at tj < t: left-continuous
        if done:
            s += self._jump_sums[done - 1]
        return s

    def values(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """s(t) on a time grid (vectorised, same pieces as ``value``)."""
        t = np.asarray(t, dtype=np.float64)
        s = np.zeros_like(t)
        if self._knots:
            knots = np.asarray(self._knots)
            pieces = np.asarray(self._pieces)
            i = np.searchsorted(knots, t, side="right") - 1
            inside = i >= 0
            base, accel, jerk = pieces[i[inside]].T
            tau = t[inside] - knots[i[inside]]
            s[inside] = base + tau * (accel + 0.5 * jerk * tau)
        if self._jump_times:
            done = np.searchsorted(self._jump_times, t, side="left")
            s += np.where(done > 0, np.r_[0.0, self._jump_sums][done], 0.0)
        return s

    def displacements(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """Integral of s from 0 to t on a grid: the distance a unit step travels."""
        x = np.zeros_like(t, dtype=np.float64)
        for seg in self.segments:
            tau = np.clip(t - seg.t0, 0.0, seg.duration)
            x += seg.a0 * tau**2 / 2.0 + (seg.a1 - seg.a0) * tau**3 / (6.0 * seg.duration)
            x += seg.area * np.maximum(t - seg.t0 - seg.duration, 0.0)
        for tj, dv in self.jumps:
            x += dv * np.maximum(t - tj, 0.0)
        return x

    def peak_acceleration(self) -> float:
        """Largest |acceleration| per unit step (inf if the shape has a jump)."""
        if self.jumps:
            return float("inf")
        times = sorted(
            {seg.t0 for seg in self.segments} | {seg.t0 + seg.duration for seg in self.segments}
        )
        probes = times + [0.5 * (a + b) for a, b in itertools.pairwise(times)]
        return max(abs(self.acceleration(t)) for t in probes)

    def acceleration(self, t: float) -> float:
        """Acceleration per unit step at t (right-continuous at segment starts)."""
        i = bisect.bisect_right(self._knots, t) - 1
        if i < 0:
            return 0.0
        _, accel, jerk = self._pieces[i]
        return accel + jerk * (t - self._knots[i])


def _quadratic_pieces(
    segments: tuple[Segment, ...],
) -> tuple[list[float], list[tuple[float, float, float]]]:
    """Knots and (s, acceleration, jerk) at the start of each piece between them.

    Between two knots the active segments do not change, so the acceleration is linear; a
    sweep over the knots adds each segment's acceleration where it starts, removes it where
    it ends and integrates in between. The last piece (after every segment) holds s = total.
    """
    if not segments:
        return [], []
    starts = np.array([seg.t0 for seg in segments])
    ends = starts + np.array([seg.duration for seg in segments])
    slopes = np.array([(seg.a1 - seg.a0) / seg.duration for seg in segments])
    knots = np.unique(np.concatenate([starts, ends]))
    begin = np.searchsorted(knots, starts)
    finish = np.searchsorted(knots, ends)
    step = np.zeros(len(knots))  # acceleration jump at each knot
    np.add.at(step, begin, [seg.a0 for seg in segments])
    np.add.at(step, finish, [-seg.a1 for seg in segments])
    jerk = np.zeros(len(knots))
    np.add.at(jerk, begin, slopes)
    np.add.at(jerk, finish, -slopes)
    jerk = np.cumsum(jerk)
    width = np.diff(knots)
    accel = np.cumsum(step + np.r_[0.0, (jerk[:-1] * width)])
    base = np.r_[0.0, np.cumsum(width * (accel[:-1] + 0.5 * jerk[:-1] * width))]
    # After the last knot nothing is active: pin to exactly zero, not to rounding residue.
    accel[-1] = jerk[-1] = 0.0
    return knots.tolist(), list(zip(base.tolist(), accel.tolist(), jerk.tolist(), strict=True))


def rectangles(starts: list[float], durations: list[float], areas: list[float]) -> TransitionShape:
    """Constant-acceleration pulses, the building block of the pulse profiles."""
    return TransitionShape(
        tuple(
            Segment(t0, d, a / d, a / d) for t0, d, a in zip(starts, durations, areas, strict=True)
        )
    )
