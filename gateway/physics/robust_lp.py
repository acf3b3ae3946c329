"""Robust minimum-time transitions: a linear program over acceleration samples.

A transition is a piecewise-constant acceleration a_k on steps of ``spec.step_s`` (per unit
velocity step: sum(a_k) dt = 1, |a_k| v_max <= a_max, and the velocity stays within 0 .. 1
of the step on the way): the LP brakes wherever that is shorter (docs/DESIGN.md section
4.8 says by how much). On the linear model the residual of each mode of each plant is a
complex linear functional of the samples (``robust_plants``), so "residual <= tolerance on
every plant of the set" is a set of convex constraints, and the shortest duration is found
by a search on the number of samples with one LP per candidate (HiGHS via scipy's linprog).

The residual of a plant is bounded by |mode 1 amplitude| + |mode 2 amplitude|, the largest
value the DMP angle theta1 + theta2 reaches once the two modes drift into phase. A modulus
is not linear; each |z| is bounded through the regular ``POLYGON_SIDES``-gon *inscribed* in
its circle (gauge(z) <= r cos(pi / P) implies |z| <= r), which is conservative by at most
1 - cos(pi / P) = 1.9 % for 16 sides, never optimistic.

The set is sampled densely (``robust_plants.sample_counts``) and the LP kept small with
cutting planes: it starts with no plant at all, every solution is checked against the whole
sample, and the worst violators enter as single rows (plant, face of mode 1, face of mode 2).
Each row is a valid constraint of the full problem, so an LP that cannot meet the tolerance
with the rows it has proves the candidate duration infeasible; rows carry over between
candidates. The LP minimises the set's worst residual, which leaves whatever margin the
candidate duration allows.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from gateway.physics.integrate import simulate
from gateway.physics.model import DmpModel, FloatArray
from gateway.physics.modes import linear_modes
from gateway.physics.params import CraneParams
from gateway.physics.robust_plants import (
    FACES,
    INSCRIBED,
    SLACK,
    Plants,
    StaticPlants,
    check_geometry,
    faces,
    gauge,
    kernel,
    matrices,
    modal_gains,
    sample_set,
    step_edges,
)
from gateway.physics.robust_spec import RobustSpec

CUTS_PER_ROUND = 24
MAX_ROUNDS = 200
ROW_PATIENCE = 6  # LPs in a row a row may stay slack before it is dropped
COARSE_STEPS = 4  # without a hint, a pass on 4x the step finds where to start the search
# The LP holds the nominal plant to 95 % of its tolerance, which costs no duration on either
# test crane (measured). What the nonlinear model adds on top (0.5 % of the nominal
# tolerance on the lab rig, 8 % on the industrial crane) is measured after the solve, and
# the LP is tightened by it where it does not fit (NONLINEAR_RETRIES times at most).
NOMINAL_AIM = 0.95
NONLINEAR_RETRIES = 3
NONLINEAR_STEPS_PER_SAMPLE = 4
NONLINEAR_WINDOW_S = 10.0  # docs/DESIGN.md section 4.7: residual over the 10 s after a transition


class RobustInfeasible(ValueError):
    """No transition up to the spec's duration bound meets its tolerances."""


def linprog(*args: Any, **kwargs: Any) -> Any:
    """scipy's ``optimize.linprog``, imported on the first LP. Every process that loads a
    profile imports this module (for ``RobustTable``), the cycle process at each start and
    restart and `crane-sim` among them, and scipy.optimize costs about a second of CPU to
    import; only a solve needs it."""
    from scipy.optimize import linprog as scipy_linprog

    return scipy_linprog(*args, **kwargs)


@dataclass(frozen=True)
class RobustProfile:
    """Acceleration samples per unit velocity step (1/s) and what the linear model says."""

    step_s: float
    accel: FloatArray
    worst_residual_deg: float  # over the sampled set, v_max step, |mode 1| + |mode 2|
    nominal_residual_deg: float
    nominal_nonlinear_deg: float  # the same on the nonlinear model (eqs. 3-4)
    plants: int  # plants the profile was checked on
    rows: int  # LP rows (cutting planes) added on the way, coarse pass included
    solve_s: float

    @property
    def duration_s(self) -> float:
        return self.step_s * len(self.accel)


class _CuttingPlanes:
    """The LP rows gathered so far, and the loop that adds violated ones.

    A row is (family, plant, face of mode 1, face of mode 2): the gauge bound written with
    those two faces. It does not depend on the candidate duration, so the rows found for one
    candidate serve the next; rows that stayed slack through ``ROW_PATIENCE`` LPs in a row
    are dropped (and may come back), which keeps the LP near the size of its active set.
    Dropping rows only relaxes the LP, so an LP that cannot meet the bound still proves the
    candidate infeasible. ``shrink`` is cos(pi / P) for the inscribed polygon (a safe
    answer) or 1 for the circumscribed one (a relaxation: a lower bound on the duration).
    """

    def __init__(
        self, families: list[Plants], accel_limit: float, dt: float, shrink: float
    ) -> None:
        self.families = families
        self.accel_limit = accel_limit
        self.dt = dt
        self.shrink = shrink
        self.rows = np.zeros((0, 4), dtype=np.int64)
        self._idle = np.zeros(0, dtype=np.int64)
        self.added = 0

    def adopt(self, other: _CuttingPlanes) -> None:
        """Start from the rows another LP over the same families found."""
        self.rows = other.rows.copy()
        self._idle = np.zeros(len(self.rows), dtype=np.int64)
        self.added = other.added

    def _lp(self, n: int) -> FloatArray | None:
        """Samples minimising the set's worst gauge under the rows so far; None if > 1.

        Variables [a (n), v (n), h]: |a| <= a_max / v_max (braking allowed), v the velocity
        at each sample's end (0 <= v <= 1, the step reached at the end), h the set's worst
        gauge in its bound.
        """
        a_ub = np.zeros((len(self.rows), 2 * n + 1))
        b_ub = np.zeros(len(self.rows))
        for f, family in enumerate(self.families):
            mine = np.flatnonzero(self.rows[:, 0] == f)
            if len(mine) == 0:
                continue
            cuts = self.rows[mine]
            w = family.weights(n, cuts[:, 1])
            a_ub[mine, :n] = (w[:, 0] * FACES[cuts[:, 2], None]).real + (
                w[:, 1] * FACES[cuts[:, 3], None]
            ).real
            limit = self.shrink * family.bound
            if family.worst_case:
                a_ub[mine, -1] = -limit  # row <= limit * h, h minimised
            else:
                b_ub[mine] = limit
        result = linprog(
            np.r_[np.zeros(2 * n), 1.0],
            a_ub if len(a_ub) else None,
            b_ub if len(b_ub) else None,
            _velocity_rows(n, self.dt),
            np.zeros(n),
            [(-self.accel_limit, self.accel_limit)] * n
            + [(0.0, 1.0)] * (n - 1)
            + [(1.0, 1.0), (0.0, None)],
            method="highs",
        )
        if result.status == 2 or (result.status == 0 and result.x[-1] > 1.0 + SLACK):
            return None
        if result.status != 0:
            raise RuntimeError(f"HiGHS failed on the robust LP: {result.message}")
        if len(self.rows):
            self._idle = np.where(result.ineqlin.residual > SLACK, self._idle + 1, 0)
            keep = self._idle < ROW_PATIENCE
            self.rows, self._idle = self.rows[keep], self._idle[keep]
        return np.clip(result.x[:n], -self.accel_limit, self.accel_limit)

    def solve(self, n: int) -> FloatArray | None:
        """Samples (n,) that keep every family within its bound, or None if there are none."""
        for _ in range(MAX_ROUNDS):
            accel = self._lp(n)
            if accel is None:
                return None
            found = []
            for f, family in enumerate(self.families):
                index, z = family.violators(n, accel, self.shrink * family.bound)
                worst = np.argsort(-gauge(z).sum(axis=1))[:CUTS_PER_ROUND]
                found += [
                    (f, int(p), int(m1), int(m2))
                    for p, (m1, m2) in zip(index[worst], faces(z[worst]), strict=True)
                ]
            known = set(map(tuple, self.rows.tolist()))
            new = [row for row in found if row not in known]
            if not new:  # violations left are within the LP's own tolerance
                return accel
            self.rows = np.concatenate([self.rows, np.array(new, dtype=np.int64)])
            self._idle = np.r_[self._idle, np.zeros(len(new), dtype=np.int64)]
            self.added += len(new)
        raise RuntimeError(f"robust LP: no convergence after {MAX_ROUNDS} rounds of cuts")


def _velocity_rows(n: int, dt: float) -> Any:
    """v_k - v_k-1 - dt a_k = 0 over the variables [a (n), v (n), h], v_0 = 0: the velocity
    (per unit step) at each sample's end, three nonzeros a row where a triangular cumulative
    sum would be dense. scipy.sparse is imported here for the reason ``linprog`` is."""
    from scipy import sparse

    eye = sparse.identity(n, format="csr")
    return sparse.hstack(
        [-dt * eye, eye - sparse.eye(n, k=-1, format="csr"), sparse.csr_matrix((n, 1))],
        format="csr",
    )


def max_duration_s(crane: CraneParams, l1: float, spec: RobustSpec) -> float:
    """The spec's duration bound at ``l1``: max_duration_periods first-mode periods."""
    return spec.max_duration_periods * 2.0 * math.pi / float(linear_modes(crane, [l1]).omega1[0])


def _fewest_samples(crane: CraneParams, dt: float) -> int:
    """No profile with fewer samples reaches v_max within a_max."""
    return math.ceil(crane.v_max / (crane.a_max * dt) - 1e-9)


def _search(
    feasible: Callable[[int], FloatArray | None], low: int, high: int, start: int
) -> FloatArray | None:
    """Samples at the fewest-sample candidate in (low, high) that passes, or None.

    ``low`` is known to fail; ``high`` is not tried. The search gallops from ``start``
    (down while it passes, up while it fails, doubling the step) and then bisects the
    bracket: a good start (the neighbouring grid point's answer) takes a few LPs.
    """
    start = min(max(start, low + 1), high - 1)
    if start <= low:
        return None
    accel = feasible(start)
    step = 1
    if accel is not None:
        high = start
        while high - step > low:
            found = feasible(high - step)
            if found is None:
                low = high - step
                break
            high, accel, step = high - step, found, 2 * step
    else:
        low = start
        while low + step < high:
            found = feasible(low + step)
            if found is not None:
                high, accel = low + step, found
                break
            low, step = low + step, 2 * step
    while high - low > 1:
        mid = (low + high) // 2
        found = feasible(mid)
        if found is None:
            low = mid
        else:
            high, accel = mid, found
    return accel


def _shortest(
    crane: CraneParams, l1: float, spec: RobustSpec, shrink: float, hint_s: float | None
) -> RobustProfile:
    started = time.perf_counter()
    crane.check_rope_length(l1)
    check_geometry(crane, spec)
    dt = spec.step_s
    n_floor = _fewest_samples(crane, dt)
    n_cap = int(max_duration_s(crane, l1, spec) / dt + 1e-9)
    aim = NOMINAL_AIM if shrink < 1.0 else 1.0  # the relaxation has no margin to leave
    families = sample_set(crane, l1, spec, max(n_cap, n_floor), aim * _nominal(spec))
    planes = _CuttingPlanes(families, crane.a_max / crane.v_max, dt, shrink)
    guess_s = 0.5 * (n_floor + n_cap) * dt if hint_s is None else hint_s
    start = _coarse_start(planes, crane, n_cap * dt, guess_s) or round(guess_s / dt)

    def shortest_from(start: int) -> FloatArray:
        accel = _search(planes.solve, n_floor - 1, n_cap, start)
        if accel is None and n_cap >= n_floor:
            accel = planes.solve(n_cap)
        if accel is None:
            raise RobustInfeasible(_diagnose(crane, l1, spec, n_cap, n_floor))
        return accel

    accel = shortest_from(start)
    nonlinear = _sampled_nonlinear_deg(crane, l1, accel, dt)
    for _ in range(NONLINEAR_RETRIES if shrink < 1.0 else 0):
        if nonlinear <= spec.nominal_tolerance_deg:
            break
        # The linear model misses a little on the nominal crane, where the tolerance is
        # tightest (industrial crane: +7e-5 deg of 1e-3): make room for what it missed.
        excess = nonlinear - families[0].worst(len(accel), accel) * spec.tolerance_deg
        room = NOMINAL_AIM * (_nominal(spec) - excess / spec.tolerance_deg)
        families[0].bound = min(families[0].bound, room)
        accel = shortest_from(len(accel))
        nonlinear = _sampled_nonlinear_deg(crane, l1, accel, dt)
    n = len(accel)
    worst = max(family.worst(n, accel) for family in families if family.worst_case)
    nominal = families[0].worst(n, accel)
    return RobustProfile(
        step_s=dt,
        accel=accel,
        worst_residual_deg=max(worst, nominal) * spec.tolerance_deg,
        nominal_residual_deg=nominal * spec.tolerance_deg,
        nominal_nonlinear_deg=nonlinear,
        plants=sum(family.size for family in families),
        rows=planes.added,
        solve_s=time.perf_counter() - started,
    )


def nominal_nonlinear_deg(
    crane: CraneParams, l1: float, edges: FloatArray, accel: FloatArray, h: float
) -> float:
    """Residual of a v_max step through a piecewise-constant profile, nonlinear model.

    ``accel`` (per unit step) holds between ``edges``; ``simulate`` integrates with step h
    from the exact velocity and position on its grid (it matches each step's acceleration
    moments, so edges between grid points are placed to O(h^3)).
    """
    t = np.arange(math.ceil((edges[-1] + NONLINEAR_WINDOW_S) / h) + 1) * h
    speed = np.r_[0.0, np.cumsum(accel * np.diff(edges))]  # at the edges
    distance = np.r_[0.0, np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(edges))]
    k = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, len(accel) - 1)
    tau = np.minimum(t, edges[-1]) - edges[k]
    velocity = speed[k] + accel[k] * tau
    position = (
        distance[k]
        + speed[k] * tau
        + 0.5 * accel[k] * tau**2
        + speed[-1] * np.maximum(t - edges[-1], 0.0)
    )
    swing = simulate(
        DmpModel.for_lengths(crane, [l1]),
        crane.v_max * velocity,
        h,
        position=crane.v_max * position,
    )
    return math.degrees(float(np.abs(swing.dmp_angle[t >= edges[-1], 0]).max()))


def _sampled_nonlinear_deg(crane: CraneParams, l1: float, accel: FloatArray, dt: float) -> float:
    edges = step_edges(len(accel), dt)
    return nominal_nonlinear_deg(crane, l1, edges, accel, dt / NONLINEAR_STEPS_PER_SAMPLE)


def _coarse_start(
    planes: _CuttingPlanes, crane: CraneParams, max_s: float, guess_s: float
) -> int | None:
    """Where to start the search: the answer on COARSE_STEPS times the step.

    Coarse LPs are a sixteenth of the size; only the static plants take part (a hint need
    not be exact), and the rows they find start the fine LP off. None if the coarse problem
    has no answer (finer samples may still have one).
    """
    dt = planes.dt * COARSE_STEPS
    static = [f for f in planes.families if isinstance(f, StaticPlants)]
    coarse = _CuttingPlanes(
        [replace(f, dt=dt, _table=None) for f in static], planes.accel_limit, dt, planes.shrink
    )
    n_floor, n_cap = _fewest_samples(crane, dt), int(max_s / dt + 1e-9)
    found = _search(coarse.solve, n_floor - 1, n_cap, round(guess_s / dt))
    if found is None:
        return None
    planes.adopt(coarse)  # the static families keep their places at the front
    return round((len(found) - 0.5) * COARSE_STEPS)


def _nominal(spec: RobustSpec) -> float:
    return spec.nominal_tolerance_deg / spec.tolerance_deg


def solve_robust(
    crane: CraneParams, l1: float, spec: RobustSpec, hint_s: float | None = None
) -> RobustProfile:
    """The shortest transition at ``l1`` that meets ``spec`` on the linear model.

    ``hint_s``, a duration near the answer (a neighbouring rope length's), only tells the
    search where to start. Raises RobustInfeasible, naming the part of the set that is too
    wide, when no transition up to the spec's duration bound does, and ValueError for a set
    the crane cannot have.
    """
    return _shortest(crane, l1, spec, INSCRIBED, hint_s)


def robust_lower_bound(crane: CraneParams, l1: float, spec: RobustSpec) -> RobustProfile:
    """The same problem relaxed: each |z| <= r replaced by the *circumscribed* polygon, and
    the nominal plant held to its tolerance itself rather than NOMINAL_AIM of it.

    No piecewise-constant profile on the same step (braking allowed, as in the solve) can
    keep the sampled plants within the tolerances in less time, and the sample is part of
    the set, so the ratio of ``solve_robust``'s duration to this one bounds how far the
    polygon, the aim and the cutting planes leave the answer from the set's own minimum
    time (on that step). With ``nominal_tolerance_deg`` = ``tolerance_deg`` it is the
    box's own limit, the nominal plant only one plant of the set.
    """
    return _shortest(crane, l1, spec, 1.0, None)


def _feasible_at(crane: CraneParams, l1: float, spec: RobustSpec, n: int) -> bool:
    families = sample_set(crane, l1, spec, n, NOMINAL_AIM * _nominal(spec))
    planes = _CuttingPlanes(families, crane.a_max / crane.v_max, spec.step_s, INSCRIBED)
    return planes.solve(n) is not None


def _diagnose(crane: CraneParams, l1: float, spec: RobustSpec, n_cap: int, n_floor: int) -> str:
    """Why a spec is infeasible: retry with each dimension of the set at the nominal crane."""
    head = (
        f"no transition at l1 = {l1:.3f} m keeps the residual within {spec.tolerance_deg} deg "
        f"over the set and {spec.nominal_tolerance_deg} deg on the nominal crane within "
        f"{n_cap * spec.step_s:.2f} s (max_duration_periods = {spec.max_duration_periods})"
    )
    if n_cap < n_floor:
        return (
            f"{head}: a_max alone needs {n_floor * spec.step_s:.2f} s to reach v_max; "
            "raise max_duration_periods"
        )
    dimensions = spec.dimensions()
    rescues = [d for d in dimensions if _feasible_at(crane, l1, spec.collapsed(d), n_cap)]
    if rescues:
        return (
            f"{head}; the set is too wide in {' or '.join(rescues)}: with that dimension at "
            "the nominal crane the rest of the set is feasible"
        )
    nominal_only = spec
    for d in dimensions:
        nominal_only = nominal_only.collapsed(d)
    if not _feasible_at(crane, l1, nominal_only, n_cap):
        return (
            f"{head}; even the nominal crane alone cannot meet tolerance_deg and "
            "nominal_tolerance_deg: raise them or max_duration_periods"
        )
    return (
        f"{head}; no single dimension of the set ({', '.join(dimensions)}) is to blame: "
        "narrow several, or raise tolerance_deg or max_duration_periods"
    )


def minimum_time(crane: CraneParams, l1: float, step_s: float = 0.01) -> RobustProfile:
    """The monotone minimum-time limit: zero residual in both modes of the nominal plant.

    What no profile with 0 <= a <= a_max on this step can beat (docs/DESIGN.md section 4.8
    quotes it for 10 ms steps); with braking allowed the limit is
    ``transition_lp.shortest``'s, up to 3 % shorter on the lab rig.
    """
    started = time.perf_counter()
    crane.check_rope_length(l1)
    omega, _, gain = modal_gains(*matrices(crane, l1, np.ones((1, 4))))
    limit = crane.a_max / crane.v_max

    def feasible(n: int) -> FloatArray | None:
        k = kernel(omega[0], step_edges(n, step_s))
        result = linprog(
            np.zeros(n),
            A_eq=np.vstack([np.full(n, step_s), k.real, k.imag]),
            b_eq=[1.0, 0.0, 0.0, 0.0, 0.0],
            bounds=(0.0, limit),
            method="highs",
        )
        return np.clip(result.x, 0.0, limit) if result.status == 0 else None

    low = _fewest_samples(crane, step_s) - 1
    high = 2 * (low + 1)
    while (at_high := feasible(high)) is None:
        low, high = high, 2 * high
    shorter = _search(feasible, low, high, (low + high) // 2)
    accel = at_high if shorter is None else shorter
    k = kernel(omega[0], step_edges(len(accel), step_s))
    residual = math.degrees(crane.v_max * float(np.abs(gain[0] * (k @ accel)).sum()))
    return RobustProfile(
        step_s=step_s,
        accel=accel,
        worst_residual_deg=residual,
        nominal_residual_deg=residual,
        nominal_nonlinear_deg=_sampled_nonlinear_deg(crane, l1, accel, step_s),
        plants=1,
        rows=4,
        solve_s=time.perf_counter() - started,
    )
