"""The Sparkplug B session against a real mosquitto: NBIRTH, the NDEATH will of an unclean
end, a new bdSeq per CONNECT, the primary host's STATE. The crane is a real gateway service
whose cycle has not started (no device is born: tests/test_north_sparkplug_hil.py has the
cranes); every payload is decoded by tests.sparkplug_wire, not by the product's library."""

from __future__ import annotations

import asyncio
import datetime
import ipaddress
import json
from collections.abc import AsyncIterator, Iterator
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from gateway.api.actions import Actions
from gateway.audit import AuditLog
from gateway.demo.runner import demo_profile
from gateway.events import EventLog
from gateway.north.commands import NorthCommands
from gateway.north.crane_source import NorthCrane
from gateway.north.sparkplug_config import SparkplugConfig, with_environment
from gateway.north.sparkplug_node import SparkplugNode
from gateway.service import GatewayService
from tests.mosquitto_support import Mosquitto, Subscriber
from tests.sparkplug_wire import BOOLEAN, INT64
from tests.tcp_relay import TcpRelay

pytestmark = [pytest.mark.protocol, pytest.mark.timeout(90)]

GROUP, EDGE = "plant-7", "gw-1"


@pytest.fixture
def subscriber(broker: Mosquitto) -> Iterator[Subscriber]:
    sub = Subscriber(broker.port).start()
    yield sub
    sub.stop()


@pytest.fixture
def crane(tmp_path: Path) -> NorthCrane:
    return NorthCrane("crane-a", GatewayService(demo_profile("modbus", tmp_path, 0)))


def node_for(port: int, crane: NorthCrane, tmp_path: Path, **fields: object) -> SparkplugNode:
    config = SparkplugConfig.model_validate(
        {
            "enabled": True,
            "port": port,
            "group_id": GROUP,
            "edge_node_id": EDGE,
            "keepalive_s": 5,
            "reconnect_min_s": 0.2,
            "reconnect_max_s": 1.0,
        }
        | fields
    )
    actions = Actions(EventLog(), AuditLog(tmp_path / "audit.jsonl"))
    return SparkplugNode(config, [crane], NorthCommands(actions, "mqtt", False))


@pytest.fixture
async def relay(broker: Mosquitto) -> AsyncIterator[tuple[TcpRelay, int]]:
    between = TcpRelay(broker.port)
    port = await between.start()
    yield between, port


async def test_nbirth_then_the_will_on_an_unclean_end_then_a_new_bd_seq_kept_on_disk(
    subscriber: Subscriber, relay: tuple[TcpRelay, int], crane: NorthCrane, tmp_path: Path
) -> None:
    between, port = relay
    state = {"buffer_dir": str(tmp_path / "state")}
    node = node_for(port, crane, tmp_path, **state)
    await node.start()
    try:
        birth = (await subscriber.wait_for("NBIRTH")).decoded()
        metrics = birth.by_name()
        assert birth.seq == 0 and birth.timestamp
        assert metrics["bdSeq"].datatype == INT64 and metrics["bdSeq"].value() == 0
        rebirth = metrics["Node Control/Rebirth"]
        assert rebirth.datatype == BOOLEAN and rebirth.value() is False
        assert subscriber.received("DBIRTH") == []  # its cycle does not run

        seen = subscriber.count()
        between.cut()  # the connection ends without DISCONNECT: the broker sends the will
        death = await subscriber.wait_for("NDEATH", after=seen)
        assert death.topic == f"spBv1.0/{GROUP}/NDEATH/{EDGE}"
        assert death.decoded().by_name()["bdSeq"].value() == 0
        again = (await subscriber.wait_for("NBIRTH", after=seen)).decoded()
        assert again.by_name()["bdSeq"].value() == 1 and again.seq == 0
        seen = subscriber.count()
    finally:
        await node.stop()
    # a deliberate end: NDEATH with the session's bdSeq, published by the node itself
    last = (await subscriber.wait_for("NDEATH", after=seen)).decoded()
    assert last.by_name()["bdSeq"].value() == 1

    # a restarted gateway goes on from the bdSeq it kept (Sparkplug 3.0)
    seen = subscriber.count()
    restarted = node_for(port, crane, tmp_path, **state)
    await restarted.start()
    try:
        third = (await subscriber.wait_for("NBIRTH", after=seen)).decoded()
        assert third.by_name()["bdSeq"].value() == 2
    finally:
        await restarted.stop()


async def test_births_wait_for_the_primary_host_and_its_offline_ends_the_session(
    subscriber: Subscriber, broker: Mosquitto, crane: NorthCrane, tmp_path: Path
) -> None:
    state_topic = "spBv1.0/STATE/scada-1"
    node = node_for(broker.port, crane, tmp_path, primary_host_id="scada-1")
    await node.start()
    try:
        await asyncio.sleep(1.5)  # connected and waiting: no birth while the host is away
        assert subscriber.received("NBIRTH") == []
        online = json.dumps({"online": True, "timestamp": 1_000}).encode()
        subscriber.publish(state_topic, online, retain=True)
        first = (await subscriber.wait_for("NBIRTH")).decoded()
        assert first.by_name()["bdSeq"].value() == 0

        seen = subscriber.count()
        offline = json.dumps({"online": False, "timestamp": 2_000}).encode()
        subscriber.publish(state_topic, offline, retain=True)
        death = await subscriber.wait_for("NDEATH", after=seen)
        assert death.decoded().by_name()["bdSeq"].value() == 0
        await asyncio.sleep(1.5)  # a new session, waiting for the host again
        assert subscriber.received("NBIRTH")[1:] == []

        stale = json.dumps({"online": True, "timestamp": 1_500}).encode()  # older than seen
        subscriber.publish(state_topic, stale, retain=True)
        await asyncio.sleep(1.0)
        assert subscriber.received("NBIRTH")[1:] == []
        subscriber.publish(
            state_topic, json.dumps({"online": True, "timestamp": 3_000}).encode(), retain=True
        )
        second = (await subscriber.wait_for("NBIRTH", after=seen)).decoded()
        assert second.by_name()["bdSeq"].value() == 1
    finally:
        await node.stop()


def make_ca_and_server(folder: Path) -> tuple[Path, Path, Path]:
    """A CA and a server certificate for 127.0.0.1 it signs (PEM files): the broker's."""
    now = datetime.datetime.now(datetime.UTC)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "test site CA")])
    ca = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=1))
        .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
        .sign(ca_key, hashes.SHA256())
    )
    key = ec.generate_private_key(ec.SECP256R1())
    cert = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "127.0.0.1")]))
        .issuer_name(ca_name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=1))
        .add_extension(
            x509.SubjectAlternativeName([x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
            critical=False,
        )
        .sign(ca_key, hashes.SHA256())
    )
    ca_file, cert_file, key_file = folder / "ca.pem", folder / "broker.pem", folder / "broker.key"
    ca_file.write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    cert_file.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    key_file.write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )
    )
    return ca_file, cert_file, key_file


async def test_tls_and_credentials_from_the_environment(
    tmp_path: Path,
    crane: NorthCrane,
    monkeypatch: pytest.MonkeyPatch,
    caplog: pytest.LogCaptureFixture,
) -> None:
    ca_file, cert_file, key_file = make_ca_and_server(tmp_path)
    passwords = tmp_path / "passwords"
    passwords.write_text("")
    for user, password in (("gateway", "s3cret"), ("host", "h0st")):
        adding = await asyncio.create_subprocess_exec(
            "mosquitto_passwd", "-b", str(passwords), user, password
        )
        assert await asyncio.wait_for(adding.wait(), 30) == 0
    broker = Mosquitto(
        tmp_path,
        f"allow_anonymous false\npassword_file {passwords}\n"
        f"cafile {ca_file}\ncertfile {cert_file}\nkeyfile {key_file}\n",
    )
    broker.start()
    sub = Subscriber(broker.port, ca_file=ca_file, credentials=("host", "h0st")).start()
    try:
        monkeypatch.setenv("SITE_MQTT_PASSWORD", "wrong")
        site_file = {"username": "gateway", "password_env": "SITE_MQTT_PASSWORD"}
        env = {
            "CRANE_GATEWAY_MQTT_PORT": str(broker.port),
            "CRANE_GATEWAY_MQTT_CA_FILE": str(ca_file),
        }
        refused = node_for(1, crane, tmp_path, **site_file)
        refused.config = with_environment(refused.config, env)
        await refused.start()
        await asyncio.sleep(2.0)  # refused by the broker, and trying again
        await refused.stop()
        assert sub.received("NBIRTH") == []
        refusals = [r for r in caplog.records if "not authorised" in r.getMessage()]
        assert len(refusals) >= 2, "the broker's refusal not logged, or not tried again"

        monkeypatch.setenv("SITE_MQTT_PASSWORD", "s3cret")
        node = node_for(1, crane, tmp_path, **site_file)
        node.config = with_environment(node.config, env)
        await node.start()
        try:
            birth = (await sub.wait_for("NBIRTH")).decoded()
            assert birth.by_name()["bdSeq"].value() == 0
        finally:
            await node.stop()
    finally:
        sub.stop()
        broker.stop()
