"""The closed-form and ERL shapers behind one interface: a unit velocity step ->
TransitionShape.

`compare`, the benchmarks and the control loop all ask a shaper for ``transition(l1)``
and treat the answer alike. The rope length is the one the transition is planned for; a
shaper that needs a table refuses lengths outside it. Which name builds which shaper, and
which table it needs, is ``gateway.shaping.registry``.
"""

from __future__ import annotations

import abc
import math

import numpy as np

from gateway.physics.erl_table import ErlTable
from gateway.physics.modes import linear_modes
from gateway.physics.params import CraneParams
from gateway.physics.two_pulse import (
    PulsePair,
    exact_pulses,
    first_pulse_end,
    mode_null_blocks,
    pair_blocks,
    paper_pulses,
)
from gateway.shaping.shape import Segment, TransitionShape, rectangles


class Shaper(abc.ABC):
    """Turns a unit velocity step at rope length l1 into a transition shape."""

    name: str
    anti_sway: bool = True
    # Its shapes may brake (not monotone): the online shaper never sums two of them, and a
    # transition taken over mid-way is solved for the minimum time, not around the shape.
    brakes: bool = False

    def __init__(self, crane: CraneParams) -> None:
        self.crane = crane

    @abc.abstractmethod
    def transition(self, l1: float) -> TransitionShape: ...

    def transition_for(self, l1: float, dv: float) -> TransitionShape:
        """The unit shape for a step of |dv| m/s (a speed-reference change, a short
        positioning move). ``transition`` is planned for a full 0 -> v_max step; a method
        that can serve a smaller step faster at the same a_max overrides this, the others
        scale the full shape (a smaller step then takes as long as the full one).
        """
        return self.transition(l1)

    def duration_for(self, l1: float, dv: float) -> float:
        """How long ``transition_for(l1, dv)`` takes (cheaper where a method knows it)."""
        return self.transition_for(l1, dv).duration

    def _is_full_step(self, dv: float) -> bool:
        return abs(dv) >= self.crane.v_max * (1 - 1e-9)


def _pair_shape(pair: PulsePair, period2: float | None) -> TransitionShape:
    """The two pulses as rectangles at the pair's acceleration, each cut for the second
    mode's ``period2`` where given (``two_pulse.pair_blocks``); ValueError where the first
    pulse would overlap the second (twice the acceleration there)."""
    accel = float(pair.accel)
    starts, widths = pair_blocks(pair, period2)
    if float(first_pulse_end(starts, widths)) > float(pair.start2) * (1 + 1e-9):
        raise ValueError("the first pulse ends after the second starts")
    kept = [(float(s), float(w)) for s, w in zip(starts, widths, strict=True) if w > 1e-12]
    return rectangles([s for s, _ in kept], [w for _, w in kept], [accel * w for _, w in kept])


class ErlShaper(Shaper):
    """The ERL two-pulse profile with l_v and t_alpha looked up in a solved table.

    Tables solved with ``second_mode = "zv"`` cut each pulse of on-time t_alpha into the
    blocks that cancel the second mode at the drive's full acceleration v / (2 t_alpha)
    (``two_pulse.mode_null_blocks``), the shape the table's PSO optimised.
    """

    def __init__(self, crane: CraneParams, table: ErlTable, relation: str) -> None:
        super().__init__(crane)
        self.table = table
        self.relation = relation
        self.name = "erl" if relation == "exact" else "erl-paper"
        self._pulses = exact_pulses if relation == "exact" else paper_pulses
        self._full: tuple[float, tuple[float, float, float]] | None = None
        self._period: tuple[float, float] | None = None

    def _second_period(self, l1: float) -> float:
        """The second mode's period at ``l1``, exactly as the solve had it (interpolated,
        it moves the blocks enough to leave 1 % more than the table's leftover), kept for
        the last rope length (the positioning planner asks at one length many times)."""
        if self._period is None or self._period[0] != l1:
            self._period = (l1, 2.0 * float(linear_modes(self.crane, [l1]).half_periods[0, 1]))
        return self._period[1]

    def _cut_for(self, l1: float) -> float | None:
        """The period the table's pulses are cut for, None where they are whole."""
        return self._second_period(l1) if self.table.second_mode == "zv" else None

    def transition(self, l1: float) -> TransitionShape:
        point = self.table.lookup(l1)
        pair = self._pulses(point.l_v, point.t_alpha, self.crane.g)
        if not bool(pair.feasible):
            raise ValueError(
                f"ERL table gives an infeasible profile at l1 = {l1:.3f} m "
                f"(l_v {point.l_v:.3f} m, t_alpha {point.t_alpha:.3f} s)"
            )
        accel = float(pair.accel) * self.crane.v_max
        if accel > self.crane.a_max * (1 + 1e-9):
            raise ValueError(
                f"ERL table at l1 = {l1:.3f} m asks for {accel:.3f} m/s^2, more than the "
                f"drive's a_max {self.crane.a_max} m/s^2"
            )
        try:
            return _pair_shape(pair, self._cut_for(l1))
        except ValueError as error:
            raise ValueError(f"ERL table at l1 = {l1:.3f} m: {error}") from None

    def transition_for(self, l1: float, dv: float) -> TransitionShape:
        """A step smaller than v_max at the drive's full a_max (exact relation only).

        The tabled l_v stays (it is the first mode's equivalent pendulum, which does not
        depend on the step), and the two pulses stay half its period apart, which nulls it
        for any pulse shape. What the table's pulse also did was null the second mode (on
        the lab rig its length is two second-mode periods, on cranes solved with
        ``second_mode = "zv"`` it is cut into blocks that cancel it); a shorter pulse must
        do so on its own, so of two pulses that null the second mode for any step, and the
        scaled table shape, the shortest is taken:

        - pulses of a whole number k of second-mode periods, k the least that keeps
          dv / (2 k T2) <= a_max;
        - each pulse of on-time dv / (2 a_max) cut in halves T2 / 2 apart (a ZV step on
          the second mode), where that on-time is at most T2 (the halves do not overlap).

        Every shape taken rises at least as fast as the table's at every moment: whole
        periods k never exceed the table pulse's on-time, so they rise faster until done;
        halves at a_max start where the table's first blocks start and rise faster
        (checked on three cranes; pulses cut into more than two blocks can fall behind a
        table's, so a smaller step is never cut that way). Steps commanded while others
        run get the table shape (``OnlineShaper``), and a later step that never overtakes
        an earlier one keeps the setpoint between the targets.

        The paper's printed relation does not null the first mode even on a single
        pendulum, so its PSO-tuned table is only scaled (``erl-paper`` keeps the default).
        """
        faster = self._faster_pulses(l1, dv)
        if faster is None:
            return self.transition(l1)
        _, l_v, width, period2 = faster
        return _pair_shape(exact_pulses(l_v, width, self.crane.g), period2)

    def duration_for(self, l1: float, dv: float) -> float:
        if self.relation != "exact":
            return self.transition(l1).duration
        faster = self._faster_pulses(l1, dv)
        return self._full_duration(l1)[0] if faster is None else faster[0]

    def _full_duration(self, l1: float) -> tuple[float, float, float]:
        """The table shape's duration, its first half period and second-mode period (the
        last rope length's, kept: the positioning planner asks at one length many times)."""
        if self._full is not None and self._full[0] == l1:
            return self._full[1]
        point = self.table.lookup(l1)
        half_period1 = math.pi * math.sqrt(point.l_v / self.crane.g)
        period2 = self._second_period(l1)
        pulse = point.t_alpha
        if self.table.second_mode == "zv":
            starts, widths = mode_null_blocks(point.t_alpha, period2)
            pulse = float(np.max(starts + widths))
        found = (half_period1 + pulse, half_period1, period2)
        self._full = (l1, found)
        return found

    def _faster_pulses(
        self, l1: float, dv: float
    ) -> tuple[float, float, float, float | None] | None:
        """(duration, l_v, pulse on-time, period cut for) of the fastest pulses for a step
        of |dv|, None where the table's own shape is as fast (durations in closed form:
        the positioning planner asks for many)."""
        if self.relation != "exact" or self._is_full_step(dv):
            return None
        step, a_max = abs(dv), self.crane.a_max
        full, half_period1, period2 = self._full_duration(l1)
        l_v = self.table.lookup(l1).l_v
        whole = max(1, math.ceil(step / (2.0 * a_max * period2) - 1e-9))
        # (on-time, period cut for, pulse length)
        candidates: list[tuple[float, float | None, float]] = [
            (whole * period2, None, whole * period2)
        ]
        on_time = step / (2.0 * a_max)
        if on_time <= period2:  # halves that would overlap rise slower than the table shape
            candidates.append((on_time, period2, 0.5 * (period2 + on_time)))
        best = None
        for width, cut, length in candidates:
            duration = half_period1 + length
            if length <= half_period1 and duration < full and (best is None or duration < best[0]):
                best = (duration, l_v, width, cut)
        return best


class ZvZvShaper(Shaper):
    """Eq. (14) with zero damping: two ZV shapers, one per linear mode, convolved.

    Four impulses of 1/4 at 0, tau2, tau1, tau1 + tau2 (tau_i = pi / omega_i). A drive cannot
    follow velocity steps, so each impulse is spread into a pulse of width w; w is the
    shortest width at which the overlapping pulses stay within the drive's a_max. Spreading
    by a common pulse keeps both modes nulled on the linear model.
    """

    name = "zv-zv"

    def transition(self, l1: float) -> TransitionShape:
        return self._spread(l1, self.crane.v_max)

    def transition_for(self, l1: float, dv: float) -> TransitionShape:
        """A smaller step: the same impulse times, each pulse narrower at the same a_max."""
        return self._spread(l1, min(abs(dv), self.crane.v_max))

    def _spread(self, l1: float, step: float) -> TransitionShape:
        tau1, tau2 = (float(t) for t in linear_modes(self.crane, l1).half_periods[0])
        starts = [0.0, tau2, tau1, tau1 + tau2]
        rate = self.crane.a_max / step  # per-unit acceleration limit
        for overlap in range(1, 5):
            width = overlap / (4.0 * rate)
            worst = max(sum(1 for s in starts if s <= probe < s + width) for probe in starts)
            if worst <= overlap:
                return rectangles(starts, [width] * 4, [0.25] * 4)
        raise AssertionError("four pulses never overlap more than four times")


class SmootherShaper(Shaper):
    """Huang's command smoother, eq. (15): a triangle of length 2T, T = 2 pi / omega1.

    Its length is set by the pendulum's period, not by the acceleration, so a smaller step
    cannot be served faster: it is scaled (the default ``transition_for``).
    """

    name = "smoother"

    def transition(self, l1: float) -> TransitionShape:
        period = 2.0 * math.pi / float(linear_modes(self.crane, l1).omega1[0])
        peak = 1.0 / period
        return TransitionShape(
            (Segment(0.0, period, 0.0, peak), Segment(period, period, peak, 0.0))
        )


class TrapezoidShaper(Shaper):
    """A plain drive ramp at a_max: what a VFD does with no anti-sway at all."""

    name = "trapezoid"
    anti_sway = False

    def transition(self, l1: float) -> TransitionShape:
        return rectangles([0.0], [self.crane.v_max / self.crane.a_max], [1.0])

    def transition_for(self, l1: float, dv: float) -> TransitionShape:
        """A smaller step ramps at a_max too, so it takes |dv| / a_max."""
        step = min(abs(dv), self.crane.v_max)
        return rectangles([0.0], [step / self.crane.a_max], [1.0])


class NoShaper(Shaper):
    """Pass the operator's step straight through (the drive's own ramp does the rest)."""

    name = "none"
    anti_sway = False

    def transition(self, l1: float) -> TransitionShape:
        return TransitionShape((), ((0.0, 1.0),))
