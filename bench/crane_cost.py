"""What each added crane costs the host: CPU and memory (USS) per process, and its lateness.

    python bench/crane_cost.py [--cranes 4] [--seconds 20]

Runs one crane, then ``--cranes`` cranes side by side, each a real gateway service (its
cycle process and the cycle's planner worker) against a soft-PLC process of its own over
Modbus on loopback, idle (a gateway's steady state between moves) for ``--seconds``. The
cranes alternate between the two-axis lab rig and the industrial example, so the figures
are not one geometry's. The services share this process, as the cranes of a site share
its API process. Printed per run: each process kind's CPU (% of one core, from
/proc/PID/stat over the window) and USS (private memory, /proc/PID/smaps_rollup: what the
process alone holds, so sharing by fork counts for nothing), summed over the cranes; the
cycle lateness p99 over every crane's samples and the worst crane's; then the cost of each
added crane: (N-crane run - 1-crane run) / (N - 1). The 1-crane run is the baseline in the
same run. Targets (issue 20): per added crane at most 3 % of a core and 50 MB on the
gateway's side, lateness p99 at most 2 ms and within 2x the single crane's.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from gateway.demo.runner import DemoRig

REPO = Path(__file__).resolve().parents[1]
# a bundled rig by name, or a profile (copied: the rig points its copy's map at its soft-PLC)
CRANES: list[str | Path] = [
    "lab-rig-2axis",
    REPO / "plc_profiles" / "industrial-example-modbus.toml",
]
TICK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of ``pid`` so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def uss_mb(pid: int) -> float:
    """Private memory of ``pid`` (clean + dirty), MB."""
    total_kb = 0
    for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
        if line.startswith(("Private_Clean:", "Private_Dirty:")):
            total_kb += int(line.split()[1])
    return total_kb / 1024


def children(pid: int) -> list[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(p) for p in path.read_text().split()] if path.exists() else []


@dataclass
class Usage:
    """Per process kind: CPU % of a core and USS MB, summed over the cranes."""

    cpu: dict[str, float] = field(default_factory=dict)
    uss: dict[str, float] = field(default_factory=dict)
    lateness_p99_ms: float = 0.0
    worst_crane_p99_ms: float = 0.0
    missed_slots: int = 0


def processes(rigs: list[DemoRig]) -> dict[str, list[int]]:
    kinds: dict[str, list[int]] = {"API (this process)": [os.getpid()]}
    for rig in rigs:
        cycle = rig.service.snapshot().process.pid
        assert cycle is not None
        kinds.setdefault("cycle", []).append(cycle)
        kinds.setdefault("planner worker", []).extend(children(cycle))
        assert rig.sim.process is not None
        kinds.setdefault("soft-PLC", []).append(rig.sim.process.pid)
    return kinds


def measure(rigs: list[DemoRig], seconds: float) -> Usage:
    kinds = processes(rigs)
    seqs = [rig.service.telemetry.next_seq() for rig in rigs]
    missed = [rig.service.snapshot().cycle.missed_slots for rig in rigs]
    before = {pid: cpu_s(pid) for pids in kinds.values() for pid in pids}
    start = time.monotonic()
    time.sleep(seconds)
    wall = time.monotonic() - start
    usage = Usage()
    for kind, pids in kinds.items():
        usage.cpu[kind] = sum(cpu_s(pid) - before[pid] for pid in pids) / wall * 100
        usage.uss[kind] = sum(uss_mb(pid) for pid in pids)
    lateness = []
    for rig, seq, missed_before in zip(rigs, seqs, missed, strict=True):
        own = [s.lateness_ms for s in rig.service.telemetry.since(seq, limit=1_000_000)]
        usage.worst_crane_p99_ms = max(usage.worst_crane_p99_ms, float(np.percentile(own, 99)))
        lateness.extend(own)
        usage.missed_slots += rig.service.snapshot().cycle.missed_slots - missed_before
    usage.lateness_p99_ms = float(np.percentile(lateness, 99))
    return usage


def linked(rig: DemoRig) -> bool:
    return rig.service.snapshot().link.state == "connected"


def warmed_up(rigs: list[DemoRig], timeout_s: float = 60.0) -> None:
    """Wait until every planner worker has finished its warm-up (scipy's import, one LP:
    about a second of CPU each, longer with several on a loaded host) and blocks for a
    request, so the window measures the idle steady state, not a start-up's tail: its CPU
    time stands still for a second."""
    workers = processes(rigs)["planner worker"]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        before = [cpu_s(pid) for pid in workers]
        time.sleep(1.0)
        if all(cpu_s(pid) == spent for pid, spent in zip(workers, before, strict=True)):
            return
    raise RuntimeError(f"the planner workers still busy after {timeout_s:g} s")


def run(n: int, seconds: float, workdir: Path) -> Usage:
    # imported here, not at the top: each cycle process is spawned and imports this main
    # module again, and the gateway's service and API with it would be memory the cycle
    # of `crane-gateway run` does not carry (its main module, gateway.cli, imports no
    # command until it runs one)
    from gateway.demo.runner import DemoRig, clear_start_up_fault, wait_for

    with contextlib.ExitStack() as stack:
        rigs = []
        for k in range(n):
            where = workdir / f"{n}-{k}"
            where.mkdir()
            crane = CRANES[k % len(CRANES)]
            if isinstance(crane, Path):
                copy = where / crane.name
                shutil.copyfile(crane, copy)
                rig = DemoRig("modbus", where, profile=copy)
            else:
                rig = DemoRig("modbus", where, rig=crane)
            stack.enter_context(rig)
            rigs.append(rig)
        for rig in rigs:
            wait_for(functools.partial(linked, rig), 30, "the PLC link")
            clear_start_up_fault(rig.service)
        warmed_up(rigs)
        return measure(rigs, seconds)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cranes", type=int, default=4)
    parser.add_argument("--seconds", type=float, default=20.0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="crane-cost-") as tmp:
        one = run(1, args.seconds, Path(tmp))
        many = run(args.cranes, args.seconds, Path(tmp))
    n = args.cranes
    print(f"idle cranes over Modbus, {args.seconds:g} s each run; CPU % of one core, USS MB")
    print(
        f"{'process':<22} {'1: cpu':>8} {'1: uss':>8} {f'{n}: cpu':>8} {f'{n}: uss':>8}"
        f" {'per added: cpu':>15} {'uss':>7}"
    )
    for kind in one.cpu:
        added_cpu = (many.cpu[kind] - one.cpu[kind]) / (n - 1)
        added_uss = (many.uss[kind] - one.uss[kind]) / (n - 1)
        print(
            f"{kind:<22} {one.cpu[kind]:>8.2f} {one.uss[kind]:>8.1f} {many.cpu[kind]:>8.2f}"
            f" {many.uss[kind]:>8.1f} {added_cpu:>15.2f} {added_uss:>7.1f}"
        )
    gateway = [k for k in one.cpu if k != "soft-PLC"]
    cpu = sum(many.cpu[k] - one.cpu[k] for k in gateway) / (n - 1)
    uss = sum(many.uss[k] - one.uss[k] for k in gateway) / (n - 1)
    print(
        f"gateway per added crane: {cpu:.2f} % of a core (target <= 3), {uss:.1f} MB USS"
        " (target <= 50)"
    )
    print(
        f"lateness p99: 1 crane {one.lateness_p99_ms:.3f} ms; {n} cranes "
        f"{many.lateness_p99_ms:.3f} ms, worst crane {many.worst_crane_p99_ms:.3f} ms "
        f"(target <= 2 and <= 2x); missed slots {one.missed_slots} / {many.missed_slots}"
    )


if __name__ == "__main__":
    main()
