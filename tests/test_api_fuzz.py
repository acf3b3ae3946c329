"""A bounded fuzz of the REST API through the ASGI app: random methods, paths, headers, bodies.

schemathesis sends what the schema describes; this sends what it does not: any method on
any path (documented ones with any parameter text, and made-up ones), any Authorization
and Content-Type, bodies of random bytes or random JSON or near-valid objects. Whatever
arrives, the answer is never a server error, only one of the statuses the API uses, and a
change without the right token is refused with 401.

The service never started and ERL jobs fail at once (``UnsolvedJobs``): the fuzz is about
the HTTP surface. The live stream is not asked for with GET (its answer never ends).
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any
from urllib.parse import quote

import httpx
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gateway.api import auth, guard
from gateway.api.app import API_PREFIX
from tests.api_support import AUTH, TOKEN, UnsolvedJobs, offline_service, running_app

EXAMPLES = 300
STREAM = f"{API_PREFIX}/telemetry/stream"
# 307: a trailing slash; 204: a logout; 429: failed logins in a row; 415: a config PATCH
# whose body is not declared a merge patch
ANSWERS = {200, 202, 204, 307, 401, 403, 404, 405, 409, 413, 415, 422, 429, 503}
FIELDS = ["method", "id", "m2", "l_p", "l_h", "grid", "crane", "cycle_s", "apply", "payload_id"]

json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers()
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=10), inner),
    max_leaves=20,
)
near_valid = st.dictionaries(st.sampled_from(FIELDS), json_values, max_size=4)
# what Python's JSON parser takes but JSON is not, and what it cannot take at all
odd_json = st.sampled_from(
    [b'{"m2": NaN}', b'{"cycle_s": -Infinity}', b'{"method": "\xff"}', b"[" * 3000, b"{" * 3000]
)
# the right token half of the time (else the fuzz hardly gets past the guard)
authorizations = st.just(AUTH["Authorization"]) | st.one_of(
    st.none(),
    st.just(f"bearer {TOKEN}"),
    st.just(f"Bearer {TOKEN}x"),
    st.sampled_from(["Bearer", "Bearer ", "Basic dXNlcjpwYXNz", "Token abc"]),
    st.text(st.characters(min_codepoint=32, max_codepoint=126), max_size=40),
)
content_types = st.sampled_from(
    [None, "application/json", "text/plain", "application/x-www-form-urlencoded", "a/b;c"]
)
params = st.dictionaries(
    st.sampled_from(["since", "limit", "l1", "hold", "dt", "method", "payload", "x"]),
    st.one_of(st.integers(-5, 10**6).map(str), st.floats().map(str), st.text(max_size=10)),
    max_size=3,
)


@st.composite
def requests(draw: st.DrawFn, documented: list[tuple[str, str]]) -> dict[str, Any]:
    """Half of them a documented operation, the other half any method on any path."""
    paths = [path for _method, path in documented] + [f"{API_PREFIX}/{{x}}", "/{x}"]
    method, template = draw(
        st.sampled_from(documented)
        | st.tuples(
            st.sampled_from(["GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS"]),
            st.sampled_from(paths),
        )
    )
    segment = st.text(max_size=12).map(lambda text: quote(text, safe=""))
    path = template.replace("{name}", "{x}").replace("{job_id}", "{x}")
    path = path.replace("{x}", draw(segment))
    if path == STREAM and method in ("GET", "HEAD"):
        path = f"{API_PREFIX}/telemetry"  # the stream's answer never ends
    headers = {}
    if (authorization := draw(authorizations)) is not None:
        headers["Authorization"] = authorization
    if (content_type := draw(content_types)) is not None:
        headers["Content-Type"] = content_type
    body = draw(
        st.one_of(
            st.none(),
            st.binary(max_size=200),
            json_values.map(lambda value: httpx.Request("PUT", "/", json=value).content),
            near_valid.map(lambda value: httpx.Request("PUT", "/", json=value).content),
            odd_json,
        )
    )
    return {
        "method": method,
        "url": path,
        "params": draw(params),
        "headers": headers,
        "content": body,
    }


@pytest.fixture
async def api(tmp_path: Path) -> AsyncIterator[tuple[httpx.AsyncClient, list[tuple[str, str]]]]:
    async with running_app(offline_service(tmp_path), TOKEN, tmp_path) as (app, client):
        app.state.api.jobs = UnsolvedJobs()
        paths = app.openapi()["paths"].items()
        yield client, [(method.upper(), path) for path, ops in paths for method in ops]


@pytest.mark.slow
@given(data=st.data())
@settings(
    max_examples=EXAMPLES,
    deadline=None,
    # one app for all examples, on purpose: state left by one request meets the next
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
async def test_no_request_gets_a_server_error(
    api: tuple[httpx.AsyncClient, list[tuple[str, str]]], data: st.DataObject
) -> None:
    client, documented = api
    request = data.draw(requests(documented))
    response = await client.request(**request)
    assert response.status_code in ANSWERS, (request, response.status_code, response.text)
    token = auth.bearer_token(request["headers"].get("Authorization"))
    changes = request["method"] in guard.CHANGES and request["url"].startswith(f"{API_PREFIX}/")
    login = request["method"] == "POST" and request["url"].rstrip("/") == auth.SESSION_PATH
    if changes and token != TOKEN and not login:
        assert response.status_code == 401, (request, response.text)
