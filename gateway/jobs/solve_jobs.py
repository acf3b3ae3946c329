"""Table solve jobs: one worker process at a time, watched from the API's event loop.

A job is submitted with the profile to solve for (the running one, or the running one with
a proposed new crane) and answered at once with its id. A task in the event loop then
starts the worker process (``solve_worker.solve_job``, spawn context) and listens to its
pipe. A job asked to ``apply`` hands its tables to ``on_done`` as soon as it has passed
(the API writes them like any other change: checked, 409 during a move).

Every blocking step, starting the process, waiting for a message, joining it, runs in
the loop's default thread pool, so the event loop never waits for the worker; the
worker's numerics run in another process, at lower priority and on one core fewer than
the machine has, so they cannot stall the control cycle. A worker that dies without a
last word (killed, crashed) closes its end of the pipe; the job then fails with the
process's exit code. ``close`` (server shutdown) terminates a running worker and waits
for its task.
"""

from __future__ import annotations

import asyncio
import multiprocessing
import time
import uuid
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from typing import Any

from gateway.api.models import ErlJobStatus, ErlSolveRequest, JobProgress, JobState
from gateway.jobs import solve_worker
from gateway.physics.erl_table import ErlTable
from gateway.physics.optimal_table import OptimalTable
from gateway.physics.robust_table import RobustTable
from gateway.planning.solve_tables import payloads_to_solve
from gateway.profiles import Profile

POLL_S = 0.25  # how long one pipe wait may hold a pool thread
JOIN_S = 5.0
KEEP_JOBS = 16  # finished jobs remembered for GET erl/jobs/{id}
_EXITED = ("exited",)


class JobBusy(RuntimeError):
    """A solve job is already queued or running (409)."""


@dataclass
class ErlJob:
    id: str
    request: ErlSolveRequest
    profile: Profile  # what the tables are solved for (with the proposed crane, if any)
    state: JobState = "queued"
    done: int = 0
    total: int = 0
    message: str = ""
    tables: dict[str, dict[str, Any] | None] = field(default_factory=dict)
    error: str | None = None
    applied: bool = False
    created: float = field(default_factory=time.monotonic)
    finished: float | None = None

    @property
    def active(self) -> bool:
        return self.state in ("queued", "running")

    def status(self) -> ErlJobStatus:
        end = self.finished if self.finished is not None else time.monotonic()
        result = (
            {
                key: None if t is None else _table_model(key).model_validate(t)
                for key, t in self.tables.items()
            }
            if self.state == "done"
            else None
        )
        return ErlJobStatus(
            id=self.id,
            state=self.state,
            progress=JobProgress(done=self.done, total=self.total, message=self.message),
            request=self.request,
            result=result,
            error=self.error,
            applied=self.applied,
            elapsed_s=end - self.created,
        )

    def finish(self, state: JobState, error: str | None = None) -> None:
        self.state, self.error, self.finished = state, error, time.monotonic()

    def changes(self) -> dict[str, Any]:
        """The profile tables applying this job writes: the tables, and a proposed crane."""
        changes: dict[str, Any] = dict(self.tables)
        if self.request.crane is not None:
            changes["crane"] = self.request.crane.model_dump(mode="json")
        return changes


def _receive(conn: Connection, timeout: float) -> tuple[Any, ...] | None:
    """One message, None after ``timeout``, or ``_EXITED`` once the worker's end is closed."""
    try:
        if not conn.poll(timeout):
            return None
        message: tuple[Any, ...] = conn.recv()
    except (EOFError, OSError):
        return _EXITED
    return message


def _reap(process: BaseProcess) -> int | None:
    process.join(JOIN_S)
    if process.is_alive():
        process.kill()
        process.join(JOIN_S)
    return process.exitcode


def _table_model(location: str) -> type[ErlTable | RobustTable | OptimalTable]:
    """The table class a profile location ('payloads.0.robust') holds."""
    models: dict[str, type[ErlTable | RobustTable | OptimalTable]] = {
        "robust": RobustTable,
        "optimal": OptimalTable,
    }
    return models.get(location.rsplit(".", 1)[-1], ErlTable)


class ErlJobRunner:
    def __init__(self, on_done: Callable[[ErlJob], Awaitable[None]] | None = None) -> None:
        self._on_done = on_done
        self._jobs: dict[str, ErlJob] = {}
        self._tasks: set[asyncio.Task[None]] = set()
        self._processes: set[BaseProcess] = set()
        self._closing = False

    def get(self, job_id: str) -> ErlJob | None:
        return self._jobs.get(job_id)

    def submit(self, profile: Profile, request: ErlSolveRequest) -> ErlJob:
        """Queue a job for ``profile`` (request already checked); JobBusy if one is active."""
        if self._closing:
            raise JobBusy("the gateway is shutting down")
        active = next((job for job in self._jobs.values() if job.active), None)
        if active is not None:
            raise JobBusy(f"ERL solve job {active.id} is still {active.state}")
        total = sum(
            len(request.relations)
            + request.wants_robust(profile, axis)
            + request.wants_optimal(profile, axis)
            for axis, _ in payloads_to_solve(profile, request)
        )
        job = ErlJob(id=uuid.uuid4().hex[:12], request=request, profile=profile, total=total)
        self._jobs[job.id] = job
        for old in [j for j in self._jobs.values() if not j.active][:-KEEP_JOBS]:
            del self._jobs[old.id]
        task = asyncio.create_task(self._run(job), name=f"erl-job-{job.id}")
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        return job

    async def close(self) -> None:
        """Terminate running workers and wait until their jobs have ended."""
        self._closing = True
        for process in list(self._processes):
            process.terminate()
        await asyncio.gather(*self._tasks, return_exceptions=True)

    async def _run(self, job: ErlJob) -> None:
        loop = asyncio.get_running_loop()
        context = multiprocessing.get_context("spawn")
        receiver, sender = context.Pipe(duplex=False)
        process = context.Process(
            target=solve_worker.solve_job,
            args=(
                sender,
                job.profile.model_dump(mode="json"),
                job.request.solve_request().model_dump(mode="json"),
            ),
            name=f"erl-job-{job.id}",
            daemon=True,
        )
        try:
            await loop.run_in_executor(None, process.start)
        except Exception as error:
            job.finish("failed", f"could not start the worker process: {error}")
            receiver.close()
            sender.close()
            return
        self._processes.add(process)
        sender.close()  # the worker holds the only writing end: its exit closes the pipe
        if self._closing:
            process.terminate()
        job.state = "running"
        try:
            while job.active:
                message = await loop.run_in_executor(None, _receive, receiver, POLL_S)
                if message is _EXITED:
                    break
                if message is not None:
                    self._handle(job, message)
        finally:
            exitcode = await loop.run_in_executor(None, _reap, process)
            self._processes.discard(process)
            receiver.close()
            if job.active:
                job.finish("failed", f"worker process ended with exit code {exitcode}")
        if job.state == "done" and job.request.apply and self._on_done is not None:
            await self._on_done(job)

    @staticmethod
    def _handle(job: ErlJob, message: tuple[Any, ...]) -> None:
        match message:
            case ("progress", str(text)):
                job.message = text
            case ("table", str(location)):
                job.done += 1
                job.message = f"{location} solved and checked"
            case ("done", dict(tables)):
                job.tables = tables
                job.done = job.total
                job.finish("done")
            case ("failed", text):
                job.finish("failed", text)
            case _:
                job.finish("failed", f"unexpected message from the worker: {message!r:.80}")
