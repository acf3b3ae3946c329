"""The gateway's side of its cycle process: start it, talk to it, watch it, restart it.

One thread (``cycle-watch``) waits on the process's sentinel and its end of the command
pipe at once, and every cycle time pumps the shared record ring into the telemetry
buffer. The cycle's heartbeat is that ring: it writes one record per cycle, stamped with
its time, and nothing else does. A newest record older than ``STALLED_CYCLES`` cycle
times (100 ms on the lab rig, half the PLC's watchdog) means the cycle is stalled: the
gateway reports CYCLE_STALLED (``stalled``) for as long as that lasts. Its age is taken
against a time read before the ring is, so a stall of the API process itself (a thread
that holds its GIL, a preempted core: it then reads a record newer than that time) is
not mistaken for one of the cycle. A cycle that runs again latches
CYCLE_STALLED itself if the stall outlasted the PLC's watchdog (``cycle``), and otherwise
goes on: nothing needs killing for that. Only a process that stays without a cycle for
``HANG_S`` is taken for hung and killed: that long is no host stall, and a kill sooner
would make every stall a restart (a new interpreter, a second or more without any cycle)
where the stalled process, once it runs, holds the crane at rest itself.

When the process dies (killed, crashed) or hangs, the crane is already being made safe by
the PLC, whose watchdog stops the drive once the gateway's heartbeat stops changing (200
ms on the lab rig), and the host starts a new process: at once the first time, then
after 0.5, 1, 2, 4 s, at most
``RestartPolicy.max_restarts`` times within ``window_s``. After that it gives up and
the gateway reports the cycle down (health 503): a crash loop needs a person. A new
process starts from the latest accepted configuration (the ``PlannedProfile`` as it was
sent: a restart validates and plans nothing) and REST payload selection, at rest, and
latches CYCLE_RESTARTED until reset (see ``cycle_process``).

Commands go out under one lock, as small messages; while no process runs they raise
``CycleUnavailable`` instead of being queued for a process that does not exist yet (a
reset, above all, must not acknowledge a restart before it has happened). A reconfigure
is answered; one that gets no answer within ``RECONFIGURE_TIMEOUT_S`` kills the process,
whose successor starts from the previous configuration, so the gateway and its cycle
never disagree about which profile runs. ``restore`` is the way back from a change the
cycle took but the gateway could not save.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import multiprocessing
import signal
import threading
import time
from collections import deque
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from multiprocessing.process import BaseProcess
from typing import TYPE_CHECKING, Any

from pydantic import BaseModel, Field

from gateway.control import cycle_process, shared_block
from gateway.control.channel import (
    Command,
    CycleArgs,
    Reconfigure,
    ReconfigureAnswer,
    SelectPayload,
    Shutdown,
    Started,
    StartFailed,
)
from gateway.control.cycle_record import CycleRecord, RecordLayout
from gateway.control.io_image import io_tags
from gateway.control.metrics import CycleMetrics
from gateway.control.payload_plans import PlannedProfile
from gateway.control.realtime import RealtimeConfig, RealtimeReport
from gateway.control.record_feed import RecordFeed
from gateway.control.telemetry import TelemetryBuffer

if TYPE_CHECKING:  # it imports this module (describe_exit)
    from gateway.control.planner_service import PlannerService

PUMP_S = 0.02  # one cycle: how stale the telemetry buffer may get between reads
START_TIMEOUT_S = 30.0  # a fresh interpreter imports numba, pydantic, the PLC stack
RECONFIGURE_TIMEOUT_S = 5.0
STALLED_CYCLES = 5  # no cycle for this many cycle times: reported as CYCLE_STALLED
HANG_S = 5.0  # no cycle for this long: the process is killed and replaced
STOP_TIMEOUT_S = 5.0

log = logging.getLogger(__name__)


class CycleUnavailable(RuntimeError):
    """No cycle process is running (restarting, given up, or stopped): REST answers 503."""


@dataclass(frozen=True)
class RestartPolicy:
    max_restarts: int = 5
    window_s: float = 600.0
    backoff_s: tuple[float, ...] = (0.0, 0.5, 1.0, 2.0, 4.0)


class CycleProcessStatus(BaseModel):
    """The cycle process as the gateway sees it (in /api/v1/state)."""

    running: bool
    pid: int | None
    restarts: int = Field(description="cycle processes started after one had died")
    last_exit: str = Field(description="how the last cycle process ended ('' while none has)")
    realtime: RealtimeReport | None = Field(description="what the running process was granted")


def describe_exit(exitcode: int | None) -> str:
    if exitcode is None:
        return "still running"
    if exitcode < 0:
        try:
            return f"killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"killed by signal {-exitcode}"
    return f"exit code {exitcode}"


class CycleHost:
    """Owns the cycle process of one gateway; see the module docstring."""

    def __init__(
        self,
        config: PlannedProfile,
        telemetry: TelemetryBuffer,
        realtime: RealtimeConfig,
        policy: RestartPolicy | None = None,
        planner: PlannerService | None = None,
    ) -> None:
        """``planner``: the site's shared planner service, which every process started
        here then uses (None: each starts a planner worker of its own)."""
        profile = config.profile
        self._context = multiprocessing.get_context("spawn")
        layout = RecordLayout(profile.axis_names, len(io_tags(profile)))
        self._shape = (layout.axes, layout.io_count)  # what the shared block was sized for
        self._block = shared_block.allocate(self._context, layout)
        self.metrics = CycleMetrics(
            shared_block.metrics_view(self._block), crane=profile.name, axes=profile.axis_names
        )
        self._feed = RecordFeed(shared_block.ring_reader(self._block, layout), layout, telemetry)
        self._realtime = realtime
        self._policy = policy or RestartPolicy()
        self._planner = planner
        self._config = config  # what a (re)started process starts from
        self.started_profile = profile
        """The profile the running process was started with (its link and timing)."""
        self._payload_requested: int | None = None
        self.epoch = time.monotonic()
        """The monotonic time sample times count from."""
        self._send_lock = threading.Lock()
        self._process: BaseProcess | None = None
        self._conn: Connection | None = None
        self._running = False
        self._stopping = threading.Event()
        self._watcher: threading.Thread | None = None
        self._pending: dict[int, tuple[PlannedProfile, Future[ReconfigureAnswer]]] = {}
        self._request_ids = itertools.count(1)
        self._restart_times: deque[float] = deque()
        self._kill_reason = ""
        self._pid: int | None = None
        self._granted: RealtimeReport | None = None
        self._restarts = 0
        self._last_exit = ""
        self._stalled_since: float | None = None  # (watch thread) for its log lines

    # -- lifecycle ------------------------------------------------------------------------------

    def start(self) -> None:
        """Start the cycle process; returns once it has run its first cycle."""
        self.epoch = time.monotonic()
        self._spawn(restarted_after=None)
        self._watcher = threading.Thread(target=self._watch, name="cycle-watch", daemon=True)
        self._watcher.start()

    def stop(self, timeout: float = STOP_TIMEOUT_S) -> None:
        """Shut the process down in order (safe outputs, link closed); kill it if it hangs."""
        self._stopping.set()
        if self._watcher is not None:
            self._watcher.join(START_TIMEOUT_S)
        with self._send_lock:
            process, conn, self._running = self._process, self._conn, False
            if conn is not None:
                with contextlib.suppress(OSError):  # already gone
                    conn.send(Shutdown())
        if process is not None:
            process.join(timeout)
            if process.is_alive():
                log.warning("control cycle process %s did not stop: killed", process.pid)
                process.kill()
                process.join(timeout)
        if conn is not None:
            conn.close()
        self._feed.pump()

    def restart(self, config: PlannedProfile) -> None:
        """An engineer's restart of this crane's cycle alone: the process stopped in order
        (safe outputs, link closed) and a new one started from ``config``, so that the PLC
        link and the cycle timing saved since apply. Not a death: nothing is latched and
        the restart budget is untouched; the telemetry's clock goes on.

        ValueError, before anything stops, when the cycle was never started or has been
        stopped, or when ``config`` needs a shared block of another size (other axes or I/O
        tags): that takes the gateway's restart. A cycle whose restarts after deaths were
        given up is restarted: that is what this is for. RuntimeError when
        the new process does not start: the cycle is then down until a restart succeeds,
        and the PLC's watchdog has stopped the drives.
        """
        if self._watcher is None or self._stopping.is_set():
            raise ValueError("no control cycle to restart here: it was not started, or stopped")
        profile = config.profile
        shape = (profile.axis_names, len(io_tags(profile)))
        if shape != self._shape:
            raise ValueError(
                f"the saved profile has axes {list(shape[0])} and {shape[1]} I/O tags, the "
                f"running cycle {list(self._shape[0])} and {self._shape[1]}: restart the "
                "gateway to apply it"
            )
        self.stop()
        self._stopping.clear()
        self._config = config
        self._spawn(restarted_after=None)
        self._watcher = threading.Thread(target=self._watch, name="cycle-watch", daemon=True)
        self._watcher.start()

    # -- what the service asks ------------------------------------------------------------------

    @property
    def running(self) -> bool:
        return self._running

    @property
    def stopped(self) -> bool:
        """Whether ``stop`` was called (a process that is not running was not lost)."""
        return self._stopping.is_set()

    def newest(self) -> CycleRecord | None:
        return self._feed.newest()

    def io_changes(self) -> list[float | None]:
        """Per I/O tag, the ``t`` of the last record whose value differed from the one
        before (None: unchanged since the gateway started)."""
        return self._feed.io_changes()

    def event_key(self, now: float) -> tuple[int, tuple[Any, ...]] | None:
        """The newest record's sequence number and a key (``RecordLayout.event_key``, with
        the process's pid and restarts) that stays the same as long as the events derived
        from the gateway's snapshot would (``StateEvents.watch``); None whenever the
        snapshot says more than the record: no process runs, none has written, or the
        cycle is stalled (its fault text counts the stall's milliseconds). ``now``: read
        before the ring, as for ``stalled``."""
        newest = self._feed.newest_event_key() if self._running else None
        if newest is None:
            return None
        seq, t, key = newest
        if self.stalled(now - self.epoch - t):
            return None
        return seq, (self._pid, self._restarts, key)

    def stalled(self, age_s: float) -> bool:
        """Whether the running cycle, whose newest record is ``age_s`` old, is stalled."""
        cycle_s = self.started_profile.control.cycle_s
        return self._running and age_s > STALLED_CYCLES * cycle_s

    def status(self) -> CycleProcessStatus:
        running = self._running
        return CycleProcessStatus(
            running=running,
            pid=self._pid if running else None,
            restarts=self._restarts,
            last_exit=self._last_exit,
            realtime=self._granted if running else None,
        )

    def send(self, command: Command) -> None:
        """Hand ``command`` to the running process; CycleUnavailable if none runs."""
        with self._send_lock:
            if not self._running or self._conn is None:
                raise CycleUnavailable(self._why_unavailable())
            try:
                self._conn.send(command)
            except OSError as error:
                raise CycleUnavailable(f"the control cycle process is gone ({error})") from None

    def select_payload(self, payload_id: int) -> None:
        self.send(SelectPayload(payload_id))
        self._payload_requested = payload_id  # a restarted process plans for it too

    @property
    def config(self) -> PlannedProfile:
        """The configuration the cycle runs (the latest it accepted)."""
        return self._config

    def reconfigure(self, config: PlannedProfile) -> ReconfigureAnswer:
        """Ask the process to take ``config`` at rest; its answer (accepted or why not).

        Before the first start there is no process to ask and nothing moving: the
        configuration is taken as the one the process will start from.
        """
        request_id = next(self._request_ids)
        if self._watcher is None and not self._stopping.is_set():
            self._config = config
            return ReconfigureAnswer(request_id, "accepted", "not started yet")
        answer: Future[ReconfigureAnswer] = Future()
        self._pending[request_id] = (config, answer)
        try:
            self.send(Reconfigure(request_id, config))
            return answer.result(timeout=RECONFIGURE_TIMEOUT_S)
        except FutureTimeout:
            self._kill(f"no answer to a reconfigure within {RECONFIGURE_TIMEOUT_S:g} s")
            raise CycleUnavailable(
                "the control cycle did not answer the change: it is restarted with the "
                "previous profile"
            ) from None
        finally:
            self._pending.pop(request_id, None)

    def restore(self, config: PlannedProfile) -> None:
        """Go back to ``config`` after the cycle took a change that could not be saved.

        Asked like any change, at rest. If the cycle cannot take it (a move started in the
        moment since it took the change, or no process answers), the process that took the
        change is killed and its successor starts from ``config``, at rest with
        CYCLE_RESTARTED latched, as after an unanswered change: the cycle never runs, for
        longer than that, what the file does not say. A process that has already replaced
        it (the one that took the change died meanwhile) started from ``config``: it runs on.
        """
        taker = self._process
        self._config = config  # from now on, whatever happens, a new process starts from it
        try:
            answer = self.reconfigure(config)
        except CycleUnavailable as error:  # no process, or it has just been killed
            answer = ReconfigureAnswer(0, "failed", str(error))
        if answer.outcome != "accepted":
            reason = f"could not go back from a change that was not saved ({answer.detail})"
            self._kill(reason, taker)

    # -- the process ------------------------------------------------------------------------------

    def _why_unavailable(self) -> str:
        if self._stopping.is_set():
            return "the control cycle is stopped"
        if self._last_exit:
            return f"the control cycle process is not running ({self._last_exit})"
        return "the control cycle has not started"

    def _spawn(self, restarted_after: str | None) -> None:
        config = self._config
        args = CycleArgs(
            config=config,
            epoch=self.epoch,
            realtime=self._realtime,
            payload_requested=self._payload_requested,
            restarted_after=restarted_after,
            planner=self._planner.address if self._planner is not None else None,
        )
        conn, child_end = self._context.Pipe()
        process = self._context.Process(
            target=cycle_process.main,
            args=(child_end, self._block, args),
            name="control-cycle",
            daemon=True,
        )
        written = self._feed.written()
        process.start()
        child_end.close()  # the process holds the only other end: its exit closes the pipe
        try:
            started = self._await_start(process, conn, written)
        except BaseException:
            process.kill()
            process.join(STOP_TIMEOUT_S)
            conn.close()
            raise
        # A warning when the OS refused a step: then the cycle runs, with less protection.
        level = logging.WARNING if started.realtime.refused else logging.INFO
        log.log(level, "control cycle process %d running: %s", started.pid, started.realtime.line())
        with self._send_lock:
            self._process, self._conn, self._running = process, conn, True
            self._pid, self._granted = started.pid, started.realtime
        self.started_profile = config.profile

    def _await_start(self, process: BaseProcess, conn: Connection, written: int) -> Started:
        """Wait for ``Started`` and the first record after ``written``; RuntimeError if not."""
        deadline = time.monotonic() + START_TIMEOUT_S
        started: Started | None = None
        while started is None or self._feed.written() <= written:
            remaining = deadline - time.monotonic()
            if remaining <= 0 or self._stopping.is_set():
                raise RuntimeError(f"control cycle did not start within {START_TIMEOUT_S:g} s")
            ready = wait([conn, process.sentinel], min(remaining, PUMP_S))
            if conn in ready:
                try:
                    message = conn.recv()
                except EOFError:
                    process.join(STOP_TIMEOUT_S)
                    message = None
                match message:
                    case Started():
                        started = message
                    case StartFailed(reason=reason):
                        raise RuntimeError(f"control cycle failed to start: {reason}")
            if not process.is_alive():
                exit_text = describe_exit(process.exitcode)
                raise RuntimeError(f"control cycle process ended while starting ({exit_text})")
        return started

    def _kill(self, reason: str, process: BaseProcess | None = None) -> None:
        """Kill ``process`` (default: the current one) if it still runs."""
        process = process or self._process
        if process is not None and process.is_alive():
            log.error("control cycle process %s: %s: killed", process.pid, reason)
            self._kill_reason = reason
            process.kill()

    def _watch(self) -> None:
        while not self._stopping.is_set():
            process, conn = self._process, self._conn
            assert process is not None and conn is not None
            ready = wait([conn, process.sentinel], PUMP_S)
            self._feed.pump()
            if conn in ready:
                self._receive(process, conn)
            if self._stopping.is_set():
                return
            if not process.is_alive():
                if not self._replace(process, conn):
                    return
                continue
            now = time.monotonic()  # before the ring: see the module docstring
            newest_t = self._feed.newest_time()
            if newest_t is not None:
                silent_s = now - self.epoch - newest_t
                self._log_stall(now, silent_s)
                if silent_s > HANG_S:
                    self._kill(f"no cycle for {silent_s:.1f} s")

    def _log_stall(self, now: float, silent_s: float) -> None:
        """One line when the cycle stalls, one when it runs again (and for how long not)."""
        stalled = self.stalled(silent_s)
        if stalled and self._stalled_since is None:
            self._stalled_since = now - silent_s
            log.warning("control cycle stalled: no cycle for %.0f ms", silent_s * 1e3)
        elif not stalled and self._stalled_since is not None:
            lasted = now - silent_s - self._stalled_since
            self._stalled_since = None
            log.warning("control cycle runs again after %.0f ms without a cycle", lasted * 1e3)

    def _receive(self, process: BaseProcess, conn: Connection) -> None:
        while True:
            try:
                if not conn.poll():
                    return
                message = conn.recv()
            except (EOFError, OSError):
                process.join(1.0)  # its end closed: it is exiting (or must be made to)
                if process.is_alive():
                    self._kill("closed its command pipe")
                    process.join(STOP_TIMEOUT_S)
                return
            if isinstance(message, ReconfigureAnswer):
                pending = self._pending.get(message.request_id)
                if pending is not None:
                    config, answer = pending
                    if message.outcome == "accepted":
                        self._config = config  # before anyone hears of it: a restart uses it
                    answer.set_result(message)

    def _replace(self, process: BaseProcess, conn: Connection) -> bool:
        """A new process for the one that died; False when the restart budget is spent."""
        reason = self._kill_reason or describe_exit(process.exitcode)
        self._kill_reason = ""
        with self._send_lock:
            self._running = False
        conn.close()
        self._feed.pump()  # what it wrote before it died
        self._last_exit = reason
        for _config, answer in list(self._pending.values()):
            if not answer.done():
                answer.set_exception(CycleUnavailable(f"the control cycle process died ({reason})"))
        log.error(
            "control cycle process %s died (%s): the PLC's watchdog stops the drive",
            process.pid,
            reason,
        )
        while not self._stopping.is_set():
            now = time.monotonic()
            while self._restart_times and now - self._restart_times[0] > self._policy.window_s:
                self._restart_times.popleft()
            count = len(self._restart_times)
            if count >= self._policy.max_restarts:
                log.critical(
                    "control cycle not restarted: %d restarts within %g s already",
                    count,
                    self._policy.window_s,
                )
                return False
            backoff = self._policy.backoff_s
            if self._stopping.wait(backoff[min(count, len(backoff) - 1)]):
                return False
            self._restart_times.append(time.monotonic())
            try:
                self._spawn(restarted_after=reason)
            except (RuntimeError, OSError) as error:
                log.error("control cycle restart failed: %s", error)
                continue
            self._restarts += 1
            log.warning("control cycle restarted after its process died (%s)", reason)
            return True
        return False
