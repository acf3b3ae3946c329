"""The site's shared transition planner: one worker for every cycle of a site of cranes.

Each cycle process of a one-crane gateway starts a planner worker of its own
(``transition_planner.ProcessPlanner``). Idle between moves, such a worker costs no CPU but
some 40 MB of private memory (scipy, HiGHS, the interpreter), so on a site of twenty cranes
twenty of them are 800 MB for nothing: a site of two or more cranes runs one worker
instead, started here by the site process before its cranes, and every cycle connects to
it (``shared_planner.SharedPlanner``). The worker (``planner_service_worker``) is the site
process's child, not a cycle's: it starts at normal scheduling, never at SCHED_FIFO, and
steps aside like a cycle's own worker.

It listens on an AF_UNIX socket in a fresh directory of mode 0700 and asks every client
for a random key of 32 bytes (``multiprocessing.connection``'s handshake): connections carry
pickles, so only the gateway's user may reach the socket and only a process given the key
may talk to it. The key goes to the worker over its control socket pair and to each cycle
in ``CycleArgs`` (the spawn pipe), never on a command line or in the environment.

A thread (``planner-supervisor``) keeps the worker alive: when it dies (its control
connection's end of file), the death is logged and another worker started on the same
address and key, at once if the dead one had been serving, else after 0.5, 1, 2, 4 s (a
worker that cannot start must not spin); the cycles' clients reconnect by themselves. While
no worker serves, cycles drop their requests and keep their setpoints, as with a dead
worker of their own. ``stop`` comes after the cranes' cycles have stopped.
"""

from __future__ import annotations

import contextlib
import logging
import os
import secrets
import shutil
import signal
import tempfile
import threading
import time
from multiprocessing.connection import wait

from gateway.control.cycle_host import describe_exit
from gateway.control.shared_planner import PlannerAddress
from gateway.control.worker_spawn import spawn_worker

BACKOFF_S = (0.5, 1.0, 2.0, 4.0)  # before restarting a worker that died before READY
STOP_S = 2.0  # for the worker to end on its end of file before it is killed

log = logging.getLogger(__name__)


class _Worker:
    """One worker process and the site's end of its control connection."""

    def __init__(self, address: PlannerAddress) -> None:
        self.pid, self.control = spawn_worker("gateway.control.planner_service_worker")
        with contextlib.suppress(OSError):  # it died at once: the supervisor sees its end
            self.control.send(address)
        self.ready = False

    def reap(self) -> str:
        """Wait for the process (its control connection has closed): how it ended."""
        _, status = os.waitpid(self.pid, 0)
        return describe_exit(os.waitstatus_to_exitcode(status))

    def end(self) -> None:
        """Close the control connection (the worker ends on it), kill it if it does not."""
        self.control.close()
        deadline = time.monotonic() + STOP_S
        while time.monotonic() < deadline:
            pid, _ = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                return
            time.sleep(0.01)
        with contextlib.suppress(ProcessLookupError):
            os.kill(self.pid, signal.SIGKILL)
        os.waitpid(self.pid, 0)


class PlannerService:
    """The site's one planner worker, kept alive; see the module docstring."""

    def __init__(self) -> None:
        self._authkey = secrets.token_bytes(32)
        self._folder: str | None = None
        self._worker: _Worker | None = None
        self._supervisor: threading.Thread | None = None
        self._stopping = threading.Event()
        self._wake_r, self._wake_w = os.pipe()  # wakes the supervisor to stop
        self.restarts = 0

    @property
    def address(self) -> PlannerAddress:
        """Where cycles connect, with the key; RuntimeError before ``start``."""
        if self._folder is None:
            raise RuntimeError("the shared planner service has not been started")
        return PlannerAddress(os.path.join(self._folder, "planner.sock"), self._authkey)

    @property
    def ready(self) -> bool:
        """Whether a worker is warmed up and listening."""
        worker = self._worker
        return worker is not None and worker.ready

    @property
    def pid(self) -> int | None:
        worker = self._worker
        return worker.pid if worker is not None else None

    def start(self) -> None:
        """Start the worker and its supervisor; returns at once (the worker warms up while
        the cranes start, and a cycle that finds it not yet listening connects later)."""
        if self._folder is not None:
            raise RuntimeError("the shared planner service is already started")
        self._folder = tempfile.mkdtemp(prefix="crane-planner-")  # mode 0700
        self._worker = _Worker(self.address)
        log.info("shared transition planner: worker %d on %s", self._worker.pid, self._folder)
        self._supervisor = threading.Thread(
            target=self._supervise, name="planner-supervisor", daemon=True
        )
        self._supervisor.start()

    def stop(self) -> None:
        """Stop the supervisor, then the worker; remove the socket's directory."""
        self._stopping.set()
        os.write(self._wake_w, b"stop")
        if self._supervisor is not None:
            self._supervisor.join()
        if self._worker is not None:
            self._worker.end()
            self._worker = None
        if self._folder is not None:
            shutil.rmtree(self._folder, ignore_errors=True)
        os.close(self._wake_r)
        os.close(self._wake_w)

    def _supervise(self) -> None:
        failures = 0  # workers in a row that died before READY
        while True:
            worker = self._worker
            assert worker is not None
            if self._wake_r in wait([worker.control, self._wake_r]):
                return
            try:
                worker.control.recv()  # READY: the one thing a worker sends
                worker.ready = True
                continue
            except (EOFError, OSError):
                pass  # died
            worker.control.close()
            how = worker.reap()
            self._worker = None
            if worker.ready:
                delay, failures = 0.0, 0
            else:
                delay, failures = BACKOFF_S[min(failures, len(BACKOFF_S) - 1)], failures + 1
            log.error("shared transition planner: worker %d died (%s): restarting", worker.pid, how)
            with contextlib.suppress(FileNotFoundError):  # a killed worker leaves its socket
                os.unlink(self.address.path)
            if not self._respawn(delay):
                return

    def _respawn(self, delay: float) -> bool:
        """A new worker after ``delay``; False if the service stops meanwhile."""
        while not self._stopping.wait(delay):
            try:
                self._worker = _Worker(self.address)
            except OSError as error:  # no process to be had (a limit): try again later
                log.error("shared transition planner: no worker started (%s)", error)
                delay = BACKOFF_S[-1]
                continue
            self.restarts += 1
            return True
        return False
