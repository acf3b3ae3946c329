"""Which requests are still served past the connection limit: the stop button and liveness.

A flood of other connections, even from the same host, must not be able to make the
operator's stop or the orchestrator's health check answer 503: the stop is the last thing
that may go, and a failed health check restarts a gateway that may be holding a latched
fault. Both are cheap and answer at once, so serving a few of them past the limit costs
the event loop next to nothing. ``RESERVED_SLOTS`` bounds how many run at once past it.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from gateway.api.auth import API_PREFIX

RESERVED = frozenset({("POST", f"{API_PREFIX}/stop"), ("GET", f"{API_PREFIX}/health")})
RESERVED_SLOTS = 8


def reserved(scope: Mapping[str, Any]) -> bool:
    """An HTTP request for stop or liveness (path as routed, without a trailing slash)."""
    return (scope.get("method"), scope.get("path")) in RESERVED
