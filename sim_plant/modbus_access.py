"""Who is writing over Modbus, and what a write the ownership rule refuses answers.

The rule itself is `sim_plant.output_owner`'s, and the same for every transport; over Modbus
the owner is a TCP connection. The server sets ``CURRENT_WRITER`` for each request it hands
to pymodbus, and the register space (`sim_plant.modbus_datastore`), which decodes the
write and so knows whether it changes the heartbeat, asks the rule with it. A context
variable, because pymodbus's datastore hook has no parameter for the connection; each
connection is served by a task of its own, so each sees its own value.

A refused output write is **exception 6, server device busy**: the Modbus application
protocol's answer when the server cannot take the request now and the client should send
it again later, which is exactly the case: the outputs are held by another connection,
and a retry that beats (changes the heartbeat) succeeds once that owner's watchdog time has
passed without its heartbeat moving or its connection has closed. A restarted gateway does
just that. No other answer of the soft-PLC is exception 6, so a client (and the gateway's
link, which names it) can tell this refusal from a wrong address (2), a value the PLC
refuses (3) or a function it lacks (1); and not exception 4 (server device failure): the
PLC is not broken, and a gateway rightly treats a device failure as a fault of its PLC.
Reads stay open to everyone, as an HMI's are.
"""

from __future__ import annotations

from contextvars import ContextVar
from dataclasses import dataclass

from pymodbus.constants import ExcCodes

from sim_plant.output_owner import Refusal

REFUSED = ExcCodes.DEVICE_BUSY


@dataclass(eq=False)
class Writer:
    """The connection a request came on (``connection``), as its peer (host:port), and
    why the rule refused its write (None: not refused)."""

    connection: object
    peer: str
    refusal: Refusal | None = None


CURRENT_WRITER: ContextVar[Writer] = ContextVar("modbus_writer")
