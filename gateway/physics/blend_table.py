"""What every sampled-transition table shares: the blend between grid rope lengths and the
refinement of the grid where the blend falls short.

A table holds one solved transition per grid rope length, as accelerations per unit
velocity step on a fixed sample step. Between grid points the two neighbours are blended
in normalised time u = t / T: s(u) = (1 - w) s_i(u) + w s_i+1(u), T = (1 - w) T_i + w T_i+1.
The blend's velocity is the same convex combination of the neighbours' velocities, and its
acceleration a convex combination of theirs (weights (1 - w) T_i / T and w T_i+1 / T), so
|a| <= a_max and any velocity window both keep hold, braking or not, and the step is
reached exactly. The blend is not itself a solution of the table's problem, so a solve
checks every interval's midpoint and halves the intervals that miss (``refine_grid``).

Outside the grid a lookup is refused (``RopeLengthOutOfRange``), as for the ERL table.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from gateway.physics.erl_table import RopeLengthOutOfRange
from gateway.physics.model import FloatArray

SIGNIFICANT_DIGITS = 7
MAX_REFINEMENTS = 6  # halvings of an interval before a solve gives up on it


def compact(value: float) -> float:
    """``value`` to the tables' 7 significant digits (what a profile stores)."""
    return float(f"{value:.{SIGNIFICANT_DIGITS}g}")


@dataclass(frozen=True)
class SampledTransition:
    """Piecewise-constant acceleration per unit velocity step (1/s) between ``edges`` (s)."""

    edges: FloatArray  # (n + 1,), from 0 to the duration
    accel: FloatArray  # (n,)

    @property
    def duration_s(self) -> float:
        return float(self.edges[-1])

    def velocities(self) -> FloatArray:
        """Velocity per unit step at each cell's end (n,)."""
        return np.cumsum(self.accel * np.diff(self.edges))


def check_grid(
    l1: Sequence[float],
    duration_s: Sequence[float],
    accel: Sequence[Sequence[float]],
    step_s: float,
) -> None:
    """ValueError unless the grid increases and each point's samples are finite, last its
    duration and add up to a unit velocity step (what a stored table must hold)."""
    if not len(l1) == len(duration_s) == len(accel):
        raise ValueError("l1, duration_s and accel must have the same length")
    if any(b <= a for a, b in itertools.pairwise(l1)):
        raise ValueError("l1 must be strictly increasing")
    for length, duration, samples in zip(l1, duration_s, accel, strict=True):
        where = f"accel at l1 = {length} m"
        if abs(len(samples) * step_s - duration) > 1e-6 * duration:
            raise ValueError(
                f"{where}: {len(samples)} samples of {step_s} s do not last "
                f"duration_s = {duration} s"
            )
        if not all(math.isfinite(a) for a in samples):
            raise ValueError(f"{where}: samples must be finite")
        if abs(sum(samples) * step_s - 1.0) > 1e-5:
            raise ValueError(f"{where}: samples must add up to a unit velocity step")


def unit_samples(samples: Sequence[float], step_s: float) -> FloatArray:
    """Stored samples scaled to reach exactly 1 again after the rounding to 7 digits."""
    values = np.asarray(samples, dtype=np.float64)
    return values / (values.sum() * step_s)


def uniform(samples: FloatArray, step_s: float) -> SampledTransition:
    return SampledTransition(step_s * np.arange(len(samples) + 1, dtype=np.float64), samples)


def neighbours(grid: Sequence[float], l1: float, what: str) -> tuple[int, float]:
    """The interval [grid[i], grid[i + 1]] holding ``l1`` and the weight w of grid[i + 1];
    RopeLengthOutOfRange (naming ``what``) outside the grid."""
    low, high = grid[0], grid[-1]
    if not low - 1e-9 <= l1 <= high + 1e-9:
        raise RopeLengthOutOfRange(
            f"rope length {l1:.3f} m is outside the {what}'s range [{low:.3f}, {high:.3f}] m"
        )
    i = min(max(int(np.searchsorted(grid, l1, side="right")) - 1, 0), len(grid) - 2)
    w = min(max((l1 - grid[i]) / (grid[i + 1] - grid[i]), 0.0), 1.0)
    return i, w


def blend_samples(a: FloatArray, b: FloatArray, step_s: float, w: float) -> SampledTransition:
    """Unit samples ``a`` and ``b`` (same step) blended with weight w on b, in normalised time."""
    if w in (0.0, 1.0):
        return uniform(b if w else a, step_s)
    t_a, t_b = len(a) * step_s, len(b) * step_s
    duration = (1.0 - w) * t_a + w * t_b
    # cell edges of both in u = t / T; rounding merges the edges they share
    both: FloatArray = np.r_[np.arange(len(a) + 1) / len(a), np.arange(len(b) + 1) / len(b)]
    u = np.unique(np.round(both, 12))
    mid = 0.5 * (u[1:] + u[:-1])
    own_a, own_b = a[(mid * len(a)).astype(int)], b[(mid * len(b)).astype(int)]
    accel = ((1.0 - w) * t_a * own_a + w * t_b * own_b) / duration
    return SampledTransition(u * duration, accel)


Table = TypeVar("Table")


def refine_grid(
    grid: Sequence[float],
    solve: Callable[[float, float | None], float],
    build: Callable[[], Table],
    passes: Callable[[Table, float, float], bool],
    duration_at: Callable[[Table, float], float],
    what: str,
) -> Table:
    """Solve ``grid`` and halve every interval that misses its check, up to MAX_REFINEMENTS.

    ``solve(l1, hint_s)`` solves and keeps one rope length and returns its duration (hint:
    a duration near the answer, None for the first); ``build()`` makes the table of
    everything solved so far; ``passes(table, a, b)`` checks the table inside the interval
    [a, b]; ``duration_at`` gives the hint for a new midpoint. Grid points are solved in
    increasing order, each hinted by its left neighbour's duration. ValueError naming the
    intervals where halving does not help.
    """
    lengths = list(dict.fromkeys(sorted(float(x) for x in grid)))
    if len(lengths) < 2:
        raise ValueError(f"a {what} needs at least two distinct rope lengths")
    hint: float | None = None
    for l1 in lengths:
        hint = solve(l1, hint)
    passed: set[tuple[float, float]] = set()
    for halvings in itertools.count():
        table = build()
        points = sorted(lengths)
        missed = []
        for a, b in itertools.pairwise(points):
            if (a, b) in passed or passes(table, a, b):
                passed.add((a, b))
            else:
                missed.append((a, b))
        if not missed:
            return table
        if halvings == MAX_REFINEMENTS:
            where = ", ".join(f"{a:.3f}..{b:.3f} m" for a, b in missed)
            raise ValueError(
                f"the {what} still misses its tolerance between grid points ({where}) after "
                f"{MAX_REFINEMENTS} halvings: the solutions change too fast with the rope "
                "length there"
            )
        for a, b in missed:
            middle = 0.5 * (a + b)
            solve(middle, duration_at(table, middle))
            lengths.append(middle)
    raise AssertionError("itertools.count() does not end")
