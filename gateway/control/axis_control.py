"""One travel axis's motion: its buttons, its shaper, its positioning and its drive start.

The supervisor (``gateway.control.supervisor``) keeps what the axes share: the link, the
e-stop, remote enable, both heartbeats, the reset, the rope length and the payload on the
hook. Everything that belongs to one drive lives here, once per axis, so the bridge and the
trolley follow the same rules by construction:

- a press starts a shaped step to the axis's v_max (times its speed reference); releasing
  the button, a stop, or remote enable lost decelerate with the shaped profile; both
  buttons at once is a stop; direction changes only from rest;
- a reference change during a move is a shaped step of its own, taken once the running
  steps have ended; a reference above 1, negative or not a number is refused;
- go_to_target's rising edge starts a shaped point-to-point move; releasing it stops;
- where the map carries the drive's "operation enabled", a start holds its time zero
  until the drive reports it (``drive_enable``);
- the anti-sway bypass and a new payload are taken only at rest.

No I/O and no clock: every call takes the cycle's time, so a replay gives the same answer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gateway.codes import FaultCode, GatewayState
from gateway.control.drive_enable import DriveEnableGate
from gateway.control.payload_plans import PayloadPlan
from gateway.control.scaling import drive_command
from gateway.plc.signal_names import AxisName
from gateway.plc.signals import AxisInputs, AxisOutputs
from gateway.profiles import AxisSettings, ControlConfig
from gateway.shaping.hoist_prediction import mid_transition_length
from gateway.shaping.methods import Shaper, TrapezoidShaper
from gateway.shaping.online import OnlineShaper
from gateway.shaping.positioning import lag, plan_point_to_point

IMPLAUSIBLE = (FaultCode.ROPE_IMPLAUSIBLE, FaultCode.ROPE_JUMP)  # the encoder, not the rope


@dataclass
class Positioning:
    """A running go-to-target move (see ``gateway.shaping.positioning``)."""

    target_m: float
    start: float
    distance_m: float
    peak_mps: float
    hold_s: float
    accel_lag_s: float
    decelerating: bool = False


@dataclass(frozen=True)
class Shared:
    """What the supervisor found this cycle that every axis acts on."""

    rope_length_m: float
    rope_plausible: bool  # not 0, full scale, NaN or jumping
    rope_refusal: FaultCode  # why not, when not plausible
    hoist_speed_mps: float
    remote_enable: bool
    stop_requested: bool


class AxisController:
    """One axis's state machine below the supervisor's shared supervision."""

    def __init__(
        self,
        settings: AxisSettings,
        control: ControlConfig,
        plans: dict[int, PayloadPlan],
        drive_gate: DriveEnableGate,
        payload_id: int,
        bypass: bool = False,
    ) -> None:
        self.name: AxisName = settings.name
        self.settings = settings
        self.control = control
        self.plans = plans
        self.drive_gate = drive_gate
        self.bypass = bypass
        self.speed_reference = 1.0
        self.positioning: Positioning | None = None
        self.direction = 0
        self.stopping = False
        self.armed = False  # a start needs both buttons seen released first
        self.rope_used: float | None = None
        self.last_good: float | None = None  # the last rope length this axis could plan for
        self.refusal = FaultCode.NONE
        self.speed_mps = 0.0  # this cycle's setpoint magnitude
        self.select_payload(payload_id)

    # -- configuration, at rest only -------------------------------------------------------

    def select_payload(self, payload_id: int) -> None:
        """Plan for ``payload_id`` from now on (the online shaper restarts)."""
        self.payload_id = payload_id
        plan = self.plans.get(payload_id)
        usable = plan if plan is not None and plan.shaper is not None else self.plans[0]
        assert usable.shaper is not None  # plan_payloads refuses a profile without payload 0's
        self.rope_range = usable.rope_range
        self._planned_shaper = usable.shaper
        self._install_shaper()

    def take_bypass(self, bypass: bool) -> None:
        if bypass != self.bypass:
            self.bypass = bypass
            self._install_shaper()

    def _install_shaper(self) -> None:
        """The payload's method, or a plain a_max ramp under the bypass."""
        planned = self._planned_shaper
        self.shaper: Shaper = TrapezoidShaper(planned.crane) if self.bypass else planned
        self.online = OnlineShaper(self.shaper)

    @property
    def active_plan(self) -> PayloadPlan | None:
        return self.plans.get(self.payload_id)

    @property
    def moving(self) -> bool:
        return self.direction != 0

    def in_transition(self, now: float) -> bool:
        return self.moving and self.online.in_transition(now)

    # -- faults ----------------------------------------------------------------------------

    def fault_cause(self, now: float, inputs: AxisInputs) -> FaultCode:
        """This axis's drive faults, in the order the supervisor has always checked them."""
        if inputs.drive_fault:
            return FaultCode.DRIVE_FAULT
        return FaultCode.NONE

    def motion_fault(self, now: float, inputs: AxisInputs) -> FaultCode:
        """Faults that only a moving (or starting) axis can have."""
        if self.moving and not inputs.drive_ready:
            return FaultCode.DRIVE_NOT_READY
        return self.drive_gate.fault(now, self.moving, inputs.drive_enabled)

    def halt(self) -> None:
        """A latched fault: everything this axis was doing is dropped at once."""
        self.online.reset()
        self.drive_gate.cancel()
        self.direction = 0
        self.stopping = False
        self.armed = False
        self.rope_used = None
        self.positioning = None
        self.speed_mps = 0.0

    # -- the rope, as this axis plans for it ------------------------------------------------

    def rope_check(self, shared: Shared) -> tuple[bool, FaultCode]:
        """Whether this axis may plan for the rope length now, else why not."""
        if not shared.rope_plausible:
            return False, shared.rope_refusal
        low, high = self.rope_range
        if not low <= shared.rope_length_m <= high:
            return False, FaultCode.ROPE_OUT_OF_TABLE
        self.last_good = shared.rope_length_m
        return True, FaultCode.NONE

    def _planned_length(self, shared: Shared) -> float:
        """Where hoisting may go on during a transition, the length predicted for its
        middle from the measured hoist speed; else the measured length."""
        measured = shared.rope_length_m
        if self.control.hoist_inhibit_during_transition:
            return measured
        duration = self.shaper.transition(measured).duration
        return mid_transition_length(measured, shared.hoist_speed_mps, duration, *self.rope_range)

    def _transition_length(self, shared: Shared, rope_ok: bool) -> float:
        """The rope length a new transition is planned for: now, or the last good one."""
        if rope_ok:
            return self._planned_length(shared)
        known = self.last_good if self.last_good is not None else self.rope_used
        assert known is not None  # a moving axis started from a good length
        return known

    # -- the cycle -------------------------------------------------------------------------

    def step(self, now: float, inputs: AxisInputs, go_edge: bool, shared: Shared) -> None:
        """Act on this cycle's buttons and references (no fault latched)."""
        if not (inputs.forward or inputs.reverse):
            self.armed = True
        rope_ok, rope_refusal = self.rope_check(shared)
        self.refusal = FaultCode.NONE
        if self.moving and rope_refusal in IMPLAUSIBLE:
            self.refusal = FaultCode.ROPE_IMPLAUSIBLE_MOVING
        self._operate(now, inputs, rope_ok, rope_refusal, go_edge, shared)
        self.speed_mps = self.online.setpoint(now)

    def idle_step(self, inputs: AxisInputs | None) -> None:
        """A cycle in which nothing may move (a fault, or no reading): only the buttons'
        release is noted, so that a start after the reset needs a fresh press."""
        if inputs is not None and not (inputs.forward or inputs.reverse):
            self.armed = True
        self.speed_mps = 0.0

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
        self, inputs: AxisInputs, rope_ok: bool, refusal: FaultCode, reference_ok: bool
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

    def _target_refusal(self, inputs: AxisInputs) -> FaultCode:
        limits = self.settings.positioning
        target = inputs.target_position_m
        if limits is None or not (
            math.isfinite(target) and limits.travel_min_m <= target <= limits.travel_max_m
        ):
            return FaultCode.TARGET_OUT_OF_TRAVEL
        if not math.isfinite(inputs.position_m):
            return FaultCode.POSITION_IMPLAUSIBLE
        return FaultCode.NONE

    def _await_drive(self, now: float, inputs: AxisInputs, rope_ok: bool, shared: Shared) -> bool:
        """A start held until the drive reports "operation enabled" (`drive_enable`): True
        while it is handled here, the profile starting at the first enabled cycle. Released
        (button or go-to-target) or stopped meanwhile, it is given up before anything moved
        (False: the rules at rest take over; after a stop a start needs a fresh press)."""
        wanted = (1 if inputs.forward else 0) - (1 if inputs.reverse else 0)
        positioning = self.positioning
        held = inputs.go_to_target if positioning is not None else wanted == self.direction
        stop = shared.stop_requested or not shared.remote_enable
        if not held or stop:
            self.drive_gate.cancel()
            self.direction, self.rope_used, self.positioning = 0, None, None
            self.armed = self.armed and not stop
            return False
        start = self.drive_gate.release(now, inputs.drive_enabled)
        if start is not None:
            speed, rope = start
            if positioning is not None:
                positioning.start = now  # its plan was made for that rope length
                length = rope
            else:
                length = self._planned_length(shared) if rope_ok else rope
            self.rope_used = length
            self.online.command(now, speed, length)
        return True

    def _operate(
        self,
        now: float,
        inputs: AxisInputs,
        rope_ok: bool,
        refusal: FaultCode,
        go_edge: bool,
        shared: Shared,
    ) -> None:
        if self.drive_gate.waiting and self._await_drive(now, inputs, rope_ok, shared):
            return
        plan = self.active_plan
        v_max = plan.v_max if plan is not None else 0.0
        at_rest = self.online.target == 0.0 and not self.online.in_transition(now)
        if at_rest and self.moving:
            self.direction, self.stopping, self.rope_used = 0, False, None
            self.positioning = None
        reference_ok = self._take_reference(inputs.speed_reference)
        wanted = (1 if inputs.forward else 0) - (1 if inputs.reverse else 0)
        both = inputs.forward and inputs.reverse
        released = self.positioning is not None and not inputs.go_to_target
        stop = shared.stop_requested or both or not shared.remote_enable or released
        if both:
            self.refusal = FaultCode.BOTH_BUTTONS
        if stop and self.moving:
            if self.online.target != 0.0:
                self.online.command(now, 0.0, self._transition_length(shared, rope_ok))
            self.stopping = True
            self.armed = False
            self.positioning = None
            return
        if not self.moving:
            if inputs.go_to_target and not (inputs.forward or inputs.reverse):
                edge = go_edge and not stop
                self._go_to_target(now, inputs, rope_ok, refusal, reference_ok, edge, shared)
                return
            if stop or wanted == 0:
                if not shared.remote_enable and (inputs.forward or inputs.reverse):
                    self.refusal = FaultCode.NOT_ENABLED
                return
            if not self.armed:
                return
            start_refusal = self._start_refusal(inputs, rope_ok, refusal, reference_ok)
            if start_refusal is not FaultCode.NONE:
                self.refusal = start_refusal
                return
            self.direction = wanted
            self.rope_used = self._planned_length(shared)
            cruise = v_max * self.speed_reference
            if not self.drive_gate.hold(now, inputs.drive_enabled, cruise, self.rope_used):
                self.online.command(now, cruise, self.rope_used)
            return
        if self.stopping:
            return  # a stop runs to rest; a new start needs a fresh press afterwards
        if self.positioning is not None:
            self._decelerate_in_time(now, rope_ok, shared)
            return
        if wanted != self.direction:
            if self.online.target != 0.0:  # released: at once
                self.online.command(now, 0.0, self._transition_length(shared, rope_ok))
            return
        cruise = v_max * self.speed_reference
        if self.online.target == cruise:
            return
        if self.online.target != 0.0 and self.online.in_transition(now):
            return  # a reference change waits for the running steps: accelerations never add
        self.online.command(now, cruise, self._transition_length(shared, rope_ok))

    def _go_to_target(
        self,
        now: float,
        inputs: AxisInputs,
        rope_ok: bool,
        refusal: FaultCode,
        reference_ok: bool,
        edge: bool,
        shared: Shared,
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
        limits = self.settings.positioning
        assert limits is not None  # _target_refusal refused a profile without limits
        distance = inputs.target_position_m - inputs.position_m
        if abs(distance) <= limits.tolerance_m:
            return  # already there
        plan = self.active_plan
        assert plan is not None  # _start_refusal refused an unknown payload
        l1 = self._planned_length(shared)
        move = plan_point_to_point(
            self.shaper, l1, abs(distance), plan.v_max * self.speed_reference
        )
        self.direction = 1 if distance > 0 else -1
        self.rope_used = l1
        if not self.drive_gate.hold(now, inputs.drive_enabled, move.peak_mps, l1):
            self.online.command(now, move.peak_mps, l1)
        self.positioning = Positioning(
            inputs.target_position_m,
            now,
            abs(distance),
            move.peak_mps,
            move.hold_s,
            move.accel_lag_s,
        )

    def _decelerate_in_time(self, now: float, rope_ok: bool, shared: Shared) -> None:
        """Schedule the decelerating step once it falls within the next two cycles, at the
        moment that ends the move on the target for the rope length of now (the two steps'
        lags differ when the hoist moved in between)."""
        move = self.positioning
        assert move is not None
        if move.decelerating or now + 2 * self.control.cycle_s < move.start + move.hold_s:
            return
        l1 = self._transition_length(shared, rope_ok)
        decel_lag = lag(self.shaper.transition_for(l1, move.peak_mps))
        at = move.start + move.hold_s + move.accel_lag_s - decel_lag
        self.online.command(max(at, now), 0.0, l1)
        move.decelerating = True

    # -- outputs ---------------------------------------------------------------------------

    def state(self, now: float, faulted: bool, enabled: bool) -> GatewayState:
        if faulted:
            return GatewayState.FAULT
        if not self.moving:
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

    def outputs(
        self, state: GatewayState, code: FaultCode, faulted: bool, reset: bool
    ) -> AxisOutputs:
        """This axis's drive words: the one place its setpoint's sign is applied
        (``drive_command``)."""
        command = drive_command(self.speed_mps, self.direction, self.settings.inverter)
        return AxisOutputs(
            frequency_setpoint_hz=command.frequency_hz,
            run=self.moving and not faulted,
            reverse=command.reverse,
            fault_reset=reset,
            anti_sway_active=self.shaper.anti_sway and not faulted,
            state=int(state),
            planned_speed_mps=self.speed_mps * (self.direction or 1),
            fault_code=int(code),
        )
