"""Every validation problem of a profile (or any model) at once, unknown keys first.

A commissioning engineer fixes a profile in one pass only if every problem is named in
one pass. A mistyped key (``lp = 4.0``) is two problems to pydantic, an unknown field and
the field it meant now missing; the unknown one is the cause, so it is listed first and
names the model's closest field ("did you mean l_p?"), found by difflib over the field
names of the model that sits at that location.
"""

from __future__ import annotations

import difflib
import types
import typing
from collections.abc import Iterable, Sequence
from typing import Any

from pydantic import BaseModel
from pydantic_core import ErrorDetails

UNKNOWN = "extra_forbidden"
Loc = tuple[int | str, ...]


def dotted(loc: Sequence[int | str]) -> str:
    return ".".join(str(part) for part in loc) or "(profile)"


def _models_in(annotation: Any) -> list[type[BaseModel]]:
    """The models an annotation may hold: itself, Optional/union members, or containers'
    element types (tuple[X, ...], list[X], dict[K, X]) where the location steps into them."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    origin = typing.get_origin(annotation)
    if origin is typing.Annotated:
        return _models_in(typing.get_args(annotation)[0])
    if origin in (typing.Union, types.UnionType):
        return [m for arg in typing.get_args(annotation) for m in _models_in(arg)]
    return []


def _element(annotation: Any) -> Any:
    """The type behind one index or key step into a container annotation."""
    origin = typing.get_origin(annotation)
    if origin is typing.Annotated:
        return _element(typing.get_args(annotation)[0])
    if origin in (typing.Union, types.UnionType):
        members = [a for a in typing.get_args(annotation) if a is not type(None)]
        return _element(members[0]) if len(members) == 1 else None
    args = typing.get_args(annotation)
    if origin in (tuple, list) and args:
        return args[0]
    if origin is dict and len(args) == 2:
        return args[1]
    return None


def field_names_at(model: type[BaseModel], loc: Sequence[int | str]) -> set[str]:
    """The field names of the model(s) found at ``loc`` inside ``model`` (empty when the
    location leads out of models, into a free-form table)."""
    current: list[Any] = [model]
    for part in loc:
        following: list[Any] = []
        for annotation in current:
            for candidate in _models_in(annotation) or [annotation]:
                if isinstance(candidate, type) and issubclass(candidate, BaseModel):
                    field = candidate.model_fields.get(str(part))
                    if field is not None:
                        following.append(field.annotation)
                else:
                    element = _element(candidate)
                    if element is not None:
                        following.append(element)
        current = following
    return {
        name for annotation in current for m in _models_in(annotation) for name in m.model_fields
    }


def _unknown(error: ErrorDetails, model: type[BaseModel] | None, at: Loc) -> str:
    *parent, key = error["loc"]
    text = f"{dotted((*at, *error['loc']))}: unknown field"
    if model is None:
        return text
    close = difflib.get_close_matches(str(key), sorted(field_names_at(model, parent)), n=1)
    return f"{text}; did you mean {close[0]}?" if close else text


def problems(
    errors: Iterable[ErrorDetails], model: type[BaseModel] | None = None, at: Loc = ()
) -> list[str]:
    """One line per problem, 'location: message', unknown fields first.

    ``model`` is the model validated (its field names are the "did you mean" candidates);
    ``at`` is where its table sits in the file (``("simulator",)``), named before every
    location. A cross-field refusal is reported at each field involved
    (``gateway.bounds.Refusal``); those are joined into one line, 'a: message (also b)',
    so each problem reads once.
    """
    errors = list(errors)
    lines = [_unknown(e, model, at) for e in errors if e["type"] == UNKNOWN]
    grouped: dict[str, list[str]] = {}
    for error in errors:
        if error["type"] != UNKNOWN:
            grouped.setdefault(error["msg"], []).append(dotted((*at, *error["loc"])))
    for msg, locs in grouped.items():
        first, *others = dict.fromkeys(locs)
        lines.append(f"{first}: {msg}" + (f" (also {', '.join(others)})" if others else ""))
    return lines
