"""Control-cycle timing against the soft-PLC: under REST load, and isolated from the API.

    python bench/cycle.py [--scenario timing|isolation] [--cycles 10000] [--seconds 40]

``timing`` (default): for Modbus and OPC UA, with 0 and with 200 REST requests/s (a
separate load process on loopback, bounded in count and time), the gateway runs N cycles
at 20 ms against `crane-sim` in its own process while the soft-PLC operator presses and
releases the forward button every few seconds. Printed per run: cycle lateness
p50/p99/p99.9 and max, late cycles (overran into the next slot), the delay from a button
change in the simulator to the changed setpoint (1 ms recording), gateway CPU and RSS.
Targets (docs/DESIGN.md section 8): p99 < 1 ms and p99.9 < 3 ms over 10 000 cycles with the
REST load; a button change reaches the setpoint within 2 cycles.

``isolation`` (docs/DESIGN.md section 8, "Isolation"; under 3 minutes): one gateway against
crane-sim over Modbus, the same button presses, ``--seconds`` idle, then twice
``--seconds`` with 200 REST requests/s, 50 telemetry streams and an unauthenticated
10 MB PUT every second at once (bench/api_load.py, a process of its own): first from
any core, then kept off the cycle's core (see ``isolation``). Printed per window:
lateness p50/p99/p99.9/max, missed slots, overruns; what the load got; how long the API
process's interpreter was held at a time (a thread of it that wakes every millisecond).
Target: p99 within 1.5x of the idle window's, no slot missed.

Baseline in the same run: a bare 20 ms loop (the cycle's wait for each deadline, no I/O,
no work) in a process with the cycle's real-time settings (pinned to the last core,
SCHED_FIFO where permitted): what this machine allows a cycle at all.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing
import os
import resource
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np
import tomlkit

from gateway.api.app import create_app
from gateway.api.context import ApiContext
from gateway.api.server import ApiServer
from gateway.api.stream import MAX_CLIENTS, TelemetryStreams
from gateway.clock import MONOTONIC
from gateway.control.realtime import RealtimeConfig, pin, prioritise
from gateway.demo.runner import DemoRig, at_rest, clear_start_up_fault, wait_for
from gateway.demo.swing_report import load_recording
from gateway.service import GatewayService

CYCLE_S = 0.020
PRESS_PERIOD_S = 8.0
LOAD = Path(__file__).resolve().parent / "api_load.py"
TOKEN = "bench-token-0123456789abcdef"  # the big PUTs come without it
STREAMS = 50
WARM_UP_S = 3.0  # for the load's 50 streams to connect before the window opens
BARE_ISOLATION_CYCLES = 1500


def percentiles(values: np.ndarray) -> str:
    p50, p99, p999 = np.percentile(values, [50, 99, 99.9])
    return f"{p50:>7.3f} {p99:>8.3f} {p999:>8.3f} {values.max():>8.2f}"


async def _bare_waits(cycles: int) -> list[float]:
    lateness = []
    start = MONOTONIC.now()
    for k in range(1, cycles + 1):
        deadline = start + k * CYCLE_S
        await MONOTONIC.sleep_until(deadline)
        lateness.append((time.monotonic() - deadline) * 1e3)
    return lateness


def _bare_loop(conn: Connection, cycles: int) -> None:
    """Process entry point: the cycle's real-time settings, then the cycle's own wait for
    each deadline (the timer fd on an event loop), no work."""
    config = RealtimeConfig()
    granted = f"{pin(config.cpu)}, {prioritise(config.fifo_priority)}"
    conn.send((granted, asyncio.run(_bare_waits(cycles))))


def bare_loop(cycles: int) -> tuple[str, np.ndarray]:
    """What the bare loop was granted, and how late each of its cycles woke (ms)."""
    context = multiprocessing.get_context("spawn")
    receiver, sender = context.Pipe(duplex=False)
    process = context.Process(target=_bare_loop, args=(sender, cycles))
    process.start()
    sender.close()
    granted, lateness = receiver.recv()
    process.join(10)
    return granted, np.array(lateness)


def fine_recording(profile: Path) -> None:
    document = tomlkit.parse(profile.read_text(encoding="utf-8"))
    document.setdefault("simulator", {})["record_period_s"] = 0.001  # type: ignore[index]
    profile.write_text(tomlkit.dumps(document), encoding="utf-8")


def button_delays_ms(record: Path) -> np.ndarray:
    """Sim time from each forward press to the first non-zero setpoint (1 ms rows)."""
    rec = load_recording(record)
    t, forward, setpoint = rec["t_s"], rec["forward"], np.abs(rec["setpoint_hz"])
    delays = []
    for i in np.nonzero((forward[1:] > 0.5) & (forward[:-1] < 0.5))[0] + 1:
        after = np.nonzero(setpoint[i:] > 0)[0]
        if len(after):
            delays.append((t[i + after[0]] - t[i]) * 1e3)
    return np.array(delays)


def cycle_pid(service: GatewayService) -> int:
    pid = service.snapshot().process.pid
    assert pid is not None, "no cycle process runs"
    return pid


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def peak_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return 0.0


@contextmanager
def serving(service: GatewayService, workdir: Path, streams: int) -> Iterator[ApiServer]:
    """The gateway's REST API on loopback, served from a thread as `crane-gateway run` does.

    Its telemetry stream limit is ``streams`` (the app's is MAX_CLIENTS, 8), so that the
    isolation target's 50 streams can all be real.
    """
    app = create_app(service, TOKEN, workdir)
    api: ApiContext = app.state.api
    api.streams = TelemetryStreams(service.telemetry, max_clients=streams)
    server = ApiServer(app, "127.0.0.1", 0)
    thread = threading.Thread(target=asyncio.run, args=(server.serve(),))
    thread.start()
    try:
        wait_for(lambda: server.server.started, 10, "uvicorn to start")
        yield server
    finally:
        server.request_exit()
        thread.join(10)


def start_load(url: str, seconds: float, *options: str) -> subprocess.Popen[str]:
    argv = [sys.executable, str(LOAD), url, "--seconds", str(seconds), *options]
    return subprocess.Popen(argv, stdout=subprocess.PIPE, text=True)


def load_result(load: subprocess.Popen[str]) -> dict[str, object]:
    out, _ = load.communicate(timeout=60)
    result: dict[str, object] = json.loads(out)
    return result


@dataclass
class Window:
    lateness: np.ndarray
    missed_slots: int
    late_cycles: int


class Operator:
    """Presses and releases the soft-PLC's forward button every PRESS_PERIOD_S / 2."""

    def __init__(self, rig: DemoRig) -> None:
        self._rig = rig
        self._next = time.monotonic() + 1.0
        self._pressed = False

    def act(self) -> None:
        if time.monotonic() >= self._next:
            self._rig.sim.operate("release_forward" if self._pressed else "press_forward")
            self._pressed = not self._pressed
            self._next += PRESS_PERIOD_S / 2

    def release(self) -> None:
        self._rig.sim.operate("release_forward")
        self._pressed = False


def window(rig: DemoRig, operator: Operator, seconds: float) -> Window:
    """The cycles of the next ``seconds``: lateness from telemetry, counters' change."""
    service = rig.service
    before = service.snapshot()
    seq = service.telemetry.next_seq()
    lateness: list[float] = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        samples = service.telemetry.since(seq, limit=100_000)
        if samples:
            lateness.extend(s.lateness_ms for s in samples)
            seq = samples[-1].seq + 1
        operator.act()
        time.sleep(0.2)
    after = service.snapshot()
    lateness.extend(s.lateness_ms for s in service.telemetry.since(seq, limit=100_000))
    return Window(
        np.array(lateness),
        after.cycle.missed_slots - before.cycle.missed_slots,
        after.cycle.late_cycles - before.cycle.late_cycles,
    )


class GilTicker:
    """A thread of this (the API's) process waking every ms: the longest it had to wait."""

    def __init__(self) -> None:
        self.longest_s = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        last = time.perf_counter()
        while not self._stop.wait(0.001):
            now = time.perf_counter()
            self.longest_s = max(self.longest_s, now - last)
            last = now

    def __enter__(self) -> GilTicker:
        self._thread.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self._stop.set()
        self._thread.join(5)


def bench_rig(protocol: str, workdir: Path) -> DemoRig:
    rig = DemoRig(protocol, workdir)  # type: ignore[arg-type]
    fine_recording(rig.profile)
    return rig


def timing_run(protocol: str, load_rps: float, cycles: int) -> dict[str, object]:
    workdir = Path(tempfile.mkdtemp(prefix=f"bench-cycle-{protocol}-"))
    rig = bench_rig(protocol, workdir)
    with rig, serving(rig.service, workdir, streams=MAX_CLIENTS) as server:
        wait_for(lambda: at_rest(rig.service), 20, "gateway idle")
        clear_start_up_fault(rig.service)
        pid = cycle_pid(rig.service)
        seconds = cycles * CYCLE_S
        load = None
        if load_rps:
            reads_only = ("--rate", str(load_rps), "--streams", "0", "--big-mb", "0")
            load = start_load(server.url, seconds, *reads_only)
        cpu0, child0, wall0 = time.process_time(), cpu_s(pid), time.monotonic()
        operator = Operator(rig)
        result = window(rig, operator, seconds)
        wall = time.monotonic() - wall0
        cpu = (time.process_time() - cpu0 + cpu_s(pid) - child0) / wall
        rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 + peak_rss_mb(pid)
        sent = ""
        if load is not None:
            got = load_result(load)
            sent = f"{got['reads_per_s']:.0f} req/s, {got['reads_failed']} failed"
        operator.release()
    return {
        "lateness": result.lateness,
        "late": result.late_cycles,
        "delays": button_delays_ms(rig.record),
        "cpu": cpu,
        "rss": rss_mb,
        "load": sent,
    }


def timing(cycles: int, protocols: list[str]) -> bool:
    print(f"{cycles} cycles of {CYCLE_S * 1e3:g} ms per run; lateness in ms\n")
    header = (
        f"{'run':<28} {'p50':>7} {'p99':>8} {'p99.9':>8} {'max':>8} {'late':>5} "
        f"{'button->setpoint ms (max)':>26} {'CPU':>5} {'RSS MB':>7}"
    )
    print(header)
    granted, bare = bare_loop(min(cycles, 3000))
    late_bare = int(np.sum(bare > CYCLE_S * 1e3))
    print(f"{'baseline: bare deadline waits':<28} {percentiles(bare)} {late_bare:>5}   ({granted})")
    met = True
    for protocol in protocols:
        for rps in (0.0, 200.0):
            result = timing_run(protocol, rps, cycles)
            lat = result["lateness"]
            assert isinstance(lat, np.ndarray)
            delays = result["delays"]
            assert isinstance(delays, np.ndarray)
            delay = f"{np.median(delays):.1f} ({delays.max():.1f})" if len(delays) else "n/a"
            label = f"{protocol}, {'200 req/s' if rps else 'no'} REST load"
            print(
                f"{label:<28} {percentiles(lat)} {result['late']:>5} {delay:>26} "
                f"{result['cpu'] * 100:>4.0f}% {result['rss']:>7.0f}"  # type: ignore[operator]
                + (f"   load: {result['load']}" if result["load"] else "")
            )
            p99, p999 = np.percentile(lat, [99, 99.9])
            within = len(delays) > 0 and delays.max() <= 2 * CYCLE_S * 1e3
            met = met and p99 < 1.0 and p999 < 3.0 and within
    print(
        f"\ntarget p99 < 1 ms, p99.9 < 3 ms, button -> setpoint <= 2 cycles: "
        f"{'MET' if met else 'NOT MET'}"
    )
    return met


def cycle_cpu() -> int:
    """The CPU the cycle process pins itself to with the default RealtimeConfig."""
    cpu = RealtimeConfig().cpu
    return max(os.sched_getaffinity(0)) if cpu == "last" else int(cpu or 0)


def loaded_window(
    rig: DemoRig, operator: Operator, url: str, seconds: float, cpus: set[int] | None
) -> tuple[Window, dict[str, object], float]:
    """A window under the isolation load (its process on ``cpus``, None: anywhere); what
    the load got; the longest this process's interpreter was held meanwhile (s)."""
    load = start_load(url, seconds + WARM_UP_S + 1.0)
    if cpus is not None:
        os.sched_setaffinity(load.pid, cpus)
    with GilTicker() as ticker:
        time.sleep(WARM_UP_S)
        result = window(rig, operator, seconds)
    return result, load_result(load), ticker.longest_s


def describe_load(got: dict[str, object], held_s: float) -> str:
    return (
        f"{got.get('reads_per_s', 0):.0f} req/s served of 200 offered "
        f"({got.get('reads_failed')} failed); {got.get('streams_200', 0)} of {STREAMS} "
        f"streams open, {got.get('stream_events', 0)} samples streamed; "
        f"{got.get('big_puts')} 10 MB PUTs answered {got.get('big_put_codes')}, slowest "
        f"{got.get('big_put_max_s', 0):.2f} s; API interpreter held up to "
        f"{held_s * 1e3:.0f} ms at a time"
    )


def isolation(seconds: float) -> bool:
    """Idle, then the load from any core, then the load kept off the cycle's core.

    On loopback the kernel processes what a client sends on the client's own core: a
    10 MB upload from a load process that the OS puts on the cycle's core delays the
    cycle's wake-up by 2-4 ms there, once per upload (measured: p99 0.7 -> 3.6 ms, with
    NET_RX softirqs on that core tripled). In the field the clients are other machines,
    so the target is judged with the load process kept off the cycle's core; the window
    with the load anywhere is printed too.
    """
    print(
        f"isolation: {seconds:g} s per window; load: 200 REST req/s offered, {STREAMS} "
        f"telemetry streams, a 10 MB unauthenticated PUT every second; lateness in ms\n"
    )
    columns = ("p50", 7), ("p99", 8), ("p99.9", 8), ("max", 8), ("missed", 6), ("late", 5)
    print(f"{'run':<40} {'cycles':>6} " + " ".join(f"{name:>{width}}" for name, width in columns))
    granted, bare = bare_loop(BARE_ISOLATION_CYCLES)
    missed_bare = int(np.sum(bare > CYCLE_S * 1e3))
    label = "baseline: bare deadline waits"
    print(f"{label:<40} {len(bare):>6} {percentiles(bare)} {missed_bare:>6}       ({granted})")
    others = os.sched_getaffinity(0) - {cycle_cpu()}
    workdir = Path(tempfile.mkdtemp(prefix="bench-isolation-"))
    rig = bench_rig("modbus", workdir)
    with rig, serving(rig.service, workdir, streams=STREAMS + 8) as server:
        wait_for(lambda: at_rest(rig.service), 20, "gateway idle")
        clear_start_up_fault(rig.service)
        realtime = rig.service.snapshot().process.realtime
        operator = Operator(rig)
        runs = [("gateway, API idle", window(rig, operator, seconds), "")]
        for label, cpus in (
            ("gateway, load from any core", None),
            (f"gateway, load on cpu {','.join(map(str, sorted(others)))}", others or None),
        ):
            result, got, held_s = loaded_window(rig, operator, server.url, seconds, cpus)
            runs.append((label, result, describe_load(got, held_s)))
        operator.release()
    for label, result, _load in runs:
        print(
            f"{label:<40} {len(result.lateness):>6} {percentiles(result.lateness)} "
            f"{result.missed_slots:>6} {result.late_cycles:>5}"
        )
    print(f"\ncycle process: {realtime.line() if realtime else 'not running'}")
    for label, _result, load in runs[1:]:
        print(f"{label}: {load}")
    idle, judged = runs[0][1], runs[-1][1]
    idle_p99 = float(np.percentile(idle.lateness, 99))
    loaded_p99 = float(np.percentile(judged.lateness, 99))
    met = loaded_p99 <= 1.5 * idle_p99 and judged.missed_slots == 0
    print(
        f"\ntarget (load off the cycle's core): p99 within 1.5x of idle ({loaded_p99:.3f} "
        f"vs {idle_p99:.3f} ms: {loaded_p99 / idle_p99:.2f}x), no slot missed "
        f"({judged.missed_slots}): {'MET' if met else 'NOT MET'}"
    )
    return met


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", choices=("timing", "isolation"), default="timing")
    parser.add_argument("--cycles", type=int, default=10_000, help="timing: cycles per run")
    parser.add_argument("--protocols", default="modbus,opcua", help="timing: which links")
    parser.add_argument("--seconds", type=float, default=30.0, help="isolation: per window")
    args = parser.parse_args()
    if args.scenario == "isolation":
        met = isolation(args.seconds)
    else:
        met = timing(args.cycles, args.protocols.split(","))
    return 0 if met else 1


if __name__ == "__main__":
    raise SystemExit(main())
