"""Who may write the soft-PLC's output nodes over OPC UA: one session, by the ownership rule.

The rule is `sim_plant.output_owner`'s, as over Modbus; here the owner is a *session* (it
survives a client's reconnect that reactivates it, as OPC UA meant sessions to). asyncua has
no per-session write hook, so the server's sessions are a subclass of its own
(``PlcInternalServer.create_session``) whose Write asks ``OutputGate`` first, and whose
close releases the outputs (they go safe); its reads and writes first bring the output nodes
up to the safe values the PLC wrote, so that no client sees a lost owner's last write. A
Write that touches an output node and is refused is refused whole: every node of it answers
**BadUserAccessDenied**, the status OPC UA gives a user who may not write a node (the other
nodes a client may write are none: inputs and sensors are read-only), and nothing of it is
stored or reaches the process image.

Which sessions may own at all: on a secured endpoint with users (`ServerSecurity`), the
gateway's user(s) only (``output_users``); on policy None (the lab profile) and with
anonymous sessions any session may, first come, so a second session, anonymous or not,
never writes while the owner's heartbeat moves.
"""

from __future__ import annotations

import logging
from collections.abc import Awaitable, Callable, Collection
from typing import Any

from asyncua import ua
from asyncua.crypto.permission_rules import User, UserRole
from asyncua.server.internal_server import InternalServer
from asyncua.server.internal_session import InternalSession

from sim_plant.log_limit import RateLimitedLog
from sim_plant.output_owner import Refusal
from sim_plant.process_image import ProcessImage

_logger = logging.getLogger(__name__)
_ANONYMOUS = User(role=UserRole.Anonymous)  # asyncua's default user of a new session
_DENIED = ua.UInt32(ua.StatusCodes.BadUserAccessDenied)


class OutputGate:
    """The ownership rule for Writes to ``outputs`` (node ids), ``heartbeat`` among them,
    of ``heartbeat_type``: only a heartbeat of its node's type beats (a mistyped one, which
    the server refuses, claims nothing).

    ``users``: the user names that may own the outputs (None: any admitted session).
    ``write_safe`` brings the output nodes up to the image's safe values, if the PLC made
    them safe since; awaited before any output write is judged. Refusals are logged through
    ``log``, rate-limited: a rogue may write on every request.
    """

    def __init__(
        self,
        image: ProcessImage,
        outputs: Collection[ua.NodeId],
        heartbeat: ua.NodeId,
        heartbeat_type: ua.VariantType,
        users: Collection[str] | None,
        write_safe: Callable[[], Awaitable[None]],
    ) -> None:
        self._image = image
        self._outputs = frozenset(outputs)
        self._heartbeat = heartbeat
        self._heartbeat_type = heartbeat_type
        self._users = None if users is None else frozenset(users)
        self.write_safe = write_safe
        self.log = RateLimitedLog(_logger)

    async def refusal(self, session: InternalSession, params: ua.WriteParameters) -> Refusal | None:
        """Why ``session`` may not carry out ``params`` (None: it may)."""
        items = params.NodesToWrite
        if not any(item.NodeId in self._outputs for item in items):
            return None
        await self.write_safe()
        ownership, peer = self._image.ownership, session_peer(session)
        if self._users is not None and session.user.name not in self._users:
            refusal: Refusal | None = ownership.refuse(peer, Refusal.NOT_PERMITTED)
        else:
            held = self._image.outputs.heartbeat
            beats = any(
                item.NodeId == self._heartbeat and self._beat(item, held)
                for item in items
                if item.AttributeId == ua.AttributeIds.Value
            )
            refusal = ownership.admit(session, peer, beats)
        if refusal is not None:
            self.log.warning("refused an output write from %s: %s", peer, refusal)
        return refusal

    def _beat(self, item: ua.WriteValue, held: int) -> bool:
        variant = item.Value.Value
        return (
            variant is not None
            and variant.VariantType == self._heartbeat_type
            and variant.Value != held
        )

    def release(self, session: InternalSession) -> None:
        self._image.release_owner(session)


def session_peer(session: InternalSession) -> str:
    """How the operator API and the log name a session: its client's address and user."""
    name = session.name
    address = f"{name[0]}:{name[1]}" if isinstance(name, tuple) else str(name)
    return f"{address} (user {session.user.name or 'anonymous'})"


class PlcSession(InternalSession):
    """A client's session whose output writes pass the gate, whose reads see the safe
    outputs the PLC wrote, and whose close releases the outputs."""

    iserver: PlcInternalServer

    async def read(self, params: ua.ReadParameters) -> list[ua.DataValue]:
        if self.iserver.gate is not None:
            await self.iserver.gate.write_safe()
        return await super().read(params)

    async def write(self, params: ua.WriteParameters) -> list[ua.StatusCode]:
        gate = self.iserver.gate
        refusal = None if gate is None else await gate.refusal(self, params)
        if refusal is not None:
            return [ua.StatusCode(_DENIED) for _ in params.NodesToWrite]
        return await super().write(params)

    async def close_session(self, delete_subs: bool = True) -> None:
        await super().close_session(delete_subs)
        if self.iserver.gate is not None:
            self.iserver.gate.release(self)


class PlcInternalServer(InternalServer):
    """asyncua's internal server with `PlcSession` sessions; ``gate`` is set once the output
    nodes exist (None before: the server does not listen yet)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.gate: OutputGate | None = None

    def create_session(
        self, name: str, user: User = _ANONYMOUS, external: bool = False
    ) -> PlcSession:
        return PlcSession(
            self, self.aspace, self.subscription_service, name, user=user, external=external
        )
