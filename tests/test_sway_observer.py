"""The sway observer against the nonlinear model with known inputs.

The pendulum is ``gateway.physics.integrate.simulate`` (RK4 at 1 ms, the full nonlinear
equations), or ``sim_plant.plant.Plant`` where the rope moves; the observer reads what a
PLC would give it every 20 ms (the speed quantised to 1 mm/s, the hook angle with noise),
never the simulator's state.
"""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from gateway.control.supervisor import Supervisor
from gateway.control.sway_observer import SwayObserver
from gateway.physics.integrate import simulate
from gateway.physics.model import DmpModel
from gateway.physics.modes import modal_dmp_amplitudes
from gateway.physics.params import CraneParams
from gateway.plc.signals import AxisInputs, PlcInputs
from gateway.profiles import ObserverConfig, ProfileError, load_profile, update_profile_file
from sim_plant.plant import Plant
from tests.sim_support import REPO

H = 0.001
CYCLE = 0.020
PER_CYCLE = round(CYCLE / H)
LAB = load_profile(REPO / "plc_profiles" / "lab-rig-modbus.toml").crane
INDUSTRIAL = load_profile(REPO / "plc_profiles" / "industrial-example-modbus.toml").crane


def unshaped_stop(crane: CraneParams, duration_s: float, cruise_s: float = 1.0) -> np.ndarray:
    """The trolley's speed every H: a_max up to v_max, a cruise, a stop at 3 a_max."""
    t = np.arange(round(duration_s / H) + 1) * H
    up = crane.v_max / crane.a_max
    down = crane.v_max / (3 * crane.a_max)
    v = np.clip(crane.a_max * t, 0, crane.v_max)
    braking = t > up + cruise_s
    v[braking] = np.clip(crane.v_max - 3 * crane.a_max * (t[braking] - up - cruise_s), 0, None)
    assert v[-1] == 0.0 and duration_s > up + cruise_s + down
    return v


def truth(crane: CraneParams, l1: float, v: np.ndarray) -> dict[str, np.ndarray]:
    """The nonlinear pendulum through ``v``: angles and the envelope every cycle."""
    history = simulate(DmpModel.for_lengths(crane, [l1]), v, H)
    th1, th2 = history.theta1[::PER_CYCLE, 0], history.theta2[::PER_CYCLE, 0]
    w1 = np.gradient(history.theta1[:, 0], H)[::PER_CYCLE]
    w2 = np.gradient(history.theta2[:, 0], H)[::PER_CYCLE]
    state = np.vstack([th1, th2, w1, w2])
    envelope = modal_dmp_amplitudes(crane, np.full(th1.size, l1), state).sum(axis=1)
    return {
        "hook": th1,
        "payload": th1 + th2,
        "envelope": envelope,
        "t": np.arange(th1.size) * CYCLE,
    }


def observe(
    observer: SwayObserver,
    v: np.ndarray,
    l1: float,
    hook: np.ndarray | None = None,
    noise_deg: float = 0.0,
    seed: int = 1,
) -> list:
    """Feed the observer the cycle readings of ``v`` (quantised to 1 mm/s), with the hook
    angle ``hook`` plus noise where given; its estimate every cycle."""
    rng = random.Random(seed)
    estimates = []
    for k, speed in enumerate(v[::PER_CYCLE]):
        angle = None
        if hook is not None:
            angle = hook[k] + math.radians(rng.gauss(0.0, noise_deg))
        reading = AxisInputs(speed_mps=round(speed * 1000) / 1000, swing_angle_rad=angle)
        estimates.append(observer.update(k * CYCLE, reading, l1, 0.0))
    return estimates


@pytest.mark.parametrize(("crane", "l1"), [(LAB, 0.31), (LAB, 1.3), (INDUSTRIAL, 8.0)])
def test_open_loop_on_the_nominal_plant_follows_angles_and_envelope(
    crane: CraneParams, l1: float
) -> None:
    v = unshaped_stop(crane, 25.0)
    real = truth(crane, l1, v)
    estimates = observe(SwayObserver(crane, ObserverConfig(), "speed"), v, l1)
    envelope = np.array([e.amplitude_deg for e in estimates])
    payload = np.array([e.payload_deg for e in estimates])
    hook = np.array([e.hook_deg for e in estimates])
    after = real["t"] > 5.0  # the stop is over
    true_envelope = np.degrees(real["envelope"][after])
    assert true_envelope.min() > 0.5
    assert np.max(np.abs(envelope[after] / true_envelope - 1)) < 0.03
    scale = true_envelope.max()
    assert np.max(np.abs(payload[after] - np.degrees(real["payload"][after]))) < 0.03 * scale
    assert np.max(np.abs(hook[after] - np.degrees(real["hook"][after]))) < 0.03 * scale
    assert estimates[-1].known and estimates[-1].source == "speed"


def test_the_drive_frequency_gives_what_the_speed_gives() -> None:
    v = unshaped_stop(LAB, 8.0)
    hz_per_mps = 166.0
    by_speed = observe(SwayObserver(LAB, ObserverConfig(), "speed"), v, 1.0)[-1]
    observer = SwayObserver(LAB, ObserverConfig(), "frequency", hz_per_mps)
    for k, speed in enumerate(v[::PER_CYCLE]):
        reading = AxisInputs(drive_frequency_hz=round(speed * hz_per_mps * 100) / 100)
        by_frequency = observer.update(k * CYCLE, reading, 1.0, 0.0)
    assert by_frequency.source == "frequency"
    assert abs(by_frequency.amplitude_deg - by_speed.amplitude_deg) < 0.01 * by_speed.amplitude_deg


def test_the_setpoint_source_takes_the_commanded_acceleration() -> None:
    v = unshaped_stop(LAB, 8.0)
    by_speed = observe(SwayObserver(LAB, ObserverConfig(), "speed"), v, 1.0)[-1]
    observer = SwayObserver(LAB, ObserverConfig(), "setpoint")
    speeds = v[::PER_CYCLE]
    for k in range(speeds.size):
        accel = (speeds[k] - speeds[k - 1]) / CYCLE if k else 0.0
        by_setpoint = observer.update(k * CYCLE, AxisInputs(), 1.0, accel)
    assert by_setpoint.source == "setpoint"
    assert abs(by_setpoint.amplitude_deg - by_speed.amplitude_deg) < 0.02 * by_speed.amplitude_deg


def rope_error_run(noise_deg: float | None, watch_s: float = 25.0) -> tuple[list, dict]:
    """The real rope 10 % longer than the model's: a move, then the observer with (or,
    for None, without) the noisy hook sensor."""
    l1 = 1.3
    v = unshaped_stop(LAB, watch_s)
    real = truth(LAB, l1 * 1.1, v)
    observer = SwayObserver(LAB, ObserverConfig(sensor_noise_deg=noise_deg or 0.1), "speed")
    hook = real["hook"] if noise_deg is not None else None
    return observe(observer, v, l1, hook, noise_deg or 0.0), real


def test_open_loop_drifts_with_a_rope_error_and_says_so() -> None:
    estimates, real = rope_error_run(None)
    errors = [
        abs(math.radians(e.payload_deg) - p)
        for e, p in zip(estimates, real["payload"], strict=True)
    ]
    late = real["t"] > 20.0
    scale = real["envelope"][late].max()
    assert max(np.array(errors)[late]) > 0.5 * scale  # the phase has drifted
    bound = np.radians([e.uncertainty_deg for e in estimates])
    assert np.all(np.array(errors)[real["t"] > 3.0] <= bound[real["t"] > 3.0])  # and it said so
    assert estimates[int(4.0 / CYCLE)].trusted  # just after the stop
    assert not estimates[-1].trusted and not estimates[-1].sensor


def test_the_kalman_filter_with_a_noisy_sensor_converges_where_open_loop_does_not() -> None:
    estimates, real = rope_error_run(0.1)
    late = real["t"] > 15.0
    scale = np.degrees(real["envelope"][late].max())
    payload_error = np.abs(
        np.array([e.payload_deg for e in estimates])[late] - np.degrees(real["payload"][late])
    )
    envelope_error = np.abs(
        np.array([e.amplitude_deg for e in estimates])[late] - np.degrees(real["envelope"][late])
    )
    assert payload_error.max() < 0.10 * scale
    assert envelope_error.max() < 0.10 * scale
    assert estimates[-1].sensor and estimates[-1].trusted
    assert estimates[-1].uncertainty_deg < 0.2 * scale


def test_hoisting_carries_the_physical_swing() -> None:
    """An unshaped move at 1.3 m, then the hook hoisted to 0.5 m at 0.1 m/s while it
    swings: the plant (the simulator's nonlinear one, rope rate terms included) against
    the estimate, which reads the rope length to the millimetre."""
    l1 = 1.3
    v = unshaped_stop(LAB, 20.0, cruise_s=0.2)
    plant = Plant(LAB, l1)
    observer = SwayObserver(LAB, ObserverConfig(), "speed")
    observer.update(0.0, AxisInputs(), l1, 0.0)
    for k in range(1, round(20.0 / CYCLE) + 1):
        rope = max(0.5, l1 - 0.1 * max(0.0, k * CYCLE - 3.0))
        for i in range(PER_CYCLE):
            plant.step(float(v[(k - 1) * PER_CYCLE + i + 1]), H, (rope - plant.rope_length_m) / H)
        reading = AxisInputs(speed_mps=round(plant.speed_mps * 1000) / 1000)
        estimate = observer.update(k * CYCLE, reading, round(plant.rope_length_m, 3), 0.0)
        if k * CYCLE > 3.0:
            true_deg = math.degrees(plant.swing_amplitude_rad())
            assert abs(estimate.amplitude_deg / true_deg - 1) < 0.05, (k * CYCLE, true_deg)
    assert estimate.plant is not None and abs(estimate.plant.l1 - 0.5) < 0.01


def test_no_rope_length_no_model_and_a_bad_reading_keeps_the_last() -> None:
    observer = SwayObserver(LAB, ObserverConfig(), "speed")
    estimate = observer.update(0.0, AxisInputs(), math.nan, 0.0)
    assert not estimate.known and not estimate.trusted and estimate.amplitude_deg == 0.0
    v = unshaped_stop(LAB, 5.0)
    before = observe(observer, v, 1.0)[-1]
    kept = observer.update(5.02, AxisInputs(), math.nan, 0.0)
    assert kept.known and abs(kept.amplitude_deg - before.amplitude_deg) < 1e-3
    observer.carry(INDUSTRIAL)  # another payload: another pendulum, from rest
    assert not observer.estimate.known


def test_a_lost_reading_is_bridged_by_the_speed_change_over_the_gap() -> None:
    v = unshaped_stop(LAB, 10.0, cruise_s=0.5)
    real = truth(LAB, 1.0, v)
    observer = SwayObserver(LAB, ObserverConfig(), "speed")
    speeds = v[::PER_CYCLE]
    lost = range(int(1.6 / CYCLE), int(1.8 / CYCLE))  # during the stop
    for k, speed in enumerate(speeds):
        reading = None if k in lost else AxisInputs(speed_mps=round(speed * 1000) / 1000)
        estimate = observer.update(k * CYCLE, reading, 1.0, 0.0)
        if k in lost:
            assert not estimate.trusted
    true_deg = math.degrees(real["envelope"][-1])
    assert abs(estimate.amplitude_deg / true_deg - 1) < 0.05


@pytest.mark.parametrize(
    ("values", "field"),
    [
        ({"rope_accuracy": -0.1}, "observer.rope_accuracy"),
        ({"rope_accuracy": 0.6}, "observer.rope_accuracy"),
        ({"sensor_noise_deg": 0.0}, "observer.sensor_noise_deg"),
        ({"rope_acuracy": 0.1}, "observer.rope_acuracy"),
    ],
)
def test_bad_observer_settings_are_refused_naming_the_field(
    tmp_path, values: dict, field: str
) -> None:
    target = tmp_path / "rig.toml"
    target.write_bytes((REPO / "plc_profiles" / "lab-rig-modbus.toml").read_bytes())
    with pytest.raises(ProfileError, match=field.replace(".", r"\.")):
        update_profile_file(target, {"observer": values})


def test_the_supervisor_observes_every_cycle_and_writes_the_estimate_out() -> None:
    """Driven by readings alone (the PLC's own drive moved the trolley, the gateway has a
    fault latched: the e-stop is open), the estimate follows and is written to the PLC."""
    profile = load_profile(REPO / "plc_profiles" / "lab-rig-modbus.toml")
    supervisor = Supervisor(profile)
    v = unshaped_stop(LAB, 6.0)
    direct = SwayObserver(LAB, profile.observer, "speed")
    for k, speed in enumerate(v[::PER_CYCLE]):
        axis = AxisInputs(drive_ready=True, speed_mps=round(speed * 1000) / 1000)
        reading = PlcInputs(
            estop_ok=False, rope_length_m=1.0, plc_heartbeat=k, axes={"trolley": axis}
        )
        outputs = supervisor.step(k * CYCLE, reading)
        expected = direct.update(k * CYCLE, axis, 1.0, 0.0)
    assert supervisor.fault.name == "ESTOP"
    sway = supervisor.status.axes["trolley"].sway
    assert sway.source == "speed" and sway.known
    assert outputs.axes["trolley"].swing_estimate_deg == sway.amplitude_deg > 1.0
    assert abs(sway.amplitude_deg - expected.amplitude_deg) < 1e-9


def test_a_profile_change_at_rest_keeps_the_swing_and_takes_the_new_accuracy() -> None:
    profile = load_profile(REPO / "plc_profiles" / "lab-rig-modbus.toml")
    supervisor = Supervisor(profile)
    v = unshaped_stop(LAB, 6.0)
    for k, speed in enumerate(v[::PER_CYCLE]):
        axis = AxisInputs(drive_ready=True, speed_mps=round(speed * 1000) / 1000)
        reading = PlcInputs(
            estop_ok=True, rope_length_m=1.0, plc_heartbeat=k, axes={"trolley": axis}
        )
        supervisor.step(k * CYCLE, reading)
    before = supervisor.observers["trolley"].estimate
    exact = profile.model_copy(update={"observer": ObserverConfig(rope_accuracy=0.0)})
    supervisor.reconfigure(exact)
    kept = supervisor.observers["trolley"]
    assert kept.config.rope_accuracy == 0.0 and kept.estimate.amplitude_deg == before.amplitude_deg
    after = kept.update(6.0 + CYCLE, AxisInputs(), 1.0, 0.0)
    assert before.uncertainty_deg > 0.1 and after.uncertainty_deg == 0.0 and after.trusted
