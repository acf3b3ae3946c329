"""Session-wide hooks and fixtures: the xdist groups of the tiers (tests/tiers.py), the
fault matrix's table at the end of a run that measured it (from every xdist worker), the
guard against ports picked for another process (tests/port_guard.py), profiles solved once
a session for the tests that only read them, and a mosquitto broker of a test's own."""

from __future__ import annotations

import contextlib
import os
from collections import Counter
from collections.abc import Iterator
from dataclasses import asdict
from pathlib import Path
from typing import Any

import pytest

from tests.fault_matrix_table import ROWS_KEY, Row, format_table
from tests.mosquitto_support import Mosquitto
from tests.port_guard import PortGuard
from tests.solved_profiles import INDUSTRIAL, SolvedProfile, solve_as_the_readme_says
from tests.tiers import SHARED_SOLVE, WALL_CLOCK

_WORKER_ROWS = "fault_matrix_rows"


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    _unique_ids(items)
    for item in items:
        if item.get_closest_marker("xdist_group"):
            continue
        if item.get_closest_marker("hil"):
            item.add_marker(WALL_CLOCK)
        elif "industrial_solved" in getattr(item, "fixturenames", ()):
            item.add_marker(SHARED_SOLVE)


def _unique_ids(items: list[pytest.Item]) -> None:
    """schemathesis's items (tests/test_api_schema.py, one per operation) share the
    function's node id; xdist keys its work by node id and ran one of the 21. Each takes
    the id its name says (``...::test_every_answer_is_documented[GET /api/v1/health]``)."""
    counts = Counter(item.nodeid for item in items)
    for item in items:
        if counts[item.nodeid] > 1 and item.parent is not None:
            item._id = item.parent.id.child(item.name)  # type: ignore[attr-defined]


WALL_CLOCK_NICE = -10
"""The niceness a wall-clock test runs at (and the processes it starts, which inherit it),
against the CPU-bound tests that other xdist workers run beside it: the test's own process
plays a PLC or reads the cycle's records, and at equal niceness it got a third of a core."""


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item: pytest.Item) -> Iterator[object]:
    group = item.get_closest_marker("xdist_group")
    if group is None or group.args != WALL_CLOCK.args:
        return (yield)
    before = os.getpriority(os.PRIO_PROCESS, 0)
    with contextlib.suppress(PermissionError):  # without the right: as it is
        os.setpriority(os.PRIO_PROCESS, 0, WALL_CLOCK_NICE)
    try:
        return (yield)
    finally:
        with contextlib.suppress(PermissionError):
            os.setpriority(os.PRIO_PROCESS, 0, before)


def pytest_sessionfinish(session: pytest.Session) -> None:
    """On an xdist worker: hand the fault matrix's rows to the controller, which prints them."""
    workeroutput: dict[str, Any] | None = getattr(session.config, "workeroutput", None)
    if workeroutput is not None:
        workeroutput[_WORKER_ROWS] = [asdict(row) for row in session.config.stash.get(ROWS_KEY, [])]


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node: Any, error: object) -> None:
    """xdist's controller: a worker finished; keep the rows it measured."""
    rows = getattr(node, "workeroutput", {}).get(_WORKER_ROWS, [])
    node.config.stash.setdefault(ROWS_KEY, []).extend(Row(**row) for row in rows)


def pytest_terminal_summary(
    terminalreporter: pytest.TerminalReporter, config: pytest.Config
) -> None:
    rows = config.stash.get(ROWS_KEY, [])
    if rows:
        terminalreporter.write_sep("=", "fault matrix (measured)")
        for line in format_table(rows):
            terminalreporter.write_line(line)


@pytest.fixture(scope="session", autouse=True)
def port_guard() -> Iterator[PortGuard]:
    """Every process the suite starts is checked for a port picked for it in advance
    (tests/port_guard.py)."""
    with PortGuard() as guard:
        yield guard


@pytest.fixture(scope="session")
def industrial_solved(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SolvedProfile]:
    """The industrial example profile after the README's `erl solve --profile PATH`, solved
    once a session (tests/solved_profiles.py); read it, or copy it to change it."""
    solved = solve_as_the_readme_says(INDUSTRIAL, tmp_path_factory.mktemp("industrial-solved"))
    yield solved
    assert solved.unchanged(), f"{solved.path} was changed by a test that shares it"


@pytest.fixture
def broker(tmp_path: Path) -> Iterator[Mosquitto]:
    """A real mosquitto on a free loopback port, its files in the test's own folder
    (tests/mosquitto_support.py), stopped after the test."""
    folder = tmp_path / "broker"
    folder.mkdir()
    started = Mosquitto(folder)
    started.start()
    yield started
    started.stop()
