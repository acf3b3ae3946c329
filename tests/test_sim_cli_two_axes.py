"""`crane-sim` with a two-axis profile: it serves and records the bridge, and refuses the
bridge's scenario actions on a one-axis profile."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from sim_plant.cli import main
from sim_plant.recorder import COLUMNS, columns
from tests.sim_support import LAB_RIG_MODBUS, REPO

TWO_AXIS = {
    transport: REPO / "plc_profiles" / f"lab-rig-2axis-{transport}.toml"
    for transport in ("modbus", "opcua")
}
SCENARIO = (
    '[[action]]\nt = 0.1\ndo = "press_bridge_forward"\n\n'
    '[[action]]\nt = 0.2\ndo = "bridge_target"\nposition_m = 1.5\n\n'
    '[[action]]\nt = 0.3\ndo = "end"\n'
)


@pytest.mark.slow
@pytest.mark.parametrize("transport", ["modbus", "opcua"])
def test_crane_sim_serves_and_records_a_two_axis_profile(
    tmp_path: Path, transport: str, capsys: pytest.CaptureFixture[str]
) -> None:
    scenario, record = tmp_path / "bridge.toml", tmp_path / "run.csv"
    scenario.write_text(SCENARIO, encoding="utf-8")
    server = ["--modbus", "127.0.0.1:0"] if transport == "modbus" else []
    if transport == "opcua":
        server = ["--opcua", "opc.tcp://127.0.0.1:0/crane"]
    argv = ["--profile", str(TWO_AXIS[transport]), *server, "--scenario", str(scenario)]
    assert main([*argv, "--record", str(record), "--speed", "2"]) == 0
    out = capsys.readouterr().out
    assert ("Modbus TCP on" if transport == "modbus" else "OPC UA on") in out
    with record.open(newline="") as file:
        reader = csv.DictReader(file)
        rows = list(reader)
    assert tuple(reader.fieldnames or ()) == columns(("trolley", "bridge"))
    assert reader.fieldnames[len(COLUMNS)] == "bridge_setpoint_hz"
    pressed = {row["bridge_forward"] for row in rows if float(row["t_s"]) > 0.1}
    assert pressed == {"1"}
    assert {row["forward"] for row in rows} == {"0"}


def test_a_bridge_scenario_is_refused_on_a_one_axis_profile(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scenario = tmp_path / "bridge.toml"
    scenario.write_text(SCENARIO, encoding="utf-8")
    argv = ["--profile", str(LAB_RIG_MODBUS), "--modbus", "127.0.0.1:0"]
    assert main([*argv, "--scenario", str(scenario)]) == 2
    err = capsys.readouterr().err
    assert err == (
        f"crane-sim: {scenario}:3: action 1: do: 'press_forward' on axis 'bridge': this crane "
        "has no bridge axis (its axes: trolley)\n"
    )
