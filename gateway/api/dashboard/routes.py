"""Serves the operator dashboard: the page at ``/``, its files under ``/dashboard/``.

The page is static (HTML, plain ES modules, CSS, the vendored uPlot); everything live comes
from the REST API it calls from the browser. Files are served from a fixed list built at
import, never from a path the client chose, so nothing outside ``static/`` can be reached.

Every response carries a Content-Security-Policy that allows only this origin: plants are
offline, and a page that controls a crane must not load or send anything elsewhere, nor
run script that a response could inject. The token the operator types travels once, in
the body of the login (``gateway.api.sessions``); Stop and Reset then go with the session's
HttpOnly cookie and its CSRF token, which the page keeps in memory only.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, HTTPException, status
from fastapi.responses import FileResponse

from gateway.codes import FAULT_TEXT, FaultCode, GatewayState
from gateway.shaping.registry import METHODS

STATIC = Path(__file__).resolve().parent / "static"

MEDIA_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".svg": "image/svg+xml",
    ".txt": "text/plain; charset=utf-8",
}
# uPlot sizes and places its elements through element.style (CSSOM), which style-src does
# not govern, so no 'unsafe-inline' is needed anywhere.
CSP = (
    "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
    "connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'"
)
HEADERS = {
    "Content-Security-Policy": CSP,
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    # Revalidate every time (ETag/Last-Modified make that a 304): after an upgrade the
    # operator's open browser must not mix an old page with a new API.
    "Cache-Control": "no-cache",
}


def _files() -> dict[str, Path]:
    """Every servable file, by its path under static/ (e.g. ``vendor/uplot/uPlot.esm.js``)."""
    return {
        path.relative_to(STATIC).as_posix(): path
        for path in sorted(STATIC.rglob("*"))
        if (path.is_file() and path.suffix in MEDIA_TYPES) or path.name == "LICENSE"
    }


FILES = _files()
router = APIRouter(include_in_schema=False)


def serve_file(path: Path) -> FileResponse:
    """A static file with the headers every page of the gateway carries (CSP above all)."""
    media = MEDIA_TYPES.get(path.suffix, "text/plain; charset=utf-8")
    return FileResponse(path, media_type=media, headers=HEADERS)


@router.get("/")
async def index() -> FileResponse:
    return serve_file(STATIC / "index.html")


PAYLOAD_REFUSALS = (FaultCode.PAYLOAD_UNKNOWN, FaultCode.PAYLOAD_NO_TABLE)


@router.get("/dashboard/codes.json")
async def codes() -> dict[str, dict[int, str] | dict[str, str] | list[int]]:
    """State names, fault texts and the refusals about the payload, from the enums the
    gateway writes to the PLC (the page names the payload beside those refusals), and the
    shaping methods' labels by name (``gateway.shaping.registry``).

    Served, not copied into the JavaScript, so the page cannot drift from the gateway.
    """
    return {
        "states": {int(s): s.name for s in GatewayState},
        "faults": {int(code): text for code, text in FAULT_TEXT.items()},
        "payload_refusals": [int(code) for code in PAYLOAD_REFUSALS],
        "methods": {method.name: method.label for method in METHODS.values()},
    }


@router.get("/dashboard/{name:path}")
async def asset(name: str) -> FileResponse:
    path = FILES.get(name)
    if path is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such dashboard file")
    return serve_file(path)
