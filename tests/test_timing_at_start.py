"""Timing sized to the PLC, against a PLC that answers at the end of a 40 ms scan.

The soft-PLC serves the lab map behind ``sim_plant.scan_relay.ScanRelay`` (both on
127.0.0.1, port 0, printed): each answer waits for the end of the relay's scan, as a PLC
that serves Modbus from its cyclic program answers. The lab profile's 15 ms request
timeout cannot work there: `run` refuses to start naming the field and the measured
figure, `io check` fails on it and proposes timings, and the profile with the proposed
timings passes `io check`.
"""

from __future__ import annotations

import asyncio
import re
from collections.abc import AsyncIterator
from pathlib import Path

import pytest

from gateway import cli
from gateway.plc.timing_probe import start_timing
from gateway.profiles import load_profile
from sim_plant.modbus_server import serve_modbus
from sim_plant.process_image import ProcessImage
from sim_plant.scan_relay import ScanRelay
from tests.fault_matrix_table import ROWS_KEY, Row
from tests.sim_support import endpoint_port, opcua_server
from tests.tiers import WALL_CLOCK

pytestmark = [pytest.mark.protocol, WALL_CLOCK]

LAB = Path(__file__).resolve().parent.parent / "plc_profiles" / "lab-rig-modbus.toml"
SCAN_S = 0.040


@pytest.fixture
async def slow_plc(request: pytest.FixtureRequest) -> AsyncIterator[int]:
    """The soft-PLC behind a scan of ``SCAN_S``, or of the test's indirect parameter."""
    scan_s: float = getattr(request, "param", SCAN_S)
    modbus = load_profile(LAB).plc.modbus
    assert modbus is not None
    server = await serve_modbus(ProcessImage(), modbus, port=0)
    relay = ScanRelay(server.port, scan_s)
    port = await relay.start()
    print(f"soft-PLC on 127.0.0.1:{server.port}, its {scan_s * 1000:g} ms scan on :{port}")
    try:
        yield port
    finally:
        await relay.close()
        await server.stop()


def _lab_at(directory: Path, port: int, **control: float) -> Path:
    text = LAB.read_text(encoding="utf-8").replace("port = 5020", f"port = {port}")
    for key, value in control.items():
        text, count = re.subn(rf"(?m)^{key} = .*$", f"{key} = {value}", text)
        if count == 0:
            text = text.replace("[control]\n", f"[control]\n{key} = {value}\n")
    path = directory / "lab.toml"
    path.write_text(text, encoding="utf-8")
    return path


async def test_run_refuses_a_timeout_the_plc_cannot_meet(
    slow_plc: int,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    pytestconfig: pytest.Config,
) -> None:
    profile = _lab_at(tmp_path, slow_plc)
    status = await asyncio.to_thread(
        cli.main, ["run", "--profile", str(profile), "--api", "127.0.0.1:0"]
    )
    err = capsys.readouterr().err
    print(err)
    assert status == 2
    match = re.search(
        r"timing refused: control\.request_timeout_s = 0\.015 s is not above the PLC's "
        r"measured median answer of (\d+\.\d+) ms",
        err,
    )
    assert match is not None, err
    assert 0.5 * SCAN_S * 1000 < float(match[1]) < 5 * SCAN_S * 1000
    pytestconfig.stash.setdefault(ROWS_KEY, []).append(
        Row(
            case="run with a 15 ms request timeout, PLC answering after its 40 ms scan (18.3)",
            transport="modbus",
            expected="refused at start, exit 2, field and figure named",
            observed=f"exit {status}, median {match[1]} ms named",
            time_to_fault_ms=None,
            bound_ms=None,
            safe_outputs=None,
            recovered=True,
        )
    )


@pytest.mark.parametrize("slow_plc", [0.020], indirect=True)
async def test_io_check_proposes_timings_that_then_fit(
    slow_plc: int, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    profile = _lab_at(tmp_path, slow_plc)
    # 100 requests: the p99 is the second-longest, so one host stall does not set it
    argv = ["io", "check", "--profile", str(profile), "--requests", "100"]
    assert await asyncio.to_thread(cli.main, argv) == 2
    out = capsys.readouterr().out
    assert "timing refused: control.request_timeout_s = 0.015 s" in out, out
    proposed = re.search(
        r"proposed for this PLC: cycle_s = ([\d.]+), request_timeout_s = ([\d.]+), "
        r"link_loss_s = ([\d.]+) \(and the PLC's watchdog, plc_watchdog_s, at least ([\d.]+)\)",
        out,
    )
    assert proposed is not None
    cycle, timeout, loss, watchdog = (float(x) for x in proposed.groups())
    assert timeout >= 2 * 0.020 and cycle > timeout and loss >= 4 * timeout
    fitted = _lab_at(
        tmp_path,
        slow_plc,
        cycle_s=cycle,
        request_timeout_s=timeout,
        link_loss_s=loss,
        plc_watchdog_s=watchdog,
        plc_heartbeat_timeout_s=max(0.2, 2 * cycle),
    )
    argv = ["io", "check", "--profile", str(fitted), "--requests", "100"]
    status = await asyncio.to_thread(cli.main, argv)
    out = capsys.readouterr().out
    print(out)
    assert status == 0, out
    assert "timing refused" not in out and "does not fit" not in out


async def test_an_opc_ua_plc_answering_after_its_scan_is_refused_at_start() -> None:
    profile = load_profile(LAB.with_name("lab-rig-opcua.toml"))
    assert profile.plc is not None and profile.plc.opcua is not None
    opcua = profile.plc.opcua
    async with opcua_server(ProcessImage(), opcua) as served:
        relay = ScanRelay(endpoint_port(served.map.endpoint), SCAN_S)
        port = await relay.start()
        print(f"soft-PLC OPC UA on {served.map.endpoint}, its 40 ms scan on :{port}")
        endpoint = f"opc.tcp://127.0.0.1:{port}/crane"
        plc = profile.plc.model_copy(
            update={"opcua": opcua.model_copy(update={"endpoint": endpoint})}
        )
        try:
            verdict = await asyncio.to_thread(start_timing, profile.model_copy(update={"plc": plc}))
        finally:
            await relay.close()
    assert verdict is not None
    assert verdict.refusals[0].startswith(
        "control.request_timeout_s = 0.015 s is not above the PLC's measured median answer of "
    ), verdict
