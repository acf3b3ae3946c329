"""The modal plant and the transition LP, checked on the nonlinear model they linearise.

Three cranes: the lab rig, the industrial example and the warehouse crane of
tests/profiles (1-6 m ropes, a 4 m / 1.2 t beam). Residuals are integrated by ``simulate``
(RK4 on eqs. 3-4) from the LP's accelerations, independently of the LP's own linear rows.
At the limit the profile is bang-bang and the nonlinear model keeps up to 0.0012 deg
(industrial, 2 m); 2 % longer and refined on the nonlinear model (``refine_nonlinear``),
within 0.0005 deg.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gateway.physics.integrate import SwingHistory, simulate
from gateway.physics.modal_plant import ModalPlant
from gateway.physics.model import DmpModel
from gateway.physics.modes import linear_modes
from gateway.physics.params import CraneParams
from gateway.physics.transition_lp import (
    TransitionInfeasible,
    TransitionProblem,
    shortest,
)
from gateway.physics.transition_refine import refine_nonlinear

LAB = CraneParams(
    l_h=0.86, l_p=0.48, m1=0.4, m2=5.5, l1_min=0.31, l1_max=1.30, v_max=0.176, a_max=0.15
)
INDUSTRIAL = CraneParams(
    l_2=4.5, l_p=6.0, m1=50.0, m2=2000.0, l1_min=2.0, l1_max=8.0, v_max=0.8, a_max=0.3
)
WAREHOUSE = CraneParams(
    l_h=1.5, l_p=4.0, l_2=2.5, m1=40.0, m2=1200.0, l1_min=1.0, l1_max=6.0, v_max=0.63, a_max=0.25
)
SUB = 4  # RK4 steps per LP step


def nonlinear_swing(
    crane: CraneParams, l1: float, dt: float, accel: np.ndarray, start: np.ndarray, after_s: float
) -> tuple[float, SwingHistory]:
    """Largest |DMP angle| (deg) over ``after_s`` seconds after the accelerations end, and
    the history; trolley velocity from 0 + the integral of the accelerations."""
    h = dt / SUB
    a = np.r_[np.repeat(accel, SUB), np.zeros(int(after_s / h))]
    v = np.r_[0.0, np.cumsum(a) * h]
    history = simulate(DmpModel.for_lengths(crane, [l1]), v, h, initial_state=start)
    n = len(accel) * SUB
    return float(np.degrees(np.abs(history.dmp_angle[n:]).max())), history


def test_the_modal_plant_has_the_linear_modes_and_steps_as_the_linear_model_does() -> None:
    """omega from the eigenproblem of modes.py; a zero-order-hold step equals integrating
    the linearised model (tiny amplitudes on the nonlinear one)."""
    for crane, l1 in ((LAB, 0.77), (INDUSTRIAL, 5.0), (WAREHOUSE, 3.0)):
        plant = ModalPlant.at(crane, l1)
        assert np.allclose(plant.omega, linear_modes(crane, [l1]).omega[0], rtol=1e-12)
        accel, dt, n = 1e-4, 0.01, 300
        modal = np.zeros((2, 2))
        for _ in range(n):
            modal = plant.step(modal, accel, dt)
        v = np.r_[0.0, np.cumsum(np.full(n * SUB, accel)) * dt / SUB]
        history = simulate(DmpModel.for_lengths(crane, [l1]), v, dt / SUB)
        theta = np.array([history.theta1[-1, 0], history.theta2[-1, 0]])
        expected = plant.angles(modal)[:2]
        assert np.allclose(theta, expected, atol=1e-3 * np.abs(expected).max())


@pytest.mark.parametrize(
    ("crane", "l1", "limit_s"),
    [(LAB, 0.31, 1.660), (LAB, 1.3, 2.000), (INDUSTRIAL, 2.0, 3.785), (INDUSTRIAL, 8.0, 4.635)],
)
def test_from_rest_the_shortest_transition_is_the_two_mode_limit(
    crane: CraneParams, l1: float, limit_s: float
) -> None:
    """The limits measured from outside (docs/DESIGN.md section 6), to one step, and what
    the nonlinear model keeps after it (bang-bang with braking pulses)."""
    plant = ModalPlant.at(crane, l1)
    problem = TransitionProblem(
        plant, 0.01, crane.a_max, 0.0, crane.v_max, 0.0, crane.v_max, np.zeros((2, 2))
    )
    plan = shortest(problem, 2000)
    assert abs(plan.duration_s - limit_s) <= 0.0101
    assert np.abs(plan.accel).max() <= crane.a_max * (1 + 1e-9)
    assert plan.velocities().min() >= -1e-9 and plan.velocities().max() <= crane.v_max + 1e-9
    at_limit, _ = nonlinear_swing(crane, l1, 0.01, plan.accel, np.zeros(4), 10.0)
    assert at_limit <= 0.002
    relaxed = refine_nonlinear(
        crane, problem, shortest(problem, 2000, hint=len(plan.accel), slack=0.02)
    )
    assert relaxed.duration_s <= 1.03 * limit_s
    swing, _ = nonlinear_swing(crane, l1, 0.01, relaxed.accel, np.zeros(4), 10.0)
    assert swing <= 0.0005


@pytest.mark.parametrize(("crane", "l1"), [(LAB, 1.0), (WAREHOUSE, 4.0)])
def test_one_degree_present_at_the_start_is_cancelled_by_the_same_lp(
    crane: CraneParams, l1: float
) -> None:
    """1 deg of swing in mode 1 at the start: the transition to v_max cancels it, on the
    nonlinear model. (It need not take longer than from rest: swing in the right phase is
    a head start.)"""
    plant = ModalPlant.at(crane, l1)
    modal = np.zeros((2, 2))
    modal[0, 0] = math.radians(1.0)
    start = plant.angles(modal)
    swinging = TransitionProblem(
        plant, 0.01, crane.a_max, 0.0, crane.v_max, 0.0, crane.v_max, modal
    )
    plan = shortest(swinging, 3000, slack=0.03)
    swing, _ = nonlinear_swing(crane, l1, 0.01, plan.accel, start, 10.0)
    assert swing <= 0.01


def test_settling_at_rest_stays_in_its_window_and_damps_the_swing() -> None:
    """At rest with 2 deg of swing, v 0 -> 0 inside +-0.1 m: the swing is gone and the
    trolley never left the window (trapezoidal displacement of the plan)."""
    plant = ModalPlant.at(LAB, 1.0)
    modal = np.zeros((2, 2))
    modal[0, 1] = math.radians(2.0) * plant.omega[0]  # through zero, moving: amplitude 2 deg
    problem = TransitionProblem(
        plant, 0.01, LAB.a_max, 0.0, 0.0, -LAB.v_max, LAB.v_max, modal, x_window=(-0.1, 0.1)
    )
    plan = shortest(problem, 1000)
    v = np.r_[0.0, plan.velocities()]
    x = np.cumsum(0.5 * (v[1:] + v[:-1])) * plan.dt
    assert x.min() >= -0.1 - 1e-6 and x.max() <= 0.1 + 1e-6
    assert abs(v[-1]) < 1e-9
    swing, _ = nonlinear_swing(LAB, 1.0, 0.01, plan.accel, plant.angles(modal), 10.0)
    assert swing <= 0.02
    assert plan.duration_s < plant.period_s()


def test_a_swing_one_transition_cannot_cancel_is_refused_with_its_bound() -> None:
    plant = ModalPlant.at(LAB, 1.0)
    modal = np.zeros((2, 2))
    modal[0, 0] = math.radians(30.0)
    problem = TransitionProblem(
        plant, 0.01, LAB.a_max, 0.0, 0.0, -LAB.v_max, LAB.v_max, modal, x_window=(-0.05, 0.05)
    )
    with pytest.raises(TransitionInfeasible, match="both modes at rest"):
        shortest(problem, 400)
