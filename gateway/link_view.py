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
- ``failing``: connected, but every request since the previous observation failed (a
  PLC answering exceptions, or answering nothing); back to connected at the first
  observation with a request that got through (warn; bad while the link fault is
  latched). A single late answer among good ones is not failing: that is a busy host;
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
    """Fed a snapshot every ``POLL_S`` (by ``gateway.state_events``), so each observation
    spans a few cycles' requests; ``latest`` is the newest view, for GET state."""

    def __init__(self, clock: Callable[[], float] = time.time) -> None:
        self._clock = clock
        self._condition: Condition | None = None
        self._since: float | None = None
        self._ever_connected = False
        self._counted: tuple[int, int] | None = None  # requests, errors when last observed
        self._failing = False
        self._latest: LinkView | None = None

    def latest(self, snapshot: ServiceSnapshot) -> LinkView:
        """The newest view; ``snapshot``'s own before the first observation."""
        return self._latest if self._latest is not None else self.observe(snapshot)

    def observe(self, snapshot: ServiceSnapshot) -> LinkView:
        now = self._clock()
        link = snapshot.link
        self._count(link.requests, link.errors)
        connected = link.state == "connected"
        self._ever_connected |= connected
        latched = snapshot.supervisor.fault is FaultCode.LINK_LOST
        condition = self._condition_of(snapshot, connected, latched)
        if condition != self._condition:
            self._since = None if self._condition is None else now
            self._condition = condition
        self._latest = LinkView(
            condition=condition,
            since=self._since,
            level=_level(condition, latched),
            last_error=link.last_error,
        )
        return self._latest

    def _count(self, requests: int, errors: int) -> None:
        """Failing: every request since the last observation failed (every failure, a
        timeout too, counts as an error); no request since then: as it was."""
        if self._counted is not None:
            sent, failed = requests - self._counted[0], errors - self._counted[1]
            if failed > 0 and failed >= sent:
                self._failing = True
            elif sent > failed:
                self._failing = False
        self._counted = (requests, errors)

    def _condition_of(self, snapshot: ServiceSnapshot, connected: bool, latched: bool) -> Condition:
        if not snapshot.process.running:
            return "no_cycle"
        if not connected:
            return "lost" if self._ever_connected else "connecting"
        if self._failing:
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
