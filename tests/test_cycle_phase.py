"""A site's cycles dealt over the cores and staggered over their period, so that cranes
sharing a core never queue.

The phase is taken on the host's one monotonic clock: what matters is that instants
computed in different processes for phases k/N never coincide and each lies where asked.
"""

from __future__ import annotations

import itertools
import math
import shutil
from pathlib import Path

import pytest

from gateway.cli_commands.site_cranes import site_cranes
from gateway.control.cycle import phase_aligned
from gateway.control.cycle_placement import allowed_cpus, cycle_placements
from gateway.settings import load_settings
from gateway.site import load_site
from tests.sim_support import LAB_RIG_MODBUS, REPO

CYCLE_S = 0.02


@pytest.mark.parametrize("now", [0.0, 0.0049, 1234.56789, 98765.4321])
@pytest.mark.parametrize("phase", [0.0, 0.25, 0.5, 0.95])
def test_the_aligned_start_is_the_first_instant_at_the_phase(now: float, phase: float) -> None:
    start = phase_aligned(now, CYCLE_S, phase)
    assert now <= start < now + CYCLE_S + 1e-9
    assert math.isclose((start / CYCLE_S) % 1.0, phase, abs_tol=1e-6) or (
        phase == 0.0 and math.isclose((start / CYCLE_S) % 1.0, 1.0, abs_tol=1e-6)
    )


@pytest.mark.parametrize(
    ("count", "cpus", "expected"),
    [
        (4, [1, 0], [(1, 0.0), (0, 0.0), (1, 0.5), (0, 0.5)]),
        (5, [1, 0], [(1, 0.0), (0, 0.0), (1, 1 / 3), (0, 0.5), (1, 2 / 3)]),
        (3, [7], [(7, 0.0), (7, 1 / 3), (7, 2 / 3)]),
        (1, [3, 2, 1, 0], [(3, 0.0)]),
    ],
)
def test_cycles_are_dealt_over_the_cores_last_first_and_spread_over_the_period_on_each(
    count: int, cpus: list[int], expected: list[tuple[int, float]]
) -> None:
    placed = [(p.cpu, p.phase) for p in cycle_placements(count, cpus)]
    assert [cpu for cpu, _ in placed] == [cpu for cpu, _ in expected]
    assert all(
        phase is not None and math.isclose(phase, want)
        for (_, phase), (_, want) in zip(placed, expected, strict=True)
    )


def test_no_two_cycles_of_a_core_run_at_the_same_instant() -> None:
    """Twenty cranes on two cores: on each core ten starts, a tenth of a period apart."""
    placed = cycle_placements(20, [1, 0])
    for cpu in (0, 1):
        phases = [p.phase for p in placed if p.cpu == cpu and p.phase is not None]
        starts = sorted(phase_aligned(100.0, CYCLE_S, phase) % CYCLE_S for phase in phases)
        gaps = [b - a for a, b in itertools.pairwise(starts)]
        assert len(starts) == 10 and all(math.isclose(g, CYCLE_S / 10) for g in gaps), gaps


def test_a_site_s_cranes_get_their_placements_in_the_site_file_s_order(tmp_path: Path) -> None:
    industrial = REPO / "plc_profiles" / "industrial-example-modbus.toml"
    lines = []
    for k, source in enumerate([LAB_RIG_MODBUS, industrial, LAB_RIG_MODBUS]):
        shutil.copy(source, tmp_path / f"c{k}.toml")
        lines.append(f'[cranes.c{k}]\nprofile = "c{k}.toml"\n')
    site_file = tmp_path / "site.toml"
    site_file.write_text("".join(lines), encoding="utf-8")
    cranes = site_cranes(load_settings({"site": site_file}), load_site(site_file))
    got = [service.realtime for service in cranes.services.values()]
    assert got == cycle_placements(3, allowed_cpus())
