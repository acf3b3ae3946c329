"""The OPC UA server's trust list: a folder of client certificates, re-read when it changes.

A SCADA added to the plant, or one whose certificate was renewed or withdrawn, must not
wait for a restart of the gateway (which parks every crane of the site): the folder is
looked at again when a session is activated, at most once a second, and read again only
when a certificate file in it was added, removed, replaced or touched (their names, sizes
and times). Sessions already activated keep their channel; a withdrawn certificate is
refused from its next session on.

At start a file that is not a certificate stops the server (a typo in a trust list is a
configuration error, named at once); on a re-read it is logged and left out, and the rest
is taken, so that a withdrawal always takes effect.
"""

from __future__ import annotations

import hmac
import logging
import time
from collections.abc import Callable
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import serialization

from gateway.logs import rate_limit

RECHECK_S = 1.0
SUFFIXES = (".der", ".pem")
log = logging.getLogger(__name__)
rate_limit(log)

Signature = tuple[tuple[str, int, int], ...]


def _signature(folder: Path) -> Signature:
    """Each certificate file's name, size and change time: what a change alters."""
    found = []
    for path in sorted(folder.iterdir()):
        if path.suffix.lower() in SUFFIXES:
            stat = path.stat()
            found.append((path.name, stat.st_size, stat.st_mtime_ns))
    return tuple(found)


def _der(path: Path) -> bytes:
    data = path.read_bytes()
    if path.suffix.lower() == ".der":
        return x509.load_der_x509_certificate(data).public_bytes(serialization.Encoding.DER)
    return x509.load_pem_x509_certificate(data).public_bytes(serialization.Encoding.DER)


class TrustList:
    """``folder``'s certificates (DER or PEM); None: no client certificate is admitted.

    Raises ValueError or OSError when the folder or a certificate in it cannot be read at
    construction. ``clock``: monotonic seconds (the tests' own, to recheck without waiting).
    """

    def __init__(self, folder: Path | None, clock: Callable[[], float] = time.monotonic) -> None:
        self._folder = folder
        self._clock = clock
        self._checked_at = clock()
        self._signature: Signature = ()
        self._certificates: frozenset[bytes] = frozenset()
        if folder is not None:
            self._signature = _signature(folder)
            self._certificates = frozenset(_der(folder / name) for name, *_ in self._signature)

    @property
    def certificates(self) -> frozenset[bytes]:
        """The DER bytes admitted now (after a recheck where one is due)."""
        self._recheck()
        return self._certificates

    def admits(self, certificate: bytes) -> bool:
        return any(hmac.compare_digest(certificate, der) for der in self.certificates)

    def _recheck(self) -> None:
        now = self._clock()
        if self._folder is None or now - self._checked_at < RECHECK_S:
            return
        self._checked_at = now
        try:
            signature = _signature(self._folder)
        except OSError as error:
            log.error("trust list %s not readable, the last one kept: %s", self._folder, error)
            return
        if signature == self._signature:
            return
        certificates = set()
        for name, *_ in signature:
            try:
                certificates.add(_der(self._folder / name))
            except (OSError, ValueError) as error:
                log.error("trust list: %s left out, not a certificate: %s", name, error)
        added = len(certificates - self._certificates)
        removed = len(self._certificates - certificates)
        self._signature, self._certificates = signature, frozenset(certificates)
        log.warning(
            "trust list %s read again: %d certificates (%d added, %d withdrawn)",
            self._folder,
            len(certificates),
            added,
            removed,
        )
