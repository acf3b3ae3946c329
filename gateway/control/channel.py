"""The narrow channel between the gateway (API process) and its cycle process.

Everything that crosses the command pipe is one of these frozen dataclasses, pickled by
``multiprocessing.Connection``. Telemetry and status do not cross here: the cycle writes
them into shared memory every cycle (see ``cycle_record``), so the pipe carries only what
an operator or a configuration change asks for, and the answers to it. A configuration
crosses as the gateway checked it, a ``PlannedProfile`` (the validated profile and every
payload's plan, 13-18 kB pickled for the bundled profiles): the cycle process takes it as
it arrives, without validating or planning it again.

Gateway -> cycle: ``Stop``, ``Reset``, ``Settle``, ``SelectPayload``, ``Reconfigure``, ``Shutdown``.
Cycle -> gateway: ``Started`` once it cycles, ``StartFailed`` if it cannot, and one
``ReconfigureAnswer`` per ``Reconfigure``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from gateway.control.payload_plans import PlannedProfile
from gateway.control.realtime import RealtimeConfig, RealtimeReport
from gateway.control.shared_planner import PlannerAddress


@dataclass(frozen=True)
class Stop:
    """Decelerate to rest with the anti-sway profile."""


@dataclass(frozen=True)
class Reset:
    """Clear a latched fault once its cause is gone."""


@dataclass(frozen=True)
class Settle:
    """Damp the swing present at rest (``Supervisor.request_settle``)."""


@dataclass(frozen=True)
class SelectPayload:
    """Plan for this payload from the next time the trolley is at rest."""

    payload_id: int


@dataclass(frozen=True)
class Reconfigure:
    """Take this configuration (validated and planned by the gateway, not yet saved: it is
    saved once taken) at a cycle boundary, at rest; or refuse it, and the gateway saves
    nothing."""

    request_id: int
    config: PlannedProfile


@dataclass(frozen=True)
class Shutdown:
    """Stop cycling, write safe outputs once, close the link and exit."""


Command = Stop | Reset | Settle | SelectPayload | Reconfigure | Shutdown


@dataclass(frozen=True)
class Started:
    pid: int
    realtime: RealtimeReport


@dataclass(frozen=True)
class StartFailed:
    reason: str


@dataclass(frozen=True)
class ReconfigureAnswer:
    request_id: int
    outcome: Literal["accepted", "moving", "failed"]
    detail: str = ""


Report = Started | StartFailed | ReconfigureAnswer


@dataclass(frozen=True)
class CycleArgs:
    """What a cycle process starts from."""

    config: PlannedProfile
    epoch: float  # time.monotonic() the gateway started at: sample times count from it
    realtime: RealtimeConfig
    payload_requested: int | None  # the payload REST selected (None: the PLC selects)
    restarted_after: str | None  # why the previous cycle process ended (None: first start)
    planner: PlannerAddress | None = None  # the site's shared planner (None: a worker of its own)
