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
- the anti-sway bypass and a new payload are taken only at rest;
- transitions start from the swing estimate (``sway_cancel``): sway present at a start is
  cancelled, a transition the drive lagged is solved again, and ``settle`` at rest damps
  the swing with the shortest move inside the travel window (mode SETTLING);
- while it moves, its speed and drive frequency are compared with its plan
  (``drive_watch``: OVERSPEED, WRONG_DIRECTION, STALL), and a setpoint that had to be
  clamped latches SETPOINT_CLAMPED.

Each cycle the axis's mode and what it read make one event (the ``_*_event`` classifiers),
and ``gateway.control.state_table.AXIS_TABLE`` gives the next mode and the action (the
methods in ``_ACTIONS``).

No I/O and no clock: every call takes the cycle's time, so a replay gives the same answer.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from gateway.codes import FaultCode, GatewayState
from gateway.control.drive_enable import DriveEnableGate
from gateway.control.drive_watch import DriveWatch
from gateway.control.payload_plans import PayloadPlan
from gateway.control.scaling import drive_command
from gateway.control.state_table import (
    AxisAction,
    AxisEvent,
    AxisMode,
    AxisTransition,
    axis_row,
)
from gateway.control.sway_cancel import (
    CANCEL_DEG,
    LAG_S,
    MAX_REPLANS,
    REPLAN_DEG,
    SETTLE_DEG,
    PlanRequestSpec,
    SwayCanceller,
    SwayEstimate,
    end_residual,
)
from gateway.control.transition_planner import PlanAnswer, PlanRequest, TransitionPlanner
from gateway.plc.signal_names import AxisName
from gateway.plc.signals import AxisInputs, AxisOutputs
from gateway.profiles import AxisSettings, ControlConfig
from gateway.shaping.hoist_prediction import mid_transition_length
from gateway.shaping.methods import Shaper, TrapezoidShaper
from gateway.shaping.online import OnlineShaper
from gateway.shaping.positioning import lag, plan_point_to_point
from gateway.shaping.velocity_plan import VelocityPlan

# Rope readings a moving axis reports (ROPE_IMPLAUSIBLE_MOVING) for as long as they last: the
# encoder's (implausible, jumping) and one outside the axis's table, where a reading that
# stepped stays once its jump's hold-off is over (no hoist takes the rope there mid-move).
IMPLAUSIBLE = (FaultCode.ROPE_IMPLAUSIBLE, FaultCode.ROPE_JUMP, FaultCode.ROPE_OUT_OF_TABLE)
# A settle starts from rest: a trolley the PLC still reports moving (after an e-stop, on
# its emergency ramp) is not at rest, whatever the gateway's mode says.
SETTLE_STANDSTILL_MPS = 0.002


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
    settle_requested: bool = False  # the PLC's settle bit rose, or REST asked
    settle_held: bool = False  # the PLC's settle bit is on (hold-to-run)


@dataclass
class Cycle:
    """One cycle's reading as this axis's classifiers and actions see it."""

    now: float
    inputs: AxisInputs
    shared: Shared
    rope_ok: bool  # this axis may plan for the rope length now
    rope_refusal: FaultCode  # why not
    go_edge: bool  # go_to_target's rising edge between the last reading and this one
    reference_ok: bool = True  # the speed reference read this cycle is valid
    reason: FaultCode = FaultCode.NONE  # the refusal a REFUSED event carries
    estimate: SwayEstimate | None = None  # the observer's, this cycle
    answers: tuple[PlanAnswer, ...] = ()  # the planner's answers that arrived this cycle

    @property
    def wanted(self) -> int:
        """The direction the buttons ask for (0: none, or both)."""
        return (1 if self.inputs.forward else 0) - (1 if self.inputs.reverse else 0)

    @property
    def pressed(self) -> bool:
        return self.inputs.forward or self.inputs.reverse

    @property
    def both(self) -> bool:
        return self.inputs.forward and self.inputs.reverse


class AxisController:
    """One axis's state machine below the supervisor's shared supervision."""

    def __init__(
        self,
        settings: AxisSettings,
        control: ControlConfig,
        plans: dict[int, PayloadPlan],
        drive_gate: DriveEnableGate,
        watch: DriveWatch,
        payload_id: int,
        planner: TransitionPlanner,
        bypass: bool = False,
    ) -> None:
        self.name: AxisName = settings.name
        self.settings = settings
        self.control = control
        self.plans = plans
        self.drive_gate = drive_gate
        self.watch = watch
        self.bypass = bypass
        self.mode = AxisMode.REST
        # the rows taken since the supervisor's cycle began (it clears them): why the axis
        # did what it did, for whoever asks (the table's tests)
        self.transitions: list[AxisTransition] = []
        self.speed_reference = 1.0
        self.positioning: Positioning | None = None
        self.direction = 0
        self.armed = False  # a start needs both buttons seen released first
        self.rope_used: float | None = None
        self.last_good: float | None = None  # the last rope length this axis could plan for
        self.refusal = FaultCode.NONE
        self.speed_mps = 0.0  # this cycle's setpoint magnitude
        self.clamped = False  # the last setpoint written had to be clamped
        self.planner = planner
        # when to check what the running transition will leave (after the drive lagged, or
        # once an adopted plan runs), and how many replans it has had
        self.recheck_at: float | None = None
        self.replans = 0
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
        self.canceller = SwayCanceller(
            self.name, planned.crane, self.control.cycle_s, self.settings.inverter.response_s
        )

    @property
    def active_plan(self) -> PayloadPlan | None:
        return self.plans.get(self.payload_id)

    @property
    def moving(self) -> bool:
        return self.mode is not AxisMode.REST

    def in_transition(self, now: float) -> bool:
        return self.moving and self.online.in_transition(now)

    # -- faults (their order: ``gateway.control.fault_priority``) ---------------------------

    def fault_causes(self, now: float, inputs: AxisInputs, driven: bool) -> list[FaultCode]:
        """Every latching cause this axis's drive shows now; ``driven``: the PLC lets the
        gateway drive it (remote enable on), so its motion is compared with the plan."""
        causes = [FaultCode.DRIVE_FAULT] if inputs.drive_fault else []
        if self.moving and not inputs.drive_ready:
            causes.append(FaultCode.DRIVE_NOT_READY)
        gate = self.drive_gate.fault(now, self.moving, inputs.drive_enabled)
        if gate is not FaultCode.NONE:
            causes.append(gate)
        if self.moving and self.clamped:
            causes.append(FaultCode.SETPOINT_CLAMPED)
        if self.moving and driven:
            causes += self.watch.check(now, self.direction, self._v_max(), inputs)
        else:
            self.watch.clear()
        return causes

    def _v_max(self) -> float:
        """The cruise speed the watch's bands scale with: the payload's on this axis."""
        plan = self.active_plan
        return (plan if plan is not None else self.plans[0]).v_max

    def halt(self) -> None:
        """The crane latched a fault: the table's FAULT row, from whatever mode (no
        reading needed: its action only drops what the axis was doing)."""
        row = axis_row(self.mode, AxisEvent.FAULT)
        self.transitions.append(AxisTransition(self.mode, AxisEvent.FAULT, row.next))
        _WITHOUT_READING[row.action](self)
        self.mode = row.next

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

    def _transition_length(self, cycle: Cycle) -> float:
        """The rope length a new transition is planned for: now, or the last good one."""
        if cycle.rope_ok:
            return self._planned_length(cycle.shared)
        known = self.last_good if self.last_good is not None else self.rope_used
        assert known is not None  # a moving axis started from a good length
        return known

    # -- the cycle -------------------------------------------------------------------------

    def step(
        self,
        now: float,
        inputs: AxisInputs,
        go_edge: bool,
        shared: Shared,
        estimate: SwayEstimate | None = None,
        answers: tuple[PlanAnswer, ...] = (),
    ) -> None:
        """Act on this cycle's buttons and references (no fault latched); ``estimate``: the
        observer's swing estimate, ``answers``: the planner's that arrived."""
        if not (inputs.forward or inputs.reverse):
            self.armed = True
        rope_ok, rope_refusal = self.rope_check(shared)
        self.refusal = FaultCode.NONE
        if self.moving and rope_refusal in IMPLAUSIBLE:
            self.refusal = FaultCode.ROPE_IMPLAUSIBLE_MOVING
        mine = tuple(a for a in answers if a.request_id.startswith(f"{self.name}:"))
        cycle = Cycle(
            now, inputs, shared, rope_ok, rope_refusal, go_edge, estimate=estimate, answers=mine
        )
        while self._take(self._event(cycle), cycle):
            pass  # a completion: the next mode's rules read the same cycle
        if self.mode in (AxisMode.MOVING, AxisMode.POSITIONING, AxisMode.STOPPING):
            self._from_the_estimate(cycle)
        self.speed_mps = self.online.setpoint(now)
        self.watch.planned(now, self.speed_mps)
        if self.refusal is FaultCode.NONE:
            self.refusal = self.canceller.current_notice(now)

    # -- transitions from the swing estimate (``sway_cancel``) ----------------------------

    def _corrects(self) -> bool:
        """Whether transitions start from the estimate here. Not on a positioning move: a
        correction changes how far the trolley goes, and the move's stop is timed to end
        on its target within 5 mm (a correction that kept the target needs the stop
        planned to a position, not a time)."""
        return (
            self.shaper.anti_sway
            and self.settings.shaping.cancel_present_sway
            and self.positioning is None
        )

    def _from_the_estimate(self, cycle: Cycle) -> None:
        """Adopt the planner's answer; ask for a plan where a command this cycle meets
        swing present (or ended a braking shape's run), or where the motion lagged."""
        self._take_answers(cycle)
        estimate = cycle.estimate
        if not self._corrects() or estimate is None or self.canceller.pending is not None:
            return
        if not cycle.rope_ok:  # the model's rope length is not known now: nothing to act on
            return
        if not self.online.in_transition(cycle.now):
            self.recheck_at, self.replans = None, 0
            return
        owed = self._owed_mps(cycle)
        kind = self._why_plan(cycle, estimate, owed)
        if kind is None:
            return
        if not estimate.trusted:
            self.canceller.note(cycle.now, FaultCode.SWAY_ESTIMATE_UNTRUSTED)
            return
        asked = self.canceller.cancel_request(
            cycle.now,
            self.online,
            estimate,
            self.direction,
            owed,
            kind,
            self.shaper.brakes,
            self._v_max(),
        )
        if asked is not None:
            self._submit(*asked)

    def _take_answers(self, cycle: Cycle) -> None:
        canceller = self.canceller
        for answer in cycle.answers:
            plan = canceller.take_answer(cycle.now, self.online, answer.request_id, answer.accel)
            if plan is not None:  # checked again once it runs and the drive follows it
                self.recheck_at = plan.start + canceller.delay_s + 2 * self.control.cycle_s
        canceller.overdue(cycle.now)

    def _why_plan(self, cycle: Cycle, estimate: SwayEstimate, owed: float) -> str | None:
        """ "cancel" (a command met swing present, or folded a braking shape), "replan"
        (the transition will leave more than REPLAN_DEG), or None."""
        now, online = cycle.now, self.online
        if abs(owed) > LAG_S * self.shaper.crane.a_max:
            self.recheck_at = now  # the motion lags: checked once the drive follows again
            return None
        delay = self.canceller.delay_s
        if online.commanded_at == now:
            # what the transitions leave as planned: swing there at a start, or the swing
            # of a braking transition a command cut short; not the swing any transition
            # makes on its way, which its own shape (or the sum of monotone ones) cancels
            leftover = end_residual(estimate, online, now, self.direction, owed, delay)
            return "cancel" if leftover >= math.radians(CANCEL_DEG) else None
        if self.recheck_at is None or now < self.recheck_at:
            return None
        self.recheck_at = None
        leftover = end_residual(estimate, online, now, self.direction, owed, delay)
        if leftover <= math.radians(REPLAN_DEG) or self.replans >= MAX_REPLANS:
            return None
        self.replans += 1
        return "replan"

    def _owed_mps(self, cycle: Cycle) -> float:
        """The velocity the drive still owes the setpoint (magnitude): the setpoint of now
        (about to be written) against the speed measured now. A drive that follows owes
        its delay's worth of the setpoint's change; one that held its speed, more."""
        measured = cycle.inputs.speed_mps * (self.direction or 1)
        return self.online.peek(cycle.now) - measured

    def _submit(self, request_id: str, spec: PlanRequestSpec) -> None:
        self.planner.submit(
            PlanRequest(
                request_id=request_id,
                crane=self.canceller.crane,
                l1=spec.l1,
                dt=spec.dt,
                v0=spec.v0,
                v_target=spec.v_target,
                v_lo=spec.v_lo,
                v_hi=spec.v_hi,
                modal0=spec.modal0,
                max_steps=spec.max_steps,
                base=spec.base,
                x_window=spec.x_window,
                hint=spec.hint,
            )
        )

    def idle_step(self, now: float, inputs: AxisInputs | None) -> None:
        """A cycle in which nothing may move (a fault, or no reading): only the buttons'
        release is noted, so that a start after the reset needs a fresh press."""
        if inputs is not None and not (inputs.forward or inputs.reverse):
            self.armed = True
        self.speed_mps = 0.0
        self.watch.planned(now, 0.0)

    def _take(self, event: AxisEvent, cycle: Cycle) -> bool:
        """Take ``event``'s row: its action, then its mode. True: the cycle goes on."""
        row = axis_row(self.mode, event)
        self.transitions.append(AxisTransition(self.mode, event, row.next))
        _ACTIONS[row.action](self, cycle)
        self.mode = row.next
        return row.then

    # -- events: what this cycle's reading means in the current mode -----------------------

    def _event(self, cycle: Cycle) -> AxisEvent:
        return _CLASSIFIERS[self.mode](self, cycle)

    def _note_controls(self, cycle: Cycle) -> None:
        """The speed reference and both buttons, read once per cycle in every mode but a
        held start's (which keeps what it started with)."""
        cycle.reference_ok = self._take_reference(cycle.inputs.speed_reference)
        if cycle.both:
            self.refusal = FaultCode.BOTH_BUTTONS

    def _stop(self, cycle: Cycle) -> bool:
        released = self.positioning is not None and not cycle.inputs.go_to_target
        return (
            cycle.shared.stop_requested or cycle.both or not cycle.shared.remote_enable or released
        )

    def _refused(self, cycle: Cycle, reason: FaultCode) -> AxisEvent:
        cycle.reason = reason
        return AxisEvent.REFUSED

    def _rest_event(self, cycle: Cycle) -> AxisEvent:
        self._note_controls(cycle)
        if cycle.shared.settle_requested and not cycle.pressed:
            return self._settle_event(cycle)
        stop = self._stop(cycle)
        if cycle.inputs.go_to_target and not cycle.pressed:
            return self._target_event(cycle, stop)
        if stop or cycle.wanted == 0:
            if not cycle.shared.remote_enable and cycle.pressed:
                return self._refused(cycle, FaultCode.NOT_ENABLED)
            return AxisEvent.NOTHING
        if not self.armed:
            return AxisEvent.NOTHING
        refusal = self._start_refusal(cycle)
        if refusal is not FaultCode.NONE:
            return self._refused(cycle, refusal)
        if self.drive_gate.must_wait(cycle.inputs.drive_enabled):
            return AxisEvent.PRESS_AWAIT_DRIVE
        return AxisEvent.PRESS

    def _target_event(self, cycle: Cycle, stop: bool) -> AxisEvent:
        """At rest with go_to_target held (no button): why a move could not run, or its
        start on the rising edge (like a press, it needs the buttons seen released since a
        fault)."""
        reason = self._target_refusal(cycle.inputs)
        if reason is FaultCode.NONE:
            reason = self._start_refusal(cycle)
        if reason is not FaultCode.NONE:
            return self._refused(cycle, reason)
        if not (cycle.go_edge and not stop and self.armed):
            return AxisEvent.NOTHING
        limits = self.settings.positioning
        assert limits is not None  # _target_refusal refused a profile without limits
        if abs(cycle.inputs.target_position_m - cycle.inputs.position_m) <= limits.tolerance_m:
            return AxisEvent.NOTHING  # already there
        if self.drive_gate.must_wait(cycle.inputs.drive_enabled):
            return AxisEvent.GO_AWAIT_DRIVE
        return AxisEvent.GO

    def _settle_event(self, cycle: Cycle) -> AxisEvent:
        """A settle request at rest: refused (and why), nothing to do, or SETTLE."""
        reason = self._settle_refusal(cycle)
        if reason is not FaultCode.NONE:
            self.canceller.note(cycle.now, reason)
            return self._refused(cycle, reason)
        estimate = cycle.estimate
        assert estimate is not None  # _settle_refusal refused a cycle without one
        if estimate.plant.swing_amplitude(estimate.modal) < math.radians(SETTLE_DEG):
            return AxisEvent.NOTHING
        if not estimate.trusted:
            self.canceller.note(cycle.now, FaultCode.SWAY_ESTIMATE_UNTRUSTED)
            return self._refused(cycle, FaultCode.SWAY_ESTIMATE_UNTRUSTED)
        return AxisEvent.SETTLE

    def _settle_refusal(self, cycle: Cycle) -> FaultCode:
        limits, inputs = self.settings.positioning, cycle.inputs
        if (
            cycle.estimate is None
            or limits is None
            or not math.isfinite(inputs.position_m)
            or not self.shaper.anti_sway
            or self._stop(cycle)
            or not (cycle.rope_ok and inputs.drive_ready)
            or abs(inputs.speed_mps) > SETTLE_STANDSTILL_MPS  # still coasting to rest
            or (self.settings.shaping.settle_hold_to_run and not cycle.shared.settle_held)
        ):
            return FaultCode.SETTLE_REFUSED
        return FaultCode.NONE

    def _settling_event(self, cycle: Cycle) -> AxisEvent:
        """A settle move: stopped by a stop or a press; at rest again once its plan has
        run, or at once if neither direction's plan came (in time)."""
        released = self.settings.shaping.settle_hold_to_run and not cycle.shared.settle_held
        if self._stop(cycle) or cycle.pressed or released:
            return AxisEvent.STOP
        canceller, now = self.canceller, cycle.now
        if not canceller.settle_requests:
            return AxisEvent.NOTHING if self.online.in_transition(now) else AxisEvent.ARRIVED
        for answer in cycle.answers:
            done, chosen = canceller.take_settle_answer(answer.request_id, answer.accel)
            if done and chosen is None:
                canceller.note(now, FaultCode.SWAY_CANCEL_INFEASIBLE)
                return AxisEvent.ARRIVED
            if chosen is not None:
                pending, accel = chosen
                if now >= pending.start:
                    canceller.note(now, FaultCode.SWAY_PLAN_LATE)
                    return AxisEvent.ARRIVED
                self.direction = pending.direction
                self.online.adopt(
                    VelocityPlan.of(pending.start, self.control.cycle_s, 0.0, np.array(accel))
                )
                canceller.adopted += 1
                return AxisEvent.NOTHING
        if now >= canceller.settle_requests[0].start:
            canceller.settle_requests = []
            canceller.note(now, FaultCode.SWAY_PLAN_LATE)
            return AxisEvent.ARRIVED
        return AxisEvent.NOTHING

    def _enabling_event(self, cycle: Cycle) -> AxisEvent:
        """A held start: given up if released or stopped (both buttons release a press;
        go_to_target held keeps its start), begun once the drive is enabled."""
        if cycle.shared.stop_requested or not cycle.shared.remote_enable:
            return AxisEvent.STOP
        if self.mode is AxisMode.ENABLING_TO_TARGET:
            held = cycle.inputs.go_to_target
        else:
            held = cycle.wanted == self.direction
        if not held:
            return AxisEvent.RELEASED
        return AxisEvent.DRIVE_ENABLED if cycle.inputs.drive_enabled else AxisEvent.HELD

    def _arrived(self, cycle: Cycle) -> bool:
        return self.online.target == 0.0 and not self.online.in_transition(cycle.now)

    def _moving_event(self, cycle: Cycle) -> AxisEvent:
        if self._arrived(cycle):
            return AxisEvent.ARRIVED
        self._note_controls(cycle)
        if self._stop(cycle):
            return AxisEvent.STOP
        return AxisEvent.HELD if cycle.wanted == self.direction else AxisEvent.RELEASED

    def _positioning_event(self, cycle: Cycle) -> AxisEvent:
        if self._arrived(cycle):
            return AxisEvent.ARRIVED
        self._note_controls(cycle)
        return AxisEvent.STOP if self._stop(cycle) else AxisEvent.HELD

    def _stopping_event(self, cycle: Cycle) -> AxisEvent:
        if self._arrived(cycle):
            return AxisEvent.ARRIVED
        self._note_controls(cycle)
        return AxisEvent.STOP if self._stop(cycle) else AxisEvent.NOTHING

    # -- guards: why a start may not begin ----------------------------------------------------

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

    def _start_refusal(self, cycle: Cycle) -> FaultCode:
        """Why a start (button or go-to-target) may not begin now; NONE if it may."""
        payload_refusal = self._payload_refusal()
        if payload_refusal is not FaultCode.NONE:
            return payload_refusal
        if not cycle.rope_ok:
            return cycle.rope_refusal
        if not cycle.inputs.drive_ready:
            return FaultCode.DRIVE_NOT_READY_AT_START
        if not cycle.reference_ok:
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

    # -- actions: the table's ``AxisAction`` ---------------------------------------------------

    def _halt(self) -> None:
        self.online.reset()
        self.canceller.drop()
        self.recheck_at, self.replans = None, 0
        self.drive_gate.cancel()
        self.direction = 0
        self.armed = False
        self.rope_used = None
        self.positioning = None
        self.speed_mps = 0.0
        self.clamped = False

    def _end_move(self, _: Cycle) -> None:
        self.direction, self.rope_used, self.positioning = 0, None, None
        self.canceller.drop()
        self.recheck_at, self.replans = None, 0

    def _stop_move(self, cycle: Cycle) -> None:
        self._decelerate(cycle)
        if self.mode is AxisMode.SETTLING:
            self.canceller.drop()
            if self.online.plan is not None:
                self.online.fold(cycle.now, self._transition_length(cycle))
        self.armed = False
        self.positioning = None

    def _settle(self, cycle: Cycle) -> None:
        """Ask for both directions' settle moves inside the travel window (from here)."""
        estimate, limits, plan = cycle.estimate, self.settings.positioning, self.active_plan
        assert estimate is not None and limits is not None and plan is not None
        x = cycle.inputs.position_m
        window = (limits.travel_min_m - x, limits.travel_max_m - x)
        self.rope_used = estimate.plant.l1
        self.direction = 0
        self.drive_gate.start_at_once()
        for request_id, spec in self.canceller.settle_request(
            cycle.now, estimate, window, plan.v_max
        ):
            self._submit(request_id, spec)

    def _decelerate(self, cycle: Cycle) -> None:
        if self.online.target != 0.0:
            self.online.command(cycle.now, 0.0, self._transition_length(cycle))

    def _cruise(self) -> float:
        plan = self.active_plan
        return (plan.v_max if plan is not None else 0.0) * self.speed_reference

    def _follow_reference(self, cycle: Cycle) -> None:
        cruise = self._cruise()
        if self.online.target == cruise:
            return
        if self.online.target != 0.0 and self.online.in_transition(cycle.now):
            return  # a reference change waits for the running steps: accelerations never add
        self.online.command(cycle.now, cruise, self._transition_length(cycle))

    def _decelerate_in_time(self, cycle: Cycle) -> None:
        """Schedule the decelerating step once it falls within the next two cycles, at the
        moment that ends the move on the target for the rope length of now (the two steps'
        lags differ when the hoist moved in between)."""
        move, now = self.positioning, cycle.now
        assert move is not None
        if move.decelerating or now + 2 * self.control.cycle_s < move.start + move.hold_s:
            return
        l1 = self._transition_length(cycle)
        decel_lag = lag(self.shaper.transition_for(l1, move.peak_mps))
        at = move.start + move.hold_s + move.accel_lag_s - decel_lag
        self.online.command(max(at, now), 0.0, l1)
        move.decelerating = True

    def _start(self, cycle: Cycle) -> None:
        self.direction = cycle.wanted
        self.rope_used = self._planned_length(cycle.shared)
        self.drive_gate.start_at_once()
        self.online.command(cycle.now, self._cruise(), self.rope_used)

    def _hold_start(self, cycle: Cycle) -> None:
        self.direction = cycle.wanted
        self.rope_used = self._planned_length(cycle.shared)
        self.drive_gate.hold(cycle.now, self._cruise(), self.rope_used)

    def _plan_go(self, cycle: Cycle) -> float:
        """The point-to-point move to the target for the rope length of now: sets it up
        (direction, rope, ``positioning``) and returns its peak speed."""
        plan = self.active_plan
        assert plan is not None  # _start_refusal refused an unknown payload
        distance = cycle.inputs.target_position_m - cycle.inputs.position_m
        l1 = self._planned_length(cycle.shared)
        move = plan_point_to_point(
            self.shaper, l1, abs(distance), plan.v_max * self.speed_reference
        )
        self.direction = 1 if distance > 0 else -1
        self.rope_used = l1
        self.positioning = Positioning(
            cycle.inputs.target_position_m,
            cycle.now,
            abs(distance),
            move.peak_mps,
            move.hold_s,
            move.accel_lag_s,
        )
        return move.peak_mps

    def _go(self, cycle: Cycle) -> None:
        peak = self._plan_go(cycle)
        self.drive_gate.start_at_once()
        assert self.rope_used is not None
        self.online.command(cycle.now, peak, self.rope_used)

    def _hold_go(self, cycle: Cycle) -> None:
        peak = self._plan_go(cycle)
        assert self.rope_used is not None
        self.drive_gate.hold(cycle.now, peak, self.rope_used)

    def _begin(self, cycle: Cycle) -> None:
        speed, rope = self.drive_gate.release(cycle.now)
        self.rope_used = self._planned_length(cycle.shared) if cycle.rope_ok else rope
        self.online.command(cycle.now, speed, self.rope_used)

    def _begin_go(self, cycle: Cycle) -> None:
        speed, rope = self.drive_gate.release(cycle.now)
        assert self.positioning is not None
        self.positioning.start = cycle.now  # its plan was made for that rope length
        self.rope_used = rope
        self.online.command(cycle.now, speed, rope)

    def _give_up(self, _: Cycle) -> None:
        self.drive_gate.cancel()
        self.direction, self.rope_used, self.positioning = 0, None, None

    def _give_up_stopped(self, cycle: Cycle) -> None:
        self._give_up(cycle)
        self.armed = False

    def _report(self, cycle: Cycle) -> None:
        self.refusal = cycle.reason

    def _nothing(self, _: Cycle) -> None:
        pass

    # -- outputs ---------------------------------------------------------------------------

    def state(self, now: float, faulted: bool, enabled: bool) -> GatewayState:
        mode = self.mode
        if faulted:
            return GatewayState.FAULT
        if mode is AxisMode.REST:
            return GatewayState.IDLE if enabled else GatewayState.DISABLED
        if mode is AxisMode.STOPPING:
            return GatewayState.STOPPING
        if mode is AxisMode.SETTLING:
            return GatewayState.SETTLING
        if mode in (AxisMode.ENABLING, AxisMode.ENABLING_TO_TARGET):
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
        self.clamped = command.clamped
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


_CLASSIFIERS: dict[AxisMode, Callable[[AxisController, Cycle], AxisEvent]] = {
    AxisMode.REST: AxisController._rest_event,
    AxisMode.ENABLING: AxisController._enabling_event,
    AxisMode.ENABLING_TO_TARGET: AxisController._enabling_event,
    AxisMode.MOVING: AxisController._moving_event,
    AxisMode.POSITIONING: AxisController._positioning_event,
    AxisMode.STOPPING: AxisController._stopping_event,
    AxisMode.SETTLING: AxisController._settling_event,
}

# HALT needs no reading: a fault may be latched outside the cycle (``halt``).
_WITHOUT_READING: dict[AxisAction, Callable[[AxisController], None]] = {
    AxisAction.HALT: AxisController._halt,
}

_ACTIONS: dict[AxisAction, Callable[[AxisController, Cycle], None]] = {
    AxisAction.END_MOVE: AxisController._end_move,
    AxisAction.STOP: AxisController._stop_move,
    AxisAction.DECELERATE: AxisController._decelerate,
    AxisAction.FOLLOW_REFERENCE: AxisController._follow_reference,
    AxisAction.DECELERATE_IN_TIME: AxisController._decelerate_in_time,
    AxisAction.START: AxisController._start,
    AxisAction.HOLD_START: AxisController._hold_start,
    AxisAction.GO: AxisController._go,
    AxisAction.HOLD_GO: AxisController._hold_go,
    AxisAction.BEGIN: AxisController._begin,
    AxisAction.BEGIN_GO: AxisController._begin_go,
    AxisAction.GIVE_UP: AxisController._give_up,
    AxisAction.GIVE_UP_STOPPED: AxisController._give_up_stopped,
    AxisAction.SETTLE: AxisController._settle,
    AxisAction.REPORT: AxisController._report,
    AxisAction.NONE: AxisController._nothing,
}
