"""Hoisting during a transition: which rope length to plan for, and how fast the rope moves.

A transition shape is solved for one rope length, but a crane that hoists while the trolley
accelerates swings at a length that changes under the profile. Planned for the length the
rope will have halfway through the transition, `erl` leaves about a third of the residual
it leaves when planned for the length at the start (docs/DESIGN.md section 4.4, measured on the
soft-PLC's plant in `tests/test_sim_hoisting.py`). To predict that length the gateway
needs the hoist speed, which it has to estimate from the rope encoder.

Sign convention: the hoist speed is dl1/dt, positive while the rope pays out (lowering).
"""

from __future__ import annotations

from collections import deque


def mid_transition_length(
    l1_m: float, hoist_speed_mps: float, duration_s: float, low_m: float, high_m: float
) -> float:
    """Rope length halfway through a transition of ``duration_s``, clipped to [low, high].

    The clip keeps the plan inside the solved ERL table when the hoist would leave it (it
    stops at its end of travel, or the table covers less than the rope range).
    """
    if duration_s < 0:
        raise ValueError(f"transition duration {duration_s} s must not be negative")
    if low_m > high_m:
        raise ValueError(f"empty rope-length range [{low_m}, {high_m}] m")
    return min(max(l1_m + 0.5 * duration_s * hoist_speed_mps, low_m), high_m)


class HoistSpeedEstimator:
    """Least-squares slope of the encoder's rope length over the last ``window_s``.

    Why this filter: a 1 mm encoder read every 20 ms turns a difference of two readings into
    steps of 1 mm / 20 ms = 0.05 m/s, half the lab rig's hoist speed. A least-squares line
    through the window's readings averages that quantisation down: its slope errs by at
    most (q/2) sum|t - mean| / sum (t - mean)^2, 4.7 mm/s over the default 0.3 s (16
    readings 20 ms apart). It is exact on a straight line, lags a speed ramp by exactly half
    the window, and forgets the past completely after one window, so a stopped hoist reads
    exactly 0 once the window holds only equal readings. A first-order lag on the
    differences needs a longer memory for the same noise and never quite forgets. The
    window is in time, not samples, so late cycles (with their actual times) neither
    stretch nor shrink the memory.
    """

    def __init__(self, window_s: float = 0.3) -> None:
        if window_s <= 0:
            raise ValueError(f"window {window_s} s must be positive")
        self.window_s = window_s
        self._samples: deque[tuple[float, float]] = deque()

    def update(self, time_s: float, length_m: float) -> float:
        """Add this cycle's reading; return the filtered hoist speed (m/s)."""
        samples = self._samples
        if samples and time_s <= samples[-1][0]:
            raise ValueError(f"sample time {time_s} s is not after {samples[-1][0]} s")
        samples.append((time_s, length_m))
        while time_s - samples[0][0] > self.window_s + 1e-9:
            samples.popleft()
        return self.speed_mps

    @property
    def speed_mps(self) -> float:
        """The slope over the window; 0 until two readings are in (a rope at rest)."""
        samples = self._samples
        n = len(samples)
        if n < 2:
            return 0.0
        mean_t = sum(t for t, _ in samples) / n
        mean_l = sum(length for _, length in samples) / n
        covariance = sum((t - mean_t) * (length - mean_l) for t, length in samples)
        spread = sum((t - mean_t) ** 2 for t, _ in samples)
        return covariance / spread
