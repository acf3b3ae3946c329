"""The gateway's logging, in one place: how lines look, and logs that cannot flood.

**Setup** (``configure``, called by ``crane-gateway run``/``demo`` and ``crane-sim``):
the standard library's logging, one handler on the root logger writing to stderr, where
systemd's journal or Docker's log driver collect it. Two formats:

- ``text``: ``2026-12-15T15:04:05.123Z INFO gateway.events: fault: fault 3: e-stop
  opened [who=gateway code=3]``, time in UTC with milliseconds;
- ``json``: one object per line, ``{"time": "2026-12-15T15:04:05.123Z", "level": "INFO",
  "logger": "gateway.events", "message": "...", ...}``, plus the structured fields a record
  carries in ``extra={"fields": {...}}`` (an event's kind, severity, who, code) as keys of
  their own, and ``exc`` with the traceback when there is one.

INFO is shown by default. The level and format chosen are also put into the environment
(``CRANE_GATEWAY_LOG_LEVEL``, ``CRANE_GATEWAY_LOG_FORMAT``, which are also where the
defaults come from), so a process spawned later, the control cycle's, logs the same way
(``configure_from_environment``).

**Rate limits:** a message that repeats is logged once per window, then counted.

A fault that recurs every cycle (50 Hz), a client that retries a refused request in a
loop, a peer that sends bad frames: each would write a line (or a traceback) per
occurrence, burying everything else in the log and costing the GIL that the control
cycle shares with the logging. ``RateLimit`` is a ``logging.Filter``, so the code that
logs stays plain ``log.warning(...)``/``log.exception(...)`` and a third-party logger
(uvicorn's) can be limited too:

- the first record of a kind passes, a kind being the logger, level and message template
  (``record.msg`` before the ``%`` arguments are merged, so "bad frame from %s" from many
  peers is one kind);
- further records of that kind within ``window_s`` are dropped and counted;
- the first one after the window passes with the count appended, and starts a new window;
- ``flush()`` logs the count of what is still held back (at shutdown, for instance), since
  without a timer a count is otherwise only told by the next record of its kind.

Held kinds are bounded (``MAX_KINDS``): messages built with f-strings make every record a
kind of its own, and the filter must not grow without end because of them. The filter may
serve several threads (the control cycle, the event loop), so its bookkeeping is locked.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import IO, Any, Literal

LEVEL_ENV = "CRANE_GATEWAY_LOG_LEVEL"
FORMAT_ENV = "CRANE_GATEWAY_LOG_FORMAT"
LEVELS = ("debug", "info", "warning", "error", "critical")
FORMATS = ("text", "json")
LogFormat = Literal["text", "json"]
TEXT_FIELDS = ("who", "code")  # the structured fields a text line spells out
# Libraries that log every request or connection step at INFO: warnings only, unless debug.
CHATTY = ("httpx", "httpcore", "asyncua", "aiosqlite", "multipart")

WINDOW_S = 10.0
MAX_KINDS = 256
_SUMMARY = "_rate_limit_summary"  # marks the records flush() makes, which always pass

Kind = tuple[str, int, str]


@dataclass
class _Held:
    until: float  # the window of this kind ends here
    started: float
    dropped: int = 0
    last: logging.LogRecord | None = None  # the last one dropped, for flush()


class RateLimit(logging.Filter):
    """Pass the first record of each kind per ``window_s``; count the rest."""

    def __init__(
        self, window_s: float = WINDOW_S, clock: Callable[[], float] = time.monotonic
    ) -> None:
        super().__init__()
        self.window_s = window_s
        self._clock = clock
        self._held: dict[Kind, _Held] = {}
        self._lock = threading.Lock()

    def filter(self, record: logging.LogRecord) -> bool:
        if getattr(record, _SUMMARY, False):
            return True
        kind = (record.name, record.levelno, str(record.msg))
        forgotten: list[_Held] = []
        with self._lock:
            now = self._clock()
            held = self._held.get(kind)
            if held is not None and now < held.until:
                held.dropped += 1
                held.last = record
                return False
            if held is not None and held.dropped:
                record.msg = f"{record.msg} {_count(held.dropped, now - held.started)}"
            if held is None and len(self._held) >= MAX_KINDS:
                forgotten = self._forget(now)
            self._held[kind] = _Held(until=now + self.window_s, started=now)
        _summarise(forgotten, now)
        return True

    def flush(self) -> None:
        """Log, for each kind, how many records are held back (with the last of them)."""
        with self._lock:
            now = self._clock()
            held = list(self._held.values())
            self._held.clear()
        _summarise(held, now)

    def _forget(self, now: float) -> list[_Held]:
        """Make room: drop the kinds whose window is over, or else the oldest kind."""
        over = [kind for kind, held in self._held.items() if held.until <= now]
        return [self._held.pop(kind) for kind in over or [next(iter(self._held))]]


def _summarise(kinds: list[_Held], now: float) -> None:
    """A record per kind that has dropped some: the last one dropped, with the count."""
    for held in kinds:
        if held.dropped and held.last is not None:
            summary = logging.makeLogRecord(held.last.__dict__)
            summary.msg = f"{summary.msg} {_count(held.dropped, now - held.started)}"
            setattr(summary, _SUMMARY, True)
            logging.getLogger(summary.name).handle(summary)


def _count(dropped: int, span_s: float) -> str:
    return f"[{dropped} more like this in {span_s:.1f} s]"


def rate_limit(logger: logging.Logger, window_s: float = WINDOW_S) -> RateLimit:
    """The logger's ``RateLimit``, added once however often this is called."""
    for existing in logger.filters:
        if isinstance(existing, RateLimit):
            return existing
    limit = RateLimit(window_s)
    logger.addFilter(limit)
    return limit


# -- setup ------------------------------------------------------------------------------------


def _utc(record: logging.LogRecord) -> str:
    moment = datetime.fromtimestamp(record.created, UTC)
    return moment.isoformat(timespec="milliseconds").replace("+00:00", "Z")


def _fields(record: logging.LogRecord) -> dict[str, Any]:
    fields = getattr(record, "fields", None)
    return fields if isinstance(fields, dict) else {}


class TextFormatter(logging.Formatter):
    """``TIME LEVEL LOGGER: MESSAGE [who=... code=...]``, time in UTC."""

    def format(self, record: logging.LogRecord) -> str:
        fields = _fields(record)
        told = " ".join(f"{key}={fields[key]}" for key in TEXT_FIELDS if key in fields)
        line = f"{_utc(record)} {record.levelname} {record.name}: {record.getMessage()}"
        if told:
            line += f" [{told}]"
        if record.exc_info:
            line += "\n" + self.formatException(record.exc_info)
        return line


class JsonFormatter(logging.Formatter):
    """One JSON object per line: time, level, logger, message, the record's fields, exc."""

    def format(self, record: logging.LogRecord) -> str:
        line: dict[str, Any] = {
            "time": _utc(record),
            "level": record.levelname,
            "logger": record.name,
            "message": record.getMessage(),
        }
        for key, value in _fields(record).items():
            line.setdefault(key, value)  # the four above are never overwritten
        if record.exc_info:
            line["exc"] = self.formatException(record.exc_info)
        return json.dumps(line, default=str, ensure_ascii=False)


FORMATTERS: dict[str, type[logging.Formatter]] = {"text": TextFormatter, "json": JsonFormatter}


class _GatewayHandler(logging.StreamHandler):
    """The handler ``configure`` installs (a second call replaces it). Without a stream of
    its own it writes to whatever ``sys.stderr`` is when a record comes, so a redirect
    made later (a test's capture) is followed rather than a closed stream kept."""

    def __init__(self, stream: IO[str] | None) -> None:
        self._own = stream
        super().__init__(stream)

    @property
    def stream(self) -> IO[str]:
        return self._own if self._own is not None else sys.stderr

    @stream.setter
    def stream(self, value: IO[str]) -> None:
        """StreamHandler sets it in __init__ (and setStream); the stream is ``_own``."""


def configure(level: str = "info", fmt: str = "text", stream: IO[str] | None = None) -> None:
    """Log ``level`` and above from every logger to ``stream`` (stderr) in ``fmt``."""
    if level.lower() not in LEVELS or fmt not in FORMATS:
        raise ValueError(f"log level must be one of {LEVELS}, format one of {FORMATS}")
    handler = _GatewayHandler(stream)
    handler.setFormatter(FORMATTERS[fmt]())
    root = logging.getLogger()
    for old in [h for h in root.handlers if isinstance(h, _GatewayHandler)]:
        root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(level.upper())
    for name in CHATTY:
        logging.getLogger(name).setLevel(logging.NOTSET if level == "debug" else logging.WARNING)
    os.environ[LEVEL_ENV], os.environ[FORMAT_ENV] = level.lower(), fmt


def configure_from_environment(environ: Mapping[str, str] = os.environ) -> None:
    """In a spawned process: the level and format its parent configured (if it did)."""
    level, fmt = environ.get(LEVEL_ENV), environ.get(FORMAT_ENV)
    if level in LEVELS and fmt in FORMATS:
        configure(level, fmt)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``--log-level`` and ``--log-format``, their defaults from the environment."""
    level = os.environ.get(LEVEL_ENV, "info").lower()
    fmt = os.environ.get(FORMAT_ENV, "text")
    parser.add_argument(
        "--log-level",
        choices=LEVELS,
        default=level if level in LEVELS else "info",
        help=f"least severe level logged (default info, or ${LEVEL_ENV})",
    )
    parser.add_argument(
        "--log-format",
        choices=FORMATS,
        default=fmt if fmt in FORMATS else "text",
        help=f"text lines or one JSON object per line (default text, or ${FORMAT_ENV})",
    )
