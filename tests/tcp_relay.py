"""A TCP relay in front of a PLC server that can hang or cut the connections it carries.

Protocol-blind, so one relay plays the same failure for every transport: ``freeze`` stops
relaying on the open connections (a PLC that hangs; connections opened later relay
normally, so a reconnect gets through), ``cut`` closes them (a PLC or a switch dropping
the connection). ``accepted`` holds the monotonic time of every connection made, which is
where a client's reconnect attempts, and their backoff, can be seen.
"""

from __future__ import annotations

import asyncio
import contextlib
import time


class TcpRelay:
    def __init__(self, target_port: int) -> None:
        self._target = target_port
        self._frozen_below = 0
        self._connections: dict[int, tuple[asyncio.StreamWriter, asyncio.StreamWriter | None]] = {}
        self._tasks: set[asyncio.Task[None]] = set()
        self.accepted: list[float] = []

    async def start(self) -> int:
        """Listen on a free loopback port; that port."""
        self._server = await asyncio.start_server(self._accept, "127.0.0.1", 0)
        return self._server.sockets[0].getsockname()[1]

    def freeze(self) -> None:
        """Stop relaying on every connection open now."""
        self._frozen_below = len(self.accepted)

    def cut(self) -> None:
        """Close every connection open now, both ways (also one still reaching upstream)."""
        for client, upstream in self._connections.values():
            client.close()
            if upstream is not None:
                upstream.close()
        self._connections.clear()

    async def _accept(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        number = len(self.accepted)
        self.accepted.append(time.monotonic())
        # Registered before upstream answers: the client may count itself connected already.
        self._connections[number] = (writer, None)
        try:
            up_reader, up_writer = await asyncio.open_connection("127.0.0.1", self._target)
        except OSError:
            writer.close()
            return
        if number not in self._connections:  # cut meanwhile
            up_writer.close()
            return
        self._connections[number] = (writer, up_writer)
        for source, sink in ((reader, up_writer), (up_reader, writer)):
            task = asyncio.create_task(self._pipe(number, source, sink))
            self._tasks.add(task)
            task.add_done_callback(self._tasks.discard)

    async def _pipe(
        self, number: int, source: asyncio.StreamReader, sink: asyncio.StreamWriter
    ) -> None:
        with contextlib.suppress(OSError):
            while data := await source.read(65536):
                if number >= self._frozen_below:
                    sink.write(data)
                    await sink.drain()
        sink.close()

    async def close(self) -> None:
        for task in list(self._tasks):
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        self.cut()
        self._server.close()
        await self._server.wait_closed()
