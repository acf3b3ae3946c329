"""A PLC that answers at the end of its scan: a relay holding every answer to the next scan.

Many PLCs serve Modbus TCP from their cyclic program: a request that arrives during a scan
is answered when the scan ends, so an answer takes anything from nothing to one scan time
(5-100 ms), where the soft-PLC answers at once. Put in front of the soft-PLC's server (or any
TCP server), this relay forwards requests at once and holds every answer until the next
multiple of ``scan_s`` since it started, as such a PLC would: ``io check``, the start-time
timing check and ``bench/link_timing.py`` measure and size timings against it. It is
protocol-blind, so it serves OPC UA the same way.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time


class ScanRelay:
    """Listens on 127.0.0.1 (``port`` after ``start``), relays to ``target_port``."""

    def __init__(self, target_port: int, scan_s: float, target_host: str = "127.0.0.1") -> None:
        if scan_s <= 0:
            raise ValueError(f"scan_s = {scan_s}: a scan takes some time")
        self._target = (target_host, target_port)
        self.scan_s = scan_s
        self._epoch = time.monotonic()
        self._tasks: set[asyncio.Task[None]] = set()
        self._writers: set[asyncio.StreamWriter] = set()
        self._server: asyncio.Server | None = None
        self.port = 0

    async def start(self) -> int:
        """Listen on a free loopback port; that port."""
        self._server = await asyncio.start_server(self._accept, "127.0.0.1", 0)
        self.port = self._server.sockets[0].getsockname()[1]
        return self.port

    def _scan_end(self) -> float:
        """Seconds until the scan running now ends."""
        since = time.monotonic() - self._epoch
        return math.ceil(since / self.scan_s) * self.scan_s - since

    async def _accept(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            up_reader, up_writer = await asyncio.open_connection(*self._target)
        except OSError:
            writer.close()
            return
        self._writers |= {writer, up_writer}
        for task in (
            asyncio.create_task(self._pipe(reader, up_writer, hold=False)),
            asyncio.create_task(self._pipe(up_reader, writer, hold=True)),
        ):
            self._tasks.add(task)
            task.add_done_callback(self._tasks.discard)

    async def _pipe(
        self, source: asyncio.StreamReader, sink: asyncio.StreamWriter, hold: bool
    ) -> None:
        try:
            while data := await source.read(65536):
                if hold:
                    await asyncio.sleep(self._scan_end())
                sink.write(data)
                await sink.drain()
        except (ConnectionError, OSError):
            pass
        finally:
            sink.close()

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
        for writer in self._writers:
            writer.close()
        for task in list(self._tasks):
            task.cancel()
        with contextlib.suppress(Exception):
            await asyncio.gather(*self._tasks, return_exceptions=True)
        if self._server is not None:
            await self._server.wait_closed()
