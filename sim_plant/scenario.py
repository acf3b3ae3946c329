"""Scenario files: the operator's actions over time, as TOML.

```toml
name = "press, hold, release"
[[action]]
t = 1.0
do = "press_forward"
[[action]]
t = 7.0
do = "release_forward"
[[action]]
t = 9.0
do = "hoist"
length_m = 0.6
[[action]]
t = 15.0
do = "change_payload"
id = 1
[[action]]
t = 20.0
do = "end"
```

Each `[[action]]` table is one command of `sim_plant.commands` with its time ``t`` (s since
the start). Actions run in file order; times must not decrease, and nothing may follow
`end`. A file that breaks any rule is refused with a message naming the file and line,
among them a hoist target outside the crane's rope range and a payload id the profile has
no payload for. A payload change at a moment the crane is not at rest waits until it is
(`sim_plant.rigging`); the scenario goes on meanwhile.
tomllib reports line numbers for syntax errors only, so for every other problem the line
is found by scanning the text for the offending entry's `[[action]]` header and key; that
is why actions must be written as `[[action]]` tables (an inline array of tables is
refused, with the line of its key).
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from gateway.physics.params import CraneParams
from sim_plant.commands import TimedCommand, TimedHoistCommand, TimedPayloadCommand, axis_problem
from sim_plant.rigging import no_such_payload

_HEADER = re.compile(r"^\s*\[\[\s*action\s*\]\]\s*(#.*)?$")
_OTHER_TABLE = re.compile(r"^\s*\[")
_KEY = re.compile(r"^\s*([A-Za-z0-9_-]+)\s*=")


class Scenario(BaseModel):
    """A validated scenario: its actions in the order they run."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = ""
    description: str = ""
    action: tuple[TimedCommand, ...] = Field(min_length=1)


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message is 'file:line: problem'."""


@dataclass
class _Lines:
    """Where things are in the source text (1-based line numbers)."""

    top_keys: dict[str, int] = field(default_factory=dict)
    entries: list[tuple[int, dict[str, int]]] = field(default_factory=list)

    @classmethod
    def scan(cls, text: str) -> _Lines:
        lines = cls()
        current: dict[str, int] | None = lines.top_keys
        for number, line in enumerate(text.splitlines(), start=1):
            if _HEADER.match(line):
                current = {}
                lines.entries.append((number, current))
            elif _OTHER_TABLE.match(line):
                current = None
                name = line.strip().strip("[]").strip()
                lines.top_keys.setdefault(name, number)
            elif current is not None and (key := _KEY.match(line)):
                current.setdefault(key.group(1), number)
        return lines

    def line_of(self, index: int | None, key: str | None) -> int:
        if index is None or index >= len(self.entries):
            return self.top_keys.get(key or "", self.top_keys.get("action", 1))
        header, keys = self.entries[index]
        return keys.get(key or "", header)


def _describe(error: ValidationError, lines: _Lines) -> tuple[int, str]:
    first = error.errors()[0]
    loc = first["loc"]
    if loc and loc[0] == "action" and len(loc) > 1 and isinstance(loc[1], int):
        index = loc[1]
        # loc is ("action", i, <tag>, <field>) for a bad field, ("action", i) for a bad tag.
        key = str(loc[3]) if len(loc) > 3 else "do"
        if first["type"] in ("missing", "union_tag_not_found"):
            return lines.line_of(index, None), f"action {index + 1}: '{key}' is missing"
        return lines.line_of(index, key), f"action {index + 1}: {key}: {first['msg']}"
    name = str(loc[0]) if loc else None
    return lines.line_of(None, name), f"{name or '(scenario)'}: {first['msg']}"


def _check_sequence(
    scenario: Scenario,
    crane: CraneParams | None,
    payload_ids: Collection[int] | None,
    axes: Collection[str] | None,
) -> tuple[int, str, str] | None:
    """First rule broken, as (action index, key, message), or None."""
    previous = 0.0
    for index, action in enumerate(scenario.action):
        if index > 0 and scenario.action[index - 1].do == "end":
            return index, "do", "nothing may follow 'end'"
        if action.t < previous:
            return index, "t", f"t = {action.t} s is before the previous action's t = {previous} s"
        previous = action.t
        problem = axis_problem(action, axes) if axes is not None else None
        if problem is not None:
            return index, "do", problem
        if crane is not None and isinstance(action, TimedHoistCommand):
            try:
                crane.check_rope_length(action.length_m)
            except ValueError as error:
                return index, "length_m", str(error)
        if payload_ids is not None and isinstance(action, TimedPayloadCommand):
            problem = no_such_payload(action.id, payload_ids)
            if problem is not None:
                return index, "id", problem
    return None


def parse_scenario(
    text: str,
    origin: str,
    crane: CraneParams | None = None,
    payload_ids: Collection[int] | None = None,
    axes: Collection[str] | None = None,
) -> Scenario:
    """Validate scenario text; ``crane`` (if given) bounds hoist targets to its rope range,
    ``payload_ids`` (if given, a profile's ``payload_ids``) the payloads it may change to,
    ``axes`` (if given, a profile's ``axis_names``) refuses commands for an axis the crane
    does not have."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ScenarioError(f"{origin}: not valid TOML: {error}") from None
    lines = _Lines.scan(text)
    if isinstance(data.get("action"), list) and len(lines.entries) != len(data["action"]):
        line = lines.top_keys.get("action", 1)
        raise ScenarioError(f"{origin}:{line}: write actions as [[action]] tables")
    try:
        scenario = Scenario.model_validate(data)
    except ValidationError as error:
        line, message = _describe(error, lines)
        raise ScenarioError(f"{origin}:{line}: {message}") from None
    broken = _check_sequence(scenario, crane, payload_ids, axes)
    if broken is not None:
        index, key, message = broken
        line = lines.line_of(index, key)
        raise ScenarioError(f"{origin}:{line}: action {index + 1}: {key}: {message}")
    return scenario


def load_scenario(
    path: str | Path,
    crane: CraneParams | None = None,
    payload_ids: Collection[int] | None = None,
    axes: Collection[str] | None = None,
) -> Scenario:
    file = Path(path)
    try:
        text = file.read_text(encoding="utf-8")
    except OSError as error:
        raise ScenarioError(f"{file}: cannot read: {error.strerror}") from None
    return parse_scenario(text, str(file), crane, payload_ids, axes)
