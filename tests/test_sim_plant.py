"""The plant: scalar swing equations against gateway.physics, energy, geometry, encoder.

The rope-rate terms and the hoist drive are tested in `tests/test_sim_hoisting.py`.
"""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from gateway.payloads import PayloadRecipe
from gateway.physics.model import DmpModel
from sim_plant.config import EncoderConfig
from sim_plant.plant import Plant, RopeEncoder, SwingConstants, swing_derivative
from tests.sim_support import lab_rig

H = 0.001


@pytest.mark.slow
def test_scalar_equations_match_the_model_on_random_states() -> None:
    """With the rope at rest (l1' = l1'' = 0) the plant's equations are the gateway's."""
    crane = lab_rig()
    constants = SwingConstants.for_crane(crane)
    rng = random.Random(1)
    for _ in range(300):
        l1 = rng.uniform(crane.l1_min, crane.l1_max)
        state = [
            rng.uniform(-0.6, 0.6),
            rng.uniform(-0.6, 0.6),
            rng.uniform(-2, 2),
            rng.uniform(-3, 3),
        ]
        accel = rng.uniform(-2.0, 2.0)
        expected = DmpModel.for_lengths(crane, l1).derivative(np.array(state)[:, None], accel)
        got = swing_derivative(constants, *state, accel, l1, 0.0, 0.0)
        assert got == pytest.approx(tuple(expected[2:, 0]), rel=1e-12, abs=1e-12)


def _numpy_rk4(model: DmpModel, state: np.ndarray, accel: float) -> np.ndarray:
    k1 = model.derivative(state, accel)
    k2 = model.derivative(state + 0.5 * H * k1, accel)
    k3 = model.derivative(state + 0.5 * H * k2, accel)
    k4 = model.derivative(state + H * k3, accel)
    return state + H / 6.0 * (k1 + 2.0 * (k2 + k3) + k4)


@pytest.mark.slow
def test_plant_step_is_rk4_of_the_model_with_the_mean_acceleration() -> None:
    crane = lab_rig()
    plant, model = Plant(crane, 0.8), DmpModel.for_lengths(crane, 0.8)
    state = np.zeros((4, 1))
    speeds = [min(0.15 * k * H, 0.176) for k in range(1, 2001)]
    previous = 0.0
    for speed in speeds:
        plant.step(speed, H)
        state = _numpy_rk4(model, state, (speed - previous) / H)
        previous = speed
    got = [plant.theta1, plant.theta2, plant.omega1, plant.omega2]
    assert got == pytest.approx(state[:, 0].tolist(), rel=1e-9, abs=1e-12)
    # Trapezoidal position of a piecewise-linear speed is exact.
    assert plant.position_m == pytest.approx(H * (sum(speeds) - speeds[-1] / 2), rel=1e-12)


def _energy(plant: Plant) -> float:
    model = DmpModel.for_lengths(plant.params, plant.rope_length_m)
    state = np.array([[plant.theta1], [plant.theta2], [plant.omega1], [plant.omega2]])
    return float(model.energy(state)[0])


def test_without_input_and_damping_the_plant_keeps_its_energy() -> None:
    plant = Plant(lab_rig(), 1.0)
    plant.theta1, plant.theta2, plant.omega2 = 0.08, -0.05, 0.3
    plant.speed_mps = 0.1  # constant speed: no acceleration, no input
    at_rest = -plant.params.g * 1.0 * (1 + plant.params.mass_ratio) - (
        plant.params.mass_ratio * plant.params.g * plant.params.hook_to_dmp
    )
    start = _energy(plant)
    for _ in range(20_000):
        plant.step(0.1, H)
    assert abs(_energy(plant) - start) < 1e-7 * (start - at_rest)


@pytest.mark.slow
def test_sensor_geometry_is_the_models_geometry() -> None:
    """Under a constant trolley acceleration a, the energy in the trolley's frame plus the
    potential of the inertial force, a * (m1 x_hook + m2 x_dmp) relative to the trolley, is
    conserved; that holds only with the positions the equations of motion were derived from."""
    crane = lab_rig()
    plant, a = Plant(crane, 1.0), 0.5
    r = crane.mass_ratio

    def conserved(sign: float) -> float:
        hook = sign * (plant.hook_x_m - plant.position_m)
        dmp = sign * (plant.dmp_x_m - plant.position_m)
        return _energy(plant) + a * (hook + r * dmp)

    start, flipped_start = conserved(1.0), conserved(-1.0)
    worst = flipped_worst = 0.0
    for k in range(1, 5001):
        plant.step(a * k * H, H)
        worst = max(worst, abs(conserved(1.0) - start))
        flipped_worst = max(flipped_worst, abs(conserved(-1.0) - flipped_start))
    assert worst < 1e-8
    assert flipped_worst > 1e4 * worst  # the opposite sign is plainly wrong


def test_a_load_lags_behind_an_accelerating_trolley() -> None:
    plant = Plant(lab_rig(), 1.0)
    for k in range(1, 301):
        plant.step(0.3 * k * H, H)
    assert plant.theta1 > 0
    assert plant.hook_x_m < plant.position_m
    assert plant.dmp_x_m < plant.hook_x_m


def test_hoisting_changes_the_swing_frequency() -> None:
    """The free swing's period follows the rope length."""

    def first_crossing(length: float) -> float:
        plant = Plant(lab_rig(), length)
        plant.theta1 = 0.02
        for k in range(1, 10_000):
            plant.step(0.0, H)
            if plant.theta1 < 0:
                return k * H
        raise AssertionError("no zero crossing")

    assert first_crossing(0.4) < first_crossing(1.2)


def test_the_swing_amplitude_bounds_the_free_swing_and_is_nearly_reached() -> None:
    """The two modes' periods are incommensurate, so within half a minute they come close
    to phase and the DMP angle gets close to the sum of their amplitudes, never beyond it."""
    plant = Plant(lab_rig(), 1.0)
    plant.theta1, plant.omega2 = 0.005, 0.02
    bound = plant.swing_amplitude_rad()
    peak = 0.0
    for _ in range(30_000):
        plant.step(0.0, H)
        peak = max(peak, abs(plant.theta1 + plant.theta2))
    assert 0.99 * bound < peak <= bound * (1 + 1e-3)
    assert plant.swing_amplitude_rad() == pytest.approx(bound, rel=1e-3)


def test_carrying_another_payload_hangs_it_still_on_the_same_rope() -> None:
    crane = lab_rig()
    beam = PayloadRecipe(id=1, name="short beam", l_p=0.30, l_2=0.70, m2=3.0).crane_on(crane)
    plant = Plant(crane, 0.8)
    plant.theta1, plant.omega1, plant.position_m = 0.01, 0.02, 1.5
    plant.carry(beam)
    assert (plant.theta1, plant.theta2, plant.omega1, plant.omega2) == (0, 0, 0, 0)
    assert plant.params is beam and plant.rope_length_m == 0.8
    assert plant.dmp_x_m == plant.hook_x_m == plant.position_m == 1.5
    assert plant.swing_amplitude_rad() == 0


def test_encoder_quantises_to_a_millimetre_with_offset() -> None:
    encoder = RopeEncoder(EncoderConfig(offset_m=0.0034))
    assert encoder.read(0.81234) == pytest.approx(0.816)
    exact = RopeEncoder(EncoderConfig())
    for length in (0.3104, 0.9996, 1.2995):
        reading = exact.read(length)
        assert abs(reading - length) <= 0.0005 + 1e-12
        assert math.isclose(reading * 1000, round(reading * 1000), abs_tol=1e-6)


def test_encoder_noise_is_seeded() -> None:
    def readings(seed: int) -> list[float]:
        encoder = RopeEncoder(EncoderConfig(noise_m=0.002, seed=seed))
        return [encoder.read(1.0) for _ in range(2000)]

    first = readings(7)
    assert first == readings(7)
    assert first != readings(8)
    assert 0.0015 < float(np.std(first)) < 0.0025
