"""The robust table: one solved transition per grid rope length, looked up in between.

The LP (``robust_lp``) is far too slow for the control loop, so it runs offline on a grid of
rope lengths and the profile stores the answers. Between grid points the two neighbours are
blended in normalised time u = t / T: s(u) = (1 - w) s_i(u) + w s_i+1(u), and the duration
T = (1 - w) T_i + w T_i+1. The blend's acceleration is a convex combination of the
neighbours' (weights (1 - w) T_i / T and w T_i+1 / T), so it stays within -a_max .. a_max
where they brake; its velocity is a convex combination of theirs at the same u, so it stays
within 0 .. v_max (the step) along the way, and it reaches the step exactly. It is not
itself a solution of the LP, so the solve checks every interval's midpoint (the set on the
dense linear sample, the nominal crane on the nonlinear model) and refines the grid where
the blend misses the tolerance.

Outside the grid a lookup is refused (``RopeLengthOutOfRange``), as for the ERL table.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Self

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from gateway.physics.erl_table import RopeLengthOutOfRange
from gateway.physics.model import FloatArray
from gateway.physics.modes import linear_modes
from gateway.physics.params import CraneParams
from gateway.physics.provenance import TableProvenance
from gateway.physics.robust_lp import (
    NONLINEAR_STEPS_PER_SAMPLE,
    max_duration_s,
    nominal_nonlinear_deg,
    solve_robust,
)
from gateway.physics.robust_plants import factor_sample, sample_counts, static_plants
from gateway.physics.robust_spec import RobustSpec

SIGNIFICANT_DIGITS = 7
MAX_REFINEMENTS = 6  # halvings of an interval before the solve gives up on it
# Grid points are solved to 97 % of the tolerances, which leaves the blend between them
# room (it is not an LP solution itself); measured on both test cranes, this costs ~1 %.
TABLE_AIM = 0.97


def _compact(value: float) -> float:
    return float(f"{value:.{SIGNIFICANT_DIGITS}g}")


@dataclass(frozen=True)
class RobustTransition:
    """Piecewise-constant acceleration per unit velocity step (1/s) between ``edges`` (s)."""

    edges: FloatArray  # (n + 1,), from 0 to the duration
    accel: FloatArray  # (n,)

    @property
    def duration_s(self) -> float:
        return float(self.edges[-1])


class RobustTable(BaseModel):
    """Robust transitions on a rope-length grid, per unit velocity step, for one spec."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    spec: RobustSpec
    step_s: float = Field(gt=0, allow_inf_nan=False)
    l1: tuple[float, ...] = Field(min_length=2)
    duration_s: tuple[float, ...] = Field(min_length=2)
    accel: tuple[tuple[float, ...], ...] = Field(
        min_length=2, description="acceleration samples per unit velocity step, 1/s"
    )
    provenance: TableProvenance | None = Field(
        default=None, description="what the table was solved for; required to serve a crane"
    )

    @model_validator(mode="after")
    def _grid_consistent(self) -> Self:
        if self.step_s != self.spec.step_s:
            raise ValueError(f"step_s = {self.step_s} must be the spec's step_s {self.spec.step_s}")
        if not len(self.l1) == len(self.duration_s) == len(self.accel):
            raise ValueError("l1, duration_s and accel must have the same length")
        if any(b <= a for a, b in zip(self.l1, self.l1[1:], strict=False)):
            raise ValueError("l1 must be strictly increasing")
        for l1, duration, samples in zip(self.l1, self.duration_s, self.accel, strict=True):
            where = f"accel at l1 = {l1} m"
            if abs(len(samples) * self.step_s - duration) > 1e-6 * duration:
                raise ValueError(
                    f"{where}: {len(samples)} samples of {self.step_s} s do not last "
                    f"duration_s = {duration} s"
                )
            if not all(math.isfinite(a) for a in samples):
                raise ValueError(f"{where}: samples must be finite")
            velocity = np.cumsum(samples) * self.step_s
            if abs(velocity[-1] - 1.0) > 1e-5:
                raise ValueError(f"{where}: samples must add up to a unit velocity step")
            if velocity.min() < -1e-5 or velocity.max() > 1.0 + 1e-5:
                raise ValueError(
                    f"{where}: the velocity must stay within 0 .. 1 of the step on the way"
                )
        return self

    @property
    def range(self) -> tuple[float, float]:
        return self.l1[0], self.l1[-1]

    def lookup(self, l1: float) -> RobustTransition:
        """The transition at ``l1``; raises RopeLengthOutOfRange outside the grid."""
        low, high = self.range
        if not low - 1e-9 <= l1 <= high + 1e-9:
            raise RopeLengthOutOfRange(
                f"rope length {l1:.3f} m is outside the robust table's range "
                f"[{low:.3f}, {high:.3f}] m"
            )
        i = min(int(np.searchsorted(self.l1, l1, side="right")) - 1, len(self.l1) - 2)
        i = max(i, 0)
        w = min(max((l1 - self.l1[i]) / (self.l1[i + 1] - self.l1[i]), 0.0), 1.0)
        return self._blend(i, w)

    def _unit(self, i: int) -> FloatArray:
        """Grid point i's samples, corrected to reach exactly 1 again after the rounding.

        The correction is added to the busy samples rather than scaling them all: a braking
        profile's samples cancel, so its sum's rounding error relative to each sample is
        larger than a monotone one's, and scaling would push samples at a_max above it."""
        samples = np.asarray(self.accel[i], dtype=np.float64)
        busy = samples != 0.0
        missing = 1.0 - float(samples.sum()) * self.step_s
        return samples + np.where(busy, missing / (np.count_nonzero(busy) * self.step_s), 0.0)

    def _blend(self, i: int, w: float) -> RobustTransition:
        """Grid points i and i + 1 blended with weight w on i + 1, in normalised time."""
        if w in (0.0, 1.0):
            samples = self._unit(i + int(w))
            return RobustTransition(
                self.step_s * np.arange(len(samples) + 1, dtype=np.float64), samples
            )
        a, b = self._unit(i), self._unit(i + 1)
        t_a, t_b = len(a) * self.step_s, len(b) * self.step_s
        duration = (1.0 - w) * t_a + w * t_b
        # cell edges of both in u = t / T; rounding merges the edges they share
        both: FloatArray = np.r_[np.arange(len(a) + 1) / len(a), np.arange(len(b) + 1) / len(b)]
        u = np.unique(np.round(both, 12))
        mid = 0.5 * (u[1:] + u[:-1])
        own_a, own_b = a[(mid * len(a)).astype(int)], b[(mid * len(b)).astype(int)]
        accel = ((1.0 - w) * t_a * own_a + w * t_b * own_b) / duration
        edges = u * duration
        # the rounded edges move each cell by ~1e-12 s; braking samples do not telescope
        # that away, so the step is made exact again
        return RobustTransition(edges, accel / float(accel @ np.diff(edges)))


def _blend_within(crane: CraneParams, table: RobustTable, l1: float, spec: RobustSpec) -> bool:
    """Does the table's transition at ``l1`` meet ``spec``?

    The set on the dense linear sample (static plants only: a hoisting spec's plants are
    checked by the LP at the grid points), the nominal crane on the nonlinear model too.
    """
    transition = table.lookup(l1)
    edges, accel = transition.edges, transition.accel
    scale = crane.v_max / math.radians(spec.tolerance_deg)
    counts = sample_counts(crane, l1, spec, max_duration_s(crane, l1, spec))
    factors, blocks = factor_sample(spec, counts)
    the_set = static_plants(crane, l1, factors, blocks, scale, 1.0, True, table.step_s)
    if the_set.worst_for(edges, accel) > 1.0:
        return False
    h = table.step_s / NONLINEAR_STEPS_PER_SAMPLE
    return nominal_nonlinear_deg(crane, l1, edges, accel, h) <= spec.nominal_tolerance_deg


def _first_mode_period(crane: CraneParams, l1: float) -> float:
    return 2.0 * math.pi / float(linear_modes(crane, [l1]).omega1[0])


def solve_robust_table(
    crane: CraneParams,
    grid: tuple[float, ...],
    spec: RobustSpec,
    progress: Callable[[int, int], None] | None = None,
) -> RobustTable:
    """Solve the robust table on ``grid`` and refine it where the blend misses ``spec``.

    Grid points are solved to TABLE_AIM of the tolerances; every interval's midpoint is
    then checked on the dense linear sample with the full tolerances, and a failing
    interval gets its midpoint as a new grid point, up to MAX_REFINEMENTS halvings.
    ``progress(done, total)`` counts solved rope lengths (total grows with refinement).
    Raises RobustInfeasible (from the LP) where a grid point has no answer.
    """
    lengths = sorted(float(x) for x in grid)
    if len(set(lengths)) < 2:
        raise ValueError("a robust table needs at least two distinct rope lengths")
    for length in lengths:
        crane.check_rope_length(length)
    aimed = spec.model_copy(
        update={
            "tolerance_deg": TABLE_AIM * spec.tolerance_deg,
            "nominal_tolerance_deg": TABLE_AIM * spec.nominal_tolerance_deg,
        }
    )
    solved: dict[float, FloatArray] = {}
    total = len(lengths)

    def solve(l1: float, hint_s: float | None) -> None:
        solved[l1] = solve_robust(crane, l1, aimed, hint_s).accel
        if progress is not None:
            progress(len(solved), total)

    previous: float | None = None
    for l1 in dict.fromkeys(lengths):
        hint = None
        if previous is not None:  # durations scale roughly with the first-mode period
            ratio = _first_mode_period(crane, l1) / _first_mode_period(crane, previous)
            hint = len(solved[previous]) * spec.step_s * ratio
        solve(l1, hint)
        previous = l1
    passed: set[tuple[float, float]] = set()
    for halvings in itertools.count():
        table = _table(solved, spec)
        missed = []
        for a, b in itertools.pairwise(table.l1):
            if (a, b) in passed or _blend_within(crane, table, 0.5 * (a + b), spec):
                passed.add((a, b))
            else:
                missed.append((a, b))
        if not missed:
            return table
        if halvings == MAX_REFINEMENTS:
            where = ", ".join(f"{a:.3f}..{b:.3f} m" for a, b in missed)
            raise ValueError(
                f"the robust table still misses the tolerance between grid points ({where}) "
                f"after {MAX_REFINEMENTS} halvings: the solutions change too fast with the "
                "rope length there"
            )
        total += len(missed)
        for a, b in missed:
            solve(0.5 * (a + b), table.lookup(0.5 * (a + b)).duration_s)
    raise AssertionError("itertools.count() does not end")


def _table(solved: dict[float, FloatArray], spec: RobustSpec) -> RobustTable:
    lengths = sorted(solved)
    return RobustTable(
        spec=spec,
        step_s=spec.step_s,
        l1=tuple(lengths),
        duration_s=tuple(_compact(len(solved[x]) * spec.step_s) for x in lengths),
        accel=tuple(tuple(_compact(a) for a in solved[x]) for x in lengths),
    )
