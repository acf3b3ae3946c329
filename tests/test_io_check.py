"""`crane-gateway io check` against the soft-PLC over real loopback sockets.

The soft-PLC serves the warehouse profile's foreign layout (discrete inputs, a 4-20 mA
input register, CDAB floats, coils, "40001" references) on a port of its own (port 0,
each test prints it). The check reads it through the profile as written, then through a
broken copy whose wrong tags (addresses the PLC does not have, a raw range the reading
lies outside) it must name, each with its address and the PLC's answer; and it must see
a gateway's heartbeat moving beside it without writing anything itself.
"""

from __future__ import annotations

import asyncio
import csv
import io
import signal
import sys
from collections.abc import AsyncIterator
from pathlib import Path

import pytest

from gateway import cli
from gateway.plc.maps import ModbusMap
from gateway.plc.modbus_link import ModbusLink
from gateway.profiles import load_profile
from sim_plant.modbus_server import ModbusServerHandle, serve_modbus
from sim_plant.process_image import ProcessImage
from tests.fault_matrix_table import ROWS_KEY, Row
from tests.image_support import inputs, outputs
from tests.sim_support import LOOPBACK_CONTROL

pytestmark = [pytest.mark.protocol]

WAREHOUSE = Path(__file__).resolve().parent / "profiles" / "warehouse-foreign-modbus.toml"
# Timings a loaded build host keeps (the check judges the profile's timings against what it
# measures, and a host stall of 100 ms in 40 requests sets their p99): 120 ms per request,
# as a PLC answering at the end of a slow scan would need, on a 200 ms cycle.
SLOW_CONTROL = {
    "cycle_s = 0.020": "cycle_s = 0.200",
    "request_timeout_s = 0.010": "request_timeout_s = 0.120",
    "plc_heartbeat_timeout_s = 0.200": "plc_heartbeat_timeout_s = 0.500",
    "link_loss_s = 0.150": "link_loss_s = 2.0",
    "plc_watchdog_s = 0.300": "plc_watchdog_s = 3.0",
}
# The broken copy: each wrong tag and the line io check must print for it.
BREAKS = {
    '"trolley_speed_mps",   table = "input", address = 2,': (
        '"trolley_speed_mps",   table = "input", address = 60,',
        "trolley_speed_mps: input register 60: exception 2, illegal data address",
    ),
    '"estop_ok",            table = "discrete", address = 3 }': (
        '"estop_ok",            table = "discrete", address = 30 }',
        "estop_ok: discrete input 30: exception 2, illegal data address",
    ),
    'address = "30005", type = "float32"': (
        'address = "30011", type = "float32"',
        "drive_frequency_hz: input register 30011: exception 2, illegal data address",
    ),
    "raw = [0, 27648], value = [0.0, 7.0]": (
        "raw = [0, 1000], value = [0.0, 0.25]",
        "rope_length_m: input register 1: implausible, raw 16786 outside raw = [0, 1000]",
    ),
    '"heartbeat",             address = "40003"': (
        '"heartbeat",             address = "40020"',
        "heartbeat: holding register 40020: exception 2, illegal data address",
    ),
    '"hook_x_m",   table = "input", address = 105,': (
        '"hook_x_m",   table = "input", address = 205,',
        "hook_x_m: input register 205: exception 2, illegal data address",
    ),
}


def _profile(directory: Path, broken: bool) -> Path:
    text = WAREHOUSE.read_text(encoding="utf-8")
    for old, new in SLOW_CONTROL.items():
        assert old in text
        text = text.replace(old, new)
    if broken:
        for old, (new, _) in BREAKS.items():
            assert old in text, old
            text = text.replace(old, new)
    path = directory / ("broken.toml" if broken else "warehouse.toml")
    path.write_text(text, encoding="utf-8")
    return path


def _served_map() -> ModbusMap:
    modbus = load_profile(WAREHOUSE).plc.modbus
    assert modbus is not None
    return modbus


@pytest.fixture
async def plc() -> AsyncIterator[tuple[ModbusServerHandle, ProcessImage]]:
    image = ProcessImage()
    image.inputs = inputs(
        forward=True, estop_ok=True, remote_enable=True, rope_length_m=4.25, plc_heartbeat=77
    )
    server = await serve_modbus(image, _served_map(), port=0)
    print(f"soft-PLC on 127.0.0.1:{server.port}")
    try:
        yield server, image
    finally:
        await server.stop()


async def _io_check(profile: Path, port: int, *extra: str) -> int:
    """`crane-gateway io check` in a thread, so this loop goes on serving the PLC."""
    argv = ["io", "check", "--profile", str(profile), "--port", str(port), *extra]
    return await asyncio.to_thread(cli.main, argv)


async def test_every_tag_of_the_foreign_layout_reads_and_nothing_is_written(
    plc: tuple[ModbusServerHandle, ProcessImage], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    server, image = plc
    status = await _io_check(_profile(tmp_path, broken=False), server.port)
    out = capsys.readouterr().out
    print(out)
    assert status == 0
    assert "io check: 32 of 32 tags read; ok" in out
    rope = next(line for line in out.splitlines() if line.startswith("rope_length_m "))
    # 4.25 m is 16 786 of the card's 27 648 counts for 7 m, which read back as 4.24993 m
    assert rope.split()[-4:] == ["16786", "4.24993", "m", "ok"]
    assert "proposed for this PLC: cycle_s = " in out
    assert "running beside" not in out
    assert image.output_writes == 0


async def test_a_broken_copy_names_every_bad_tag_and_fails(
    plc: tuple[ModbusServerHandle, ProcessImage],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    pytestconfig: pytest.Config,
) -> None:
    server, _ = plc
    status = await _io_check(_profile(tmp_path, broken=True), server.port)
    out = capsys.readouterr().out
    print(out)
    assert status == 2
    failing = [
        line
        for line in out.splitlines()
        if ": " in line
        and line.split(":")[0]
        in {
            "trolley_speed_mps",
            "estop_ok",
            "drive_frequency_hz",
            "rope_length_m",
            "heartbeat",
            "hook_x_m",
        }
    ]
    assert sorted(failing) == sorted(expected for _, expected in BREAKS.values())
    assert f"io check: {32 - len(BREAKS)} of 32 tags read; FAILED" in out
    assert "PLC response time, 40 requests: median" in out  # timed on the tags that read
    pytestconfig.stash.setdefault(ROWS_KEY, []).append(
        Row(
            case="io check on a broken copy of the foreign map (issue 18.2)",
            transport="modbus",
            expected=f"{len(BREAKS)} bad tags named, exit 2",
            observed=f"{len(failing)} named, exit {status}",
            time_to_fault_ms=None,
            bound_ms=None,
            safe_outputs=None,
            recovered=True,
        )
    )


async def test_it_sees_a_gateway_beating_beside_it_and_jog_refuses_to_run(
    plc: tuple[ModbusServerHandle, ProcessImage], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    server, image = plc
    control = LOOPBACK_CONTROL.model_copy(update={"request_timeout_s": 0.1, "link_loss_s": 1.0})
    link = ModbusLink(_served_map().model_copy(update={"port": server.port}), control)
    await link.start()
    async with asyncio.timeout(5.0):
        while not link.connected:  # noqa: ASYNC110 - the link has no event to await
            await asyncio.sleep(0.005)
    stop = asyncio.Event()

    async def beat() -> None:
        count = 0
        while not stop.is_set():
            if link.connected:
                count += 1
                await link.write_outputs(outputs(heartbeat=count))
            await asyncio.sleep(0.02)

    beating = asyncio.create_task(beat())
    profile = _profile(tmp_path, broken=False)
    try:
        status = await _io_check(profile, server.port)
        out = capsys.readouterr().out
        jog = ["io", "jog", "--profile", str(profile), "--port", str(server.port)]
        jogged = await asyncio.to_thread(cli.main, jog)
        err = capsys.readouterr().err
    finally:
        stop.set()
        await beating
        await link.close()
    print(out, err)
    assert status == 0
    assert "a gateway is running beside this check: the heartbeat output moved" in out
    assert image.access.refused_writes == 0
    assert jogged == 4
    assert "another master drives the outputs: its heartbeat moved from" in err
    assert image.access.refused_writes == 0  # the jog wrote nothing either


async def test_watch_redraws_in_place_and_csv_exports_the_tag_list(
    plc: tuple[ModbusServerHandle, ProcessImage], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    server, image = plc
    profile = _profile(tmp_path, broken=False)
    watch = ["io", "watch", "--profile", str(profile), "--port", str(server.port)]
    assert await asyncio.to_thread(cli.main, [*watch, "--count", "2", "--period", "0.05"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("\x1b[2J") and out.count("\x1b[H") == 2  # cleared once, redrawn
    assert out.count("rope_length_m ") == 2

    status = await _io_check(profile, server.port, "--format", "csv")
    captured = capsys.readouterr()
    rows = list(csv.DictReader(io.StringIO(captured.out)))
    assert status == 0 and len(rows) == 32
    rope = next(row for row in rows if row["signal"] == "rope_length_m")
    assert (rope["table"], rope["address"], rope["wire_address"], rope["raw"]) == (
        "input",
        "1",
        "0",
        "0 27648",
    )
    assert (rope["read_raw"], rope["read_value"], rope["status"]) == ("16786", "4.24993", "ok")
    assert "io check: 32 of 32 tags read; ok" in captured.err  # the verdict, off the CSV

    offline = ["io", "check", "--profile", str(profile), "--offline"]
    assert await asyncio.to_thread(cli.main, offline) == 0
    listed = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    assert [row["signal"] for row in listed] == [row["signal"] for row in rows]
    assert all(row["status"] == "" for row in listed)
    assert image.output_writes == 0


async def test_ctrl_c_ends_watch_cleanly(
    plc: tuple[ModbusServerHandle, ProcessImage], tmp_path: Path
) -> None:
    server, _ = plc
    profile = _profile(tmp_path, broken=False)
    process = await asyncio.create_subprocess_exec(
        *(sys.executable, "-m", "gateway.cli", "io", "watch", "--profile", str(profile)),
        *("--port", str(server.port), "--period", "0.1"),
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
    )
    assert process.stdout is not None
    try:
        async with asyncio.timeout(30):
            while b"rope_length_m" not in await process.stdout.readline():
                pass
        process.send_signal(signal.SIGINT)
        _, err = await asyncio.wait_for(process.communicate(), 10)
    finally:
        if process.returncode is None:
            process.kill()
            await process.wait()
    assert process.returncode == 0, err.decode()
    assert b"Traceback" not in err
