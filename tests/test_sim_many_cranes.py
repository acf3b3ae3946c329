"""`crane-sim --crane ...`: several cranes in one process, each its own PLC and Modbus server.

The command line's checks, two cranes over real Modbus servers on 127.0.0.1 that answer
independently, one crane's failure leaving the other serving, and the shared driver
running exactly the ticks a soft-PLC's own stepping runs.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
import sys
from collections.abc import AsyncIterator
from pathlib import Path

import pytest
from pymodbus.client import AsyncModbusTcpClient

from gateway.exit_codes import RuntimeFailure
from gateway.plc.register_codec import decode_block, encode_block
from gateway.plc.signal_names import outputs_from_signals, signals_of_outputs
from gateway.profiles import load_profile
from sim_plant.cli import main
from sim_plant.clock import RealTimeClock, VirtualClock
from sim_plant.commands import SwingCommand
from sim_plant.crane_spec import CraneSpec, parse_crane
from sim_plant.fleet import Fleet, FleetCrane, prepare, serve
from tests.sim_support import CRUISE_HZ, LAB_RIG_MODBUS, LAB_RIG_OPCUA
from tests.tiers import WALL_CLOCK

MODBUS_MAP = load_profile(LAB_RIG_MODBUS).plc.modbus
LAB = str(LAB_RIG_MODBUS)


def _status(argv: list[str]) -> int:
    """crane-sim's exit status for ``argv``, whether argparse or crane-sim refused it."""
    try:
        return main(argv)
    except SystemExit as stop:
        return int(stop.code or 0)


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--crane", f"a b={LAB}@127.0.0.1:0"], "crane name 'a b'"),
        (["--crane", f"{'x' * 41}={LAB}"], "1-40 letters"),
        (["--crane", f"={LAB}"], "crane name ''"),
        (["--crane", f"kran/1={LAB}"], "crane name 'kran/1'"),
        (["--crane", "a"], "is not NAME=PROFILE"),
        (["--crane", f"a={LAB}@localhost"], "is not HOST:PORT"),
        (["--crane", f"a={LAB}@127.0.0.1:70000"], "port"),
        (["--crane", f"a={LAB}@127.0.0.1:0", "--crane", f"a={LAB}@127.0.0.1:0"], "a twice"),
        (["--crane", f"a={LAB}@127.0.0.1:0", "--record", "x.csv"], "--record is for --profile"),
        (["--crane", f"a={LAB}@127.0.0.1:0", "--profile", LAB], "not allowed with"),
        (["--crane", f"a={LAB_RIG_OPCUA}"], "crane a: "),
        (["--crane", "a=nope.toml@127.0.0.1:0"], "no such profile file"),
    ],
)
def test_bad_cranes_are_refused_with_exit_2(
    argv: list[str], words: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _status(argv) == 2
    assert words in capsys.readouterr().err


def test_a_crane_spec_names_its_profile_and_its_address() -> None:
    assert parse_crane("kran_7-b=a/b.toml@[::1]:5021") == CraneSpec(
        name="kran_7-b", profile=Path("a/b.toml"), host="::1", port=5021
    )
    # without an address: loopback at the map's port, as --profile serves
    assert parse_crane("K=x@y.toml@10.0.0.2:0") == CraneSpec(
        name="K", profile=Path("x@y.toml"), host="10.0.0.2", port=0
    )
    assert parse_crane("K=p.toml").port is None


@contextlib.asynccontextmanager
async def _crane_sim(*args: str) -> AsyncIterator[asyncio.subprocess.Process]:
    process = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "sim_plant.cli", *args, stdout=asyncio.subprocess.PIPE
    )
    try:
        yield process
    finally:
        if process.returncode is None:
            process.kill()
            await process.wait()


async def _ports(process: asyncio.subprocess.Process, names: set[str]) -> dict[str, int]:
    """Each crane's port, as crane-sim announced it."""
    assert process.stdout is not None
    ports: dict[str, int] = {}
    while ports.keys() != names:
        line = (await asyncio.wait_for(process.stdout.readline(), 20)).decode()
        assert line, "crane-sim exited early"
        words = line.split()
        if words[:2] == ["crane-sim:", "crane"] and words[3:6] == ["Modbus", "TCP", "on"]:
            ports[words[2]] = int(words[6].rsplit(":", 1)[1])
    return ports


async def _client(port: int) -> AsyncModbusTcpClient:
    client = AsyncModbusTcpClient("127.0.0.1", port=port, timeout=1, retries=0)
    assert await client.connect()
    return client


async def _write(client: AsyncModbusTcpClient, heartbeat: int, run: bool) -> None:
    outputs = outputs_from_signals(
        {"run": run, "frequency_setpoint_hz": CRUISE_HZ if run else 0.0, "heartbeat": heartbeat}
    )
    words = encode_block(MODBUS_MAP.outputs, signals_of_outputs(outputs))
    reply = await client.write_registers(address=10, values=words, device_id=1)
    assert not reply.isError()


async def _inputs(client: AsyncModbusTcpClient) -> dict:
    reply = await client.read_holding_registers(
        address=0, count=MODBUS_MAP.inputs.count, device_id=1
    )
    assert not reply.isError()
    return decode_block(MODBUS_MAP.inputs, reply.registers)


@pytest.mark.protocol
@WALL_CLOCK
async def test_two_cranes_answer_independently_and_stop_on_sigterm() -> None:
    specs = ("--crane", f"a={LAB}@127.0.0.1:0", "--crane", f"b={LAB}@127.0.0.1:0")
    async with _crane_sim(*specs) as process:
        ports = await _ports(process, {"a", "b"})
        assert ports["a"] != ports["b"]
        a, b = await _client(ports["a"]), await _client(ports["b"])
        first_b = await _inputs(b)
        for heartbeat in range(1, 61):  # live first (0.2 s), then ramp (0.6 s) and cruise
            await _write(a, heartbeat, run=heartbeat > 10)
            await _write(b, heartbeat, run=False)
            await asyncio.sleep(0.02)
        moved, still = await _inputs(a), await _inputs(b)
        # 0.053 m after the 0.6 s ramp alone; a's moving at all is the point here (a host
        # stall past the 0.2 s watchdog could have stopped it since: the cruise is the
        # single-crane HIL test's to check)
        assert moved["trolley_position_m"] > 0.02
        assert still["trolley_speed_mps"] == 0.0 and still["trolley_position_m"] == 0.0
        assert still["plc_heartbeat"] > first_b["plc_heartbeat"]  # b's PLC runs too
        a.close()
        b.close()
        process.send_signal(signal.SIGTERM)
        assert await asyncio.wait_for(process.wait(), 10) == 143
        assert process.stdout is not None
        tail = (await process.stdout.read()).decode()
    assert "crane-sim: crane a stopped at t = " in tail
    assert "crane-sim: crane b stopped at t = " in tail


class _PlantFault(RuntimeError):
    pass


def _fail_after(crane: FleetCrane, steps: int) -> None:
    """Make ``crane``'s plant raise on its ``steps``-th step and every one after."""
    plant = crane.plc.plant
    step = plant.step
    calls = 0

    def failing(*args: float) -> None:
        nonlocal calls
        calls += 1
        if calls >= steps:
            raise _PlantFault("the plant's integrator blew up")
        step(*args)

    plant.step = failing  # type: ignore[method-assign]


async def _fleet(*names: str) -> tuple[Fleet, contextlib.AsyncExitStack]:
    stack = contextlib.AsyncExitStack()
    fleet = Fleet([])
    for name in names:
        crane = await serve(prepare(CraneSpec(name=name, profile=LAB_RIG_MODBUS, port=0)))
        stack.push_async_callback(crane.server.stop)
        fleet.cranes.append(crane)
    return fleet, stack


@pytest.mark.protocol
@WALL_CLOCK
async def test_one_cranes_failure_leaves_the_others_serving(
    caplog: pytest.LogCaptureFixture,
) -> None:
    fleet, stack = await _fleet("a", "b")
    async with stack:
        broken, healthy = fleet.cranes
        _fail_after(broken, 100)  # 0.1 s into the run
        run = asyncio.create_task(fleet.run(RealTimeClock()))
        client = await _client(healthy.server.port)
        before = await _inputs(client)
        await asyncio.sleep(0.5)
        assert isinstance(broken.failure, _PlantFault)
        stopped_at = broken.plc.time_s
        assert stopped_at == pytest.approx(0.099, abs=1e-9)  # ticks 0..98 ran, 99 raised
        with pytest.raises(OSError):
            await asyncio.open_connection("127.0.0.1", broken.server.port or 1)
        await asyncio.sleep(0.2)
        after = await _inputs(client)
        assert after["plc_heartbeat"] > before["plc_heartbeat"]
        assert healthy.failure is None and healthy.plc.time_s > 0.6
        assert broken.plc.time_s == stopped_at  # it ticks no more
        client.close()
        run.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await run
    failed = [r for r in caplog.records if r.levelno == logging.ERROR]
    assert len(failed) == 1 and "crane a failed" in failed[0].getMessage()


async def test_the_run_fails_once_every_crane_has_failed() -> None:
    fleet, stack = await _fleet("a", "b")
    async with stack:
        for crane, steps in zip(fleet.cranes, (5, 30), strict=True):
            _fail_after(crane, steps)
        with pytest.raises(RuntimeFailure, match="every crane failed"):
            await asyncio.wait_for(fleet.run(VirtualClock()), 10)
    assert [crane.plc.ticks for crane in fleet.cranes] == [4, 29]


async def test_the_shared_driver_runs_the_ticks_stepping_runs() -> None:
    """Two swinging cranes under one clock end exactly where one stepped alone ends."""
    fleet, stack = await _fleet("a", "b")
    alone = prepare(CraneSpec(name="alone", profile=LAB_RIG_MODBUS)).plc
    async with stack:
        for plc in (*(crane.plc for crane in fleet.cranes), alone):
            plc.apply(SwingCommand(do="swing", deg=2.0, axis="trolley"))
        await fleet.run(VirtualClock(frame_s=0.007), duration_s=0.5)
    alone.step(0.5)
    for crane in fleet.cranes:
        plant = crane.plc.plant
        assert crane.plc.ticks == alone.ticks == 500
        assert (plant.theta1, plant.omega1, plant.theta2, plant.omega2) == (
            alone.plant.theta1,
            alone.plant.omega1,
            alone.plant.theta2,
            alone.plant.omega2,
        )
        assert plant.theta1 != 0.0


def test_every_stall_episode_is_counted_beyond_the_ones_kept() -> None:
    """A tick run more than 5 ms late starts an episode, caught up ends it, its peak kept:
    crane-sim's stop line reports the count and the worst over the whole run."""
    plc = prepare(CraneSpec(name="a", profile=LAB_RIG_MODBUS)).plc
    for episode in range(60):
        behind = 30 if episode == 7 else 8  # ticks of 1 ms
        due = plc.ticks + behind
        while plc.ticks < due:
            plc.catch_up(due)  # at most 20 ticks each
        plc.catch_up(plc.ticks + 1)  # on time again: the episode ends
    assert plc.stall_count == 60 and len(plc.stalls) == 50
    assert plc.worst_stall_ms == pytest.approx(30.0)
    assert max(ms for _t, ms in plc.stalls) == pytest.approx(8.0)  # episode 7 is gone
