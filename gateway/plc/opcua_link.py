"""The gateway's OPC UA client: the process image in one Read and one Write per cycle.

Reading nodes one by one costs a round trip each, so the NodeIds are resolved once per
connection (namespace index from the URI, which a PLC may renumber after a program
download) and every cycle sends one Read service call for all inputs and one Write for all
outputs, with Variants typed by the map. A polled Read beats a subscription here: it is a
single loopback round trip well under a millisecond, always returns the newest values,
and needs nothing re-created after a reconnect.

Failure handling follows ``PlcLink``: each request is bounded by the profile's
``request_timeout_s``; a timeout only fails its request (asyncua matches answers by request
id and drops a late one), whether failures add up to a lost link is ``LinkHealth``'s to
say. A dropped socket, a bad status on a node or a value of the wrong type drops the
connection at once: after a PLC program download the namespace may have been renumbered, and
only a new connection resolves it again. Values that arrive in good order but do not
validate as inputs are a wrong answer (``PlcAnswerError``) and keep the connection, as over
Modbus. Connecting is bounded by ``connect_timeout_s``, since asyncua would otherwise wait
for its own timeouts at every step of the handshake; ``PlcLink``'s task keeps the
connection, with its backoff. asyncua's own auto-reconnect stays off: it resumes the old
session and replays subscriptions, while a lost link here starts from scratch and sends
only what the next cycle writes.

Security: with a secure policy the server's certificate is checked against the profile's
pinned certificate or trust list (``gateway.plc.opcua_trust``) before the secure channel is
opened to it, so the user name and password only ever reach a verified server. A failed
connection says why in one line: which certificate check failed, a refused user name or
password, or which step got no answer in time.
"""

from __future__ import annotations

import asyncio
import logging
import os
import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass

from asyncua import Client, ua
from asyncua.client.ua_client import UaClientState
from asyncua.crypto import security_policies, uacrypto
from cryptography import x509

from gateway.plc.link import LinkError, PlcLink
from gateway.plc.maps import NodeEntry, OpcUaMap
from gateway.plc.opcua_codec import (
    data_type_id,
    entry_node_id,
    from_variant,
    namespaces_of,
    to_variant,
)
from gateway.plc.opcua_trust import ServerTrust
from gateway.plc.signal_names import inputs_from_signals, sensors_from_signals, signals_of_outputs
from gateway.plc.signals import PlantSensors, PlcInputs, PlcOutputs
from gateway.profiles import ControlConfig

_logger = logging.getLogger(__name__)
# asyncua warns "Future for request id N is already done" for every answer that arrives
# after our timeout gave up on it: a tolerated event here (see the failure policy), counted
# by the link itself.
logging.getLogger("asyncua.client.ua_client.UASocketProtocol").setLevel(logging.ERROR)

_SESSION_TIMEOUT_MS = 30_000
"""Short enough that the PLC drops a session we abandoned after a timeout within 30 s."""
_HEALTH_PROBE_S = 5.0
"""asyncua's own keep-alive read; the cycle's reads detect a dead link long before it."""
_IDENTITY_REFUSED = (
    ua.uaerrors.BadUserAccessDenied,
    ua.uaerrors.BadIdentityTokenInvalid,
    ua.uaerrors.BadIdentityTokenRejected,
)
"""ActivateSession's answers to an identity the server does not admit."""


def _read_parameters(
    node_ids: Sequence[ua.NodeId], attribute: ua.AttributeIds
) -> ua.ReadParameters:
    params = ua.ReadParameters()
    params.NodesToRead = [ua.ReadValueId(NodeId=node, AttributeId=attribute) for node in node_ids]
    params.TimestampsToReturn = ua.TimestampsToReturn.Neither
    return params


@dataclass(frozen=True)
class _Connection:
    """One live session and the requests prepared for its namespace index."""

    client: Client
    namespace_index: int
    read_inputs: ua.ReadParameters
    read_sensors: ua.ReadParameters
    output_ids: tuple[ua.NodeId, ...]


class OpcUaLink(PlcLink):
    """``PlcLink`` over OPC UA with the profile's node map and security settings."""

    def __init__(
        self, opcua_map: OpcUaMap, control: ControlConfig, *, connect_timeout_s: float = 2.0
    ) -> None:
        super().__init__(control, opcua_map.endpoint)
        self._map = opcua_map
        self._request_timeout = control.request_timeout_s
        self._connect_timeout = connect_timeout_s
        self._connection: _Connection | None = None

    @property
    def namespace_index(self) -> int | None:
        """The map namespace's index on the current connection, None while disconnected."""
        return self._connection.namespace_index if self.connected and self._connection else None

    async def _read_inputs(self) -> PlcInputs:
        values = await self._request(
            "read inputs", lambda c: c.client.uaclient.read(c.read_inputs), self._map.inputs
        )
        self.last_read = values
        return self._validated(inputs_from_signals, "read inputs", values)

    async def _write_outputs(self, outputs: PlcOutputs) -> None:
        values = signals_of_outputs(outputs)
        variants = [to_variant(entry, values[entry.signal]) for entry in self._map.outputs]

        async def write(connection: _Connection) -> list[ua.StatusCode]:
            params = ua.WriteParameters()
            params.NodesToWrite = [
                ua.WriteValue(
                    NodeId=node, AttributeId=ua.AttributeIds.Value, Value=ua.DataValue(variant)
                )
                for node, variant in zip(connection.output_ids, variants, strict=True)
            ]
            return await connection.client.uaclient.write(params)

        await self._request("write outputs", write, self._map.outputs)
        self.last_written = values

    async def read_sensors(self) -> PlantSensors | None:
        if not self._map.sensors:
            return None
        if not self.connected:
            raise self._not_connected("read sensors")
        values = await self._request(
            "read sensors", lambda c: c.client.uaclient.read(c.read_sensors), self._map.sensors
        )
        return self._validated(sensors_from_signals, "read sensors", values)

    async def _request(
        self,
        what: str,
        call: Callable[[_Connection], Awaitable[list[ua.DataValue] | list[ua.StatusCode]]],
        entries: Sequence[NodeEntry],
    ) -> dict[str, float | int | bool]:
        """Run one service call on the live connection; decode Read results per entry."""
        connection = self._connection
        assert connection is not None  # connected, so there is a connection
        generation = self._generation
        self.counters.requests += 1
        sent = time.perf_counter()
        try:
            async with asyncio.timeout(self._request_timeout):
                results = await call(connection)
            self.on_answer(time.perf_counter() - sent)
            return _decode(entries, results)
        except (TimeoutError, asyncio.CancelledError) as error:
            task = asyncio.current_task()
            if isinstance(error, asyncio.CancelledError) and task and task.cancelling():
                raise  # our own task is being cancelled: not a request failure
            # asyncua's wait_for2 raises a CancelledError subclass when the answer arrives
            # just as our timeout fires; asyncio.timeout does not turn that into TimeoutError.
            self.counters.timeouts += 1
            message = f"{what}: no answer within {self._request_timeout * 1000:.0f} ms"
            raise self._error(message) from None
        except Exception as error:  # any other failure means the connection is unusable
            raise self._fail(generation, f"{what}: {type(error).__name__}: {error}") from None

    async def _connect(self) -> None:
        generation = self._generation
        client = Client(
            self._map.endpoint, timeout=self._connect_timeout, watchdog_intervall=_HEALTH_PROBE_S
        )
        client.session_timeout = _SESSION_TIMEOUT_MS
        step = "asking for the server's endpoints"
        try:
            async with asyncio.timeout(self._connect_timeout):
                await self._configure_security(client)
                step = "opening the secure channel and session"
                if not self._map.security.secure:
                    step = "opening the session"
                await self._open_session(client)
                step = "checking the node map"
                connection = await self._prepare(client)
        except TimeoutError:
            await self._discard(client)
            ms = self._connect_timeout * 1000
            raise LinkError(f"no answer within {ms:.0f} ms while {step}") from None
        except BaseException:
            await self._discard(client)
            raise

        async def on_lost(error: Exception) -> None:
            self._drop(generation, f"connection lost: {error!r}")

        client.connection_lost_callback = on_lost
        self._connection = connection

    async def _disconnect(self) -> None:
        connection, self._connection = self._connection, None
        if connection is not None:
            await self._discard(connection.client)

    async def _configure_security(self, client: Client) -> None:
        """Secure policy: verify the server's certificate, then secure the channel to it.

        The certificate comes from the endpoint's description (GetEndpoints, no credentials
        involved) and must pass ``ServerTrust`` before the channel is opened encrypted to it;
        the user name and password go out only in ActivateSession on that channel.
        """
        security = self._map.security
        if security.secure:
            assert security.certificate and security.private_key  # OpcUaSecurity checks
            policy = getattr(security_policies, f"SecurityPolicy{security.policy}")
            mode = getattr(ua.MessageSecurityMode, security.mode)
            trust = await ServerTrust.load(security)
            endpoint = Client.find_endpoint(
                await client.connect_and_get_server_endpoints(), mode, policy.URI
            )
            server_certificate = await trust.verify(endpoint)
            certificate = await uacrypto.load_certificate(security.certificate)
            client.application_uri = _application_uri(certificate)
            await client.set_security(
                policy,
                certificate=security.certificate,
                private_key=security.private_key,
                server_certificate=uacrypto.CertProperties(server_certificate, "der"),
                mode=mode,
            )
        if security.username:
            client.set_user(security.username)
            if security.password_env:
                password = os.environ.get(security.password_env)
                if password is None:
                    raise LinkError(f"environment variable {security.password_env} is not set")
                client.set_password(password)

    async def _open_session(self, client: Client) -> None:
        """Channel, CreateSession, ActivateSession; a refused identity says so in words."""
        try:
            await client.connect()
        except _IDENTITY_REFUSED as error:
            username = self._map.security.username
            refused = "the user name or password" if username else "an anonymous session"
            raise LinkError(f"server rejected {refused} ({type(error).__name__})") from None

    async def _prepare(self, client: Client) -> _Connection:
        """Resolve the namespace and check every mapped node's data type in one Read."""
        namespaces: dict[str, int] = {}
        for uri in sorted(namespaces_of(self._map)):
            try:
                namespaces[uri] = await client.get_namespace_index(uri)
            except ValueError:
                raise LinkError(f"namespace {uri} is not on the server") from None
        ns = namespaces[self._map.namespace]
        entries = (*self._map.inputs, *self._map.outputs, *self._map.sensors)
        node_ids = [entry_node_id(entry, namespaces, self._map.namespace) for entry in entries]
        results = await client.uaclient.read(_read_parameters(node_ids, ua.AttributeIds.DataType))
        for entry, result in zip(entries, results, strict=True):
            _check_status(entry, result)
            if result.Value is None or result.Value.Value != data_type_id(entry):
                raise LinkError(f"node {entry.node}: data type is not {entry.type}")
        n_in, n_out = len(self._map.inputs), len(self._map.outputs)
        return _Connection(
            client=client,
            namespace_index=ns,
            read_inputs=_read_parameters(node_ids[:n_in], ua.AttributeIds.Value),
            read_sensors=_read_parameters(node_ids[n_in + n_out :], ua.AttributeIds.Value),
            output_ids=tuple(node_ids[n_in : n_in + n_out]),
        )

    async def _discard(self, client: Client) -> None:
        """Close the session politely if the server still listens; always stop the client.

        ``close_session`` also ends asyncua's background tasks (keep-alive probe, channel
        renewal), which would otherwise outlive a client that lost its socket.
        """
        try:
            async with asyncio.timeout(self._connect_timeout):
                if client.uaclient.state is UaClientState.CONNECTED:
                    await client.disconnect()
                else:
                    await client.close_session()
        except Exception as error:
            _logger.debug("OPC UA disconnect: %r", error)
        finally:
            client.disconnect_socket()


def _check_status(entry: NodeEntry, result: ua.DataValue | ua.StatusCode) -> None:
    status = result if isinstance(result, ua.StatusCode) else result.StatusCode
    if status is not None and not status.is_good():
        raise LinkError(f"node {entry.node}: {status.name}")


def _decode(
    entries: Sequence[NodeEntry], results: Sequence[ua.DataValue | ua.StatusCode]
) -> dict[str, float | int | bool]:
    """Signal values of a Read (empty for a Write); every node must report Good."""
    if len(results) != len(entries):
        raise LinkError(f"{len(results)} results for {len(entries)} nodes")
    values: dict[str, float | int | bool] = {}
    for entry, result in zip(entries, results, strict=True):
        _check_status(entry, result)
        if isinstance(result, ua.DataValue):
            values[entry.signal] = from_variant(entry, result.Value)
    return values


def _application_uri(certificate: x509.Certificate) -> str:
    """The URI in the certificate's SubjectAlternativeName: the identity servers check."""
    names = certificate.extensions.get_extension_for_class(x509.SubjectAlternativeName)
    uris = names.value.get_values_for_type(x509.UniformResourceIdentifier)
    if not uris:
        raise LinkError("client certificate has no application URI in its SubjectAlternativeName")
    return uris[0]
