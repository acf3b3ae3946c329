"""The site's shared planner worker: ``python -m gateway.control.planner_service_worker FD``.

Started by the site process (``planner_service.PlannerService``), not by a cycle: it runs at
normal scheduling from the start, and steps aside (niced, off the CPU the process was
started on where it can) before it imports anything heavy, like a cycle's own worker. FD is
its end of a socket pair with the site process, the *control* connection: the site sends
the address and key on it, and the worker says READY there once it is warmed up (scipy
imported, one LP solved) and listening. After its end of file (the site process stopped
it, or died) the cycles still connected are served on until they end too, and then the
worker ends. In order the site stops its cycles first, so the worker ends at
once; a site process killed leaves cycles that stop their cranes (``Supervisor.lose_api``)
and may still ask for plans while they do. So it never outlives the site's cycles, and
it removes its socket and directory as it ends.

It listens on the address's AF_UNIX socket for cycles (``multiprocessing.connection``, with
the key: a client without it is refused in the handshake), and serves every connected
cycle in one loop: ``wait`` over the connections, one request taken from each that has one
in turn, one solve at a time, each answer sent back on the connection it came from (which
is how an answer finds its crane; its ``request_id`` then finds the axis). The turns are
what keeps one crane's burst from holding another's request back by more than one solve
per crane. A connection that closes (its cycle ended or died), or sends what no cycle
sends, is dropped alone. A request whose solve raises is answered with the error: a crane
whose request breaks the solver does not take the planner from the others.

Connections are accepted by a thread of their own: ``Listener.accept`` runs the handshake,
which waits for the client, and the loop must not. A module of its own for the same
reason as ``planner_worker``: answers are pickled under ``transition_planner``'s names.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import sys
import threading
import time
from multiprocessing import AuthenticationError
from multiprocessing.connection import Connection, Listener, wait

from gateway import logs
from gateway.control.realtime import step_aside
from gateway.control.shared_planner import PlannerAddress

READY = "ready"
BACKLOG = 64  # cycles connecting at once (a site of twenty restarting together)

log = logging.getLogger(__name__)


class _Arrivals:
    """Connections the accept thread has taken, handed to the loop with a wake-up byte."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._waiting: list[Connection] = []
        self.wake, self._wake_w = os.pipe()

    def add(self, conn: Connection) -> None:
        with self._lock:
            self._waiting.append(conn)
        os.write(self._wake_w, b"+")

    def take(self) -> list[Connection]:
        os.read(self.wake, 4096)
        with self._lock:
            taken, self._waiting = self._waiting, []
        return taken


def _accept(listener: Listener, arrivals: _Arrivals) -> None:
    while True:
        try:
            arrivals.add(listener.accept())
        except AuthenticationError:
            log.warning("planner service: refused a connection without the site's key")
        except (EOFError, ConnectionError):
            continue  # the client left during the handshake
        except OSError:
            return  # the listener was closed: the worker is ending


def _answer(request: object) -> object:
    """``solve``'s answer; what no cycle sends raises TypeError (the client is dropped)."""
    # here, not at the top: the module is imported before the worker has stepped aside
    from gateway.control.transition_planner import PlanAnswer, PlanRequest, solve

    if not isinstance(request, PlanRequest):
        raise TypeError(f"a {type(request).__name__} instead of a PlanRequest")
    began = time.perf_counter()
    try:
        return solve(request)
    except Exception as error:  # a bug the request met: answered, and the others served
        log.exception("planner service: request %s", request.request_id)
        failed = f"{type(error).__name__}: {error}"
        return PlanAnswer(request.request_id, None, failed, time.perf_counter() - began, 0, 0.0)


def _serve_one(conn: Connection) -> bool:
    """Take one request from ``conn`` and send its answer; False once ``conn`` is gone."""
    try:
        request = conn.recv()
    except (EOFError, OSError):
        return False
    except Exception as error:  # a pickle of what this process cannot load
        log.error("planner service: dropped a client that sent no request (%s)", error)
        return False
    try:
        answer = _answer(request)
    except TypeError as error:
        log.error("planner service: dropped a client that sent %s", error)
        return False
    try:
        conn.send(answer)
    except OSError:
        return False
    return True


def serve_site(control: Connection) -> None:
    """Warm up, listen, say READY on ``control``, then serve cycles until ``control``'s
    end of file and theirs."""
    address: PlannerAddress = control.recv()
    from gateway.physics.transition_lp import linprog

    linprog([1.0], bounds=[(0.0, 1.0)], method="highs")
    listener = Listener(address.path, "AF_UNIX", backlog=BACKLOG, authkey=address.authkey)
    arrivals = _Arrivals()
    threading.Thread(target=_accept, args=(listener, arrivals), name="accept", daemon=True).start()
    clients: list[Connection] = []
    site = [control]  # emptied at its end of file (nothing else is ever sent on it)
    try:
        control.send(READY)
        while site or clients:
            ready = wait([*site, arrivals.wake, *clients])
            if control in ready:
                site = []  # the cycles still connected are served to their end
            if arrivals.wake in ready:
                clients += arrivals.take()
            for conn in [c for c in clients if c in ready]:
                if not _serve_one(conn):
                    clients.remove(conn)
                    conn.close()
    except OSError:
        return  # READY could not be sent: the site has gone already
    finally:
        listener.close()  # and its socket file; then its directory, if the site is gone
        with contextlib.suppress(OSError):
            os.rmdir(os.path.dirname(address.path))


if __name__ == "__main__":
    # Ctrl-C reaches the whole process group: the site stops in order, then this worker.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    step_aside()
    logs.configure_from_environment()
    serve_site(Connection(int(sys.argv[1])))
