"""Request and response models of the REST API that are not already domain models.

Where a domain model exists (``Profile`` and its sections, ``ErlTable``, ``Sample``,
``ServiceSnapshot``) the API returns it as is, so the OpenAPI schema and the profile file
cannot drift apart; the models here only wrap or add what the API itself says.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from gateway.control.present_causes import PresentCause
from gateway.control.telemetry import Sample
from gateway.payloads import Table
from gateway.physics.erl_table import ErlTable
from gateway.physics.params import CraneParams
from gateway.planning.solve_tables import SolveRequest
from gateway.plc.signal_names import AxisName
from gateway.profiles import Profile
from gateway.running_profile import Applies
from gateway.shaping.registry import ShaperName

JobState = Literal["queued", "running", "done", "failed"]


class Problem(BaseModel):
    """Every answer that is not a success or a 422: what went wrong, in one line."""

    detail: str


class Health(BaseModel):
    """Liveness (``gateway.health``): the process answers and its control cycle runs.

    ``ok`` (HTTP 200) while the cycle runs, whatever the PLC link or a fault (those are
    readiness, ``/api/v1/ready``); ``down`` (HTTP 503) once the cycle has stopped: then a
    restart of the gateway is the remedy, and a container health check or systemd's
    watchdog acts on it.
    """

    status: Literal["ok", "down"]
    cycle_alive: bool
    last_cycle_age_s: float | None = Field(description="since the last completed cycle")
    link: str = Field(description="PLC link state (informative: not part of liveness)")
    state: str | None = Field(description="gateway state of the last cycle")
    restart_required: bool = Field(
        description="a change touched the PLC link or cycle timing: applies after a restart"
    )


class Ready(BaseModel):
    """Readiness (``gateway.health``): the crane can be used through the gateway now.

    HTTP 200 with ``ready`` true; 503 while the cycle is down, the PLC link is not
    connected or a fault is latched (it waits for an operator's reset), every reason in
    ``reasons``. Never a restart trigger: a restart would clear a latched fault unreset.
    """

    ready: bool
    reasons: list[str] = Field(description="why not ready, in words; empty when ready")
    link: str = Field(description="PLC link state")
    state: str | None = Field(description="gateway state of the last cycle")
    fault: int = Field(description="fault or refusal code of the last cycle (0 none)")
    fault_axis: AxisName | None = Field(
        default=None,
        description="the travel axis a latched fault came from; null: shared, or none",
    )
    present: list[PresentCause] = Field(
        default_factory=list,
        description="the latching causes present now (what a reset cannot clear while there)",
    )


class TelemetryPage(BaseModel):
    """Recent samples, oldest first; poll again with ``since = next_seq``."""

    samples: list[Sample]
    next_seq: int
    missed: int = Field(
        description="samples at or after ``since`` left out: overwritten in the ring, or "
        "older than the newest ``limit``"
    )
    epoch_unix: float = Field(
        description="the gateway's wall clock (unix s) at t = 0: a sample's time of day is "
        "epoch_unix + t"
    )


class ConfigUpdated(BaseModel):
    """The saved profile after an accepted change, and when each changed field applies.

    Live fields (crane, tables, shaping, inverter scaling, heartbeat timeout, hoist limits)
    run from the next cycle at rest; the PLC link and the cycle timing (cycle_s,
    request_timeout_s, link_loss_s, reconnect_*) keep running as started
    until a restart, which then runs the saved values.
    """

    profile: Profile
    restart_required: bool = Field(description="some saved fields run only after a restart")
    applies: dict[str, Applies] = Field(
        description="every field this change altered (dotted path in the profile, such as "
        "control.cycle_s) and when it takes effect"
    )
    restart_fields: list[str] = Field(
        description="every saved field the gateway does not run yet, from this change or "
        "earlier ones"
    )


class ProfileList(BaseModel):
    names: list[str] = Field(description="profile files (without .toml) in the profiles folder")


class PayloadTables(BaseModel):
    id: int
    name: str
    axis: AxisName = Field(default="trolley", description="the axis whose plane they serve")
    erl: ErlTable | None = None
    erl_paper: ErlTable | None = None


class ErlTables(BaseModel):
    """The tables of the running profile: payload 0's at the top, every payload's in
    ``payloads``."""

    erl: ErlTable | None = None
    erl_paper: ErlTable | None = None
    payloads: list[PayloadTables] = Field(default_factory=list)


class ErlSolveRequest(SolveRequest):
    """What `crane-gateway erl solve` asks, over HTTP, plus what only a service can do."""

    crane: CraneParams | None = Field(
        default=None,
        description="solve for this [crane] instead of the running one; applying the job "
        "writes it together with the tables (the way to change the crane or payload 0)",
    )
    apply: bool = Field(default=False, description="apply the tables as soon as they pass")

    def solve_request(self) -> SolveRequest:
        return SolveRequest.model_validate(self.model_dump(exclude={"crane", "apply"}))


class JobProgress(BaseModel):
    done: int = Field(description="tables solved and checked")
    total: int = Field(description="tables the job solves")
    message: str = Field(default="", description="the solve's last progress line")


class ErlJobStatus(BaseModel):
    id: str
    state: JobState
    progress: JobProgress
    request: ErlSolveRequest = Field(description="with the grid actually solved")
    result: dict[str, Table | None] | None = Field(
        default=None,
        description="when done: profile location ('erl', 'payloads.0.erl') -> table "
        "(null: applying removes that table, see the job's progress message)",
    )
    error: str | None = Field(default=None, description="when failed")
    applied: bool = False
    elapsed_s: float


class PlanResponse(BaseModel):
    """One forward press at t = 0, held ``hold_s``, released; rows until the speed is 0."""

    method: ShaperName
    axis: AxisName = "trolley"
    payload_id: int
    l1: float
    v_max: float
    hold_s: float
    dt: float
    t: list[float]
    v: list[float]


class PayloadSelection(BaseModel):
    model_config = ConfigDict(extra="forbid")

    id: int = Field(ge=0, le=15, description="payload id (0 = the one [crane] describes)")


class ResetRefused(BaseModel):
    """409 to a reset that cannot clear the latched fault: what is still there."""

    detail: str = Field(description="the refusal in words, naming every cause present")
    fault: int = Field(description="the latched fault, which stays")
    present: list[PresentCause] = Field(description="the causes present, each code and text")


class CommandAccepted(BaseModel):
    """A request the supervisor takes at its next cycle."""

    command: Literal["stop", "reset", "settle", "payload"]
    state: str = Field(description="gateway state when the request was queued")
