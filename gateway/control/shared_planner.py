"""A cycle's client of the site's shared transition planner (``planner_service``).

On a site of several cranes one planner worker serves every cycle: an idle worker costs
no CPU but some 40 MB of private memory (scipy, HiGHS), so one per cycle is 40 MB per
crane for nothing, between moves. ``SharedPlanner`` is what the cycle process then uses
instead of its own ``ProcessPlanner``, behind the same ``TransitionPlanner`` interface:
``submit`` sends a ``PlanRequest`` on this cycle's own connection to the service, ``poll``
takes the ``PlanAnswer``s that have come back on it, and neither ever waits for the
service. The connection is the cycle's alone, so the answers on it are its own.

Only processes given the site's key may talk to the service (what crosses are pickles):
the key travels to the cycle in ``CycleArgs`` through the spawn pipe, never on a command
line or in the environment, which other users of the host can read; the socket lies in a
directory only the gateway's user may enter.

Connecting is a handshake with the service (a challenge each way), which a service busy
with a solve (niced, a C call holding its GIL) can keep waiting for tens of milliseconds:
too long for a cycle. So a thread of this client's (``planner-connect``) connects: once
when the cycle process starts, before its first cycle (``__init__`` waits for that first
attempt at most ``CONNECT_WAIT_S``), and again about once a second after the connection is lost (the
service died: its supervisor starts another on the same address). While there is no
connection, ``submit`` drops the request: the cycle keeps its setpoint and reports the
answer late, exactly as with a dead worker of its own.

A service with a backlog (a burst from twenty cranes) answers late, and late answers are
dropped by the cycle: past ``MAX_OUTSTANDING`` requests unanswered, this client sends no
more, which bounds both what one crane can queue in front of the others and what waits
in its socket, so a send never finds the socket full. A send or a read that would still
block longer than ``IO_BOUND_S`` (a service stopped mid-message) drops the connection.
"""

from __future__ import annotations

import contextlib
import socket
import struct
import threading
from dataclasses import dataclass, field
from multiprocessing import AuthenticationError
from multiprocessing.connection import Client, Connection
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the planner service's worker imports this module before it steps aside
    from gateway.control.transition_planner import PlanAnswer, PlanRequest

CONNECT_WAIT_S = 1.0  # how long the cycle's start waits for the first connection
RECONNECT_S = 1.0  # between attempts while the service is not there
MAX_OUTSTANDING = 8  # requests sent and not yet answered, per cycle
IO_BOUND_S = 0.01  # the longest a send or a read may block before the connection is dropped


@dataclass(frozen=True)
class PlannerAddress:
    """Where the site's planner service listens and the key it asks for (never shown)."""

    path: str  # an AF_UNIX socket in a directory of mode 0700
    authkey: bytes = field(repr=False)

    def __post_init__(self) -> None:
        if not self.path:
            raise ValueError("the planner service's socket path is empty")
        if len(self.authkey) < 16:
            raise ValueError("the planner service's key must have at least 16 bytes")


def _bound_io(conn: Connection, seconds: float) -> None:
    """Blocking sends and reads on ``conn`` fail (EAGAIN) after ``seconds``."""
    whole = int(seconds)
    timeval = struct.pack("ll", whole, int((seconds - whole) * 1e6))
    with socket.socket(fileno=conn.fileno()) as view:
        try:
            view.setsockopt(socket.SOL_SOCKET, socket.SO_SNDTIMEO, timeval)
            view.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, timeval)
        finally:
            view.detach()  # the descriptor stays the connection's


class SharedPlanner:
    """This cycle's connection to the site's planner service; see the module docstring."""

    def __init__(self, address: PlannerAddress) -> None:
        self._address = address
        self._conn: Connection | None = None  # replaced by the connect thread only when None
        self._outstanding = 0
        self._lost = threading.Event()  # wakes the connect thread
        self._lost.set()
        self._first_try = threading.Event()
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._connect_loop, name="planner-connect")
        self._thread.daemon = True
        self._thread.start()
        self._first_try.wait(CONNECT_WAIT_S)

    @property
    def connected(self) -> bool:
        return self._conn is not None

    def submit(self, request: PlanRequest) -> None:
        conn = self._conn
        if conn is None or self._outstanding >= MAX_OUTSTANDING:
            return  # no answer would come in time: the cycle keeps its setpoint
        try:
            conn.send(request)
        except OSError:
            self._drop(conn)
            return
        self._outstanding += 1

    def poll(self) -> list[PlanAnswer]:
        conn = self._conn
        answers: list[PlanAnswer] = []
        if conn is None:
            return answers
        try:
            while conn.poll(0):
                answers.append(conn.recv())
        except (EOFError, OSError):  # the service died (or stalled mid-answer)
            self._drop(conn)
        self._outstanding = max(0, self._outstanding - len(answers))
        return answers

    def close(self) -> None:
        self._closed.set()
        self._lost.set()
        conn, self._conn = self._conn, None
        if conn is not None:
            conn.close()
        # a handshake the service never answers leaves the daemon thread behind: no wait
        self._thread.join(timeout=0.1)

    def _drop(self, conn: Connection) -> None:
        self._conn = None
        self._outstanding = 0  # what was sent on it is never answered
        with contextlib.suppress(OSError):
            conn.close()
        self._lost.set()

    def _connect_loop(self) -> None:
        while not self._closed.is_set():
            self._lost.wait()
            if self._closed.is_set():
                return
            conn = self._connect()
            if conn is not None and not self._closed.is_set():
                self._lost.clear()
                self._outstanding = 0
                self._conn = conn
            elif conn is not None:
                conn.close()
            self._first_try.set()
            if conn is None:
                self._closed.wait(RECONNECT_S)

    def _connect(self) -> Connection | None:
        """A connection that passed the handshake; None if the service is not there
        (not listening yet, restarting) or refused the key (an AuthenticationError)."""
        address = self._address
        try:
            conn = Client(address.path, family="AF_UNIX", authkey=address.authkey)
        except (OSError, EOFError, AuthenticationError):
            return None
        _bound_io(conn, IO_BOUND_S)
        return conn
