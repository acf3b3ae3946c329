"""One axis's drive against the plan: the speed it reads (and the drive's actual frequency
where the map carries it) compared with the speed the gateway planned.

The gateway shapes a profile open loop; a scaling that does not match the drive, a drive
that runs the other way or a trolley that does not move at all make the shaped profile
meaningless, and nothing else in the gateway would notice (a profile asking 176 Hz of a
50 Hz drive runs the trolley 70 % above plan with a normal report). So while an axis
moves and the PLC lets the gateway drive it (remote enable on), each reading is checked
against the recent plan, and a check that holds for its time latches its fault (the
supervisor's usual safe stop: setpoint 0, run off):

- OVERSPEED (30): the speed along the planned direction, or the drive's frequency as a
  speed, above the plan's envelope by ``OVERSPEED_BAND`` of it plus ``OVERSPEED_FLOOR`` of
  v_max, for ``OVERSPEED_S``;
- WRONG_DIRECTION (32): the speed against the planned direction beyond
  ``WRONG_DIRECTION_BAND`` of v_max, for ``WRONG_DIRECTION_S``;
- STALL (33): the plan at ``STALL_PLANNED`` of v_max or more and the speed below
  ``STALL_MEASURED`` of v_max, for ``STALL_S``.

SETPOINT_CLAMPED (31) is no comparison: the axis latches it when its setpoint had to be
clamped at max_frequency_hz (``gateway.control.scaling``), which the profile's checks
leave to a shaper that overshoots its v_max.

A drive that only lags the plan is no fault here: the envelope is the largest planned
speed over the last ``ENVELOPE_S`` (the reading lags the setpoint by the cycle, the PLC's
dead time and the drive's ramp and speed lag, about 0.1 s on the lab rig), so a drive
still faster than the plan while it decelerates, or slower while it accelerates, stays
inside; the times are several of those lags, so a coasting trolley's speed at the start of
the next move clears first. None of this is a safety function: e-stop and overspeed
protection stay in the PLC and the drive, which stop the trolley whatever the gateway does.

No I/O and no clock: the cycle's time comes in as an argument.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from gateway.codes import FaultCode
from gateway.plc.signal_names import AxisName, spell
from gateway.plc.signals import AxisInputs
from gateway.profiles import InverterConfig, Profile

ENVELOPE_S = 0.5  # the plan this far back counts: the reading's lag, with room
OVERSPEED_BAND = 0.10  # of the envelope: above it is faster than planned
OVERSPEED_FLOOR = 0.02  # of v_max, on top: readings' resolution, a slow plan's noise
OVERSPEED_S = 0.2
WRONG_DIRECTION_BAND = 0.05  # of v_max, against the planned direction
WRONG_DIRECTION_S = 0.2
STALL_PLANNED = 0.2  # of v_max: the plan drives the axis
STALL_MEASURED = 0.02  # of v_max: below this the axis does not move
STALL_S = 0.3


def map_carries(profile: Profile, axis: AxisName, field: str) -> bool:
    """Whether the profile's PLC map reads ``axis``'s ``field`` (either transport)."""
    plc = profile.plc
    return plc is not None and spell(axis, field) in plc.link_map.signals()


@dataclass
class _Hold:
    """How long a condition has held without a break."""

    since: float | None = None

    def held(self, now: float, condition: bool, hold_s: float) -> bool:
        if not condition:
            self.since = None
            return False
        if self.since is None:
            self.since = now
        return now - self.since >= hold_s


class DriveWatch:
    """One axis's plan history and the three comparisons with what it reads."""

    def __init__(self, profile: Profile, axis: AxisName, inverter: InverterConfig) -> None:
        self.speed_carried = map_carries(profile, axis, "speed_mps")
        self.frequency_carried = map_carries(profile, axis, "drive_frequency_hz")
        self.inverter = inverter
        self._plan: deque[tuple[float, float]] = deque()  # (time, planned speed magnitude)
        self._overspeed = _Hold()
        self._wrong_direction = _Hold()
        self._stall = _Hold()

    def planned(self, now: float, speed_mps: float) -> None:
        """This cycle's planned speed magnitude (0 at rest): the envelope's history."""
        plan = self._plan
        plan.append((now, speed_mps))
        while plan and plan[0][0] < now - ENVELOPE_S:
            plan.popleft()

    def _envelope(self) -> tuple[float, float]:
        """The largest and the smallest planned speed within the envelope's time."""
        speeds = [speed for _, speed in self._plan] or [0.0]
        return max(speeds), min(speeds)

    def clear(self) -> None:
        """Nothing to compare (at rest, a fault latched, the PLC has the drive)."""
        self._overspeed.since = self._wrong_direction.since = self._stall.since = None

    def check(
        self, now: float, direction: int, v_max: float, inputs: AxisInputs
    ) -> list[FaultCode]:
        """The faults whose condition has held for its time in a move in ``direction``."""
        highest, lowest = self._envelope()
        along = direction * inputs.speed_mps if self.speed_carried else math.nan
        faster = along
        if self.frequency_carried:
            as_speed = abs(inputs.drive_frequency_hz) / self.inverter.hz_per_mps
            faster = as_speed if math.isnan(along) else max(along, as_speed)
        limit = highest * (1 + OVERSPEED_BAND) + OVERSPEED_FLOOR * v_max
        found = []
        if self._overspeed.held(now, faster > limit, OVERSPEED_S):
            found.append(FaultCode.OVERSPEED)
        against = along < -WRONG_DIRECTION_BAND * v_max
        if self._wrong_direction.held(now, against, WRONG_DIRECTION_S):
            found.append(FaultCode.WRONG_DIRECTION)
        still = lowest >= STALL_PLANNED * v_max and abs(along) < STALL_MEASURED * v_max
        if self._stall.held(now, still, STALL_S):
            found.append(FaultCode.STALL)
        return found
