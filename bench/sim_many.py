"""What each simulated crane costs when one `crane-sim` process simulates many.

    python bench/sim_many.py [--cranes 20] [--seconds 20]

Runs one `crane-sim --crane ...` process with 1 crane, then one with ``--cranes`` cranes
(one process, one event loop: `sim_plant.fleet`), alternating the two-axis lab rig and the
industrial example (copies of the bundled profiles in a temporary folder; each crane's
Modbus server on a free port of 127.0.0.1). This process plays an idle gateway against
every crane: every 20 ms it sends what a gateway's cycle sends over the crane's map
(`gateway.plc.modbus_requests`: the input reads and the output writes, heartbeat moving,
run off), over raw Modbus TCP frames so that the poller stays cheap beside the measured
process. The cranes are at rest: trolley and bridge still, rope fixed. The sim runs at
SCHED_FIFO where the OS permits, as `gateway.demo.simulator.SimulatorProcess` starts it
for the demo and the HIL tests (a PLC answers on time however busy its host is).

Printed per run: the sim process's CPU (% of one core, from /proc/PID/stat over the
window) and USS (private memory, /proc/PID/smaps_rollup), the gateway's round trip p99 and
the requests that failed, each crane's tick stalls as crane-sim reports them when it
stops (episodes of its ticks running more than 5 ms behind the wall clock, summed over
the cranes, and the worst one), the poller's own CPU and the load average (the host is
shared: a busy one delays both). Then the cost of each added simulated crane, (N-crane
run - 1-crane run) / (N - 1), against issue 20's target: the 20 plants of a bench within
half a core, so 2.5 % of a core per crane. The 1-crane run is the baseline in the same
run.
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import contextlib
import os
import re
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

# the same /proc readings as that bench (this script's folder is on sys.path when run)
from crane_cost import cpu_s, uss_mb

from gateway.demo.simulator import PLC_FIFO_PRIORITY
from gateway.plc.maps import ModbusMap
from gateway.plc.modbus_requests import Request, input_reads, output_writes
from gateway.profiles import load_profile

REPO = Path(__file__).resolve().parents[1]
PROFILES = [
    REPO / "plc_profiles" / "lab-rig-2axis-modbus.toml",
    REPO / "plc_profiles" / "industrial-example-modbus.toml",
]
CYCLE_S = 0.020
WARM_UP_S = 2.0
TARGET_PLANTS, TARGET_CORE_PERCENT = 20, 50.0
_ANNOUNCED = re.compile(r"^crane-sim: crane (\S+) Modbus TCP on \S+:(\d+)$")
_STOPPED = re.compile(r"^crane-sim: crane (\S+) \w+ at t = \S+ s, (\d+) stalls, worst (\S+) ms$")
_MBAP = struct.Struct(">HHHB")


@dataclass
class Crane:
    """One simulated crane as the poller sees it."""

    name: str
    port: int
    modbus_map: ModbusMap


@dataclass
class Run:
    cranes: int
    cpu_percent: float = 0.0
    uss_mb: float = 0.0
    round_trips_ms: list[float] = field(default_factory=list)
    failed: int = 0
    stalls: int = 0
    worst_stall_ms: float = 0.0
    poller_cpu_percent: float = 0.0
    load_average: float = 0.0
    fifo: bool = False


def _frame(tid: int, unit: int, request: Request, heartbeat: int) -> bytes:
    """The MBAP frame of ``request``: FC3 for a read, FC16 for a write (holding registers:
    both bundled maps keep every block there)."""
    assert request.table == "holding", "the bench speaks holding registers only"
    if request.what.startswith("read"):
        pdu = struct.pack(">BHH", 3, request.start, request.count)
    else:
        values = collections.defaultdict(int, heartbeat=heartbeat)
        words = request.encode(values, "high_first")
        pdu = struct.pack(">BHHB", 16, request.start, len(words), 2 * len(words))
        pdu += struct.pack(f">{len(words)}H", *words)
    return _MBAP.pack(tid, 0, len(pdu) + 1, unit) + pdu


async def _gateway(crane: Crane, stop_at: float, start_at: float, run: Run) -> None:
    """One crane's idle gateway: its cycle's requests every CYCLE_S until ``stop_at``;
    round trips counted from ``start_at`` (after the warm-up)."""
    reader, writer = await asyncio.open_connection("127.0.0.1", crane.port)
    requests = input_reads(crane.modbus_map) + output_writes(crane.modbus_map)
    loop = asyncio.get_running_loop()
    unit, tid, heartbeat, n = crane.modbus_map.unit_id, 0, 0, 0
    begin = loop.time()
    try:
        while (now := loop.time()) < stop_at:
            heartbeat = (heartbeat + 1) & 0xFFFF
            sent = now
            for request in requests:
                tid = (tid + 1) & 0xFFFF
                writer.write(_frame(tid, unit, request, heartbeat))
                header = await reader.readexactly(_MBAP.size)
                answer = await reader.readexactly(_MBAP.unpack(header)[2] - 1)
                if answer[0] & 0x80 and now >= start_at:
                    run.failed += 1
            if now >= start_at:
                run.round_trips_ms.append((loop.time() - sent) * 1e3)
            n += 1
            await asyncio.sleep(max(0.0, begin + n * CYCLE_S - loop.time()))
    finally:
        writer.close()


async def _poll(cranes: list[Crane], pid: int, seconds: float, run: Run) -> None:
    loop = asyncio.get_running_loop()
    start_at = loop.time() + WARM_UP_S
    stop_at = start_at + seconds
    gateways = asyncio.gather(*(_gateway(c, stop_at, start_at, run) for c in cranes))
    await asyncio.sleep(WARM_UP_S)
    before, own, wall = cpu_s(pid), cpu_s(os.getpid()), time.monotonic()
    await asyncio.sleep(seconds)
    wall = time.monotonic() - wall
    run.cpu_percent = (cpu_s(pid) - before) / wall * 100
    run.poller_cpu_percent = (cpu_s(os.getpid()) - own) / wall * 100
    run.load_average = os.getloadavg()[0]
    run.uss_mb = uss_mb(pid)
    await gateways


def measure(n: int, seconds: float, workdir: Path) -> Run:
    argv = [sys.executable, "-m", "sim_plant.cli", "--log-level", "warning"]
    maps: dict[str, ModbusMap] = {}
    for k in range(n):
        source = PROFILES[k % len(PROFILES)]
        copy = workdir / f"{n}-{k}-{source.name}"  # never the shipped file itself
        shutil.copyfile(source, copy)
        name = f"crane{k + 1:02d}"
        plc = load_profile(copy).plc
        assert plc is not None and plc.modbus is not None
        maps[name] = plc.modbus
        argv += ["--crane", f"{name}={copy}@127.0.0.1:0"]
    process = subprocess.Popen(argv, stdout=subprocess.PIPE, text=True, cwd=REPO)
    assert process.stdout is not None
    run = Run(n)
    with contextlib.suppress(OSError):  # without the right: at normal priority
        os.sched_setscheduler(process.pid, os.SCHED_FIFO, os.sched_param(PLC_FIFO_PRIORITY))
        run.fifo = True
    try:
        cranes: list[Crane] = []
        while len(cranes) < n:
            line = process.stdout.readline()
            if not line:
                raise RuntimeError(f"crane-sim exited with status {process.wait()}")
            match = _ANNOUNCED.match(line.strip())
            if match:
                cranes.append(Crane(match[1], int(match[2]), maps[match[1]]))
        asyncio.run(_poll(cranes, process.pid, seconds, run))
    finally:
        process.send_signal(signal.SIGTERM)
        remaining, _ = process.communicate(timeout=20)
    for line in remaining.splitlines():
        match = _STOPPED.match(line.strip())
        if match:
            run.stalls += int(match[2])
            run.worst_stall_ms = max(run.worst_stall_ms, float(match[3]))
    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cranes", type=int, default=20)
    parser.add_argument("--seconds", type=float, default=20.0)
    args = parser.parse_args()
    n = args.cranes
    with tempfile.TemporaryDirectory(prefix="sim-many-") as tmp:
        one = measure(1, args.seconds, Path(tmp))
        many = measure(n, args.seconds, Path(tmp))
    print(f"idle simulated cranes over Modbus, polled every {CYCLE_S * 1e3:g} ms, ", end="")
    print(f"{args.seconds:g} s each run; CPU % of one core, USS MB")
    print(
        f"{'run':<12} {'cpu':>7} {'uss':>7} {'rtt p99 ms':>11} {'failed':>7} {'stalls':>7}"
        f" {'worst ms':>9} {'poller cpu':>11} {'load':>5} {'fifo':>5}"
    )
    for run in (one, many):
        p99 = float(np.percentile(run.round_trips_ms, 99))
        print(
            f"{f'{run.cranes} crane(s)':<12} {run.cpu_percent:>7.2f} {run.uss_mb:>7.1f}"
            f" {p99:>11.2f} {run.failed:>7} {run.stalls:>7} {run.worst_stall_ms:>9.1f}"
            f" {run.poller_cpu_percent:>11.1f} {run.load_average:>5.2f} {run.fifo!s:>5}"
        )
    cpu = (many.cpu_percent - one.cpu_percent) / (n - 1)
    uss = (many.uss_mb - one.uss_mb) / (n - 1)
    whole = one.cpu_percent + (TARGET_PLANTS - 1) * cpu
    verdict = "met" if whole <= TARGET_CORE_PERCENT else "NOT MET"
    print(f"per added simulated crane: {cpu:.2f} % of a core, {uss:.1f} MB USS")
    print(
        f"{TARGET_PLANTS} plants in one process: {whole:.1f} % of a core "
        f"(target <= {TARGET_CORE_PERCENT:g}): {verdict}"
    )


if __name__ == "__main__":
    main()
