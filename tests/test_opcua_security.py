"""OPC UA security that means it: the link authenticates the server before it sends credentials.

Real asyncua servers on 127.0.0.1: the soft-PLC with its certificate and a password user; a
rogue server with certificates of its own whose user manager records every credential it is
sent and admits everyone; an impostor that offers the soft-PLC's certificate without holding
its private key; a server whose certificate expired; and one whose certificate a CA issued.
The profile rules (policy None, pinned certificate or trust list) are in
test_opcua_security_rules. Address spaces are moved out of the garbage collector's reach
(see test_opcua_link).
"""

from __future__ import annotations

import asyncio
import contextlib
import datetime
import shutil
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest
import pytest_asyncio
from asyncua import Client, ua
from asyncua.crypto.permission_rules import User, UserRole
from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256
from asyncua.server.user_managers import UserManager
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import rsa
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from gateway.plc.link import LinkState
from gateway.plc.maps import OpcUaMap, OpcUaSecurity
from gateway.plc.opcua_link import OpcUaLink
from gateway.plc.opcua_trust import fingerprint
from gateway.profiles import load_profile
from sim_plant.opcua_security import (
    CLIENT_APPLICATION_URI,
    SERVER_APPLICATION_URI,
    CertificateSet,
    ServerSecurity,
    generate_certificates,
)
from sim_plant.opcua_server import SoftPlcOpcUaServer
from sim_plant.process_image import ProcessImage
from tests.image_support import inputs
from tests.sim_support import LOOPBACK_CONTROL, opcua_server

pytestmark = [pytest.mark.protocol, pytest.mark.asyncio(loop_scope="module")]

PROFILE = Path(__file__).resolve().parents[1] / "plc_profiles" / "lab-rig-opcua.toml"
CONTROL = LOOPBACK_CONTROL
USER, PASSWORD, PASSWORD_ENV = "gateway", "correct horse battery", "CRANE_TEST_OPCUA_PASSWORD"


def lab_map() -> OpcUaMap:
    opcua = load_profile(PROFILE).plc.opcua
    assert opcua is not None
    return opcua


class CredentialRecorder(UserManager):
    """A rogue server's gate: admits everyone and keeps whatever user name and password arrive."""

    def __init__(self) -> None:
        self.received: list[tuple[str | None, str | None]] = []

    def get_user(
        self,
        iserver: Any,
        username: str | None = None,
        password: str | None = None,
        certificate: bytes | None = None,
    ) -> User | None:
        if username is not None or password is not None:
            self.received.append((username, password))
        return User(role=UserRole.User, name=username)


class Server:
    def __init__(self, image: ProcessImage, handle: SoftPlcOpcUaServer, opcua_map: OpcUaMap):
        self.image, self.handle, self.map = image, handle, opcua_map


@contextlib.asynccontextmanager
async def serve(security: ServerSecurity | None = None) -> AsyncIterator[Server]:
    image = ProcessImage()
    async with opcua_server(image, lab_map(), security) as served:
        yield Server(image, served.server, served.map)


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("pki")


@pytest.fixture(scope="module")
def certs(pki: Path) -> CertificateSet:
    return generate_certificates(pki / "plc")


@pytest.fixture(scope="module")
def rogue_certs(pki: Path) -> CertificateSet:
    return generate_certificates(pki / "rogue")


@pytest.fixture(scope="module")
def expired_certs(pki: Path) -> CertificateSet:
    issued = datetime.datetime.now(datetime.UTC) - datetime.timedelta(days=30)
    return generate_certificates(pki / "expired", issued_at=issued, days=1)


def plc_security(certs: CertificateSet, **users: str) -> ServerSecurity:
    return ServerSecurity(
        certificate=certs.server_certificate,
        private_key=certs.server_private_key,
        users=users or {USER: PASSWORD},
        trusted_client_certificates=(certs.client_certificate,),
    )


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def plc(certs: CertificateSet) -> AsyncIterator[Server]:
    async with serve(plc_security(certs)) as server:
        yield server


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def rogue(rogue_certs: CertificateSet) -> AsyncIterator[tuple[Server, CredentialRecorder]]:
    """Other certificates, same endpoint shape: what a man in the middle would offer."""
    security = ServerSecurity(
        certificate=rogue_certs.server_certificate,
        private_key=rogue_certs.server_private_key,
        users={USER: "whatever"},  # offers user-name tokens, like the PLC
    )
    async with serve(security) as server:
        recorder = CredentialRecorder()
        server.handle.server.iserver.set_user_manager(recorder)
        yield server, recorder


@pytest.fixture
def password(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(PASSWORD_ENV, PASSWORD)


def gateway_map(server: Server, certs: CertificateSet, **security: str) -> OpcUaMap:
    """The map a gateway configured for the PLC uses, pointed at ``server``."""
    settings: dict[str, Any] = {
        "policy": "Basic256Sha256",
        "mode": "SignAndEncrypt",
        "certificate": str(certs.client_certificate),
        "private_key": str(certs.client_private_key),
        "username": USER,
        "password_env": PASSWORD_ENV,
        **security,
    }
    return server.map.model_copy(update={"security": OpcUaSecurity(**settings)})


def trust_folder(tmp_path: Path, *certificates: Path) -> str:
    folder = tmp_path / "trusted"
    folder.mkdir()
    for certificate in certificates:
        shutil.copy(certificate, folder / certificate.name)
    return str(folder)


async def refusal(link: OpcUaLink, expected: str, within: float = 10.0) -> str:
    """The link's connect error once it contains ``expected``; it must never connect.

    Waiting for the expected words rather than taking the first error keeps a loaded
    machine, where one attempt may run out of time first, from failing the test.
    """
    await link.start()
    try:
        async with asyncio.timeout(within):
            while expected not in link.counters.last_error:
                assert link.state is not LinkState.CONNECTED
                await asyncio.sleep(0.005)
    except TimeoutError:
        pytest.fail(f"no {expected!r} within {within} s; last error: {link.counters.last_error}")
    finally:
        await link.close()
    return link.counters.last_error


# --- the rogue server gets no credentials ---------------------------------------------


async def test_a_client_that_trusts_any_server_hands_the_rogue_the_password(
    rogue: tuple[Server, CredentialRecorder], certs: CertificateSet
) -> None:
    """The issue as reported, with asyncua's defaults: proves the recorder would see them."""
    server, recorder = rogue
    client = Client(server.map.endpoint)
    client.application_uri = CLIENT_APPLICATION_URI
    await client.set_security(
        SecurityPolicyBasic256Sha256,
        str(certs.client_certificate),
        str(certs.client_private_key),
        mode=ua.MessageSecurityMode.SignAndEncrypt,
    )  # no server certificate: asyncua takes the one the endpoint offers
    client.set_user(USER)
    client.set_password(PASSWORD)
    await client.connect()
    await client.disconnect()
    assert recorder.received == [(USER, PASSWORD)]
    recorder.received.clear()


async def test_pinned_certificate_mismatch_sends_no_credentials(
    rogue: tuple[Server, CredentialRecorder],
    certs: CertificateSet,
    rogue_certs: CertificateSet,
    password: None,
) -> None:
    server, recorder = rogue
    opcua_map = gateway_map(server, certs, server_certificate=str(certs.server_certificate))
    rogue_sha = fingerprint(rogue_certs.server_certificate.read_bytes())
    expected = f"server certificate does not match the pinned one (sha256 {rogue_sha}"
    error = await refusal(OpcUaLink(opcua_map, CONTROL), expected)
    assert error.startswith("connect: ServerCertificateError: ")
    assert recorder.received == []


async def test_certificate_outside_the_trust_list_sends_no_credentials(
    rogue: tuple[Server, CredentialRecorder], certs: CertificateSet, tmp_path: Path, password: None
) -> None:
    server, recorder = rogue
    trusted = trust_folder(tmp_path, certs.server_certificate)
    link = OpcUaLink(gateway_map(server, certs, trust_list=trusted), CONTROL)
    await refusal(link, f"server certificate is not trusted by trust_list {trusted}")
    assert recorder.received == []


async def test_an_impostor_with_the_plc_certificate_but_not_its_key_gets_no_credentials(
    certs: CertificateSet, rogue_certs: CertificateSet, password: None
) -> None:
    """The PLC's certificate is public; only its private key proves the PLC."""
    security = ServerSecurity(
        certificate=certs.server_certificate,
        private_key=rogue_certs.server_private_key,
        users={USER: "whatever"},
    )
    async with serve(security) as impostor:
        recorder = CredentialRecorder()
        impostor.handle.server.iserver.set_user_manager(recorder)
        opcua_map = gateway_map(impostor, certs, server_certificate=str(certs.server_certificate))
        link = OpcUaLink(opcua_map, CONTROL, connect_timeout_s=0.5)
        await refusal(link, "no answer within 500 ms while opening the secure channel and session")
        assert recorder.received == []


# --- clear errors -----------------------------------------------------------------------


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def expired(expired_certs: CertificateSet) -> AsyncIterator[Server]:
    async with serve(plc_security(expired_certs)) as server:
        yield server


@pytest.mark.parametrize("trust", ["server_certificate", "trust_list"])
async def test_an_expired_server_certificate_is_named_as_such(
    expired: Server, expired_certs: CertificateSet, tmp_path: Path, password: None, trust: str
) -> None:
    pinned = expired_certs.server_certificate
    setting = str(pinned) if trust == "server_certificate" else trust_folder(tmp_path, pinned)
    opcua_map = gateway_map(expired, expired_certs, **{trust: setting})
    expiry = x509.load_der_x509_certificate(pinned.read_bytes()).not_valid_after_utc
    expected = f"server certificate expired on {expiry:%Y-%m-%d %H:%M:%S} UTC"
    await refusal(OpcUaLink(opcua_map, CONTROL), expected)


async def test_a_wrong_password_is_named_as_such(
    plc: Server, certs: CertificateSet, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(PASSWORD_ENV, "wrong")
    opcua_map = gateway_map(plc, certs, server_certificate=str(certs.server_certificate))
    error = await refusal(
        OpcUaLink(opcua_map, CONTROL), "server rejected the user name or password"
    )
    assert error.endswith("(BadUserAccessDenied)")


# --- the genuine PLC is reached both ways -----------------------------------------------


async def connected_round_trip(server: Server, opcua_map: OpcUaMap) -> None:
    link = OpcUaLink(opcua_map, CONTROL)
    await link.start()
    try:
        async with asyncio.timeout(3.0):
            while not link.connected:  # noqa: ASYNC110 - PlcLink is polled by design
                await asyncio.sleep(0.005)
        server.image.inputs = inputs(trolley_speed_mps=0.12, remote_enable=True)
        await server.handle.publish()
        assert await link.read_inputs() == server.image.inputs
    finally:
        await link.close()


async def test_the_plc_in_the_trust_list_is_reached(
    plc: Server, certs: CertificateSet, tmp_path: Path, password: None
) -> None:
    trusted = trust_folder(tmp_path, certs.server_certificate)
    await connected_round_trip(plc, gateway_map(plc, certs, trust_list=trusted))


def ca_issued_server(folder: Path) -> tuple[Path, Path, Path]:
    """A CA and a server certificate it issued: (CA certificate, server certificate, key)."""
    folder.mkdir()
    now = datetime.datetime.now(datetime.UTC)
    ca_key = rsa.generate_private_key(public_exponent=65537, key_size=2048)
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "plant CA")])
    ca = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=30))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), False)
        .sign(ca_key, hashes.SHA256())
    )
    key = rsa.generate_private_key(public_exponent=65537, key_size=2048)
    server = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "soft-PLC")]))
        .issuer_name(ca_name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=30))
        .add_extension(
            x509.SubjectAlternativeName(
                [x509.UniformResourceIdentifier(SERVER_APPLICATION_URI), x509.DNSName("localhost")]
            ),
            critical=False,
        )
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=True,
                key_encipherment=True,
                data_encipherment=True,
                key_agreement=False,
                key_cert_sign=False,
                crl_sign=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]), False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), False
        )
        .sign(ca_key, hashes.SHA256())
    )
    paths = folder / "ca.der", folder / "plc.der", folder / "plc.pem"
    paths[0].write_bytes(ca.public_bytes(serialization.Encoding.DER))
    paths[1].write_bytes(server.public_bytes(serialization.Encoding.DER))
    paths[2].write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )
    )
    return paths


async def test_a_server_certificate_issued_by_a_trusted_ca_is_reached(
    certs: CertificateSet, tmp_path: Path, password: None
) -> None:
    ca, certificate, key = await asyncio.to_thread(ca_issued_server, tmp_path / "ca")
    security = ServerSecurity(
        certificate=certificate,
        private_key=key,
        users={USER: PASSWORD},
        trusted_client_certificates=(certs.client_certificate,),
    )
    async with serve(security) as server:
        trusted = trust_folder(tmp_path, ca)  # the CA only, not the server's certificate
        await connected_round_trip(server, gateway_map(server, certs, trust_list=trusted))


async def test_the_lab_rig_profile_policy_none_on_loopback_still_connects() -> None:
    security = lab_map().security
    assert security.policy == "None" and not security.allow_insecure
    async with serve() as server:
        await connected_round_trip(server, server.map)
