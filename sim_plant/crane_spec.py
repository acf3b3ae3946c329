"""One ``--crane NAME=PROFILE[@HOST:PORT]`` of a multi-crane `crane-sim`, checked at the door.

The name labels the crane in crane-sim's announcements and logs (a parent process matches
``crane-sim: crane NAME Modbus TCP on HOST:PORT`` to learn each port), so it is kept to
characters that need no quoting anywhere: letters, digits, ``_`` and ``-``, at most 40.
The address is split off at the last ``@`` (a profile path with an ``@`` in it then needs
an address after it); without one the crane listens on 127.0.0.1 at its map's port, as
``--profile`` does. Port 0 binds a free port.
"""

from __future__ import annotations

import argparse
import re
from collections.abc import Sequence
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, ValidationError

NAME_PATTERN = r"^[A-Za-z0-9_-]{1,40}$"
_NAME = re.compile(NAME_PATTERN)


class CraneSpec(BaseModel):
    """A crane to simulate: its name, its profile, and where its Modbus server listens
    (``port`` None: the profile's map's port)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field(pattern=NAME_PATTERN)
    profile: Path
    host: str = "127.0.0.1"
    port: int | None = Field(default=None, ge=0, le=65535)


def parse_crane(text: str) -> CraneSpec:
    """``NAME=PROFILE[@HOST:PORT]`` -> CraneSpec; argparse's type for ``--crane``."""
    name, sep, rest = text.partition("=")
    if not sep or not rest:
        raise argparse.ArgumentTypeError(f"'{text}' is not NAME=PROFILE[@HOST:PORT]")
    if not _NAME.match(name):
        raise argparse.ArgumentTypeError(
            f"crane name '{name}': 1-40 letters, digits, '_' or '-' ({NAME_PATTERN})"
        )
    profile, at, address = rest.rpartition("@") if "@" in rest else (rest, "", "")
    fields: dict[str, object] = {"name": name, "profile": Path(profile)}
    if at:
        host, colon, port = address.rpartition(":")
        if not colon or not port.isdigit():
            raise argparse.ArgumentTypeError(f"'{address}' in '{text}' is not HOST:PORT")
        fields.update(host=host.strip("[]") or "127.0.0.1", port=int(port))
    try:
        return CraneSpec.model_validate(fields)
    except ValidationError as error:
        problem = error.errors()[0]
        where = ".".join(str(part) for part in problem["loc"])
        raise argparse.ArgumentTypeError(f"'{text}': {where}: {problem['msg']}") from None


def duplicate_names(specs: Sequence[CraneSpec]) -> list[str]:
    """The names given to more than one crane, in their first order."""
    seen: set[str] = set()
    twice: list[str] = []
    for spec in specs:
        if spec.name in seen and spec.name not in twice:
            twice.append(spec.name)
        seen.add(spec.name)
    return twice
