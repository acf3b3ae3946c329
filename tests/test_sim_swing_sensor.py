"""The soft-PLC's swing sensor (noise, offset, quantisation, sampling; seeded) and its settle
button (operator API and scenario steps), in stepping mode."""

from __future__ import annotations

import csv
import math
import statistics
from pathlib import Path

import httpx
import pytest
from pydantic import ValidationError

from gateway.profiles import load_profile
from sim_plant.commands import parse_command
from sim_plant.config import SimConfig, SwingSensorConfig
from sim_plant.operator_api import create_app
from sim_plant.recorder import Recorder
from sim_plant.scenario import parse_scenario
from sim_plant.softplc import SoftPlc
from sim_plant.swing_sensor import SwingSensor
from tests.image_support import outputs
from tests.sim_support import REPO, lab_rig

STEP = 0.001


def readings_deg(sensor: SwingSensor, theta1_deg: float, samples: int) -> list[float]:
    """One reading per sample period of a plane hanging at ``theta1_deg``."""
    every = round(sensor.config.period_s / STEP)
    found = []
    for _ in range(samples):
        found.append(math.degrees(sensor.sample(math.radians(theta1_deg))))
        for _ in range(every - 1):
            sensor.sample(math.radians(theta1_deg))
    return found


def test_noise_offset_and_quantisation_have_the_configured_statistics() -> None:
    config = SwingSensorConfig(noise_deg=0.05, offset_deg=0.02, resolution_deg=0.01, seed=7)
    found = readings_deg(SwingSensor(config, STEP, config.seed), 0.3, 4000)
    # mean: truth + offset within 4 standard errors; quantising adds resolution^2 / 12
    assert statistics.fmean(found) == pytest.approx(0.32, abs=4 * 0.05 / math.sqrt(4000))
    spread = math.sqrt(0.05**2 + 0.01**2 / 12)
    assert statistics.stdev(found) == pytest.approx(spread, rel=0.05)
    assert all(abs(r / 0.01 - round(r / 0.01)) < 1e-6 for r in found), "on the 0.01 deg grid"
    assert len(set(found)) > 20, "noise, not a constant"


def test_a_reading_is_held_between_samples_and_repeats_with_its_seed() -> None:
    config = SwingSensorConfig(noise_deg=0.1, period_s=0.02, seed=3)
    sensor = SwingSensor(config, STEP, config.seed)
    ticks = [sensor.sample(math.radians(1.0)) for _ in range(100)]
    changes = [k for k in range(1, 100) if ticks[k] != ticks[k - 1]]
    assert changes and all(k % 20 == 0 for k in changes), "a new value only every 20 ms"
    again = SwingSensor(config, STEP, config.seed)
    assert [again.sample(math.radians(1.0)) for _ in range(100)] == ticks
    other = SwingSensor(config, STEP, config.seed + 1)
    assert [other.sample(math.radians(1.0)) for _ in range(100)] != ticks


def test_the_served_reading_follows_the_swinging_hook_within_its_noise() -> None:
    noise = 0.05
    config = SimConfig(swing_sensor=SwingSensorConfig(noise_deg=noise, period_s=0.01, seed=11))
    sim = SoftPlc(lab_rig(), config)
    sim.plant.theta1 = math.radians(1.0)  # released from 1 deg: it swings
    errors, spans = [], []
    for _ in range(2000):  # 20 s, one reading every 10 ms, read just after it is taken
        sim.step(0.010)
        truth = sim.image.sensors.axes["trolley"].theta1_rad
        reading = sim.image.inputs.axes["trolley"].swing_angle_rad
        assert reading is not None
        assert truth == sim.plant.theta1, "the evaluation sensor stays the truth"
        errors.append(math.degrees(reading - truth))
        spans.append(math.degrees(truth))
    assert max(spans) - min(spans) > 1.5, "the hook swung"
    assert statistics.fmean(errors) == pytest.approx(0.0, abs=4 * noise / math.sqrt(2000))
    assert statistics.stdev(errors) == pytest.approx(
        math.hypot(noise, 0.01 / math.sqrt(12)), rel=0.08
    )


def test_each_plane_has_a_sensor_of_its_own() -> None:
    profile = load_profile(REPO / "plc_profiles" / "lab-rig-2axis-modbus.toml")
    sim = SoftPlc.from_profile(profile, SimConfig(swing_sensor=SwingSensorConfig(noise_deg=0.2)))
    trolley, bridge = [], []
    for _ in range(50):
        sim.step(0.020)
        own = sim.image.inputs.axes
        trolley.append(own["trolley"].swing_angle_rad)
        bridge.append(own["bridge"].swing_angle_rad)
    assert trolley != bridge, "independent noise on the two planes (seed, seed + 1)"


def test_a_sample_period_must_be_whole_plant_steps() -> None:
    with pytest.raises(ValidationError, match=r"swing_sensor\.period_s = 0\.0125 s"):
        SimConfig(swing_sensor=SwingSensorConfig(period_s=0.0125))
    with pytest.raises(ValidationError):
        SwingSensorConfig(resolution_deg=0.0)


async def test_the_settle_button_from_the_operator_api_and_a_scenario() -> None:
    sim = SoftPlc(lab_rig())
    app = create_app(sim)
    transport = httpx.ASGITransport(app=app)
    async with httpx.AsyncClient(transport=transport, base_url="http://sim") as client:
        pressed = await client.post("/api/v1/operator", json={"do": "press_settle"})
        assert pressed.status_code == 200
        sim.step(STEP)
        assert sim.image.inputs.settle_request is True
        assert (await client.get("/api/v1/state")).json()["inputs"]["settle_request"] is True
        await client.post("/api/v1/operator", json={"do": "release_settle"})
        sim.step(STEP)
        assert sim.image.inputs.settle_request is False
    scenario = parse_scenario(
        '[[action]]\nt = 0.5\ndo = "press_settle"\n\n[[action]]\nt = 0.6\ndo = "release_settle"\n',
        "settle.toml",
    )
    sim = SoftPlc(lab_rig(), scenario=scenario)
    held = []
    for _ in range(100):
        sim.step(0.010)
        held.append(sim.image.inputs.settle_request)
    # the action at t runs in the tick that starts at t: the step covering 0.50-0.51 s
    assert (held.index(True), held.index(False, 50)) == (50, 60), "pressed 0.5 s, released 0.6 s"


def test_the_recording_has_the_reading_the_estimate_and_the_button(tmp_path: Path) -> None:
    path = tmp_path / "run.csv"
    config = SimConfig(swing_sensor=SwingSensorConfig(noise_deg=0.0, resolution_deg=0.01))
    sim = SoftPlc(lab_rig(), config, recorder=Recorder(path))
    sim.plant.theta1 = math.radians(0.5)
    sim.image.accept_outputs(outputs(swing_estimate_deg=1.5, heartbeat=1))
    sim.apply(parse_command({"do": "press_settle"}))
    sim.step(0.1)
    sim.recorder.close()  # type: ignore[union-attr]
    with path.open(newline="") as file:
        last = list(csv.DictReader(file))[-1]
    assert float(last["gateway_swing_estimate_deg"]) == 1.5
    assert last["settle_request"] == "1"
    reading, truth = float(last["swing_sensor_rad"]), float(last["theta1_rad"])
    # sampled in this very tick (every 20 ms), so only the 0.01 deg quantisation differs
    assert reading != truth and abs(math.degrees(reading - truth)) <= 0.005 + 1e-6
