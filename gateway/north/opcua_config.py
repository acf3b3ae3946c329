"""How the northbound OPC UA server is set up: off by default, on loopback, secured.

The defaults are the safe ones, so a profile or site file that only says ``enabled =
true`` gets a server on 127.0.0.1 that admits Basic256Sha256 SignAndEncrypt channels only,
from the client certificates of its trust list only, and user sessions only:

- **Users and passwords**: the gateway's token file (``gateway.tokens``) is the password
  store. A user logs in with the name of a token and the token as its password; the
  session gets the token's role (viewer reads, operator may call Stop, Reset where
  enabled). So no second credential file exists to leak or to forget when a token is
  rotated or removed: that counts from the next session. ``users`` may narrow this: only
  the names listed may log in over OPC UA, each with at most the role listed (never more
  than its token's). A crane's own ``users`` (``cranes``) narrows it again for that crane.
- **Anonymous sessions** are refused unless ``allow_anonymous``: then they may browse,
  read and subscribe, and no method call of theirs is carried out.
- **Security policy None** only where listed in ``security_policies``: it sends user
  tokens and everything else in clear text, and is meant for a lab bench, never a site.

Nothing here holds a secret: the paths name files the site keeps (the server's key, the
token file), none of which are in the repository.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from gateway.north.crane_source import CRANE_NAME_PATTERN
from gateway.tokens import NAME_PATTERN, Role

SecurityPolicyName = Literal["Basic256Sha256_SignAndEncrypt", "None"]
SIGN_AND_ENCRYPT: SecurityPolicyName = "Basic256Sha256_SignAndEncrypt"
NO_SECURITY: SecurityPolicyName = "None"
UserName = Annotated[str, Field(pattern=NAME_PATTERN)]


class CraneAccess(BaseModel):
    """What the site says of one crane, where it differs from the server's own setting."""

    model_config = ConfigDict(extra="forbid")

    reset_enabled: bool | None = Field(
        default=None, description="Reset via OPC UA on this crane (None: the server's setting)"
    )
    users: dict[UserName, Role] | None = Field(
        default=None,
        description="who may command this crane and with which role at most (None: the "
        "server's users); a user not listed here has no more than viewer on this crane",
    )


class OpcUaNorthConfig(BaseModel):
    """The ``[north.opcua]`` table (the integrator wires it into profile and site files)."""

    model_config = ConfigDict(extra="forbid")

    enabled: bool = False
    host: str = Field(
        default="127.0.0.1", min_length=1, description="the address to bind, loopback unless told"
    )
    port: int = Field(default=4841, ge=0, le=65535, description="0: any free port (tests)")
    security_policies: list[SecurityPolicyName] = Field(
        default=[SIGN_AND_ENCRYPT],
        min_length=1,
        description="'None' only when listed: clear text, for a lab bench only",
    )
    certificate: Path | None = Field(
        default=None, description="the server's application instance certificate (DER or PEM)"
    )
    private_key: Path | None = Field(default=None, description="its private key (PEM)")
    trusted_clients: Path | None = Field(
        default=None,
        description="the trust list: a folder of the client certificates (DER or PEM) admitted",
    )
    token_file: Path | None = Field(
        default=None,
        description="the password store: the gateway's token file (user = token name, "
        "password = the token)",
    )
    users: dict[UserName, Role] | None = Field(
        default=None,
        description="the token names that may log in over OPC UA, each with at most this "
        "role (None: every token of the file, with its own role)",
    )
    allow_anonymous: bool = Field(
        default=False, description="admit anonymous sessions: browse, read, subscribe only"
    )
    reset_enabled: bool = Field(default=False, description="Reset may be called via OPC UA")
    update_hz: float = Field(
        default=10.0, gt=0.0, le=50.0, description="how often the nodes take the newest records"
    )
    cranes: dict[Annotated[str, Field(pattern=CRANE_NAME_PATTERN)], CraneAccess] = Field(
        default_factory=dict, description="per crane, where the site says so"
    )

    @model_validator(mode="after")
    def _secure_needs_its_files(self) -> OpcUaNorthConfig:
        """A secured endpoint cannot start without its certificate, key and trust list,
        nor admit a user without the token file: say so when the file is read, not later."""
        if not self.enabled:
            return self
        missing = []
        if SIGN_AND_ENCRYPT in self.security_policies:
            missing += [
                name
                for name in ("certificate", "private_key", "trusted_clients")
                if getattr(self, name) is None
            ]
        if self.token_file is None and not self.allow_anonymous:
            missing.append("token_file")
        if missing:
            raise ValueError(
                f"{', '.join(missing)}: required when enabled "
                f"(security_policies {self.security_policies}, allow_anonymous "
                f"{self.allow_anonymous})"
            )
        return self

    def crane_reset_enabled(self, crane: str) -> bool:
        """Whether Reset may be called on ``crane``."""
        access = self.cranes.get(crane)
        if access is None or access.reset_enabled is None:
            return self.reset_enabled
        return access.reset_enabled

    def role_on(self, crane: str, user: str, role: Role) -> Role:
        """The role a user whose session has ``role`` has on ``crane``."""
        access = self.cranes.get(crane)
        if access is None or access.users is None:
            return role
        allowed = access.users.get(user, Role.VIEWER)
        return allowed if role.allows(allowed) else role
