"""The transition planner's worker process: ``python -m gateway.control.planner_worker FD``.

A module of its own, so that what the worker sends back is pickled under the names the
cycle process imports (``gateway.control.transition_planner``), not as ``__main__``'s. It
steps aside from the cycle's CPU (and niced) before it imports anything heavy: it was
spawned at normal scheduling, on the CPU the cycle is pinned to.
"""

from __future__ import annotations

import multiprocessing.connection
import signal
import sys

from gateway.control.realtime import step_aside

if __name__ == "__main__":
    # Ctrl-C in the gateway's terminal reaches the whole process group: the gateway
    # stops in order and closes this worker's socket, which is how it ends.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    step_aside()
    from gateway.control.transition_planner import serve

    serve(multiprocessing.connection.Connection(int(sys.argv[1])))
