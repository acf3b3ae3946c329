"""Who may do what, and the record of what they did: one for the whole site.

A site's cranes each have an API of their own (``gateway.api.app``), but one token file,
one set of dashboard logins and one audit log: an engineer logs in once and sees every
crane, and an auditor reads one file, each line naming its crane. The objects here are
shared by every crane's app (and the stop door's thread); each is safe from two threads.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from gateway.api.login_limit import LoginLimit
from gateway.api.sessions import SessionStore
from gateway.audit import AuditLog
from gateway.tokens import TokenStore


@dataclass(frozen=True)
class SiteAccess:
    tokens: TokenStore
    sessions: SessionStore
    login_limit: LoginLimit
    audit: AuditLog

    @classmethod
    def open(cls, token: str | None, users_file: Path | None, audit_file: Path) -> SiteAccess:
        """``token``: the single token of an engineer named "admin"; ``users_file``: named
        tokens with roles (``gateway.tokens``), re-read when it changes. Neither: read-only."""
        return cls(
            TokenStore(token, users_file), SessionStore(), LoginLimit(), AuditLog(audit_file)
        )
