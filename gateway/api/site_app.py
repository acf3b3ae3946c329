"""One listener for every crane of a site: each request handed to its crane's own app.

Each crane keeps the whole API of a one-crane gateway (``gateway.api.app``), with the
site's shared tokens, logins and audit log; this dispatcher only chooses the app, by the
path (``gateway.api.crane_paths``), and hands it the path it would have had alone, so
every route, guard and audit line works as it does for one crane. What is the site's own:

- ``GET /api/v1/cranes``: every crane with its state, fault and present causes, and where
  its API and page are (``gateway.api.site_index``);
- ``/`` on a site of several cranes: the site page, which lists them and opens each one's
  dashboard (``/cranes/{name}/``). On a site of one crane, ``/`` and every unprefixed
  route are that crane's, as they were before sites.

An unprefixed crane route (``/api/v1/state``) on a site of several is a 404 that names
the crane routes: answering for an arbitrary crane would let a client built for one crane
stop the wrong one. The lifespan starts every crane app's (the state-event watcher, the
streams) and builds each app's middleware before the first request, so the stop door's
thread and the main loop never both build it.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from contextlib import AsyncExitStack
from typing import Any

from fastapi import FastAPI
from starlette.types import ASGIApp, Receive, Scope, Send

from gateway.api.context import ApiContext
from gateway.api.crane_paths import PAGE_PREFIX, SITE_CRANES, crane_route


async def _answer(send: Send, status: int, body: dict[str, Any], **headers: str) -> None:
    data = json.dumps(body).encode()
    head = [(b"content-type", b"application/json"), (b"content-length", str(len(data)).encode())]
    head += [(name.encode(), value.encode()) for name, value in headers.items()]
    await send({"type": "http.response.start", "status": status, "headers": head})
    await send({"type": "http.response.body", "body": data, "more_body": False})


class SiteApp:
    def __init__(self, cranes: Mapping[str, FastAPI], index: ASGIApp) -> None:
        if not cranes:
            raise ValueError("a site runs at least one crane")
        self.cranes = dict(cranes)
        self._index = index

    @property
    def names(self) -> list[str]:
        return list(self.cranes)

    def close_streams(self) -> None:
        """End every crane's telemetry streams (uvicorn waits for open responses when it
        shuts down, and a stream never ends by itself). Safe in a signal handler."""
        for app in self.cranes.values():
            api: ApiContext = app.state.api
            api.streams.close()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "lifespan":
            await self._lifespan(receive, send)
            return
        if scope["type"] != "http":
            return  # no websockets anywhere in the API
        path: str = scope["path"]
        route = crane_route(path)
        if route is not None:
            app = self.cranes.get(route.crane)
            if app is None:
                await _answer(send, 404, {"detail": self._no_such_crane(route.crane)})
            elif not route.path:  # the page's relative links need the slash
                await _answer(send, 308, {"detail": "moved"}, location=f"{route.prefix}/")
            else:
                path_bytes = route.path.encode()
                await app({**scope, "path": route.path, "raw_path": path_bytes}, receive, send)
            return
        if self._is_site_path(path):
            await self._index(scope, receive, send)
        elif len(self.cranes) == 1:
            await next(iter(self.cranes.values()))(scope, receive, send)
        else:
            await _answer(send, 404, {"detail": self._crane_routes(path)})

    def _is_site_path(self, path: str) -> bool:
        """The list, the site page's files, and ``/``: the site page once there are two."""
        page = path == "/" and len(self.cranes) > 1
        return path == SITE_CRANES or path.startswith("/site/") or page

    def _no_such_crane(self, name: str) -> str:
        return f"no crane {name!r} on this site; its cranes: {', '.join(self.names)}"

    def _crane_routes(self, path: str) -> str:
        tail = path.removeprefix("/api/v1") if path.startswith("/api/v1/") else path
        return (
            f"this site runs {len(self.cranes)} cranes: ask {SITE_CRANES}/{{name}}{tail} "
            f"(or {PAGE_PREFIX}/{{name}}/ for its page) with a name of {', '.join(self.names)}; "
            f"GET {SITE_CRANES} lists them"
        )

    async def _lifespan(self, receive: Receive, send: Send) -> None:
        await receive()  # lifespan.startup
        async with AsyncExitStack() as stack:
            try:
                for app in self.cranes.values():
                    app.middleware_stack = app.build_middleware_stack()
                    await stack.enter_async_context(app.router.lifespan_context(app))
            except Exception as error:
                await send({"type": "lifespan.startup.failed", "message": repr(error)})
                return
            await send({"type": "lifespan.startup.complete"})
            await receive()  # lifespan.shutdown
        await send({"type": "lifespan.shutdown.complete"})
