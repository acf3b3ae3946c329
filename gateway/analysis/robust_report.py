"""How a robust transition compares: the limits, and the smoother over the same set.

Huang's smoother (a triangle of two first-mode periods) is the slow method that shrugs
model error off; the robust method's target is to be at least 1.3x faster at an equal or
smaller worst-case residual over the set. Both are measured on the same dense linear
sample of the set the LP uses (``gateway.physics.robust_plants``). The limits a robust
transition is measured against: the nominal two-mode limit (one plant, braking allowed,
``transition_lp``) and the box's own (``robust_lp.robust_lower_bound``); and what it
leaves on the nominal plant is measured on a full move, where two transitions' leftovers
meet.
"""

from __future__ import annotations

import math

import numpy as np

from gateway.physics.integrate import simulate
from gateway.physics.modal_plant import ModalPlant
from gateway.physics.model import DmpModel
from gateway.physics.modes import linear_modes
from gateway.physics.params import CraneParams
from gateway.physics.robust_plants import factor_sample, sample_counts, static_plants
from gateway.physics.robust_spec import RobustSpec
from gateway.physics.transition_lp import TransitionProblem, shortest
from gateway.shaping.shape import TransitionShape

SMOOTHER_CELLS = 4000  # the triangle as piecewise-constant acceleration, 1 ms cells or finer
LIMIT_STEP_S = 0.01  # the two-mode limit's samples, as docs/DESIGN.md section 4.8 quotes it
CRUISES = 8  # full moves per rope length: cruises spread over one first-mode period


def smoother_duration_s(crane: CraneParams, l1: float) -> float:
    """Two first-mode periods: the smoother's transition time."""
    return 2.0 * 2.0 * math.pi / float(linear_modes(crane, [l1]).omega1[0])


def smoother_worst_deg(crane: CraneParams, l1: float, spec: RobustSpec) -> float:
    """Worst |mode 1| + |mode 2| DMP residual of the smoother over the spec's set, deg."""
    duration = smoother_duration_s(crane, l1)
    period = 0.5 * duration
    edges = np.linspace(0.0, duration, SMOOTHER_CELLS + 1)
    mid = 0.5 * (edges[1:] + edges[:-1])
    accel = np.minimum(mid, duration - mid) / period**2
    scale = crane.v_max / math.radians(spec.tolerance_deg)
    factors, blocks = factor_sample(spec, sample_counts(crane, l1, spec, duration))
    plants = static_plants(crane, l1, factors, blocks, scale, 1.0, True, spec.step_s)
    return plants.worst_for(edges, accel) * spec.tolerance_deg


def two_mode_limit_s(crane: CraneParams, l1: float) -> float:
    """The shortest 0 -> v_max transition leaving both modes of the nominal plant at rest,
    |a| <= a_max, braking allowed (10 ms samples): what no method can beat on one plant."""
    problem = TransitionProblem(
        plant=ModalPlant.at(crane, l1),
        dt=LIMIT_STEP_S,
        a_max=crane.a_max,
        v0=0.0,
        v_target=crane.v_max,
        v_lo=0.0,
        v_hi=crane.v_max,
        modal0=np.zeros((2, 2)),
    )
    return shortest(problem, round(4.0 * smoother_duration_s(crane, l1) / LIMIT_STEP_S)).duration_s


def full_move_deg(crane: CraneParams, l1: float, shape: TransitionShape, h: float) -> float:
    """Worst residual of 0 -> v_max -> 0 through ``shape`` on the nonlinear model (eqs. 3-4,
    ideal drive), max |theta1 + theta2| over 10 s after the stop, over ``CRUISES`` cruises
    spread across one first-mode period: the two leftovers meet at every phase."""
    period = 0.5 * smoother_duration_s(crane, l1)
    model = DmpModel.for_lengths(crane, [l1])
    worst = 0.0
    for cruise in period * (1.0 + np.arange(CRUISES) / CRUISES):
        stop_at = shape.duration + cruise
        end = stop_at + shape.duration
        t = np.arange(math.ceil((end + 10.0) / h) + 1) * h
        velocity = shape.values(t) - shape.values(t - stop_at)
        position = shape.displacements(t) - shape.displacements(t - stop_at)
        swing = simulate(model, crane.v_max * velocity, h, position=crane.v_max * position)
        worst = max(worst, float(np.abs(swing.dmp_angle[t >= end, 0]).max()))
    return math.degrees(worst)
