"""A site of many cranes on this host, as it runs: what each added crane costs, and its lateness.

    python bench/site_cost.py [--cranes 20] [--seconds 20] [--sims 1] [--read-with-write]

Runs a site of one crane, then one of ``--cranes`` cranes, each exactly as an integrator
runs it: one ``crane-gateway run --site SITE.toml`` process (its API, per crane a cycle
process, and the planner worker: the cycle's own for one crane, the site's shared one for
several) against one ``crane-sim`` process simulating every crane (``--crane
NAME=PROFILE@127.0.0.1:0``, each its own soft-PLC and Modbus server; at SCHED_FIFO below
the cycles, as the demo runs it), or ``--sims`` of them with the cranes dealt over them
(one event loop answers one request at a time: on a host of several cores a test rig
runs one per core), idle (a gateway's steady state between moves) for
``--seconds`` once every crane's link is up and the planner workers have warmed up. The
cranes alternate between the two-axis lab rig and the industrial example, so the figures
are not one geometry's.

Printed per run and process kind: CPU (% of one core, from /proc/PID/stat over the window)
and USS (private memory, /proc/PID/smaps_rollup: what a process alone holds, so sharing by
fork counts for nothing), summed over the kind's processes; then per added crane, (N-run -
1-run) / (N - 1), the 1-crane run being the baseline measured in the same run. Lateness:
every crane's cycle samples over the window (its telemetry, read after the window through
the site's API), the p99 over all and the worst crane's, and the slots missed. Targets
(issue 20): per added crane <= 3 % of a core and <= 50 MB on the gateway's side; lateness
p99 <= 2 ms and within 2x the single crane's; no missed slot; the N simulated plants
within half a core.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np
import tomlkit

# the same /proc readings as that bench (this script's folder is on sys.path when run)
from crane_cost import children, cpu_s, uss_mb

from gateway.demo.simulator import PLC_FIFO_PRIORITY

REPO = Path(__file__).resolve().parents[1]
PROFILES = [
    REPO / "plc_profiles" / "lab-rig-2axis-modbus.toml",
    REPO / "plc_profiles" / "industrial-example-modbus.toml",
]
SIM_LINE = re.compile(r"crane-sim: crane (\S+) Modbus TCP on 127\.0\.0\.1:(\d+)")
API_LINE = re.compile(r"API on (http://127\.0\.0\.1:\d+)/api/v1 ")
START_TIMEOUT_S = 300.0


def kind_of(pid: int) -> str:
    command = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    if "resource_tracker" in command:
        return "resource tracker"
    if "planner_worker" in command or "planner_service_worker" in command:
        return "planner worker"  # a cycle's own, or the site's shared one
    return "cycle"


@dataclass
class Usage:
    """Per process kind: CPU % of a core and USS MB, summed over its processes."""

    cpu: dict[str, float] = field(default_factory=dict)
    uss: dict[str, float] = field(default_factory=dict)
    lateness_p99_ms: float = 0.0
    worst_crane_p99_ms: float = 0.0
    missed_slots: int = 0
    start_s: float = 0.0


def processes(site: int, sims: list[int]) -> dict[str, list[int]]:
    kinds: dict[str, list[int]] = {"site (API) process": [site]}
    for child in children(site):
        kinds.setdefault(kind_of(child), []).append(child)
        for grandchild in children(child):
            kinds.setdefault(kind_of(grandchild), []).append(grandchild)
    kinds["soft-PLC (all cranes)"] = sims
    return kinds


def _lines(process: subprocess.Popen[str], pattern: re.Pattern[str], count: int) -> list[str]:
    """The first ``count`` matches of ``pattern`` on ``process``'s stdout, in order."""
    assert process.stdout is not None
    found: list[str] = []
    while len(found) < count:
        line = process.stdout.readline()
        if not line:
            raise RuntimeError(f"{process.args[:4]} ended before printing {pattern.pattern}")
        if pattern.search(line):
            found.append(line)
    return found


@contextlib.contextmanager
def started(argv: list[str], log: Path) -> Iterator[subprocess.Popen[str]]:
    with log.open("w") as errors:
        process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=errors, text=True)
        try:
            yield process
        finally:
            process.send_signal(signal.SIGTERM)
            try:
                process.wait(60)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


def write_site(
    folder: Path, names: list[str], ports: dict[str, int], read_with_write: bool
) -> Path:
    lines = []
    for k, name in enumerate(names):
        document = tomlkit.parse(PROFILES[k % len(PROFILES)].read_text(encoding="utf-8"))
        document["plc"]["modbus"]["port"] = ports[name]  # type: ignore[index]
        if read_with_write:
            document["plc"]["modbus"]["read_with_write"] = True  # type: ignore[index]
        (folder / f"{name}.toml").write_text(tomlkit.dumps(document), encoding="utf-8")
        lines.append(f'[cranes.{name}]\nprofile = "{name}.toml"\n')
    site = folder / "site.toml"
    site.write_text("".join(lines), encoding="utf-8")
    return site


def wait_ready(client: httpx.Client, n: int) -> None:
    """Every crane's cycle and link up; a fault latched at rest by a start-up stall reset."""
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        cranes = client.get("/api/v1/cranes").json()
        up = [c for c in cranes if c["cycle_alive"] and c["link"] == "connected"]
        for crane in up:
            if crane["fault"] and not crane["moving"]:
                client.post(f"{crane['api']}/reset", headers=AUTH)
        if len(up) == n and not any(c["fault"] for c in up):
            return
        time.sleep(0.5)
    raise RuntimeError(f"the site's {n} cranes were not all up within {START_TIMEOUT_S:g} s")


def wait_quiet(kinds: dict[str, list[int]]) -> None:
    """Until the planner workers' CPU time stands still (their imports are start-up)."""
    workers = kinds.get("planner worker", [])
    for _ in range(30):
        before = sum(cpu_s(pid) for pid in workers)
        time.sleep(1.0)
        if sum(cpu_s(pid) for pid in workers) - before < 0.01 * max(1, len(workers)):
            return


def window(client: httpx.Client, names: list[str], kinds: dict[str, list[int]], s: float) -> Usage:
    states = {name: client.get(f"/api/v1/cranes/{name}/state").json() for name in names}
    seqs = {name: client.get(f"/api/v1/cranes/{name}/telemetry?limit=1").json() for name in names}
    before = {pid: cpu_s(pid) for pids in kinds.values() for pid in pids}
    start = time.monotonic()
    time.sleep(s)
    wall = time.monotonic() - start
    usage = Usage()
    for kind, pids in kinds.items():
        usage.cpu[kind] = sum(cpu_s(pid) - before[pid] for pid in pids) / wall * 100
        usage.uss[kind] = sum(uss_mb(pid) for pid in pids)
    lateness: list[float] = []
    for name in names:
        since = seqs[name]["next_seq"]
        page = client.get(f"/api/v1/cranes/{name}/telemetry?since={since}&limit=3000").json()
        own = [sample["lateness_ms"] for sample in page["samples"]]
        usage.worst_crane_p99_ms = max(usage.worst_crane_p99_ms, float(np.percentile(own, 99)))
        lateness.extend(own)
        now = client.get(f"/api/v1/cranes/{name}/state").json()
        usage.missed_slots += now["cycle"]["missed_slots"] - states[name]["cycle"]["missed_slots"]
    usage.lateness_p99_ms = float(np.percentile(lateness, 99))
    return usage


TOKEN = "bench-site-cost-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def run(n: int, seconds: float, workdir: Path, sims: int, read_with_write: bool) -> Usage:
    folder = workdir / f"site-{n}"
    folder.mkdir()
    names = [f"crane-{k + 1:02d}" for k in range(n)]
    with contextlib.ExitStack() as stack:
        ports: dict[str, int] = {}
        sim_pids = []
        for group in range(min(sims, n)):
            mine = names[group::sims]
            sim_argv = [sys.executable, "-m", "sim_plant.cli"]
            for name in mine:
                profile = PROFILES[names.index(name) % len(PROFILES)]
                sim_argv += ["--crane", f"{name}={profile}@127.0.0.1:0"]
            sim = stack.enter_context(started(sim_argv, folder / f"sim-{group}.log"))
            # As the demo and the tests run the soft-PLC (gateway.demo.simulator): a PLC is
            # a machine of its own, so its answers must not wait behind the gateway's.
            with contextlib.suppress(OSError):
                os.sched_setscheduler(sim.pid, os.SCHED_FIFO, os.sched_param(PLC_FIFO_PRIORITY))
            for line in _lines(sim, SIM_LINE, len(mine)):
                found = SIM_LINE.search(line)
                assert found
                ports[found.group(1)] = int(found.group(2))
            sim_pids.append(sim.pid)
        site = write_site(folder, names, ports, read_with_write)
        gateway_argv = [sys.executable, "-m", "gateway.cli", "run", "--site", str(site)]
        gateway_argv += ["--api", "127.0.0.1:0", "--stop-api", "off", "--log-level", "warning"]
        os.environ["CRANE_GATEWAY_TOKEN"] = TOKEN
        begun = time.monotonic()
        with started(gateway_argv, folder / "gateway.log") as gateway:
            found = API_LINE.search(_lines(gateway, API_LINE, 1)[0])
            assert found
            with httpx.Client(base_url=found.group(1), timeout=30.0) as client:
                wait_ready(client, n)
                start_s = time.monotonic() - begun
                kinds = processes(gateway.pid, sim_pids)
                wait_quiet(kinds)
                usage = window(client, names, kinds, seconds)
                usage.start_s = start_s
                return usage
    raise AssertionError("unreachable")  # the with block returns


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cranes", type=int, default=20)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument(
        "--sims", type=int, default=1, help="crane-sim processes the cranes are dealt over"
    )
    parser.add_argument(
        "--read-with-write",
        action="store_true",
        help="every crane's map with read_with_write = true (FC23: one request per block)",
    )
    args = parser.parse_args()
    n = args.cranes
    with tempfile.TemporaryDirectory(prefix="site-cost-") as tmp:
        one = run(1, args.seconds, Path(tmp), args.sims, args.read_with_write)
        many = run(n, args.seconds, Path(tmp), args.sims, args.read_with_write)
    sims = f"{args.sims} crane-sim processes" if args.sims > 1 else "one crane-sim process"
    fc23 = ", read_with_write (FC23)" if args.read_with_write else ""
    print(
        f"idle site over Modbus ({sims}{fc23}), {args.seconds:g} s each run;"
        " CPU % of one core, USS MB"
    )
    print(
        f"{'process':<24} {'1: cpu':>8} {'1: uss':>8} {f'{n}: cpu':>8} {f'{n}: uss':>8}"
        f" {'per added: cpu':>15} {'uss':>7}"
    )
    for kind in many.cpu:
        cpu1, uss1 = one.cpu.get(kind, 0.0), one.uss.get(kind, 0.0)
        added_cpu = (many.cpu[kind] - cpu1) / (n - 1)
        added_uss = (many.uss[kind] - uss1) / (n - 1)
        print(
            f"{kind:<24} {cpu1:>8.2f} {uss1:>8.1f} {many.cpu[kind]:>8.2f}"
            f" {many.uss[kind]:>8.1f} {added_cpu:>15.2f} {added_uss:>7.1f}"
        )
    gateway = [k for k in many.cpu if not k.startswith("soft-PLC")]
    cpu = sum(many.cpu[k] - one.cpu.get(k, 0.0) for k in gateway) / (n - 1)
    uss = sum(many.uss[k] - one.uss.get(k, 0.0) for k in gateway) / (n - 1)
    sim = many.cpu["soft-PLC (all cranes)"]
    print(
        f"gateway per added crane: {cpu:.2f} % of a core (target <= 3), {uss:.1f} MB USS"
        f" (target <= 50); {n} simulated plants: {sim:.1f} % of a core (target <= 50)"
    )
    print(
        f"lateness p99: 1 crane {one.lateness_p99_ms:.3f} ms; {n} cranes "
        f"{many.lateness_p99_ms:.3f} ms, worst crane {many.worst_crane_p99_ms:.3f} ms "
        f"(target <= 2 and <= 2x); missed slots {one.missed_slots} / {many.missed_slots}; "
        f"start until all up: {one.start_s:.1f} s / {many.start_s:.1f} s"
    )


if __name__ == "__main__":
    main()
