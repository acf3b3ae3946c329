"""One Modbus TCP connection for the control cycle: one transaction at a time, on its own
asyncio protocol, its frames built and parsed by pymodbus's framer and PDU classes.

Why not pymodbus's ``AsyncModbusTcpClient``: at the cycle's cadence (a few requests every
20 ms, the caches cold in between) its transaction manager cost about 50 us more per
request than this protocol, measured on this project's 2-core VM (`bench/cycle_cost.py`:
the bare loops over both), and a gateway pays it for every request of every crane. What the
cycle needs of a client is small: send one request, match its answer by transaction id, and
fail at once when the connection goes. The encoding stays pymodbus's (``FramerSocket`` for
the MBAP header, the ``pdu`` classes for the function's bytes), so this module writes no
protocol of its own.

What it does with what arrives:
- an answer whose transaction id is not the one awaited (a late answer to a request that
  timed out) is discarded, never taken for the next one;
- an answer for the request awaited whose PDU does not decode fails that request at once
  (``UndecodableAnswer``), and the bytes of that frame are dropped;
- bytes that are no Modbus frame (a protocol id other than 0) are dropped as pymodbus's
  framer drops them;
- the receive buffer is cleared with every request sent, so a stream that went out of step
  (a frame cut short, a length that lies) cannot poison the next answer: an answer still
  arriving for an earlier request is late by then anyway.
- the connection closing fails the request in flight at once (``ConnectionError``) and calls
  ``on_closed``: the link drops it without waiting for the request's timeout.
Timeouts are the caller's (``asyncio.timeout`` around ``execute``); a request cancelled by
one leaves no waiter behind, so its late answer is discarded.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable

from pymodbus.exceptions import ModbusIOException
from pymodbus.framer import FramerSocket
from pymodbus.pdu import DecodePDU, ModbusPDU


class UndecodableAnswer(Exception):
    """The answer to the request in flight arrived but its PDU does not decode."""


class ModbusConnection(asyncio.Protocol):
    """A client connection; ``open`` makes one, ``execute`` runs one transaction on it."""

    def __init__(self, on_closed: Callable[[], None]) -> None:
        self._on_closed = on_closed
        self._framer = FramerSocket(DecodePDU(is_server=False))
        self._transport: asyncio.Transport | None = None
        self._buffer = b""
        self._transaction = 0
        self._waiting: asyncio.Future[ModbusPDU] | None = None
        self.closed = False

    @classmethod
    async def open(
        cls, host: str, port: int, timeout_s: float, on_closed: Callable[[], None]
    ) -> ModbusConnection:
        """Connect within ``timeout_s``; raises ``ConnectionRefusedError`` for a refusal
        (the port is closed or a firewall rejects it), ``TimeoutError`` or ``OSError``."""
        loop = asyncio.get_running_loop()
        try:
            async with asyncio.timeout(timeout_s):
                _transport, connection = await loop.create_connection(
                    lambda: cls(on_closed), host, port
                )
        except TimeoutError:
            raise TimeoutError(f"no connection within {timeout_s * 1e3:g} ms") from None
        return connection

    async def execute(self, request: ModbusPDU) -> ModbusPDU:
        """Send ``request`` (its transaction id is set here) and return its answer. One at
        a time: the link's requests follow each other, so a second one while the first
        waits is a bug, and raises rather than leave the first without its answer."""
        if self.closed or self._transport is None:
            raise ConnectionError("the connection is closed")
        if self._waiting is not None:
            raise RuntimeError("a Modbus request while another one waits for its answer")
        self._transaction = self._framer.next_transaction_id(self._transaction)
        request.transaction_id = self._transaction
        self._buffer = b""
        waiting = self._waiting = asyncio.get_running_loop().create_future()
        self._transport.write(self._framer.buildFrame(request))
        try:
            return await waiting
        finally:
            self._waiting = None

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()

    # -- asyncio.Protocol -----------------------------------------------------------------------

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        self._transport = transport

    def connection_lost(self, exc: Exception | None) -> None:
        self.closed = True
        self._answer(error=ConnectionError("connection closed by the PLC"))
        self._on_closed()

    def data_received(self, data: bytes) -> None:
        self._buffer += data
        while self._buffer:
            try:
                used, answer = self._framer.handleFrame(self._buffer, 0, 0)
            except ModbusIOException as error:
                # a whole frame whose PDU does not decode (the framer tells how long it
                # was and its transaction id): drop it, fail its request
                self._buffer = self._buffer[getattr(error, "used_len", len(self._buffer)) :]
                if getattr(error, "transaction_id", None) == self._transaction:
                    self._answer(error=UndecodableAnswer(str(error)))
                continue
            if not used:
                return  # a frame not complete yet
            self._buffer = self._buffer[used:]
            if answer is not None and answer.transaction_id == self._transaction:
                self._answer(answer=answer)

    def _answer(self, answer: ModbusPDU | None = None, error: BaseException | None = None) -> None:
        waiting = self._waiting
        if waiting is None or waiting.done():
            return
        if error is not None:
            waiting.set_exception(error)
        else:
            assert answer is not None
            waiting.set_result(answer)
