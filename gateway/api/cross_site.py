"""Whether a browser's request came from the gateway's own page: its Origin, else Referer.

A session cookie is sent by the browser on its own, so a request that carries one proves
nothing about which page made it. ``SameSite=Strict`` already keeps other sites' pages
from sending it; this check is the second, independent wall, for a browser that ignores
SameSite and for a page served from another port of the same host (same *site*, so
SameSite lets its cookie through, but another *origin*).

The rule, for every request authenticated by a session cookie and for the login itself:

- with an ``Origin`` header, it must be this gateway's own origin, ``scheme://host``
  exactly as the browser addressed the gateway (the request's ``Host`` header and scheme);
  ``Origin: null`` (a sandboxed frame, a redirect, a file) is refused;
- without one, a ``Referer`` whose scheme and host are the gateway's is accepted;
- with neither, the request is refused.

Browsers send ``Origin`` on every POST, PUT and DELETE; the dashboard asks for it
explicitly (``referrerPolicy: "same-origin"`` on its requests: under the page's
``no-referrer`` policy a browser sends ``Origin: null``). Bearer-token clients are not
checked: they carry no credential that a browser adds by itself. A reverse proxy in front
of the gateway must pass the browser's ``Host`` on (nginx: ``proxy_set_header Host
$host``), or every dashboard request is refused here.
"""

from __future__ import annotations

from urllib.parse import urlsplit

from starlette.datastructures import Headers


def cross_site_reason(headers: Headers, scheme: str) -> str | None:
    """None for a request from the gateway's own origin; else why it is refused."""
    host = headers.get("host")
    if not host:
        return "the request names no Host"
    own = f"{scheme}://{host}".lower()
    origin = headers.get("origin")
    if origin is not None:
        if origin.lower() == own:
            return None
        return f"cross-site request refused: Origin {origin[:80]!r} is not {own}"
    referer = headers.get("referer")
    if referer is None:
        return "cross-site request refused: neither Origin nor Referer sent"
    parts = urlsplit(referer)
    sent = f"{parts.scheme}://{parts.netloc}".lower()
    if sent == own:
        return None
    return f"cross-site request refused: Referer from {sent[:80]!r}, not {own}"
