"""A crane's latched fault as an OPC UA alarm: an OffNormalAlarmType condition with Acknowledge.

asyncua 2.1 generates events of any type (``EventGenerator``) and keeps the retained
ones for ConditionRefresh, but it has no condition state machine and no Acknowledge: the
part of OPC 10000-9 an alarm client needs is here, on top of its event generator.

- **Active** while a fault is latched: the Message is 'fault 3: e-stop opened' (its code
  and text), Severity 800. A different fault latched over it is a new event of the same
  condition, unacknowledged again.
- **Acknowledge** (the standard method i=9111 on the condition's id, ``CraneNodes.fault``)
  with the EventId of the condition's newest event sets AckedState true and sends that as
  an event of its own. A stale EventId answers BadEventIdUnknown, a second Acknowledge
  BadConditionBranchAlreadyAcked. Who may acknowledge is decided by the caller
  (``gateway.north.opcua_north``): an operator, as for Stop.
- **Retain** while active or unacknowledged, so ConditionRefresh (asyncua's, which
  resends the retained events; ``OpcUaNorth`` binds it) shows what an operator still has
  to see; a fault that clears after it was acknowledged ends the condition's retention
  (Retain false, Active false).

The condition's object (``Fault``) is a plain object, not an instance of
OffNormalAlarmType: its state is in its events, which is where alarm clients read it.

The events are sent from the Server object (where alarm clients subscribe) with the
crane's object as SourceNode and its name as SourceName; ConditionName is 'Fault'.
"""

from __future__ import annotations

import logging
from datetime import UTC, datetime

from asyncua import Node, Server, ua
from asyncua.server.event_generator import EventGenerator

from gateway.codes import FaultCode

log = logging.getLogger(__name__)
_TRANSITION_TIMES = ("ActiveState/TransitionTime", "AckedState/TransitionTime")
FAULT_SEVERITY = 800  # OPC 10000-9: 801-1000 is 'high'; a latched fault stops the crane


class AlarmRefused(Exception):
    """An Acknowledge the condition cannot take (its status code says why)."""

    def __init__(self, status: int, reason: str) -> None:
        super().__init__(reason)
        self.status = status


class FaultAlarm:
    """One crane's fault condition, fed the latched fault every update."""

    def __init__(self, generator: EventGenerator, condition: Node, crane: Node, name: str):
        self._generator = generator
        self.condition = condition
        self._fault = FaultCode.NONE
        self._acked = True
        event = generator.event
        event.SourceNode = crane.nodeid
        event.SourceName = name
        event.NodeId = condition.nodeid  # the ConditionId
        event.ConditionName = "Fault"
        event.BranchId = ua.NodeId()
        event.Severity = FAULT_SEVERITY
        for name in _TRANSITION_TIMES:  # asyncua types them UtcTime's NodeId, no VariantType
            event.data_types[name] = ua.VariantType.DateTime
        self._set_state(active=False, acked=True, retain=False, when=datetime.now(UTC))

    @classmethod
    async def create(cls, server: Server, condition: Node, crane: Node, name: str) -> FaultAlarm:
        generator = await server.get_event_generator(
            ua.ObjectIds.OffNormalAlarmType, ua.ObjectIds.Server
        )
        return cls(generator, condition, crane, name)

    @property
    def active(self) -> bool:
        return self._fault is not FaultCode.NONE

    @property
    def acked(self) -> bool:
        return self._acked

    @property
    def event_id(self) -> bytes:
        """The newest event's id (what Acknowledge must name)."""
        return bytes(self._generator.event.EventId.Value)

    async def update(self, fault: FaultCode, text: str) -> None:
        """Take the latched fault of the newest record; an event when it changed."""
        if fault is self._fault:
            return
        self._fault = fault
        now = datetime.now(UTC)
        if fault is FaultCode.NONE:
            self._set_state(active=False, acked=self._acked, retain=not self._acked, when=now)
            message = "fault cleared"
        else:
            self._set_state(active=True, acked=False, retain=True, when=now)
            message = f"fault {int(fault)}: {text}"
        await self._generator.trigger(now, message)

    async def acknowledge(self, event_id: bytes, comment: str) -> None:
        """Acknowledge the newest event; ``AlarmRefused`` with the status if it cannot."""
        if event_id != self.event_id:
            raise AlarmRefused(ua.StatusCodes.BadEventIdUnknown, "not the condition's newest event")
        if self._acked:
            already = ua.StatusCodes.BadConditionBranchAlreadyAcked
            raise AlarmRefused(already, "already acknowledged")
        now = datetime.now(UTC)
        self._set_state(active=self.active, acked=True, retain=self.active, when=now)
        self._generator.event.Comment = ua.LocalizedText(comment)
        text = self._generator.event.Message.Text
        await self._generator.trigger(now, f"{text} (acknowledged)")

    def _set_state(self, *, active: bool, acked: bool, retain: bool, when: datetime) -> None:
        """The condition's state variables, each TransitionTime where its state changed."""
        event = self._generator.event
        if active != getattr(event, "ActiveState/Id", None):
            setattr(event, "ActiveState/TransitionTime", when)
        if acked != getattr(event, "AckedState/Id", None):
            setattr(event, "AckedState/TransitionTime", when)
        self._acked = acked
        setattr(event, "EnabledState/Id", True)
        event.EnabledState = ua.LocalizedText("Enabled")
        setattr(event, "ActiveState/Id", active)
        event.ActiveState = ua.LocalizedText("Active" if active else "Inactive")
        setattr(event, "AckedState/Id", acked)
        event.AckedState = ua.LocalizedText("Acknowledged" if acked else "Unacknowledged")
        event.Retain = retain
