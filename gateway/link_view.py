"""The PLC link as it is, for the operator: connected, lost since when, and how it fits
the fault.

The cycle reports the link's *connection* state (``LinkStatus.state``). On its own that
misleads: after a loss the connection comes back while the fault "PLC link lost" stays
latched until a reset, and the dashboard showed a green "connected" under a red "Fault:
PLC link lost"; a PLC that answers every request with an exception keeps its connection
while nothing gets through. This module, in the API process, combines the connection
state with the latched fault and the link's error counters into one condition, and keeps
since when that condition holds (the dashboard says "lost since 14:02:07"):

- ``connected``: connected, requests get through, no link fault latched (ok);
- ``connected_fault_latched``: connected again, the fault "PLC link lost" still latched:
  the crane stays stopped until a reset (warn);
- ``failing``: connected, but the error or timeout count rose within ``FAILING_S``
  (warn; bad while the link fault is latched);
- ``lost``: no connection since it was lost, the gateway retrying (bad);
- ``connecting``: not connected yet since this API process started (warn);
- ``no_cycle``: the control cycle process does not run, so nothing talks to the PLC (bad).

``since`` is the time (unix seconds) at which this process first saw the condition, null
for one that held when it started watching; it is observed every ``POLL_S`` of
``gateway.state_events``, so it is late by at most that.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Literal

from pydantic import BaseModel, Field

from gateway.codes import FaultCode
from gateway.service import ServiceSnapshot

FAILING_S = 1.0  # a rising error count this recent means requests fail now
Condition = Literal[
    "connected", "connected_fault_latched", "failing", "lost", "connecting", "no_cycle"
]
Level = Literal["ok", "warn", "bad"]


class LinkView(BaseModel):
    condition: Condition
    since: float | None = Field(
        description="unix time from which the condition holds (as the API saw it); null: "
        "it held when the API started watching"
    )
    level: Level = Field(description="the colour the dashboard shows it in")
    last_error: str = Field(description="the link's last error, as the cycle reported it")


class LinkTracker:
    """Fed every snapshot; ``view`` is the newest condition and since when it holds."""

    def __init__(self, clock: Callable[[], float] = time.time) -> None:
        self._clock = clock
        self._condition: Condition | None = None
        self._since: float | None = None
        self._ever_connected = False
        self._failures: int | None = None
        self._failed_at = -float("inf")

    def observe(self, snapshot: ServiceSnapshot) -> LinkView:
        now = self._clock()
        link = snapshot.link
        failures = link.errors + link.timeouts
        if self._failures is not None and failures > self._failures:
            self._failed_at = now
        self._failures = failures
        connected = link.state == "connected"
        self._ever_connected |= connected
        latched = snapshot.supervisor.fault is FaultCode.LINK_LOST
        condition = self._condition_of(snapshot, connected, latched, now)
        if condition != self._condition:
            self._since = None if self._condition is None else now
            self._condition = condition
        return LinkView(
            condition=condition,
            since=self._since,
            level=_level(condition, latched),
            last_error=link.last_error,
        )

    def _condition_of(
        self, snapshot: ServiceSnapshot, connected: bool, latched: bool, now: float
    ) -> Condition:
        if not snapshot.process.running:
            return "no_cycle"
        if not connected:
            return "lost" if self._ever_connected else "connecting"
        if now - self._failed_at <= FAILING_S:
            return "failing"
        return "connected_fault_latched" if latched else "connected"


def _level(condition: Condition, latched: bool) -> Level:
    if condition == "connected":
        return "ok"
    if condition in ("connected_fault_latched", "connecting"):
        return "warn"
    if condition == "failing":
        return "bad" if latched else "warn"
    return "bad"
