"""Who may write the soft-PLC's outputs over Modbus: the connection that wrote them first.

A real PLC does not let every client on the network set its drive's setpoint: its access
rules allow writes to the gateway's output blocks from the gateway only. The soft-PLC's
rule needs no configuration: the first connection that writes to the output registers owns
them until it disconnects (or is closed for being idle); a write to them from any other
connection is refused with Modbus exception 1, illegal function, which the Modbus
application protocol also gives for "the server is in the wrong state to process a request
of this type". Not exception 4 (server device failure): the PLC is not broken, and a
gateway rightly treats a device failure as a fault of its PLC. Reads stay open to
everyone, as an HMI's are. Refusals are counted in the process image's ``access`` for the
operator API; the owner's peer is shown there too.
"""

from __future__ import annotations

from collections.abc import Sequence

from pymodbus.pdu import ModbusPDU
from pymodbus.pdu.register_message import (
    MaskWriteRegisterRequest,
    ReadWriteMultipleRegistersRequest,
    WriteMultipleRegistersRequest,
    WriteSingleRegisterRequest,
)

from sim_plant.process_image import OutputAccess


def written_registers(request: ModbusPDU) -> range | None:
    """The holding registers ``request`` writes; None for a request that only reads."""
    if isinstance(request, WriteSingleRegisterRequest | MaskWriteRegisterRequest):
        return range(request.address, request.address + 1)
    if isinstance(request, WriteMultipleRegistersRequest):
        return range(request.address, request.address + request.count)
    if isinstance(request, ReadWriteMultipleRegistersRequest):
        return range(request.write_address, request.write_address + request.write_count)
    return None


class OutputOwnership:
    """The output blocks' owner (any object standing for a connection) and the refusals.

    A two-axis map has an outputs block per axis; one gateway writes them all, so one
    owner holds them all: a second client may no more set the bridge's setpoint than the
    trolley's."""

    def __init__(self, outputs: Sequence[range], access: OutputAccess) -> None:
        self._outputs = outputs
        self._access = access
        self._owner: object | None = None

    def owns(self, connection: object) -> bool:
        return connection is self._owner

    def admits(self, connection: object, peer: str, request: ModbusPDU) -> bool:
        """Whether ``connection`` may carry out ``request``; the first output write claims."""
        written = written_registers(request)
        if written is None or not any(_overlap(written, block) for block in self._outputs):
            return True
        if self._owner is None:
            self._owner = connection
            self._access.owner = peer
        if self._owner is connection:
            return True
        self._access.refused_writes += 1
        self._access.last_refused_writer = peer
        return False

    def release(self, connection: object) -> None:
        """``connection`` has gone: the next connection to write the outputs owns them."""
        if connection is self._owner:
            self._owner = None
            self._access.owner = None


def _overlap(a: range, b: range) -> bool:
    return a.start < b.stop and b.start < a.stop
