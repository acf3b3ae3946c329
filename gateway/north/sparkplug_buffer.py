"""Store and forward: the DDATA a broker outage kept from the host, on disk, bounded.

While no session is up, each report by exception (a crane, a time, the values that
changed) is appended to one file as a JSON line and flushed, so a gateway restarted
during the outage still replays what it had. After the new session's births the records
are replayed in the order they were taken, as historical metrics with their own
timestamps, then the file is emptied. The bound is on the file's size: past it the
oldest records are dropped (the file rewritten atomically without them) and counted, and
the count is reported (the node's ``Buffer/Dropped`` metric, a log line), so a host can
tell a gap from a quiet crane.
"""

from __future__ import annotations

import logging
from collections import deque
from pathlib import Path

from pydantic import BaseModel, ConfigDict, ValidationError

from gateway.atomic_file import atomic_write_text
from gateway.north.sparkplug_metrics import Value

log = logging.getLogger(__name__)

BUFFER_FILE = "sparkplug-buffer.jsonl"


class BufferedReport(BaseModel):
    """One report by exception that could not be sent: whose, when (ms since the epoch, as
    Sparkplug times are), and the values that changed."""

    model_config = ConfigDict(frozen=True)

    device: str
    timestamp_ms: int
    values: dict[str, Value]

    def line(self) -> str:
        return self.model_dump_json() + "\n"


class ReportBuffer:
    """The bounded buffer, in memory and (with ``folder``) mirrored in a file."""

    def __init__(self, folder: Path | None, max_bytes: int) -> None:
        self._path = folder / BUFFER_FILE if folder is not None else None
        self._max_bytes = max_bytes
        self._records: deque[tuple[BufferedReport, int]] = deque()  # with its size
        self._bytes = 0
        self.dropped = 0
        """Records dropped for the bound since this process started."""
        if self._path is not None:
            self._path.parent.mkdir(parents=True, exist_ok=True)
            self._load(self._path)

    def __len__(self) -> int:
        return len(self._records)

    @property
    def size_bytes(self) -> int:
        return self._bytes

    def append(self, report: BufferedReport) -> None:
        line = report.line()
        size = len(line.encode())
        self._records.append((report, size))
        self._bytes += size
        if self._bytes > self._max_bytes:
            self._drop_oldest()
        elif self._path is not None:
            with self._path.open("a", encoding="utf-8") as handle:
                handle.write(line)

    def records(self) -> list[BufferedReport]:
        """Every record kept, oldest first."""
        return [report for report, _ in self._records]

    def clear(self) -> None:
        """Forget every record (after they were replayed)."""
        self._records.clear()
        self._bytes = 0
        if self._path is not None:
            self._path.unlink(missing_ok=True)

    def _drop_oldest(self) -> None:
        """Down to 3/4 of the bound at once, so that a long outage rewrites the file once per
        quarter of the bound rather than once per record."""
        keep = self._max_bytes * 3 // 4
        dropped = 0
        while self._records and self._bytes > keep:
            _, size = self._records.popleft()
            self._bytes -= size
            dropped += 1
        self.dropped += dropped
        log.warning(
            "sparkplug buffer full (%d bytes): dropped the %d oldest reports (%d in all)",
            self._max_bytes,
            dropped,
            self.dropped,
        )
        if self._path is not None:
            atomic_write_text(self._path, "".join(report.line() for report, _ in self._records))

    def _load(self, path: Path) -> None:
        """What an earlier process left; a torn last line (a crash while appending) is
        skipped, and so is anything else unreadable, with a log line."""
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return
        skipped = 0
        for line in text.splitlines():
            try:
                report = BufferedReport.model_validate_json(line)
            except ValidationError:
                skipped += 1
                continue
            size = len(line.encode()) + 1
            self._records.append((report, size))
            self._bytes += size
        if skipped:
            log.warning("sparkplug buffer %s: %d unreadable lines skipped", path, skipped)
        if self._bytes > self._max_bytes:
            self._drop_oldest()
        elif skipped:
            atomic_write_text(path, "".join(report.line() for report, _ in self._records))
        if self._records:
            log.info("sparkplug buffer %s: %d reports kept from before", path, len(self))
