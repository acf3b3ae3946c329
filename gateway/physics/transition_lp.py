"""Minimum-time transitions that end with both modes at rest, from whatever state is there.

A transition is piecewise-constant trolley accelerations a_k on steps of ``dt``. On the
linear model (``ModalPlant``) the state of each mode at the end is its free response from
the initial state plus a fixed linear functional of the a_k, so "both modes at rest at the
end" is four linear equations; |a_k| <= a_max, the velocity window v_lo <= v <= v_hi along
the way and the velocity reached are linear too. That is a linear program for a given
number of steps, and the shortest is found by a search on the number of steps (HiGHS via
scipy). With no sway present it is the two-mode minimum-time limit; with sway present the
same LP cancels it (the initial state is a constant on the right-hand side); at rest with
a position window it is the ``settle`` move.

Among the solutions of a given length the LP takes the one closest to a ``base`` profile in
total |a - base| (zero: the least total acceleration, which avoids needless braking). A
``base`` that is a method's own planned shape makes the answer "that shape plus the
smallest correction": with nothing to cancel it is the shape itself.

The LP costs milliseconds per candidate length and a search takes a few to a few dozen:
it never runs in the control cycle's loop (``gateway.control.transition_planner``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from gateway.physics.modal_plant import ModalPlant
from gateway.physics.model import FloatArray

# What the LP's own tolerances may leave: HiGHS's feasibility tolerance is 1e-7 on rows of
# the order of the inputs, so the equality rows in radians are met to ~1e-7 rad (6e-6 deg).
ACCEL_ROUNDING = 1e-9


def linprog(*args: Any, **kwargs: Any) -> Any:
    """scipy's ``optimize.linprog`` (HiGHS), imported on the first LP: the planner's worker
    imports this module and nothing of the nonlinear model (numba's kernels, 40 MB)."""
    from scipy.optimize import linprog as scipy_linprog

    return scipy_linprog(*args, **kwargs)


class TransitionInfeasible(ValueError):
    """No transition up to the length bound reaches the target with both modes at rest."""


@dataclass(frozen=True)
class TransitionProblem:
    """One transition to plan: from (v0, modal state) to v_target with both modes at rest.

    ``x_window`` bounds the displacement from the start (settle moves stay inside the
    profile's travel window); ``braking`` False forbids accelerations against the step.
    """

    plant: ModalPlant
    dt: float
    a_max: float
    v0: float
    v_target: float
    v_lo: float
    v_hi: float
    modal0: FloatArray  # (2, 2): rows mode, [eta, eta']
    braking: bool = True
    x_window: tuple[float, float] | None = None
    # What the linear rows must reach instead of zero (rows of ``ModalPlant.final_rows``):
    # ``refine_nonlinear`` sets it to cancel what the nonlinear model adds.
    final_offset: FloatArray | None = None

    def __post_init__(self) -> None:
        if not (
            self.v_lo <= min(self.v0, self.v_target) and max(self.v0, self.v_target) <= self.v_hi
        ):
            raise ValueError(
                f"velocities {self.v0} -> {self.v_target} m/s outside the window "
                f"{self.v_lo} .. {self.v_hi} m/s"
            )
        if self.dt <= 0 or self.a_max <= 0:
            raise ValueError("dt and a_max must be positive")

    @property
    def fewest_steps(self) -> int:
        """No transition with fewer steps changes the velocity within a_max."""
        return max(1, math.ceil(abs(self.v_target - self.v0) / (self.a_max * self.dt) - 1e-9))


@dataclass(frozen=True)
class TransitionPlan:
    """Accelerations (n,) on steps of ``dt`` from ``v0``; what the linear model leaves."""

    dt: float
    v0: float
    accel: FloatArray
    residual_rad: float  # |mode 1| + |mode 2| of the DMP swing at the end, linear model
    lps: int  # LPs the search solved

    @property
    def duration_s(self) -> float:
        return self.dt * len(self.accel)

    def velocities(self) -> FloatArray:
        """Velocity at each step's end (n,)."""
        return self.v0 + np.cumsum(self.accel) * self.dt


def residual(plant: ModalPlant, modal0: FloatArray, dt: float, accel: FloatArray) -> FloatArray:
    """The modal state (2, 2) after the accelerations, exactly on the linear model."""
    modal = np.asarray(modal0, dtype=np.float64)
    edges = dt * np.arange(len(accel) + 1, dtype=np.float64)
    final = plant.free_final(modal, float(edges[-1])) + plant.final_rows(edges) @ accel
    return np.stack([final[:2], final[2:] * plant.omega], axis=1)


def solve_steps(
    problem: TransitionProblem, n: int, base: FloatArray | None = None
) -> FloatArray | None:
    """Accelerations (n,) closest to ``base`` in total |a - base| that meet the problem in
    exactly n steps, or None where there are none."""
    base = np.zeros(n) if base is None else np.r_[base, np.zeros(max(0, n - len(base)))][:n]
    dt, a_max = problem.dt, problem.a_max
    edges = dt * np.arange(n + 1, dtype=np.float64)
    # variables: a (n), p (n), m (n) with a - base = p - m, v (n) at each step's end,
    # and x (n) the displacement at each step's end when a window is asked for
    with_x = problem.x_window is not None
    blocks = 5 if with_x else 4
    from scipy import sparse  # here, not at the top: the control cycle imports this module

    eye = sparse.identity(n, format="csr")
    shift = sparse.eye(n, k=-1, format="csr")
    zero = sparse.csr_matrix((n, n))
    rows = [
        sparse.hstack([eye, -eye, eye, zero] + ([zero] if with_x else [])),  # a - p + m = base
        sparse.hstack([-dt * eye, zero, zero, eye - shift] + ([zero] if with_x else [])),
    ]
    rhs = [base, np.r_[problem.v0, np.zeros(n - 1)]]
    if with_x:  # x_k - x_k-1 - dt / 2 (v_k + v_k-1) = 0
        rows.append(sparse.hstack([zero, zero, zero, -0.5 * dt * (eye + shift), eye - shift]))
        rhs.append(np.r_[0.5 * dt * problem.v0, np.zeros(n - 1)])
    modal_rows = problem.plant.final_rows(edges)
    rows.append(
        sparse.hstack([sparse.csr_matrix(modal_rows)] + [sparse.csr_matrix((4, n))] * (blocks - 1))
    )
    free = problem.plant.free_final(np.asarray(problem.modal0, dtype=np.float64), float(edges[-1]))
    offset = np.zeros(4) if problem.final_offset is None else problem.final_offset
    rhs.append(offset - free)
    step = problem.v_target - problem.v0
    lo_a, hi_a = -a_max, a_max
    if not problem.braking:
        lo_a, hi_a = (0.0, a_max) if step >= 0 else (-a_max, 0.0)
    v_bounds = [(problem.v_lo, problem.v_hi)] * (n - 1) + [(problem.v_target, problem.v_target)]
    bounds = [(lo_a, hi_a)] * n + [(0.0, None)] * (2 * n) + v_bounds
    if with_x:
        x_lo, x_hi = problem.x_window or (0.0, 0.0)
        bounds += [(x_lo, x_hi)] * n
    cost = np.r_[np.zeros(n), np.ones(2 * n), np.zeros((blocks - 3) * n)]
    result = linprog(
        cost,
        A_eq=sparse.vstack(rows, format="csr"),
        b_eq=np.concatenate(rhs),
        bounds=bounds,
        method="highs",
    )
    if result.status == 2:
        return None
    if result.status != 0:
        raise RuntimeError(f"HiGHS failed on the transition LP: {result.message}")
    return np.clip(result.x[:n], lo_a - ACCEL_ROUNDING, hi_a + ACCEL_ROUNDING)


def shortest(
    problem: TransitionProblem,
    max_steps: int,
    base: FloatArray | None = None,
    hint: int | None = None,
    slack: float = 0.0,
    min_steps: int = 1,
    resolution: float = 0.0,
) -> TransitionPlan:
    """The fewest steps (``min_steps`` up to ``max_steps``) that meet the problem; then,
    with ``slack`` > 0, the plan at (1 + slack) times that many steps (the same LP: a
    margin in time that the least total |a - base| turns into smoothness, mostly without
    braking). ``resolution`` > 0 ends the bisection once the bracket is within that
    fraction of its upper end (the online planner's: a few LPs fewer, a few % longer).

    The search gallops from ``hint`` (a neighbouring rope length's answer, the base's
    length) and bisects the bracket: a good hint takes a few LPs.
    """
    # known to fail (or trivially: no steps), or shorter than asked for: ``min_steps`` keeps
    # a planned shape's own length when the plan is that shape plus a correction
    low = max(problem.fewest_steps, min_steps) - 1
    lps = 0

    def attempt(n: int) -> FloatArray | None:
        nonlocal lps
        lps += 1
        return solve_steps(problem, n, base)

    start = min(max(hint or problem.fewest_steps, low + 1), max_steps)
    found = attempt(start)
    high, best = (start, found) if found is not None else (max_steps + 1, None)
    if found is None:
        low, step = start, 1
        while low + step <= max_steps:
            found = attempt(low + step)
            if found is not None:
                high, best = low + step, found
                break
            low, step = low + step, 2 * step
        if best is None and low < max_steps:
            found = attempt(max_steps)
            if found is not None:
                high, best = max_steps, found
            else:
                low = max_steps
    else:
        step = 1
        while high - step > low:
            found = attempt(high - step)
            if found is None:
                low = high - step
                break
            high, best, step = high - step, found, 2 * step
    if best is None:
        raise TransitionInfeasible(
            f"no transition of up to {max_steps * problem.dt:.2f} s reaches "
            f"{problem.v_target:.3f} m/s with both modes at rest (|a| <= {problem.a_max} m/s^2)"
        )
    while high - low > max(1, int(resolution * high)):
        mid = (low + high) // 2
        found = attempt(mid)
        if found is None:
            low = mid
        else:
            high, best = mid, found
    if slack > 0.0:
        relaxed = min(max_steps, math.ceil(high * (1.0 + slack)))
        found = attempt(relaxed) if relaxed > high else None
        if found is not None:
            best = found
    final = residual(problem.plant, problem.modal0, problem.dt, best)
    return TransitionPlan(
        dt=problem.dt,
        v0=problem.v0,
        accel=best,
        residual_rad=problem.plant.swing_amplitude(final),
        lps=lps,
    )


def first_feasible(
    problem: TransitionProblem, base: FloatArray, max_steps: int, growth: float = 1.15
) -> TransitionPlan:
    """The plan closest to ``base`` at the base's own length, or (where the swing to cancel
    needs more time) at the first of lengths growing by ``growth`` that is feasible: a
    method's shape plus a correction, in one LP where nothing needs more time."""
    n, lps = max(len(base), problem.fewest_steps), 0
    while n <= max_steps:
        lps += 1
        accel = solve_steps(problem, n, base)
        if accel is not None:
            final = residual(problem.plant, problem.modal0, problem.dt, accel)
            return TransitionPlan(
                problem.dt, problem.v0, accel, problem.plant.swing_amplitude(final), lps
            )
        n = max(n + 1, math.ceil(n * growth))
    raise TransitionInfeasible(
        f"no transition of up to {max_steps * problem.dt:.2f} s reaches "
        f"{problem.v_target:.3f} m/s with both modes at rest (|a| <= {problem.a_max} m/s^2)"
    )
