"""Where a site's crane is on the site's one listener, and what path its own app sees.

Every crane keeps the routes of a one-crane gateway; the site puts each under its name:

- ``/api/v1/cranes/{name}/...`` is that crane's ``/api/v1/...`` (``state``, ``stop``, ...);
- ``/cranes/{name}/...`` is its ``/...``: its dashboard page, which asks for ``api/v1/...``
  relative to itself, so under this prefix it reaches the same crane, and its
  ``/metrics``.

Kept apart from the dispatcher (``gateway.api.site_app``) because the listener's admission
(``gateway.api.admission``: stop and health are never refused) asks it too, before any
app runs.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from gateway.api.auth import API_PREFIX

SITE_CRANES = f"{API_PREFIX}/cranes"
PAGE_PREFIX = "/cranes"
_API_ROUTE = re.compile(rf"^{re.escape(SITE_CRANES)}/([^/]+)(/.*)?$")
_PAGE_ROUTE = re.compile(rf"^{re.escape(PAGE_PREFIX)}/([^/]+)(/.*)?$")


@dataclass(frozen=True)
class CraneRoute:
    crane: str
    path: str  # what the crane's app is asked for
    prefix: str  # what was taken off in front of it (the crane app's root path)


def crane_route(path: str) -> CraneRoute | None:
    """The crane a site path is for, or None for the site's own paths.

    ``/cranes/{name}`` without its slash maps to an empty path: the page's relative links
    need the slash, so the dispatcher redirects it."""
    api = _API_ROUTE.match(path)
    if api is not None:
        name, rest = api.group(1), api.group(2) or ""
        return CraneRoute(name, API_PREFIX + rest, f"{SITE_CRANES}/{name}")
    page = _PAGE_ROUTE.match(path)
    if page is not None:
        name, rest = page.group(1), page.group(2) or ""
        return CraneRoute(name, rest, f"{PAGE_PREFIX}/{name}")
    return None


def routed_path(path: str) -> str:
    """The path as a crane's app routes it (a site's crane path), else as it came."""
    route = crane_route(path)
    return path if route is None else route.path
