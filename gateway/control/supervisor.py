"""The supervisor: the gateway's state machine, interlocks and faults. No I/O here.

One call per cycle with what the PLC sent (or None when the link failed) returns what to
write back. The rules are the ones a crane engineer expects:

- no motion without remote enable and a healthy e-stop; an e-stop opening, a drive fault,
  a stale PLC heartbeat or a lost link latch a fault: setpoint 0 and run off at once (the
  drive's own ramp and the hard-wired safety chain do the stopping); a link that has not
  come up yet since start-up is reported, not latched;
- after a fault, motion needs a reset (which also pulses the fault-reset bit to the PLC)
  and a fresh button press: the buttons must be seen released first;
- direction changes only from rest; both buttons at once = stop;
- a rope length that is impossible (outside the ERL table, 0, full scale, not a number, or
  jumping faster than the hoist can move) refuses a start and is reported; a transition
  uses the rope length at its own start, or, where the profile lets the hoist move during
  transitions, the length predicted for its middle from the measured hoist speed;
- an implausible reading during a move (0, full scale, not a number, jumping) does not stop
  it: it is reported (ROPE_IMPLAUSIBLE_MOVING, for as long as it lasts) and the transitions
  the move still needs, the stop above all, are shaped for the last good length;
- a software stop, a released button and a lost remote enable all decelerate with the
  anti-sway profile, never with a jerk;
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
  and the profile begins only once the drive reports it (`drive_enable`).

Time is the cycle's scheduled time (seconds, monotonic), so a replay gives the same answer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pydantic import BaseModel, ConfigDict, Field

from gateway.codes import FAULT_TEXT, FaultCode, GatewayState
from gateway.control.drive_enable import DriveEnableGate
from gateway.control.payload_plans import PayloadPlan, plan_payloads
from gateway.control.scaling import drive_command
from gateway.plc.signals import PlcInputs, PlcOutputs
from gateway.profiles import Profile
from gateway.shaping.hoist_prediction import HoistSpeedEstimator, mid_transition_length
from gateway.shaping.methods import Shaper, TrapezoidShaper
from gateway.shaping.online import OnlineShaper
from gateway.shaping.positioning import lag, plan_point_to_point

RESET_PULSE_S = 0.2  # fault-reset bit held this long so a scanning PLC sees it
JUMP_HOLD_OFF_S = 0.5  # after an encoder jump, starts stay refused this long
_IMPLAUSIBLE = (FaultCode.ROPE_IMPLAUSIBLE, FaultCode.ROPE_JUMP)  # the encoder, not the rope


class SupervisorStatus(BaseModel):
    """What the supervisor decided in its last cycle (telemetry, REST)."""

    model_config = ConfigDict(frozen=True)

    state: GatewayState
    fault: FaultCode
    fault_text: str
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


@dataclass
class _Positioning:
    """A running go-to-target move (see ``gateway.shaping.positioning``)."""

    target_m: float
    start: float
    distance_m: float
    peak_mps: float
    hold_s: float
    accel_lag_s: float
    decelerating: bool = False


@dataclass
class _Rope:
    """Rope-length plausibility across cycles."""

    last_value: float | None = None
    last_time: float = 0.0
    jump_until: float = -math.inf
    last_good: float | None = None


class Supervisor:
    """State machine for one crane; see the module docstring."""

    def __init__(
        self,
        profile: Profile,
        rope_full_scale_m: float = math.inf,
        payload_from_plc: bool = False,
    ) -> None:
        self.payload_from_plc = payload_from_plc
        self.payload_id = 0
        self.payload_requested = 0
        self.bypass = False
        self.speed_reference = 1.0
        self._positioning: _Positioning | None = None
        self._previous: PlcInputs | None = None  # last reading, for rising edges
        self._configure(profile, rope_full_scale_m)
        self.fault = FaultCode.NONE
        self.fault_detail = ""
        self.refusal = FaultCode.NONE
        self.direction = 0
        self.stopping = False
        self.armed = False  # a start needs both buttons seen released first
        self.heartbeat = 0
        self.rope_used: float | None = None
        self._rope = _Rope()
        self._hoist_speed = HoistSpeedEstimator()
        self._stop_requested = False
        self._reset_requested = False
        self._reset_until = -math.inf
        self._plc_heartbeat: int | None = None
        self._plc_heartbeat_changed = 0.0
        self._ever_connected = False
        self.status = self._status(0.0, None, 0.0)

    def _configure(self, profile: Profile, rope_full_scale_m: float) -> None:
        plans = plan_payloads(profile)  # raises before anything changes
        self.profile = profile
        self.rope_full_scale_m = rope_full_scale_m
        self.plans = plans
        self.drive_gate = DriveEnableGate(profile)
        self._select_payload(self.payload_id)

    def _select_payload(self, payload_id: int) -> None:
        """Plan for ``payload_id`` from now on (at rest only: the online shaper restarts)."""
        self.payload_id = payload_id
        plan = self.plans.get(payload_id)
        usable = plan if plan is not None and plan.shaper is not None else self.plans[0]
        assert usable.shaper is not None
        self.rope_range = usable.rope_range
        self._planned_shaper = usable.shaper
        self._install_shaper()

    def _install_shaper(self) -> None:
        """The payload's method, or a plain a_max ramp under the bypass (at rest only)."""
        planned = self._planned_shaper
        self.shaper: Shaper = TrapezoidShaper(planned.crane) if self.bypass else planned
        self.online = OnlineShaper(self.shaper)

    @property
    def active_plan(self) -> PayloadPlan | None:
        return self.plans.get(self.payload_id)

    def reconfigure(self, profile: Profile, rope_full_scale_m: float = math.inf) -> None:
        """Take a new profile at rest; latched faults and button arming carry over."""
        if self.moving:
            raise RuntimeError("reconfigure only at rest")
        self._configure(profile, rope_full_scale_m)

    # -- requests from outside the cycle (REST); consumed at the next cycle ------------------

    def request_stop(self) -> None:
        self._stop_requested = True

    def request_reset(self) -> None:
        self._reset_requested = True

    def request_payload(self, payload_id: int) -> None:
        """Select the payload from REST (profiles whose PLC map carries no payload id)."""
        self.payload_requested = payload_id

    @property
    def moving(self) -> bool:
        return self.direction != 0

    # -- the cycle ------------------------------------------------------------------------------

    def step(self, now: float, inputs: PlcInputs | None) -> PlcOutputs:
        """Decide this cycle's outputs from the PLC's inputs (None: the read failed)."""
        self.heartbeat = (self.heartbeat + 1) & 0xFFFF
        previous, self._previous = self._previous, inputs
        go_edge = False
        if inputs is not None and previous is not None:
            if inputs.fault_reset_request and not previous.fault_reset_request:
                self._reset_requested = True  # the pendant's reset: the REST reset's path
            go_edge = inputs.go_to_target and not previous.go_to_target
        if self._reset_requested:
            self._reset_requested = False
            self._reset_until = now + RESET_PULSE_S
        if inputs is None:
            if self._ever_connected:
                self._latch(FaultCode.LINK_LOST)
            else:
                self.refusal = FaultCode.LINK_LOST  # not up yet: nothing to latch
            self._plc_heartbeat = None
            self._rope.last_value = None
            return self._outputs(now, None, 0.0)
        self._ever_connected = True
        if self.payload_from_plc:
            self.payload_requested = inputs.payload_id
        if not self.moving and self.payload_requested != self.payload_id:
            self._select_payload(self.payload_requested)
        if not self.moving and inputs.anti_sway_bypass != self.bypass:
            self.bypass = inputs.anti_sway_bypass
            self._install_shaper()
        cause = self._fault_cause(now, inputs)
        if cause is not FaultCode.NONE:
            self._latch(cause)
        elif self.fault is not FaultCode.NONE and now < self._reset_until:
            self.fault = FaultCode.NONE  # reset asked and every cause has cleared
            self.fault_detail = ""
            self.armed = False
        rope_ok, rope_refusal = self._check_rope(now, inputs.rope_length_m)
        if not (inputs.forward or inputs.reverse):
            self.armed = True
        if self.fault is not FaultCode.NONE:
            return self._outputs(now, inputs, 0.0)
        self.refusal = FaultCode.NONE
        if self.moving and rope_refusal in _IMPLAUSIBLE:
            self.refusal = FaultCode.ROPE_IMPLAUSIBLE_MOVING
        try:
            self._operate(now, inputs, rope_ok, rope_refusal, go_edge)
            speed = self.online.setpoint(now)
        except ValueError as error:  # e.g. a table that cannot serve this rope length
            self.fail_internal(str(error))
            speed = 0.0
        return self._outputs(now, inputs, speed)

    def latch(self, cause: FaultCode, detail: str = "") -> None:
        """Latch a fault found outside the cycle's inputs (a restarted cycle process): run
        off, setpoint 0, and motion needs a reset and a fresh press, like any fault."""
        self._latch(cause)
        if self.fault is cause:
            self.fault_detail = detail

    def fail_internal(self, detail: str) -> None:
        """Latch INTERNAL: the gateway could not compute a safe setpoint."""
        self._latch(FaultCode.INTERNAL)
        self.fault_detail = detail

    def safe_outputs(self) -> PlcOutputs:
        """Run off, setpoint 0, state FAULT: what to write when the cycle itself must stop."""
        return PlcOutputs(
            heartbeat=self.heartbeat,
            state=int(GatewayState.FAULT),
            fault_code=int(self.fault or FaultCode.INTERNAL),
        )

    def _fault_cause(self, now: float, inputs: PlcInputs) -> FaultCode:
        if self._plc_heartbeat != inputs.plc_heartbeat:
            self._plc_heartbeat = inputs.plc_heartbeat
            self._plc_heartbeat_changed = now
        if not inputs.estop_ok:
            return FaultCode.ESTOP
        if inputs.drive_fault:
            return FaultCode.DRIVE_FAULT
        if now - self._plc_heartbeat_changed > self.profile.control.plc_heartbeat_timeout_s:
            return FaultCode.PLC_HEARTBEAT
        if self.moving and not inputs.drive_ready:
            return FaultCode.DRIVE_NOT_READY
        return self.drive_gate.fault(now, self.moving, inputs.drive_enabled)

    def _latch(self, cause: FaultCode) -> None:
        if self.fault is FaultCode.NONE:
            self.fault = cause
            self.fault_detail = ""
        self.online.reset()
        self.drive_gate.cancel()
        self.direction = 0
        self.stopping = False
        self.armed = False
        self.rope_used = None
        self._positioning = None

    def _check_rope(self, now: float, l1: float) -> tuple[bool, FaultCode]:
        """Whether ``l1`` may be planned for, else why not. An implausible reading leaves the
        last plausible one in place, so that the first reading after it is still checked
        for a jump (an encoder that comes back elsewhere)."""
        rope = self._rope
        if not math.isfinite(l1) or l1 <= 0.0 or l1 >= self.rope_full_scale_m:
            return False, FaultCode.ROPE_IMPLAUSIBLE
        if rope.last_value is not None:
            allowed = self.profile.control.hoist_speed_max_mps * (now - rope.last_time) + 0.0015
            if abs(l1 - rope.last_value) > allowed:
                rope.jump_until = now + JUMP_HOLD_OFF_S
        rope.last_value, rope.last_time = l1, now
        if now < rope.jump_until:
            return False, FaultCode.ROPE_JUMP
        low, high = self.rope_range
        if not low <= l1 <= high:
            return False, FaultCode.ROPE_OUT_OF_TABLE
        rope.last_good = l1
        if not self.profile.control.hoist_inhibit_during_transition:
            self._hoist_speed.update(now, l1)  # only read where hoisting may go on
        return True, FaultCode.NONE

    def _transition_length(self, inputs: PlcInputs, rope_ok: bool) -> float:
        """The rope length a new transition is planned for: now, or the last good one."""
        if rope_ok:
            return self._planned_length(inputs.rope_length_m)
        length = self._rope.last_good if self._rope.last_good is not None else self.rope_used
        assert length is not None
        return length

    def _planned_length(self, measured: float) -> float:
        """Where hoisting may go on during a transition, the length predicted for its
        middle from the measured hoist speed (about a third of the residual of planning
        for the start length, on the soft-PLC's plant); else the measured length."""
        if self.profile.control.hoist_inhibit_during_transition:
            return measured
        duration = self.shaper.transition(measured).duration
        return mid_transition_length(
            measured, self._hoist_speed.speed_mps, duration, *self.rope_range
        )

    def _payload_refusal(self) -> FaultCode:
        plan = self.active_plan
        if plan is None:
            return FaultCode.PAYLOAD_UNKNOWN
        return FaultCode.PAYLOAD_NO_TABLE if plan.shaper is None else FaultCode.NONE

    def _take_reference(self, raw: float) -> bool:
        """Take the PLC's speed reference if valid (0 = full); else report it, keep the last."""
        if not (math.isfinite(raw) and 0.0 <= raw <= 1.0):
            self.refusal = FaultCode.SPEED_REFERENCE_INVALID
            return False
        self.speed_reference = raw if raw > 0.0 else 1.0
        return True

    def _start_refusal(
        self, inputs: PlcInputs, rope_ok: bool, refusal: FaultCode, reference_ok: bool
    ) -> FaultCode:
        """Why a start (button or go-to-target) may not begin now; NONE if it may."""
        payload_refusal = self._payload_refusal()
        if payload_refusal is not FaultCode.NONE:
            return payload_refusal
        if not rope_ok:
            return refusal
        if not inputs.drive_ready:
            return FaultCode.DRIVE_NOT_READY_AT_START
        if not reference_ok:
            return FaultCode.SPEED_REFERENCE_INVALID
        return FaultCode.NONE

    def _target_refusal(self, inputs: PlcInputs) -> FaultCode:
        limits = self.profile.positioning
        target = inputs.target_position_m
        if limits is None or not (
            math.isfinite(target) and limits.travel_min_m <= target <= limits.travel_max_m
        ):
            return FaultCode.TARGET_OUT_OF_TRAVEL
        if not math.isfinite(inputs.trolley_position_m):
            return FaultCode.POSITION_IMPLAUSIBLE
        return FaultCode.NONE

    def _await_drive(self, now: float, inputs: PlcInputs, rope_ok: bool) -> bool:
        """A start held until the drive reports "operation enabled" (`drive_enable`): True
        while it is handled here, the profile starting at the first enabled cycle. Released
        (button or go-to-target) or stopped meanwhile, it is given up before anything moved
        (False: the rules at rest take over; after a stop a start needs a fresh press)."""
        wanted = (1 if inputs.forward else 0) - (1 if inputs.reverse else 0)
        positioning = self._positioning
        held = inputs.go_to_target if positioning is not None else wanted == self.direction
        stop = self._stop_requested or not inputs.remote_enable
        if not held or stop:
            self.drive_gate.cancel()
            self.direction, self.rope_used, self._positioning = 0, None, None
            self.armed = self.armed and not stop
            return False
        start = self.drive_gate.release(now, inputs.drive_enabled)
        if start is not None:
            speed, rope = start
            if positioning is not None:
                positioning.start = now  # its plan was made for that rope length
            else:
                self.rope_used = self._planned_length(inputs.rope_length_m) if rope_ok else rope
            assert self.rope_used is not None  # set with the start that the gate held
            self.online.command(now, speed, self.rope_used)
        return True

    def _operate(
        self, now: float, inputs: PlcInputs, rope_ok: bool, refusal: FaultCode, go_edge: bool
    ) -> None:
        if self.drive_gate.waiting and self._await_drive(now, inputs, rope_ok):
            return
        plan = self.active_plan
        v_max = plan.v_max if plan is not None else 0.0
        at_rest = self.online.target == 0.0 and not self.online.in_transition(now)
        if at_rest and self.moving:
            self.direction, self.stopping, self.rope_used = 0, False, None
            self._positioning = None
        reference_ok = self._take_reference(inputs.speed_reference)
        wanted = (1 if inputs.forward else 0) - (1 if inputs.reverse else 0)
        both = inputs.forward and inputs.reverse
        released = self._positioning is not None and not inputs.go_to_target
        stop = self._stop_requested or both or not inputs.remote_enable or released
        self._stop_requested = False
        if both:
            self.refusal = FaultCode.BOTH_BUTTONS
        if stop and self.moving:
            if self.online.target != 0.0:
                self.online.command(now, 0.0, self._transition_length(inputs, rope_ok))
            self.stopping = True
            self.armed = False
            self._positioning = None
            return
        if not self.moving:
            if inputs.go_to_target and not (inputs.forward or inputs.reverse):
                edge = go_edge and not stop
                self._go_to_target(now, inputs, rope_ok, refusal, reference_ok, edge)
                return
            if stop or wanted == 0:
                if not inputs.remote_enable and (inputs.forward or inputs.reverse):
                    self.refusal = FaultCode.NOT_ENABLED
                return
            if not self.armed:
                return
            start_refusal = self._start_refusal(inputs, rope_ok, refusal, reference_ok)
            if start_refusal is not FaultCode.NONE:
                self.refusal = start_refusal
                return
            self.direction = wanted
            self.rope_used = self._planned_length(inputs.rope_length_m)
            cruise = v_max * self.speed_reference
            if not self.drive_gate.hold(now, inputs.drive_enabled, cruise, self.rope_used):
                self.online.command(now, cruise, self.rope_used)
            return
        if self.stopping:
            return  # a stop runs to rest; a new start needs a fresh press afterwards
        if self._positioning is not None:
            self._decelerate_in_time(now, inputs, rope_ok)
            return
        if wanted != self.direction:
            if self.online.target != 0.0:  # released: at once
                self.online.command(now, 0.0, self._transition_length(inputs, rope_ok))
            return
        cruise = v_max * self.speed_reference
        if self.online.target == cruise:
            return
        if self.online.target != 0.0 and self.online.in_transition(now):
            return  # a reference change waits for the running steps: accelerations never add
        self.online.command(now, cruise, self._transition_length(inputs, rope_ok))

    def _go_to_target(
        self,
        now: float,
        inputs: PlcInputs,
        rope_ok: bool,
        refusal: FaultCode,
        reference_ok: bool,
        edge: bool,
    ) -> None:
        """At rest with go_to_target held: report why a move could not run, and start one
        on the rising edge (like a press, it needs the buttons seen released since a fault)."""
        reason = self._target_refusal(inputs)
        if reason is FaultCode.NONE:
            reason = self._start_refusal(inputs, rope_ok, refusal, reference_ok)
        if reason is not FaultCode.NONE:
            self.refusal = reason
            return
        if not (edge and self.armed):
            return
        limits = self.profile.positioning
        assert limits is not None
        distance = inputs.target_position_m - inputs.trolley_position_m
        if abs(distance) <= limits.tolerance_m:
            return  # already there
        plan = self.active_plan
        assert plan is not None
        l1 = self._planned_length(inputs.rope_length_m)
        move = plan_point_to_point(
            self.shaper, l1, abs(distance), plan.v_max * self.speed_reference
        )
        self.direction = 1 if distance > 0 else -1
        self.rope_used = l1
        if not self.drive_gate.hold(now, inputs.drive_enabled, move.peak_mps, l1):
            self.online.command(now, move.peak_mps, l1)
        self._positioning = _Positioning(
            inputs.target_position_m,
            now,
            abs(distance),
            move.peak_mps,
            move.hold_s,
            move.accel_lag_s,
        )

    def _decelerate_in_time(self, now: float, inputs: PlcInputs, rope_ok: bool) -> None:
        """Schedule the decelerating step once it falls within the next two cycles, at the
        moment that ends the move on the target for the rope length of now (the two steps'
        lags differ when the hoist moved in between)."""
        move = self._positioning
        assert move is not None
        if move.decelerating or now + 2 * self.profile.control.cycle_s < move.start + move.hold_s:
            return
        l1 = self._transition_length(inputs, rope_ok)
        decel_lag = lag(self.shaper.transition_for(l1, move.peak_mps))
        at = move.start + move.hold_s + move.accel_lag_s - decel_lag
        self.online.command(max(at, now), 0.0, l1)
        move.decelerating = True

    # -- outputs --------------------------------------------------------------------------------

    def _state(self, now: float, inputs: PlcInputs | None) -> GatewayState:
        if self.fault is not FaultCode.NONE:
            return GatewayState.FAULT
        if not self.moving:
            enabled = inputs is not None and inputs.remote_enable and inputs.estop_ok
            return GatewayState.IDLE if enabled else GatewayState.DISABLED
        if self.stopping:
            return GatewayState.STOPPING
        if self.drive_gate.waiting:
            return GatewayState.ACCELERATING  # run on, setpoint 0: the drive is switching on
        if self.online.in_transition(now):
            return (
                GatewayState.ACCELERATING if self.online.target > 0 else GatewayState.DECELERATING
            )
        return GatewayState.CRUISING

    def _outputs(self, now: float, inputs: PlcInputs | None, speed: float) -> PlcOutputs:
        profile = self.profile
        command = drive_command(speed, self.direction, profile.inverter)
        state = self._state(now, inputs)
        code = self.fault if self.fault is not FaultCode.NONE else self.refusal
        transition = self.moving and self.online.in_transition(now)
        self.status = self._status(now, inputs, speed, state)
        return PlcOutputs(
            frequency_setpoint_hz=command.frequency_hz,
            run=self.moving and self.fault is FaultCode.NONE,
            reverse=command.reverse,
            fault_reset=now < self._reset_until,
            hoist_inhibit=transition and profile.control.hoist_inhibit_during_transition,
            anti_sway_active=self.shaper.anti_sway and self.fault is FaultCode.NONE,
            heartbeat=self.heartbeat,
            state=int(state),
            planned_speed_mps=speed * (self.direction or 1),
            fault_code=int(code),
        )

    def _status(
        self,
        now: float,
        inputs: PlcInputs | None,
        speed: float,
        state: GatewayState = GatewayState.DISABLED,
    ) -> SupervisorStatus:
        sign = self.direction or 1
        detail = f": {self.fault_detail}" if self.fault_detail else ""
        return SupervisorStatus(
            state=state,
            fault=self.fault,
            fault_text=FAULT_TEXT[self.fault] + detail,
            refusal=self.refusal,
            refusal_text=FAULT_TEXT[self.refusal],
            direction=self.direction,
            setpoint_mps=speed * sign,
            target_mps=self.online.target * sign,
            rope_length_m=inputs.rope_length_m if inputs is not None else None,
            rope_length_used_m=self.rope_used,
            method=self.shaper.name,
            plc_heartbeat_age_s=now - self._plc_heartbeat_changed,
            payload_id=self.payload_id,
            payload_name=plan.payload.name if (plan := self.active_plan) is not None else "",
            payload_requested=self.payload_requested,
            bypass=self.bypass,
            speed_reference=self.speed_reference,
            positioning=self._positioning is not None,
            target_position_m=(
                self._positioning.target_m if self._positioning is not None else None
            ),
        )
