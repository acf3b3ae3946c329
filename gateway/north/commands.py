"""Stop and Reset from a northbound client, decided and recorded as REST's are.

OPC UA method calls and Sparkplug B DCMDs are commands from a named user with a role, so
each is checked against that role, then recorded by the same ``Actions`` (event and audit
line, accepted or refused) that records REST's. Stop is never refused for a state: any
operator may always ask the crane to come to rest. Reset is refused unless the view
enables it, and while a cause is present that no reset acts on (as REST answers 409);
the verdict after the fault-reset pulse is the cycle's, shown in the next records.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from gateway.api.actions import Actions
from gateway.codes import FaultCode
from gateway.control.cycle_host import CycleUnavailable
from gateway.control.present_causes import ACKNOWLEDGED_BY_RESET, describe
from gateway.north.crane_source import NorthCrane
from gateway.tokens import Identity, Role

NorthCommand = Literal["stop", "reset"]


@dataclass(frozen=True)
class CommandOutcome:
    """What became of a command: sent, or refused and why (the client is told this)."""

    command: NorthCommand
    sent: bool
    reason: str = ""


class NorthCommands:
    """The one way a northbound view commands a crane (``via``: "opcua", "mqtt")."""

    def __init__(self, actions: Actions, via: str, reset_enabled: bool) -> None:
        self._actions = actions
        self._via = via
        self.reset_enabled = reset_enabled

    def stop(self, crane: NorthCrane, who: Identity) -> CommandOutcome:
        """Ask ``crane`` to come to rest with its anti-sway profile, for ``who``."""
        target = self._target(crane, "stop")
        with self._of(crane).audit.request(who, target):  # its intent first, as REST's
            return self._stop(crane, who, target)

    def reset(self, crane: NorthCrane, who: Identity) -> CommandOutcome:
        """Pulse ``crane``'s fault reset, for ``who``, where enabled and a reset can act."""
        target = self._target(crane, "reset")
        with self._of(crane).audit.request(who, target):
            return self._reset(crane, who, target)

    def _of(self, crane: NorthCrane) -> Actions:
        """Where ``crane``'s commands are recorded: its own, else the view's."""
        return crane.actions or self._actions

    def _stop(self, crane: NorthCrane, who: Identity, target: str) -> CommandOutcome:
        if not who.role.allows(Role.OPERATOR):
            return self._refuse(crane, who, "stop", target, f"{who.role} may not stop the crane")
        before = crane.snapshot().supervisor.state.name
        try:
            crane.service.request_stop()
        except CycleUnavailable as error:
            return self._refuse(crane, who, "stop", target, str(error))
        self._of(crane).command(who, target, f"stop requested via {self._via}", old=before)
        return CommandOutcome("stop", sent=True)

    def _reset(self, crane: NorthCrane, who: Identity, target: str) -> CommandOutcome:
        if not self.reset_enabled:
            return self._refuse(
                crane, who, "reset", target, f"reset via {self._via} is not enabled"
            )
        if not who.role.allows(Role.OPERATOR):
            return self._refuse(crane, who, "reset", target, f"{who.role} may not reset the crane")
        now = crane.snapshot().supervisor
        blocking = [cause for cause in now.present if cause.code not in ACKNOWLEDGED_BY_RESET]
        if now.fault is not FaultCode.NONE and blocking:
            reason = f"a cause no reset clears: {describe(blocking)}"
            return self._refuse(crane, who, "reset", target, reason)
        try:
            crane.service.request_reset()
        except CycleUnavailable as error:
            return self._refuse(crane, who, "reset", target, str(error))
        before = f"fault {now.fault.value}: {now.fault_text}"
        self._of(crane).command(who, target, f"fault reset requested via {self._via}", old=before)
        return CommandOutcome("reset", sent=True)

    def _target(self, crane: NorthCrane, command: NorthCommand) -> str:
        return f"{self._via}:{crane.name}/{command}"

    def _refuse(
        self, crane: NorthCrane, who: Identity, command: NorthCommand, target: str, reason: str
    ) -> CommandOutcome:
        self._of(crane).refused(who, "command", target, reason)
        return CommandOutcome(command, sent=False, reason=reason)
