"""A deliberately broken PLC for tests: the soft-PLC's Modbus server, misbehaving on demand.

``BrokenModbusServer`` is the soft-PLC's own server (``sim_plant.modbus_server``) with one
step changed, how a request is answered: everything it gets right is exactly the soft-PLC's
register space and framing, and what it gets wrong is chosen by ``misbehaviour``. Writes it
processes land in the process image, so ``image.outputs`` is the PLC's register store as a
test reads it back.

``PlcInputsTicker`` plays the rest of a PLC's program for a test that sets ``image.inputs``
by hand: the PLC heartbeat (which a test can freeze) and a rope encoder that can be made to
jump; over OPC UA it also publishes the image, as the soft-PLC's plant loop does.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import struct
from collections.abc import Awaitable, Callable
from enum import StrEnum

from pymodbus.constants import ExcCodes
from pymodbus.pdu import ExceptionResponse

from gateway.plc.maps import ModbusMap
from gateway.plc.signals import PlcInputs, PlcOutputs
from sim_plant.modbus_server import ClientConnection, ModbusServerHandle, serve_modbus
from sim_plant.process_image import ProcessImage
from tests.image_support import inputs

HEALTHY = inputs(estop_ok=True, drive_ready=True, remote_enable=True, rope_length_m=1.0)
_READ, _WRITES = 3, frozenset({6, 16})  # the function codes the gateway uses, and 6


class Misbehaviour(StrEnum):
    NONE = "none"
    WRONG_TRANSACTION_ID = "wrong transaction id"  # every answer carries another id
    EXCEPTION_ON_READS = "exception on reads"  # exception 4 to every read, writes fine
    EXCEPTION_ON_WRITES = "exception on writes"  # exception 4 to every write, reads fine
    SILENT_WRITES = "silent writes"  # writes neither processed nor answered, reads fine
    LATE = "late answers"  # every answer ``delay_s`` late (processed at once)
    SHORT_BYTE_COUNT = "short byte count"  # a read answered with one register too few
    LYING_BYTE_COUNT = "lying byte count"  # a read's byte count 2 more than it carries
    RESET_MID_FRAME = "reset mid-frame"  # half an answer, then a TCP reset
    ANSWER_TWICE = "answer twice"  # every answer sent twice
    RANDOM_BYTES = "random bytes"  # ``noise(frame)`` instead of the answer


class BrokenModbusServer(ModbusServerHandle):
    """The soft-PLC's server; ``misbehaviour`` and its knobs may change at any time."""

    misbehaviour: Misbehaviour = Misbehaviour.NONE
    delay_s: float = 0.03
    noise: Callable[[bytes], bytes] = staticmethod(lambda frame: frame)

    async def _answer(
        self,
        writer: asyncio.StreamWriter,
        client: ClientConnection,
        transaction_id: int,
        unit_id: int,
        pdu: bytes,
    ) -> None:
        mode, function_code = self.misbehaviour, pdu[0]
        refused = (mode is Misbehaviour.EXCEPTION_ON_READS and function_code == _READ) or (
            mode is Misbehaviour.EXCEPTION_ON_WRITES and function_code in _WRITES
        )
        if mode is Misbehaviour.SILENT_WRITES and function_code in _WRITES:
            return
        if refused or mode is Misbehaviour.RESET_MID_FRAME:  # neither processes the request
            response = ExceptionResponse(function_code, ExcCodes.DEVICE_FAILURE)
        else:
            response = await self._respond(client, unit_id, pdu)
        answers_read = function_code == _READ and not response.isError()
        if mode is Misbehaviour.SHORT_BYTE_COUNT and answers_read:
            response.registers = response.registers[:-1]
        if mode is Misbehaviour.WRONG_TRANSACTION_ID:
            transaction_id = (transaction_id + 0x4000) % 0x10000 or 1  # 0 would match any
        frame = bytearray(self.frame(response, transaction_id, unit_id))
        if mode is Misbehaviour.LYING_BYTE_COUNT and answers_read:
            frame[8] += 2  # MBAP (7 bytes), function code, then the byte count
        match mode:
            case Misbehaviour.LATE:
                asyncio.get_running_loop().call_later(self.delay_s, _send, writer, bytes(frame))
            case Misbehaviour.ANSWER_TWICE:
                writer.write(bytes(frame) * 2)
            case Misbehaviour.RANDOM_BYTES:
                writer.write(self.noise(bytes(frame)))
            case Misbehaviour.RESET_MID_FRAME:
                writer.write(bytes(frame[: len(frame) // 2]))
                await writer.drain()
                _reset(writer)
            case _:
                writer.write(bytes(frame))
        await writer.drain()


def _send(writer: asyncio.StreamWriter, frame: bytes) -> None:
    if not writer.is_closing():
        writer.write(frame)


def _reset(writer: asyncio.StreamWriter) -> None:
    """Close with a TCP reset (RST), as a PLC that crashes does, not an orderly FIN."""
    sock = writer.get_extra_info("socket")
    with contextlib.suppress(OSError):
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    writer.transport.abort()


class BrokenPlc:
    """A broken Modbus PLC on 127.0.0.1 with a process image the test sets."""

    def __init__(self, modbus_map: ModbusMap) -> None:
        self.map = modbus_map
        self.image = ProcessImage(inputs=HEALTHY)
        self.server: BrokenModbusServer | None = None
        self.port = 0
        self.ticker = PlcInputsTicker(self.image)

    async def start(self) -> None:
        """Serve (on the same port again after a stop)."""
        self.server = await serve_modbus(
            self.image, self.map, port=self.port, handle_type=BrokenModbusServer
        )
        self.port = self.server.port
        self.ticker.start()

    async def stop(self) -> None:
        """Stop serving and drop every connection (the ticker stops too)."""
        await self.ticker.stop()
        if self.server is not None:
            await self.server.stop()

    @property
    def misbehaviour(self) -> Misbehaviour:
        assert self.server is not None
        return self.server.misbehaviour

    @misbehaviour.setter
    def misbehaviour(self, mode: Misbehaviour) -> None:
        assert self.server is not None
        self.server.misbehaviour = mode


class PlcInputsTicker:
    """The PLC heartbeat every 50 ms (unless frozen), each axis's speed as an ideal drive
    reads it (the planned speed the gateway last wrote: the gateway compares the two, and a
    trolley that never moved would be a stalled drive) and, if asked, a jumping rope
    encoder."""

    HEARTBEAT_S = 0.05
    JUMP_S = 0.013  # not a divisor of the gateway's 20 ms: consecutive reads differ
    JUMP_M = 0.25

    def __init__(
        self, image: ProcessImage, publish: Callable[[], Awaitable[None]] | None = None
    ) -> None:
        self.image = image
        self.publish = publish
        self.heartbeat_frozen = False
        self.rope_jumping = False
        self.beat_at = 0.0  # the monotonic time of the last beat (the loop's clock)
        self._task: asyncio.Task[None] | None = None

    def start(self) -> None:
        if self._task is None:
            self._task = asyncio.create_task(self._run(), name="plc inputs")

    async def stop(self) -> None:
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        last_beat = last_jump = loop.time()
        jumped = False
        while True:
            now = loop.time()
            inputs = self.image.inputs
            if not self.heartbeat_frozen and now - last_beat >= self.HEARTBEAT_S:
                last_beat = self.beat_at = now
                inputs = inputs.model_copy(
                    update={"plc_heartbeat": (inputs.plc_heartbeat + 1) % 65536}
                )
            if self.rope_jumping and now - last_jump >= self.JUMP_S:
                last_jump, jumped = now, not jumped
                offset = self.JUMP_M if jumped else -self.JUMP_M
                inputs = inputs.model_copy(update={"rope_length_m": inputs.rope_length_m + offset})
            inputs = _followed(inputs, self.image.outputs)
            self.image.inputs = inputs
            if self.publish is not None:
                await self.publish()
            await asyncio.sleep(0.005)


def _followed(inputs: PlcInputs, written: PlcOutputs) -> PlcInputs:
    """``inputs`` with each axis's speed at the planned speed ``written`` holds for it."""
    axes = {
        name: axis.model_copy(update={"speed_mps": written.axes[name].planned_speed_mps})
        for name, axis in inputs.axes.items()
        if name in written.axes
    }
    return inputs.model_copy(update={"axes": inputs.axes | axes})
