"""What the supervisor can do with each payload of a profile: its shaper, or why not.

Built once per configuration, by the gateway, before the control cycle is asked to take
it (``plan_profile``): the cycle process receives the validated profile with its plans
(``PlannedProfile``, pickled over its pipe: unpickling a pydantic model restores it without
validating it again), so it neither validates nor plans, and switching the payload at rest
is a dictionary lookup in the cycle, never a table solve or a validation. Planning a
bundled profile takes tens of milliseconds (``bench/config_change.py``), more than a 20 ms
cycle: done in the cycle process, under the lock the cycle decides with, it would delay a
cycle by that much. A payload whose method lacks a table is kept with the reason: the PLC
may still select it, and starts are then refused with PAYLOAD_NO_TABLE instead of the
profile being refused as a whole.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gateway.payloads import Payload
from gateway.planning.freshness import check_tables_current
from gateway.plc.signal_names import AxisName
from gateway.profiles import Profile, ProfileError
from gateway.shaping.methods import Shaper
from gateway.shaping.registry import TABLE_OF_METHOD, MissingTable, make_shaper

PROBE_LENGTHS = 41  # rope lengths a new configuration is planned at before it is accepted


@dataclass(frozen=True)
class PayloadPlan:
    payload: Payload
    shaper: Shaper | None
    rope_range: tuple[float, float]
    problem: str  # why starts are refused with this payload ("" when it can serve)

    @property
    def v_max(self) -> float:
        return self.payload.crane.v_max


def _rope_range(payload: Payload, method: str) -> tuple[float, float]:
    key = TABLE_OF_METHOD.get(method)
    table = None if key is None else payload.table(key)
    crane = payload.crane
    return table.range if table is not None else (crane.l1_min, crane.l1_max)


def plan_payload(payload: Payload, method: str) -> PayloadPlan:
    """The payload's shaper for ``method``; raises ProfileError if a table cannot serve."""
    rope_range = _rope_range(payload, method)
    try:
        shaper = make_shaper(method, payload.crane, **payload.tables)
    except MissingTable as error:
        return PayloadPlan(payload, None, rope_range, str(error))
    try:
        for l1 in np.linspace(*rope_range, PROBE_LENGTHS):
            shaper.transition(float(l1))
    except ValueError as error:
        key = TABLE_OF_METHOD.get(method, "shaping")
        raise ProfileError(f"{payload.location}{key}: {error}") from None
    return PayloadPlan(payload, shaper, rope_range, "")


def plan_payloads(profile: Profile, axis: AxisName = "trolley") -> dict[int, PayloadPlan]:
    """Every payload's plan on ``axis``. Raises ProfileError when the payloads cannot serve
    the axis: a table that cannot plan, or payload 0 without the table its method needs.
    Whether the tables still fit their crane is ``plan_profile``'s check.
    """
    settings = profile.axis(axis)
    method = settings.shaping.method
    plans = {p.id: plan_payload(p, method) for p in profile.all_payloads(axis)}
    if plans[0].shaper is None:
        key = TABLE_OF_METHOD.get(method, "shaping")
        raise ProfileError(f"{settings.location}{key}: {plans[0].problem}")
    return plans


CranePlans = dict[AxisName, dict[int, PayloadPlan]]


@dataclass(frozen=True)
class PlannedProfile:
    """A profile validated and planned once: what the control cycle is built from."""

    profile: Profile
    plans: CranePlans  # every axis's payload plans


def plan_profile(profile: Profile) -> PlannedProfile:
    """The profile with its plans on every axis. Raises ProfileError when it cannot serve
    its crane: StaleTable for a table solved for another crane or payload, or one of
    ``plan_payloads``'s reasons."""
    check_tables_current(profile)
    return PlannedProfile(
        profile, {axis: plan_payloads(profile, axis) for axis in profile.axis_names}
    )
