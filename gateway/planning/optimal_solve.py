"""Solve an `optimal` table and check it like every other table before it may be written.

The LP solves the grid points and the table halves its intervals where the nulled blend
misses (``gateway.physics.optimal_table``). The check here is the one every table passes:
a full step on the nonlinear model at the grid points and four points inside every
interval, its residual (max |theta1 + theta2| over 10 s after the step, ideal drive) held
to the per-transition target; and, for this method, each transition's duration held to
1.03x the two-mode limit at the same rope length, searched again there.
"""

from __future__ import annotations

import math

import numpy as np

from gateway.physics.optimal_table import (
    MAX_LIMIT_RATIO,
    TARGET_DEG,
    OptimalTable,
    limit_s,
    solve_optimal_table,
)
from gateway.physics.params import CraneParams
from gateway.physics.provenance import ResidualCheck
from gateway.planning.residual_check import dense_lengths, step_residuals
from gateway.planning.table_solve import Progress, TableCheckFailed, stamp
from gateway.shaping.optimal_shaper import OptimalShaper

CHECK_BETWEEN = 4


def solve_checked_optimal(
    crane: CraneParams,
    payload_id: int,
    grid: tuple[float, ...],
    say: Progress = lambda _text: None,
    target_deg: float = TARGET_DEG,
) -> OptimalTable:
    """The optimal table for ``crane`` with its provenance; TableCheckFailed if it misses."""
    say(f"optimal: LP on {len(grid)} rope lengths")
    table = solve_optimal_table(
        crane, grid, target_deg, progress=lambda done: say(f"optimal: {done} solved")
    )
    shaper = OptimalShaper(crane, table)
    lengths = dense_lengths(np.asarray(table.l1), CHECK_BETWEEN)
    residuals = step_residuals(crane, shaper, lengths)  # inf where a lookup refuses
    ratios = [_limit_ratio(crane, shaper, float(l1)) for l1 in lengths]
    worst = int(np.argmax(residuals.shaped))
    check = ResidualCheck(
        points=len(lengths),
        worst_residual_deg=float(np.degrees(residuals.shaped[worst])),
        worst_ratio=float(residuals.ratio[worst]),
        worst_at_m=round(float(lengths[worst]), 4),
        target_deg=target_deg,
    )
    slowest = int(np.argmax(ratios))
    say(
        f"optimal: {len(table.l1)} rope lengths, checked {check.points}: worst residual "
        f"{check.worst_residual_deg:.6f} deg at {check.worst_at_m:.3f} m, longest "
        f"{ratios[slowest]:.3f}x the limit at {lengths[slowest]:.3f} m"
    )
    if not check.worst_residual_deg <= target_deg:
        raise TableCheckFailed(
            f"the optimal table leaves {check.worst_residual_deg:.6f} deg at l1 = "
            f"{check.worst_at_m:.3f} m, more than {target_deg} deg; nothing written"
        )
    if not ratios[slowest] <= MAX_LIMIT_RATIO:
        raise TableCheckFailed(
            f"the optimal table takes {ratios[slowest]:.3f}x the two-mode limit at l1 = "
            f"{lengths[slowest]:.3f} m, more than {MAX_LIMIT_RATIO}x; nothing written"
        )
    return stamp(table, check, crane, payload_id, "optimal")


def _limit_ratio(crane: CraneParams, shaper: OptimalShaper, l1: float) -> float:
    """The transition's duration at ``l1`` over the two-mode limit searched there."""
    try:
        duration = shaper.transition(l1).duration
    except ValueError:
        return math.inf
    return duration / limit_s(crane, l1, duration / (1 + shaper.table.slack))
