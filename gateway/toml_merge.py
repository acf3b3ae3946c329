"""Change a parsed TOML document value by value, so that its comments and layout stay.

Commissioning engineers annotate profiles. Assigning a dict to a tomlkit key replaces the
whole table, and with it every comment inside it and the comment block tomlkit keeps at
its end (in the file, the block that introduces the next table). So a table is changed
key by key instead: a value that did not change is left as written (``0.020`` stays
``0.020``, ``m1 = 50`` stays an integer), a changed value keeps its line comment, a key no
longer given is removed, and a new key goes after the table's last value, ahead of that
closing comment block.

Two other ways to change a table serve the REST API's config routes: ``merge_patch``
applies a JSON merge patch (RFC 7396: a key given is set, a null removes it, a key not
given stays as written), and ``omitted`` names what a full replacement would drop, so
that a PUT can refuse to reset a value the file sets that its body left out.
"""

from __future__ import annotations

from collections.abc import MutableMapping
from typing import Any

from tomlkit.container import Container
from tomlkit.items import AoT, Item, Table


def set_location(document: Container, location: str, value: Any) -> None:
    """Set ``value`` at a dotted location ("erl", "payloads.1.erl": index 1 of the array of
    tables); None removes it. A dict merges into an existing table key by key."""
    *parents, last = location.split(".")
    node: Any = document
    for part in parents:
        node = node[int(part)] if part.isdigit() else node[part]
    if value is None:
        if last in node:
            del node[last]
        return
    _assign(node, last, value)


def _assign(table: MutableMapping[str, Any], key: str, value: Any) -> None:
    if key not in table:
        _add(table, key, _without_nulls(value))
        return
    current = table[key]
    if isinstance(value, dict) and isinstance(current, MutableMapping):
        # A None inside a table is a key not given: TOML has no null.
        for old_key in [k for k in current if value.get(k) is None]:
            del current[old_key]
        for sub_key, sub_value in value.items():
            if sub_value is not None:
                _assign(current, sub_key, sub_value)
    elif not _same(current.unwrap() if isinstance(current, Item) else current, value):
        table[key] = _without_nulls(value)


def merge_patch(document: Container, location: str, patch: dict[str, Any]) -> None:
    """Apply the JSON merge patch ``patch`` (RFC 7396) to the table at the dotted
    ``location``: a null removes its key, an object merges into a table key by key, any
    other value (a list too) replaces what was there. A missing table is created."""
    *parents, last = location.split(".")
    node: Any = document
    for part in parents:
        node = node[int(part)] if part.isdigit() else node[part]
    current = node.get(last)
    if not isinstance(current, MutableMapping):
        _assign(node, last, patch)
        return
    _merge_into(current, patch)


def _merge_into(table: MutableMapping[str, Any], patch: dict[str, Any]) -> None:
    for key, value in patch.items():
        current = table.get(key)
        if value is None:
            if key in table:
                del table[key]
        elif isinstance(value, dict) and isinstance(current, MutableMapping):
            _merge_into(current, value)
        else:
            _assign(table, key, value)


def _without_nulls(value: Any) -> Any:
    """A table written anew: a None in it is a key not given (in a patch, a null where
    there was nothing to remove)."""
    if isinstance(value, dict):
        return {k: _without_nulls(v) for k, v in value.items() if v is not None}
    return value


def omitted(document: Container, location: str, value: dict[str, Any]) -> list[str]:
    """Dotted keys (below ``location``) that the file sets and ``value`` does not name:
    what replacing the table by ``value`` would drop. A key given as None is named (it
    says "none"), and a sub-table given is looked into."""
    node: Any = document
    for part in location.split("."):
        if not isinstance(node, MutableMapping | list):
            return []
        if part.isdigit():
            index = int(part)
            if not isinstance(node, list) or index >= len(node):
                return []
            node = node[index]
        elif isinstance(node, MutableMapping) and part in node:
            node = node[part]
        else:
            return []
    return _dropped(node, value, "") if isinstance(node, MutableMapping) else []


def _dropped(table: MutableMapping[str, Any], value: dict[str, Any], prefix: str) -> list[str]:
    names = []
    for key in table:
        if key not in value:
            names.append(f"{prefix}{key}")
        elif isinstance(value[key], dict) and isinstance(table[key], MutableMapping):
            names.extend(_dropped(table[key], value[key], f"{prefix}{key}."))
    return names


def _same(old: Any, new: Any) -> bool:
    """Equal as TOML values: 50 and 50.0 are the same number, but 1 and true are not."""
    if isinstance(old, dict) and isinstance(new, dict):
        return old.keys() == new.keys() and all(_same(old[k], new[k]) for k in old)
    if isinstance(old, list) and isinstance(new, list):
        return len(old) == len(new) and all(map(_same, old, new))
    return isinstance(old, bool) == isinstance(new, bool) and old == new


def _add(table: MutableMapping[str, Any], key: str, value: Any) -> None:
    """A new key: after the last plain value of a table (or of the document's top level),
    ahead of the comments and whitespace that end it; a new table goes at the end."""
    container = table.value if isinstance(table, Table) else table
    if isinstance(value, dict) or not isinstance(container, Container):
        table[key] = value
        return
    body = container.body
    values = [i for i, (k, item) in enumerate(body) if k is not None and not _is_table(item)]
    position = values[-1] + 1 if values else 0
    if position < len(body):
        # tomlkit has no public insert; its own append uses this to put a key ahead of
        # the tables of a container (tomlkit 0.13-0.15, pinned below 1).
        container._insert_at(position, key, value)
    else:
        table[key] = value


def _is_table(item: Item) -> bool:
    return isinstance(item, Table | AoT)
