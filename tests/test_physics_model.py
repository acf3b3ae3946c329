"""The DMP model against analytic results: linear modes, single-pendulum limit, energy,
and the paper's Table 2 (IAE and ISE rows)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gateway.physics.integrate import simulate
from gateway.physics.model import DmpModel
from gateway.physics.modes import linear_modes, modal_dmp_amplitudes
from gateway.physics.params import CraneParams

LAB_RIG = CraneParams(
    l_h=0.86, l_p=0.48, m1=0.4, m2=5.5, l1_min=0.31, l1_max=1.30, v_max=0.176, a_max=0.15
)


def quartic_omegas(crane: CraneParams, l1: float) -> tuple[float, float]:
    """Roots of det(K - w^2 M) = 0 from the Lagrangian written out by hand (per unit m1).

    T = 1/2 l1^2 w1^2 + R/2 [l1^2 w1^2 + l_h^2 (w1+w2)^2 + 2 l1 l_h w1 (w1+w2) + I^2 (w1+w2)^2]
    V = -(1+R) g l1 cos th1 - R g l_h cos(th1+th2)
    """
    r, lh, i2, g = crane.m2 / crane.m1, crane.l_h, crane.l_p**2 / 12, crane.g
    m11 = l1**2 + r * ((l1 + lh) ** 2 + i2)
    m12 = r * (lh**2 + l1 * lh + i2)
    m22 = r * (lh**2 + i2)
    k11 = (1 + r) * g * l1 + r * g * lh
    k12 = k22 = r * g * lh
    a = m11 * m22 - m12**2
    b = -(m11 * k22 + m22 * k11 - 2 * m12 * k12)
    c = k11 * k22 - k12**2
    disc = math.sqrt(b * b - 4 * a * c)
    return math.sqrt((-b - disc) / (2 * a)), math.sqrt((-b + disc) / (2 * a))


@pytest.mark.parametrize("l1", [0.31, 0.6, 1.0, 1.3])
def test_linear_modes_match_the_double_pendulum_quartic(l1: float) -> None:
    modes = linear_modes(LAB_RIG, [l1])
    expected = quartic_omegas(LAB_RIG, l1)
    assert modes.omega[0] == pytest.approx(expected, rel=1e-10)


def test_lab_rig_half_periods_are_the_papers_shaper_timings() -> None:
    # Table 3 of the paper: ZV-ZV impulses at 0.21 s and 1.36 s for l1 = 1 m.
    tau1, tau2 = linear_modes(LAB_RIG, [1.0]).half_periods[0]
    assert tau1 == pytest.approx(1.36, abs=0.005)
    assert tau2 == pytest.approx(0.21, abs=0.005)
    assert LAB_RIG.g / linear_modes(LAB_RIG, [1.0]).omega1[0] ** 2 == pytest.approx(1.838, abs=1e-3)


def _tiny_payload(l1: float) -> CraneParams:
    return CraneParams(
        l_h=0.5, l_p=1e-6, m1=1.0, m2=1e-9, l1_min=0.1, l1_max=3.0, v_max=0.2, a_max=0.2
    )


def test_vanishing_payload_is_a_single_pendulum_of_length_l1() -> None:
    crane = _tiny_payload(1.2)
    assert linear_modes(crane, [1.2]).omega1[0] == pytest.approx(math.sqrt(9.81 / 1.2), rel=1e-6)


def _agm(a: float, b: float) -> float:
    while abs(a - b) > 1e-15:
        a, b = 0.5 * (a + b), math.sqrt(a * b)
    return a


def test_vanishing_payload_swings_with_the_exact_large_amplitude_period() -> None:
    """Nonlinear check: T = 4 sqrt(l/g) K(sin(th0/2)), K(k) = pi / (2 AGM(1, sqrt(1 - k^2)))."""
    l1, th0, h = 1.2, math.radians(30), 0.0005
    crane = _tiny_payload(l1)
    k = math.sin(th0 / 2)
    period = 4 * math.sqrt(l1 / crane.g) * math.pi / (2 * _agm(1.0, math.sqrt(1 - k * k)))
    n = int(1.6 * period / h)
    swing = simulate(
        DmpModel.for_lengths(crane, [l1]), np.zeros(n + 1), h, initial_state=[th0, -th0, 0, 0]
    )
    theta = swing.theta1[:, 0]
    # first downward zero crossing after one full period: interpolate the crossings
    crossings = np.nonzero((theta[:-1] > 0) & (theta[1:] <= 0))[0]
    times = [swing.t[i] + h * theta[i] / (theta[i] - theta[i + 1]) for i in crossings[:2]]
    assert times[1] - times[0] == pytest.approx(period, rel=1e-6)
    assert period / (2 * math.pi * math.sqrt(l1 / crane.g)) > 1.017  # really nonlinear


@pytest.mark.slow
def test_free_motion_conserves_energy_to_integrator_accuracy() -> None:
    """Energy drift over 20 s is tiny and shrinks like h^4 (RK4's order): integrator error."""
    model = DmpModel.for_lengths(LAB_RIG, [0.31, 1.0, 1.3])
    start = np.array([[0.15, 0.1, 0.05], [-0.1, 0.2, 0.0], [0.0, 0.3, -0.2], [0.5, 0.0, 0.1]])
    swing_energy = model.energy(start) - model.energy(np.zeros((4, 3)))

    def drift(h: float) -> np.ndarray:
        swing = simulate(model, np.zeros(int(20 / h) + 1), h, initial_state=start)
        return np.abs(model.energy(swing.final_state) - model.energy(start)) / swing_energy

    fine, coarse = drift(0.001), drift(0.004)
    assert np.all(fine < 1e-8)
    assert np.all(coarse[:2] / fine[:2] > 4**4 / 2)  # fourth order, with margin


@pytest.mark.slow
def test_derivative_matches_a_finite_difference_of_energy_free_flow() -> None:
    """The model's state derivative keeps dE/dt = 0 exactly at random states."""
    rng = np.random.default_rng(7)
    model = DmpModel.for_lengths(LAB_RIG, rng.uniform(0.31, 1.3, 50))
    state = rng.normal(0, 0.3, (4, 50))
    eps = 1e-6
    de = (
        model.energy(state + eps * model.derivative(state, 0.0))
        - model.energy(state - eps * model.derivative(state, 0.0))
    ) / (2 * eps)
    assert np.max(np.abs(de)) < 1e-7


def test_modal_amplitudes_of_a_pure_mode_are_that_mode_only() -> None:
    modes = linear_modes(LAB_RIG, [1.0])
    shape = modes.shapes[0][:, 1] * 1e-3
    amp = modal_dmp_amplitudes(LAB_RIG, [1.0], np.array([[shape[0]], [shape[1]], [0.0], [0.0]]))
    assert amp[0, 0] < 1e-15
    assert amp[0, 1] == pytest.approx(abs(shape.sum()), rel=1e-12)


def _paper_relation_velocity(l_v: float, t_alpha: float, t: np.ndarray):
    """Eq. (7) as printed, written out independently of gateway.physics.two_pulse."""
    omega = math.sqrt(LAB_RIG.g / l_v)
    alpha = omega * t_alpha
    t_beta = 2 * math.atan2(math.sin(alpha), 2 - math.cos(alpha)) / omega
    accel = LAB_RIG.v_max / (2 * t_alpha - t_beta)

    def ramp(start: float, width: float):
        r = np.clip(t - start, 0, width)
        return r, 0.5 * r * r + width * np.maximum(t - start - width, 0)

    (v1, x1), (v2, x2) = ramp(0, t_alpha), ramp(t_alpha + t_beta, t_alpha - t_beta)
    return accel * (v1 + v2), accel * (x1 + x2), 2 * t_alpha


@pytest.mark.parametrize(
    ("l_v", "t_alpha", "max_deg", "residual_deg"),
    [(1.859, 1.368, 0.764, 0.032), (1.716, 1.316, 0.794, 0.097)],  # Table 2: IAE, ISE
    ids=["IAE", "ISE"],
)
def test_model_reproduces_table_2(l_v, t_alpha, max_deg, residual_deg) -> None:
    h = 0.001
    t = np.arange(0, 12.0 + h / 2, h)
    v, x, end = _paper_relation_velocity(l_v, t_alpha, t)
    swing = simulate(DmpModel.for_lengths(LAB_RIG, [1.0]), v, h, position=x)
    dmp = np.degrees(np.abs(swing.dmp_angle[:, 0]))
    assert dmp.max() == pytest.approx(max_deg, rel=0.05)
    assert dmp[t >= end].max() == pytest.approx(residual_deg, rel=0.05)
