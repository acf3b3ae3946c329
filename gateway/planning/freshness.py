"""Refuse a table whose crane or payload has changed since it was solved.

Checked when a profile is loaded to run, plan or compare, and on every configuration
change, so the control cycle never plans with a table solved for another beam. The
message is one line: which table, which parameter changed, and the way out (solve again).
`erl solve` itself does not ask: it is the way out.
"""

from __future__ import annotations

from gateway.payloads import Payload
from gateway.physics.erl_table import ErlTable
from gateway.physics.provenance import changed_field, shape_change, shape_key
from gateway.physics.robust_spec import RobustSpec
from gateway.physics.robust_table import RobustTable
from gateway.profiles import Profile, ProfileError

SOLVE_HINT = "solve again: crane-gateway erl solve (REST: POST /api/v1/erl/solve)"


class StaleTable(ProfileError):
    """A table no longer matches the crane or payload it serves."""

    def __init__(self, location: str, message: str) -> None:
        super().__init__(f"{location}: {message}")
        self.location = location


def table_problem(payload: Payload, key: str, robust_spec: RobustSpec | None = None) -> str | None:
    """Why payload's table ``key`` cannot serve it, or None (also None: no such table).

    A robust table must also have been solved for the profile's ``robust_spec``.
    """
    table = payload.table(key)
    if table is None or (isinstance(table, ErlTable) and table.source == "paper"):
        return None
    if isinstance(table, RobustTable) and robust_spec is not None and table.spec != robust_spec:
        return f"solved for another [shaping.robust] set: {_spec_change(table.spec, robust_spec)}"
    if table.provenance is None:
        return "no record of the crane it was solved for (an older solve)"
    if table.provenance.payload_id != payload.id:
        return f"solved for payload {table.provenance.payload_id}, serves payload {payload.id}"
    second_mode = table.second_mode if isinstance(table, ErlTable) else None
    if (reshaped := shape_change(shape_key(key, second_mode), table.provenance)) is not None:
        return reshaped
    change = changed_field(table.provenance.crane, payload.crane)
    return None if change is None else f"crane or payload changed: {change}"


def _spec_change(then: RobustSpec, now: RobustSpec) -> str:
    for name in RobustSpec.model_fields:
        if getattr(then, name) != getattr(now, name):
            return f"{name} was {getattr(then, name)}, now {getattr(now, name)}"
    return "unchanged"


def check_tables_current(profile: Profile) -> None:
    """Raise StaleTable for the first table of any payload that no longer fits."""
    for axis in profile.axis_names:
        robust_spec = profile.axis(axis).shaping.robust
        for payload in profile.all_payloads(axis):
            for key in payload.tables:
                problem = table_problem(payload, key, robust_spec)
                if problem is not None:
                    raise StaleTable(f"{payload.location}{key}", f"{problem}; {SOLVE_HINT}")
