"""schemathesis against the app's own OpenAPI schema: every answer documented and as shaped.

For each operation, schemathesis generates requests from the schema (valid ones and, for
negative testing, invalid ones) and sends them, with the token, through the ASGI app; its
checks fail on any 5xx, on a status the operation does not document, on a body or header
that does not match what is documented, and on a change accepted without the token. The
service never started (no crane is needed to answer); ERL jobs fail at once instead of
solving (``UnsolvedJobs``). The live stream is left out: it never ends, so there is no
whole answer to check (``test_api_streams`` and ``test_api_telemetry`` cover it).

Bounded: at most ``EXAMPLES`` generated requests per operation and phase.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    ignored_auth,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from gateway.api.app import create_app
from tests.api_support import AUTH, TOKEN, UnsolvedJobs, offline_service

EXAMPLES = 20


def api_schema(folder: Path) -> schemathesis.BaseSchema:
    """The schema of an app on a never-started service with its profile in ``folder``.

    Built at import: schemathesis's pytest plugin makes one test per operation at
    collection (its fixture-based loader does not work with pytest 9: it sets
    ``node._nodeid``, which pytest no longer has).
    """
    # without the robust tables: 130 KB of them in every profile answer and edit would
    # multiply the time each example takes, and they change no operation's schema
    app = create_app(offline_service(folder, robust_tables=False), TOKEN, folder)
    app.state.api.jobs = UnsolvedJobs()
    loaded = schemathesis.openapi.from_asgi("/openapi.json", app)
    return loaded.exclude(path="/api/v1/telemetry/stream")


FOLDER = tempfile.TemporaryDirectory(prefix="api-schema-")  # removed when the session ends
schema = api_schema(Path(FOLDER.name))


# What the API promises: no server error, only documented statuses, bodies, content types
# and headers as documented, no change accepted without the token. Not checked: that every
# schema-valid request is accepted (the schema cannot say that l1_max must exceed l1_min,
# or that a rope length must lie in the running crane's range: those are 422, rightly) and
# that every schema-invalid one is refused (pydantic's lax mode takes 0 for false).
CHECKS = [
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_headers_conformance,
    response_schema_conformance,
    ignored_auth,
]
# A gateway whose control cycle is not running answers health and ready, and every command that
# needs the cycle (stop, reset, settle, payload), with its documented 503: those operations are
# held to every check but that one; a 500 there still fails status_code_conformance.
WITHOUT_A_CYCLE = (
    "/api/v1/health",
    "/api/v1/ready",
    "/api/v1/stop",
    "/api/v1/reset",
    "/api/v1/settle",
    "/api/v1/payload",
)
HEALTH_CHECKS = [check for check in CHECKS if check is not not_a_server_error]


@schema.parametrize()
@settings(
    max_examples=EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],  # generating from a schema takes a while
)
def test_every_answer_is_documented(case: schemathesis.Case) -> None:
    checks = HEALTH_CHECKS if case.operation.path in WITHOUT_A_CYCLE else CHECKS
    case.call_and_validate(headers=AUTH, checks=checks)
