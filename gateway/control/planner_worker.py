"""The transition planner's worker process: ``python -m gateway.control.planner_worker FD``.

A module of its own, so that what the worker sends back is pickled under the names the
cycle process imports (``gateway.control.transition_planner``), not as ``__main__``'s.
"""

from __future__ import annotations

import multiprocessing.connection
import sys

from gateway.control.transition_planner import serve

if __name__ == "__main__":
    serve(multiprocessing.connection.Connection(int(sys.argv[1])))
