"""GET erl, POST erl/solve, GET erl/jobs/{id}, POST erl/jobs/{id}/apply.

A solve runs as a job in a worker process (``gateway.jobs``) through the same use case as
`crane-gateway erl solve` (same defaults: every payload, the crane's own range; same
check between the grid points). With ``crane`` in the request it solves for a proposed
crane: that is how the crane or payload 0 is changed over REST, since a plain
PUT config/crane that would leave a table stale is refused. Applying writes the tables
(and the proposed crane) like any other change: checked as a whole, 409 during a move or
when the crane changed since the job was solved.
"""

from __future__ import annotations

from fastapi import APIRouter, Depends, HTTPException, status
from pydantic import ValidationError

from gateway.api.auth import Caller, require_token
from gateway.api.context import Api
from gateway.api.errors import invalid
from gateway.api.models import ErlJobStatus, ErlSolveRequest, ErlTables, PayloadTables
from gateway.api.responses import CHANGES, NOT_SAVED, Responses, problem
from gateway.jobs.solve_jobs import KEEP_JOBS, ErlJob, JobBusy
from gateway.planning.solve_tables import SolveError, payloads_to_solve
from gateway.profiles import Profile, format_validation_error

router = APIRouter(tags=["erl"])


def tables_of(profile: Profile) -> ErlTables:
    """Payload 0's trolley tables at the top (as every one-axis client reads them), then
    every payload's on every axis."""
    payloads = [
        PayloadTables(
            id=p.id, name=p.name, axis=axis, erl=p.table("erl"), erl_paper=p.table("erl_paper")
        )
        for axis in profile.axis_names
        for p in profile.all_payloads(axis)
    ]
    return ErlTables(erl=profile.erl, erl_paper=profile.erl_paper, payloads=payloads)


@router.get("/erl", response_model=ErlTables)
async def running_tables(api: Api) -> ErlTables:
    return tables_of(api.service.profile)


def _profile_to_solve(running: Profile, body: ErlSolveRequest) -> Profile:
    """The running profile, with the proposed crane; 422 naming the field if it fails."""
    if body.crane is None:
        return running
    data = running.model_dump(mode="json", exclude_none=True)
    data["crane"] = body.crane.model_dump(mode="json")
    try:
        return Profile.model_validate(data)
    except ValidationError as error:
        raise invalid(("body", "crane"), format_validation_error(error)) from None


@router.post(
    "/erl/solve",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=ErlJobStatus,
    dependencies=[Depends(require_token)],
    responses={**CHANGES, 409: problem("a solve job is already running")},
)
async def solve(api: Api, who: Caller, body: ErlSolveRequest) -> ErlJobStatus:
    """Start a solve job; poll GET erl/jobs/{id} for its progress and result."""
    asked = body.model_dump(mode="json", exclude_unset=True)
    with api.actions.attempt(who, "command", "erl/solve", new=asked):
        job = _submit(api, body)
    api.job_owners[job.id] = who
    for gone in [name for name in api.job_owners if api.jobs.get(name) is None]:
        del api.job_owners[gone]  # the runner keeps the last KEEP_JOBS; so do the owners
    text = f"ERL solve job {job.id} started{' (applied when done)' if body.apply else ''}"
    api.actions.command(who, "erl/solve", text, new={**asked, "job": job.id})
    return job.status()


def _submit(api: Api, body: ErlSolveRequest) -> ErlJob:
    profile = _profile_to_solve(api.service.profile, body)
    try:
        payloads_to_solve(profile, body)
    except SolveError as error:
        raise invalid(("body", error.field), str(error), getattr(body, error.field)) from None
    try:
        return api.jobs.submit(profile, body)
    except JobBusy as error:
        raise HTTPException(status.HTTP_409_CONFLICT, str(error)) from None


def _job(api: Api, job_id: str) -> ErlJob:
    job = api.jobs.get(job_id)
    if job is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no ERL solve job '{job_id}'")
    return job


NO_JOB: Responses = {404: problem(f"no such job (the last {KEEP_JOBS} finished ones are kept)")}


@router.get("/erl/jobs/{job_id}", response_model=ErlJobStatus, responses=NO_JOB)
async def job_status(api: Api, job_id: str) -> ErlJobStatus:
    return _job(api, job_id).status()


@router.post(
    "/erl/jobs/{job_id}/apply",
    response_model=ErlTables,
    dependencies=[Depends(require_token)],
    responses={
        **CHANGES,
        **NO_JOB,
        409: problem("not done, the crane changed since, or the trolley is moving"),
        **NOT_SAVED,
    },
)
async def apply(api: Api, who: Caller, job_id: str) -> ErlTables:
    """Write the job's tables into the profile; answers the running profile's tables."""
    target = f"erl/jobs/{job_id}/apply"
    with api.actions.attempt(who, "config", target):
        job = _job(api, job_id)
        if job.state != "done":
            raise HTTPException(status.HTTP_409_CONFLICT, f"job {job_id} is {job.state}, not done")
        change = await api.writer.update(job.changes())
    job.applied = True
    api.actions.config_changed(who, target, change)
    return tables_of(change.profile)
