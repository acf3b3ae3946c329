"""The northbound OPC UA server: the site's cranes as a view of their newest records.

``OpcUaNorth(config, cranes, actions)`` serves one object per crane under
``Objects/Cranes`` (``gateway.north.opcua_model``), each crane's latched fault as an alarm
(``gateway.north.opcua_alarms``) and its Stop and Reset methods. It shares the event loop
of the REST API, so nothing here waits: an update reads each crane's newest record (from
shared memory, ``NorthCrane.snapshot``) and writes only the values that changed into the
address space (a dictionary write each; subscriptions get data changes by exception),
``update_hz`` times a second. A crane whose record cannot be read (its service failing)
is logged, rate-limited, and shows CycleRunning false; the loop goes on for the others.
Measured on the two-axis lab rig (this 2-core host, under other load): a pass costs
0.4-2 ms per crane, most of it ``GatewayService.snapshot`` decoding a fresh record (about
1 ms); building the values and comparing them takes tens of microseconds, and a moving
crane writes about 4-5 values a pass. At 10 Hz that is 0.4-2 % of a core per crane.

Method calls map the session's user to the gateway's ``Identity`` (``opcua_access``),
with the crane's role where the site narrows it, and go through ``NorthCommands``, which
decides and audits them as REST's. A call refused answers a Bad status, the reason in
the log and the audit: BadUserAccessDenied for a role (anonymous included, audited as
REST's anonymous refusals are), BadRequestNotAllowed for Reset where not enabled,
BadInvalidState where a present cause blocks a reset or the cycle cannot take it.
Acknowledge needs an operator too and is recorded as a command.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from types import TracebackType
from typing import Any

from asyncua import Server, ua
from cryptography import x509

from gateway.api.actions import Actions
from gateway.logs import rate_limit
from gateway.north.commands import CommandOutcome, NorthCommand, NorthCommands
from gateway.north.crane_source import NorthCrane
from gateway.north.opcua_access import (
    NorthInternalServer,
    NorthUserManager,
    caller_identity,
)
from gateway.north.opcua_alarms import AlarmRefused, FaultAlarm
from gateway.north.opcua_config import NO_SECURITY, SIGN_AND_ENCRYPT, OpcUaNorthConfig
from gateway.north.opcua_model import (
    CraneNodes,
    MethodCallback,
    Namespaces,
    Value,
    add_crane,
    crane_values,
)
from gateway.north.opcua_trust import TrustList
from gateway.plc.opcua_codec import node_id
from gateway.tokens import Identity, Role, TokenStore

log = logging.getLogger(__name__)
rate_limit(log)
SERVER_APPLICATION_URI = "urn:crane-gateway:north:server"
_POLICIES = {
    SIGN_AND_ENCRYPT: ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt,
    NO_SECURITY: ua.SecurityPolicyType.NoSecurity,
}
REFRESH_SEVERITY = 100
_ACKNOWLEDGE = node_id(ua.ObjectIds.AcknowledgeableConditionType_Acknowledge, 0)


@dataclass
class UpdateStats:
    """What the update loop cost: passes over every crane, values written, time spent."""

    passes: int = 0
    writes: int = 0
    busy_s: float = 0.0


@dataclass
class _Crane:
    source: NorthCrane
    nodes: CraneNodes
    alarm: FaultAlarm
    commands: NorthCommands
    last: dict[str, Value]


def application_uri(certificate: Path | None) -> str:
    """The server's ApplicationUri: its certificate's (a client checks that they match),
    so that each host of a site, with a certificate of its own, is a server of its own to
    an aggregator; ``SERVER_APPLICATION_URI`` for a certificate that names none, or none."""
    if certificate is None:
        return SERVER_APPLICATION_URI
    data = certificate.read_bytes()
    try:
        parsed = x509.load_der_x509_certificate(data)
    except ValueError:
        parsed = x509.load_pem_x509_certificate(data)
    try:
        names = parsed.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return SERVER_APPLICATION_URI
    uris = names.get_values_for_type(x509.UniformResourceIdentifier)
    return uris[0] if uris else SERVER_APPLICATION_URI


class OpcUaNorth:
    """The server's lifecycle (``start``/``stop``, or ``async with``) and its update loop.

    ``tokens``: who may log in (default: the config's ``token_file``, read as the API
    reads it). ``endpoint`` is the URL it serves, with the port it bound (``port`` 0).
    """

    def __init__(
        self,
        config: OpcUaNorthConfig,
        cranes: Sequence[NorthCrane],
        actions: Actions,
        tokens: TokenStore | None = None,
    ) -> None:
        names = [crane.name for crane in cranes]
        if len(set(names)) != len(names):
            raise ValueError(f"crane names must be unique on a server: {names}")
        unknown = set(config.cranes) - set(names)
        if unknown:
            raise ValueError(f"cranes: {', '.join(sorted(unknown))} not among the site's cranes")
        self.config = config
        self._sources = list(cranes)
        self._actions = actions
        if tokens is None and config.token_file is not None:
            tokens = TokenStore(path=config.token_file)
        self._tokens = tokens
        self._server: Server | None = None
        self._loop: asyncio.Task[None] | None = None
        self._cranes: dict[str, _Crane] = {}
        self._by_condition: dict[ua.NodeId, _Crane] = {}
        self.endpoint = ""
        self.stats = UpdateStats()

    async def __aenter__(self) -> OpcUaNorth:
        await self.start()
        return self

    async def __aexit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.stop()

    @property
    def server(self) -> Server:
        assert self._server is not None, "the server exists once started"
        return self._server

    async def start(self) -> None:
        """Build the address space at each crane's newest record, then listen.

        Not free on the shared loop: asyncua builds its standard address space here, 1.4-1.8
        s of CPU on this host (measured), so start the server before the API serves, not
        while a crane is being operated through it.
        """
        config = self.config
        trusted = TrustList(config.trusted_clients)  # re-read when it changes
        users = NorthUserManager(
            self._tokens,
            config.users,
            trusted,
            require_certificate=NO_SECURITY not in config.security_policies,
            allow_anonymous=config.allow_anonymous,
        )
        internal = NorthInternalServer(user_manager=users)
        # ConditionRefresh (an alarm client's first call): asyncua binds it only when asked,
        # the value being the Severity of its RefreshStart / RefreshEnd events
        internal.bind_condition_methods = REFRESH_SEVERITY
        server = Server(iserver=internal)
        await server.init()
        server.allow_remote_admin(False)
        server.set_endpoint(f"opc.tcp://{_netloc(config.host, config.port)}/crane-gateway")
        server.set_server_name("crane-gateway")
        await server.set_application_uri(application_uri(config.certificate))
        if config.certificate is not None and config.private_key is not None:
            await server.load_certificate(str(config.certificate))
            await server.load_private_key(str(config.private_key))
        server.set_security_policy([_POLICIES[name] for name in config.security_policies])
        tokens: list[type] = [ua.UserNameIdentityToken]
        if config.allow_anonymous:
            tokens.append(ua.AnonymousIdentityToken)
        server.set_identity_tokens(tokens)
        self._server = server
        await self._build(server)
        server.iserver.isession.add_method_callback(_ACKNOWLEDGE, self._acknowledge)
        await server.start()
        self._bound(server)
        self._loop = asyncio.create_task(self._updates(), name="opcua-north-updates")
        log.info("OPC UA north serving %d crane(s) on %s", len(self._cranes), self.endpoint)

    async def _build(self, server: Server) -> None:
        ns = await Namespaces.register(server)
        folder = await server.nodes.objects.add_folder(
            node_id("Cranes", ns.ours), ua.QualifiedName("Cranes", ns.ours)
        )
        for source in self._sources:
            snapshot = source.snapshot()
            stop, reset = self._method(source.name, "stop"), self._method(source.name, "reset")
            nodes = await add_crane(folder, ns, source.name, snapshot, stop, reset)
            alarm = await FaultAlarm.create(server, nodes.fault, nodes.crane, source.name)
            enabled = self.config.crane_reset_enabled(source.name)
            commands = NorthCommands(self._actions, via="opcua", reset_enabled=enabled)
            crane = _Crane(source, nodes, alarm, commands, crane_values(snapshot))
            self._cranes[source.name] = crane
            self._by_condition[nodes.fault.nodeid] = crane
            await alarm.update(snapshot.supervisor.fault, snapshot.supervisor.fault_text)

    def _bound(self, server: Server) -> None:
        """The endpoint URL with the port bound, in every endpoint description too: clients
        that match the endpoint they connected to (node-opcua does) must find it."""
        port = server.bserver.port if server.bserver is not None else self.config.port
        url = f"opc.tcp://{_netloc(self.config.host, port)}/crane-gateway"
        for description in server.iserver.endpoints:
            description.EndpointUrl = url
        self.endpoint = url

    async def stop(self) -> None:
        if self._loop is not None:
            self._loop.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._loop
            self._loop = None
        if self._server is not None:
            await self._server.stop()
            self._server = None

    async def _updates(self) -> None:
        """``update`` every 1 / update_hz s until stopped; a pass that fails is logged and
        the next one runs (the view must outlive whatever one record holds)."""
        period = 1.0 / self.config.update_hz
        while True:
            await asyncio.sleep(period)
            try:
                await self.update()
            except Exception:
                log.exception("OPC UA north: an update failed")

    async def update(self) -> None:
        """One pass: every crane's newest record into its nodes and its alarm."""
        started = time.perf_counter()
        for crane in self._cranes.values():
            try:
                snapshot = crane.source.snapshot()
            except Exception:
                log.exception("crane %s: no record to show", crane.source.name)
                await self._write(crane, {"CycleRunning": (False, ua.VariantType.Boolean)})
                continue
            await self._write(crane, crane_values(snapshot))
            await crane.alarm.update(snapshot.supervisor.fault, snapshot.supervisor.fault_text)
        self.stats.passes += 1
        self.stats.busy_s += time.perf_counter() - started

    async def _write(self, crane: _Crane, values: dict[str, Value]) -> None:
        now = datetime.now(UTC)
        for key, value in values.items():
            if _same(crane.last.get(key), value):
                continue
            crane.last[key] = value
            node = crane.nodes.variables[key]
            variant = ua.Variant(value[0], value[1])
            # a plain datetime, as asyncua passes itself (its ua.DateTime: a codec marker class)
            data = ua.DataValue(variant, SourceTimestamp=now, ServerTimestamp=now)  # type: ignore[arg-type]
            await self.server.write_attribute_value(node.nodeid, data)
            self.stats.writes += 1

    def _method(self, name: str, command: NorthCommand) -> MethodCallback:
        """Crane ``name``'s Stop or Reset: a callback of its own, so that a call naming
        another object than its crane (asyncua does not check) is refused, not sent on."""

        async def call(parent: ua.NodeId) -> ua.StatusCode | list[Any]:
            return self._command(name, parent, command)

        return call

    def _command(
        self, name: str, parent: ua.NodeId, command: NorthCommand
    ) -> ua.StatusCode | list[Any]:
        crane = self._cranes[name]
        if parent != crane.nodes.crane.nodeid:
            return _status(ua.StatusCodes.BadMethodInvalid)
        who = self._who(name)
        if who is None:
            reason = f"an anonymous session may not {command}"
            log.warning("OPC UA %s on %s refused: %s", command, name, reason)
            audit = self._actions_of(crane.source).audit.begin(None, f"opcua:{name}/{command}")
            audit.outcome("refused", detail=reason)
            return _status(ua.StatusCodes.BadUserAccessDenied)
        run = crane.commands.stop if command == "stop" else crane.commands.reset
        outcome = run(crane.source, who)
        if outcome.sent:
            log.info("OPC UA %s on %s by %s (%s)", command, name, who.name, who.role)
            return []
        log.warning("OPC UA %s on %s by %s refused: %s", command, name, who.name, outcome.reason)
        return _status(_refusal_status(outcome, who, crane.commands))

    def _actions_of(self, source: NorthCrane) -> Actions:
        """Where ``source``'s commands are recorded: its own (a site's crane), else ours."""
        return source.actions or self._actions

    def _who(self, crane: str) -> Identity | None:
        identity = caller_identity()
        if identity is None:
            return None
        return Identity(identity.name, self.config.role_on(crane, identity.name, identity.role))

    async def _acknowledge(
        self, parent: ua.NodeId, event_id: ua.Variant, comment: ua.Variant
    ) -> ua.StatusCode | list[Any]:
        crane = self._by_condition.get(parent)
        if crane is None:  # Acknowledge on an object that is no condition of ours
            return _status(ua.StatusCodes.BadMethodInvalid)
        name = crane.source.name
        target = f"opcua:{name}/acknowledge"
        who = self._who(name)
        if who is None or not who.role.allows(Role.OPERATOR):
            reason = "only an operator may acknowledge the fault alarm"
            log.warning("OPC UA acknowledge on %s refused: %s", name, reason)
            if who is None:
                self._actions_of(crane.source).audit.begin(None, target).outcome(
                    "refused", detail=reason
                )
            else:
                self._actions_of(crane.source).refused(who, "command", target, reason)
            return _status(ua.StatusCodes.BadUserAccessDenied)
        text = comment.Value.Text if isinstance(comment.Value, ua.LocalizedText) else ""
        try:
            await crane.alarm.acknowledge(bytes(event_id.Value or b""), text or "")
        except AlarmRefused as refused:
            self._actions_of(crane.source).refused(who, "command", target, str(refused))
            return _status(refused.status)
        self._actions_of(crane.source).command(
            who, target, f"fault alarm acknowledged via opcua: {text}"
        )
        return []


def _refusal_status(outcome: CommandOutcome, who: Identity, commands: NorthCommands) -> int:
    """The status a refused call answers, by the same conditions NorthCommands checked."""
    if outcome.command == "reset" and not commands.reset_enabled:
        return ua.StatusCodes.BadRequestNotAllowed
    if not who.role.allows(Role.OPERATOR):
        return ua.StatusCodes.BadUserAccessDenied
    return ua.StatusCodes.BadInvalidState


def _status(code: int) -> ua.StatusCode:
    return ua.StatusCode(ua.UInt32(code))


def _same(old: Value | None, new: Value) -> bool:
    """Unchanged, NaN (no rope length yet) included: NaN != NaN would write every pass."""
    if old is None:
        return False
    a, b = old[0], new[0]
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return bool(a == b)


def _netloc(host: str, port: int) -> str:
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"
