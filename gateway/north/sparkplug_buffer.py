"""Store and forward: the DDATA a broker outage kept from the host, on disk, bounded.

While no session is up, each report by exception (a crane, a time, the values that
changed) is appended as a JSON line to the newest of a few segment files, so a gateway
restarted during the outage still replays what it had. After the new session's births
the records are replayed in the order they were taken, as historical metrics with their
own timestamps, then the files are removed.

The bound is on the files' total size, kept by whole segments: past it the oldest segment
is deleted and its records counted as dropped (reported in NBIRTH's ``Buffer/Dropped``
and a log line, so a host can tell a gap from a quiet crane). Deleting a file costs the
same whatever its size, where rewriting one file without its oldest lines took 445 ms for
16 MiB on this machine: the buffer shares the event loop with the REST API. Lines are kept
in memory as text and parsed only when replayed (parsing 16 MiB of them takes over a
second), so an append costs a formatted line and a write.
"""

from __future__ import annotations

import logging
import re
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from pydantic import BaseModel, ConfigDict, ValidationError

from gateway.north.sparkplug_metrics import Value

log = logging.getLogger(__name__)

SEGMENTS = 8  # the bound in eighths: at most an eighth more than the data kept is lost
SEGMENT_NAME = re.compile(r"^sparkplug-buffer-(\d{8})\.jsonl$")


class BufferedReport(BaseModel):
    """One report by exception that could not be sent: whose, when (ms since the epoch, as
    Sparkplug times are), and the values that changed."""

    model_config = ConfigDict(frozen=True)

    device: str
    timestamp_ms: int
    values: dict[str, Value]

    def line(self) -> str:
        return self.model_dump_json() + "\n"


@dataclass
class _Segment:
    number: int
    lines: list[str] = field(default_factory=list)
    size: int = 0


class ReportBuffer:
    """The bounded buffer, in memory and (with ``folder``) in segment files there."""

    def __init__(self, folder: Path | None, max_bytes: int) -> None:
        self._folder = folder
        self._segment_bytes = max(1, max_bytes // SEGMENTS)
        self._max_bytes = max_bytes
        self._segments: deque[_Segment] = deque()
        self._bytes = 0
        self.dropped = 0
        """Records dropped for the bound (or unreadable) since this process started."""
        if folder is not None:
            folder.mkdir(parents=True, exist_ok=True)
            self._load(folder)

    def __len__(self) -> int:
        return sum(len(segment.lines) for segment in self._segments)

    @property
    def size_bytes(self) -> int:
        return self._bytes

    def append(self, report: BufferedReport) -> None:
        line = report.line()
        size = len(line.encode())
        segment = self._segments[-1] if self._segments else None
        if segment is None or (segment.size + size > self._segment_bytes and segment.lines):
            segment = _Segment(segment.number + 1 if segment is not None else 0)
            self._segments.append(segment)
        segment.lines.append(line)
        segment.size += size
        self._bytes += size
        if self._folder is not None:
            with self._path(segment.number).open("a", encoding="utf-8") as handle:
                handle.write(line)
        while self._bytes > self._max_bytes and len(self._segments) > 1:
            self._drop_oldest()

    def records(self) -> Iterator[BufferedReport]:
        """Every record kept, oldest first (a line that does not parse, as a crash in the
        middle of a write leaves, is skipped and counted as dropped)."""
        for segment in list(self._segments):
            for line in segment.lines:
                try:
                    yield BufferedReport.model_validate_json(line)
                except ValidationError:
                    self.dropped += 1
                    log.warning("sparkplug buffer: an unreadable record skipped")

    def clear(self) -> None:
        """Forget every record (after they were replayed)."""
        if self._folder is not None:
            for segment in self._segments:
                self._path(segment.number).unlink(missing_ok=True)
        last = self._segments[-1].number if self._segments else -1
        self._segments.clear()
        self._segments.append(_Segment(last + 1))  # numbers go on: no file is reused
        self._bytes = 0

    def _drop_oldest(self) -> None:
        oldest = self._segments.popleft()
        self._bytes -= oldest.size
        self.dropped += len(oldest.lines)
        if self._folder is not None:
            self._path(oldest.number).unlink(missing_ok=True)
        log.warning(
            "sparkplug buffer full (%d bytes): dropped the %d oldest reports (%d in all)",
            self._max_bytes,
            len(oldest.lines),
            self.dropped,
        )

    def _path(self, number: int) -> Path:
        assert self._folder is not None
        return self._folder / f"sparkplug-buffer-{number:08d}.jsonl"

    def _load(self, folder: Path) -> None:
        """What an earlier process left, oldest segment first; appends go to a new segment,
        never after a line a crash may have torn."""
        numbers = sorted(
            int(found.group(1))
            for path in folder.iterdir()
            if (found := SEGMENT_NAME.match(path.name)) is not None
        )
        for number in numbers:
            lines = [line + "\n" for line in self._path(number).read_text("utf-8").splitlines()]
            size = sum(len(line.encode()) for line in lines)
            self._segments.append(_Segment(number, lines, size))
            self._bytes += size
        if self._segments:
            log.info("sparkplug buffer %s: %d reports kept from before", folder, len(self))
            self._segments.append(_Segment(self._segments[-1].number + 1))
        while self._bytes > self._max_bytes and len(self._segments) > 1:
            self._drop_oldest()
