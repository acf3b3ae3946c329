"""Who an OPC UA session is: channel, client certificate, user name and token, role.

asyncua 2.1 checks a client's certificate only against what the client claims in
CreateSession, and lets a session be activated on a SecurityPolicy#None channel (meant
for GetEndpoints) even where no None endpoint is offered (the soft-PLC's
``sim_plant.opcua_security`` found the same). ``NorthUserManager`` sees the certificate
the channel was actually secured with and is the one place that refuses: a None channel
unless None is configured, a certificate not on the trust list, an unknown user or
token, an anonymous session unless allowed.

A method callback in asyncua is given the object and the arguments, not the session, so
``NorthSession.call`` puts the calling session's user in ``CALLER`` for the callbacks it
runs (they are coroutines awaited in its task, so the context is theirs). Every admitted
session has asyncua's plain User role: asyncua's Admin role would bypass the access
levels that keep every variable read-only.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from contextvars import ContextVar
from dataclasses import dataclass
from typing import Any

from asyncua import ua
from asyncua.crypto.permission_rules import User, UserRole
from asyncua.server.internal_server import InternalServer
from asyncua.server.internal_session import InternalSession
from asyncua.server.user_managers import UserManager

from gateway.logs import rate_limit
from gateway.north.opcua_trust import TrustList
from gateway.tokens import Identity, Role, TokenStore

log = logging.getLogger(__name__)
rate_limit(log)
_ANONYMOUS = User(role=UserRole.Anonymous)  # asyncua's user of a session not yet activated


@dataclass
class NorthUser(User):
    """An admitted session's user: ``identity`` None for an anonymous session."""

    identity: Identity | None = None


CALLER: ContextVar[User | None] = ContextVar("opcua_caller", default=None)


class NorthUserManager(UserManager):
    """ActivateSession's gate (see the module's docstring).

    ``users``: the names that may log in, each with at most its role (None: every token
    of ``tokens`` with its own role). ``trusted``: the client certificates admitted;
    ``require_certificate``: refuse a channel with none (no None endpoint configured).
    """

    def __init__(
        self,
        tokens: TokenStore | None,
        users: Mapping[str, Role] | None,
        trusted: TrustList,
        *,
        require_certificate: bool,
        allow_anonymous: bool,
    ) -> None:
        self._tokens = tokens
        self._users = users
        self._trusted = trusted
        self._require_certificate = require_certificate
        self._allow_anonymous = allow_anonymous

    def get_user(
        self,
        iserver: Any,
        username: str | None = None,
        password: str | None = None,
        certificate: bytes | None = None,
    ) -> User | None:
        if not certificate and self._require_certificate:
            log.warning("refused a session on a channel without a certificate")
            return None
        if certificate and not self._trusted.admits(certificate):
            log.warning("refused a session: client certificate not on the trust list")
            return None
        if not username:
            if not self._allow_anonymous:
                log.warning("refused an anonymous session (allow_anonymous is off)")
                return None
            return NorthUser(role=UserRole.User)
        identity = self._identify(username, password)
        if identity is None:
            log.warning("refused a session for user %r: unknown user or wrong token", username)
            return None
        return NorthUser(role=UserRole.User, name=username, identity=identity)

    def _identify(self, username: str, password: str | None) -> Identity | None:
        if self._tokens is None or not password:
            return None
        identity = self._tokens.identify(password)
        if identity is None or identity.name != username:
            return None
        if self._users is None:
            return identity
        cap = self._users.get(username)
        if cap is None:
            return None
        return identity if cap.allows(identity.role) else Identity(username, cap)


class NorthSession(InternalSession):
    """A session whose method calls tell their callbacks who calls (``CALLER``)."""

    async def call(self, params: list[ua.CallMethodRequest]) -> list[ua.CallMethodResult]:
        token = CALLER.set(self.user)
        try:
            return await super().call(params)
        finally:
            CALLER.reset(token)


class NorthInternalServer(InternalServer):
    """asyncua's internal server with `NorthSession` sessions."""

    def create_session(
        self, name: str, user: User = _ANONYMOUS, external: bool = False
    ) -> NorthSession:
        return NorthSession(
            self, self.aspace, self.subscription_service, name, user=user, external=external
        )


def caller_identity() -> Identity | None:
    """Who the method call being handled comes from (None: an anonymous session)."""
    user = CALLER.get()
    return user.identity if isinstance(user, NorthUser) else None
