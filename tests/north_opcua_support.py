"""What the northbound OPC UA tests share: a PKI and tokens made at test time, a server on
a real two-axis rig's gateway, and clients (asyncua's here, node-opcua's in its own test)."""

from __future__ import annotations

import asyncio
import contextlib
import shutil
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from asyncua import Client, Node, ua
from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256

from gateway.api.actions import Actions
from gateway.audit import AuditLog, AuditRecord, read_audit
from gateway.codes import FaultCode, GatewayState
from gateway.demo.runner import DemoRig
from gateway.events import EventLog
from gateway.north.crane_source import NorthCrane
from gateway.north.opcua_config import OpcUaNorthConfig
from gateway.north.opcua_model import NAMESPACE
from gateway.north.opcua_north import SERVER_APPLICATION_URI, OpcUaNorth
from gateway.tokens import Role, add_token
from sim_plant.opcua_security import CertificateSet, generate_certificates

CRANE = "bay-1"  # not the profile's name: the site names its cranes
CLIENT_URI = "urn:crane-gateway:tests:north-client"


@dataclass(frozen=True)
class Pki:
    """The server's pair, a trusted client's pair and an untrusted client's pair."""

    certs: CertificateSet  # server (plc.*) and the trusted client (gateway.*)
    rogue: CertificateSet  # a client certificate nobody put on the trust list
    trusted: Path  # the trust list folder


def make_pki(folder: Path) -> Pki:
    """Blocking (RSA keys): generated into the test's own folder, never committed."""
    certs = generate_certificates(
        folder / "pair", server_uri=SERVER_APPLICATION_URI, client_uri=CLIENT_URI
    )
    rogue = generate_certificates(
        folder / "rogue", server_uri=SERVER_APPLICATION_URI, client_uri=CLIENT_URI
    )
    trusted = folder / "trusted"
    trusted.mkdir()
    shutil.copy(certs.client_certificate, trusted / "client.der")
    return Pki(certs, rogue, trusted)


@dataclass(frozen=True)
class Users:
    token_file: Path
    operator: str  # olivia's token
    viewer: str  # victor's token
    engineer: str  # erin's token


def make_users(folder: Path) -> Users:
    path = folder / "tokens.json"
    return Users(
        path,
        operator=add_token(path, "olivia", Role.OPERATOR),
        viewer=add_token(path, "victor", Role.VIEWER),
        engineer=add_token(path, "erin", Role.ENGINEER),
    )


def north_config(pki: Pki, users: Users, **overrides: Any) -> OpcUaNorthConfig:
    table: dict[str, Any] = {
        "enabled": True,
        "port": 0,
        "certificate": str(pki.certs.server_certificate),
        "private_key": str(pki.certs.server_private_key),
        "trusted_clients": str(pki.trusted),
        "token_file": str(users.token_file),
        "update_hz": 20.0,
    }
    return OpcUaNorthConfig.model_validate(table | overrides)


@contextlib.asynccontextmanager
async def serving(rig: DemoRig, config: OpcUaNorthConfig, audit: Path) -> AsyncIterator[OpcUaNorth]:
    actions = Actions(EventLog(), AuditLog(audit))
    async with OpcUaNorth(config, [NorthCrane(CRANE, rig.service)], actions) as north:
        yield north


@contextlib.asynccontextmanager
async def session(
    north: OpcUaNorth,
    pki: Pki,
    user: str | None = None,
    token: str | None = None,
    certs: CertificateSet | None = None,
) -> AsyncIterator[Client]:
    """A Basic256Sha256 SignAndEncrypt session as ``user`` (None: anonymous)."""
    pair = certs or pki.certs
    client = Client(north.endpoint, timeout=10)
    client.application_uri = CLIENT_URI
    await client.set_security(
        SecurityPolicyBasic256Sha256,
        str(pair.client_certificate),
        str(pair.client_private_key),
        server_certificate=str(pki.certs.server_certificate),
        mode=ua.MessageSecurityMode.SignAndEncrypt,
    )
    if user is not None:
        client.set_user(user)
        client.set_password(token or "")
    await client.connect()
    try:
        yield client
    finally:
        await client.disconnect()


async def crane_node(client: Client) -> Node:
    ns = await client.get_namespace_index(NAMESPACE)
    return await client.nodes.objects.get_child([f"{ns}:Cranes", f"{ns}:{CRANE}"])


async def variable(client: Client, path: str) -> Node:
    """A crane variable by its node id (the browse path from Cranes: opcua_model)."""
    ns = await client.get_namespace_index(NAMESPACE)
    return client.get_node(ua.NodeId(f"Cranes/{CRANE}/{path}", ns))


async def eventually(condition: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Poll without blocking the loop the server shares with the test."""
    end = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < end, f"not within {timeout_s} s: {what}"
        await asyncio.sleep(0.02)


async def press_until_moving(rig: DemoRig, attempts: int = 3) -> None:
    """Press forward until the crane moves. On this busy 2-core host a stall of the cycle
    or of the link (100+ ms, logged) now and then latches a fault at rest, and a press then
    does nothing: such a fault is reset and the press repeated (bounded)."""
    moving = (GatewayState.ACCELERATING, GatewayState.CRUISING)
    for attempt in range(attempts):
        status = rig.service.snapshot().supervisor
        if status.fault is not FaultCode.NONE:
            print(f"attempt {attempt}: reset {status.fault_text} before pressing")
            rig.sim.operate("release_forward")
            rig.service.request_reset()
            await asyncio.sleep(1.0)
        rig.sim.operate("press_forward")
        try:
            await eventually(lambda: rig.service.snapshot().supervisor.state in moving, 10, "move")
            return
        except AssertionError:
            rig.sim.operate("release_forward")
    raise AssertionError(f"the crane did not move in {attempts} presses")


def audit_lines(path: Path, target: str) -> list[AuditRecord]:
    return [record for record in read_audit(path) if record.target == target]
