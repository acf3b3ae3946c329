"""What a solved table was solved for, and whether it still fits the crane it serves.

A table solved for one beam and rigging leaves 0.4-0.8 deg on another beam or on 10 %
longer slings (measured on the industrial example crane), so a table that silently
outlives a change of the crane or payload is a swing waiting to happen. Every solved
table carries the exact crane and payload parameters, limits and settings it was solved
for, the residual its check measured between the grid points and the version that
solved it; ``changed_field`` names the first parameter that no longer matches.
"""

from __future__ import annotations

import math
from typing import Self

from pydantic import BaseModel, ConfigDict, Field, model_validator

from gateway.bounds import ROPE_LENGTH, Count, Real
from gateway.physics.params import CraneParams

# Parameters compared field by field. Relative tolerance: a value written to TOML and read
# back is the same float, so anything beyond rounding noise is a real change.
COMPARED_FIELDS: tuple[str, ...] = (
    "l_p",
    "l_2",
    "l_h",
    "m1",
    "m2",
    "g",
    "l1_min",
    "l1_max",
    "v_max",
    "a_max",
)
SAME_REL = 1e-9
# The shape each table key's method builds from its table, numbered: a change of what a
# method does with the same table (braking allowed, pulses at the full a_max) raises it,
# and a table stamped with an older number is refused as stale, like a changed crane.
# `erl` tables with cut pulses (second_mode = "zv") have their own entry (``shape_key``):
# 2 = each pulse cut into blocks at the full a_max (1 = halves at a_max / 2).
SHAPE_VERSIONS: dict[str, int] = {"erl": 1, "erl_zv": 2, "erl_paper": 1, "robust": 2, "optimal": 1}


def shape_key(key: str, second_mode: str | None = None) -> str:
    """The SHAPE_VERSIONS entry of table ``key``: an `erl` table's cut pulses have their
    own, so a change of the cut stales the tables that use it and no others."""
    return f"{key}_zv" if key == "erl" and second_mode == "zv" else key


class ResidualCheck(BaseModel):
    """The between-grid check of a table on the nonlinear model (see gateway.planning)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    points: Count = Field(ge=2, le=100_000, description="rope lengths checked (grid and between)")
    worst_residual_deg: Real = Field(
        ge=0, le=180, description="largest DMP residual found, [0, 180] deg"
    )
    worst_ratio: Real = Field(
        ge=0,
        le=1000,
        description="that residual over the unshaped step's residual at the same length, [0, 1000]",
    )
    worst_at_m: Real = ROPE_LENGTH.field("rope length of the worst residual")
    target_ratio: Real | None = Field(
        default=None,
        gt=0,
        le=1,
        description="ERL tables: the ratio each step had to stay under (half the target for "
        "a press and its release together), (0, 1]",
    )
    target_deg: Real | None = Field(
        default=None,
        gt=0,
        le=1,
        description="robust and optimal tables: the residual each step had to stay under on "
        "the nominal plant, deg (robust: [shaping.robust] nominal_tolerance_deg), (0, 1]",
    )

    @model_validator(mode="after")
    def _one_target(self) -> Self:
        if (self.target_ratio is None) == (self.target_deg is None):
            raise ValueError("give exactly one of target_ratio and target_deg")
        return self


class TableProvenance(BaseModel):
    """Everything a table was solved for: compared on load and on every change."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    crane: CraneParams = Field(description="crane and payload parameters, g, v_max, a_max")
    payload_id: Count = Field(ge=0, le=15)
    check: ResidualCheck
    solver: str = Field(description="the crane-gateway version that solved the table")
    shape: Count = Field(
        default=1, ge=1, le=1000, description="the method's shape version it was solved for"
    )
    solved_at: str = Field(description="UTC time of the solve, ISO 8601")


def changed_field(solved_for: CraneParams, now: CraneParams) -> str | None:
    """The first compared parameter that differs, as 'name: solved X, now Y', or None."""
    for name in COMPARED_FIELDS:
        then, current = getattr(solved_for, name), getattr(now, name)
        if not math.isclose(then, current, rel_tol=SAME_REL, abs_tol=0.0):
            return f"{name} was {then:g} when the table was solved, now {current:g}"
    return None


def shape_change(key: str, provenance: TableProvenance) -> str | None:
    """Why table ``key`` was solved for another shape of its method, or None."""
    now = SHAPE_VERSIONS.get(key, 1)
    if provenance.shape == now:
        return None
    return f"solved for shape {provenance.shape} of its method, which now builds shape {now}"
