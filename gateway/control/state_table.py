"""The gateway's state machine as two tables: the crane's fault latch and each axis's motion.

Every cycle the supervisor classifies what it read into one crane event and looks up
``CRANE_TABLE``; while nothing is latched, each axis then classifies its own inputs into
an axis event and looks up ``AXIS_TABLE`` (``gateway.control.axis_control``). A row names
the next state and the one action taken on the way. A pair in neither table's rows is
listed as refused: its classifier cannot produce that event in that state, and meeting it
is a bug (``RefusedTransition``, which the cycle turns into an INTERNAL fault).

A row marked ``then`` is a completion: the axis's cycle goes on under the next mode's
rules (a move that came to rest takes a press in the same cycle, as a held start given up
does). Every such row leads to REST, and no REST row is one, so a cycle takes at most two.

What the tables leave to the actions, because no state changes with it: the refusal an
axis reports at rest, the speed reference a move follows, the shaped steps' timing.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum


class CraneState(Enum):
    NORMAL = "nothing latched: the axes run their own tables"
    LATCHED = "a fault is latched: every axis at rest, setpoint 0, run off"


class CraneEvent(Enum):
    CAUSE = "a fault cause is present (the link lost counts), or latched from outside"
    NO_LINK_YET = "no reading, and the link has never been up since start-up"
    RESET = "a reset pulse is on and every cause has cleared"
    HEALTHY = "a reading without a fault cause (and no reset that could act)"


class CraneAction(Enum):
    LATCH = "latch the cause and drop what every axis was doing"
    HALT = "keep the latched fault (the first one stays) and drop every axis again"
    CLEAR = "clear the fault; a start needs a fresh press on each axis"
    REPORT_NO_LINK = "report LINK_LOST as a refusal: nothing moved, nothing to latch"
    NONE = "nothing"


class AxisMode(Enum):
    REST = "not moving (direction 0)"
    ENABLING = "a press's start held until the drive reports operation enabled"
    ENABLING_TO_TARGET = "a go-to-target start held until the drive reports it"
    MOVING = "a press's move: follows the button and the speed reference"
    POSITIONING = "a go-to-target move: decelerates in time to end on the target"
    STOPPING = "a stop runs to rest; nothing else acts"
    SETTLING = "a settle move damps the swing present at rest (planned from the estimate)"


class AxisEvent(Enum):
    FAULT = "the crane latched a fault"
    ARRIVED = "the shaped profile has come to rest"
    STOP = "software stop, both buttons, remote enable lost, go_to_target released"
    RELEASED = "the button (or go_to_target) that started the move is no longer held"
    HELD = "it is still held"
    DRIVE_ENABLED = "the drive reports operation enabled for the held start"
    PRESS = "a start by button, the drive ready to follow at once"
    PRESS_AWAIT_DRIVE = "a start by button, the drive not yet enabled"
    GO = "go_to_target's rising edge, a move needed, the drive ready to follow"
    GO_AWAIT_DRIVE = "go_to_target's rising edge, the drive not yet enabled"
    SETTLE = "a settle request at rest, with swing to damp and an estimate to trust"
    REFUSED = "a start asked for and refused (the refusal is reported)"
    NOTHING = "nothing asked, or nothing that may act now"


class AxisAction(Enum):
    HALT = "drop everything at once: setpoint 0, run off, disarm"
    END_MOVE = "forget the move that ended"
    STOP = "decelerate with the shaped profile; a new start needs a fresh press"
    DECELERATE = "decelerate with the shaped profile (the button may take it up again)"
    FOLLOW_REFERENCE = "cruise at v_max times the speed reference; changes wait their turn"
    DECELERATE_IN_TIME = "schedule the decelerating step that ends the move on the target"
    START = "the shaped step to the cruise speed, now"
    HOLD_START = "run on, setpoint 0: the step waits for the drive"
    GO = "the shaped point-to-point move, now"
    HOLD_GO = "run on, setpoint 0: the move waits for the drive"
    BEGIN = "the held start's step begins (its time zero is now)"
    BEGIN_GO = "the held move begins (its time zero is now)"
    GIVE_UP = "drop the held start: nothing moved yet"
    GIVE_UP_STOPPED = "drop the held start; a new start needs a fresh press"
    SETTLE = "ask the planner for the settle move; run on, setpoint 0 until it takes over"
    REPORT = "report why the start was refused"
    NONE = "nothing"


@dataclass(frozen=True)
class CraneRow:
    next: CraneState
    action: CraneAction


@dataclass(frozen=True)
class AxisRow:
    next: AxisMode
    action: AxisAction
    then: bool = False  # the cycle goes on under the next mode's rules


@dataclass(frozen=True)
class CraneTransition:
    """A crane row taken: from ``state`` on ``event`` to ``next``."""

    state: CraneState
    event: CraneEvent
    next: CraneState


@dataclass(frozen=True)
class AxisTransition:
    """An axis row taken: from ``mode`` on ``event`` to ``next``."""

    mode: AxisMode
    event: AxisEvent
    next: AxisMode


class RefusedTransition(RuntimeError):
    """A classifier produced an event its state refuses: a bug, never an input."""


_N, _L = CraneState.NORMAL, CraneState.LATCHED

CRANE_TABLE: dict[tuple[CraneState, CraneEvent], CraneRow] = {
    (_N, CraneEvent.CAUSE): CraneRow(_L, CraneAction.LATCH),
    (_L, CraneEvent.CAUSE): CraneRow(_L, CraneAction.HALT),
    (_N, CraneEvent.NO_LINK_YET): CraneRow(_N, CraneAction.REPORT_NO_LINK),
    (_L, CraneEvent.NO_LINK_YET): CraneRow(_L, CraneAction.REPORT_NO_LINK),
    (_L, CraneEvent.RESET): CraneRow(_N, CraneAction.CLEAR),
    (_N, CraneEvent.HEALTHY): CraneRow(_N, CraneAction.NONE),
    (_L, CraneEvent.HEALTHY): CraneRow(_L, CraneAction.NONE),
}

CRANE_REFUSED: frozenset[tuple[CraneState, CraneEvent]] = frozenset(
    {(_N, CraneEvent.RESET)}  # a reset with nothing latched is classified HEALTHY
)

_E = AxisEvent
_A = AxisAction
REST, ENABLING, ENABLING_TO_TARGET = AxisMode.REST, AxisMode.ENABLING, AxisMode.ENABLING_TO_TARGET
MOVING, POSITIONING, STOPPING = AxisMode.MOVING, AxisMode.POSITIONING, AxisMode.STOPPING
SETTLING = AxisMode.SETTLING

AXIS_TABLE: dict[tuple[AxisMode, AxisEvent], AxisRow] = {
    # a latched fault, from every mode
    **{(mode, _E.FAULT): AxisRow(REST, _A.HALT) for mode in AxisMode},
    # at rest
    (REST, _E.NOTHING): AxisRow(REST, _A.NONE),
    (REST, _E.REFUSED): AxisRow(REST, _A.REPORT),
    (REST, _E.PRESS): AxisRow(MOVING, _A.START),
    (REST, _E.PRESS_AWAIT_DRIVE): AxisRow(ENABLING, _A.HOLD_START),
    (REST, _E.GO): AxisRow(POSITIONING, _A.GO),
    (REST, _E.GO_AWAIT_DRIVE): AxisRow(ENABLING_TO_TARGET, _A.HOLD_GO),
    (REST, _E.SETTLE): AxisRow(SETTLING, _A.SETTLE),
    # a start waiting for the drive
    (ENABLING, _E.STOP): AxisRow(REST, _A.GIVE_UP_STOPPED, then=True),
    (ENABLING, _E.RELEASED): AxisRow(REST, _A.GIVE_UP, then=True),
    (ENABLING, _E.HELD): AxisRow(ENABLING, _A.NONE),
    (ENABLING, _E.DRIVE_ENABLED): AxisRow(MOVING, _A.BEGIN),
    (ENABLING_TO_TARGET, _E.STOP): AxisRow(REST, _A.GIVE_UP_STOPPED, then=True),
    (ENABLING_TO_TARGET, _E.RELEASED): AxisRow(REST, _A.GIVE_UP, then=True),
    (ENABLING_TO_TARGET, _E.HELD): AxisRow(ENABLING_TO_TARGET, _A.NONE),
    (ENABLING_TO_TARGET, _E.DRIVE_ENABLED): AxisRow(POSITIONING, _A.BEGIN_GO),
    # a press's move
    (MOVING, _E.ARRIVED): AxisRow(REST, _A.END_MOVE, then=True),
    (MOVING, _E.STOP): AxisRow(STOPPING, _A.STOP),
    (MOVING, _E.RELEASED): AxisRow(MOVING, _A.DECELERATE),
    (MOVING, _E.HELD): AxisRow(MOVING, _A.FOLLOW_REFERENCE),
    # a go-to-target move
    (POSITIONING, _E.ARRIVED): AxisRow(REST, _A.END_MOVE, then=True),
    (POSITIONING, _E.STOP): AxisRow(STOPPING, _A.STOP),
    (POSITIONING, _E.HELD): AxisRow(POSITIONING, _A.DECELERATE_IN_TIME),
    # a stop
    (STOPPING, _E.ARRIVED): AxisRow(REST, _A.END_MOVE, then=True),
    (STOPPING, _E.STOP): AxisRow(STOPPING, _A.STOP),
    (STOPPING, _E.NOTHING): AxisRow(STOPPING, _A.NONE),
    # a settle move
    (SETTLING, _E.ARRIVED): AxisRow(REST, _A.END_MOVE, then=True),
    (SETTLING, _E.STOP): AxisRow(STOPPING, _A.STOP),
    (SETTLING, _E.NOTHING): AxisRow(SETTLING, _A.NONE),
}

_STARTS = (_E.PRESS, _E.PRESS_AWAIT_DRIVE, _E.GO, _E.GO_AWAIT_DRIVE, _E.SETTLE, _E.REFUSED)
_MOTION = (_E.ARRIVED, _E.STOP, _E.RELEASED, _E.HELD, _E.DRIVE_ENABLED)

# What each mode's classifier never yields: starts are classified at rest only; a held
# start has not moved, so it cannot arrive; "released" during a go-to-target move is a
# stop, and a stop or a settle move has nothing to release or hold (a press stops it).
AXIS_REFUSED: frozenset[tuple[AxisMode, AxisEvent]] = frozenset(
    {(REST, event) for event in _MOTION}
    | {(mode, event) for mode in (ENABLING, ENABLING_TO_TARGET) for event in _STARTS}
    | {(ENABLING, _E.ARRIVED), (ENABLING, _E.NOTHING)}
    | {(ENABLING_TO_TARGET, _E.ARRIVED), (ENABLING_TO_TARGET, _E.NOTHING)}
    | {(mode, event) for mode in (MOVING, POSITIONING, STOPPING, SETTLING) for event in _STARTS}
    | {(mode, _E.DRIVE_ENABLED) for mode in (MOVING, POSITIONING, STOPPING, SETTLING)}
    | {(SETTLING, _E.RELEASED), (SETTLING, _E.HELD)}
    | {(MOVING, _E.NOTHING), (POSITIONING, _E.NOTHING), (POSITIONING, _E.RELEASED)}
    | {(STOPPING, _E.RELEASED), (STOPPING, _E.HELD)}
)


def crane_row(state: CraneState, event: CraneEvent) -> CraneRow:
    row = CRANE_TABLE.get((state, event))
    if row is None:
        raise RefusedTransition(f"crane: {event.name} in {state.name}")
    return row


def axis_row(mode: AxisMode, event: AxisEvent) -> AxisRow:
    row = AXIS_TABLE.get((mode, event))
    if row is None:
        raise RefusedTransition(f"axis: {event.name} in {mode.name}")
    return row
