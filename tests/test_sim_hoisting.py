"""Hoisting in the soft-PLC's plant, checked against mechanics rather than the code's numbers.

- The hoist drive ramps, brakes and lands on its target exactly (finite l1'').
- Energy balance: with l1(t) prescribed the Lagrangian L(q, q', t) depends on time through
  l1 and l1', so the Jacobi function h = sum q' dL/dq' - L is no longer conserved but obeys
  dh/dt = -dL/dt|explicit = -(dL/dl1 l1' + dL/dl1' l1''): the power the hoist puts into the
  swing. L, h and the partials come from the positions of hook and DMP alone (central
  differences, exact on L's quadratic dependence), never from the equations of motion.
- Point-pendulum limit (m2 -> 0): the hook is a pendulum of slowly varying length, whose
  adiabatic invariant E / omega gives an amplitude proportional to l^(-3/4).
- docs/DESIGN.md section 4.4 on the lab rig: hoisting during an `erl` acceleration, the profile
  planned for the mid-transition rope length leaves about a third of the residual of the
  one planned for the length at the start.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable

import numpy as np
import pytest

from gateway.analysis.metrics import RESIDUAL_WINDOW_S
from gateway.physics.params import CraneParams
from gateway.profiles import load_profile
from gateway.shaping.hoist_prediction import HoistSpeedEstimator, mid_transition_length
from gateway.shaping.registry import make_shaper
from sim_plant.config import EncoderConfig, SimConfig
from sim_plant.hoist import HoistDrive
from sim_plant.plant import Plant, RopeEncoder
from tests.sim_support import CYCLE_S, LAB_RIG_MODBUS, lab_rig

H = 0.001


def _run_hoist(drive: HoistDrive, length: float, target: float) -> tuple[list[float], list[float]]:
    """Rope lengths and speeds on the step grid until the drive has arrived (the plant's rule:
    the speed changes linearly within a step)."""
    lengths, speeds = [length], [0.0]
    while not drive.arrived(lengths[-1], speeds[-1], target):
        speed = drive.next_speed(lengths[-1], speeds[-1], target)
        lengths.append(lengths[-1] + 0.5 * H * (speeds[-1] + speed))
        speeds.append(speed)
        assert len(speeds) < 100_000
    return lengths, speeds


def _max_rope_accel(speeds: list[float]) -> float:
    return max(abs(b - a) / H for a, b in itertools.pairwise(speeds))


# Braking re-aims at the target every step, so rounding in the length (1e-13 m after a long
# move) reaches the speed as 2/h times that: the ramp holds to a part in a million.
RAMP_SLACK = 1e-6


@pytest.mark.parametrize(
    "start, target, speed, accel",
    [(1.0, 0.6, 0.1, 0.5), (0.31, 1.3, 0.1, 0.5), (1.0, 1.004, 0.1, 0.5), (0.5, 1.2, 0.3, 0.07)],
)
def test_hoist_ramps_cruises_and_lands_on_the_target(
    start: float, target: float, speed: float, accel: float
) -> None:
    lengths, speeds = _run_hoist(HoistDrive(speed, accel, H), start, target)
    distance = abs(target - start)
    # The time-optimal trapezoid (or triangle, when the ramp never reaches the speed).
    if distance >= speed**2 / accel:
        optimum = distance / speed + speed / accel
    else:
        optimum = 2.0 * math.sqrt(distance / accel)
    assert (len(speeds) - 1) * H == pytest.approx(optimum, abs=2.5 * H)
    assert lengths[-1] == pytest.approx(target, abs=1e-12) and speeds[-1] == 0.0
    assert max(abs(v) for v in speeds) <= speed * (1 + 1e-12)
    assert _max_rope_accel(speeds) <= accel * (1 + RAMP_SLACK)
    assert all((b - a) * (target - start) >= 0 for a, b in itertools.pairwise(lengths))


def test_hoist_brakes_on_its_ramp_waits_and_resumes() -> None:
    drive, length, speed = HoistDrive(0.1, 0.5, H), 1.0, 0.0
    speeds = [speed]
    for k in range(6000):
        target = None if 1500 <= k < 2500 else 0.6  # inhibited for a second mid-move
        new = drive.next_speed(length, speed, target)
        length, speed = length + 0.5 * H * (speed + new), new
        speeds.append(speed)
        if k == 2499:
            assert speed == 0.0
            # Ramp up, cruise, brake over 1.7 s: the two 0.2 s ramps cover what 0.2 s at
            # full speed would, so 0.1 m/s x 1.5 s in all.
            assert length == pytest.approx(1.0 - 0.1 * 1.5, abs=1e-9)
    assert drive.arrived(length, speed, 0.6)
    assert _max_rope_accel(speeds) <= 0.5 * (1 + RAMP_SLACK)


def test_a_target_inside_the_braking_distance_is_overshot_and_reached() -> None:
    drive, length, speed = HoistDrive(0.1, 0.5, H), 1.0, 0.0
    speeds, lowest = [0.0], length
    target = 0.8
    for k in range(4000):
        if k == 1000:
            target = length - 0.002  # 2 mm ahead at full speed, 10 mm of braking needed
        new = drive.next_speed(length, speed, target)
        length, speed = length + 0.5 * H * (speed + new), new
        speeds.append(speed)
        lowest = min(lowest, length)
    assert drive.arrived(length, speed, target)
    assert lowest == pytest.approx(target - (0.01 - 0.002), abs=2e-4)
    assert _max_rope_accel(speeds) <= 0.5 * (1 + RAMP_SLACK)


def test_the_plant_moves_its_rope_as_a_quadratic_within_each_step() -> None:
    plant = Plant(lab_rig(), 1.0)
    for speed in (-0.0005, -0.001, -0.0015, -0.0015):
        plant.step(0.0, H, speed)
    # l1'' = -0.5 m/s^2 for 3 steps, then constant speed: exact on the grid.
    assert plant.rope_length_m == pytest.approx(1.0 - 0.25 * 9e-6 - 0.0015 * H, rel=1e-15)
    assert plant.rope_speed_mps == -0.0015
    assert plant.theta1 == 0.0 and plant.theta2 == 0.0  # hoisting a load at rest: no swing


def _lagrangian(crane: CraneParams, state: tuple[float, ...], l1: float, rate: float) -> float:
    """L per unit hook mass in the trolley's frame (y up), from hook and DMP velocities."""
    th1, th2, w1, w2 = state
    r, lh, g, i2 = crane.mass_ratio, crane.hook_to_dmp, crane.g, crane.inertia_sq
    phi, w12 = th1 + th2, w1 + w2
    # hook = (-l1 sin th1, -l1 cos th1); DMP centre = hook + (-lh sin phi, -lh cos phi)
    hook_vx = -rate * math.sin(th1) - l1 * math.cos(th1) * w1
    hook_vy = -rate * math.cos(th1) + l1 * math.sin(th1) * w1
    dmp_vx = hook_vx - lh * math.cos(phi) * w12
    dmp_vy = hook_vy + lh * math.sin(phi) * w12
    kinetic = 0.5 * (hook_vx**2 + hook_vy**2) + 0.5 * r * (dmp_vx**2 + dmp_vy**2 + i2 * w12**2)
    potential = -g * l1 * math.cos(th1) - r * g * (l1 * math.cos(th1) + lh * math.cos(phi))
    return kinetic - potential


def _partial(f: Callable[[float], float], x: float, step: float = 1e-3) -> float:
    """Central difference: exact (to rounding) on the quadratics L is in each variable."""
    return (f(x + step) - f(x - step)) / (2 * step)


def _jacobi(crane: CraneParams, state: tuple[float, ...], l1: float, rate: float) -> float:
    th1, th2, w1, w2 = state
    dl_dw1 = _partial(lambda w: _lagrangian(crane, (th1, th2, w, w2), l1, rate), w1)
    dl_dw2 = _partial(lambda w: _lagrangian(crane, (th1, th2, w1, w), l1, rate), w2)
    return w1 * dl_dw1 + w2 * dl_dw2 - _lagrangian(crane, state, l1, rate)


def _explicit_rate(
    crane: CraneParams, state: tuple[float, ...], l1: float, rate: float, rope_accel: float
) -> float:
    """dL/dt at fixed q, q': through l1(t) and l1'(t) only."""
    dl_dl1 = _partial(lambda length: _lagrangian(crane, state, length, rate), l1)
    dl_drate = _partial(lambda v: _lagrangian(crane, state, l1, v), rate)
    return dl_dl1 * rate + dl_drate * rope_accel


def _rope_profile() -> list[float]:
    """Rope accelerations per step, constant over pairs of steps (for Simpson's rule): still,
    hoisting up with the soft-PLC's ramp, still, hoisting down with a hard ramp, and a rope
    bouncing at +-3 m/s^2 to exercise the l1'' terms."""
    blocks: list[float] = []

    def phase(seconds: float, accel: float) -> None:
        blocks.extend([accel] * round(seconds / (2 * H)))

    phase(0.5, 0.0)
    phase(0.2, -0.5)
    phase(2.0, 0.0)
    phase(0.2, 0.5)
    phase(0.5, 0.0)
    phase(0.05, 3.0)
    phase(1.0, 0.0)
    phase(0.05, -3.0)
    for _ in range(6):
        phase(0.05, 3.0)
        phase(0.1, -3.0)
        phase(0.05, 3.0)
    phase(0.5, 0.0)
    return [a for a in blocks for _ in range(2)]


def test_the_swing_energy_changes_by_the_work_of_the_hoist() -> None:
    crane = lab_rig()
    plant = Plant(crane, 1.0)
    plant.theta1, plant.theta2, plant.omega2 = 0.06, -0.04, 0.3
    accels = _rope_profile()

    def sample(rope_accel: float) -> tuple[float, float]:
        state = (plant.theta1, plant.theta2, plant.omega1, plant.omega2)
        l1, rate = plant.rope_length_m, plant.rope_speed_mps
        return _jacobi(crane, state, l1, rate), _explicit_rate(crane, state, l1, rate, rope_accel)

    def at_rest(l1: float) -> float:
        return _jacobi(crane, (0.0, 0.0, 0.0, 0.0), l1, 0.0)

    h0, _ = sample(0.0)
    swing = h0 - at_rest(1.0)  # the swing's energy at the start
    work, worst, worst_still = 0.0, 0.0, 0.0
    for k in range(0, len(accels), 2):
        a = accels[k]
        _, p0 = sample(a)
        plant.step(0.0, H, plant.rope_speed_mps + a * H)
        _, p1 = sample(a)
        plant.step(0.0, H, plant.rope_speed_mps + a * H)
        h2, p2 = sample(a)
        work -= H / 3.0 * (p0 + 4.0 * p1 + p2)  # Simpson over the pair: dh/dt = -dL/dt|expl
        worst = max(worst, abs(h2 - h0 - work))
        if k < 500:
            worst_still = max(worst_still, abs(h2 - h0))
    # 0.22 m up at 0.1 m/s; 0.1575 m down at 0.15 m/s; the bounces return to where they began.
    assert plant.rope_length_m == pytest.approx(1.0 - 0.22 + 0.1575, abs=1e-9)
    assert plant.rope_speed_mps == pytest.approx(0.0, abs=1e-12)
    assert worst_still < 1e-9 * swing  # rope at rest: conserved as before
    assert worst < 1e-7 * swing, (worst, swing)
    # Not vacuous: besides lifting the load, the hoist did work on the swing worth a good
    # part of its energy. Leaving out any one rope-rate term breaks the balance by 9 % of the
    # swing's energy or more, a million times the tolerance.
    assert h2 - h0 - (at_rest(plant.rope_length_m) - at_rest(1.0)) > 0.3 * swing


def _peaks(values: list[float]) -> list[int]:
    """Indices of the local maxima of |values|."""
    mags = np.abs(np.asarray(values))
    inner = (mags[1:-1] > mags[:-2]) & (mags[1:-1] >= mags[2:])
    return list(np.nonzero(inner)[0] + 1)


@pytest.mark.parametrize("start, target", [(1.3, 0.31), (0.31, 1.3)])
def test_slow_hoisting_scales_a_pendulums_amplitude_as_length_to_minus_three_quarters(
    start: float, target: float
) -> None:
    base = lab_rig()
    # m2 -> 0: theta1 is a point pendulum (the hook) of length l1.
    crane = CraneParams(**{**base.model_dump(exclude={"l_2"}), "m2": 1e-6})
    plant = Plant(crane, start)
    plant.theta1 = 0.02
    drive = HoistDrive(0.02, 0.5, H)
    theta, length = [plant.theta1], [plant.rope_length_m]
    while not drive.arrived(plant.rope_length_m, plant.rope_speed_mps, target):
        plant.step(0.0, H, drive.next_speed(plant.rope_length_m, plant.rope_speed_mps, target))
        theta.append(plant.theta1)
        length.append(plant.rope_length_m)
    peaks = _peaks(theta)
    log_l = np.log([length[i] for i in peaks])
    log_a = np.log([abs(theta[i]) for i in peaks])
    slope = float(np.polyfit(log_l, log_a, 1)[0])
    assert slope == pytest.approx(-0.75, abs=0.005)  # quasi-static hoisting gives +0.25
    ratio = abs(theta[peaks[-1]]) / 0.02
    assert ratio == pytest.approx((length[peaks[-1]] / start) ** -0.75, rel=0.005)


# The hoist is up to speed (0.2 s ramp) and the speed estimate's 0.3 s window is past the
# ramp before the trolley starts.
LEAD_S = 0.5
L_START = 1.0  # rope length when the acceleration starts


def _residual_hoisting_through_erl(speed: float, plan_for: str) -> float:
    """Residual DMP swing (deg, over RESIDUAL_WINDOW_S from the end of the transition) of one
    `erl` acceleration 0 -> v_max that starts at L_START while the hoist runs at ``speed``
    (dl1/dt); the hoist brakes on its ramp when the transition ends. Planned for "mid", the
    hoist speed is the one the gateway would estimate from the 1 mm encoder every 20 ms."""
    profile = load_profile(LAB_RIG_MODBUS)
    crane, table = profile.crane, profile.erl
    assert table is not None
    shaper = make_shaper("erl", crane, erl=table)
    low, high = table.range
    accel = SimConfig().hoist_accel_mps2
    drive = HoistDrive(abs(speed), accel, H) if speed else None
    end_of_travel = low if speed < 0 else high
    # Begin the lead-in where its ramp and cruise end at L_START; the load hangs at rest
    # (hoisting a load at rest does not swing it).
    lead_m = abs(speed) * LEAD_S - speed**2 / (2 * accel)
    plant = Plant(crane, L_START - math.copysign(lead_m, speed))

    def step(trolley_speed: float, hoisting: bool) -> None:
        rope_speed = 0.0
        if drive is not None:
            target = end_of_travel if hoisting else None
            rope_speed = drive.next_speed(plant.rope_length_m, plant.rope_speed_mps, target)
        plant.step(trolley_speed, H, rope_speed)

    encoder, estimator = RopeEncoder(EncoderConfig()), HoistSpeedEstimator()
    cycle = round(CYCLE_S / H)
    for k in range(1, round(LEAD_S / H) + 1):
        step(0.0, True)
        if k % cycle == 0:
            estimator.update(k * H, encoder.read(plant.rope_length_m))
    assert estimator.speed_mps == pytest.approx(speed, abs=0.005)
    assert plant.rope_length_m == pytest.approx(L_START, abs=1e-9)
    assert plant.rope_speed_mps == pytest.approx(speed, abs=1e-12)
    assert plant.theta1 == 0.0 and plant.theta2 == 0.0
    if plan_for == "mid":
        duration = shaper.transition(L_START).duration
        predicted = mid_transition_length(L_START, estimator.speed_mps, duration, low, high)
        shape = shaper.transition(predicted)
    else:
        shape = shaper.transition(L_START)
    end = math.ceil(shape.duration / H)
    residual = 0.0
    for k in range(1, end + round(RESIDUAL_WINDOW_S / H) + 1):
        step(crane.v_max * shape.value(k * H), k <= end)
        if k >= end:
            residual = max(residual, abs(plant.theta1 + plant.theta2))
    return math.degrees(residual)


def test_without_hoisting_erl_leaves_no_residual_on_the_plant() -> None:
    """The baseline the hoisting cases are measured against (0.0001 deg)."""
    assert _residual_hoisting_through_erl(0.0, "start") < 0.001


@pytest.mark.parametrize(
    "speed, start_band",
    [(-0.05, (0.04, 0.08)), (0.05, (0.04, 0.08)), (-0.1, (0.08, 0.16)), (0.1, (0.08, 0.16))],
    ids=["up-0.05", "down-0.05", "up-0.1", "down-0.1"],
)
def test_erl_planned_for_the_mid_transition_length_leaves_a_third_of_the_residual(
    speed: float, start_band: tuple[float, float]
) -> None:
    """docs/DESIGN.md section 4.4: planned at the start length `erl` leaves 0.05 deg at
    0.05 m/s hoisting and 0.11 deg at 0.1 m/s; planned at the predicted mid-transition
    length, about 3x less."""
    at_start = _residual_hoisting_through_erl(speed, "start")
    at_mid = _residual_hoisting_through_erl(speed, "mid")
    assert start_band[0] < at_start < start_band[1]
    assert at_mid < at_start / 2.5, (at_start, at_mid)
