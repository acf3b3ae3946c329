"""Solve an ERL table that holds everywhere in the crane's range, or refuse to write one.

The PSO solves the grid points; the check then simulates a full step on the nonlinear
model at the grid points and at ``between`` points inside every interval, and every
interval where the residual exceeds half the target ratio of the unshaped step's (see
``TableSolveSettings.step_ratio``) is halved: the
new point is solved by a swarm that starts from both neighbours' optima (continuation, in
the dimensionless l_v / (g / omega1^2) and t_alpha / T2 that vary slowly along a branch),
so one table stays on one branch of the landscape where it can.

Cut pulses (``second_mode = "zv"``) are tried first: each pulse is cut into blocks at the
full a_max that cancel the second mode at any on-time (``two_pulse.mode_null_blocks``), the
shortest pulse that does so, so the transition is the shortest the two-pulse structure
allows (industrial example 1.02-1.10x the two-mode limit, lab rig 1.03-1.09x, where whole
pulses took 1.15-1.20x and 1.01-1.18x). Whole pulses (``"pulse"``: one rectangle per pulse,
its length a whole number of second-mode periods) are the fallback; they cannot serve
every crane (on the 2-8 m example crane between about 2.65 and 3.15 m one second-mode
period needs more than a_max and two are longer than the half period the exact relation
allows, measured 0.07 deg at best). A table that misses the target either way is not
written: the solve fails and says where and by how much.

The paper's relation leaves 0.015-0.036 deg by construction; its table is for
``compare`` only, so it is checked and refined like the others and its residual recorded,
but not held to the target, only to being feasible everywhere (its relation has no
solution for some (l_v, t_alpha), and an interpolated point can land there).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import TypeVar

import numpy as np

from gateway.physics.erl_solve import ErlSolveSettings, Relation, solve_points, solve_table
from gateway.physics.erl_table import ErlTable, Fitness, SecondMode
from gateway.physics.model import FloatArray
from gateway.physics.modes import linear_modes
from gateway.physics.optimal_table import OptimalTable
from gateway.physics.params import CraneParams
from gateway.physics.provenance import SHAPE_VERSIONS, ResidualCheck, TableProvenance, shape_key
from gateway.physics.pso import PsoSettings
from gateway.physics.robust_table import RobustTable
from gateway.planning.residual_check import TARGET_RATIO, dense_lengths, step_residuals
from gateway.shaping.methods import ErlShaper
from gateway.version import gateway_version

Progress = Callable[[str], None]
REFINE_GAIN = 0.5  # a refinement round that does not halve the worst residual stops refining


class TableCheckFailed(RuntimeError):
    """No table met the target between the grid points; nothing was written."""


@dataclass(frozen=True)
class TableSolveSettings:
    relation: Relation = "exact"
    fitness: Fitness = "itae"
    seed: int = PsoSettings().seed
    between: int = 4  # checked points inside every grid interval
    target_ratio: float = TARGET_RATIO
    max_points: int = 60
    max_rounds: int = 4

    @property
    def step_ratio(self) -> float:
        """What one step may leave: half the target. The model has no damping, so what the
        acceleration leaves swings on through the cruise and adds to what the stop leaves,
        in a phase that depends on the cruise time; each held to half, a press and its
        release stay within the target whatever the cruise (measured: 4.2e-4 after a press
        and release with steps checked to 3e-4 alone, lab rig payload 1)."""
        return 0.5 * self.target_ratio


def _dimensionless(crane: CraneParams, table: ErlTable) -> tuple[FloatArray, FloatArray]:
    modes = linear_modes(crane, np.asarray(table.l1))
    first = crane.g / modes.omega1**2
    period2 = 2.0 * np.pi / modes.omega2
    return np.asarray(table.l_v) / first, np.asarray(table.t_alpha) / period2


def _continuation_seeds(crane: CraneParams, table: ErlTable, left: list[int]) -> FloatArray:
    """Seeds (P, 2, 2) for the midpoints of intervals [i, i + 1]: both neighbours' optima
    carried to the midpoint in dimensionless form."""
    lv_ratio, ta_ratio = _dimensionless(crane, table)
    grid = np.asarray(table.l1)
    mids = 0.5 * (grid[left] + grid[[i + 1 for i in left]])
    modes = linear_modes(crane, mids)
    first, period2 = crane.g / modes.omega1**2, 2.0 * np.pi / modes.omega2
    seeds = np.empty((len(left), 2, 2))
    for k, side in enumerate((np.asarray(left), np.asarray(left) + 1)):
        seeds[:, k, 0] = ta_ratio[side] * period2
        seeds[:, k, 1] = lv_ratio[side] * first
    return seeds


def _with_points(table: ErlTable, l1: FloatArray, best: FloatArray) -> ErlTable:
    order = np.argsort(np.concatenate([table.l1, l1]))
    merged = {
        "l1": np.concatenate([table.l1, l1])[order],
        "l_v": np.concatenate([table.l_v, best[:, 1]])[order],
        "t_alpha": np.concatenate([table.t_alpha, best[:, 0]])[order],
    }
    return table.model_copy(update={k: tuple(float(x) for x in v) for k, v in merged.items()})


def _failing_intervals(grid: FloatArray, lengths: FloatArray, bad: np.ndarray) -> list[int]:
    """Indices i of the intervals [grid[i], grid[i+1]] that hold a failing checked point."""
    index = np.clip(np.searchsorted(grid, lengths[bad], side="right") - 1, 0, len(grid) - 2)
    return sorted({int(i) for i in index})


@dataclass(frozen=True)
class _Attempt:
    """A table and what its check found (inf where it cannot plan a checked length)."""

    table: ErlTable
    points: int
    worst_residual_deg: float
    worst_ratio: float
    worst_at_m: float

    def check(self, step_ratio: float) -> ResidualCheck:
        return ResidualCheck(
            points=self.points,
            worst_residual_deg=self.worst_residual_deg,
            worst_ratio=self.worst_ratio,
            worst_at_m=self.worst_at_m,
            target_ratio=step_ratio,
        )


def _solve_and_refine(
    crane: CraneParams,
    grid: tuple[float, ...],
    settings: TableSolveSettings,
    second_mode: SecondMode,
    refine: bool,
    say: Progress,
    unshaped: dict[float, float],
) -> _Attempt:
    pso = ErlSolveSettings(
        relation=settings.relation,
        fitness=settings.fitness,
        second_mode=second_mode,
        pso=PsoSettings(seed=settings.seed),
    )
    label = f"{settings.relation}/{second_mode}"
    say(f"{label}: PSO on {len(grid)} rope lengths")
    table = solve_table(crane, grid, pso)
    previous_worst: float | None = None
    for round_no in range(settings.max_rounds + 1):
        points = np.asarray(table.l1)
        lengths = dense_lengths(points, settings.between)
        residuals = step_residuals(
            crane, ErlShaper(crane, table, settings.relation), lengths, unshaped
        )
        worst = residuals.worst()
        check = _Attempt(
            table,
            points=len(lengths),
            worst_residual_deg=float(np.degrees(residuals.shaped[worst])),
            worst_ratio=float(residuals.ratio[worst]),
            worst_at_m=round(float(lengths[worst]), 4),
        )
        say(
            f"{label}: checked {len(lengths)} rope lengths, worst {check.worst_ratio:.2e} of "
            f"the unshaped swing ({check.worst_residual_deg:.5f} deg) at {check.worst_at_m:.3f} m"
        )
        # The paper's relation cannot meet the target: refine it only where it cannot plan.
        bound = settings.step_ratio if settings.relation == "exact" else np.inf
        bad = ~(residuals.ratio <= bound)
        failing = _failing_intervals(points, lengths, bad)
        # A round that does not halve the worst residual found a gap, not a coarse grid.
        stuck = previous_worst is not None and not check.worst_ratio < REFINE_GAIN * previous_worst
        if not refine or not failing or stuck or round_no == settings.max_rounds:
            return check
        if len(points) + len(failing) > settings.max_points:
            return check
        previous_worst = check.worst_ratio
        mids = 0.5 * (points[failing] + points[[i + 1 for i in failing]])
        say(f"{label}: refining {len(failing)} intervals")
        best, _ = solve_points(crane, mids, pso, seeds=_continuation_seeds(crane, table, failing))
        table = _with_points(table, mids, best)
    raise AssertionError("the refinement loop always returns")


def solve_checked_table(
    crane: CraneParams,
    payload_id: int,
    grid: tuple[float, ...],
    settings: TableSolveSettings,
    say: Progress = lambda _text: None,
    second_modes: tuple[SecondMode, ...] = ("zv", "pulse"),
) -> ErlTable:
    """A table for ``crane`` that passed its check, with its provenance attached.

    Raises TableCheckFailed (exact relation) when none of ``second_modes``, tried in
    order, meets the target ratio between the grid points.
    """
    for l1 in grid:
        crane.check_rope_length(l1)
    if settings.relation == "paper":
        attempt = _solve_and_refine(crane, grid, settings, "pulse", True, say, {})
        if not np.isfinite(attempt.worst_ratio):
            raise TableCheckFailed(
                f"the paper's relation has no feasible profile between its grid points at "
                f"l1 = {attempt.worst_at_m:.3f} m on this crane; nothing written"
            )
        return stamp(
            attempt.table, attempt.check(settings.step_ratio), crane, payload_id, "erl_paper"
        )
    tried = []
    unshaped: dict[float, float] = {}  # the unshaped step's residuals, shared by the attempts
    for second_mode in second_modes:
        attempt = _solve_and_refine(crane, grid, settings, second_mode, True, say, unshaped)
        if attempt.worst_ratio <= settings.step_ratio:
            return stamp(
                attempt.table, attempt.check(settings.step_ratio), crane, payload_id, "erl"
            )
        tried.append(attempt)
    worst = min(tried, key=lambda found: found.worst_ratio)
    raise TableCheckFailed(
        f"no ERL table meets {settings.target_ratio:.0e} of the unshaped swing (each step "
        f"{settings.step_ratio:.1e}) everywhere in "
        f"[{crane.l1_min:g}, {crane.l1_max:g}] m: best worst case {worst.worst_ratio:.2e} "
        f"({worst.worst_residual_deg:.4f} deg) at l1 = {worst.worst_at_m:.3f} m "
        f"(second mode by {' / '.join(second_modes)}); nothing written"
    )


Stampable = TypeVar("Stampable", ErlTable, RobustTable, OptimalTable)


def stamp(
    table: Stampable, check: ResidualCheck, crane: CraneParams, payload_id: int, key: str
) -> Stampable:
    """``table`` (the profile's table ``key``) with its provenance: what it was solved for,
    the method's shape version, and what its check found."""
    provenance = TableProvenance(
        crane=crane,
        payload_id=payload_id,
        check=check,
        solver=f"crane-gateway {gateway_version()}",
        shape=SHAPE_VERSIONS[
            shape_key(key, table.second_mode if isinstance(table, ErlTable) else None)
        ],
        solved_at=datetime.now(UTC).isoformat(timespec="seconds"),
    )
    return table.model_copy(update={"provenance": provenance})
