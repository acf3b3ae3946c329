"""Velocity control as a shaper: the form the control loop calls every cycle.

The operator's command is a sequence of velocity steps. Each step dv at time t_k starts a
transition dv * s_k(t - t_k), with s_k the method's shape at the rope length of that
moment; the setpoint is the sum. On the linear model every transition leaves zero
residual, so their sum does too: releasing during acceleration, pressing again during
deceleration and point-to-point moves all stay calm, and because each s_k rises
monotonically from 0 to 1 the setpoint stays between 0 and v_max.

A step from a steady speed (nothing running) gets the shape for its own size
(``Shaper.transition_for``): a speed-reference change of a quarter of v_max is planned at
the drive's full a_max, not as a quarter of the full step's acceleration. A step commanded
while others run gets the full step's shape, as every step did before: the faster shapes
rise at least as fast as it at every moment, so no later step overtakes an earlier one and
the setpoint stays between the targets (with the same shape for both, that is the argument
above). The supervisor holds a speed-reference change until the running steps have ended,
so the accelerations of two steps of one sign never add up.

Two kinds of transition are never summed:

- a shape that brakes (``TransitionShape.monotone`` False: ``optimal``, ``robust``): its
  sum with a later step can leave 0 .. v_max. A command while one runs folds the setpoint
  at its present value and steps from there with the method's shape for that step alone
  (within 0 .. 1 of it, so between the two speeds; the button reaches the setpoint at
  once); the transition planner then solves the rest from the present state as one
  problem (``gateway.control.sway_cancel``);
- a ``VelocityPlan`` (a transition solved from the present state): it *is* the setpoint
  from its start on (``adopt``). A command while it runs folds the same way, with the
  method's own shape for the step from the present value.
"""

from __future__ import annotations

from dataclasses import dataclass

from gateway.shaping.methods import Shaper
from gateway.shaping.shape import TransitionShape
from gateway.shaping.velocity_plan import VelocityPlan

# A plan adopted at a moment must start from the setpoint there (it was solved from the
# value the running transitions give then): more than this apart is a planner's mistake.
ADOPT_TOLERANCE_MPS = 1e-6


@dataclass(frozen=True)
class ActiveTransition:
    start: float
    dv: float
    shape: TransitionShape
    end: float


class OnlineShaper:
    """Sum of shaped velocity steps, evaluated at any time."""

    def __init__(self, shaper: Shaper) -> None:
        self.shaper = shaper
        self._base = 0.0
        self._target = 0.0
        self._active: list[ActiveTransition] = []
        # adopted plans by start: each takes over from the one before at its start
        self._plans: list[VelocityPlan] = []
        self.commanded_at: float | None = None  # the last command that changed the target
        self.folded_at: float | None = None  # the last command that had to fold (see above)

    @property
    def target(self) -> float:
        """The velocity the command asks for once all transitions have finished."""
        return self._target

    @property
    def transitions(self) -> tuple[ActiveTransition, ...]:
        """The steps not yet folded into the base (all of them until ``setpoint`` runs)."""
        return tuple(self._active)

    @property
    def plan(self) -> VelocityPlan | None:
        """The last plan adopted, pending (t < start) or running, until it has ended."""
        return self._plans[-1] if self._plans else None

    def in_transition(self, t: float) -> bool:
        if self._plans:
            return t < self._plans[-1].end  # the plans replaced what ran before them
        return any(tr.end > t for tr in self._active)

    def end_of_transitions(self) -> float:
        """When the running transitions (or the plans that replaced them) end."""
        if self._plans:
            return self._plans[-1].end
        return max((tr.end for tr in self._active), default=float("-inf"))

    def sums_safely(self, t: float) -> bool:
        """Whether a step commanded at ``t`` may be summed with what runs (see the module
        docstring): nothing runs, or only monotone shapes do."""
        if self._plans and t < self._plans[-1].end:
            return False
        return all(tr.shape.monotone for tr in self._active if tr.end > t)

    def _plan_at(self, t: float) -> VelocityPlan | None:
        """The plan in charge at ``t``: the last adopted one that has started by then."""
        started = [plan for plan in self._plans if plan.start <= t]
        return started[-1] if started else None

    def peek(self, t: float) -> float:
        """The setpoint at ``t`` without folding anything (``t`` not before the last
        ``setpoint`` call): what the running transitions give there."""
        plan = self._plan_at(t)
        if plan is not None:
            return plan.value(t)
        v = self._base
        for tr in self._active:
            v += tr.dv if t > tr.end else tr.dv * tr.shape.value(t - tr.start)
        return v

    def adopt(self, plan: VelocityPlan) -> None:
        """From ``plan.start`` on the setpoint is ``plan`` (until then, what runs now): it
        must start from what runs there and end on the target. A plan adopted earlier
        that would start later is dropped: this one was solved from a newer state."""
        there = self.peek(plan.start)
        if abs(there - plan.v0) > ADOPT_TOLERANCE_MPS or (
            abs(plan.v_end - self._target) > ADOPT_TOLERANCE_MPS
        ):
            raise ValueError(
                f"a plan from {plan.v0:.6f} to {plan.v_end:.6f} m/s cannot take over at "
                f"{plan.start:.3f} s from {there:.6f} m/s towards {self._target:.6f} m/s"
            )
        self._plans = [kept for kept in self._plans if kept.start < plan.start] + [plan]

    def transition_started_at(self) -> float | None:
        """Start of the oldest transition still running (None when at rest or cruising)."""
        return self._active[0].start if self._active else None

    def command(self, t: float, v_target: float, l1: float) -> float:
        """Ask for ``v_target`` from time ``t`` on; l1 is the rope length at this moment.
        Returns when the transition ends (``t`` itself when there is nothing to change)."""
        dv = v_target - self._target
        if dv == 0.0:
            return t
        self.commanded_at = t
        if not self.sums_safely(t):
            return self._fold_and_step(t, v_target, l1)
        steady = not self.in_transition(t)
        shape = self.shaper.transition_for(l1, dv) if steady else self.shaper.transition(l1)
        self._active.append(ActiveTransition(t, dv, shape, t + shape.duration))
        self._target = v_target
        return t + shape.duration

    def _fold_and_step(self, t: float, v_target: float, l1: float) -> float:
        """Freeze the setpoint at its value at ``t`` and step from there to ``v_target``
        with the method's shape for that step: alone, it stays between the two values
        (every method's unit shape stays within 0 .. 1, braking or not); summed with what
        ran, a braking one might not."""
        self.folded_at = t
        v_now = self.peek(t)
        self._base, self._active, self._plans = v_now, [], []
        dv = v_target - v_now
        self._target = v_target
        if dv == 0.0:
            return t
        shape = self.shaper.transition_for(l1, dv)
        self._active.append(ActiveTransition(t, dv, shape, t + shape.duration))
        return t + shape.duration

    def fold(self, t: float, l1: float) -> float:
        """Leave the running plan at ``t`` for a step from its present value to the
        target (a stop of a settle move, whose target is already 0)."""
        if not self._plans:
            return self.end_of_transitions()
        self.commanded_at = t
        return self._fold_and_step(t, self._target, l1)

    def setpoint(self, t: float) -> float:
        """Velocity setpoint at time ``t`` (t must not go backwards between calls)."""
        while len(self._plans) > 1 and self._plans[1].start <= t:
            self._plans.pop(0)  # taken over by the next
        if self._plans and t >= self._plans[0].start:
            plan = self._plans[0]
            if t <= plan.end or len(self._plans) > 1:
                return plan.value(t)
            self._base, self._active, self._plans = plan.v_end, [], []
        while self._active and self._active[0].end < t:
            self._base += self._active.pop(0).dv  # finished: s = 1 from now on
        v = self._base
        for tr in self._active:
            v += tr.dv * tr.shape.value(t - tr.start)
        return v

    def reset(self) -> None:
        """Forget every transition: only after the trolley is known to be at rest."""
        self._base = 0.0
        self._target = 0.0
        self._active.clear()
        self._plans = []
        self.commanded_at = None
        self.folded_at = None
