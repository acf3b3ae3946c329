"""Hardware-in-the-loop: a rogue writer against crane-sim while the real gateway beats, and
the registers a kill -9 of the gateway's cycle leaves behind.

The gateway (its cycle process) owns the soft-PLC's outputs; a rogue Modbus client
(pymodbus) or an anonymous OPC UA session (asyncua) on the same loopback port writes run,
20 Hz, a moving heartbeat and fault-reset pulses every 5 ms for a second: every write is
refused, the trolley does not move, and the gateway sees nothing of it. Then the cycle is
killed mid-move: the soft-PLC's registers read run 0 and 0 Hz within its watchdog time
(the kernel resets the dead process's connection, and a lost owner's outputs go safe at
once), and the restarted cycle takes the outputs over.
"""

from __future__ import annotations

import asyncio
import os
import signal
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import pytest
from asyncua import Client, ua
from pymodbus.client import AsyncModbusTcpClient

from gateway.codes import FaultCode, GatewayState
from gateway.demo.runner import DemoRig
from gateway.plc.register_codec import decode_block, encode_block
from gateway.plc.signal_names import outputs_from_signals, signals_of_outputs
from gateway.profiles import load_profile
from tests.hil_support import idle, press_until_cruising, state, wait_until
from tests.host_faults import rerun_after_host_stalls

pytestmark = [pytest.mark.hil]

ROGUE_S, ROGUE_PERIOD_S = 1.0, 0.005
WATCHDOG_S = 0.200  # the lab rig's soft-PLC watchdog


@pytest.fixture(params=["modbus", "opcua"])
def rig(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[DemoRig]:
    """A rig per test: the kill -9 test leaves its rig restarted and latched, and a rogue
    attempt a host stall spoiled is run again on a fresh one (`tests.host_faults`)."""
    with DemoRig(request.param, tmp_path) as started:
        print(f"crane-sim serves {request.param} on 127.0.0.1:{started.port}")
        yield started


async def modbus_rogue(rig: DemoRig) -> Counter[str]:
    """How each of a second's rogue writes to registers 10-15 was answered (exception 6:
    server device failure, the soft-PLC's refusal)."""
    plc = load_profile(rig.profile).plc
    assert plc is not None and plc.modbus is not None
    block = plc.modbus.outputs
    client = AsyncModbusTcpClient("127.0.0.1", port=rig.port)
    assert await client.connect()
    answers: Counter[str] = Counter()
    try:
        end = time.monotonic() + ROGUE_S
        while time.monotonic() < end:
            writes = answers.total()
            signals = {"run": True, "frequency_setpoint_hz": 20.0, "heartbeat": 500 + writes}
            signals["fault_reset"] = writes % 2 == 0
            outputs = outputs_from_signals(signals)
            answer = await client.write_registers(
                block.start, encode_block(block, signals_of_outputs(outputs))
            )
            answers[f"exception {answer.exception_code}" if answer.isError() else "written"] += 1
            await asyncio.sleep(ROGUE_PERIOD_S)
    finally:
        client.close()
    return answers


async def opcua_rogue(rig: DemoRig) -> Counter[str]:
    """How each node write of a second's anonymous session was answered (its status)."""
    plc = load_profile(rig.profile).plc
    assert plc is not None and plc.opcua is not None
    answers: Counter[str] = Counter()
    async with Client(plc.opcua.endpoint) as client:
        ns = await client.get_namespace_index(plc.opcua.namespace)

        def node(name: str) -> ua.NodeId:
            return ua.NodeId(f"Gateway.{name}", ns)

        end = time.monotonic() + ROGUE_S
        while time.monotonic() < end:
            writes = answers.total()
            params = ua.WriteParameters()
            values = {
                "FaultReset": ua.Variant(writes % 2 == 0, ua.VariantType.Boolean),
                "Run": ua.Variant(True, ua.VariantType.Boolean),
                "FrequencySetpoint": ua.Variant(20.0, ua.VariantType.Double),
                "Heartbeat": ua.Variant((500 + writes) & 0xFFFF, ua.VariantType.UInt16),
            }
            params.NodesToWrite = [
                ua.WriteValue(
                    NodeId=node(name), AttributeId=ua.AttributeIds.Value, Value=ua.DataValue(v)
                )
                for name, v in values.items()
            ]
            statuses = await client.uaclient.write(params)
            answers.update(ua.StatusCode(s.value).name for s in statuses)
            await asyncio.sleep(ROGUE_PERIOD_S)
    return answers


REFUSED = {"modbus": "exception 6", "opcua": "BadUserAccessDenied"}


@rerun_after_host_stalls
def test_a_rogue_writer_never_moves_the_trolley_while_the_gateway_beats(rig: DemoRig) -> None:
    """A host stall past the watchdog loses the gateway its outputs, and a PLC without
    users then lets the first beating writer claim them: that is the rule working, not
    this test's subject, so such an attempt is run again (`tests.host_faults`)."""
    wait_until(lambda: idle(rig), 30, "gateway idle")
    before = rig.sim.state()
    errors_before = rig.service.snapshot().link.errors
    rogue = modbus_rogue if rig.protocol == "modbus" else opcua_rogue
    answers = asyncio.run(rogue(rig))
    after = rig.sim.state()
    moved = abs(after["inputs"]["trolley_position_m"] - before["inputs"]["trolley_position_m"])
    print(f"{rig.protocol} rogue: answered {dict(answers)}; trolley moved {moved} m")
    assert answers.total() > 20 and set(answers) == {REFUSED[rig.protocol]}, (
        dict(answers),
        after["output_access"],
        after["stalls"],
    )
    assert moved == 0.0 and after["inputs"]["trolley_speed_mps"] == 0.0
    assert not after["outputs"]["run"] and not after["watchdog_tripped"]
    assert after["output_access"]["refused_writes"] >= before["output_access"]["refused_writes"]
    snapshot = rig.service.snapshot()
    assert snapshot.supervisor.state is GatewayState.IDLE
    assert snapshot.supervisor.fault is FaultCode.NONE
    assert snapshot.link.errors == errors_before  # the gateway's own writes all went through


@pytest.mark.parametrize("rig", ["modbus"], indirect=True)  # the registers
@rerun_after_host_stalls
def test_a_killed_cycle_s_registers_read_safe_within_the_watchdog_time(rig: DemoRig) -> None:
    plc = load_profile(rig.profile).plc
    assert plc is not None and plc.modbus is not None
    block = plc.modbus.outputs
    press_until_cruising(rig)

    async def read_until_safe(pid: int) -> tuple[float, dict[str, float | int | bool]]:
        reader = AsyncModbusTcpClient("127.0.0.1", port=rig.port)
        assert await reader.connect()
        try:
            answer = await reader.read_holding_registers(block.start, count=block.count)
            moving = decode_block(block, list(answer.registers))
            assert moving["run"] and moving["frequency_setpoint_hz"] > 20.0, moving
            os.kill(pid, signal.SIGKILL)
            killed = time.monotonic()
            while time.monotonic() - killed < 2.0:
                answer = await reader.read_holding_registers(block.start, count=block.count)
                read = decode_block(block, list(answer.registers))
                if not read["run"] and read["frequency_setpoint_hz"] == 0.0:
                    return time.monotonic() - killed, moving
                await asyncio.sleep(0.001)
            raise AssertionError(f"the registers still read {read} 2 s after the kill")
        finally:
            reader.close()

    pid = rig.service.snapshot().process.pid
    assert pid is not None
    killed_at = rig.sim.state()["time_s"]
    safe_s, moving = asyncio.run(read_until_safe(pid))
    # The kernel closes a killed process's sockets once its memory is torn down (tens of
    # ms, more on a loaded host); the watchdog's expiry bounds it, late by the soft-PLC's
    # own stalls.
    stalled_s = sum(ms for t, ms in rig.sim.state()["stalls"] if t >= killed_at) / 1e3
    print(
        f"kill -9 of the cycle at run = 1, {moving['frequency_setpoint_hz']:.2f} Hz: "
        f"registers safe after {safe_s * 1e3:.1f} ms (soft-PLC stalls {stalled_s * 1e3:.0f} ms)"
    )
    assert safe_s < WATCHDOG_S + stalled_s
    wait_until(lambda: rig.sim.state()["watchdog_tripped"], 1, "the PLC's watchdog to trip")

    # The restarted cycle owns the outputs again: its state reaches the registers.
    wait_until(lambda: rig.service.snapshot().process.restarts == 1, 30, "a new cycle process")
    wait_until(
        lambda: rig.sim.state()["outputs"]["fault_code"] == FaultCode.CYCLE_RESTARTED,
        10,
        "the restarted cycle's outputs in the PLC",
    )
    assert state(rig) is GatewayState.FAULT
    assert rig.sim.state()["output_access"]["owner"] is not None
