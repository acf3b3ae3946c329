"""Is this server the PLC? The certificate check the OPC UA link makes before any session.

Encryption only hides traffic from third parties; it says nothing about who holds the other
end. asyncua's ``Client.set_security`` without a server certificate takes whatever
certificate the endpoint offers, so a rogue server gets an encrypted channel and, in
ActivateSession, the user name and password. Here the link first asks the endpoint for its
description (GetEndpoints, which OPC UA serves over policy None and which carries no
credentials), checks the certificate in it, and only then opens the secure channel,
encrypted to that certificate:

- pinned (``server_certificate``): the DER must equal the pinned file's, byte for byte;
- trust list (``trust_list``): asyncua's ``CertificateValidator`` with its ``TrustStore``
  over that folder (validity period, application URI, key usage, server role, and issued
  by a certificate in the folder or in the folder itself);
- both given: both must hold.

An expired or not yet valid certificate is refused either way. The later steps keep the
check binding: the server proves it holds the certificate's private key by opening the
channel (it decrypts our request and signs its answer), and asyncua refuses a CreateSession
answer whose certificate differs from the channel's. The trust list is read at every
connection attempt, so a renewed PLC certificate dropped into the folder is picked up at
the next reconnect.
"""

from __future__ import annotations

import asyncio
import datetime
import hashlib
import logging
from dataclasses import dataclass
from pathlib import Path

from asyncua import ua
from asyncua.common.utils import ServiceError
from asyncua.crypto import uacrypto
from asyncua.crypto.truststore import TrustStore
from asyncua.crypto.validator import CertificateValidator, CertificateValidatorOptions
from cryptography import x509

from gateway.plc.link import LinkError
from gateway.plc.maps import OpcUaSecurity

# asyncua's TrustStore logs a traceback for every untrusted certificate, at each reconnect
# attempt; ServerCertificateError already says it in one line.
logging.getLogger("asyncuagds.validate").setLevel(logging.CRITICAL)

_VALIDATION = (
    CertificateValidatorOptions.TRUSTED_VALIDATION | CertificateValidatorOptions.PEER_SERVER
)


class ServerCertificateError(LinkError):
    """The server's certificate is not the one this link may talk to; one line, no secrets."""


def fingerprint(der: bytes) -> str:
    """SHA-256 of a DER certificate, as ``openssl x509 -fingerprint -sha256`` shows it."""
    return hashlib.sha256(der).digest().hex(":").upper()


def _utc(moment: datetime.datetime) -> str:
    return moment.strftime("%Y-%m-%d %H:%M:%S UTC")


@dataclass(frozen=True)
class ServerTrust:
    """What the profile trusts: a pinned certificate, a validator over a trust list, or both."""

    pinned: bytes | None
    validator: CertificateValidator | None
    trust_list: str | None

    @classmethod
    async def load(cls, security: OpcUaSecurity) -> ServerTrust:
        pinned = None
        if security.server_certificate is not None:
            pinned = uacrypto.der_from_x509(await _load(security.server_certificate))
        validator = None
        if security.trust_list is not None:
            folder = Path(security.trust_list)
            if not await asyncio.to_thread(folder.is_dir):
                raise ServerCertificateError(f"trust_list {folder} is not a folder")
            store = TrustStore([folder], [])
            await store.load()
            validator = CertificateValidator(_VALIDATION, store)
        return cls(pinned, validator, security.trust_list)

    async def verify(self, endpoint: ua.EndpointDescription) -> bytes:
        """The DER of ``endpoint``'s server certificate; ServerCertificateError if untrusted."""
        if not endpoint.ServerCertificate:
            raise ServerCertificateError("server offers no certificate for a secure policy")
        certificate = uacrypto.x509_from_der(endpoint.ServerCertificate)
        der = uacrypto.der_from_x509(certificate)
        sha = f"sha256 {fingerprint(der)}"
        if self.pinned is not None and der != self.pinned:
            raise ServerCertificateError(
                f"server certificate does not match the pinned one ({sha}; "
                f"pinned sha256 {fingerprint(self.pinned)})"
            )
        now = datetime.datetime.now(datetime.UTC)
        if certificate.not_valid_after_utc < now:
            raise ServerCertificateError(
                f"server certificate expired on {_utc(certificate.not_valid_after_utc)} ({sha})"
            )
        if certificate.not_valid_before_utc > now:
            raise ServerCertificateError(
                "server certificate is not valid before "
                f"{_utc(certificate.not_valid_before_utc)} ({sha})"
            )
        if self.validator is not None:
            try:
                await self.validator.validate(certificate, endpoint.Server)
            except ServiceError as error:
                raise ServerCertificateError(self._refusal(error.code, endpoint, sha)) from None
        return der

    def _refusal(self, code: int, endpoint: ua.EndpointDescription, sha: str) -> str:
        codes = ua.StatusCodes
        if code == codes.BadCertificateUntrusted:
            return f"server certificate is not trusted by trust_list {self.trust_list} ({sha})"
        if code == codes.BadCertificateUriInvalid:
            return (
                "server certificate does not name the server's application URI "
                f"{endpoint.Server.ApplicationUri} ({sha})"
            )
        if code == codes.BadCertificateUseNotAllowed:
            return f"server certificate is not meant for an OPC UA server (key usage; {sha})"
        # a plain int, as asyncua passes itself (its ua.UInt32: a codec marker class)
        return f"server certificate refused: {ua.StatusCode(code).name} ({sha})"  # type: ignore[arg-type]


async def _load(path: str) -> x509.Certificate:
    try:
        return await uacrypto.load_certificate(path)
    except FileNotFoundError:
        raise ServerCertificateError(f"server_certificate {path}: no such file") from None
    except ValueError as error:
        raise ServerCertificateError(
            f"server_certificate {path}: not a certificate ({error})"
        ) from None
