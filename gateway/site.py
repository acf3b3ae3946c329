"""The site file: the cranes one host runs, and what it serves beside them (``run --site``).

A crane's profile says how to drive that crane; which cranes share the host, and what the
plant's network sees of the site (the OPC UA server north, the MQTT Sparkplug B session),
is one per host however many cranes it runs, so it lives here and not in any profile.
Everything north is off unless the file turns it on, and every field is checked when the
file is read: an unknown key, a bad value or a crane named twice stops ``run`` with exit 2
naming the field, before any process starts. Without ``[cranes]`` the site is the one
crane of ``--profile``.

    [cranes.bay-1]         # the crane's name on the site: its URL, browse name, device id
    profile = "bay-1.toml"
    [cranes.bay-2]
    profile = "bay-2.toml"
    [north.opcua]          # gateway.north.opcua_config.OpcUaNorthConfig
    enabled = true
    ...
    [north.mqtt]           # gateway.north.sparkplug_config.SparkplugConfig
    enabled = true
    ...
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from gateway.north.crane_source import CRANE_NAME_PATTERN
from gateway.north.opcua_config import OpcUaNorthConfig
from gateway.north.sparkplug_config import SparkplugConfig, with_environment
from gateway.profiles import ProfileError, format_validation_error

M = TypeVar("M", bound=BaseModel)


class NorthConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    opcua: OpcUaNorthConfig = Field(
        default_factory=OpcUaNorthConfig, description="the OPC UA server (Cranes & Hoists)"
    )
    mqtt: SparkplugConfig = Field(
        default_factory=SparkplugConfig, description="the MQTT Sparkplug B edge node"
    )


class SiteCrane(BaseModel):
    """One crane of the site: its profile, and where its working copy is kept."""

    model_config = ConfigDict(extra="forbid")

    profile: Path = Field(description="the crane's profile (relative: from the site file)")
    state_dir: Path | None = Field(
        default=None,
        description="writable folder for this crane's working profile (default: the run's "
        "state directory's folder named after the crane, when there is one)",
    )


CraneName = Annotated[str, Field(pattern=CRANE_NAME_PATTERN)]


class SiteConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    cranes: dict[CraneName, SiteCrane] = Field(
        default_factory=dict,
        description="the cranes this host runs, by name (none: the one of --profile)",
    )
    north: NorthConfig = Field(default_factory=NorthConfig)

    @property
    def serves_north(self) -> bool:
        return self.north.opcua.enabled or self.north.mqtt.enabled


def site_from(path: Path | None, environ: Mapping[str, str] | None = None) -> SiteConfig:
    """The site as ``run`` serves it: the file's (or nothing enabled without one), with the
    MQTT session's ``CRANE_GATEWAY_MQTT_*`` over it, checked before anything starts."""
    site = load_site(path) if path is not None else SiteConfig()
    mqtt = with_environment(site.north.mqtt, environ)
    if mqtt is site.north.mqtt:
        return site
    return site.model_copy(update={"north": site.north.model_copy(update={"mqtt": mqtt})})


def load_site(path: Path) -> SiteConfig:
    """Read and validate a site file; ProfileError (exit 2) with one clear line otherwise.
    Relative paths in it (certificates, folders) are taken from the file's folder."""
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ProfileError(f"{path}: no such site file") from None
    except tomllib.TOMLDecodeError as error:
        raise ProfileError(f"{path}: not valid TOML: {error}") from None
    try:
        site = SiteConfig.model_validate(data)
    except ValidationError as error:
        message = f"{path}: {format_validation_error(error, SiteConfig)}"
        raise ProfileError(message, error.errors(include_url=False)) from None
    return _anchored(site, path.resolve().parent)


def _anchored(model: M, base: Path) -> M:
    """``model`` with every relative path in it taken from ``base``: a service's working
    directory is nobody's choice, the site file's folder is the integrator's."""
    changes: dict[str, object] = {}
    for name, value in model:
        if isinstance(value, Path) and not value.is_absolute():
            changes[name] = base / value
        elif isinstance(value, BaseModel):
            changes[name] = _anchored(value, base)
        elif isinstance(value, dict) and any(isinstance(v, BaseModel) for v in value.values()):
            changes[name] = {key: _anchored(v, base) for key, v in value.items()}
    return model.model_copy(update=changes) if changes else model
