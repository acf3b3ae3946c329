"""The suite's xdist groups (``tests/run`` runs with ``--dist loadgroup``).

A tier says what a test does (pyproject.toml's markers); a group says which tests must not
be spread over workers. ``tests/conftest.py`` puts every ``hil`` test in ``WALL_CLOCK`` and
every user of the ``industrial_solved`` fixture in ``SHARED_SOLVE``; a module whose tests
belong to a group for another reason adds the mark itself.
"""

from __future__ import annotations

import pytest

WALL_CLOCK = pytest.mark.xdist_group("wall-clock")
"""Tests whose verdict depends on wall-clock timing. One worker runs them one after another,
so no two of them compete for the two cores; the other workers run the CPU-bound tests
beside them at normal priority, which the gateway's cycle and the soft-PLC (both at
SCHED_FIFO where permitted) preempt."""

SHARED_SOLVE = pytest.mark.xdist_group("industrial-solve")
"""The tests of the session's one industrial solve (``industrial_solved``, about 15 s of
CPU): on one worker, so that it is solved once, not once per worker."""
