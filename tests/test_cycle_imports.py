"""The cycle process's entry module imports only what a cycle runs on.

Every module a process imports is private memory it holds for its life (issue 20: what
each added crane costs). numba (the nonlinear model's compiled kernels) and scipy (the
planner worker's LP) are for table solves and the worker; prometheus_client (the /metrics
exposition) and the web framework for the API process; the OPC UA client for an OPC UA
link: none of them belong in an idle cycle over Modbus. Checked in a fresh interpreter,
as the cycle process is spawned.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

NOT_IN_THE_CYCLE = (
    *("numba", "llvmlite", "scipy", "prometheus_client"),
    *("fastapi", "starlette", "uvicorn", "asyncua"),
)


@pytest.mark.parametrize(
    "module",
    [
        "gateway.control.cycle_process",
        # a spawned process imports the parent's main module again before it runs: under
        # `crane-gateway` and `python -m gateway.cli` that is the CLI's
        "gateway.cli",
    ],
)
def test_the_cycle_process_imports_no_heavy_library_it_does_not_use(module: str) -> None:
    probe = (
        f"import sys, {module}\n"
        "print(' '.join(sorted({name.split('.')[0] for name in sys.modules})))"
    )
    done = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True, timeout=60
    )
    imported = set(done.stdout.split())
    assert "gateway" in imported  # the probe ran the import
    assert sorted(imported & set(NOT_IN_THE_CYCLE)) == []
