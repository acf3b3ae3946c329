"""What the MQTT Sparkplug B publisher needs to know: the broker, the ids, the deadbands.

Off unless configured (``enabled``). One session per site: the gateway is one Sparkplug
edge node and each crane one device under it. The broker's address and credentials may
come from the site file or the environment (``CRANE_GATEWAY_MQTT_*``, see
``with_environment``): a container or a systemd unit sets them without editing the site
file. A password is never a field of the file: the file names an environment variable or a
file that holds it, so a site file can be shown, diffed and committed without a secret.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

# Sparkplug 3.0 forbids '+', '/' and '#' in group, edge node and device ids (they are topic
# levels); this keeps them to what is safe in a topic, a file name and a log line alike.
SPARKPLUG_ID = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"
ENV_PREFIX = "CRANE_GATEWAY_MQTT_"
PASSWORD_VARIABLE = ENV_PREFIX + "PASSWORD"  # the password itself, where nothing else names one


class SparkplugTls(BaseModel):
    """TLS to the broker: the CA that signs its certificate, and optionally a client
    certificate (mutual TLS). Off when the site gives no ``tls`` table."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    ca_file: Path | None = Field(
        default=None, description="PEM of the CA to trust; none: the system's trust store"
    )
    cert_file: Path | None = Field(default=None, description="client certificate (PEM)")
    key_file: Path | None = Field(default=None, description="its private key (PEM)")

    @model_validator(mode="after")
    def _cert_with_key(self) -> SparkplugTls:
        if (self.cert_file is None) != (self.key_file is None):
            raise ValueError("tls.cert_file and tls.key_file go together")
        return self


class Deadbands(BaseModel):
    """How far a value moves before DDATA reports it (report by exception). A state, a
    code, a text or a flag is reported on every change. 5 mm/s is 3 % of the lab rig's
    cruise speed (0.176 m/s), so an acceleration at its a_max (0.15 m/s^2) is reported at
    every 10 Hz sample; 5 mm of rope changes a 1 m pendulum's period by 0.25 %; 0.01 deg
    is the residual swing the design calls calm (tests/hil_support.py CALM_DEG)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    speed_mps: float = Field(default=0.005, ge=0.0)
    rope_m: float = Field(default=0.005, ge=0.0)
    swing_deg: float = Field(default=0.01, ge=0.0)


class SparkplugConfig(BaseModel):
    """The site's Sparkplug B session, as the site file or the environment give it."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    enabled: bool = False
    host: str = Field(default="127.0.0.1", min_length=1, description="the broker's address")
    port: int = Field(default=1883, ge=1, le=65535, description="8883 is usual with TLS")
    tls: SparkplugTls | None = None
    username: str | None = None
    password_env: str | None = Field(
        default=None, description="the environment variable that holds the password"
    )
    password_file: Path | None = Field(
        default=None, description="a file that holds the password (its first line)"
    )
    group_id: Annotated[str, Field(pattern=SPARKPLUG_ID)] = "cranes"
    edge_node_id: Annotated[str, Field(pattern=SPARKPLUG_ID)] = "crane-gateway"
    primary_host_id: Annotated[str | None, Field(pattern=SPARKPLUG_ID)] = Field(
        default=None,
        description="the primary host application: births wait for its STATE online, "
        "and its going offline ends the session (Sparkplug 3.0)",
    )
    deadbands: Deadbands = Deadbands()
    period_s: float = Field(
        default=0.1, ge=0.01, le=10.0, description="how often the cranes' records are read"
    )
    keepalive_s: int = Field(
        default=10, ge=1, le=600, description="MQTT keep alive: how soon the broker tells NDEATH"
    )
    connect_timeout_s: float = Field(default=5.0, gt=0.0, le=60.0)
    reconnect_min_s: float = Field(default=0.5, gt=0.0, le=60.0)
    reconnect_max_s: float = Field(default=30.0, gt=0.0, le=600.0)
    buffer_dir: Path | None = Field(
        default=None,
        description="where data are kept while the broker is away, and the next bdSeq; "
        "none: in memory (lost with the process)",
    )
    buffer_max_bytes: int = Field(
        default=16 * 1024 * 1024,
        ge=4096,
        description="the buffer's bound: past it the oldest records are dropped and counted",
    )
    reset_enabled: bool = Field(default=False, description="DCMD Reset allowed")

    @model_validator(mode="after")
    def _consistent(self) -> SparkplugConfig:
        if self.password_env is not None and self.password_file is not None:
            raise ValueError("password_env or password_file, not both")
        if self.username is None and (self.password_env or self.password_file):
            raise ValueError("a password without a username: MQTT sends none")
        if self.reconnect_max_s < self.reconnect_min_s:
            raise ValueError("reconnect_max_s is below reconnect_min_s")
        return self

    def password(self, environ: Mapping[str, str] | None = None) -> str | None:
        """The password, read when the session connects (a rotated file is picked up at
        the next connect): from ``password_env``, ``password_file``, or else
        ``CRANE_GATEWAY_MQTT_PASSWORD`` where set; ValueError naming the variable or file
        that is missing."""
        env = os.environ if environ is None else environ
        if self.password_env is not None:
            if self.password_env not in env:
                raise ValueError(f"password_env: {self.password_env} is not set")
            return env[self.password_env]
        if self.password_file is not None:
            try:
                text = self.password_file.read_text(encoding="utf-8")
            except OSError as error:
                raise ValueError(f"password_file: {error}") from None
            return text.splitlines()[0] if text else ""
        return env.get(PASSWORD_VARIABLE)


# The settings the environment may override, and the field each one sets.
ENV_FIELDS: dict[str, tuple[str, ...]] = {
    "ENABLED": ("enabled",),
    "HOST": ("host",),
    "PORT": ("port",),
    "USERNAME": ("username",),
    "PASSWORD_ENV": ("password_env",),
    "PASSWORD_FILE": ("password_file",),
    "CA_FILE": ("tls", "ca_file"),
    "CERT_FILE": ("tls", "cert_file"),
    "KEY_FILE": ("tls", "key_file"),
}


def environment_variables() -> frozenset[str]:
    """Every ``CRANE_GATEWAY_MQTT_*`` variable this config reads (``run`` refuses other
    ``CRANE_GATEWAY_*`` names, so a typo does not pass as a default)."""
    return frozenset({PASSWORD_VARIABLE, *(ENV_PREFIX + suffix for suffix in ENV_FIELDS)})


def with_environment(
    config: SparkplugConfig, environ: Mapping[str, str] | None = None
) -> SparkplugConfig:
    """``config`` with what ``CRANE_GATEWAY_MQTT_{ENABLED,HOST,PORT,USERNAME,PASSWORD_ENV,
    PASSWORD_FILE,CA_FILE,CERT_FILE,KEY_FILE}`` set, validated as the file is; ValueError
    naming the variable and the field. Setting a ``*_FILE`` of TLS turns TLS on.
    (``CRANE_GATEWAY_MQTT_PASSWORD`` is read at each connect: ``SparkplugConfig.password``.)"""
    env = os.environ if environ is None else environ
    data: dict[str, Any] = config.model_dump(exclude_unset=False)
    named: dict[str, str] = {}
    for suffix, path in ENV_FIELDS.items():
        variable = ENV_PREFIX + suffix
        if variable not in env:
            continue
        named[".".join(path)] = variable
        if len(path) == 1:
            data[path[0]] = env[variable]
        else:
            data[path[0]] = dict(data.get(path[0]) or {}) | {path[1]: env[variable]}
    if not named:
        return config
    try:
        return SparkplugConfig.model_validate(data)
    except ValidationError as error:
        problems = []
        for item in error.errors():
            field = ".".join(str(part) for part in item["loc"])
            source = named.get(field, "the site file")
            problems.append(f"{field} (from {source}): {item['msg']}")
        raise ValueError("; ".join(problems)) from None
