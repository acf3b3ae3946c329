"""Bounded frame fuzz over real loopback sockets, both ways.

- The gateway's Modbus client against a PLC answering garbage: a few hundred answers made
  from the right one (bytes flipped, cut short, extended, length and byte count changed,
  other function codes, pure noise). Every request ends within its timeout with inputs or
  a LinkError, never another exception or a traceback, and the link serves again once the
  PLC does.
- The soft-PLC's Modbus server against a client sending garbage requests: it never dies,
  and a well-formed client is served between and after them.

The generator is seeded, so a failure names a reproducible frame.
"""

from __future__ import annotations

import asyncio
import contextlib
import random
import struct
from collections import Counter
from pathlib import Path

import pytest

from gateway.plc.link import LinkError, LinkState, PlcAnswerError
from gateway.plc.maps import ModbusMap
from gateway.plc.modbus_link import ModbusLink
from gateway.profiles import load_profile
from sim_plant.modbus_server import serve_modbus
from sim_plant.process_image import ProcessImage
from tests.broken_plc import HEALTHY, BrokenPlc, Misbehaviour
from tests.image_support import as_map, changed, inputs, outputs
from tests.sim_support import LOOPBACK_CONTROL

pytestmark = [pytest.mark.protocol]

LAB_RIG = Path(__file__).resolve().parents[1] / "plc_profiles" / "lab-rig-modbus.toml"
# Fast: hundreds of broken answers, each to be done with within a few cycles.
CONTROL = LOOPBACK_CONTROL.model_copy(
    update={"cycle_s": 0.05, "request_timeout_s": 0.02, "link_loss_s": 0.1}
    | {"plc_heartbeat_timeout_s": 0.2, "plc_watchdog_s": 0.2}
    | {"reconnect_min_s": 0.01, "reconnect_max_s": 0.02}
)
ANSWERS = 300
REQUESTS = 400
MBAP = struct.Struct(">HHHB")


@pytest.fixture
def lab_map() -> ModbusMap:
    profile = load_profile(LAB_RIG)
    assert profile.plc is not None and profile.plc.modbus is not None
    return profile.plc.modbus


def mangled(rng: random.Random, frame: bytes) -> bytes:
    """One broken answer made from the right one ``frame``."""
    match rng.randrange(8):
        case 0:  # noise
            return rng.randbytes(rng.randrange(0, 300))
        case 1:  # a few bytes flipped
            data = bytearray(frame)
            for _ in range(rng.randint(1, 4)):
                data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
            return bytes(data)
        case 2:  # cut short
            return frame[: rng.randrange(len(frame))]
        case 3:  # extended
            return frame + rng.randbytes(rng.randint(1, 40))
        case 4:  # the MBAP length field lies
            return frame[:4] + struct.pack(">H", rng.randrange(65536)) + frame[6:]
        case 5:  # a byte count that lies (reads) or a changed echo (writes)
            data = bytearray(frame)
            data[8] = rng.randrange(256)
            return bytes(data)
        case 6:  # another function code, or an exception with any code
            code = rng.choice([rng.randrange(256), frame[7] | 0x80])
            return frame[:7] + bytes([code]) + rng.randbytes(rng.randrange(0, 8))
        case _:  # the right header, any PDU
            pdu = rng.randbytes(rng.randrange(1, 254))
            return MBAP.pack(*struct.unpack(">HH", frame[:4]), len(pdu) + 1, frame[6]) + pdu


async def test_the_gateways_client_survives_a_plc_answering_garbage(
    lab_map: ModbusMap, caplog: pytest.LogCaptureFixture
) -> None:
    rng = random.Random(20261215)
    plc = BrokenPlc(lab_map)
    await plc.start()
    assert plc.server is not None
    plc.server.noise = lambda frame: mangled(rng, frame)
    link = ModbusLink(lab_map.model_copy(update={"port": plc.port}), CONTROL)
    await link.start()
    outcomes: Counter[str] = Counter()
    try:
        plc.misbehaviour = Misbehaviour.RANDOM_BYTES
        for k in range(ANSWERS):
            while not link.connected:  # noqa: ASYNC110 - the link offers no event to await
                await asyncio.sleep(0.001)
            request = link.read_inputs() if k % 2 else link.write_outputs(outputs(heartbeat=k))
            try:
                async with asyncio.timeout(CONTROL.request_timeout_s + 0.5):  # never hangs
                    await request
                outcomes["answered"] += 1
            except PlcAnswerError:
                outcomes["wrong answer"] += 1
            except LinkError:
                outcomes["dropped" if not link.connected else "no answer"] += 1
        plc.misbehaviour = Misbehaviour.NONE
        plc.image.inputs = changed(HEALTHY, trolley_position_m=4.25)
        async with asyncio.timeout(2.0):
            while not link.connected:  # noqa: ASYNC110
                await asyncio.sleep(0.001)
        await asyncio.sleep(2 * CONTROL.request_timeout_s)  # any garbage still in flight
        assert as_map(await link.read_inputs()).trolley_position_m == 4.25
        await link.write_outputs(outputs(heartbeat=9999))
        assert plc.image.outputs.heartbeat == 9999
    finally:
        await link.close()
        await plc.stop()
    print(f"\n{ANSWERS} garbage answers: {dict(outcomes)}")
    assert sum(outcomes.values()) == ANSWERS
    assert not [r for r in caplog.records if r.exc_info], "a traceback was logged"


def garbage_request(rng: random.Random, tid: int) -> bytes:
    """One request frame a broken client might send (often not a request at all)."""
    match rng.randrange(5):
        case 0:  # noise
            return rng.randbytes(rng.randrange(1, 300))
        case 1:  # a plausible request for any function, address and count
            pdu = bytes([rng.choice([1, 2, 3, 4, 5, 6, 15, 16, 22, 23, 43, rng.randrange(256)])])
            pdu += rng.randbytes(rng.randrange(0, 12))
            return MBAP.pack(tid, 0, len(pdu) + 1, 1) + pdu
        case 2:  # a read or write of the mapped registers with random fields
            start, count = rng.randrange(40), rng.randrange(0, 130)
            if rng.random() < 0.5:
                pdu = struct.pack(">BHH", 3, start, count)
            else:
                words = rng.randrange(0, 10)
                pdu = struct.pack(">BHHB", 16, start, count, rng.randrange(256))
                pdu += rng.randbytes(2 * words)
            return MBAP.pack(tid, 0, len(pdu) + 1, rng.choice([1, 1, 1, 0, 7])) + pdu
        case 3:  # a header whose length or protocol id lies
            pdu = rng.randbytes(rng.randrange(1, 20))
            return MBAP.pack(tid, rng.choice([0, 1]), rng.randrange(65536), 1) + pdu
        case _:  # a good request cut short
            frame = MBAP.pack(tid, 0, 6, 1) + struct.pack(">BHH", 3, 0, 8)
            return frame[: rng.randrange(1, len(frame))]


async def test_the_soft_plc_server_survives_garbage_requests_and_keeps_serving(
    lab_map: ModbusMap, caplog: pytest.LogCaptureFixture
) -> None:
    rng = random.Random(15122026)
    image = ProcessImage(inputs=inputs(plc_heartbeat=42))
    server = await serve_modbus(image, lab_map, port=0)
    good = ModbusLink(lab_map.model_copy(update={"port": server.port}), CONTROL)
    await good.start()
    writer: asyncio.StreamWriter | None = None
    reader: asyncio.StreamReader | None = None
    closed_by_server = 0
    try:
        for k in range(REQUESTS):
            if writer is None or writer.is_closing() or reader is None or reader.at_eof():
                if writer is not None:
                    closed_by_server += 1
                    writer.close()
                reader, writer = await asyncio.open_connection("127.0.0.1", server.port)
            writer.write(garbage_request(rng, k % 65536))
            with contextlib.suppress(ConnectionError):
                await writer.drain()
            with contextlib.suppress(TimeoutError, ConnectionError):
                async with asyncio.timeout(0.005):
                    await reader.read(4096)
            if k % 50 == 49:  # a well-formed client is served all along
                async with asyncio.timeout(2.0):
                    while good.state is not LinkState.CONNECTED:  # noqa: ASYNC110
                        await asyncio.sleep(0.001)
                assert (await good.read_inputs()).plc_heartbeat == 42
                await good.write_outputs(outputs(heartbeat=k))
                assert image.outputs.heartbeat == k
    finally:
        if writer is not None:
            writer.close()
        await good.close()
        await server.stop()
    print(f"\n{REQUESTS} garbage requests; the server closed {closed_by_server} connections")
    tracebacks = [r.getMessage() for r in caplog.records if r.exc_info]
    assert not tracebacks, tracebacks
