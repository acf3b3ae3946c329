"""The answers other than success that routes document, each written once.

Every status a route can answer is in its OpenAPI ``responses`` (schemathesis checks that
none is missing): what the guard answers for every state-changing route (``CHANGES``),
and what several routes share. A 422 is documented by FastAPI itself, with its schema,
for every route that takes parameters or a body; routes only add what is theirs.
"""

from __future__ import annotations

from typing import Any

from gateway.api.guard import MAX_BODY_BYTES
from gateway.api.models import Problem

Responses = dict[int | str, dict[str, Any]]


def problem(description: str) -> dict[str, Any]:
    """One documented answer: ``{"detail": ...}`` with ``description``."""
    return {"model": Problem, "description": description}


CHANGES: Responses = {
    401: {
        **problem("no token or session, a wrong token, or a session expired or logged out"),
        "headers": {
            "WWW-Authenticate": {
                "description": 'the scheme, with error="invalid_token" for a wrong one',
                "schema": {"type": "string"},
            }
        },
    },
    403: problem(
        "the token's role does not allow this call, the gateway was started without an "
        "API token (read-only), or a session's request came from another origin or "
        "without its X-CSRF-Token"
    ),
    413: problem(f"a body over {MAX_BODY_BYTES} bytes, refused before it was read"),
}
NOT_SAVED: Responses = {
    500: problem("the profile file could not be written: the running configuration is unchanged")
}
MOVING: Responses = {409: problem("the trolley is moving, or a table would be left stale")}
