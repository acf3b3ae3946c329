"""A planner worker process started as ``python -m MODULE FD``, over a socket pair.

A plain subprocess, not a multiprocessing child: the cycle process is itself a daemonic
multiprocessing process, which may not have children of its own. It is spawned at normal
scheduling (``posix_spawn``'s scheduler), whatever its parent runs at: a worker that
inherited the cycle's SCHED_FIFO would take the cycle's CPU for as long as its
interpreter and imports run (550-600 ms stalls, measured). Its stdin and stdout are
/dev/null: stdout is the CLI's.
"""

from __future__ import annotations

import os
import socket
import sys
from multiprocessing.connection import Connection


def spawn_worker(module: str) -> tuple[int, Connection]:
    """Start ``module`` with its end of a socket pair; (its pid, this process's end)."""
    mine, theirs = socket.socketpair()
    fd = theirs.fileno()
    os.set_inheritable(fd, True)
    pid = os.posix_spawn(
        sys.executable,
        [sys.executable, "-m", module, str(fd)],
        os.environ,
        file_actions=[
            (os.POSIX_SPAWN_OPEN, 0, os.devnull, os.O_RDONLY, 0),
            (os.POSIX_SPAWN_OPEN, 1, os.devnull, os.O_WRONLY, 0),
        ],
        scheduler=(os.SCHED_OTHER, os.sched_param(0)),
    )
    theirs.close()
    return pid, Connection(mine.detach())
