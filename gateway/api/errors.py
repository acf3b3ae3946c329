"""422 answers in one shape, whoever found the problem, and small whatever was sent.

FastAPI reports a body or query parameter that fails its model as
``{"detail": [{"loc": [...], "msg": ..., "type": ...}]}``. Checks that need the running
service (a rope length outside the crane's range, a profile that does not validate as a
whole) raise the same exception, so a client parses every 422 the same way.

Two of FastAPI's own answers are changed to fit:

- ``validation_failed``: FastAPI echoes each error's ``input``, and for a missing field
  that is the whole enclosing object, so a 64 KiB body with seven errors came back as
  460 KB, and encoding it held the GIL the control thread needs for about 100 ms (the
  issue's "7 s to answer 422" for 10 MB). The input is echoed only when it is a scalar,
  clipped to a short prefix and its length (``gateway.echo``: a 4 000-digit number is
  64 digits and "…(4000 chars)"), and finite; ``loc`` says where the rest was; a message
  that spells out a long value is clipped the same way. It also writes the refusal's
  audit line (``gateway.audit``) when no route did: FastAPI refuses a body that fails
  its model (NaN, an unknown field, a cross-field check) before any route runs.
- ``body_not_json``: a body that is not JSON text at all (not UTF-8, or nested deeper
  than the parser recurses) got 400 "There was an error parsing the body", where a syntax
  error gets 422; it gets the same 422 now.
"""

from __future__ import annotations

import math
from typing import Any

from fastapi import Request
from fastapi.encoders import jsonable_encoder
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from pydantic_core import ErrorDetails
from starlette.exceptions import HTTPException

from gateway.audit import current_request
from gateway.echo import clip, clip_message

NOT_ECHOED = object()  # an input left out of the answer


def invalid(loc: tuple[str, ...], message: str, value: object = None) -> RequestValidationError:
    """A 422 naming ``loc`` (for example ``("query", "l1")``) with a one-line message."""
    return RequestValidationError(
        [{"type": "value_error", "loc": loc, "msg": message, "input": value}]
    )


def profile_invalid(
    errors: list[ErrorDetails], location: str | None, message: str
) -> RequestValidationError:
    """A 422 for a change the profile refused as a whole.

    The errors that lie inside the changed ``location`` (a section such as "inverter")
    are named in the request body, as FastAPI names a body field (``["body",
    "max_frequency_hz"]``); a refusal elsewhere (the crane's v_max against this inverter
    scaling) is one error at ``["body"]`` whose message names the field.
    """
    prefix = tuple(int(p) if p.isdigit() else p for p in location.split(".")) if location else ()
    inside = [e for e in errors if prefix and tuple(e["loc"][: len(prefix)]) == prefix]
    if not inside:
        return invalid(("body",), message)
    return RequestValidationError(
        [
            {
                "type": e["type"],
                "loc": ("body", *e["loc"][len(prefix) :]),
                "msg": e["msg"],
                "input": e.get("input"),
            }
            for e in inside
        ]
    )


def _echoed(value: object) -> object:
    """What of an input the answer repeats: a scalar, clipped; not NaN or infinity
    (Python's JSON parser takes them, but the answer's encoder, rightly, refuses to write
    them: that was a 500), nor an object or a list (``loc`` names where it was)."""
    if isinstance(value, float) and not math.isfinite(value):
        return NOT_ECHOED
    if value is None or isinstance(value, bool | int | float | str):
        return clip(value)
    return NOT_ECHOED


def _answered(error: dict[str, Any]) -> dict[str, Any]:
    shown: dict[str, Any] = {}
    for key, value in error.items():
        if key == "input":
            value = _echoed(value)
            if value is NOT_ECHOED:
                continue
        elif key == "msg":
            value = clip_message(str(value))
        elif key == "ctx" and isinstance(value, dict):
            value = {k: clip_message(v) if isinstance(v, str) else v for k, v in value.items()}
        shown[key] = value
    return shown


def field_of(loc: tuple[Any, ...] | list[Any]) -> str:
    """A dotted field name from an error's ``loc``, without where it was (body, query)."""
    parts = list(loc)[1:] if loc and loc[0] in ("body", "query", "path") else list(loc)
    return ".".join(str(part) for part in parts)


def _audit_refusal(errors: list[dict[str, Any]]) -> None:
    """The refusal of the request being handled, naming its first error, unless a route
    has written it already (``gateway.audit`` clips what it writes)."""
    request = current_request()
    if request is None or request.concluded or not errors:
        return
    first = errors[0]
    value = first.get("input")
    request.outcome(
        "refused",
        status=422,
        field=field_of(first.get("loc", ())),
        new=value if value is None or isinstance(value, bool | int | float | str) else None,
        detail=str(first.get("msg", "invalid")),
    )


async def validation_failed(_request: Request, error: RequestValidationError) -> JSONResponse:
    raw = [dict(e) for e in error.errors()]
    _audit_refusal(raw)
    errors = [_answered(e) for e in raw]
    return JSONResponse({"detail": jsonable_encoder(errors)}, status_code=422)


async def body_not_json(request: Request, error: HTTPException) -> Response:
    cause = error.__cause__
    if error.status_code == 400 and isinstance(cause, ValueError | RecursionError):
        return await validation_failed(
            request, invalid(("body",), f"the body is not JSON text: {cause}")
        )
    return await http_exception_handler(request, error)
