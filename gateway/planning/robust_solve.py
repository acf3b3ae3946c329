"""Solve a `robust` table and check it like every other table before it may be written.

The LP solves the grid points on the linear model over the whole uncertainty set and the
table refines its grid where the blend between two points misses the set's tolerance
(``gateway.physics.robust_table``). The check here is the one ERL tables pass, on the
nonlinear model at the grid points and four points inside every interval, held to the
spec's nominal tolerance (0.001 deg by default): the same rule, and an independent path,
for what the cycle will run.
"""

from __future__ import annotations

import numpy as np

from gateway.physics.params import CraneParams
from gateway.physics.provenance import ResidualCheck
from gateway.physics.robust_spec import RobustSpec
from gateway.physics.robust_table import RobustTable, solve_robust_table
from gateway.planning.residual_check import dense_lengths, step_residuals
from gateway.planning.table_solve import Progress, TableCheckFailed, stamp
from gateway.shaping.robust_shaper import RobustShaper

CHECK_BETWEEN = 4


def solve_checked_robust(
    crane: CraneParams,
    payload_id: int,
    grid: tuple[float, ...],
    spec: RobustSpec,
    say: Progress = lambda _text: None,
) -> RobustTable:
    """The robust table for ``crane`` with its provenance; TableCheckFailed if it misses."""
    say(f"robust: LP on {len(grid)} rope lengths over the [shaping.robust] set")
    table = solve_robust_table(
        crane, grid, spec, progress=lambda done, total: say(f"robust: {done}/{total} solved")
    )
    lengths = dense_lengths(np.asarray(table.l1), CHECK_BETWEEN)
    residuals = step_residuals(crane, RobustShaper(crane, table), lengths)
    worst = residuals.worst()
    check = ResidualCheck(
        points=len(lengths),
        worst_residual_deg=float(np.degrees(residuals.shaped[worst])),
        worst_ratio=float(residuals.ratio[worst]),
        worst_at_m=round(float(lengths[worst]), 4),
        target_deg=spec.nominal_tolerance_deg,
    )
    say(
        f"robust: {len(table.l1)} rope lengths, checked {check.points}: worst nominal residual "
        f"{check.worst_residual_deg:.5f} deg at {check.worst_at_m:.3f} m"
    )
    if not check.worst_residual_deg <= spec.nominal_tolerance_deg:
        raise TableCheckFailed(
            f"the robust table leaves {check.worst_residual_deg:.5f} deg on the nominal plant "
            f"at l1 = {check.worst_at_m:.3f} m, more than nominal_tolerance_deg "
            f"{spec.nominal_tolerance_deg}; nothing written"
        )
    return stamp(table, check, crane, payload_id, "robust")
