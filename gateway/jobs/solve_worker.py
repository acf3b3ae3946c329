"""The table solve job's worker process: runs the solve use case and reports over a pipe.

Started with multiprocessing's "spawn" context (a fresh interpreter: forking a process
whose control thread is mid-cycle would copy its locks in whatever state they are in).
It lowers its own priority and leaves one core to the gateway, so the numerics cannot
take the CPU from the control cycle either. Messages, all small and picklable:

- ``("progress", text)``: one line of the solve's progress (as the CLI prints it);
- ``("table", location)``: one more table solved and checked;
- ``("done", {"erl": {...}, "payloads.0.erl": {...}})``: the solved tables as profile JSON
  (None: a table the solve removes);
- ``("failed", "one line")``.

The parent ends the process with SIGTERM on shutdown, so SIGINT (a Ctrl-C that reaches
the whole process group) is ignored here: the gateway decides when a job is abandoned.
"""

from __future__ import annotations

import os
import signal
from multiprocessing.connection import Connection
from typing import Any

import numba

from gateway.planning.solve_tables import SolveRequest, solve_tables
from gateway.profiles import Profile

NICE = 10


def solve_job(conn: Connection, profile: dict[str, Any], request: dict[str, Any]) -> None:
    """Process entry point: solve the requested tables for ``profile``, send the result."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.nice(NICE)
    # numba.config defines its settings through globals() when imported: mypy cannot see them
    limit = numba.config.NUMBA_NUM_THREADS  # type: ignore[attr-defined]
    numba.set_num_threads(max(1, min(limit, (os.cpu_count() or 1) - 1)))
    try:
        solved = solve_tables(
            Profile.model_validate(profile),
            SolveRequest.model_validate(request),
            say=lambda text: conn.send(("progress", text)),
            on_table=lambda location: conn.send(("table", location)),
        )
        for note in solved.notes:
            conn.send(("progress", note))
        conn.send(("done", solved.tables))
    except Exception as error:
        text = str(error).splitlines()[0] if str(error) else type(error).__name__
        conn.send(("failed", text))
    finally:
        conn.close()
