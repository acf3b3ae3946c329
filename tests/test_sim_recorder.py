"""The recorder writes the documented columns, one row per record period."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from sim_plant.clock import VirtualClock
from sim_plant.recorder import COLUMNS, Recorder
from sim_plant.softplc import SoftPlc
from tests.sim_support import CRUISE_HZ, ScriptedGateway, lab_rig

DOCUMENTED = [
    "t_s",
    "setpoint_hz",
    "drive_output_hz",
    "trolley_speed_mps",
    "trolley_position_m",
    "theta1_rad",
    "theta2_rad",
    "rope_length_m",
    "hook_x_m",
    "dmp_x_m",
    "gateway_run",
    "gateway_state",
    "forward",
    "reverse",
    "estop_ok",
    "remote_enable",
    "drive_ready",
    "drive_fault",
    "watchdog_tripped",
    "hoist_moving",
    "swing_sensor_rad",
    "gateway_swing_estimate_deg",
    "settle_request",
]


def _read(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with path.open(newline="") as file:
        reader = csv.DictReader(file)
        return list(reader.fieldnames or []), list(reader)


def test_recording_has_the_documented_columns_and_rows(tmp_path: Path) -> None:
    assert list(COLUMNS) == DOCUMENTED
    path = tmp_path / "run.csv"
    sim = SoftPlc(lab_rig(), recorder=Recorder(path))
    gateway = ScriptedGateway(sim, reverse=True, setpoint_hz=CRUISE_HZ)
    sim.panel.axes["trolley"].reverse = True
    gateway.advance(0.1)
    gateway.run = True
    gateway.advance(1.9)
    sim.recorder.close()

    header, rows = _read(path)
    assert header == DOCUMENTED
    assert len(rows) == 201  # t = 0 and every 10 ms
    assert [float(r["t_s"]) for r in rows[:3]] == [0.0, 0.01, 0.02]
    last = rows[-1]
    assert float(last["t_s"]) == pytest.approx(sim.time_s)
    assert float(last["setpoint_hz"]) == pytest.approx(-CRUISE_HZ)
    assert float(last["drive_output_hz"]) == pytest.approx(sim.drive.output_hz)
    assert float(last["trolley_speed_mps"]) == pytest.approx(sim.plant.speed_mps, rel=1e-8)
    assert float(last["trolley_speed_mps"]) < -0.1
    assert float(last["trolley_position_m"]) == pytest.approx(sim.plant.position_m, rel=1e-8)
    assert float(last["theta1_rad"]) == pytest.approx(sim.plant.theta1, rel=1e-8)
    assert float(last["theta2_rad"]) == pytest.approx(sim.plant.theta2, rel=1e-8)
    assert float(last["rope_length_m"]) == 1.0
    assert float(last["dmp_x_m"]) == pytest.approx(sim.plant.dmp_x_m, rel=1e-8)
    assert (last["gateway_run"], last["reverse"], last["forward"]) == ("1", "1", "0")
    assert (last["estop_ok"], last["drive_ready"], last["drive_fault"]) == ("1", "1", "0")
    assert {r["hoist_moving"] for r in rows} == {"0"}


async def test_an_async_run_records_the_same_rows_as_stepping(tmp_path: Path) -> None:
    def scenario_sim(path: Path) -> SoftPlc:
        sim = SoftPlc(lab_rig(), recorder=Recorder(path))
        sim.panel.axes["trolley"].forward = True
        sim.plant.theta1 = 0.05  # a free swing, so that the rows differ
        return sim

    stepped = scenario_sim(tmp_path / "stepped.csv")
    stepped.step(3.0)
    stepped.recorder.close()
    run = scenario_sim(tmp_path / "run.csv")
    await run.run(VirtualClock(frame_s=0.05), duration_s=3.0)
    run.recorder.close()
    assert (tmp_path / "run.csv").read_text() == (tmp_path / "stepped.csv").read_text()
    assert len(_read(tmp_path / "run.csv")[1]) == 301
