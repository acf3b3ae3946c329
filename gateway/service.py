"""The gateway service: one crane's profile, its control cycle process, telemetry and metrics.

The control cycle runs in a process of its own (``gateway.control.cycle_process``), so
the REST API, the telemetry streams, the ERL solve jobs and whatever a client sends share
no interpreter with it: a request that holds this process's GIL (a 10 MB JSON body took
434 ms to parse) cannot delay a cycle. ``CycleHost`` starts that process, supervises it
(a new one, starting at rest with CYCLE_RESTARTED latched, if it dies), hands it
commands over a pipe and reads what it writes every cycle from shared memory: the
telemetry, the status and the metrics, which this process serves.

A profile is validated once and planned once, here, whether it is loaded to start or
changed over REST; the cycle process receives the result (``PlannedProfile``) and builds
from it without checking it again. A profile that cannot serve its crane (a stale table
above all) is refused when the service is built, before any process starts. A change goes
one way through (``update_profile``): validated, refused with ``MoveInProgress`` while the
crane moves, planned, staged beside the profile file (written and synced, not in its
place), taken by the cycle process at a cycle boundary at rest or refused by it if a move
has started meanwhile, and only once taken renamed over the file. A refused change is
never written; a taken change whose rename fails is taken back (``CycleHost.restore``).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from gateway.atomic_file import stage_text
from gateway.codes import FAULT_TEXT, FaultCode, GatewayState
from gateway.control.channel import Reset, Settle, Stop
from gateway.control.cycle_host import CycleHost, CycleProcessStatus
from gateway.control.from_profile import payload_from_plc
from gateway.control.io_image import io_tags
from gateway.control.metrics import CycleMetrics
from gateway.control.metrics_export import register_service_metrics
from gateway.control.payload_plans import PlannedProfile, plan_profile
from gateway.control.planner_service import PlannerService
from gateway.control.realtime import RealtimeConfig
from gateway.control.supervisor import AxisStatus, SupervisorStatus
from gateway.control.telemetry import TelemetryBuffer
from gateway.plc.signal_names import AxisName
from gateway.plc.tag_list import Tag
from gateway.profiles import EditMode, Profile, edit_profile_file, load_profile
from gateway.running_profile import (
    Applies,
    applies,
    changed_fields,
    restart_fields,
    running_profile,
)


class MoveInProgress(RuntimeError):
    """A change that would alter a move in progress (REST answers 409)."""


class PayloadSelectedByPlc(RuntimeError):
    """REST may not select the payload: the PLC does (409)."""


@dataclass(frozen=True)
class ProfileChange:
    """An accepted change: the saved profile and, per changed field, when it applies."""

    profile: Profile
    applies: dict[str, Applies]
    restart_fields: list[str]
    previous: Profile  # the one it replaced (the audit log records old and new values)


class CycleStats(BaseModel):
    cycles: int
    late_cycles: int
    missed_slots: int
    cycle_s: float
    last_cycle_age_s: float | None = Field(description="since the newest cycle's decision")
    stalled: bool = Field(
        False, description="no cycle for several cycle times: reported as CYCLE_STALLED"
    )


class LinkStatus(BaseModel):
    transport: str
    state: str
    requests: int
    errors: int
    timeouts: int
    reconnects: int
    last_error: str


class ServiceSnapshot(BaseModel):
    """Everything /api/v1/state reports."""

    model_config = ConfigDict(frozen=True)

    profile: str
    axes: list[AxisName] = Field(description="the crane's travel axes, the trolley first")
    supervisor: SupervisorStatus
    link: LinkStatus
    cycle: CycleStats
    process: CycleProcessStatus


def _not_started(profile: Profile) -> SupervisorStatus:
    """Before the first cycle: nothing decided, nothing written."""
    payload = profile.payload(0)
    axes = {name: _axis_not_started(profile, name) for name in profile.axis_names}
    return SupervisorStatus(
        state=GatewayState.DISABLED,
        fault=FaultCode.NONE,
        fault_text=FAULT_TEXT[FaultCode.NONE],
        refusal=FaultCode.NONE,
        refusal_text=FAULT_TEXT[FaultCode.NONE],
        direction=0,
        setpoint_mps=0.0,
        target_mps=0.0,
        rope_length_m=None,
        rope_length_used_m=None,
        method=profile.shaping.method,
        plc_heartbeat_age_s=0.0,
        payload_id=0,
        payload_name=payload.name if payload is not None else "",
        payload_requested=0,
        axes=axes,
    )


def _axis_not_started(profile: Profile, name: AxisName) -> AxisStatus:
    payload = profile.payload(0, name)
    return AxisStatus(
        state=GatewayState.DISABLED,
        fault=FaultCode.NONE,
        refusal=FaultCode.NONE,
        refusal_text=FAULT_TEXT[FaultCode.NONE],
        direction=0,
        setpoint_mps=0.0,
        target_mps=0.0,
        rope_length_used_m=None,
        method=profile.axis(name).shaping.method,
        bypass=False,
        speed_reference=1.0,
        positioning=False,
        target_position_m=None,
        v_max_mps=payload.crane.v_max if payload is not None else 0.0,
    )


def _without_cycle(last: SupervisorStatus, why: str | None) -> SupervisorStatus:
    """The newest status once no process runs: nothing drives; ``why`` it died, if it did."""
    changes: dict[str, Any] = {"direction": 0, "setpoint_mps": 0.0, "target_mps": 0.0}
    if why is None:  # stopped in order
        changes["state"] = GatewayState.DISABLED
    else:
        changes |= {"state": GatewayState.FAULT, "fault": FaultCode.CYCLE_RESTARTED}
    axes = {name: axis.model_copy(update=changes) for name, axis in last.axes.items()}
    if why is not None:  # a shared cause: no axis of its own
        changes |= {"fault_text": f"control cycle process not running: {why}", "fault_axis": None}
    return last.model_copy(update=changes | {"axes": axes})


def _stalled(last: SupervisorStatus, age_s: float) -> SupervisorStatus:
    """The newest status while the running cycle is stalled: what it last decided stands
    in the PLC's registers, but nothing is deciding, so the gateway reports the stall."""
    text = f"{FAULT_TEXT[FaultCode.CYCLE_STALLED]}: no cycle for {age_s * 1e3:.0f} ms"
    if last.fault is not FaultCode.NONE:
        text += f" (latched before: {last.fault_text})"
    changes: dict[str, Any] = {"state": GatewayState.FAULT, "fault": FaultCode.CYCLE_STALLED}
    axes = {name: axis.model_copy(update=changes) for name, axis in last.axes.items()}
    changes |= {"fault_text": text, "fault_axis": None, "axes": axes}
    return last.model_copy(update=changes)


class GatewayService:
    """Owns the profile file, the cycle process (through CycleHost), telemetry and metrics."""

    def __init__(
        self,
        profile_path: str | Path,
        profile: Profile | None = None,
        realtime: RealtimeConfig | None = None,
        planner: PlannerService | None = None,
    ) -> None:
        """Load (unless given) and plan ``profile``: ProfileError (StaleTable for a table
        solved for another crane) before any process starts. ``planner``: the site's shared
        planner service (started before this service is), else the cycle process starts a
        planner worker of its own."""
        self.profile_path = Path(profile_path)
        self.profile = profile or load_profile(self.profile_path)
        planned = plan_profile(self.profile)
        self.telemetry = TelemetryBuffer()
        self.realtime = realtime or RealtimeConfig()
        """What the cycle process asks of the OS (its core, priority and phase)."""
        self._cycle = CycleHost(planned, self.telemetry, self.realtime, planner=planner)
        self.metrics: CycleMetrics = self._cycle.metrics
        register_service_metrics(
            self.metrics.registry, self.profile.name, lambda: self._cycle.status().pid
        )
        self._update_lock = threading.Lock()  # one profile change at a time
        self._restart_fields: tuple[Profile, Profile, list[str]] | None = None
        self.io_tags: list[Tag] = io_tags(self.profile)
        """The tags the cycle reads and writes (its map runs as started, until a restart)."""

    @property
    def epoch(self) -> float:
        """The ``time.monotonic()`` that telemetry times (``Sample.t``) count from."""
        return self._cycle.epoch

    @property
    def running(self) -> Profile:
        """What the cycle process runs: the saved profile with the PLC link and the cycle
        timing it started with (those apply after a restart), as the cycle took it."""
        return self._cycle.config.profile

    @property
    def restart_fields(self) -> list[str]:
        """Saved changes of the PLC link or cycle timing that apply only after a restart.

        Kept for the pair of profiles it was found for (both frozen, each replaced whole
        when it changes): diffing two whole profiles costs about 1 ms, and ``/health`` and
        ``/state`` ask on every request."""
        started, saved = self._cycle.started_profile, self.profile
        known = self._restart_fields
        if known is None or known[0] is not started or known[1] is not saved:
            known = (started, saved, restart_fields(started, saved))
            self._restart_fields = known  # one assignment: safe beside another thread's read
        return list(known[2])

    @property
    def restart_required(self) -> bool:
        return bool(self.restart_fields)

    # -- lifecycle ------------------------------------------------------------------------------

    def start(self) -> None:
        """Start the cycle process; returns once its first cycle has run."""
        self._cycle.start()

    def stop(self, timeout: float = 5.0) -> None:
        self._cycle.stop(timeout)

    def restart(self) -> None:
        """Restart this crane's cycle process alone, at rest, with the saved profile: what
        applies only after a restart (the PLC link, the cycle timing) then runs. Raises
        MoveInProgress while an axis moves; ValueError when the saved profile needs the
        gateway's restart (``CycleHost.restart``); RuntimeError when the new process does
        not start. Blocks for the new process's start (a few seconds): not on a loop."""
        with self._update_lock:
            if self.moving():
                raise MoveInProgress("an axis is moving: stop the crane before restarting it")
            self._cycle.restart(plan_profile(self.profile))
            self.io_tags = io_tags(self.profile)

    # -- what the API calls ---------------------------------------------------------------------

    def event_key(self) -> tuple[int, tuple[Any, ...]] | None:
        """A cheap stand-in for ``snapshot`` where its events are concerned: the newest
        record's sequence number and a key that stays the same while the events derived
        from ``snapshot`` would (``CycleHost.event_key``); None when only a snapshot says."""
        return self._cycle.event_key(time.monotonic())

    def snapshot(self) -> ServiceSnapshot:
        """The newest cycle's status, read from shared memory: no cycle waits for it."""
        now = time.monotonic()  # before the record: a stall of this process ages nothing
        record = self._cycle.newest()
        cycle_s = self._cycle.started_profile.control.cycle_s  # what runs, until a restart
        process = self._cycle.status()
        transport = self.profile.plc.transport if self.profile.plc else "none"
        if record is None:
            supervisor = _not_started(self.profile)
            link = LinkStatus(
                transport=transport,
                state="disconnected",
                requests=0,
                errors=0,
                timeouts=0,
                reconnects=0,
                last_error="",
            )
            cycle = CycleStats(
                cycles=0,
                late_cycles=0,
                missed_slots=0,
                cycle_s=cycle_s,
                last_cycle_age_s=None,
            )
        else:
            supervisor = record.status
            if not process.running:
                why = None if self._cycle.stopped else process.last_exit or "not started"
                supervisor = _without_cycle(supervisor, why)
            counters = record.link
            link = LinkStatus(
                transport=transport,
                state=record.link_state if process.running else "disconnected",
                requests=counters.requests,
                errors=counters.errors,
                timeouts=counters.timeouts,
                reconnects=counters.reconnects,
                last_error=counters.last_error,
            )
            age = now - self._cycle.epoch - record.sample.t
            stalled = self._cycle.stalled(age)
            if stalled:
                supervisor = _stalled(supervisor, age)
            cycle = CycleStats(
                cycles=record.counters.cycles,
                late_cycles=record.counters.late_cycles,
                missed_slots=record.counters.missed_slots,
                cycle_s=cycle_s,
                last_cycle_age_s=max(age, 0.0),
                stalled=stalled,
            )
        return ServiceSnapshot(
            profile=self.profile.name,
            axes=list(self.profile.axis_names),
            supervisor=supervisor,
            link=link,
            cycle=cycle,
            process=process,
        )

    def io_values(self) -> tuple[tuple[float, ...], list[float | None], float | None]:
        """Per ``io_tags`` entry, the newest record's value and the ``t`` it last changed,
        and that record's ``t`` (None before the first cycle), from shared memory."""
        changes = self._cycle.io_changes()
        record = self._cycle.newest()
        if record is None:
            return (), changes, None
        return record.io, changes, record.sample.t

    def request_stop(self) -> None:
        """Decelerate to rest with the anti-sway profile (CycleUnavailable: no cycle runs)."""
        self._cycle.send(Stop())

    def request_reset(self) -> None:
        """Clear a latched fault once its cause is gone (and pulse the PLC's fault reset)."""
        self._cycle.send(Reset())

    def request_settle(self) -> None:
        """Damp the swing present at rest (CycleUnavailable: no cycle runs)."""
        self._cycle.send(Settle())

    def request_payload(self, payload_id: int) -> None:
        """Select the payload (taken at rest); PayloadSelectedByPlc if the PLC selects it."""
        if payload_from_plc(self.profile):
            raise PayloadSelectedByPlc(
                "the PLC selects the payload (its map carries payload_id): change it there"
            )
        if self.profile.payload(payload_id) is None:
            known = ", ".join(str(i) for i in self.profile.payload_ids)
            raise ValueError(f"no payload {payload_id} in the profile (known: {known})")
        self._cycle.select_payload(payload_id)

    def moving(self) -> bool:
        """Whether the running cycle is moving an axis (its newest decision)."""
        record = self._cycle.newest()
        if not self._cycle.running or record is None:
            return False
        status = record.status
        return status.direction != 0 or any(axis.direction for axis in status.axes.values())

    def update_profile(self, tables: dict[str, Any], how: EditMode = "replace") -> ProfileChange:
        """Apply top-level profile tables: validate, refuse during a move, plan, stage, have
        the cycle take it, save. ``how`` the tables change the file's (replaced, replaced
        in full, merged): ``gateway.profiles.edit_profile_file``, read and changed under
        the same lock as the rest, so two merges never lose one another.

        The cycle process runs the saved profile with the PLC link and cycle timing it
        started with (``gateway.running_profile``); the answer says which changed fields
        apply live and which after a restart. Raises ProfileError (invalid, names the
        field; StaleTable: a table no longer fits), RestartFirst (valid, but its live values
        contradict the link or timing that runs until a restart), MoveInProgress or
        CycleUnavailable (no cycle process to take it), OSError (not saved); in each case
        the running configuration and the file are left as they were, and the file was
        never written.

        The order makes the rename the commit point: everything that can refuse the change
        (validation, planning, writing the new text, the cycle) comes before it, so a
        refusal leaves nothing to undo. The rename itself failing after the cycle took the
        change (an I/O error, the folder made read-only in that moment) is the one case
        left: the cycle is taken back to what runs now, which the file still says.
        """
        started = self._cycle.started_profile
        with self._update_lock:
            if self.moving():
                raise MoveInProgress("the trolley is moving: change refused (try again at rest)")
            edit = edit_profile_file(self.profile_path, tables, how)
            planned = plan_profile(running_profile(started, edit.profile))
            staged = stage_text(self.profile_path, edit.text)
            try:
                previous = self._take(planned)
            except BaseException:
                staged.discard()
                raise
            try:
                staged.commit()
            except OSError:
                self._cycle.restore(previous)
                raise
            old, self.profile = self.profile, edit.profile
            changed = {field: applies(field) for field in changed_fields(old, edit.profile)}
            return ProfileChange(edit.profile, changed, self.restart_fields, old)

    def _take(self, planned: PlannedProfile) -> PlannedProfile:
        """Have the cycle take ``planned``; what it ran before. Raises unless it did."""
        previous = self._cycle.config
        answer = self._cycle.reconfigure(planned)
        if answer.outcome == "moving":
            raise MoveInProgress("a move started while the change was being made")
        if answer.outcome != "accepted":
            raise RuntimeError(f"the control cycle could not take the change: {answer.detail}")
        return previous
