"""The payload on the hook: which one the soft-PLC carries, and when a change happens.

A rigger unhooks one payload and hooks another only while the crane stands still: the
trolley at rest, the hoist stopped and the load calm. A change asked for at any other
moment (a scenario action, the operator API) is therefore *deferred*, not refused: it
waits, the state says what for, and it happens at the first moment the crane is at rest.
Deferring, not refusing, lets a scenario say "change the beam at t = 20 s" without timing
the end of a move to the millisecond. Asking for the payload on the hook cancels a waiting
change; an id the crane has no payload for is refused at once.

"Calm" is the DMP swing amplitude (`Plant.swing_amplitude_rad`) below
`[simulator] payload_change_max_swing_deg`. The plant has no damping: a load left swinging
by an unshaped stop keeps swinging, and a change waits for it as long as it swings, as on
a real crane whose operator cannot steady it; raise the limit for such runs.

The new payload hangs still when it is hooked (the plant starts its swing at zero), and
the PLC reports its id from then on, never the one still waiting: the gateway must plan
with the tables of the load that actually hangs on the hook.

A crane with several travel axes swings its payload in one plane per axis, each with its
own crane (``Profile.payload(pid, axis)``): a change waits until every travel drive is at
rest and the load is calm in every plane, and then hangs the new payload in all of them.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping
from typing import TYPE_CHECKING

from gateway.physics.params import CraneParams
from gateway.plc.signal_names import TROLLEY, AxisName

if TYPE_CHECKING:
    from sim_plant.plant import Plant


def no_such_payload(payload_id: int, known: Collection[int]) -> str | None:
    """Why ``payload_id`` cannot be carried, or None if the crane has that payload."""
    if payload_id in known:
        return None
    ids = ", ".join(str(i) for i in sorted(known))
    return f"no payload {payload_id} on this crane (its payloads: {ids})"


class Rigging:
    """The carried payload, a change waiting for the crane to come to rest, and the rule.

    ``planes`` maps every travel axis (the trolley first) to its plane's crane for each
    payload id; every plane has a crane for the same payloads.
    """

    def __init__(
        self,
        planes: Mapping[AxisName, Mapping[int, CraneParams]],
        carried: int,
        max_swing_deg: float,
    ) -> None:
        cranes = planes[TROLLEY]
        problem = no_such_payload(carried, cranes)
        if problem is not None:
            raise ValueError(problem)
        for axis, plane in planes.items():
            if set(plane) != set(cranes):
                raise ValueError(f"the {axis} plane must have a crane for every payload")
        self._planes = {axis: dict(plane) for axis, plane in planes.items()}
        self._max_swing_rad = math.radians(max_swing_deg)
        self.carried = carried
        self.pending: int | None = None
        #: Why the pending change has not happened yet (None while nothing waits).
        self.waiting_for: str | None = None

    @property
    def crane(self) -> CraneParams:
        """The crane with the carried payload on its hook (the trolley's plane)."""
        return self.crane_of(TROLLEY)

    def crane_of(self, axis: AxisName) -> CraneParams:
        """``axis``'s plane's crane with the carried payload."""
        return self._planes[axis][self.carried]

    def request(self, payload_id: int) -> None:
        """Ask for ``payload_id``; ValueError if the crane has no such payload."""
        problem = no_such_payload(payload_id, self._planes[TROLLEY])
        if problem is not None:
            raise ValueError(problem)
        self.pending = None if payload_id == self.carried else payload_id
        self.waiting_for = None

    def change_if_at_rest(self, planes: Mapping[AxisName, Plant], hoist_moving: bool) -> bool:
        """Hook the pending payload if the crane is at rest now (every axis's plane in
        ``planes``); True if it was hooked."""
        if self.pending is None:
            return False
        self.waiting_for = self._obstacle(planes, hoist_moving)
        if self.waiting_for is not None:
            return False
        self.carried, self.pending = self.pending, None
        for axis, plane in planes.items():
            plane.carry(self.crane_of(axis))
        return True

    def _obstacle(self, planes: Mapping[AxisName, Plant], hoist_moving: bool) -> str | None:
        for axis, plane in planes.items():
            if plane.speed_mps != 0.0:
                return f"{axis} moving at {plane.speed_mps:.3f} m/s"
        if hoist_moving:
            return "hoist moving"
        for axis, plane in planes.items():
            swing = plane.swing_amplitude_rad()
            if swing > self._max_swing_rad:
                where = "" if axis == TROLLEY else f" in the {axis} plane"
                return (
                    f"load swinging {math.degrees(swing):.2f} deg{where} "
                    f"(limit {math.degrees(self._max_swing_rad):.2f} deg)"
                )
        return None
