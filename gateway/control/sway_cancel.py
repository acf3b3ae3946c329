"""Transitions that start from what is there: sway present, a drive that lagged, a settle.

Every method plans its transitions for a load hanging still. Where the observer
(``gateway.control.sway_observer``) sees swing the transition must cancel as well, or the
motion lagged the plan (the drive held its speed, a late cycle), the rest of the
transition is solved again from the estimate as one LP (``gateway.physics.transition_lp``:
the initial modal state on the right-hand side), off the cycle's loop
(``transition_planner``). The request is for a moment a lead ahead (``LEAD_S`` and the
longer leads of the searches that take more LPs): until then the
setpoint follows what the method planned (so a button still reaches the setpoint at
once), the state at that moment is predicted from the estimate and the setpoint in
between, and an answer that arrives in time takes over there (``OnlineShaper.adopt``).

- The methods' own shapes stay as planned where nothing is there to cancel (below
  ``CANCEL_DEG``): a plan is "the method's shape plus a correction" (the LP stays close
  to the shape's remaining accelerations in total |a - shape|, at least as long), for the
  braking methods their minimum time from the state.
- A replan is asked for when the transition, executed as planned from the estimate, would
  end with more than ``REPLAN_DEG``; at most one request is out at a time.
- ``settle`` at rest: the shortest move (one direction, the shorter of the two) inside the
  travel window that leaves both modes at rest.
- An estimate the observer does not trust (no sensor, long after the motion that excited
  the swing: the phase is unknown) is never acted on: the reason is reported instead.

Velocities here are magnitudes in the axis's travel direction, as the axis plans them;
the physical modal state is multiplied by the direction (the model is linear and odd).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gateway.codes import FaultCode
from gateway.physics.modal_plant import ModalPlant
from gateway.physics.model import FloatArray
from gateway.physics.params import CraneParams
from gateway.shaping.online import OnlineShaper
from gateway.shaping.velocity_plan import VelocityPlan

# Request to takeover, by what the planner has to do (measured on a loaded 2-core host,
# docs/benchmarks.md): the method's shape plus a correction is 1-3 LPs (30-100 ms); a
# minimum-time plan (a braking method's, a settle move's two directions) 8-25 LPs.
LEAD_S = 0.3
MIN_TIME_LEAD_S = 0.6
SETTLE_LEAD_S = 1.0
CANCEL_DEG = 0.01  # swing below this at a transition's start is left to the method
REPLAN_DEG = 0.01  # a transition predicted to end with more is solved again
SETTLE_DEG = 0.005  # a settle request with less swing than this has nothing to do
MAX_PERIODS = 4.0  # the longest plan asked for, in first-mode periods
# The motion lags the plan where the drive owes the setpoint more than LAG_S at a_max (a
# drive following within its usual one or two cycles owes a tenth of that); from then on
# in the transition, a predicted leftover above REPLAN_DEG asks for a replan.
LAG_S = 0.1
MAX_REPLANS = 3  # per transition: each from a better estimate, never a loop
RESIDUAL_STEP_S = 0.01  # the remaining setpoint sampled this fine for that prediction
NOTICE_S = 1.0  # how long a report of the planner's stays on the PLC's fault code


@dataclass(frozen=True)
class SwayEstimate:
    """The observer's estimate of one plane where it has a model of it (a rope length):
    ``modal`` (2, 2) rows mode, [eta, eta'], at ``plant``'s l1."""

    modal: FloatArray
    plant: ModalPlant
    trusted: bool


@dataclass
class _Pending:
    request_id: str
    start: float
    v0: float
    direction: int
    commanded_at: float | None
    kind: str  # "cancel", "replan", "settle"


@dataclass(frozen=True)
class PlanRequestSpec:
    """What the axis asks the planner (``transition_planner.PlanRequest`` without id)."""

    l1: float
    dt: float
    v0: float
    v_target: float
    v_lo: float
    v_hi: float
    modal0: tuple[float, float, float, float]
    max_steps: int
    base: tuple[float, ...] | None
    x_window: tuple[float, float] | None
    hint: int | None = None


def caught_up(
    estimate: SwayEstimate, direction: int, owed_mps: float, delay_s: float
) -> FloatArray:
    """The modal state (magnitude coordinates) ``delay_s`` from now, when the trolley has
    done what the setpoint asked until now: the estimate is of the motion made, and the
    drive follows its setpoint ``delay_s`` late (its response and the cycle's hold), so it
    still owes ``owed_mps``, spread over that delay."""
    plant = estimate.plant
    modal = np.asarray(estimate.modal, dtype=np.float64) * direction
    if delay_s <= 0.0:
        shifted = modal.copy()
        shifted[:, 1] += plant.beta * owed_mps
        return shifted
    return plant.step(modal, owed_mps / delay_s, delay_s)


def predict(
    estimate: SwayEstimate,
    online: OnlineShaper,
    now: float,
    start: float,
    dt: float,
    direction: int,
    owed_mps: float,
    delay_s: float,
) -> FloatArray:
    """The modal state (magnitude coordinates) the setpoint from ``start`` on acts on:
    caught up with the setpoint until now, then the setpoint's accelerations up to
    ``start`` (all of it ``delay_s`` later in the trolley's time)."""
    plant = estimate.plant
    modal = caught_up(estimate, direction, owed_mps, delay_s)
    steps = max(0, round((start - now) / dt))
    for k in range(steps):
        t0 = now + k * dt
        accel = (online.peek(t0 + dt) - online.peek(t0)) / dt
        modal = plant.step(modal, accel, dt)
    return modal


def remaining_accel(online: OnlineShaper, start: float, dt: float) -> tuple[float, ...]:
    """The setpoint's accelerations from ``start`` until the running transitions end."""
    end = online.end_of_transitions()
    steps = max(0, math.ceil((end - start) / dt - 1e-9))
    times = start + dt * np.arange(steps + 1)
    v = np.array([online.peek(float(t)) for t in times])
    return tuple(float(a) for a in np.diff(v) / dt)


def end_residual(
    estimate: SwayEstimate,
    online: OnlineShaper,
    now: float,
    direction: int,
    owed_mps: float,
    delay_s: float,
) -> float:
    """|mode 1| + |mode 2| (rad) the running transition leaves if the rest of it is
    executed from the estimate now (``caught_up``), on the linear model."""
    plant = estimate.plant
    modal = caught_up(estimate, direction, owed_mps, delay_s)
    dt = RESIDUAL_STEP_S
    accel = np.array(remaining_accel(online, now, dt))
    edges = dt * np.arange(len(accel) + 1, dtype=np.float64)
    final = plant.free_final(modal, float(edges[-1])) + plant.final_rows(edges) @ accel
    return plant_swing(final)


def plant_swing(rows: FloatArray) -> float:
    """|mode 1| + |mode 2| for a state in the rows of ``ModalPlant.final_rows``."""
    return float(np.hypot(rows[:2], rows[2:]).sum())


class SwayCanceller:
    """One axis's requests to the planner and the answers it adopts (no I/O, no clock)."""

    def __init__(self, axis: str, crane: CraneParams, cycle_s: float, response_s: float) -> None:
        self.axis = axis
        self.crane = crane
        self.dt = cycle_s
        # the trolley follows the setpoint this late: the drive's response, and half a
        # cycle for the setpoint held from one cycle to the next
        self.delay_s = response_s + 0.5 * cycle_s
        self.pending: _Pending | None = None
        self.settle_requests: list[_Pending] = []
        self.settle_answers: list[tuple[_Pending, tuple[float, ...]]] = []
        self.notice = FaultCode.NONE
        self._notice_until = -math.inf
        self._next_id = 0
        self.adopted = 0  # plans taken over (for /state and the tests)
        self.late = 0  # answers that came after their moment

    def note(self, now: float, code: FaultCode) -> None:
        self.notice, self._notice_until = code, now + NOTICE_S

    def current_notice(self, now: float) -> FaultCode:
        return self.notice if now < self._notice_until else FaultCode.NONE

    def max_steps(self, plant: ModalPlant) -> int:
        return math.ceil(MAX_PERIODS * plant.period_s() / self.dt)

    def new_id(self) -> str:
        self._next_id += 1
        return f"{self.axis}:{self._next_id}"

    def drop(self) -> None:
        """The move ended or was dropped: nothing pending applies any more."""
        self.pending = None
        self.settle_requests = []
        self.settle_answers = []

    # -- requests -------------------------------------------------------------------------

    def cancel_request(
        self,
        now: float,
        online: OnlineShaper,
        estimate: SwayEstimate,
        direction: int,
        pending_mps: float,
        kind: str,
        braking_method: bool,
        v_max: float,
    ) -> tuple[str, PlanRequestSpec] | None:
        """A request to take the running transition over from the state ``LEAD_S`` ahead,
        or None where it has ended by then (nothing to take over). The plan may use the
        whole 0 .. v_max: a window of only the step's own speeds leaves a transition that
        starts near its target no room to cancel anything."""
        lead = MIN_TIME_LEAD_S if braking_method else LEAD_S
        start = now + self.dt * math.ceil(lead / self.dt - 1e-9)
        if online.end_of_transitions() <= start:
            return None
        plant = estimate.plant
        modal = predict(estimate, online, now, start, self.dt, direction, pending_mps, self.delay_s)
        v0, target = online.peek(start), online.target
        remaining = remaining_accel(online, start, self.dt)
        spec = PlanRequestSpec(
            l1=plant.l1,
            dt=self.dt,
            v0=v0,
            v_target=target,
            v_lo=0.0,
            v_hi=max(v_max, v0, target),
            modal0=_flat(modal),
            max_steps=self.max_steps(plant),
            base=None if braking_method else remaining,
            x_window=None,
            hint=len(remaining),
        )
        request_id = self.new_id()
        self.pending = _Pending(request_id, start, v0, direction, online.commanded_at, kind)
        return request_id, spec

    def settle_request(
        self, now: float, estimate: SwayEstimate, window: tuple[float, float], v_max: float
    ) -> list[tuple[str, PlanRequestSpec]]:
        """Both directions' settle moves from the free swing ``SETTLE_LEAD_S`` ahead, the
        window relative to the position now (the shorter feasible answer is taken)."""
        start = now + self.dt * math.ceil(SETTLE_LEAD_S / self.dt - 1e-9)
        plant = estimate.plant
        free = plant.free(np.asarray(estimate.modal, dtype=np.float64), start - now + self.delay_s)
        specs = []
        self.settle_requests, self.settle_answers = [], []
        for direction in (1, -1):
            low, high = window if direction == 1 else (-window[1], -window[0])
            spec = PlanRequestSpec(
                l1=plant.l1,
                dt=self.dt,
                v0=0.0,
                v_target=0.0,
                v_lo=0.0,
                v_hi=v_max,
                modal0=_flat(free * direction),
                max_steps=self.max_steps(plant),
                base=None,
                x_window=(low, high),
                hint=math.ceil(0.5 * plant.period_s() / self.dt),
            )
            request_id = self.new_id()
            self.settle_requests.append(_Pending(request_id, start, 0.0, direction, None, "settle"))
            specs.append((request_id, spec))
        return specs

    # -- answers --------------------------------------------------------------------------

    def take_answer(
        self,
        now: float,
        online: OnlineShaper,
        request_id: str,
        accel: tuple[float, ...] | None,
    ) -> VelocityPlan | None:
        """Adopt the pending plan's answer if it is in time and still applies (the plan
        adopted, else None)."""
        pending = self.pending
        if pending is None or pending.request_id != request_id:
            return None
        self.pending = None
        if accel is None:
            self.note(now, FaultCode.SWAY_CANCEL_INFEASIBLE)
            return None
        if now >= pending.start:
            self.late += 1
            self.note(now, FaultCode.SWAY_PLAN_LATE)
            return None
        if online.commanded_at != pending.commanded_at:
            return None  # the operator changed the target since: that command asked again
        plan = VelocityPlan.of(pending.start, self.dt, pending.v0, np.array(accel))
        online.adopt(plan)
        self.adopted += 1
        return plan

    def take_settle_answer(
        self, request_id: str, accel: tuple[float, ...] | None
    ) -> tuple[bool, tuple[_Pending, tuple[float, ...]] | None]:
        """Collect both directions' answers: (False, None) while one is missing; then
        (True, the shorter feasible one, or None where neither is)."""
        for pending in self.settle_requests:
            if pending.request_id == request_id:
                self.settle_answers.append((pending, accel if accel is not None else ()))
        if len(self.settle_answers) < len(self.settle_requests):
            return False, None
        feasible = [(p, a) for p, a in self.settle_answers if a]
        self.settle_requests, self.settle_answers = [], []
        if not feasible:
            return True, None
        return True, min(feasible, key=lambda answer: len(answer[1]))

    def overdue(self, now: float) -> bool:
        """A pending request's moment has passed without an answer."""
        late = self.pending is not None and now >= self.pending.start
        if late:
            self.pending = None
            self.late += 1
            self.note(now, FaultCode.SWAY_PLAN_LATE)
        return late


def _flat(modal: FloatArray) -> tuple[float, float, float, float]:
    m = np.asarray(modal, dtype=np.float64)
    return (float(m[0, 0]), float(m[0, 1]), float(m[1, 0]), float(m[1, 1]))
