"""The control cycle's own process: PLC link, supervisor and ControlLoop, and nothing else.

Started by ``CycleHost`` with multiprocessing's "spawn" context: a fresh interpreter that
shares no GIL, no heap and no locks with the API process, so nothing a request, a
telemetry stream, a solve job or a client does can take the interpreter from the cycle
(a 10 MB JSON body parsed by the API held it 434 ms while both were threads of one
process, and the PLC's watchdog tripped). It imports no web framework. What crosses:

- in, at the start and over the command pipe: the messages of ``channel``, read by a thread
  of their own (a message that arrives in pieces blocks that thread, never a cycle), each
  applied under the lock the cycle holds for one decision, so at a cycle boundary. A
  configuration arrives validated and planned by the gateway (``PlannedProfile``): it is
  unpickled in that thread and swapped in under the lock, never validated or planned here;
- out, every cycle: one fixed-size record in the shared block's ring and the metrics in
  the same block (``RecordSink``); no write that can block, so an API process that stalls
  loses at most the oldest records and the cycle never notices.

Transitions solved from the swing estimate (``transition_planner``) are linear programs of
tens of milliseconds: they run in a worker process of this one's (spawned, stepped aside
from its CPU and priority, scipy imported there and never here), asked and polled without
waiting; it ends with this process, or on its pipe's end of file when this one dies. On a
site of several cranes ``CycleArgs.planner`` names the site's shared planner service
instead (``planner_service``): this process then connects to it (``SharedPlanner``) and
starts no worker.

Real-time hygiene (``realtime``) is applied first, so every thread started here inherits
it, and ``gc.freeze`` once everything is built. A restarted process latches
CYCLE_RESTARTED before its first cycle: it starts at rest with run off, and a move needs a
reset and a fresh press (the buttons seen released first), like after any fault.

The process ends on ``Shutdown`` and on SIGTERM (safe outputs written, link closed). When
the gateway's API process dies (killed, crashed), the kernel closes its end of the command
pipe and the command thread reads end of file at once, whatever the cycle is doing: a
cycle that nobody supervises does not drive the crane on, but neither does it drop run
with the load swinging. It stops every moving axis with the anti-sway profile it uses for a
release (``Supervisor.lose_api``), latches API_LOST once they are at rest and then ends.
The pipe is the sign chosen because it needs no polling and cannot be mistaken: a changed
``getppid`` would be seen only when polled, and PR_SET_PDEATHSIG would kill the cycle
before it could stop anything. SIGINT is ignored: a Ctrl-C reaches the whole process
group, and the gateway stops its cycle in order.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import signal
import threading
from dataclasses import dataclass
from multiprocessing.connection import Connection

from gateway import logs
from gateway.codes import FaultCode
from gateway.control import realtime
from gateway.control.channel import (
    Command,
    CycleArgs,
    Reconfigure,
    ReconfigureAnswer,
    Report,
    Reset,
    SelectPayload,
    Settle,
    Shutdown,
    Started,
    StartFailed,
    Stop,
)
from gateway.control.cycle import ControlLoop
from gateway.control.cycle_record import CycleCounters, RecordLayout, RecordWriter
from gateway.control.from_profile import make_link, payload_from_plc, rope_full_scale
from gateway.control.io_image import IoSource, io_tags
from gateway.control.metrics import CycleMetrics
from gateway.control.shared_block import Block, metrics_view, ring_writer
from gateway.control.shared_planner import SharedPlanner
from gateway.control.supervisor import Supervisor
from gateway.control.telemetry import Sample
from gateway.control.transition_planner import ProcessPlanner
from gateway.plc.link import PlcLink

log = logging.getLogger(__name__)


class RecordSink:
    """What ControlLoop takes as its telemetry buffer: ``next_seq`` and ``append``.

    Each sample appended becomes one record with the status that goes with it (the
    supervisor's, the link's, the cycle's counters) and its time moved from "since this
    process's loop started" to "since the gateway started", so times run on across a
    restart.
    """

    def __init__(
        self, writer: RecordWriter, supervisor: Supervisor, link: PlcLink, io: IoSource
    ) -> None:
        self._writer = writer
        self._supervisor = supervisor
        self._link = link
        self._io = io
        self._loop: ControlLoop | None = None
        self._epoch = 0.0

    def follow(self, loop: ControlLoop, epoch: float) -> None:
        """Take the counters from ``loop``, whose times count from its start, not ``epoch``."""
        self._loop = loop
        self._epoch = epoch

    def next_seq(self) -> int:
        return self._writer.next_seq

    def append(self, sample: Sample) -> None:
        loop = self._loop
        assert loop is not None
        link = self._link
        self._writer.write(
            sample.t + loop.started_at - self._epoch,
            sample,
            self._supervisor.status,
            link.state,
            link.counters,
            CycleCounters(loop.cycles, loop.late_cycles, loop.missed_slots),
            self._io.values(link),
        )


@dataclass
class _Cycle:
    supervisor: Supervisor
    link: PlcLink
    loop: ControlLoop
    lock: threading.Lock


def _build(args: CycleArgs, block: Block) -> _Cycle:
    profile, plans = args.config.profile, args.config.plans
    planner = SharedPlanner(args.planner) if args.planner is not None else ProcessPlanner()
    supervisor = Supervisor(
        profile, rope_full_scale(profile), payload_from_plc(profile), plans, planner
    )
    if args.restarted_after is not None:
        supervisor.latch(FaultCode.CYCLE_RESTARTED, args.restarted_after)
    if args.payload_requested is not None:
        supervisor.request_payload(args.payload_requested)
    link = make_link(profile)
    lock = threading.Lock()
    tags = io_tags(profile)
    layout = RecordLayout(profile.axis_names, len(tags))
    writer = RecordWriter(ring_writer(block, layout), layout)
    sink = RecordSink(writer, supervisor, link, IoSource(tags))
    loop = ControlLoop(
        link,
        supervisor,
        lock,
        profile.control.cycle_s,
        sink,  # type: ignore[arg-type]  # has the two methods ControlLoop uses of a buffer
        CycleMetrics(metrics_view(block), axes=profile.axis_names),
        phase=args.realtime.phase,
    )
    sink.follow(loop, args.epoch)
    return _Cycle(supervisor, link, loop, lock)


class _Replies:
    """The process's end of the pipe for sending: the cycle and the command thread share it."""

    def __init__(self, conn: Connection) -> None:
        self._conn = conn
        self._lock = threading.Lock()

    def send(self, report: Report) -> None:
        # OSError: the gateway is gone; the command thread sees it too and stops the crane
        with self._lock, contextlib.suppress(OSError):
            self._conn.send(report)


def _reconfigure(cycle: _Cycle, command: Reconfigure) -> ReconfigureAnswer:
    profile, plans = command.config.profile, command.config.plans
    try:
        full_scale = rope_full_scale(profile)
        with cycle.lock:
            if cycle.supervisor.moving:
                return ReconfigureAnswer(command.request_id, "moving", "a move started")
            cycle.supervisor.reconfigure(profile, full_scale, plans)
    except Exception as error:  # checked by the gateway already: a bug, reported as such
        log.exception("reconfigure failed")
        return ReconfigureAnswer(command.request_id, "failed", f"{type(error).__name__}: {error}")
    return ReconfigureAnswer(command.request_id, "accepted")


def _serve_commands(
    conn: Connection, replies: _Replies, cycle: _Cycle, stop: threading.Event
) -> None:
    supervisor, lock = cycle.supervisor, cycle.lock
    while not stop.is_set():
        try:
            command: Command = conn.recv()
        except (EOFError, OSError):
            log.error("the gateway's API process is gone: stopping the crane, then the cycle")
            with lock:
                supervisor.lose_api()
            return
        match command:
            case Stop():
                with lock:
                    supervisor.request_stop()
            case Reset():
                with lock:
                    supervisor.request_reset()
            case Settle():
                with lock:
                    supervisor.request_settle(cycle.loop.clock.now() - cycle.loop.started_at)
            case SelectPayload(payload_id=payload_id):
                with lock:
                    supervisor.request_payload(payload_id)
            case Reconfigure():
                replies.send(_reconfigure(cycle, command))
            case Shutdown():
                break
    stop.set()


async def _run(
    conn: Connection, replies: _Replies, cycle: _Cycle, gc_freeze: bool, granted: tuple[str, str]
) -> None:
    stop = threading.Event()
    asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, stop.set)
    await cycle.link.start()
    commands = threading.Thread(
        target=_serve_commands, args=(conn, replies, cycle, stop), name="commands", daemon=True
    )
    commands.start()
    affinity, scheduler = granted
    frozen = realtime.freeze_heap(gc_freeze)
    report = realtime.RealtimeReport(affinity=affinity, scheduler=scheduler, gc=frozen)
    replies.send(Started(os.getpid(), report))
    try:
        await cycle.loop.run(stop)
    finally:
        await cycle.link.close()
        cycle.supervisor.planner.close()


def main(conn: Connection, block: Block, args: CycleArgs) -> None:
    """Process entry point: build the cycle from ``args`` and run it until told to stop."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    logs.configure_from_environment()  # as the gateway logs (a spawned process starts bare)
    affinity = realtime.pin(args.realtime.cpu)
    scheduler = realtime.prioritise(args.realtime.fifo_priority)
    replies = _Replies(conn)
    try:
        cycle = _build(args, block)
    except Exception as error:
        replies.send(StartFailed(f"{type(error).__name__}: {error}"))
        raise SystemExit(1) from None
    asyncio.run(_run(conn, replies, cycle, args.realtime.gc_freeze, (affinity, scheduler)))
