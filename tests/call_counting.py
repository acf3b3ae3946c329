"""Count validations and plannings in the gateway process and in its cycle process.

A validation of a whole profile is one run of ``Profile``'s last cross-field validator, a
planning is one ``plan_payloads`` (one axis's payloads) and each shaper is one
``make_shaper``. They are counted with the interpreter's profiling hook, which observes
calls without replacing anything, in every thread (the REST API runs a change in a worker
thread, the cycle process takes it in its command thread).

In the cycle process the hook is installed when this module is imported there: multiprocessing
unpickles the process's target (``counted_cycle_main``, from this module) before its
arguments, so whatever unpickling the arguments costs is counted too. The child rewrites its
counts after every counted call to the file that ``COUNTS_ENV`` names (``counts_env``: the
parent's pid and the path, so only its child counts): the test reads them while the process
runs, before and after a change.
"""

from __future__ import annotations

import json
import os
import sys
import threading
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from multiprocessing.connection import Connection
from pathlib import Path
from types import CodeType, FrameType
from typing import Any

from gateway.control import cycle_process, payload_plans
from gateway.control.channel import CycleArgs
from gateway.control.shared_block import Block
from gateway.profiles import Profile
from gateway.service import GatewayService
from gateway.shaping import registry

COUNTS_ENV = "CRANE_TEST_CYCLE_COUNTS"
VALIDATE = "validate"
PLAN = "plan_payloads"
SHAPER = "make_shaper"
# Where a change is taken in each process: counted too, to show the hook saw that thread.
CHANGED = "update_profile"
TAKEN = "_reconfigure"


def _counted_codes() -> dict[CodeType, str]:
    validator = Profile.__pydantic_decorators__.model_validators["_setpoints_fit_registers"]
    return {
        validator.func.__code__: VALIDATE,
        payload_plans.plan_payloads.__code__: PLAN,
        registry.make_shaper.__code__: SHAPER,
        GatewayService.update_profile.__code__: CHANGED,
        cycle_process._reconfigure.__code__: TAKEN,
    }


@contextmanager
def calls_in_every_thread() -> Iterator[Counter[str]]:
    """Validations, plannings and shapers in this process meanwhile: this thread and every
    thread started meanwhile (not threads that were running before: start this first)."""
    codes = _counted_codes()
    counted: Counter[str] = Counter()

    def hook(frame: FrameType, event: str, _arg: object) -> None:
        if event == "call" and frame.f_code in codes:
            counted[codes[frame.f_code]] += 1

    previous = sys.getprofile()
    sys.setprofile(hook)
    threading.setprofile(hook)
    try:
        yield counted
    finally:
        threading.setprofile(None)
        sys.setprofile(previous)


class FileWrites:
    """Every write of one file seen by the interpreter's audit hooks: opened for writing, or
    renamed onto (how an atomic write replaces it). ``fail_renames`` makes the OS refuse
    a rename onto it (the audit hook raises before the rename happens)."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)
        self.events: list[str] = []
        self.fail_renames = False

    def seen(self, event: str, args: tuple[Any, ...]) -> None:
        if event == "open" and str(args[0]) == self.path and _writes(args[1], args[2]):
            self.events.append("open for writing")
        elif event == "os.rename" and str(args[1]) == self.path:
            self.events.append("renamed onto")
            if self.fail_renames:
                raise OSError(5, "Input/output error (injected by the test)", self.path)


def _writes(mode: Any, flags: Any) -> bool:
    if isinstance(mode, str):
        return any(c in mode for c in "wax+")
    return isinstance(flags, int) and bool(flags & (os.O_WRONLY | os.O_RDWR))


_WATCHED: list[FileWrites] = []


def _audit(event: str, args: tuple[Any, ...]) -> None:
    for watched in _WATCHED:
        watched.seen(event, args)


sys.addaudithook(_audit)  # audit hooks cannot be removed: it watches only what is listed


@contextmanager
def writes_of(path: Path, watched: FileWrites | None = None) -> Iterator[FileWrites]:
    """The writes of ``path`` in this process meanwhile, in every thread (``watched``: a
    ``FileWrites`` of its own kind, for ``path``, that does more with each)."""
    watched = watched or FileWrites(path)
    _WATCHED.append(watched)
    try:
        yield watched
    finally:
        _WATCHED.remove(watched)


def read_cycle_counts(path: Path) -> Counter[str]:
    """What the cycle process has counted so far (nothing yet: empty)."""
    try:
        return Counter(json.loads(path.read_text(encoding="utf-8")))
    except FileNotFoundError:
        return Counter()


def _install_in_cycle_process(path: Path) -> None:
    codes = _counted_codes()
    counted: Counter[str] = Counter()
    lock = threading.Lock()

    def hook(frame: FrameType, event: str, _arg: object) -> None:
        if event == "call" and frame.f_code in codes:
            with lock:
                counted[codes[frame.f_code]] += 1
                tmp = path.with_suffix(".tmp")
                tmp.write_text(json.dumps(counted), encoding="utf-8")
                os.replace(tmp, path)

    sys.setprofile(hook)
    threading.setprofile(hook)


def counted_cycle_main(conn: Connection, block: Block, args: CycleArgs) -> None:
    """``cycle_process.main`` with the counting hook installed (see the module docstring)."""
    cycle_process.main(conn, block, args)


def counts_env(path: Path) -> str:
    """The value of ``COUNTS_ENV`` that makes this process's children count into ``path``."""
    return f"{os.getpid()}:{path}"


def _counts_path() -> Path | None:
    parent, _, path = os.environ.get(COUNTS_ENV, "").partition(":")
    return Path(path) if path and parent == str(os.getppid()) else None


_COUNTS = _counts_path()
if _COUNTS is not None:
    _install_in_cycle_process(_COUNTS)


def only_counts(counted: Counter[str]) -> dict[str, Any]:
    """The counts as a plain dict with every name present (0 when never called)."""
    return {name: counted.get(name, 0) for name in (VALIDATE, PLAN, SHAPER)}
