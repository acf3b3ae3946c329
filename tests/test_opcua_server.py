"""The soft-PLC's OPC UA server seen by plain asyncua clients and by the gateway's link.

Two servers for the module: the lab-rig map without security, and the same map behind
Basic256Sha256 SignAndEncrypt with generated certificates and a password user. Their
address spaces are moved out of the garbage collector's reach (see test_opcua_link).
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from pathlib import Path

import pytest
import pytest_asyncio
from asyncua import Client, ua
from asyncua.common.node import Node
from asyncua.common.utils import create_nonce
from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256

from gateway.plc.link import LinkState
from gateway.plc.maps import OpcUaMap, OpcUaSecurity
from gateway.plc.opcua_codec import data_type_id
from gateway.plc.opcua_link import OpcUaLink
from gateway.plc.signal_names import inputs_from_signals, outputs_from_signals
from gateway.profiles import load_profile
from sim_plant.opcua_security import (
    CLIENT_APPLICATION_URI,
    CertificateSet,
    ServerSecurity,
    generate_certificates,
)
from sim_plant.opcua_server import SoftPlcOpcUaServer
from sim_plant.process_image import ProcessImage
from tests.sim_support import LOOPBACK_CONTROL, opcua_server

pytestmark = [pytest.mark.protocol, pytest.mark.asyncio(loop_scope="module")]

PROFILE = Path(__file__).resolve().parents[1] / "plc_profiles" / "lab-rig-opcua.toml"
CONTROL = LOOPBACK_CONTROL
USER, PASSWORD, PASSWORD_ENV = "gateway", "correct horse battery", "CRANE_TEST_OPCUA_PASSWORD"


def lab_map() -> OpcUaMap:
    opcua = load_profile(PROFILE).plc.opcua
    assert opcua is not None
    return opcua


class Plant:
    def __init__(self, image: ProcessImage, server: SoftPlcOpcUaServer, opcua_map: OpcUaMap):
        self.image, self.server, self.map = image, server, opcua_map


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def plant() -> AsyncIterator[Plant]:
    image = ProcessImage()
    async with opcua_server(image, lab_map()) as served:
        yield Plant(image, served.server, served.map)


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> CertificateSet:
    return generate_certificates(tmp_path_factory.mktemp("pki"))


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def secure(certs: CertificateSet) -> AsyncIterator[Plant]:
    image = ProcessImage()
    security = ServerSecurity(
        certificate=certs.server_certificate,
        private_key=certs.server_private_key,
        users={USER: PASSWORD},
        trusted_client_certificates=(certs.client_certificate,),
    )
    async with opcua_server(image, lab_map(), security) as served:
        yield Plant(image, served.server, served.map)


@pytest_asyncio.fixture(loop_scope="module")
async def client(plant: Plant) -> AsyncIterator[tuple[Client, int]]:
    async with Client(plant.map.endpoint) as connected:
        yield connected, await connected.get_namespace_index(plant.map.namespace)


# --- node set ------------------------------------------------------------------------


async def test_every_map_node_exists_with_its_type_and_access(
    plant: Plant, client: tuple[Client, int]
) -> None:
    connected, ns = client
    assert ns == plant.server.namespace_index
    groups = ((plant.map.inputs, 1), (plant.map.sensors, 1), (plant.map.outputs, 3))
    for entries, access in groups:  # 1 = CurrentRead, 3 = CurrentRead | CurrentWrite
        for entry in entries:
            node = connected.get_node(ua.NodeId(entry.node, ns))
            assert await node.read_data_type() == data_type_id(entry), entry.node
            access_level = await node.read_attribute(ua.AttributeIds.AccessLevel)
            user_access_level = await node.read_attribute(ua.AttributeIds.UserAccessLevel)
            assert access_level.Value.Value == user_access_level.Value.Value == access, entry.node


async def test_nodes_sit_in_folders_named_by_their_dotted_path(
    plant: Plant, client: tuple[Client, int]
) -> None:
    connected, ns = client
    for entry in (*plant.map.inputs, *plant.map.outputs, *plant.map.sensors):
        path = [f"{ns}:{part}" for part in entry.node.split(".")]
        node = await connected.nodes.objects.get_child(path)
        assert node.nodeid == ua.NodeId(entry.node, ns)


async def test_published_inputs_are_read_with_raw_values(
    plant: Plant, client: tuple[Client, int]
) -> None:
    connected, ns = client
    plant.image.inputs = inputs_from_signals(
        {"trolley_speed_mps": -0.15, "plc_heartbeat": 65535, "estop_ok": True, "payload_id": 3}
    )
    await plant.server.publish()
    names = ("Crane.Trolley.Speed", "Plc.Heartbeat", "Crane.EStopOk", "Crane.Payload.Id")
    nodes = [connected.get_node(ua.NodeId(name, ns)) for name in names]
    assert await connected.read_values(nodes) == [-0.15, 65535, True, 3]
    payload = await nodes[3].read_data_value()
    assert payload.Value.VariantType == ua.VariantType.UInt16


async def test_publish_skips_unchanged_values(plant: Plant, client: tuple[Client, int]) -> None:
    connected, ns = client
    plant.image.inputs = inputs_from_signals({"rope_length_m": 0.8, "trolley_position_m": 1.0})
    await plant.server.publish()
    rope = connected.get_node(ua.NodeId("Crane.Hoist.RopeLength", ns))
    position = connected.get_node(ua.NodeId("Crane.Trolley.Position", ns))
    before = await connected.read_attributes([rope, position])
    await asyncio.sleep(0.002)
    plant.image.inputs = inputs_from_signals({"rope_length_m": 0.8, "trolley_position_m": 1.5})
    await plant.server.publish()
    after = await connected.read_attributes([rope, position])
    assert after[0].SourceTimestamp == before[0].SourceTimestamp
    assert after[1].SourceTimestamp > before[1].SourceTimestamp
    assert after[1].Value.Value == 1.5


# --- writes --------------------------------------------------------------------------


async def test_clients_cannot_write_inputs_or_sensors(
    plant: Plant, client: tuple[Client, int]
) -> None:
    connected, ns = client
    writes = plant.image.output_writes
    for entry in (*plant.map.inputs, *plant.map.sensors):
        node = connected.get_node(ua.NodeId(entry.node, ns))
        variant = ua.Variant(
            ua.get_default_value(ua.VariantType[entry.type]), ua.VariantType[entry.type]
        )
        with pytest.raises(ua.uaerrors.BadUserAccessDenied):
            await node.write_value(variant)
    assert plant.image.output_writes == writes


async def test_one_write_call_is_one_accept(plant: Plant, client: tuple[Client, int]) -> None:
    connected, ns = client

    def node(name: str) -> Node:
        return connected.get_node(ua.NodeId(name, ns))

    writes = plant.image.output_writes
    await connected.write_values(
        [node("Gateway.Run"), node("Gateway.Heartbeat"), node("Gateway.FrequencySetpoint")],
        [
            ua.Variant(True, ua.VariantType.Boolean),
            ua.Variant(65535, ua.VariantType.UInt16),
            ua.Variant(12.5, ua.VariantType.Double),
        ],
    )
    assert plant.image.output_writes == writes + 1
    assert plant.image.outputs.axes["trolley"].run and plant.image.outputs.heartbeat == 65535
    assert plant.image.outputs.axes["trolley"].frequency_setpoint_hz == 12.5

    await node("Gateway.Heartbeat").write_value(ua.Variant(0, ua.VariantType.UInt16))
    await node("Gateway.Reverse").write_value(ua.Variant(True, ua.VariantType.Boolean))
    assert plant.image.output_writes == writes + 3
    assert plant.image.outputs.heartbeat == 0 and plant.image.outputs.axes["trolley"].reverse
    assert plant.image.outputs.axes["trolley"].run  # untouched nodes keep their values


async def test_refused_writes_are_not_accepted(plant: Plant, client: tuple[Client, int]) -> None:
    connected, ns = client
    heartbeat = connected.get_node(ua.NodeId("Gateway.Heartbeat", ns))
    beat = (plant.image.outputs.heartbeat + 1) & 0xFFFF
    with pytest.raises(ua.uaerrors.BadUserAccessDenied):  # a mistyped beat claims nothing
        await heartbeat.write_value(ua.Variant(float(beat), ua.VariantType.Double))
    await heartbeat.write_value(ua.Variant(beat, ua.VariantType.UInt16))  # owns them now
    writes = plant.image.output_writes
    with pytest.raises(ua.uaerrors.BadTypeMismatch):
        await heartbeat.write_value(ua.Variant(3.0, ua.VariantType.Double))
    assert plant.image.output_writes == writes


# --- security ------------------------------------------------------------------------


def secure_map(plant: Plant, certs: CertificateSet) -> OpcUaMap:
    security = OpcUaSecurity(
        policy="Basic256Sha256",
        mode="SignAndEncrypt",
        certificate=str(certs.client_certificate),
        private_key=str(certs.client_private_key),
        server_certificate=str(certs.server_certificate),
        username=USER,
        password_env=PASSWORD_ENV,
    )
    return plant.map.model_copy(update={"security": security})


async def secure_client(
    endpoint: str,
    certificate: Path,
    key: Path,
    server_certificate: Path,
    user: str | None,
    password: str | None,
) -> Client:
    client = Client(endpoint)
    client.application_uri = CLIENT_APPLICATION_URI
    await client.set_security(
        SecurityPolicyBasic256Sha256,
        str(certificate),
        str(key),
        server_certificate=str(server_certificate),
        mode=ua.MessageSecurityMode.SignAndEncrypt,
    )
    if user is not None:
        client.set_user(user)
    if password is not None:
        client.set_password(password)
    return client


async def test_secure_endpoint_offers_sign_and_encrypt_with_user_names_only(
    secure: Plant,
) -> None:
    endpoints = await Client(secure.map.endpoint).connect_and_get_server_endpoints()
    assert [(e.SecurityPolicyUri, e.SecurityMode) for e in endpoints] == [
        (SecurityPolicyBasic256Sha256.URI, ua.MessageSecurityMode.SignAndEncrypt)
    ]
    tokens = {t.TokenType for e in endpoints for t in e.UserIdentityTokens}
    assert tokens == {ua.UserTokenType.UserName}


async def test_link_connects_with_certificates_and_password(
    secure: Plant, certs: CertificateSet, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(PASSWORD_ENV, PASSWORD)
    link = OpcUaLink(secure_map(secure, certs), CONTROL)
    await link.start()
    try:
        async with asyncio.timeout(3.0):
            while not link.connected:  # noqa: ASYNC110 - PlcLink is polled by design
                await asyncio.sleep(0.005)
        secure.image.inputs = inputs_from_signals({"trolley_speed_mps": -0.1, "forward": True})
        await secure.server.publish()
        assert await link.read_inputs() == secure.image.inputs
        await link.write_outputs(outputs_from_signals({"run": True, "heartbeat": 9}))
        assert secure.image.outputs == outputs_from_signals({"run": True, "heartbeat": 9})
    finally:
        await link.close()


async def test_link_with_a_wrong_password_stays_disconnected(
    secure: Plant, certs: CertificateSet, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(PASSWORD_ENV, "wrong")
    link = OpcUaLink(secure_map(secure, certs), CONTROL)
    await link.start()
    try:
        # until the refusal, not a number of attempts: on a loaded machine an attempt may
        # run out of time before the server answers
        async with asyncio.timeout(10.0):
            while "rejected the user name or password" not in link.counters.last_error:
                assert link.state is not LinkState.CONNECTED
                await asyncio.sleep(0.005)
    finally:
        await link.close()


@pytest.mark.parametrize(
    ("user", "password", "refusal"),
    [
        (USER, "wrong", ua.uaerrors.BadUserAccessDenied),
        ("admin", PASSWORD, ua.uaerrors.BadUserAccessDenied),
        (None, None, ua.uaerrors.BadIdentityTokenRejected),  # anonymous
    ],
)
async def test_secure_server_refuses_bad_credentials(
    secure: Plant,
    certs: CertificateSet,
    user: str | None,
    password: str | None,
    refusal: type[Exception],
) -> None:
    client = await secure_client(
        secure.map.endpoint,
        certs.client_certificate,
        certs.client_private_key,
        certs.server_certificate,
        user,
        password,
    )
    with pytest.raises(refusal):
        await client.connect()


async def activate_on_a_none_channel(endpoint: str, user: str, password: str) -> None:
    """What a client that ignores the offered endpoints can send (asyncua's client won't).

    GetEndpoints must work over SecurityPolicy#None, so the server accepts such a channel;
    it must not accept a session on it, with a plain-text password at that.
    """
    client = Client(endpoint)
    await client.connect_socket()
    try:
        await client.send_hello()
        await client.open_secure_channel()
        session = ua.CreateSessionParameters(
            ClientDescription=ua.ApplicationDescription(
                ApplicationUri="urn:intruder", ApplicationType=ua.ApplicationType.Client
            ),
            EndpointUrl=endpoint,
            SessionName="intruder",
            ClientNonce=create_nonce(32),
            RequestedSessionTimeout=10_000,
        )
        await client.uaclient.create_session(session)
        token = ua.UserNameIdentityToken(
            PolicyId="username", UserName=user, Password=password.encode("utf-8")
        )
        await client.uaclient.activate_session(
            ua.ActivateSessionParameters(UserIdentityToken=token)
        )
    finally:
        client.disconnect_socket()


async def test_secure_server_refuses_a_session_without_security(secure: Plant) -> None:
    writes = secure.image.output_writes
    with pytest.raises(ua.uaerrors.BadUserAccessDenied):
        await activate_on_a_none_channel(secure.map.endpoint, USER, PASSWORD)
    assert secure.image.output_writes == writes


async def test_secure_server_refuses_an_unknown_client_certificate(
    secure: Plant, certs: CertificateSet, tmp_path: Path
) -> None:
    stranger = await asyncio.to_thread(generate_certificates, tmp_path)
    client = await secure_client(
        secure.map.endpoint,
        stranger.client_certificate,
        stranger.client_private_key,
        certs.server_certificate,
        USER,
        PASSWORD,
    )
    with pytest.raises(ua.uaerrors.BadUserAccessDenied):
        await client.connect()
