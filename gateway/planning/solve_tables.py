"""The `erl solve` use case, for the CLI and for the API's solve jobs alike.

Defaults: every payload of the profile, each on a grid over the crane's own rope-length
range (never the lab rig's), both relations. Every table is checked and refined by
``table_solve``; the result maps profile locations ("erl", "payloads.0.erl_paper") to
table JSON, ready for ``profiles.update_profile_file``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from itertools import pairwise
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from gateway.payloads import MAX_PAYLOAD_ID, Payload
from gateway.physics.erl_solve import Relation
from gateway.physics.erl_table import Fitness
from gateway.physics.params import CraneParams
from gateway.physics.pso import PsoSettings
from gateway.planning.optimal_solve import solve_checked_optimal
from gateway.planning.residual_check import TARGET_RATIO
from gateway.planning.robust_solve import solve_checked_robust
from gateway.planning.table_solve import (
    Progress,
    TableCheckFailed,
    TableSolveSettings,
    solve_checked_table,
)
from gateway.plc.signal_names import AxisName
from gateway.profiles import Profile

DEFAULT_GRID_POINTS = 10
MAX_GRID_POINTS = 50
TABLE_KEY: dict[Relation, str] = {"exact": "erl", "paper": "erl_paper"}


class SolveRequest(BaseModel):
    """What to solve; every field has the default `crane-gateway erl solve` uses."""

    model_config = ConfigDict(extra="forbid")

    fitness: Fitness = "itae"
    grid: tuple[float, ...] | None = Field(
        default=None,
        min_length=2,
        max_length=MAX_GRID_POINTS,
        description="rope lengths, m, increasing (default: 10 over the crane's l1_min..l1_max); "
        "the check adds points where the table falls short",
    )
    relation: Literal["exact", "paper", "both"] = Field(
        default="both", description="exact = table for `erl`, paper = table for `erl-paper`"
    )
    seed: int = PsoSettings().seed
    target_ratio: float = Field(
        default=TARGET_RATIO,
        gt=0,
        le=0.01,
        description="the residual every table must stay under, as a fraction of the unshaped "
        "step's residual at the same rope length (3e-4 = 0.001 deg on the lab rig)",
    )
    payload_id: int | None = Field(
        default=None, ge=0, le=MAX_PAYLOAD_ID, description="default: every payload"
    )
    axis: AxisName | None = Field(
        default=None,
        description="the axis whose plane to solve (trolley or bridge); default: every axis "
        "of the crane",
    )
    robust: bool | None = Field(
        default=None,
        description="solve the `robust` table too (an LP per rope length, 1-2 min per payload "
        "on the lab rig); default: when the profile's method is robust or it has robust tables",
    )
    optimal: bool | None = Field(
        default=None,
        description="solve the `optimal` table too (an LP search per rope length, 5-30 s per "
        "payload); default: when the profile's method is optimal or it has optimal tables",
    )

    @field_validator("grid")
    @classmethod
    def _increasing(cls, grid: tuple[float, ...] | None) -> tuple[float, ...] | None:
        if grid is not None and any(b <= a for a, b in pairwise(grid)):
            raise ValueError("rope lengths must be strictly increasing")
        return grid

    @property
    def relations(self) -> tuple[Relation, ...]:
        return ("exact", "paper") if self.relation == "both" else (self.relation,)

    def wants_robust(self, profile: Profile, axis: AxisName) -> bool:
        if self.robust is not None:
            return self.robust
        has_robust = any(p.table("robust") is not None for p in profile.all_payloads(axis))
        return profile.axis(axis).shaping.method == "robust" or has_robust

    def wants_optimal(self, profile: Profile, axis: AxisName) -> bool:
        if self.optimal is not None:
            return self.optimal
        has_optimal = any(p.table("optimal") is not None for p in profile.all_payloads(axis))
        return profile.axis(axis).shaping.method == "optimal" or has_optimal

    def axes(self, profile: Profile) -> tuple[AxisName, ...]:
        """The axes to solve; SolveError naming ``axis`` for one the crane lacks."""
        if self.axis is None:
            return profile.axis_names
        try:
            profile.axis(self.axis)
        except ValueError as error:
            raise SolveError("axis", str(error)) from None
        return (self.axis,)


class SolveError(ValueError):
    """A request that cannot be solved; ``field`` names the request field at fault."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field


def crane_grid(crane: CraneParams, grid: Sequence[float] | None) -> tuple[float, ...]:
    """The grid to solve: the given one inside the crane's range, or the default over it."""
    if grid is None:
        points = np.linspace(crane.l1_min, crane.l1_max, DEFAULT_GRID_POINTS)
        return tuple(round(float(x), 6) for x in points)
    for l1 in grid:
        try:
            crane.check_rope_length(l1)
        except ValueError as error:
            raise SolveError("grid", str(error)) from None
    return tuple(float(x) for x in grid)


@dataclass(frozen=True)
class SolvedTables:
    """Table JSON by profile location; None = remove the table (see ``solve_tables``)."""

    tables: dict[str, dict[str, Any] | None]
    notes: list[str]


def solve_tables(
    profile: Profile,
    request: SolveRequest,
    say: Progress = lambda _text: None,
    on_table: Callable[[str], None] = lambda _location: None,
) -> SolvedTables:
    """Solve, check and stamp the requested tables.

    ``on_table(location)`` is called as each table is done (a job's progress). The paper's
    relation only serves the comparison: where it cannot give a table that is feasible
    between its grid points (its relation has no solution for some (l_v, t_alpha)), its
    old table is removed with a note instead of failing the solve, since a table solved
    for another crane would block every later change. An `erl` table that misses its
    target fails the solve (TableCheckFailed).
    """
    solved: dict[str, dict[str, Any] | None] = {}
    notes: list[str] = []
    for axis, payload in payloads_to_solve(profile, request):
        _solve_payload(profile, request, axis, payload, solved, notes, say, on_table)
    return SolvedTables(solved, notes)


def payloads_to_solve(profile: Profile, request: SolveRequest) -> list[tuple[AxisName, Payload]]:
    """Every (axis, payload) the request asks for; SolveError naming the field otherwise."""
    ids = profile.payload_ids if request.payload_id is None else (request.payload_id,)
    found: list[tuple[AxisName, Payload]] = []
    for axis in request.axes(profile):
        for payload_id in ids:
            payload = profile.payload(payload_id, axis)
            if payload is None:
                known = ", ".join(str(i) for i in profile.payload_ids)
                raise SolveError("payload_id", f"no payload {payload_id} (known: {known})")
            crane_grid(payload.crane, request.grid)
            found.append((axis, payload))
    return found


def _solve_payload(
    profile: Profile,
    request: SolveRequest,
    axis: AxisName,
    payload: Payload,
    solved: dict[str, dict[str, Any] | None],
    notes: list[str],
    say: Progress,
    on_table: Callable[[str], None],
) -> None:
    grid = crane_grid(payload.crane, request.grid)
    plane = f" {axis}" if len(profile.axis_names) > 1 else ""
    tag = f"payload {payload.id} ({payload.name}){plane}"

    def tagged(text: str) -> None:
        say(f"{tag} {text}")

    for relation in request.relations:
        settings = TableSolveSettings(
            relation=relation,
            fitness=request.fitness,
            seed=request.seed,
            target_ratio=request.target_ratio,
        )
        location = f"{payload.location}{TABLE_KEY[relation]}"
        try:
            table = solve_checked_table(
                payload.crane,
                payload.id,
                grid,
                settings,
                say=tagged,
            )
        except TableCheckFailed as error:
            if relation == "exact":
                raise
            solved[location] = None
            removed = ", the old one removed" if payload.table(TABLE_KEY[relation]) else ""
            notes.append(f"{location}: not written{removed}: {error}")
        else:
            solved[location] = table.model_dump(mode="json", exclude_none=True)
        on_table(location)
    if request.wants_robust(profile, axis):
        location = f"{payload.location}robust"
        robust = solve_checked_robust(
            payload.crane,
            payload.id,
            grid,
            profile.axis(axis).shaping.robust,
            say=tagged,
        )
        solved[location] = robust.model_dump(mode="json", exclude_none=True)
        on_table(location)
    if request.wants_optimal(profile, axis):
        location = f"{payload.location}optimal"
        optimal = solve_checked_optimal(payload.crane, payload.id, grid, say=tagged)
        solved[location] = optimal.model_dump(mode="json", exclude_none=True)
        on_table(location)
