"""The gateway's Modbus link against the soft-PLC's server, over real loopback sockets: what
only Modbus has (register ranges, signs and word order, exception codes, unit ids, answers
broken at the frame level). What every transport must do is in test_link_contract.

Timings are shortened (50 ms request timeout, 200 ms link loss, 50..400 ms backoff) to keep
the file fast; the assertions are about behaviour relative to them, not about the lab rig's
values.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from gateway.codes import GatewayState
from gateway.plc.link import LinkError, LinkState
from gateway.plc.maps import ModbusMap
from gateway.plc.modbus_link import ModbusLink
from gateway.plc.signals import PlcInputs, PlcOutputs
from gateway.profiles import load_profile
from sim_plant.modbus_server import ModbusServerHandle, serve_modbus
from sim_plant.process_image import ProcessImage
from tests.broken_plc import BrokenPlc, Misbehaviour
from tests.image_support import as_map, changed, inputs, outputs
from tests.sim_support import LOOPBACK_CONTROL

pytestmark = [pytest.mark.protocol]

LAB_RIG = Path(__file__).resolve().parents[1] / "plc_profiles" / "lab-rig-modbus.toml"
# Faster than the loopback default: these tests wait for timeouts and losses many times.
CONTROL = LOOPBACK_CONTROL.model_copy(
    update={"cycle_s": 0.1, "request_timeout_s": 0.05, "link_loss_s": 0.2}
    | {"plc_heartbeat_timeout_s": 0.2, "plc_watchdog_s": 0.5, "reconnect_max_s": 0.4}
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
    "image",
    [
        inputs(rope_length_m=1.234, trolley_speed_mps=-0.176, trolley_position_m=-12.345,
               plc_heartbeat=65535, drive_frequency_hz=-49.99, payload_id=1),
        inputs(rope_length_m=65.535, trolley_speed_mps=32.767, trolley_position_m=-2_147_483.648,
               plc_heartbeat=0, drive_frequency_hz=327.67, payload_id=15),
        inputs(rope_length_m=0.31, trolley_speed_mps=-32.768, trolley_position_m=2_147_483.647,
               drive_frequency_hz=-327.68),
        inputs(trolley_position_m=-65.536),  # -65536 mm: words 0xFFFF, 0x0000
    ],
    ids=["lab", "top-of-range", "bottom-of-range", "word-boundary"],
)  # fmt: skip
async def test_every_input_value_round_trips_with_scale_and_sign(
    rig: Rig, image: PlcInputs
) -> None:
    rig.image.inputs = image
    read = as_map(await rig.link.read_inputs())
    assert vars(read) == pytest.approx(vars(as_map(image)))


@pytest.mark.parametrize(
    "image",
    [
        outputs(frequency_setpoint_hz=29.33, heartbeat=65535, state=GatewayState.DISABLED,
                planned_speed_mps=-0.176, fault_code=65535),
        outputs(frequency_setpoint_hz=655.35, planned_speed_mps=32.767,
                state=GatewayState.CRUISING, fault_code=1, heartbeat=2),
        outputs(planned_speed_mps=-32.768, heartbeat=1),
    ],
    ids=["lab", "top-of-range", "bottom-of-range"],
)  # fmt: skip
async def test_every_output_value_round_trips_with_scale_and_sign(
    rig: Rig, image: PlcOutputs
) -> None:
    await rig.link.write_outputs(image)
    assert vars(as_map(rig.image.outputs)) == pytest.approx(vars(as_map(image)))


async def test_a_map_without_sensors_reads_none_without_a_request(lab_map: ModbusMap) -> None:
    link = ModbusLink(lab_map.model_copy(update={"sensors": None}), CONTROL)
    assert await link.read_sensors() is None
    assert link.counters.requests == 0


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
    Misbehaviour.RESET_MID_FRAME: ("connection closed by the PLC", "is (dis)?connect", False),
    Misbehaviour.ANSWER_TWICE: ("", "", True),
}


@pytest.mark.parametrize("mode", list(ANSWERS), ids=str)
async def test_a_broken_plc_fails_requests_cleanly_and_the_link_recovers(
    broken: tuple[BrokenPlc, ModbusLink], mode: Misbehaviour, caplog: pytest.LogCaptureFixture
) -> None:
    plc, link = broken
    read_error, write_error, kept = ANSWERS[mode]
    read_error = read_error.format(short=plc.map.inputs.count - 1)  # one register short
    plc.image.inputs = changed(plc.image.inputs, trolley_position_m=7.0)
    plc.misbehaviour = mode
    assert plc.server is not None
    plc.server.delay_s = 2 * CONTROL.request_timeout_s  # late: after the timeout
    for call, expected in (
        (link.read_inputs, read_error),
        (lambda: link.write_outputs(outputs(heartbeat=3)), write_error),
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
    plc.image.inputs = changed(plc.image.inputs, trolley_position_m=8.0)
    await wait_for_state(link, LinkState.CONNECTED, within=CONTROL.reconnect_max_s + 0.3)
    await asyncio.sleep(2 * plc.server.delay_s)  # late answers have all arrived
    assert as_map(await link.read_inputs()).trolley_position_m == 8.0  # the current answer
    await link.write_outputs(outputs(heartbeat=4))
    assert plc.image.outputs.heartbeat == 4
    assert not [r for r in caplog.records if r.exc_info], "a traceback was logged"
