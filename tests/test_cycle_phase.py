"""A site's cycles staggered over their period, so that cranes sharing a core never queue.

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


def test_cranes_of_a_site_are_given_phases_spread_over_the_period(tmp_path: Path) -> None:
    industrial = REPO / "plc_profiles" / "industrial-example-modbus.toml"
    lines = []
    for k, source in enumerate([LAB_RIG_MODBUS, industrial, LAB_RIG_MODBUS, industrial]):
        shutil.copy(source, tmp_path / f"c{k}.toml")
        lines.append(f'[cranes.c{k}]\nprofile = "c{k}.toml"\n')
    site_file = tmp_path / "site.toml"
    site_file.write_text("".join(lines), encoding="utf-8")
    settings = load_settings({"site": site_file})
    cranes = site_cranes(settings, load_site(site_file))
    phases = [service.realtime.phase for service in cranes.services.values()]
    assert phases == [0.0, 0.25, 0.5, 0.75]
    starts = [phase_aligned(100.0, CYCLE_S, phase) for phase in phases if phase is not None]
    gaps = sorted((s - starts[0]) % CYCLE_S for s in starts)
    assert all(math.isclose(b - a, CYCLE_S / 4, abs_tol=1e-9) for a, b in itertools.pairwise(gaps))
