"""The one interface the control cycle uses to talk to a PLC, and what both transports share.

Every request is bounded by the profile's per-request timeout and raises ``LinkError``
instead of hanging, so a dead PLC costs the cycle at most one timeout. Whether failures add
up to a lost link is not decided here or in a transport but in ``LinkHealth``, by time: this
base feeds it the outcome of every read and write and answers ``lost``. Both protocols match
answers to requests by id, so a late answer is discarded rather than taken for the next one.

The connection is kept by one background task, the same for both transports: connect,
wait until the connection is lost, back off, connect again. The backoff doubles from
``reconnect_min_s`` up to ``reconnect_max_s`` and restarts from the minimum only after a
connection carried a successful request, so a PLC that accepts connections and then fails
them backs off too. A connection is dropped when the transport reports it closed or
unusable, and when a write finds that nothing at all has answered for ``link_loss_s``
(``LinkHealth.silent``): a cycle's write is its last request, so the safe outputs of a cycle
that found the link lost are on the wire before the connection goes. Nothing written before
a drop is replayed: after a reconnect the next write carries the then-current outputs only.

Time (for ``LinkHealth`` and the backoff) is read from the ``clock`` given, the real one
unless a test runs the link in virtual time (``gateway.clock``).
"""

from __future__ import annotations

import abc
import asyncio
import logging
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import TypeVar

from pydantic import BaseModel, ValidationError

from gateway.clock import MONOTONIC, Clock
from gateway.plc.link_health import Direction, LinkHealth
from gateway.plc.signal_names import SignalValues, Value
from gateway.plc.signals import PlantSensors, PlcInputs, PlcOutputs
from gateway.profiles import ControlConfig

log = logging.getLogger(__name__)

_T = TypeVar("_T")
_Model = TypeVar("_Model", bound=BaseModel)


class LinkState(StrEnum):
    DISCONNECTED = "disconnected"
    CONNECTING = "connecting"
    CONNECTED = "connected"
    CLOSED = "closed"


class LinkError(ConnectionError):
    """A read or write that did not complete: timeout, refused, dropped or protocol error."""


class PlcAnswerError(LinkError):
    """The PLC answered, but not with what was asked: an exception response, a bad status,
    an answer of the wrong shape, values that do not validate. The connection works."""


@dataclass
class LinkCounters:
    """Cumulative counters the supervisor and /metrics read."""

    requests: int = 0
    errors: int = 0
    timeouts: int = 0
    reconnects: int = 0
    last_error: str = ""


def _ignore(_seconds: float) -> None:
    """The default ``on_answer``: no one is counting."""


class PlcLink(abc.ABC):
    """Transport-independent PLC connection; a transport supplies the ``_`` methods."""

    def __init__(self, control: ControlConfig, peer: str, clock: Clock = MONOTONIC) -> None:
        self.clock = clock
        # Nothing has failed before the first attempt: the link is on its way up.
        self.state: LinkState = LinkState.CONNECTING
        self.counters = LinkCounters()
        self.health = LinkHealth(control.link_loss_s)
        self.peer = peer
        self._backoff_min = control.reconnect_min_s
        self._backoff_max = control.reconnect_max_s
        self._task: asyncio.Task[None] | None = None
        self._lost = asyncio.Event()
        self._generation = 0  # which connection attempt is current
        self._succeeded_on = -1  # the last connection that carried a successful request
        #: Connection attempts so far, successful or not (shows the backoff at work).
        self.connect_attempts = 0
        #: Called with the round trip of every request the PLC answered (seconds): the
        #: cycle's latency histogram. A transport times each request where it sends it.
        self.on_answer: Callable[[float], None] = _ignore
        self._attempts_ended = 0
        #: The signal values of the newest read of the inputs (as decoded, before they are
        #: checked as a process image) and of the newest complete write of the outputs:
        #: the dicts the transport builds anyway, kept, for ``GET /api/v1/io``.
        self.last_read: SignalValues = {}
        self.last_written: SignalValues = {}

    @property
    def first_attempt_pending(self) -> bool:
        """No connection attempt has ended yet: nothing can have been lost."""
        return self._attempts_ended == 0

    @property
    def connected(self) -> bool:
        return self.state is LinkState.CONNECTED

    @property
    def lost(self) -> bool:
        """The one verdict on the link (``LinkHealth.lost``)."""
        return self.health.lost()

    # -- what the cycle calls -------------------------------------------------------------------

    async def start(self) -> None:
        """Start the background connection task (once; a closed link stays closed)."""
        if self._task is not None or self.state is LinkState.CLOSED:
            return
        self._task = asyncio.create_task(self._keep_connected(), name=f"link {self.peer}")

    async def close(self) -> None:
        """Stop reconnecting and release the connection."""
        self.state = LinkState.CLOSED
        self.health.disconnected()
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
        await self._disconnect()

    async def read_inputs(self) -> PlcInputs:
        """All inputs, one request per block of the map; LinkError if not connected or a
        request fails."""
        return await self._tracked("read", "read inputs", self._read_inputs)

    async def write_outputs(self, outputs: PlcOutputs) -> None:
        """All outputs, one request per block; LinkError if not connected or a request fails,
        ValueError (nothing sent) if a value does not fit its register or node."""
        await self._tracked("write", "write outputs", lambda: self._write_outputs(outputs))

    @abc.abstractmethod
    async def read_sensors(self) -> PlantSensors | None:
        """Evaluation signals if the map has them (the soft-PLC does), else None.

        Not part of the link's health: the control needs the inputs, not these.
        """

    # -- what a transport supplies ------------------------------------------------------------

    @abc.abstractmethod
    async def _connect(self) -> None:
        """Open a connection (bounded in time); raise if that fails."""

    @abc.abstractmethod
    async def _disconnect(self) -> None:
        """Release the connection, if any; never raises."""

    @abc.abstractmethod
    async def _read_inputs(self) -> PlcInputs:
        """One request on the live connection."""

    @abc.abstractmethod
    async def _write_outputs(self, outputs: PlcOutputs) -> None:
        """One request on the live connection; ValueError before sending if one cannot."""

    # -- shared by the transports ---------------------------------------------------------------

    def _connect_failure(self, error: Exception) -> str:
        """Why a connection attempt failed, in words: a PLC that answered the attempt with
        a refusal (nothing listens on the port, or a firewall rejects it) is said to be
        refused, not to have timed out."""
        if isinstance(error, ConnectionRefusedError):
            return f"connection refused by {self.peer}"
        return f"{type(error).__name__}: {error}"

    def _not_connected(self, what: str) -> LinkError:
        reason = f" (last error: {self.counters.last_error})" if self.counters.last_error else ""
        return LinkError(f"{what}: {self.peer} is {self.state}{reason}")

    def _error(self, message: str) -> LinkError:
        """Count a failed request; the error to raise."""
        self.counters.errors += 1
        self.counters.last_error = message
        return LinkError(message)

    def _refused(self, message: str) -> PlcAnswerError:
        """Count a request the PLC answered wrongly; the error to raise."""
        self.counters.errors += 1
        self.counters.last_error = message
        return PlcAnswerError(message)

    def _fail(self, generation: int, message: str) -> LinkError:
        """Count a failure that leaves the connection unusable and drop that connection."""
        error = self._error(message)
        self._drop(generation, message)
        return error

    def _validated(
        self, image: Callable[[Mapping[str, Value]], _Model], what: str, values: SignalValues
    ) -> _Model:
        """Decoded values as the process image (``image``: ``signal_names.inputs_from_signals``
        or its sensors twin); values that do not fit it are a wrong answer."""
        try:
            return image(values)
        except ValidationError as error:
            # The map does not fit the model (a fractional value for an int signal, say):
            # to the cycle these inputs are as unusable as a failed read.
            message = f"{what}: decoded values do not validate: {error.errors()[0]['msg']}"
            raise self._refused(message) from None

    def _drop(self, generation: int, reason: str) -> None:
        """Mark connection ``generation`` lost (once); a later connection is left alone.

        A request still waiting when its connection went may fail after a new connection
        is up: that one must not be dropped for it.
        """
        if generation != self._generation or self.state is not LinkState.CONNECTED:
            return
        log.warning("PLC link to %s lost: %s", self.peer, reason)
        self.counters.last_error = reason
        self.state = LinkState.DISCONNECTED
        self.health.disconnected()
        self._lost.set()

    async def _tracked(
        self, direction: Direction, what: str, request: Callable[[], Awaitable[_T]]
    ) -> _T:
        """Run one request on the live connection and tell ``health`` how it went."""
        if self.state is not LinkState.CONNECTED:
            raise self._not_connected(what)
        generation = self._generation
        try:
            result = await request()
        except Exception as error:  # a bug in a transport fails the request all the same
            now = self.clock.now()
            if generation != self._generation or (
                direction == "write" and isinstance(error, ValueError)  # nothing was sent
            ):
                raise
            self.health.failed(direction, now, answered=isinstance(error, PlcAnswerError))
            if direction == "write" and self.health.silent(now):
                silent_ms = (now - self.health.answered) * 1e3
                self._drop(generation, f"nothing answered for {silent_ms:.0f} ms")
            raise
        if generation == self._generation:
            self.health.succeeded(direction, self.clock.now())
            self._succeeded_on = generation
        return result

    async def _keep_connected(self) -> None:
        """Connect, wait for the connection to be lost, back off, and again, until closed.

        ``close`` cancels this task, but a transport's connect can swallow a cancellation
        that arrives just as the connection is made (Python 3.11's ``wait_for`` does, and
        asyncua waits with its own), so the loop also ends by itself once the link is
        closed.
        """
        delay = self._backoff_min
        ever_connected = False
        while self.state is not LinkState.CLOSED:
            self._generation += 1
            generation = self._generation
            self.state = LinkState.CONNECTING
            self._lost.clear()
            self.connect_attempts += 1
            try:
                await self._connect()
            except Exception as error:  # refused, timed out, rejected: try again later
                self._attempts_ended += 1
                self.counters.last_error = f"connect: {self._connect_failure(error)}"
                log.info("PLC link to %s: %s", self.peer, self.counters.last_error)
                await self._disconnect()
            else:
                self._attempts_ended += 1
                if self.state is LinkState.CLOSED:
                    return
                if ever_connected:
                    self.counters.reconnects += 1
                ever_connected = True
                self.health.connected(self.clock.now())
                self.state = LinkState.CONNECTED
                log.info("PLC link to %s connected", self.peer)
                await self._lost.wait()
                await self._disconnect()
                if self._succeeded_on == generation:
                    delay = self._backoff_min
            if self.state is LinkState.CLOSED:
                return
            self.state = LinkState.DISCONNECTED
            await self.clock.sleep(delay)
            delay = min(2 * delay, self._backoff_max)
