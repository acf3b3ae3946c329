"""Named API tokens with roles, stored hashed, rotated without a restart.

Who may change what on a crane is a matter of role, and who did it a matter of name:

- ``viewer``: reads only (reads are public on the loopback listener today, so a viewer
  token mostly names a dashboard or a poller);
- ``operator``: stop, fault reset, payload selection;
- ``engineer``: everything, configuration, ERL solve and apply included.

The token file is JSON, ``{"tokens": [{"name": "ann", "role": "operator", "sha256":
"<hex>"}]}``: the SHA-256 of each token, never the token. ``crane-gateway token add``
makes a token (32 random bytes, URL-safe), prints it once and writes its hash; a person
who reads the file learns no token from it. A slow password hash (scrypt, PBKDF2) would
protect guessable passwords, but these tokens are random with 256 bits, out of reach of
guessing however fast the hash, and a slow hash would cost every state-changing request
tens of milliseconds of the event loop.

``TokenStore.identify`` looks at the file's identity (inode, size, mtime) on every call,
a ``stat`` of a few microseconds, and reads it again when it changed: a token added,
rotated or removed counts from the next request, without a restart. A file that cannot
be read or parsed admits nobody from it (an edit half-done must not keep a removed token
alive) and is logged once per change; the single token of ``--token-file`` or the
environment keeps working through that, as an ``engineer`` named "admin". The store is
asked from two threads (the main API's event loop and the stop door's), so a re-read holds
a lock: the file's identity and its entries change together.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import os
import secrets
import threading
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Annotated

from pydantic import BaseModel, Field, ValidationError, model_validator

from gateway.profiles import atomic_write_text

NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.@-]{0,63}$"
ADMIN_NAME = "admin"
log = logging.getLogger(__name__)


class Role(StrEnum):
    VIEWER = "viewer"
    OPERATOR = "operator"
    ENGINEER = "engineer"

    def allows(self, needed: Role) -> bool:
        """Each role may do what the roles before it may."""
        order = list(Role)
        return order.index(self) >= order.index(needed)


@dataclass(frozen=True)
class Identity:
    """Who a request's token belongs to: its name (events, audit log) and its role."""

    name: str
    role: Role


class TokenEntry(BaseModel):
    name: Annotated[str, Field(pattern=NAME_PATTERN)]
    role: Role
    sha256: Annotated[str, Field(pattern=r"^[0-9a-f]{64}$", description="of the token, hex")]


class TokenFile(BaseModel):
    tokens: list[TokenEntry] = []

    @model_validator(mode="after")
    def _names_unique(self) -> TokenFile:
        names = [entry.name for entry in self.tokens]
        twice = sorted({name for name in names if names.count(name) > 1})
        if twice:
            raise ValueError(f"token names must be unique: {', '.join(twice)}")
        return self


def digest(token: str) -> str:
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


def read_token_file(path: Path) -> TokenFile:
    """The file's entries; ValueError naming the file and the problem."""
    try:
        return TokenFile.model_validate_json(path.read_bytes())
    except ValidationError as error:
        first = error.errors()[0]
        where = ".".join(str(part) for part in first["loc"]) or "file"
        raise ValueError(f"token file {path}: {where}: {first['msg']}") from None


def _write(path: Path, entries: TokenFile) -> None:
    """Atomically, so the gateway reads the old file or the new one; private when new."""
    atomic_write_text(path, json.dumps(entries.model_dump(mode="json"), indent=2) + "\n")


def _load_or_empty(path: Path) -> TokenFile:
    return read_token_file(path) if path.exists() else TokenFile()


def add_token(path: Path, name: str, role: Role) -> str:
    """A fresh token for a new ``name``: its hash written, the token returned (shown once)."""
    entries = _load_or_empty(path)
    if any(entry.name == name for entry in entries.tokens):
        raise ValueError(f"a token named '{name}' exists: rotate or remove it")
    token = secrets.token_urlsafe(32)
    entry = TokenEntry(name=name, role=role, sha256=digest(token))
    _write(path, TokenFile(tokens=[*entries.tokens, entry]))
    return token


def rotate_token(path: Path, name: str) -> str:
    """A fresh token for ``name`` (same role): the old one stops working at once."""
    entries = _load_or_empty(path)
    token = secrets.token_urlsafe(32)
    found = False
    updated = []
    for entry in entries.tokens:
        if entry.name == name:
            found = True
            entry = entry.model_copy(update={"sha256": digest(token)})
        updated.append(entry)
    if not found:
        raise ValueError(f"no token named '{name}' in {path}")
    _write(path, TokenFile(tokens=updated))
    return token


def remove_token(path: Path, name: str) -> None:
    entries = _load_or_empty(path)
    kept = [entry for entry in entries.tokens if entry.name != name]
    if len(kept) == len(entries.tokens):
        raise ValueError(f"no token named '{name}' in {path}")
    _write(path, TokenFile(tokens=kept))


class TokenStore:
    """The single admin token and the token file, asked per request who a token is."""

    def __init__(self, admin_token: str | None = None, path: Path | None = None) -> None:
        self._admin = digest(admin_token) if admin_token else None
        self.path = path
        self._seen: tuple[int, int, int] | None = None
        self._entries: list[TokenEntry] = []
        self._problem: str | None = None
        self._lock = threading.Lock()

    @property
    def configured(self) -> bool:
        """Whether any token can succeed (else state-changing calls are disabled)."""
        return self._admin is not None or self.path is not None

    def identify(self, token: str) -> Identity | None:
        """Who ``token`` is, or None. Every entry is compared in constant time."""
        return self.identify_digest(digest(token))

    def identify_digest(self, wanted: str) -> Identity | None:
        """Who the token with SHA-256 ``wanted`` (hex) is, or None: a dashboard session
        keeps the digest of the token it was opened with, never the token."""
        if self._admin is not None and hmac.compare_digest(wanted, self._admin):
            return Identity(ADMIN_NAME, Role.ENGINEER)
        found: Identity | None = None
        for entry in self._current():
            if hmac.compare_digest(wanted, entry.sha256):
                found = Identity(entry.name, entry.role)
        return found

    def _current(self) -> list[TokenEntry]:
        if self.path is None:
            return []
        with self._lock:
            return self._current_locked(self.path)

    def _current_locked(self, path: Path) -> list[TokenEntry]:
        try:
            stat = os.stat(path)
        except OSError as error:
            self._seen, self._entries = None, []
            self._tell(f"token file {path}: {error.strerror or error}")
            return []
        seen = (stat.st_ino, stat.st_size, stat.st_mtime_ns)
        if seen != self._seen:
            self._seen = seen
            try:
                self._entries = read_token_file(path).tokens
            except (ValueError, OSError) as error:
                self._entries = []
                self._tell(f"{error}: no token of the file is accepted")
            else:
                self._problem = None
                log.info("token file %s: %d token(s)", path, len(self._entries))
        return self._entries

    def _tell(self, problem: str) -> None:
        """Logged once per problem, not once per request."""
        if problem != self._problem:
            self._problem = problem
            log.error("%s", problem)
