"""No port is picked for another process: the guard that says so, and the soft-PLC that
binds port 0 and tells which port it got (tests/port_guard.py says why)."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest

from gateway.demo.simulator import SimulatorProcess
from tests.port_guard import PortGuard, PortHandedOver, check, listen_ports
from tests.sim_support import LAB_RIG_MODBUS, LAB_RIG_OPCUA, port_nobody_serves

SIM = [sys.executable, "-m", "sim_plant.cli", "--profile", str(LAB_RIG_MODBUS)]


def found_free() -> int:
    """The race this guards against, on purpose: a port free a moment ago, let go."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
    return port


def test_a_process_told_a_port_found_free_is_not_started(port_guard: PortGuard) -> None:
    """The session's guard is installed: the Popen is refused before anything starts."""
    port = found_free()
    with pytest.raises(PortHandedOver, match=f"told to listen on \\[{port}\\]"):
        subprocess.Popen([*SIM, "--modbus", f"127.0.0.1:{port}"])


@pytest.mark.parametrize(
    "option",
    [
        "--modbus 127.0.0.1:{port}",
        "--modbus 127.0.0.1:0 --api {port}",
        "--opcua opc.tcp://127.0.0.1:{port}/crane",
    ],
)
def test_every_listening_option_is_checked(option: str) -> None:
    port = found_free()
    with pytest.raises(PortHandedOver):
        check([*SIM, *option.format(port=port).split()])
    check([*SIM, *option.format(port=0).split()])  # binds a free one itself: fine


def test_a_profile_served_as_it_is_is_checked_by_its_maps_port(tmp_path: Path) -> None:
    """crane-sim with neither --modbus nor --opcua serves the profile's own port."""
    port = found_free()
    profile = tmp_path / "picked.toml"
    text = LAB_RIG_MODBUS.read_text(encoding="utf-8")
    profile.write_text(text.replace("\nport = ", f"\nport = {port}  # ", 1), encoding="utf-8")
    argv = [sys.executable, "-m", "sim_plant.cli", "--profile", str(profile)]
    assert listen_ports(argv) == [port]
    with pytest.raises(PortHandedOver):
        check(argv)
    assert listen_ports([*argv, "--modbus", "127.0.0.1:0"]) == [0]  # the option wins


def test_a_held_port_and_a_restart_on_a_port_bound_before_pass() -> None:
    with port_nobody_serves() as held:  # a test holding it, to see the refusal
        check([*SIM, "--modbus", f"127.0.0.1:{held}"])
    again = found_free()
    check([*SIM, "--modbus", f"127.0.0.1:{again}"], bound_before={again})
    with pytest.raises(PortHandedOver):
        check([*SIM, "--modbus", f"127.0.0.1:{again}"])


@pytest.mark.protocol
def test_the_soft_plc_binds_port_0_and_its_parent_learns_the_ports(tmp_path: Path) -> None:
    sim = SimulatorProcess(
        LAB_RIG_MODBUS,
        tmp_path / "recording.csv",
        modbus_port=0,
        opcua_port=0,
        log=tmp_path / "crane-sim.log",
        maps_from=LAB_RIG_OPCUA,
    )
    argv = sim.command_line()
    assert listen_ports(argv) == [0, 0, 0]  # --api, --modbus, --opcua
    with sim:
        ports = (sim.api_port, sim.modbus_port, sim.opcua_port)
        assert all(ports) and len(set(ports)) == 3, ports
        assert sim.state()["time_s"] >= 0.0  # the operator API, on the port it announced
        for port in (sim.modbus_port, sim.opcua_port):
            assert port is not None
            socket.create_connection(("127.0.0.1", port), timeout=5).close()
    assert "Modbus TCP on 127.0.0.1:" in (tmp_path / "crane-sim.log").read_text()
