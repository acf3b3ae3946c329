"""The gateway's Modbus link against the soft-PLC's server, over real loopback sockets.

Timings are shortened (50 ms request timeout, 200 ms link loss, 50..400 ms backoff) to keep
the file fast; the assertions are about behaviour relative to them, not about the lab rig's
values.
"""

from __future__ import annotations

import asyncio
import itertools
import time
from collections.abc import AsyncIterator, Coroutine
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from gateway.codes import GatewayState
from gateway.plc.link import LinkError, LinkState
from gateway.plc.maps import ModbusMap
from gateway.plc.modbus_link import ModbusLink
from gateway.plc.signals import PlantSensors, PlcInputs, PlcOutputs
from gateway.profiles import ControlConfig, load_profile
from sim_plant.modbus_server import ModbusServerHandle, serve_modbus
from sim_plant.process_image import ProcessImage
from tests.broken_plc import BrokenPlc, Misbehaviour

LAB_RIG = Path(__file__).resolve().parents[1] / "plc_profiles" / "lab-rig-modbus.toml"
# A slow cycle for loopback tests; the link-loss time that must span two cycles follows it.
CONTROL = ControlConfig(
    cycle_s=0.1,
    request_timeout_s=0.05,
    link_loss_s=0.2,
    plc_watchdog_s=0.5,
    reconnect_min_s=0.05,
    reconnect_max_s=0.4,
)
INPUT_BITS = (
    "forward",
    "reverse",
    "estop_ok",
    "drive_ready",
    "drive_fault",
    "hoist_moving",
    "remote_enable",
)
OUTPUT_BITS = ("run", "reverse", "fault_reset", "hoist_inhibit", "anti_sway_active")


@pytest.fixture
def lab_map() -> ModbusMap:
    profile = load_profile(LAB_RIG)
    assert profile.plc is not None and profile.plc.modbus is not None
    return profile.plc.modbus


def on_port(modbus_map: ModbusMap, port: int, **changes: object) -> ModbusMap:
    return modbus_map.model_copy(update={"port": port, **changes})


async def wait_for_state(link: ModbusLink, state: LinkState, within: float) -> None:
    """Wait until ``link`` is in ``state``; TimeoutError after ``within`` seconds."""
    async with asyncio.timeout(within):
        while link.state is not state:  # noqa: ASYNC110 - the link offers no event to await
            await asyncio.sleep(0.002)


def error_without_waiting(call: Coroutine[Any, Any, object]) -> LinkError:
    """The LinkError ``call`` raises before it first waits for anything.

    Stepping the coroutine once by hand proves that it raised at once: had it awaited a
    connection, a lock or a timer, ``send`` would have returned instead. No wall-clock
    threshold, so a loaded machine cannot make this flaky.
    """
    with pytest.raises(LinkError) as raised:
        call.send(None)
    return raised.value


@dataclass
class Rig:
    image: ProcessImage
    server: ModbusServerHandle
    link: ModbusLink


@pytest.fixture
async def rig(lab_map: ModbusMap) -> AsyncIterator[Rig]:
    image = ProcessImage()
    server = await serve_modbus(image, lab_map, port=0)
    link = ModbusLink(on_port(lab_map, server.port), CONTROL)
    await link.start()
    await wait_for_state(link, LinkState.CONNECTED, within=1.0)
    rig = Rig(image, server, link)
    yield rig
    await rig.link.close()
    await rig.server.stop()  # the one running now: a test may have restarted it


@pytest.mark.parametrize(
    "inputs",
    [
        PlcInputs(rope_length_m=1.234, trolley_speed_mps=-0.176, trolley_position_m=-12.345,
                  plc_heartbeat=65535, drive_frequency_hz=-49.99, payload_id=1),
        PlcInputs(rope_length_m=65.535, trolley_speed_mps=32.767, trolley_position_m=-2_147_483.648,
                  plc_heartbeat=0, drive_frequency_hz=327.67, payload_id=15),
        PlcInputs(rope_length_m=0.31, trolley_speed_mps=-32.768, trolley_position_m=2_147_483.647,
                  drive_frequency_hz=-327.68),
        PlcInputs(trolley_position_m=-65.536),  # -65536 mm: words 0xFFFF, 0x0000
    ],
    ids=["lab", "top-of-range", "bottom-of-range", "word-boundary"],
)  # fmt: skip
async def test_every_input_value_round_trips_with_scale_and_sign(
    rig: Rig, inputs: PlcInputs
) -> None:
    rig.image.inputs = inputs
    assert (await rig.link.read_inputs()).model_dump() == pytest.approx(inputs.model_dump())


async def test_every_input_bit_arrives_alone(rig: Rig) -> None:
    for bit in INPUT_BITS:
        rig.image.inputs = PlcInputs.model_validate({bit: True})
        inputs = await rig.link.read_inputs()
        assert {name for name in INPUT_BITS if getattr(inputs, name)} == {bit}


@pytest.mark.parametrize(
    "outputs",
    [
        PlcOutputs(frequency_setpoint_hz=29.33, heartbeat=65535, state=GatewayState.DISABLED,
                   planned_speed_mps=-0.176, fault_code=65535),
        PlcOutputs(frequency_setpoint_hz=655.35, planned_speed_mps=32.767,
                   state=GatewayState.CRUISING, fault_code=1),
        PlcOutputs(planned_speed_mps=-32.768, heartbeat=1),
    ],
    ids=["lab", "top-of-range", "bottom-of-range"],
)  # fmt: skip
async def test_every_output_value_round_trips_with_scale_and_sign(
    rig: Rig, outputs: PlcOutputs
) -> None:
    await rig.link.write_outputs(outputs)
    assert rig.image.outputs.model_dump() == pytest.approx(outputs.model_dump())


async def test_every_output_bit_arrives_alone(rig: Rig) -> None:
    for bit in OUTPUT_BITS:
        await rig.link.write_outputs(PlcOutputs.model_validate({bit: True}))
        assert {name for name in OUTPUT_BITS if getattr(rig.image.outputs, name)} == {bit}
    assert rig.image.output_writes == len(OUTPUT_BITS)


async def test_sensors_round_trip_as_float32(rig: Rig) -> None:
    rig.image.sensors = PlantSensors(
        theta1_rad=-0.0125, theta2_rad=0.0031, hook_x_m=2.25, dmp_x_m=-0.5, sim_time_s=3600.125
    )
    sensors = await rig.link.read_sensors()
    assert sensors is not None
    assert sensors.model_dump() == pytest.approx(rig.image.sensors.model_dump(), rel=1e-7)


async def test_a_map_without_sensors_reads_none_without_a_request(lab_map: ModbusMap) -> None:
    link = ModbusLink(lab_map.model_copy(update={"sensors": None}), CONTROL)
    assert await link.read_sensors() is None
    assert link.counters.requests == 0


async def test_one_request_per_read_and_per_write(rig: Rig) -> None:
    for _ in range(5):
        await rig.link.read_inputs()
        await rig.link.write_outputs(PlcOutputs())
    assert rig.link.counters.requests == 10
    assert rig.image.output_writes == 5


async def test_an_exception_answer_raises_with_its_code_and_keeps_the_link(
    rig: Rig, lab_map: ModbusMap
) -> None:
    data = on_port(lab_map, rig.server.port).model_dump()
    data["sensors"]["start"] += 20  # nothing is served there
    for entry in data["sensors"]["entries"]:
        entry["address"] += 20
    link = ModbusLink(ModbusMap.model_validate(data), CONTROL)
    await link.start()
    await wait_for_state(link, LinkState.CONNECTED, within=1.0)
    with pytest.raises(LinkError, match="exception code 2"):
        await link.read_sensors()
    assert link.state is LinkState.CONNECTED
    await link.read_inputs()
    assert (link.counters.errors, link.counters.timeouts) == (1, 0)
    assert "exception code 2" in link.counters.last_error
    await link.close()


async def test_a_wrong_unit_id_is_reported(rig: Rig, lab_map: ModbusMap) -> None:
    link = ModbusLink(on_port(lab_map, rig.server.port, unit_id=7), CONTROL)
    await link.start()
    await wait_for_state(link, LinkState.CONNECTED, within=1.0)
    with pytest.raises(LinkError, match="exception code 11"):
        await link.read_inputs()
    await link.close()


async def test_an_output_that_does_not_fit_raises_value_error_and_sends_nothing(
    rig: Rig,
) -> None:
    with pytest.raises(ValueError, match="frequency_setpoint_hz"):
        await rig.link.write_outputs(PlcOutputs(frequency_setpoint_hz=-1.0))  # uint16
    assert rig.link.counters.requests == 0
    assert rig.link.state is LinkState.CONNECTED


async def test_a_plc_that_stops_answering_is_lost_after_link_loss_s_not_after_a_count(
    lab_map: ModbusMap,
) -> None:
    """A peer that accepts the connection and reads the requests but never replies."""

    async def swallow(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        while await reader.read(1024):
            pass
        writer.close()

    silent = await asyncio.start_server(swallow, "127.0.0.1", 0)
    port = silent.sockets[0].getsockname()[1]
    link = ModbusLink(on_port(lab_map, port), CONTROL)
    before_connecting = time.monotonic()
    await link.start()
    await wait_for_state(link, LinkState.CONNECTED, within=1.0)
    elapsed: list[float] = []
    while not link.lost:
        start = time.monotonic()
        with pytest.raises(LinkError, match="no answer within 50 ms"):
            await link.read_inputs()
        elapsed.append(time.monotonic() - start)
        # Upper bound generous for loaded machines; pymodbus's own default would be 3 s x 4 tries.
        assert CONTROL.request_timeout_s - 0.001 <= elapsed[-1] < CONTROL.request_timeout_s + 0.25
        assert link.state is LinkState.CONNECTED  # a late answer, or a few, is not a lost PLC
    # Lost once link_loss_s has passed since the connection opened, not after so many timeouts.
    assert time.monotonic() - before_connecting > CONTROL.link_loss_s
    assert sum(elapsed) <= CONTROL.link_loss_s + max(elapsed)
    n = len(elapsed)
    assert (link.counters.requests, link.counters.errors, link.counters.timeouts) == (n, n, n)

    # The write after that finds nothing answered for link_loss_s: the connection is replaced.
    with pytest.raises(LinkError, match="no answer"):
        await link.write_outputs(PlcOutputs())
    assert link.state is not LinkState.CONNECTED
    assert "nothing answered for" in link.counters.last_error
    assert "disconnected" in str(error_without_waiting(link.write_outputs(PlcOutputs())))
    assert link.counters.requests == n + 1  # not on the wire
    await link.close()
    silent.close()


async def test_no_plc_raises_at_once(lab_map: ModbusMap) -> None:
    image = ProcessImage()
    async with await serve_modbus(image, lab_map, port=0) as server:
        port = server.port  # a port with nothing listening once this server stops
    link = ModbusLink(on_port(lab_map, port), CONTROL)
    error_without_waiting(link.read_inputs())  # not even started
    await link.start()
    await asyncio.sleep(0.02)
    assert link.state is not LinkState.CONNECTED
    error_without_waiting(link.read_inputs())
    error_without_waiting(link.write_outputs(PlcOutputs()))
    assert link.counters.requests == 0
    await link.close()


async def test_a_plc_that_drops_every_connection_is_retried_with_backoff(
    lab_map: ModbusMap,
) -> None:
    """Counted where the connections arrive, so a reconnect by pymodbus itself would show too."""
    accepted: list[float] = []

    async def hang_up(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        accepted.append(time.monotonic())
        writer.close()

    flapping = await asyncio.start_server(hang_up, "127.0.0.1", 0)
    link = ModbusLink(on_port(lab_map, flapping.sockets[0].getsockname()[1]), CONTROL)
    await link.start()
    await asyncio.sleep(1.0)
    await link.close()
    flapping.close()
    # No request ever succeeds, so the backoff keeps growing: 0, 50, 150, 350, 750 ms.
    assert 3 <= len(accepted) <= 7, f"{len(accepted)} connections in 1 s"
    gaps = [later - earlier for earlier, later in itertools.pairwise(accepted)]
    assert min(gaps) >= CONTROL.reconnect_min_s * 0.9, gaps  # never faster than the minimum
    assert gaps[-1] >= 2 * gaps[0], gaps  # and growing


async def test_reconnects_with_backoff_after_a_plc_restart_and_replays_nothing(
    rig: Rig, lab_map: ModbusMap
) -> None:
    await rig.link.write_outputs(PlcOutputs(run=True, heartbeat=1))
    assert rig.image.output_writes == 1
    port = rig.server.port

    await rig.server.stop()
    await wait_for_state(rig.link, LinkState.DISCONNECTED, within=0.5)  # without a request
    assert rig.link.counters.last_error == "connection closed by the PLC"
    error_without_waiting(rig.link.write_outputs(PlcOutputs(run=True, heartbeat=2)))  # lost
    assert rig.link.state is LinkState.DISCONNECTED
    assert rig.link.counters.reconnects == 0

    # While the PLC is away the link keeps trying, but with backoff: 50, 100, 200, 400 ms.
    attempts_before = rig.link.connect_attempts
    await asyncio.sleep(1.0)
    attempts = rig.link.connect_attempts - attempts_before
    assert 2 <= attempts <= 6, f"{attempts} connection attempts in 1 s"

    rig.server = await serve_modbus(rig.image, lab_map, port=port)
    # The next attempt comes at most reconnect_max_s later.
    await wait_for_state(rig.link, LinkState.CONNECTED, within=CONTROL.reconnect_max_s + 0.3)
    assert rig.link.counters.reconnects == 1

    await asyncio.sleep(0.1)
    assert rig.image.output_writes == 1  # nothing replayed
    assert rig.image.outputs.heartbeat == 1
    await rig.link.write_outputs(PlcOutputs(run=True, heartbeat=3))
    assert (rig.image.output_writes, rig.image.outputs.heartbeat) == (2, 3)
    assert (await rig.link.read_inputs()) == rig.image.inputs


async def test_close_stops_everything(rig: Rig) -> None:
    await rig.link.close()
    assert rig.link.state is LinkState.CLOSED
    with pytest.raises(LinkError, match="closed"):
        await rig.link.read_inputs()
    await rig.link.start()  # a closed link stays closed
    await asyncio.sleep(0.02)
    assert rig.link.state is LinkState.CLOSED
    await rig.link.close()


# -- against a deliberately broken PLC (tests/broken_plc.py) ---------------------------------


@pytest.fixture
async def broken(lab_map: ModbusMap) -> AsyncIterator[tuple[BrokenPlc, ModbusLink]]:
    plc = BrokenPlc(lab_map)
    await plc.start()
    link = ModbusLink(on_port(lab_map, plc.port), CONTROL)
    await link.start()
    await wait_for_state(link, LinkState.CONNECTED, within=1.0)
    yield plc, link
    await link.close()
    await plc.stop()


# misbehaviour -> (what the read raises, what the write raises: "" for success, whether the
# connection is still there): only a reset loses it; a wrong answer is still an answer.
ANSWERS = {
    Misbehaviour.WRONG_TRANSACTION_ID: ("no answer within", "no answer within", True),
    Misbehaviour.EXCEPTION_ON_READS: ("exception code 4", "", True),
    Misbehaviour.EXCEPTION_ON_WRITES: ("", "exception code 4", True),
    Misbehaviour.SILENT_WRITES: ("", "no answer within", True),
    Misbehaviour.LATE: ("no answer within", "no answer within", True),
    Misbehaviour.SHORT_BYTE_COUNT: ("{short} registers in the answer", "", True),
    Misbehaviour.LYING_BYTE_COUNT: ("the answer does not decode", "", True),
    Misbehaviour.RESET_MID_FRAME: ("no answer within", "is (dis)?connect", False),
    Misbehaviour.ANSWER_TWICE: ("", "", True),
}


@pytest.mark.parametrize("mode", list(ANSWERS), ids=str)
async def test_a_broken_plc_fails_requests_cleanly_and_the_link_recovers(
    broken: tuple[BrokenPlc, ModbusLink], mode: Misbehaviour, caplog: pytest.LogCaptureFixture
) -> None:
    plc, link = broken
    read_error, write_error, kept = ANSWERS[mode]
    read_error = read_error.format(short=plc.map.inputs.count - 1)  # one register short
    plc.image.inputs = plc.image.inputs.model_copy(update={"trolley_position_m": 7.0})
    plc.misbehaviour = mode
    assert plc.server is not None
    plc.server.delay_s = 2 * CONTROL.request_timeout_s  # late: after the timeout
    for call, expected in (
        (link.read_inputs, read_error),
        (lambda: link.write_outputs(PlcOutputs(heartbeat=3)), write_error),
    ):
        if expected:
            with pytest.raises(LinkError, match=expected):
                await call()
        else:
            await call()
    assert link.connected is kept
    if mode in (Misbehaviour.EXCEPTION_ON_READS, Misbehaviour.SHORT_BYTE_COUNT):
        assert link.counters.timeouts == 0  # answered, if wrongly: no timeout
    plc.misbehaviour = Misbehaviour.NONE
    plc.image.inputs = plc.image.inputs.model_copy(update={"trolley_position_m": 8.0})
    await wait_for_state(link, LinkState.CONNECTED, within=CONTROL.reconnect_max_s + 0.3)
    await asyncio.sleep(2 * plc.server.delay_s)  # late answers have all arrived
    assert (await link.read_inputs()).trolley_position_m == 8.0  # the current answer
    await link.write_outputs(PlcOutputs(heartbeat=4))
    assert plc.image.outputs.heartbeat == 4
    assert not [r for r in caplog.records if r.exc_info], "a traceback was logged"
