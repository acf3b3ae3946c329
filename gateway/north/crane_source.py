"""One crane as every northbound view sees it: a name on the site and its service.

The name is the crane's key north (an OPC UA object's browse name, a Sparkplug B device
id): the profile's name unless a site names it otherwise. A view reads the crane only
through ``snapshot`` (the newest cycle's record, from shared memory: reading it never
waits for a cycle) and the running profile, and commands it only through
``gateway.north.commands``, so what it shows and does is what REST shows and does, and
records it where REST records that crane's commands.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import TYPE_CHECKING

from gateway.service import GatewayService, ServiceSnapshot

if TYPE_CHECKING:
    from gateway.api.actions import Actions

# Safe as an OPC UA browse name, a Sparkplug B device id and a URL segment alike.
CRANE_NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"


@dataclass(frozen=True)
class NorthCrane:
    name: str
    service: GatewayService
    actions: Actions | None = None
    """The crane's own record of commands (its REST app's: its events, its audit lines
    naming it), so that a Stop from the north shows in that crane's ``/events``; None:
    the view's own (a one-crane gateway's app's)."""

    def __post_init__(self) -> None:
        if not re.fullmatch(CRANE_NAME_PATTERN, self.name):
            raise ValueError(
                f"crane name {self.name!r}: letters, digits, '_', '.', '-' (1-64, "
                "not starting with a sign): it is an OPC UA browse name and a Sparkplug B id"
            )

    def snapshot(self) -> ServiceSnapshot:
        return self.service.snapshot()
