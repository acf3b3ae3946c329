"""What a transition solved from the present state costs, and what the worker process weighs.

The cycle asks the planner (``gateway.control.transition_planner``) for three kinds of
plan: the method's shape plus a correction (1 deg of swing present at a start), a
minimum-time plan from the state (a braking method's transition taken over mid-way), and a
settle move at rest (both directions, inside the travel window). For each, on the lab rig
and the warehouse crane, this prints the planner's solve time (median and worst of
``--repeat``) and LPs, against the baseline in the same run: the exact minimum-time search
refined on the nonlinear model, as the offline tables are solved. Then the worker
process's memory (PSS, from /proc) after it has answered, against a bare interpreter's.

Then the site's shared planner (``planner_service``): for each N of ``--queued``, N
cycles' clients (``SharedPlanner``, one connection each, as N cranes) submit one request
each at the same moment, and the answer latency from submit to poll is printed (the
first, the median and the last of the N): how far behind a burst from N cranes the last
crane's answer comes, against the lead the cycle asks it for (``sway_cancel``); beside it
the last answer of the same burst to N workers of their own (``ProcessPlanner``, as N
one-crane gateways), which solve in parallel on as many cores as the host has.

    python bench/transition_planner.py [--repeat 5] [--queued 1 5 10 20]
"""

from __future__ import annotations

import argparse
import math
import statistics
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from gateway.control import sway_cancel
from gateway.control.planner_service import PlannerService
from gateway.control.shared_planner import SharedPlanner
from gateway.control.transition_planner import (
    PlanRequest,
    ProcessPlanner,
    TransitionPlanner,
    solve,
)
from gateway.physics.modal_plant import ModalPlant
from gateway.physics.params import CraneParams
from gateway.physics.transition_lp import shortest
from gateway.physics.transition_refine import refine_nonlinear
from gateway.profiles import load_profile

REPO = Path(__file__).resolve().parents[1]
CRANES = {
    "lab rig": REPO / "plc_profiles" / "lab-rig-modbus.toml",
    "warehouse": REPO / "tests" / "profiles" / "warehouse-foreign-modbus.toml",
}
DT = 0.02  # the cycle's


def requests(crane: CraneParams, l1: float) -> dict[str, PlanRequest]:
    plant = ModalPlant.at(crane, l1)
    swing = (0.0, math.radians(1.0) * float(plant.omega[0]), 0.0, 0.0)
    ramp = crane.v_max / crane.a_max
    period = plant.period_s()
    steps = math.ceil((ramp + period) / DT)
    base = tuple(crane.a_max if k * DT < ramp else 0.0 for k in range(steps))
    common = {"crane": crane, "l1": l1, "dt": DT, "modal0": swing, "max_steps": 2000}
    return {
        "shape + correction": PlanRequest(
            "bench:1",
            v0=0.0,
            v_target=crane.v_max,
            v_lo=0.0,
            v_hi=crane.v_max,
            base=base,
            **common,  # type: ignore[arg-type]
        ),
        "minimum time": PlanRequest(
            "bench:2",
            v0=0.0,
            v_target=crane.v_max,
            v_lo=0.0,
            v_hi=crane.v_max,
            hint=steps,
            **common,  # type: ignore[arg-type]
        ),
        "settle (one way)": PlanRequest(
            "bench:3",
            v0=0.0,
            v_target=0.0,
            v_lo=0.0,
            v_hi=crane.v_max,
            x_window=(-0.5, 0.5),
            hint=math.ceil(0.5 * period / DT),
            **common,  # type: ignore[arg-type]
        ),
    }


def baseline(asked: PlanRequest) -> tuple[float, int]:
    """The exact minimum-time search, refined on the nonlinear model (the tables' way)."""
    began = time.perf_counter()
    problem = asked.problem()
    plan = shortest(problem, asked.max_steps, hint=asked.hint)
    plan = refine_nonlinear(asked.crane, problem, plan)
    return time.perf_counter() - began, plan.lps


def timed(asked: PlanRequest, repeat: int) -> tuple[list[float], int, bool]:
    times, lps, solved = [], 0, True
    for _ in range(repeat):
        answer = solve(asked)
        times.append(answer.solve_s)
        lps, solved = answer.lps, answer.accel is not None
    return times, lps, solved


def pss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
        if line.startswith("Pss:"):
            return int(line.split()[1]) / 1024.0
    return math.nan


def worker_memory() -> tuple[float, float]:
    """PSS (MB) of the planner worker after an answer, and of a bare interpreter."""
    planner = ProcessPlanner()
    try:
        crane = load_profile(CRANES["lab rig"]).crane
        planner.submit(requests(crane, 1.0)["minimum time"])
        deadline = time.monotonic() + 60
        while not planner.poll():
            if time.monotonic() > deadline:
                raise RuntimeError("the planner worker did not answer")
            time.sleep(0.01)
        worker = pss_mb(planner.pid)
    finally:
        planner.close()
    bare = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(2)"])
    time.sleep(0.5)
    try:
        interpreter = pss_mb(bare.pid)
    finally:
        bare.kill()
        bare.wait()
    return worker, interpreter


def burst(clients: Sequence[TransitionPlanner], asked: PlanRequest) -> list[float]:
    """Each client's latency (s, sorted) when every one submits ``asked`` at once."""
    sent: dict[str, float] = {}
    for k, client in enumerate(clients):
        request = replace(asked, request_id=f"crane-{k}:1")
        sent[request.request_id] = time.perf_counter()
        client.submit(request)
    latencies: list[float] = []
    deadline = time.monotonic() + 120
    while len(latencies) < len(clients):
        if time.monotonic() > deadline:
            raise RuntimeError(f"{len(latencies)} of {len(clients)} answers")
        for client in clients:
            for answer in client.poll():
                latencies.append(time.perf_counter() - sent[answer.request_id])
        time.sleep(0.0005)
    return sorted(latencies)


def shared_latency(counts: list[int], asked: PlanRequest) -> dict[int, list[float]]:
    """Per N of ``counts``, the latencies of a burst of N cranes' requests."""
    service = PlannerService()
    service.start()
    clients: list[SharedPlanner] = []
    try:
        deadline = time.monotonic() + 60
        while not service.ready:
            if time.monotonic() > deadline:
                raise RuntimeError("the planner service did not warm up")
            time.sleep(0.01)
        clients = [SharedPlanner(service.address) for _ in range(max(counts))]
        burst(clients[:1], asked)  # HiGHS warm on this request's size
        return {n: burst(clients[:n], asked) for n in counts}
    finally:
        for client in clients:
            client.close()
        service.stop()


def own_latency(counts: list[int], asked: PlanRequest) -> dict[int, list[float]]:
    """The same bursts, each crane's request to a worker of its own."""
    planners = [ProcessPlanner() for _ in range(max(counts))]
    try:
        burst(planners, asked)  # every worker warmed up (it answers once it is)
        return {n: burst(planners[:n], asked) for n in counts}
    finally:
        for planner in planners:
            planner.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--queued", type=int, nargs="+", default=[1, 5, 10, 20])
    args = parser.parse_args()
    print("| crane, l1 | plan | planner median / worst | LPs | baseline (exact + refined) | LPs |")
    print("|---|---|---|---|---|---|")
    for name, path in CRANES.items():
        crane = load_profile(path).crane
        l1 = float(np.mean([crane.l1_min, crane.l1_max]))
        for kind, asked in requests(crane, l1).items():
            solve(replace(asked, request_id="warm"))  # scipy imported, HiGHS warm
            times, lps, solved = timed(asked, args.repeat)
            exact_s, exact_lps = baseline(asked)
            mark = "" if solved else " (infeasible)"
            print(
                f"| {name}, {l1:.2f} m | {kind}{mark} | {statistics.median(times) * 1e3:.0f} / "
                f"{max(times) * 1e3:.0f} ms | {lps} | {exact_s * 1e3:.0f} ms | {exact_lps} |"
            )
    worker, interpreter = worker_memory()
    print(f"\nplanner worker PSS {worker:.1f} MB after an answer; bare python {interpreter:.1f} MB")
    crane = load_profile(CRANES["lab rig"]).crane
    l1 = float(np.mean([crane.l1_min, crane.l1_max]))
    leads = f"{sway_cancel.LEAD_S * 1e3:.0f} / {sway_cancel.MIN_TIME_LEAD_S * 1e3:.0f} ms"
    print(f"\nshared planner, a burst of N cranes' requests (lab rig; leads {leads}):")
    print("| plan | N | shared: first | median | last answer | own workers: last answer |")
    print("|---|---|---|---|---|---|")
    for kind in ("shape + correction", "minimum time"):
        asked = requests(crane, l1)[kind]
        own = own_latency(args.queued, asked)
        for n, latencies in shared_latency(args.queued, asked).items():
            first, median, last = latencies[0], statistics.median(latencies), latencies[-1]
            print(
                f"| {kind} | {n} | {first * 1e3:.0f} ms | {median * 1e3:.0f} ms | "
                f"{last * 1e3:.0f} ms | {own[n][-1] * 1e3:.0f} ms |"
            )


if __name__ == "__main__":
    main()
