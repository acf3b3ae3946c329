"""`crane-sim`: usage errors, and a hardware-in-the-loop run over real sockets.

The HIL tests start `crane-sim` as a separate process and play the gateway with plain
protocol clients, so they check the wiring (servers, real-time loop, recorder, signals),
not the servers' own details, which their own tests cover.
"""

from __future__ import annotations

import asyncio
import csv
import signal
import sys
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from urllib.parse import urlsplit

import httpx
import pytest
from asyncua import Client, ua
from pymodbus.client import AsyncModbusTcpClient

from gateway.plc.register_codec import decode_block, encode_block
from gateway.plc.signal_names import outputs_from_signals, signals_of_outputs
from gateway.profiles import load_profile
from sim_plant.cli import main
from tests.sim_support import CRUISE_HZ, LAB_RIG_MODBUS, LAB_RIG_OPCUA, two_payload_profile
from tests.tiers import WALL_CLOCK

MODBUS_MAP = load_profile(LAB_RIG_MODBUS).plc.modbus


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--profile", "nope.toml"], "no such profile file"),
        (["--profile", str(LAB_RIG_MODBUS), "--opcua", "opc.tcp://127.0.0.1:4999"], "[plc.opcua]"),
        (["--profile", str(LAB_RIG_MODBUS), "--opcua-user", "op"], "--opcua-secure"),
        (
            ["--profile", str(LAB_RIG_MODBUS), "--payload", "7"],
            "--payload 7: no payload 7 on this crane (its payloads: 0, 1)",
        ),
    ],
)
def test_usage_errors_exit_2_with_one_line(
    argv: list[str], words: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert words in err and err.count("\n") == 1


def test_an_invalid_scenario_is_refused_before_serving(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scenario = tmp_path / "bad.toml"
    scenario.write_text('[[action]]\nt = 1\ndo = "press_forward"\n[[action]]\nt = 2\ndo = "x"\n')
    argv = [
        "--profile",
        str(LAB_RIG_MODBUS),
        "--modbus",
        "127.0.0.1:0",
        "--scenario",
        str(scenario),
    ]
    assert main(argv) == 2
    assert f"{scenario}:6:" in capsys.readouterr().err


@asynccontextmanager
async def _crane_sim(*args: str) -> AsyncIterator[asyncio.subprocess.Process]:
    process = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "sim_plant.cli", *args, stdout=asyncio.subprocess.PIPE
    )
    assert process.stdout is not None
    try:
        yield process
    finally:
        if process.returncode is None:
            process.kill()
            await process.wait()


async def _wait_for(process: asyncio.subprocess.Process, words: str) -> str:
    assert process.stdout is not None
    while True:
        line = (await asyncio.wait_for(process.stdout.readline(), 20)).decode()
        assert line, "crane-sim exited early"
        if words in line:
            return line


async def _port(process: asyncio.subprocess.Process, listener: str) -> int:
    """The port crane-sim bound for ``listener`` ("Modbus TCP", "OPC UA", "operator API"),
    asked for port 0, as it announced it."""
    line = await _wait_for(process, f"{listener} on ")
    address = line.split(f"{listener} on ", 1)[1].strip()
    port = urlsplit(address if "://" in address else f"//{address}").port
    assert port, line
    return port


@pytest.mark.protocol
@WALL_CLOCK
async def test_modbus_hil_move_watchdog_and_clean_sigterm(tmp_path: Path) -> None:
    record = tmp_path / "run.csv"
    args = ("--profile", str(LAB_RIG_MODBUS), "--modbus", "127.0.0.1:0")
    async with _crane_sim(*args, "--record", str(record)) as process:
        port = await _port(process, "Modbus TCP")
        client = AsyncModbusTcpClient("127.0.0.1", port=port)
        await client.connect()
        heartbeat = 0

        async def cycle(run: bool, alive: bool = True) -> dict:
            nonlocal heartbeat
            heartbeat += alive
            outputs = outputs_from_signals(
                {"run": run, "frequency_setpoint_hz": CRUISE_HZ, "heartbeat": heartbeat}
            )
            words = encode_block(MODBUS_MAP.outputs, signals_of_outputs(outputs))
            await client.write_registers(address=10, values=words, device_id=1)
            reply = await client.read_holding_registers(
                address=0, count=MODBUS_MAP.inputs.count, device_id=1
            )
            await asyncio.sleep(0.02)
            return decode_block(MODBUS_MAP.inputs, reply.registers)

        for _ in range(10):
            first = await cycle(run=False)
        for _ in range(75):  # 1.5 s: ramp (0.6 s) and cruise
            inputs = await cycle(run=True)
        assert inputs["trolley_speed_mps"] == pytest.approx(0.176, abs=0.001)
        assert inputs["plc_heartbeat"] > first["plc_heartbeat"]
        assert inputs["drive_frequency_hz"] == pytest.approx(CRUISE_HZ, abs=0.01)
        for _ in range(20):  # heartbeat frozen for 0.4 s: the watchdog trips
            inputs = await cycle(run=True, alive=False)
        # the lab-rig map names the trip on its own bit; the drive's fault bit stays its own
        assert inputs["plc_watchdog_tripped"] and not inputs["drive_ready"]
        assert not inputs["drive_fault"]
        client.close()

        process.send_signal(signal.SIGTERM)
        assert await asyncio.wait_for(process.wait(), 10) == 143  # 128 + SIGTERM
        assert "stopped at" in await _wait_for(process, "stopped at")
    with record.open(newline="") as file:
        rows = list(csv.DictReader(file))
    assert max(float(r["trolley_speed_mps"]) for r in rows) == pytest.approx(0.176, abs=1e-3)
    assert rows[-1]["watchdog_tripped"] == "1"


@pytest.mark.protocol
@WALL_CLOCK
async def test_both_servers_at_once_with_a_scenario(tmp_path: Path) -> None:
    scenario = tmp_path / "hoist.toml"
    scenario.write_text('[[action]]\nt = 0\ndo = "hoist"\nlength_m = 0.8\n')
    args = (
        "--profile", str(LAB_RIG_MODBUS), "--maps-from", str(LAB_RIG_OPCUA),
        "--modbus", "127.0.0.1:0", "--opcua", "opc.tcp://127.0.0.1:0/crane",
        "--scenario", str(scenario), "--speed", "4",
    )  # fmt: skip
    async with _crane_sim(*args) as process:
        modbus_port = await _port(process, "Modbus TCP")
        opcua_port = await _port(process, "OPC UA")
        modbus = AsyncModbusTcpClient("127.0.0.1", port=modbus_port)
        await modbus.connect()
        async with Client(f"opc.tcp://127.0.0.1:{opcua_port}/crane") as opcua:
            ns = await opcua.get_namespace_index("urn:crane-gateway:softplc")
            rope = opcua.get_node(ua.NodeId("Crane.Hoist.RopeLength", ns))
            sim_time = opcua.get_node(ua.NodeId("Sim.Time", ns))
            # Hoisting 1.0 -> 0.8 m at 0.1 m/s takes 2 s simulated, 0.5 s at speed 4.
            for _ in range(100):
                if await rope.read_value() == pytest.approx(0.8):
                    break
                await asyncio.sleep(0.05)
            assert await rope.read_value() == pytest.approx(0.8)
            reply = await modbus.read_holding_registers(
                address=0, count=MODBUS_MAP.inputs.count, device_id=1
            )
            from_modbus = decode_block(MODBUS_MAP.inputs, reply.registers)["rope_length_m"]
            assert from_modbus == pytest.approx(0.8)
            wall, t1 = time.monotonic(), await sim_time.read_value()
            await asyncio.sleep(0.5)
            rate = (await sim_time.read_value() - t1) / (time.monotonic() - wall)
            assert rate == pytest.approx(4.0, rel=0.25)
        modbus.close()
        process.send_signal(signal.SIGINT)
        assert await asyncio.wait_for(process.wait(), 10) == 130  # 128 + SIGINT


@pytest.mark.protocol
@WALL_CLOCK
async def test_the_payload_flag_is_served_and_the_operator_api_changes_it(
    tmp_path: Path,
) -> None:
    args = (
        "--profile", str(two_payload_profile(tmp_path)), "--payload", "1",
        "--modbus", "127.0.0.1:0", "--api", "127.0.0.1:0",
    )  # fmt: skip
    async with _crane_sim(*args) as process:
        modbus_port = await _port(process, "Modbus TCP")
        api_port = await _port(process, "operator API")
        modbus = AsyncModbusTcpClient("127.0.0.1", port=modbus_port)
        await modbus.connect()

        async def served_payload() -> int:
            reply = await modbus.read_holding_registers(
                address=0, count=MODBUS_MAP.inputs.count, device_id=1
            )
            return int(decode_block(MODBUS_MAP.inputs, reply.registers)["payload_id"])

        assert await served_payload() == 1
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{api_port}") as api:
            for _ in range(100):  # the API is announced as its server starts, not once it listens
                try:
                    response = await api.put("/api/v1/payload", json={"id": 0})
                    break
                except httpx.ConnectError:
                    await asyncio.sleep(0.05)
            else:
                raise AssertionError("the operator API never accepted a connection")
            assert response.status_code == 200 and response.json()["payload_id"] == 0
            await asyncio.sleep(0.05)
            assert await served_payload() == 0
            refused = await api.put("/api/v1/payload", json={"id": 7})
            assert refused.status_code == 422 and "no payload 7" in refused.json()["detail"]
        modbus.close()
        process.send_signal(signal.SIGTERM)
        assert await asyncio.wait_for(process.wait(), 10) == 143  # 128 + SIGTERM
