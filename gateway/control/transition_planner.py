"""Transitions solved from the present state, off the control cycle's loop.

A transition that cancels the sway present, a replan after the drive lagged and a settle
move are each one linear program (``gateway.physics.transition_lp``): milliseconds per LP
and a few to a few dozen LPs per search, plus scipy's import (about a second and 45 MB).
None of that may run in the cycle's loop, so the cycle *submits* a request for a moment a
little ahead (``sway_cancel.LEAD_S`` and its longer leads), keeps writing the setpoint it
has, and *polls* each cycle without waiting; an answer that comes in time takes over at
that moment, a late one is dropped.

Two planners behind one interface:

- ``ProcessPlanner``: a worker process (spawned, so it shares nothing with the cycle's
  memory), started with the cycle and warmed up (scipy imported, one LP solved) before
  the first request. The cycle process's own memory does not grow by scipy's.
- ``InlinePlanner``: solves at ``submit`` and hands the answer out ``latency_polls``
  polls later: the virtual-time tests' planner, deterministic, and what a test uses to
  check that the cycle copes with answers that arrive late or never.

On a site of several cranes the cycle uses a third, ``shared_planner.SharedPlanner``: its
connection to the site's one worker (``planner_service``), which runs ``solve`` for every
cycle of the site.
"""

from __future__ import annotations

import contextlib
import multiprocessing.connection
import os
import signal
import time
from collections import deque
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from gateway.control.worker_spawn import spawn_worker
from gateway.physics.modal_plant import ModalPlant
from gateway.physics.params import CraneParams
from gateway.physics.transition_lp import (
    TransitionInfeasible,
    TransitionProblem,
    first_feasible,
    shortest,
)

READY = "ready"  # the worker's first message: warmed up
RESOLUTION = 0.03  # a minimum-time plan online: within 3 % of the shortest, fewer LPs
# ... and then solved 10 % longer for the least total |a|: at the limit the plan is
# bang-bang with braking pulses, which a drive's lag smooths into swing (measured)
SLACK = 0.10


@dataclass(frozen=True)
class PlanRequest:
    """One transition to solve, in the axis's travel direction (magnitudes: a plan for
    the reverse direction is asked for with the modal state's sign flipped)."""

    request_id: str  # "<axis>:<n>": answers go back to the axis that asked
    crane: CraneParams
    l1: float
    dt: float
    v0: float
    v_target: float
    v_lo: float
    v_hi: float
    modal0: tuple[float, float, float, float]  # eta_1, eta_1', eta_2, eta_2'
    max_steps: int
    base: tuple[float, ...] | None = None  # the shape to stay close to (and as long as)
    x_window: tuple[float, float] | None = None
    hint: int | None = None  # where the minimum-time search starts (no base)

    def problem(self) -> TransitionProblem:
        plant = ModalPlant.at(self.crane, self.l1)
        return TransitionProblem(
            plant,
            self.dt,
            self.crane.a_max,
            self.v0,
            self.v_target,
            self.v_lo,
            self.v_hi,
            np.array(self.modal0, dtype=np.float64).reshape(2, 2),
            x_window=self.x_window,
        )


@dataclass(frozen=True)
class PlanAnswer:
    """The accelerations solved (None: no plan, ``error`` says why) and what it cost."""

    request_id: str
    accel: tuple[float, ...] | None
    error: str
    solve_s: float
    lps: int
    residual_rad: float


def solve(request: PlanRequest) -> PlanAnswer:
    """The request's plan: with a base, the base plus the least correction (longer only
    where it must be); without, the shortest from the state to within ``RESOLUTION``.
    Not refined on the nonlinear model: what that adds (1e-4 deg) is far below what the
    estimate's own error leaves, and each round is another LP in the time budget."""
    began = time.perf_counter()
    try:
        problem = request.problem()
        if request.base is not None:
            base = np.array(request.base, dtype=np.float64)
            plan = first_feasible(problem, base, request.max_steps)
        else:
            plan = shortest(
                problem, request.max_steps, hint=request.hint, slack=SLACK, resolution=RESOLUTION
            )
    except (TransitionInfeasible, ValueError) as refused:
        return PlanAnswer(
            request.request_id, None, str(refused), time.perf_counter() - began, 0, 0.0
        )
    return PlanAnswer(
        request.request_id,
        tuple(float(a) for a in plan.accel),
        "",
        time.perf_counter() - began,
        plan.lps,
        plan.residual_rad,
    )


class TransitionPlanner(Protocol):
    def submit(self, request: PlanRequest) -> None: ...

    def poll(self) -> list[PlanAnswer]:
        """Answers that have arrived since the last poll (never waits)."""
        ...

    def close(self) -> None: ...


class InlinePlanner:
    """Solves at ``submit``; each answer is handed out ``latency_polls`` polls later."""

    def __init__(self, latency_polls: int = 1) -> None:
        self.latency_polls = latency_polls
        self._waiting: deque[tuple[int, PlanAnswer]] = deque()
        self._polls = 0
        self.answered: list[PlanAnswer] = []  # every answer handed out, for tests and benches

    def submit(self, request: PlanRequest) -> None:
        self._waiting.append((self._polls + self.latency_polls, solve(request)))

    def poll(self) -> list[PlanAnswer]:
        self._polls += 1
        ready = []
        while self._waiting and self._waiting[0][0] <= self._polls:
            ready.append(self._waiting.popleft()[1])
        self.answered += ready
        return ready

    def close(self) -> None:
        self._waiting.clear()


def serve(conn: multiprocessing.connection.Connection) -> None:
    """The worker: warm up, say so, then answer requests until the socket closes (the
    cycle process ended, or died). A close met while sending (the gateway stopped during
    the warm-up, or while a solve ran) is the same ordinary end, not a traceback on the
    gateway's stderr, which may be carrying JSON log lines."""
    from gateway.physics.transition_lp import linprog

    linprog([1.0], bounds=[(0.0, 1.0)], method="highs")
    with contextlib.suppress(EOFError, OSError):  # BrokenPipeError among them
        conn.send(READY)
        while True:
            conn.send(solve(conn.recv()))


class ProcessPlanner:
    """Requests to a worker process over a socket pair; ``poll`` never blocks.

    The worker is a plain subprocess at normal scheduling (``python -m
    gateway.control.planner_worker FD``; ``gateway.control.worker_spawn`` says why). The cycle does
    not wait for the worker's warm-up (about a second: scipy's import): requests sent
    before it is ready queue in the socket, and their answers come late and are dropped as
    any late answer is.
    """

    def __init__(self) -> None:
        self._pid, self._conn = spawn_worker("gateway.control.planner_worker")
        self._exit: int | None = None
        self.ready = False

    @property
    def alive(self) -> bool:
        if self._exit is None:
            pid, status = os.waitpid(self._pid, os.WNOHANG)
            if pid:
                self._exit = status
        return self._exit is None

    @property
    def pid(self) -> int:
        return self._pid

    def submit(self, request: PlanRequest) -> None:
        # a dead worker answers nothing: the cycle keeps its setpoint and reports it late
        with contextlib.suppress(BrokenPipeError, OSError):
            self._conn.send(request)

    def poll(self) -> list[PlanAnswer]:
        answers = []
        with contextlib.suppress(EOFError, OSError):  # a dead worker: nothing comes
            while self._conn.poll(0):
                message = self._conn.recv()
                if message == READY:
                    self.ready = True
                else:
                    answers.append(message)
        return answers

    def close(self) -> None:
        """Close the socket (the worker ends on its end of file), then make sure."""
        self._conn.close()
        deadline = time.monotonic() + 2.0
        while self.alive and time.monotonic() < deadline:
            time.sleep(0.01)
        if self.alive:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self._pid, signal.SIGKILL)
            os.waitpid(self._pid, 0)
            self._exit = -signal.SIGKILL
