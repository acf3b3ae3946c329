"""The codes the PLC and the dashboard see: gateway states, faults, refusals, and their texts.

One module, below every package that uses them (``plc`` writes the state and fault-code
registers, ``control`` decides them, ``api`` and the dashboard show them), so that a code
and its text are defined once. States go to register 13 / ``Gateway.State``; faults and
refusals to register 15 / ``Gateway.FaultCode`` (and to each axis's own registers on a
two-axis profile).

Faults (1-9 and 30-59) are latched: setpoint 0 at once, and motion needs a reset and a
fresh button press. Refusals (10-29) are not latched: the gateway stays at rest and
reports why it will not start for as long as the reason lasts; 18 is reported during a
move instead, which goes on, and 20 at rest and during a move alike (the move keeps the
last valid speed reference). A PLC tells them apart by the range and by the state
register: a latched code always comes with state FAULT (5), an informational one never.
Numbers, once given, never change: PLC programs decode them. The README lists them.
"""

from __future__ import annotations

from enum import IntEnum


class GatewayState(IntEnum):
    """Gateway state codes written to the PLC (register 13 / Gateway.State)."""

    IDLE = 0
    ACCELERATING = 1
    CRUISING = 2
    DECELERATING = 3
    STOPPING = 4
    FAULT = 5
    DISABLED = 6
    SETTLING = 7  # a settle move damps the swing present at rest


class FaultCode(IntEnum):
    NONE = 0
    LINK_LOST = 1  # PLC connection closed, or no read or no write through for link_loss_s
    PLC_HEARTBEAT = 2  # PLC heartbeat unchanged for longer than the profile allows
    ESTOP = 3  # e-stop chain opened
    DRIVE_FAULT = 4  # the drive reports a fault
    DRIVE_NOT_READY = 5  # the drive dropped "ready" during a move
    CYCLE_RESTARTED = 6  # the control cycle's process died and a new one took over
    DRIVE_ENABLE_TIMEOUT = 7  # a start: the drive did not report "operation enabled" in time
    DRIVE_DISABLED = 8  # the drive left "operation enabled" during a move
    INTERNAL = 9  # the gateway could not compute or encode its outputs
    # refusals: the gateway will not start, nothing is latched
    ROPE_OUT_OF_TABLE = 10  # rope length outside the ERL table's range
    ROPE_IMPLAUSIBLE = 11  # encoder reads 0, full scale or not a number
    ROPE_JUMP = 12  # rope length changed faster than the hoist can move
    NOT_ENABLED = 13  # remote enable off
    DRIVE_NOT_READY_AT_START = 14  # drive not ready when a start was asked
    BOTH_BUTTONS = 15  # forward and reverse pressed together
    PAYLOAD_UNKNOWN = 16  # the selected payload id is not in the profile
    PAYLOAD_NO_TABLE = 17  # the selected payload has no table for the profile's method
    # reported while moving, nothing latched: the move goes on with the last good length
    ROPE_IMPLAUSIBLE_MOVING = 18  # encoder reads 0, full scale, NaN, jumps, or leaves the table
    # PLC-side controls: nothing latched
    TARGET_OUT_OF_TRAVEL = 19  # go_to_target with a target outside the travel (or none set)
    SPEED_REFERENCE_INVALID = 20  # speed reference above 1, negative or not a number
    POSITION_IMPLAUSIBLE = 21  # go_to_target while the trolley position is not a number
    # transitions from the swing estimate (``gateway.control.sway_cancel``): nothing latched
    SWAY_ESTIMATE_UNTRUSTED = 22  # the estimate is too uncertain to act on: not corrected
    SWAY_PLAN_LATE = 23  # the planner's answer came after its moment: runs as planned
    SWAY_CANCEL_INFEASIBLE = 24  # no transition within a_max (and the window) cancels it
    SETTLE_REFUSED = 25  # settle asked for while moving, without a travel window or drive
    # the drive against the plan (``gateway.control.drive_watch``): latched
    OVERSPEED = 30  # the axis ran faster than planned, beyond the band, for the band's time
    SETPOINT_CLAMPED = 31  # the computed frequency was above max_frequency_hz
    WRONG_DIRECTION = 32  # the axis moved against the planned direction
    STALL = 33  # no motion while the plan drove the axis
    # the gateway's processes (latched)
    CYCLE_STALLED = 40  # the cycle was not scheduled for longer than the PLC's watchdog time
    API_LOST = 41  # the API process died: the cycle stopped the axes (shaped), then ended
    PLC_WATCHDOG_TRIPPED = 42  # the PLC reports its watchdog on the gateway heartbeat tripped

    @property
    def latched(self) -> bool:
        """Latched faults are 1-9 and 30-59; 10-29 are informational (refusals, reports)."""
        return 0 < self.value < 10 or 30 <= self.value <= 59

    @property
    def severe(self) -> bool:
        """Worth a warning even unlatched: a sensor that failed during a move."""
        return self in (FaultCode.ROPE_IMPLAUSIBLE_MOVING, FaultCode.SPEED_REFERENCE_INVALID)


FAULT_TEXT: dict[FaultCode, str] = {
    FaultCode.NONE: "no fault",
    FaultCode.LINK_LOST: "PLC link lost",
    FaultCode.PLC_HEARTBEAT: "PLC heartbeat stale",
    FaultCode.ESTOP: "e-stop opened",
    FaultCode.DRIVE_FAULT: "drive fault",
    FaultCode.DRIVE_NOT_READY: "drive not ready during a move",
    FaultCode.CYCLE_RESTARTED: "control cycle restarted after its process died",
    FaultCode.DRIVE_ENABLE_TIMEOUT: "drive did not reach operation enabled",
    FaultCode.DRIVE_DISABLED: "drive left operation enabled during a move",
    FaultCode.INTERNAL: "gateway internal error",
    FaultCode.ROPE_OUT_OF_TABLE: "rope length outside the ERL table: start refused",
    FaultCode.ROPE_IMPLAUSIBLE: "rope length implausible (0, full scale or NaN): start refused",
    FaultCode.ROPE_JUMP: "rope length jumped faster than the hoist moves: start refused",
    FaultCode.NOT_ENABLED: "remote enable off: start refused",
    FaultCode.DRIVE_NOT_READY_AT_START: "drive not ready: start refused",
    FaultCode.BOTH_BUTTONS: "both direction buttons pressed: stop",
    FaultCode.PAYLOAD_UNKNOWN: "selected payload is not in the profile: start refused",
    FaultCode.PAYLOAD_NO_TABLE: "selected payload has no solved table: start refused",
    FaultCode.ROPE_IMPLAUSIBLE_MOVING: "rope length implausible during a move "
    "(0, full scale, NaN, jumping or outside the table): the move goes on with the last good "
    "length",
    FaultCode.TARGET_OUT_OF_TRAVEL: "target position outside the profile's travel limits "
    "(or the profile has no [positioning] limits): positioning refused",
    FaultCode.SPEED_REFERENCE_INVALID: "speed reference not within 0..1 of v_max (or not a "
    "number): start refused, a move keeps the last valid reference",
    FaultCode.POSITION_IMPLAUSIBLE: "trolley position not a number: positioning refused",
    FaultCode.SWAY_ESTIMATE_UNTRUSTED: "swing estimate too uncertain to act on (no sensor, "
    "long after the motion): the swing present is not corrected",
    FaultCode.SWAY_PLAN_LATE: "the transition planner answered too late: the transition runs "
    "as the method planned it",
    FaultCode.SWAY_CANCEL_INFEASIBLE: "no transition within a_max and the travel window "
    "cancels the swing present: the transition runs as the method planned it",
    FaultCode.SETTLE_REFUSED: "settle refused: not at rest (or the trolley still moving), "
    "not enabled, drive not ready, no rope length, or no [positioning] travel window",
    FaultCode.OVERSPEED: "axis faster than planned (beyond the band for its time): stopped",
    FaultCode.SETPOINT_CLAMPED: "computed drive frequency above max_frequency_hz: stopped",
    FaultCode.WRONG_DIRECTION: "axis moving against the planned direction: stopped",
    FaultCode.STALL: "axis not moving although the plan drives it: stopped",
    FaultCode.CYCLE_STALLED: "control cycle stalled (not scheduled) for longer than the PLC's "
    "watchdog time",
    FaultCode.API_LOST: "the gateway's API process died: the axes were stopped with the "
    "anti-sway profile and the control cycle ended",
    FaultCode.PLC_WATCHDOG_TRIPPED: "the PLC's watchdog tripped: it saw no heartbeat from "
    "the gateway",
}
