"""The deployment knobs of `crane-gateway run`: flags, else ``CRANE_GATEWAY_*``, else defaults.

A container or a systemd unit configures the service through its environment (an env
file), a person at a terminal through flags. Every knob has both, named alike: ``--state-dir``
is ``CRANE_GATEWAY_STATE_DIR``, ``--api`` is ``CRANE_GATEWAY_API``. A flag given on the
command line wins over the environment; an empty variable counts as unset. pydantic-settings
reads the environment and validates both sources alike, so a bad value is refused with the
knob's flag and variable named, as one line (exit status 2).

The crane itself (geometry, tables, PLC map, limits) lives in the profile, never here:
these are only where things are and who may change them.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, SecretStr, ValidationError, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from gateway.north.sparkplug_config import environment_variables as mqtt_environment_variables

ENV_PREFIX = "CRANE_GATEWAY_"
DEFAULT_API = "127.0.0.1:8080"
# The stop door (gateway.api.stop_door): "auto" is loopback at the API's port + 1.
STOP_API_AUTO = "auto"
STOP_API_OFF = "off"
STOP_API_HOST = "127.0.0.1"
# systemd's StateDirectory= hands the unit its writable folder in this variable.
SYSTEMD_STATE_ENV = "STATE_DIRECTORY"

LogLevel = Literal["debug", "info", "warning", "error", "critical"]
LogFormat = Literal["text", "json"]


class SettingsError(ValueError):
    """A knob with a bad value: one line naming its flag and environment variable."""


def parse_listen(text: str) -> tuple[str, int]:
    """'HOST:PORT' or '[v6]:PORT' -> (host, port)."""
    host, sep, port = text.rpartition(":")
    host = host.removeprefix("[").removesuffix("]")
    if not sep or not host or not (port.isascii() and port.isdigit()) or int(port) > 65535:
        raise ValueError(f"'{text}': expected HOST:PORT, for example {DEFAULT_API}")
    return host, int(port)


class GatewaySettings(BaseSettings):
    """Where the service listens, what it reads and writes, and how it logs."""

    model_config = SettingsConfigDict(
        env_prefix=ENV_PREFIX, env_ignore_empty=True, extra="forbid", frozen=True
    )

    profile: Path | None = Field(
        default=None, description="the crane's profile (TOML); read-only is fine with a state dir"
    )
    api: str = Field(default=DEFAULT_API, description="HOST:PORT the REST API listens on")
    stop_api: str = Field(
        default=STOP_API_AUTO,
        description="HOST:PORT of the stop door, a listener of its own for stop and health; "
        f"'{STOP_API_AUTO}': {STOP_API_HOST} at the API's port + 1 (any free port when the "
        f"API's is 0), '{STOP_API_OFF}': none",
    )
    token: SecretStr | None = Field(
        default=None, description="the API token (16+ characters); prefer token_file"
    )
    token_file: Path | None = Field(default=None, description="file holding the API token")
    users_file: Path | None = Field(
        default=None, description="named tokens with roles (the file `crane-gateway token` writes)"
    )
    profiles_dir: Path | None = Field(
        default=None, description="profiles the API lists (default: the profile's folder)"
    )
    state_dir: Path | None = Field(
        default=None,
        description="writable folder for the working copy of the profile and the audit log "
        f"(default: ${SYSTEMD_STATE_ENV}, as systemd's StateDirectory= sets it)",
    )
    log_level: LogLevel = Field(default="info", description="lowest level logged")
    log_format: LogFormat = Field(default="text", description="text lines or JSON lines")
    audit_log: Path | None = Field(
        default=None,
        description="append-only audit log (JSON lines); default crane-gateway-audit.jsonl "
        "next to the working profile (in the state directory when there is one)",
    )
    site: Path | None = Field(
        default=None,
        description="site file: the cranes this host runs and what it serves north beside "
        "them (OPC UA server, MQTT Sparkplug B; gateway.site); none: the one crane of the "
        "profile, nothing north but the REST API",
    )

    @field_validator("api")
    @classmethod
    def _listen_address(cls, value: str) -> str:
        parse_listen(value)
        return value

    @field_validator("stop_api")
    @classmethod
    def _door_address(cls, value: str) -> str:
        if value not in (STOP_API_AUTO, STOP_API_OFF):
            parse_listen(value)
        return value

    @field_validator("log_level", "log_format", mode="before")
    @classmethod
    def _lower_case(cls, value: Any) -> Any:
        return value.lower() if isinstance(value, str) else value

    @property
    def listen(self) -> tuple[str, int]:
        return parse_listen(self.api)

    @property
    def stop_listen(self) -> tuple[str, int] | None:
        """Where the stop door listens (None: it is off)."""
        if self.stop_api == STOP_API_OFF:
            return None
        if self.stop_api == STOP_API_AUTO:
            port = self.listen[1]
            if port == 65535:
                raise SettingsError(
                    f"{flag_of('stop_api')} {STOP_API_AUTO}: the API's port is "
                    "65535, the last; give the door's HOST:PORT or 'off'"
                )
            return STOP_API_HOST, port + 1 if port else 0
        return parse_listen(self.stop_api)


def flag_of(field: str) -> str:
    return "--" + field.replace("_", "-")


def env_of(field: str) -> str:
    return ENV_PREFIX + field.upper()


def load_settings(flags: Mapping[str, Any]) -> GatewaySettings:
    """Flags that were given (not None) over ``CRANE_GATEWAY_*`` over the defaults.

    pydantic-settings reads the process environment (init arguments, the flags, take
    precedence over it); a state directory falls back to systemd's ``$STATE_DIRECTORY``.
    Unknown ``CRANE_GATEWAY_*`` variables are refused (the MQTT session's own
    ``CRANE_GATEWAY_MQTT_*`` are known): a typo must not pass silently as a default.
    SettingsError names the knob by the source it came from.
    """
    environ = os.environ
    known = {env_of(name) for name in GatewaySettings.model_fields}
    known |= mqtt_environment_variables()  # the site's MQTT session reads these (gateway.site)
    unknown = sorted(k for k in environ if k.startswith(ENV_PREFIX) and k not in known)
    if unknown:
        raise SettingsError(f"{unknown[0]}: no such setting (known: {', '.join(sorted(known))})")
    given = {name: value for name, value in flags.items() if value is not None}
    systemd_state = environ.get(SYSTEMD_STATE_ENV, "")
    if "state_dir" not in given and not environ.get(env_of("state_dir")) and systemd_state:
        # StateDirectory=a b hands over "a:b"; the first is the unit's own.
        given["state_dir"] = systemd_state.split(":")[0]
    try:
        return GatewaySettings(**given)
    except ValidationError as error:
        first = error.errors()[0]
        name = str(first["loc"][0]) if first["loc"] else "settings"
        source = flag_of(name) if name in given else env_of(name)
        raise SettingsError(f"{source}: {first['msg']}") from None
