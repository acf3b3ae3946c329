"""The supervisor: the gateway's state machine, interlocks and faults. No I/O here.

One call per cycle with what the PLC sent (or None when the link failed) returns what to
write back. The rules are the ones a crane engineer expects:

- no motion without remote enable and a healthy e-stop; an e-stop opening, a drive fault,
  a stale PLC heartbeat or a lost link latch a fault: setpoint 0 and run off at once (the
  drive's own ramp and the hard-wired safety chain do the stopping); a link that has not
  come up yet since start-up is reported, not latched, and not even reported while its
  first connection attempt is still under way (``link_pending``);
- the latching causes a reading shows are kept beside the latched fault, each with the
  cycle it was first seen in (``present``, ``gateway.control.present_causes``), written
  to the PLC as a bit mask; a reset whose pulse ends with one still there leaves the
  fault latched and is counted (``resets_blocked``);
- after a fault, motion needs a reset (which also pulses the fault-reset bit to the PLC)
  and a fresh button press: the buttons must be seen released first;
- direction changes only from rest; both buttons at once = stop;
- a rope length that is impossible (outside the ERL table, 0, full scale, not a number, or
  jumping faster than the hoist can move) refuses a start and is reported; a transition
  uses the rope length at its own start, or, where the profile lets the hoist move during
  transitions, the length predicted for its middle from the measured hoist speed;
- an implausible reading during a move (0, full scale, not a number, jumping, or outside
  the table, as a reading that stepped there stays) does not stop it: it is reported
  (ROPE_IMPLAUSIBLE_MOVING, for as long as it lasts) and the transitions the move still
  needs, the stop above all, are shaped for the last good length;
- a software stop, a released button and a lost remote enable all decelerate with the
  anti-sway profile, never with a jerk;
- when the API process that supervises the cycle dies (``lose_api``), every moving axis
  stops with that same profile, nothing starts, and API_LOST is latched once all are at
  rest (or the planned stop overran by ``API_LOST_MARGIN_S``); ``ended`` then tells the
  cycle to end;
- the PLC's fault-reset request acts on its rising edge exactly like the REST reset;
- the anti-sway bypass (a plain ramp at a_max) and the payload are switched only at rest:
  a change during a move waits for it;
- the speed reference (fraction of v_max, 0 = full) caps every start, and each change
  during a move is a shaped step of its own, taken once the running steps have ended (a
  release or a stop acts at once); a reference above 1, negative or not a number
  is refused (reported, a start refused, a move keeps the last valid one);
- go_to_target's rising edge starts a shaped point-to-point move to the target (a target
  outside the profile's travel is refused); releasing it stops with the shaped profile.
  Buttons and reference changes do not act during it. Rising edges count only between two
  readings: the first reading after start-up or a lost link never starts anything;
- where the map carries the drive's "operation enabled", a start sets run with setpoint 0
  and the profile begins only once the drive reports it (`drive_enable`);
- while an axis moves under remote enable, the speed it reads (and the drive frequency,
  where mapped) is compared with its plan: overspeed, a clamped setpoint, the wrong
  direction and a stall latch their own faults (30-33, ``gateway.control.drive_watch``);
- on a crane of several axes (trolley, bridge ...) each axis runs these rules on its own buttons,
  drive and tables (``gateway.control.axis_control``), and both may move at once; the
  e-stop, remote enable, both heartbeats, the link, the reset, the rope length and the
  payload are shared; a latched fault stops every axis and names the axis it came from
  (none for a shared cause); the hoist is inhibited while any axis is in transition.

The rules are two tables (``gateway.control.state_table``): the crane's fault latch, taken
here once per cycle, and each axis's motion, taken by its controller while nothing is
latched. Several causes in one reading latch the one first in
``gateway.control.fault_priority.FAULT_PRIORITY``; a latched fault stays until a reset.

Time is the cycle's scheduled time (seconds, monotonic), so a replay gives the same answer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from gateway.codes import FAULT_TEXT, FaultCode, GatewayState
from gateway.control.axis_control import AxisController, Shared
from gateway.control.drive_enable import DriveEnableGate
from gateway.control.drive_watch import DriveWatch
from gateway.control.fault_priority import winning_cause
from gateway.control.payload_plans import CranePlans, PayloadPlan, plan_profile
from gateway.control.present_causes import PresentCause, PresentTracker
from gateway.control.state_table import (
    CraneAction,
    CraneEvent,
    CraneState,
    CraneTransition,
    crane_row,
)
from gateway.control.sway_cancel import SwayEstimate
from gateway.control.sway_observer import SwayObserver
from gateway.control.sway_state import SwayState
from gateway.control.transition_planner import InlinePlanner, TransitionPlanner
from gateway.physics.params import CraneParams
from gateway.plc.signal_names import TROLLEY, AxisName
from gateway.plc.signals import AxisInputs, AxisOutputs, PlcInputs, PlcOutputs
from gateway.profiles import Profile
from gateway.shaping.hoist_prediction import HoistSpeedEstimator

RESET_PULSE_S = 0.2  # fault-reset bit held this long so a scanning PLC sees it
# Once the API process is gone, the stop it leaves is planned: it ends when its last
# shaped step does. This margin on top bounds a stop that does not end as planned (a
# drive that never reports enabled, say): API_LOST is then latched, setpoint 0 at once.
API_LOST_MARGIN_S = 2.0
JUMP_HOLD_OFF_S = 0.5  # after an encoder jump, starts stay refused this long


class AxisStatus(BaseModel):
    """What one axis did in the last cycle (telemetry, REST)."""

    model_config = ConfigDict(frozen=True)

    state: GatewayState
    fault: FaultCode = Field(description="the latched fault if it is shared or this axis's")
    refusal: FaultCode
    refusal_text: str
    direction: int
    setpoint_mps: float  # signed
    target_mps: float  # signed
    rope_length_used_m: float | None
    method: str
    bypass: bool
    speed_reference: float
    positioning: bool
    target_position_m: float | None
    v_max_mps: float = Field(description="the cruise speed of the payload on this axis")
    sway: SwayState = Field(
        default_factory=SwayState, description="the sway observer's estimate of this plane"
    )


class SupervisorStatus(BaseModel):
    """What the supervisor decided in its last cycle (telemetry, REST).

    The top-level motion fields are the trolley's (every one-axis client reads them);
    ``axes`` has every axis, the trolley included.
    """

    model_config = ConfigDict(frozen=True)

    state: GatewayState
    fault: FaultCode
    fault_text: str
    fault_axis: AxisName | None = Field(
        default=None, description="the axis the latched fault came from; null: shared or none"
    )
    refusal: FaultCode
    refusal_text: str
    direction: int
    setpoint_mps: float  # signed
    target_mps: float  # signed
    rope_length_m: float | None = Field(
        description="as the PLC last reported it; null before the first read, or when not a number"
    )
    rope_length_used_m: float | None
    method: str
    plc_heartbeat_age_s: float
    payload_id: int = Field(description="the payload the gateway plans for")
    payload_name: str = Field(description="its name ('' when the profile has no such payload)")
    payload_requested: int = Field(description="what the PLC (or REST) selects; taken at rest")
    bypass: bool = Field(default=False, description="anti-sway bypass in effect (plain ramp)")
    speed_reference: float = Field(default=1.0, description="fraction of v_max in effect")
    positioning: bool = Field(default=False, description="a go-to-target move is running")
    target_position_m: float | None = Field(
        default=None, description="the positioning target in effect; null when not positioning"
    )
    axes: dict[AxisName, AxisStatus] = Field(default_factory=dict, description="every axis")
    present: tuple[PresentCause, ...] = Field(
        default=(),
        description="the latching causes present in this cycle (the latched fault aside): "
        "each with its code, the axes it is on and since when",
    )
    resets_blocked: int = Field(
        default=0,
        description="resets (REST or the PLC's) whose pulse ended with the fault still "
        "latched because a cause was present: counted since the cycle process started",
    )


# The one-axis view: the trolley's status at the top level, for one-axis clients.
ONE_AXIS_STATUS = (
    "state",
    "refusal",
    "refusal_text",
    "direction",
    "setpoint_mps",
    "target_mps",
    "rope_length_used_m",
    "method",
    "bypass",
    "speed_reference",
    "positioning",
    "target_position_m",
)


def crane_status(axes: dict[AxisName, AxisStatus], **crane: Any) -> SupervisorStatus:
    """The status of a crane whose axes are ``axes`` (``crane``: its own fields), with the
    trolley's in the one-axis view."""
    trolley = axes[TROLLEY]
    view = {name: getattr(trolley, name) for name in ONE_AXIS_STATUS}
    return SupervisorStatus(axes=axes, **view, **crane)


@dataclass
class _Rope:
    """Rope-length plausibility across cycles."""

    last_value: float | None = None
    last_time: float = 0.0
    jump_until: float = -math.inf


class Supervisor:
    """State machine for one crane; see the module docstring."""

    def __init__(
        self,
        profile: Profile,
        rope_full_scale_m: float = math.inf,
        payload_from_plc: bool = False,
        plans: CranePlans | None = None,
        planner: TransitionPlanner | None = None,
    ) -> None:
        """``plans``: the profile's, as ``plan_profile`` built them (None: planned here);
        ``planner``: where transitions from the swing estimate are solved (None: inline,
        as in virtual time; the cycle process passes its worker process)."""
        self.planner: TransitionPlanner = planner if planner is not None else InlinePlanner()
        self.settle_requested = False  # REST asked for a settle: taken at the next cycle
        self._settle_edge = False
        self.payload_from_plc = payload_from_plc
        self.payload_id = 0
        self.payload_requested = 0
        self._previous: PlcInputs | None = None  # last reading, for rising edges
        self._previous_views: dict[AxisName, AxisInputs] | None = None  # its axes' parts
        # the crane rows taken since this cycle began (a latch outside it adds its own)
        self.crane_transitions: list[CraneTransition] = []
        self.axes: dict[AxisName, AxisController] = {}
        self.observers: dict[AxisName, SwayObserver] = {}
        # each axis's signed setpoint as the last cycle began (time, m/s): the setpoint's
        # acceleration, for an observer whose map carries neither speed nor frequency
        self._setpoints: dict[AxisName, tuple[float, float]] = {}
        self._configure(profile, rope_full_scale_m, plans)
        self.fault = FaultCode.NONE
        self.fault_axis: AxisName | None = None
        self.fault_detail = ""
        self.heartbeat = 0
        self._rope = _Rope()
        self._hoist_speed = HoistSpeedEstimator()
        self._stop_requested = False
        self._reset_requested = False
        self._reset_until = -math.inf
        self._reset_pending = False  # a reset pulse runs: judge it when it ends
        self.resets_blocked = 0
        self.causes = PresentTracker()
        self._plc_heartbeat: int | None = None
        self._plc_heartbeat_changed = 0.0
        self._ever_connected = False
        self.link_pending = False
        """The link's first connection attempt has not ended (set by the cycle): no reading
        yet is no failure yet, and reports nothing."""
        self._api_lost = False
        self._api_lost_deadline: float | None = None
        self.ended = False
        """The API process is gone and every axis is at rest: the cycle's work is done."""
        self.status = self._status(0.0, None)

    def _configure(
        self, profile: Profile, rope_full_scale_m: float, plans: CranePlans | None
    ) -> None:
        if plans is None:
            plans = plan_profile(profile).plans  # may raise
        previous = self.axes
        self.profile = profile
        self.rope_full_scale_m = rope_full_scale_m
        self.axes = {
            axis: AxisController(
                profile.axis(axis),
                profile.control,
                plans[axis],
                DriveEnableGate(profile, axis),
                DriveWatch(profile, axis, profile.axis(axis).inverter),
                self.payload_id,
                self.planner,
                previous[axis].bypass if axis in previous else False,
            )
            for axis in profile.axis_names
        }
        for axis, controller in self.axes.items():
            if axis in previous:
                controller.armed = previous[axis].armed
        self._configure_observers(profile)

    def _configure_observers(self, profile: Profile) -> None:
        """Each axis's observer. One whose crane and motion signal stay is kept (with the
        profile's model accuracy), so a change of profile at rest does not forget a swing
        still going on."""
        previous = self.observers
        self.observers = {}
        for name, controller in self.axes.items():
            fresh = SwayObserver.for_axis(profile, name, _axis_crane(controller))
            kept = previous.get(name)
            if kept is not None and (kept.crane, kept.source) == (fresh.crane, fresh.source):
                kept.retune(profile.observer)
                fresh = kept
            self.observers[name] = fresh

    def axis(self, name: AxisName) -> AxisController:
        return self.axes[name]

    @property
    def trolley(self) -> AxisController:
        return self.axes["trolley"]

    @property
    def plans(self) -> dict[int, PayloadPlan]:
        """The trolley's payload plans (every payload has one per axis)."""
        return self.trolley.plans

    @property
    def active_plan(self) -> PayloadPlan | None:
        return self.trolley.active_plan

    def reconfigure(
        self,
        profile: Profile,
        rope_full_scale_m: float = math.inf,
        plans: CranePlans | None = None,
    ) -> None:
        """Take a new profile (and its ``plans``, None: planned here) at rest; latched
        faults and button arming carry over."""
        if self.moving:
            raise RuntimeError("reconfigure only at rest")
        self._configure(profile, rope_full_scale_m, plans)

    # -- requests from outside the cycle (REST); consumed at the next cycle ------------------

    def request_stop(self) -> None:
        self._stop_requested = True

    def request_reset(self) -> None:
        self._reset_requested = True

    def request_settle(self, now: float) -> None:
        """Damp the swing present at rest (REST's settle; the PLC's is ``settle_request``).
        ``now``: when it was asked, on the cycle's clock."""
        self.settle_requested = True

    def request_payload(self, payload_id: int) -> None:
        """Select the payload from REST (profiles whose PLC map carries no payload id)."""
        self.payload_requested = payload_id

    def lose_api(self) -> None:
        """The API process died: stop as a REST stop would, for good, then end (see the
        module docstring)."""
        self._api_lost = True

    @property
    def moving(self) -> bool:
        return any(axis.moving for axis in self.axes.values())

    # -- the cycle ------------------------------------------------------------------------------

    @property
    def crane_state(self) -> CraneState:
        return CraneState.LATCHED if self.fault is not FaultCode.NONE else CraneState.NORMAL

    def step(self, now: float, inputs: PlcInputs | None) -> PlcOutputs:
        """Decide this cycle's outputs from the PLC's inputs (None: the read failed)."""
        self.heartbeat = (self.heartbeat + 1) & 0xFFFF
        self.crane_transitions = []
        for axis in self.axes.values():
            axis.transitions = []
        previous, self._previous = self._previous, inputs
        self._note_reset(now, previous, inputs)
        if inputs is None:
            return self._no_reading(now)
        self._ever_connected = True
        self._take_at_rest(inputs)
        views = self._views(inputs)
        previous_views, self._previous_views = self._previous_views, views
        event, cause, where = self._crane_event(now, inputs, views)
        shared = self._shared(now, inputs)
        self._take(event, cause, where)
        self._judge_reset(now)
        # before the axes: a transition planned this cycle starts from this reading's swing
        self._observe(now, views, shared.rope_length_m if shared.rope_plausible else math.nan)
        if self.crane_state is CraneState.LATCHED:
            for name, axis in self.axes.items():
                axis.idle_step(now, views[name])
        else:
            self._operate(now, views, previous_views, shared)
        self._end_without_api(now)
        return self._outputs(now, inputs)

    def _observe(self, now: float, views: dict[AxisName, AxisInputs] | None, l1: float) -> None:
        """Every axis's observer, every cycle, in every mode (faults, bypass, hoisting
        included): the swing goes on whatever the gateway does."""
        for name, axis in self.axes.items():
            # the setpoint written last cycle, in effect since: its change is what took effect
            setpoint = axis.speed_mps * (axis.direction or 1)
            t_last, before = self._setpoints.get(name, (now, setpoint))
            dt = now - t_last
            accel = (setpoint - before) / dt if dt > 0.0 else 0.0
            self._setpoints[name] = (now, setpoint)
            self.observers[name].update(now, None if views is None else views[name], l1, accel)

    def _note_reset(self, now: float, previous: PlcInputs | None, inputs: PlcInputs | None) -> None:
        """A reset asked for (REST, or the pendant's rising edge) starts the reset pulse;
        the fault clears within it once every cause has."""
        if inputs is not None and previous is not None:
            edge = inputs.fault_reset_request and not previous.fault_reset_request
            self._reset_requested = self._reset_requested or edge
        self._settle_edge = (
            inputs is not None
            and inputs.settle_request
            and not (previous is not None and previous.settle_request)
        )
        if self._reset_requested:
            self._reset_requested = False
            self._reset_until = now + RESET_PULSE_S
            self._reset_pending = self.fault is not FaultCode.NONE

    def _judge_reset(self, now: float) -> None:
        """A reset pulse that ended with the fault still latched and a cause present could
        not clear: counted, so the API process says which cause stood in its way."""
        if not self._reset_pending or now < self._reset_until:
            return
        self._reset_pending = False
        if self.fault is not FaultCode.NONE and self.causes.mask:
            self.resets_blocked += 1

    def _views(self, inputs: PlcInputs) -> dict[AxisName, AxisInputs]:
        """Each axis's part of the reading: the one place the supervisor splits it."""
        return {name: inputs.axes[name] for name in self.axes}

    def _no_reading(self, now: float) -> PlcOutputs:
        """No reading: a lost link is a fault once the link has been up, a report before."""
        event = CraneEvent.CAUSE if self._ever_connected else CraneEvent.NO_LINK_YET
        self.causes.update(now, [(FaultCode.LINK_LOST, None)] if self._ever_connected else [])
        self._take(event, FaultCode.LINK_LOST, None)
        self._judge_reset(now)
        for axis in self.axes.values():
            axis.idle_step(now, None)
        self._plc_heartbeat = None
        self._rope.last_value = None
        self._previous_views = None
        self._observe(now, None, math.nan)
        self._end_without_api(now)
        return self._outputs(now, None)

    def _take_at_rest(self, inputs: PlcInputs) -> None:
        """The payload and each axis's anti-sway bypass: switched only at rest."""
        if self.payload_from_plc:
            self.payload_requested = inputs.payload_id
        if not self.moving and self.payload_requested != self.payload_id:
            self.payload_id = self.payload_requested
            for name, axis in self.axes.items():
                axis.select_payload(self.payload_id)
                self.observers[name].carry(_axis_crane(axis))
        for axis in self.axes.values():
            if not axis.moving:
                axis.take_bypass(inputs.anti_sway_bypass)

    def _operate(
        self,
        now: float,
        views: dict[AxisName, AxisInputs],
        previous: dict[AxisName, AxisInputs] | None,
        shared: Shared,
    ) -> None:
        """Nothing latched: each axis runs its own table on its own reading."""
        answers = tuple(self.planner.poll())
        try:
            for name, axis in self.axes.items():
                went = previous is not None and previous[name].go_to_target
                edge = previous is not None and views[name].go_to_target and not went
                axis.step(now, views[name], edge, shared, self._estimate(name), answers)
        except ValueError as error:  # e.g. a table that cannot serve this rope length
            self.fail_internal(str(error))
        self._stop_requested = False
        self.settle_requested = False

    def _estimate(self, name: AxisName) -> SwayEstimate | None:
        """The observer's estimate where it has a model of the plane (a rope length)."""
        estimate = self.observers[name].estimate
        if estimate.plant is None:
            return None
        return SwayEstimate(estimate.modal, estimate.plant, estimate.trusted)

    def _end_without_api(self, now: float) -> None:
        """After the API process died: API_LOST once every axis is at rest (the stop this
        cycle commanded included) or the stop overran its plan; then ``ended``."""
        if not self._api_lost or self.ended:
            return
        if self._api_lost_deadline is None:
            ends = [axis.online.end_of_transitions() for axis in self.axes.values()]
            self._api_lost_deadline = max([now, *ends]) + API_LOST_MARGIN_S
        overran = now > self._api_lost_deadline
        if self.moving and not overran:
            return
        detail = "the planned stop overran: setpoint 0" if self.moving else "at rest"
        self.latch(FaultCode.API_LOST, detail)
        self.ended = True

    def latch(self, cause: FaultCode, detail: str = "") -> None:
        """Latch a fault found outside the cycle's inputs (a restarted cycle process): run
        off, setpoint 0, and motion needs a reset and a fresh press, like any fault. The
        detail is kept only if this cause is the one latched (the first one stays)."""
        self._take(CraneEvent.CAUSE, cause, None, detail)

    def fail_internal(self, detail: str) -> None:
        """Latch INTERNAL: the gateway could not compute a safe setpoint."""
        self.latch(FaultCode.INTERNAL, detail)

    def safe_outputs(self) -> PlcOutputs:
        """Run off, setpoint 0, state FAULT on every axis: what to write when the cycle
        itself must stop."""
        fault = self.fault or FaultCode.INTERNAL
        words = {
            name: AxisOutputs(
                state=int(GatewayState.FAULT),
                fault_code=int(self._axis_code(name, fault, FaultCode.NONE)),
            )
            for name in self.axes
        }
        return self._plc_outputs(words, hoist_inhibit=False)

    def _crane_event(
        self, now: float, inputs: PlcInputs, views: dict[AxisName, AxisInputs]
    ) -> tuple[CraneEvent, FaultCode, AxisName | None]:
        """This reading's crane event: a cause (the one ``FAULT_PRIORITY`` ranks first), a
        reset that may act, or nothing."""
        if self._plc_heartbeat != inputs.plc_heartbeat:
            self._plc_heartbeat = inputs.plc_heartbeat
            self._plc_heartbeat_changed = now
        causes: list[tuple[FaultCode, AxisName | None]] = []
        if not inputs.estop_ok:
            causes.append((FaultCode.ESTOP, None))
        if inputs.plc_watchdog_tripped:
            causes.append((FaultCode.PLC_WATCHDOG_TRIPPED, None))
        if now - self._plc_heartbeat_changed > self.profile.control.plc_heartbeat_timeout_s:
            causes.append((FaultCode.PLC_HEARTBEAT, None))
        for name, axis in self.axes.items():
            found = axis.fault_causes(now, views[name], inputs.remote_enable)
            causes += [(cause, name) for cause in found]
        self.causes.update(now, causes)
        winner = winning_cause(causes)
        if winner is not None:
            return CraneEvent.CAUSE, *winner
        if self.crane_state is CraneState.LATCHED and now < self._reset_until:
            return CraneEvent.RESET, FaultCode.NONE, None
        return CraneEvent.HEALTHY, FaultCode.NONE, None

    def _take(
        self, event: CraneEvent, cause: FaultCode, where: AxisName | None, detail: str = ""
    ) -> None:
        """Take ``event``'s row of ``CRANE_TABLE``. Its next state is the fault the action
        leaves: LATCHED while one is (``crane_state``)."""
        row = crane_row(self.crane_state, event)
        self.crane_transitions.append(CraneTransition(self.crane_state, event, row.next))
        action = row.action
        if action is CraneAction.LATCH:
            self.fault, self.fault_axis, self.fault_detail = cause, where, detail
        if action in (CraneAction.LATCH, CraneAction.HALT):
            for axis in self.axes.values():
                axis.halt()
        elif action is CraneAction.CLEAR:
            self.fault, self.fault_axis, self.fault_detail = FaultCode.NONE, None, ""
            for axis in self.axes.values():
                axis.armed = False
        elif action is CraneAction.REPORT_NO_LINK:
            # not up yet: nothing to latch; before the first attempt ended, nothing to report
            code = FaultCode.NONE if self.link_pending else FaultCode.LINK_LOST
            for axis in self.axes.values():
                axis.refusal = code

    def _shared(self, now: float, inputs: PlcInputs) -> Shared:
        """The rope length's plausibility (shared by the axes: one hoist, one encoder) and
        what else every axis acts on. An implausible reading leaves the last plausible one
        in place, so that the first reading after it is still checked for a jump (an
        encoder that comes back elsewhere)."""
        l1 = inputs.rope_length_m
        rope = self._rope
        refusal = FaultCode.NONE
        if not math.isfinite(l1) or l1 <= 0.0 or l1 >= self.rope_full_scale_m:
            refusal = FaultCode.ROPE_IMPLAUSIBLE
        else:
            if rope.last_value is not None:
                allowed = self.profile.control.hoist_speed_max_mps * (now - rope.last_time)
                if abs(l1 - rope.last_value) > allowed + 0.0015:
                    rope.jump_until = now + JUMP_HOLD_OFF_S
            rope.last_value, rope.last_time = l1, now
            if now < rope.jump_until:
                refusal = FaultCode.ROPE_JUMP
            elif not self.profile.control.hoist_inhibit_during_transition:
                self._hoist_speed.update(now, l1)  # only read where hoisting may go on
        return Shared(
            rope_length_m=l1,
            rope_plausible=refusal is FaultCode.NONE,
            rope_refusal=refusal,
            hoist_speed_mps=self._hoist_speed.speed_mps,
            remote_enable=inputs.remote_enable,
            stop_requested=self._stop_requested or self._api_lost,
            settle_requested=self.settle_requested or self._settle_edge,
            settle_held=inputs.settle_request,
        )

    # -- outputs --------------------------------------------------------------------------------

    def _axis_code(self, name: AxisName, fault: FaultCode, refusal: FaultCode) -> FaultCode:
        """An axis reports a shared fault and its own; another axis's fault stops it (state
        FAULT) but is not its code, so the PLC sees which drive caused the stop."""
        if fault is FaultCode.NONE:
            return refusal
        return fault if self.fault_axis in (None, name) else FaultCode.NONE

    def _outputs(self, now: float, inputs: PlcInputs | None) -> PlcOutputs:
        faulted = self.fault is not FaultCode.NONE
        enabled = inputs is not None and inputs.remote_enable and inputs.estop_ok
        reset = now < self._reset_until
        words: dict[AxisName, AxisOutputs] = {}
        states: dict[AxisName, GatewayState] = {}
        for name, axis in self.axes.items():
            states[name] = axis.state(now, faulted, enabled)
            code = self._axis_code(name, self.fault, axis.refusal)
            words[name] = axis.outputs(states[name], code, faulted, reset)
            words[name].swing_estimate_deg = self.observers[name].estimate.amplitude_deg
        transition = any(axis.in_transition(now) for axis in self.axes.values())
        self.status = self._status(now, inputs, states)
        inhibit = transition and self.profile.control.hoist_inhibit_during_transition
        return self._plc_outputs(words, inhibit)

    def _plc_outputs(self, words: dict[AxisName, AxisOutputs], hoist_inhibit: bool) -> PlcOutputs:
        """The process image's outputs from each axis's words: the one place they are
        joined."""
        return PlcOutputs(
            heartbeat=self.heartbeat,
            hoist_inhibit=hoist_inhibit,
            present_causes=self.causes.mask,
            axes=words,
        )

    def _axis_status(self, name: AxisName, axis: AxisController, state: GatewayState) -> AxisStatus:
        sign = axis.direction or 1
        refusal = axis.refusal
        plan = axis.active_plan
        return AxisStatus(
            state=state,
            fault=self._axis_code(name, self.fault, FaultCode.NONE),
            refusal=refusal,
            refusal_text=FAULT_TEXT[refusal],
            direction=axis.direction,
            setpoint_mps=axis.speed_mps * sign,
            target_mps=axis.online.target * sign,
            rope_length_used_m=axis.rope_used,
            method=axis.shaper.name,
            bypass=axis.bypass,
            speed_reference=axis.speed_reference,
            positioning=axis.positioning is not None,
            target_position_m=axis.positioning.target_m if axis.positioning else None,
            v_max_mps=plan.v_max if plan is not None else 0.0,
            sway=self.observers[name].estimate.view(),
        )

    def _status(
        self,
        now: float,
        inputs: PlcInputs | None,
        states: dict[AxisName, GatewayState] | None = None,
    ) -> SupervisorStatus:
        axes = {
            name: self._axis_status(name, axis, (states or {}).get(name, GatewayState.DISABLED))
            for name, axis in self.axes.items()
        }
        detail = f": {self.fault_detail}" if self.fault_detail else ""
        where = f" ({self.fault_axis})" if self.fault_axis and len(axes) > 1 else ""
        plan = self.active_plan
        return crane_status(
            axes,
            fault=self.fault,
            fault_text=FAULT_TEXT[self.fault] + where + detail,
            fault_axis=self.fault_axis,
            rope_length_m=inputs.rope_length_m if inputs is not None else None,
            plc_heartbeat_age_s=now - self._plc_heartbeat_changed,
            payload_id=self.payload_id,
            payload_name=plan.payload.name if plan is not None else "",
            payload_requested=self.payload_requested,
            present=self.causes.present(now),
            resets_blocked=self.resets_blocked,
        )


def _axis_crane(axis: AxisController) -> CraneParams:
    """The crane of the payload ``axis`` plans for, in its plane: what its observer swings."""
    plan = axis.active_plan or axis.plans[0]
    return plan.payload.crane
