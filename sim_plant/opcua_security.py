"""What the soft-PLC needs for a secured OPC UA endpoint: certificates, users, trust.

OPC UA application instance certificates must carry the application URI as a URI
SubjectAlternativeName, and peers check key usage and extended key usage, so the
certificates generated here follow OPC 10000-6 6.2.2 rather than a generic TLS recipe.
asyncua's defaults admit every user (and make a user called "admin" an Admin who may
write read-only nodes) and every client certificate; ``SoftPlcUserManager`` replaces them.

Generating RSA keys takes tens of milliseconds each: call ``generate_certificates``
before serving, or through ``asyncio.to_thread``, never inside a running control loop.
"""

from __future__ import annotations

import datetime
import hmac
import ipaddress
import socket
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from asyncua.crypto.permission_rules import User, UserRole
from asyncua.server.user_managers import UserManager
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import rsa
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

SERVER_APPLICATION_URI = "urn:crane-gateway:softplc:server"
CLIENT_APPLICATION_URI = "urn:crane-gateway:gateway:client"


@dataclass(frozen=True)
class CertificateSet:
    """Paths of a generated server and client key pair (certificates DER, keys PEM)."""

    server_certificate: Path
    server_private_key: Path
    client_certificate: Path
    client_private_key: Path


@dataclass(frozen=True)
class ServerSecurity:
    """Basic256Sha256 SignAndEncrypt for the soft-PLC's endpoint.

    ``users`` maps user name to password; when it is empty only anonymous sessions are
    admitted. ``trusted_client_certificates`` pins the client certificates accepted;
    when empty, any client certificate is accepted (as asyncua does). ``output_users``: the
    users whose sessions may own the outputs (`sim_plant.opcua_access`), the gateway's;
    None: every user in ``users`` (``crane-sim --opcua-user`` configures one, the
    gateway's). Other users' sessions may read, as an HMI's do, and never write.
    """

    certificate: Path
    private_key: Path
    users: Mapping[str, str] = field(default_factory=dict)
    trusted_client_certificates: tuple[Path, ...] = ()
    output_users: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        unknown = set(self.output_users or ()) - set(self.users)
        if unknown:
            raise ValueError(f"output_users: {', '.join(sorted(unknown))} not among the users")

    def owners(self) -> tuple[str, ...]:
        """The users whose sessions may own the outputs."""
        return tuple(self.users) if self.output_users is None else self.output_users


def _application_certificate(
    common_name: str,
    application_uri: str,
    hostnames: tuple[str, ...],
    usage: x509.ObjectIdentifier,
    issued_at: datetime.datetime,
    days: int,
) -> tuple[x509.Certificate, rsa.RSAPrivateKey]:
    key = rsa.generate_private_key(public_exponent=65537, key_size=2048)
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])
    alt_names: list[x509.GeneralName] = [x509.UniformResourceIdentifier(application_uri)]
    alt_names += [x509.DNSName(host) for host in hostnames]
    alt_names.append(x509.IPAddress(ipaddress.IPv4Address("127.0.0.1")))
    certificate = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(issued_at - datetime.timedelta(minutes=5))
        .not_valid_after(issued_at + datetime.timedelta(days=days))
        .add_extension(x509.SubjectAlternativeName(alt_names), critical=False)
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
        .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    return certificate, key


def _write_pair(
    directory: Path, stem: str, certificate: x509.Certificate, key: rsa.RSAPrivateKey
) -> tuple[Path, Path]:
    cert_path = directory / f"{stem}.der"
    key_path = directory / f"{stem}.pem"
    cert_path.write_bytes(certificate.public_bytes(serialization.Encoding.DER))
    key_path.write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )
    )
    key_path.chmod(0o600)
    return cert_path, key_path


def generate_certificates(
    directory: str | Path,
    *,
    server_uri: str = SERVER_APPLICATION_URI,
    client_uri: str = CLIENT_APPLICATION_URI,
    days: int = 365,
    issued_at: datetime.datetime | None = None,
) -> CertificateSet:
    """Self-signed server (``plc.der``/``.pem``) and client (``gateway``) pairs in ``directory``.

    Blocking (key generation and file writes). The host's name, ``localhost`` and
    127.0.0.1 go into the SubjectAlternativeName next to the application URI, which
    asyncua checks against the host when it loads a server certificate. The certificates
    are valid from ``issued_at`` (default now, less five minutes of clock skew) for
    ``days``; an ``issued_at`` in the past gives the expired certificate a test needs.
    """
    issued_at = issued_at or datetime.datetime.now(datetime.UTC)
    target = Path(directory)
    target.mkdir(parents=True, exist_ok=True)
    hostnames = tuple(dict.fromkeys((socket.gethostname(), "localhost")))
    server = _application_certificate(
        "crane-gateway soft-PLC",
        server_uri,
        hostnames,
        ExtendedKeyUsageOID.SERVER_AUTH,
        issued_at,
        days,
    )
    client = _application_certificate(
        "crane-gateway", client_uri, hostnames, ExtendedKeyUsageOID.CLIENT_AUTH, issued_at, days
    )
    server_cert, server_key = _write_pair(target, "plc", *server)
    client_cert, client_key = _write_pair(target, "gateway", *client)
    return CertificateSet(server_cert, server_key, client_cert, client_key)


class SoftPlcUserManager(UserManager):
    """The soft-PLC's gate for ActivateSession: channel, client certificate, user, password.

    asyncua 2.1.0 lets a client open a SecurityPolicy#None channel (meant for GetEndpoints)
    and create and activate a session on it even when no None endpoint is configured, and it
    checks client certificates only against what the client claims in CreateSession. This
    manager sees the certificate the channel was actually secured with (``certificate``, empty
    on a None channel) and is the one place that refuses both. Admins bypass access levels
    in asyncua, so every admitted session gets the plain User role: read-only nodes stay
    read-only. With no users configured, only anonymous sessions are admitted.
    """

    def __init__(
        self,
        users: Mapping[str, str],
        *,
        require_secure_channel: bool = False,
        trusted_clients: Collection[bytes] = (),
    ) -> None:
        self._users = {name: password.encode("utf-8") for name, password in users.items()}
        self._require_secure_channel = require_secure_channel
        self._trusted_clients = frozenset(trusted_clients)

    def get_user(
        self,
        iserver: Any,
        username: str | None = None,
        password: str | None = None,
        certificate: bytes | None = None,
    ) -> User | None:
        if self._require_secure_channel and not certificate:
            return None
        if self._trusted_clients and certificate not in self._trusted_clients:
            return None
        if not self._users:
            return None if username else User(role=UserRole.User)
        expected = self._users.get(username or "")
        if expected is None or password is None:
            return None
        if not hmac.compare_digest(expected, password.encode("utf-8")):
            return None
        return User(role=UserRole.User, name=username)
