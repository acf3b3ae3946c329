"""The transition planner: what a request asks, what the answer holds, and the worker process.

The answers are checked against the linear modes independently of the LP (the modal
plant stepped exactly through the answer's accelerations), and the worker process is the
real one the cycle process starts (spawned, stepped aside from the caller's CPU).
"""

from __future__ import annotations

import math
import multiprocessing.connection
import os
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from gateway.control.transition_planner import (
    InlinePlanner,
    PlanAnswer,
    PlanRequest,
    ProcessPlanner,
    serve,
    solve,
)
from gateway.physics.modal_plant import ModalPlant
from gateway.physics.params import CraneParams

LAB = CraneParams(
    l_h=0.86, l_p=0.48, m1=0.4, m2=5.5, l1_min=0.31, l1_max=1.30, v_max=0.176, a_max=0.15
)
DT = 0.02


def one_degree(l1: float) -> tuple[float, float, float, float]:
    plant = ModalPlant.at(LAB, l1)
    return (0.0, math.radians(1.0) * float(plant.omega[0]), 0.0, 0.0)


def request(request_id: str = "trolley:1", **changes: object) -> PlanRequest:
    fields: dict[str, object] = {
        "request_id": request_id,
        "crane": LAB,
        "l1": 1.0,
        "dt": DT,
        "v0": 0.0,
        "v_target": LAB.v_max,
        "v_lo": 0.0,
        "v_hi": LAB.v_max,
        "modal0": one_degree(1.0),
        "max_steps": 600,
    }
    fields.update(changes)
    return PlanRequest(**fields)  # type: ignore[arg-type]


def leftover_deg(asked: PlanRequest, answer: PlanAnswer) -> float:
    """The swing the answer leaves, the modal plant stepped through it (exact ZOH)."""
    assert answer.accel is not None
    plant = ModalPlant.at(asked.crane, asked.l1)
    modal = np.array(asked.modal0).reshape(2, 2)
    for a in answer.accel:
        modal = plant.step(modal, a, asked.dt)
    return math.degrees(plant.swing_amplitude(modal))


def test_a_base_is_kept_as_long_as_it_is_and_corrected_within_the_limits() -> None:
    """The base (a ramp at a_max and a hold, which leaves the swing alone) is corrected
    to cancel the degree present; within |a| <= a_max and 0 .. v_max all along."""
    ramp = LAB.v_max / LAB.a_max
    steps = math.ceil(2.5 / DT)
    base = tuple(LAB.a_max if k * DT < ramp else 0.0 for k in range(steps))
    asked = request(base=base)
    answer = solve(asked)
    assert answer.accel is not None and answer.error == ""
    assert len(answer.accel) >= steps
    accel = np.array(answer.accel)
    v = np.cumsum(accel) * DT
    assert np.abs(accel).max() <= LAB.a_max * (1 + 1e-9)
    assert v.min() >= -1e-9 and v.max() <= LAB.v_max + 1e-9 and abs(v[-1] - LAB.v_max) < 1e-9
    assert leftover_deg(asked, answer) < 1e-4


def test_what_no_transition_can_cancel_is_answered_with_the_reason() -> None:
    asked = request(modal0=(math.radians(40.0), 0.0, 0.0, 0.0), max_steps=60)
    answer = solve(asked)
    assert answer.accel is None and "both modes at rest" in answer.error


def test_the_inline_planner_hands_answers_out_after_its_latency() -> None:
    planner = InlinePlanner(latency_polls=3)
    planner.submit(request("trolley:7"))
    assert planner.poll() == [] and planner.poll() == []
    (answer,) = planner.poll()
    assert answer.request_id == "trolley:7" and answer.accel is not None


@pytest.mark.slow
def test_the_worker_process_answers_off_the_callers_cpu() -> None:
    """The real worker: a request sent before its warm-up ended is answered once it has,
    polling never blocks, and it runs niced at normal priority (``realtime.step_aside``)."""
    planner = ProcessPlanner()
    try:
        asked = request("bridge:1")
        planner.submit(asked)
        deadline = time.monotonic() + 60.0
        answers: list[PlanAnswer] = []
        while not answers:
            assert time.monotonic() < deadline, "no answer from the planner process"
            began = time.perf_counter()
            answers = planner.poll()
            assert time.perf_counter() - began < 0.05  # a poll does not wait for the solve
            time.sleep(0.01)
        assert planner.ready and answers[0].request_id == "bridge:1"
        assert leftover_deg(asked, answers[0]) < 1e-4
        pid = planner.pid
        assert os.sched_getscheduler(pid) == os.SCHED_OTHER
        assert os.getpriority(os.PRIO_PROCESS, pid) >= os.getpriority(os.PRIO_PROCESS, 0) + 10
    finally:
        planner.close()
    assert not planner.alive


def test_a_worker_whose_gateway_stopped_during_its_warm_up_ends_quietly() -> None:
    """The gateway stopped before the worker said it was ready: the worker's READY meets a
    closed socket, and that is its ordinary end, not a traceback on the gateway's stderr
    (which carries the JSON log lines)."""
    mine, theirs = socket.socketpair()
    mine.close()
    conn = multiprocessing.connection.Connection(theirs.detach())
    serve(conn)  # returns: no BrokenPipeError
    conn.close()


SPAWNED_FROM_FIFO = """
import os, sys
try:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
except PermissionError:
    print("not permitted"); sys.exit(0)
from gateway.control.transition_planner import ProcessPlanner
planner = ProcessPlanner()
print(os.sched_getscheduler(planner.pid) == os.SCHED_OTHER)
planner.close()
"""


@pytest.mark.slow
def test_a_worker_spawned_by_a_fifo_cycle_never_runs_at_its_priority() -> None:
    """The cycle process runs at SCHED_FIFO: its worker is spawned at normal scheduling,
    so not even its interpreter's start-up takes the cycle's CPU (checked at once after
    the spawn, before the worker could have stepped aside itself)."""
    done = subprocess.run(
        [sys.executable, "-c", SPAWNED_FROM_FIFO], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
    if done.stdout.strip() == "not permitted":
        pytest.skip("SCHED_FIFO is not permitted here")
    assert done.stdout.strip() == "True"
