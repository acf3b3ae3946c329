"""Two profiles compared key by key, as parsed TOML: what the state directory's copy changed.

The gateway runs the state directory's copy of its profile (``gateway.state_dir``), which
the REST API edits; the source profile may be edited too, by the integrator. Whichever
changed, the difference has to be visible by key (``crane.v_max``, ``erl.l_v``), not as
a text diff of two files whose comments and layout differ. Tables are compared key by
key and arrays of tables (``[[payloads]]``, a map's ``entries``) entry by entry; any other
array is one value. Numbers compare as TOML numbers (50 equals 50.0, true is no 1).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


class _Absent:
    def __repr__(self) -> str:
        return "(absent)"


ABSENT: Any = _Absent()


@dataclass(frozen=True)
class KeyChange:
    key: str  # dotted, array indices as numbers: "payloads.0.m2"
    source: Any  # ABSENT where only the other side has it
    working: Any

    def describe(self, source_name: str = "source", working_name: str = "working") -> str:
        return (
            f"{self.key}: {source_name} {_show(self.source)}, {working_name} {_show(self.working)}"
        )


def _show(value: Any) -> str:
    if value is ABSENT:
        return "(absent)"
    if isinstance(value, dict):
        return "{table}"
    text = repr(value) if isinstance(value, str) else _toml_value(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list):
        return "[" + ", ".join(_show(v) for v in value) + "]"
    return str(value)


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(map(_same, a, b))
    return isinstance(a, bool) == isinstance(b, bool) and a == b


def _tables(value: Any) -> bool:
    return isinstance(value, list) and bool(value) and all(isinstance(v, dict) for v in value)


def diff(source: dict[str, Any], working: dict[str, Any], prefix: str = "") -> list[KeyChange]:
    """Every key whose value differs between ``source`` and ``working``, in the order the
    keys first appear (the source's, then keys only the working copy has)."""
    changes: list[KeyChange] = []
    for key in dict.fromkeys([*source, *working]):
        a, b = source.get(key, ABSENT), working.get(key, ABSENT)
        where = f"{prefix}{key}"
        if isinstance(a, dict) and isinstance(b, dict):
            changes += diff(a, b, f"{where}.")
        elif _tables(a) and _tables(b):
            count = max(len(a), len(b))
            pad_a = dict(enumerate(a))
            pad_b = dict(enumerate(b))
            for index in range(count):
                x, y = pad_a.get(index, ABSENT), pad_b.get(index, ABSENT)
                if isinstance(x, dict) and isinstance(y, dict):
                    changes += diff(x, y, f"{where}.{index}.")
                elif not _same(x, y):
                    changes.append(KeyChange(f"{where}.{index}", x, y))
        elif not _same(a, b):
            changes.append(KeyChange(where, a, b))
    return changes
