"""The optimal table: minimum-time transitions with both modes nulled, per grid rope length.

Each grid point is the transition LP (``transition_lp``) of a 0 -> v_max step from rest:
the two-mode limit is found first, then the plan at (1 + slack) times its length (the
least total |a|, which the slack lets brake less) is refined on the nonlinear model until
that ends at rest too. The LP search takes 0.3-2 s per rope length on this 2-core host,
far too long for the control loop, so the profile stores the answers and the cycle looks them up.

Between grid points the neighbours are blended in normalised time (``blend_table``): that
keeps |a| <= a_max and 0 <= v <= v_max but, for profiles that switch between the bounds,
leaves 0.002-0.02 deg on a 10-point lab-rig grid. So the lookup corrects the blend: the
smallest change of its unsaturated cells (weighted by how far each is from a_max, none
where it is at a_max) that puts both linear modes, at this rope length, where the
neighbours' refined profiles put theirs (the part that cancels what the nonlinear model
adds, interpolated), with the velocity step unchanged. That is a 5 x 5 linear solve at
lookup, and it leaves 1e-5 deg where the plain blend left 1e-2 (lab rig, 0.31-0.5 m). A
correction that would need more than the headroom is refused, and the solve's between-grid
check halves the interval (``refine_grid``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Self

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from gateway.physics.blend_table import (
    SampledTransition,
    blend_samples,
    check_grid,
    compact,
    neighbours,
    refine_grid,
    uniform,
    unit_samples,
)
from gateway.physics.integrate import simulate
from gateway.physics.modal_plant import ModalPlant
from gateway.physics.model import DmpModel, FloatArray
from gateway.physics.params import CraneParams
from gateway.physics.provenance import TableProvenance
from gateway.physics.transition_lp import (
    TransitionPlan,
    TransitionProblem,
    residual,
    shortest,
    solve_steps,
)
from gateway.physics.transition_refine import refine_nonlinear

STEP_S = 0.01
# Measured on the lab rig, the industrial example and the warehouse crane (10-point grids):
# 1.5 % over the limit's length leaves the correction between grid points enough headroom
# (it uses up to a third of a_max on the free cells), and with the rounding to whole steps
# the transitions stay within 1.014-1.022x the 10 ms limit, so within 1.03x of a limit
# searched on a finer step too (at most 0.6 % shorter at 1.66 s).
SLACK = 0.015
TARGET_DEG = 0.0005  # per transition, nonlinear model, ideal drive
MAX_LIMIT_RATIO = 1.03
CHECK_SUBSTEPS = 5  # RK4 steps per sample when a transition is checked on the nonlinear model
# where each interval is checked besides its midpoint: where the table's own check looks
INTERIOR = (0.2, 0.4, 0.6, 0.8)
VELOCITY_ROUNDING = 1e-6  # 7 significant digits per sample, summed over a few hundred
ACCEL_ROUNDING = 1e-6


class OptimalTable(BaseModel):
    """Minimum-time transitions on a rope-length grid, per unit velocity step (signed)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    step_s: float = Field(default=STEP_S, gt=0, le=0.1, allow_inf_nan=False)
    slack: float = Field(
        default=SLACK, ge=0, le=0.1, description="each transition's length over the limit's, - 1"
    )
    l1: tuple[float, ...] = Field(min_length=2)
    limit_s: tuple[float, ...] = Field(
        min_length=2, description="the two-mode limit at each grid rope length, s"
    )
    duration_s: tuple[float, ...] = Field(min_length=2)
    accel: tuple[tuple[float, ...], ...] = Field(
        min_length=2, description="acceleration samples per unit velocity step, 1/s (signed)"
    )
    provenance: TableProvenance | None = Field(
        default=None, description="what the table was solved for; required to serve a crane"
    )

    @model_validator(mode="after")
    def _grid_consistent(self) -> Self:
        check_grid(self.l1, self.duration_s, self.accel, self.step_s)
        if len(self.limit_s) != len(self.l1):
            raise ValueError("l1 and limit_s must have the same length")
        for l1, limit, duration, samples in zip(
            self.l1, self.limit_s, self.duration_s, self.accel, strict=True
        ):
            where = f"accel at l1 = {l1} m"
            if not limit <= duration * (1 + 1e-9):
                raise ValueError(f"{where}: duration_s {duration} is shorter than limit_s {limit}")
            v = np.cumsum(samples) * self.step_s
            if v.min() < -VELOCITY_ROUNDING or v.max() > 1.0 + VELOCITY_ROUNDING:
                raise ValueError(f"{where}: the velocity leaves 0 .. the step along the way")
        return self

    @property
    def range(self) -> tuple[float, float]:
        return self.l1[0], self.l1[-1]

    def grid_samples(self, i: int) -> FloatArray:
        return unit_samples(self.accel[i], self.step_s)

    def blend(self, l1: float) -> tuple[int, float, SampledTransition]:
        """The neighbours' interval, weight and plain blend at ``l1`` (refused outside)."""
        i, w = neighbours(self.l1, l1, "optimal table")
        return i, w, blend_samples(self.grid_samples(i), self.grid_samples(i + 1), self.step_s, w)


class OptimalLookup:
    """The table's transitions for one crane: grid points as solved, corrected blends between.

    Holds each grid point's linear end state (computed once), so a lookup is a blend, one
    2 x 2 eigenproblem and a 5 x 5 solve.
    """

    def __init__(self, crane: CraneParams, table: OptimalTable) -> None:
        self.crane = crane
        self.table = table
        self._ends = [
            _linear_end(crane, l1, uniform(table.grid_samples(i), table.step_s))
            for i, l1 in enumerate(table.l1)
        ]

    def at(self, l1: float) -> SampledTransition:
        """The transition at ``l1``; RopeLengthOutOfRange outside the grid, ValueError where
        the blend cannot be corrected within a_max."""
        i, w, blend = self.table.blend(l1)
        if w in (0.0, 1.0):
            return blend
        target = (1.0 - w) * self._ends[i] + w * self._ends[i + 1]
        edges, accel = blend.edges, blend.accel
        width = np.diff(edges)
        rows = np.vstack([_rows(self.crane, l1, edges), width])  # modes, then the step
        miss = np.r_[target - rows[:4] @ accel, 0.0]
        cap = self.crane.a_max / self.crane.v_max
        weight = width * np.clip(cap - np.abs(accel), 0.0, None)
        correction = weight * (rows.T @ np.linalg.solve((rows * weight) @ rows.T, miss))
        nulled = SampledTransition(edges, accel + correction)
        if np.abs(nulled.accel).max() > cap * (1 + ACCEL_ROUNDING):
            raise ValueError(
                f"optimal table at l1 = {l1:.3f} m: nulling the blend of its neighbours needs "
                "more than a_max (solve the table again with a finer grid)"
            )
        velocity = nulled.velocities()
        if velocity.min() < -VELOCITY_ROUNDING or velocity.max() > 1.0 + VELOCITY_ROUNDING:
            raise ValueError(
                f"optimal table at l1 = {l1:.3f} m: the nulled blend leaves 0 .. v_max"
            )
        return nulled


def _rows(crane: CraneParams, l1: float, edges: FloatArray) -> FloatArray:
    """How unit-step samples between ``edges`` move the modes at the end, rad per 1/s."""
    return ModalPlant.at(crane, l1).final_rows(edges) * crane.v_max


def _linear_end(crane: CraneParams, l1: float, transition: SampledTransition) -> FloatArray:
    return _rows(crane, l1, transition.edges) @ transition.accel


def nonlinear_residual_deg(crane: CraneParams, l1: float, transition: SampledTransition) -> float:
    """|mode 1| + |mode 2| of the DMP swing the nonlinear model keeps after a 0 -> v_max
    step by ``transition`` from rest: the envelope the free swing reaches."""
    step = float(np.diff(transition.edges).min())
    h = min(step, STEP_S) / CHECK_SUBSTEPS
    t = np.arange(math.ceil(transition.duration_s / h) + 1, dtype=np.float64) * h
    known = np.r_[0.0, transition.velocities()]
    v = crane.v_max * np.interp(t, transition.edges, known)
    history = simulate(DmpModel.for_lengths(crane, [l1]), v, h)
    plant = ModalPlant.at(crane, l1)
    # the last sample is at or past the end: what swings on from there
    return math.degrees(plant.swing_amplitude(plant.modal_state(history.final_state[:, 0])))


@dataclass(frozen=True)
class OptimalPoint:
    """One grid rope length solved: its limit and the refined plan, per unit step."""

    l1: float
    limit_s: float
    samples: FloatArray
    lps: int


def solve_point(
    crane: CraneParams, l1: float, hint_s: float | None = None, slack: float = SLACK
) -> OptimalPoint:
    """The limit at ``l1`` and the (1 + slack) plan refined on the nonlinear model."""
    problem = _step_problem(crane, l1)
    limit = _limit(problem, crane, hint_s)
    accel = solve_steps(problem, math.ceil(len(limit.accel) * (1.0 + slack)))
    if accel is None:  # cannot happen: the limit's plan padded with rest is a solution
        accel = limit.accel
    swing = problem.plant.swing_amplitude(residual(problem.plant, problem.modal0, STEP_S, accel))
    start = TransitionPlan(STEP_S, 0.0, accel, swing, limit.lps + 1)
    plan = refine_nonlinear(crane, problem, start)
    return OptimalPoint(l1, limit.duration_s, plan.accel / crane.v_max, plan.lps)


def limit_s(crane: CraneParams, l1: float, hint_s: float | None = None) -> float:
    """The two-mode minimum-time limit of a 0 -> v_max step at ``l1`` (10 ms steps)."""
    return _limit(_step_problem(crane, l1), crane, hint_s).duration_s


def _step_problem(crane: CraneParams, l1: float) -> TransitionProblem:
    """0 -> v_max from rest, 0 <= v <= v_max, braking allowed."""
    return TransitionProblem(
        ModalPlant.at(crane, l1),
        STEP_S,
        crane.a_max,
        0.0,
        crane.v_max,
        0.0,
        crane.v_max,
        np.zeros((2, 2)),
    )


def _limit(problem: TransitionProblem, crane: CraneParams, hint_s: float | None) -> TransitionPlan:
    """The shortest plan; the search's bound: a ramp at a_max and four first-mode periods."""
    bound = math.ceil((crane.v_max / crane.a_max + 4.0 * problem.plant.period_s()) / STEP_S)
    hint = None if hint_s is None else max(1, round(hint_s / STEP_S))
    return shortest(problem, bound, hint=hint)


@dataclass(frozen=True)
class CheckedLength:
    """One rope length of the table checked: its transition against the limit there."""

    l1: float
    duration_s: float
    limit_s: float
    residual_deg: float

    @property
    def ratio(self) -> float:
        return self.duration_s / self.limit_s


def nulled_residual_deg(crane: CraneParams, lookup: OptimalLookup, l1: float) -> float:
    """The nonlinear residual of the table's transition at ``l1``; inf where it refuses."""
    try:
        return nonlinear_residual_deg(crane, l1, lookup.at(l1))
    except ValueError:
        return math.inf


def check_length(
    crane: CraneParams, lookup: OptimalLookup, l1: float, limit: float | None = None
) -> CheckedLength:
    """The table's transition at ``l1``: its duration, the limit there, the nonlinear
    residual (inf where the lookup refuses)."""
    try:
        transition = lookup.at(l1)
    except ValueError:
        blend = lookup.table.blend(l1)[2]
        found = limit or limit_s(crane, l1, blend.duration_s)
        return CheckedLength(l1, blend.duration_s, found, math.inf)
    found = limit or limit_s(crane, l1, transition.duration_s / (1 + lookup.table.slack))
    return CheckedLength(
        l1, transition.duration_s, found, nonlinear_residual_deg(crane, l1, transition)
    )


def solve_optimal_table(
    crane: CraneParams,
    grid: tuple[float, ...],
    target_deg: float = TARGET_DEG,
    progress: Callable[[int], None] | None = None,
) -> OptimalTable:
    """Solve the table on ``grid``; halve every interval where the transition misses
    ``target_deg`` on the nonlinear model (at its midpoint and the INTERIOR points) or
    MAX_LIMIT_RATIO of the limit (at its midpoint). ``progress(done)`` counts solved rope
    lengths."""
    for length in grid:
        crane.check_rope_length(length)
    solved: dict[float, OptimalPoint] = {}

    def solve(l1: float, hint_s: float | None) -> float:
        solved[l1] = solve_point(crane, l1, hint_s)
        if progress is not None:
            progress(len(solved))
        return solved[l1].limit_s

    def build() -> OptimalTable:
        lengths = sorted(solved)
        return _table([solved[x] for x in lengths])

    def passes(table: OptimalTable, low: float, high: float) -> bool:
        lookup = OptimalLookup(crane, table)
        middle = check_length(crane, lookup, 0.5 * (low + high))
        if not (middle.residual_deg <= target_deg and middle.ratio <= MAX_LIMIT_RATIO):
            return False
        return all(
            nulled_residual_deg(crane, lookup, low + f * (high - low)) <= target_deg
            for f in INTERIOR
        )

    return refine_grid(
        grid,
        solve,
        build,
        passes,
        lambda table, l1: table.blend(l1)[2].duration_s / (1 + table.slack),
        "optimal table",
    )


def _table(points: list[OptimalPoint]) -> OptimalTable:
    return OptimalTable(
        step_s=STEP_S,
        slack=SLACK,
        l1=tuple(p.l1 for p in points),
        limit_s=tuple(compact(p.limit_s) for p in points),
        duration_s=tuple(compact(len(p.samples) * STEP_S) for p in points),
        accel=tuple(tuple(compact(a) for a in p.samples) for p in points),
    )
