"""The `optimal` method: solved tables, checked on the nonlinear model and against the limit.

Three cranes: the lab rig, the industrial example and the warehouse crane of tests/profiles
(1-6 m ropes, a 4 m / 1.2 t beam), each on a small grid (the refinement adds points where
the table needs them). Every residual here is integrated by ``simulate`` from the shaper's
velocity, and every limit is searched again by ``transition_lp.shortest`` from a problem
the test builds itself: neither is read from the table.
"""

from __future__ import annotations

import contextlib
import io
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from gateway import cli
from gateway.analysis.compare import compare, format_table
from gateway.physics.erl_table import RopeLengthOutOfRange
from gateway.physics.integrate import simulate
from gateway.physics.modal_plant import ModalPlant
from gateway.physics.model import DmpModel
from gateway.physics.optimal_table import OptimalTable
from gateway.physics.params import CraneParams
from gateway.physics.transition_lp import TransitionProblem, shortest
from gateway.planning.freshness import table_problem
from gateway.planning.mismatch import PlantSet, mismatch_table
from gateway.planning.optimal_solve import solve_checked_optimal
from gateway.profiles import Profile, load_profile
from gateway.shaping.optimal_shaper import OptimalShaper
from gateway.shaping.plan import press_hold_release
from gateway.shaping.registry import make_shaper

pytestmark = pytest.mark.slow  # LP solves and nonlinear checks, 5-15 s per crane

ROOT = Path(__file__).resolve().parents[1]
PROFILES = {
    "lab": ROOT / "plc_profiles" / "lab-rig-modbus.toml",
    "industrial": ROOT / "plc_profiles" / "industrial-example-modbus.toml",
    "warehouse": ROOT / "tests" / "profiles" / "warehouse-foreign-modbus.toml",
}
H = 0.002  # RK4 step of the independent check
AFTER_S = 10.0
TARGET_DEG = 0.0005


def crane_of(name: str) -> CraneParams:
    payload = load_profile(PROFILES[name]).payload(0)
    assert payload is not None
    return payload.crane


Solved = tuple[CraneParams, OptimalTable, Profile]


@pytest.fixture(scope="module", params=sorted(PROFILES))
def solved(request: pytest.FixtureRequest) -> Solved:
    """The crane's table on the upper half of its range (where minimum-time transitions
    brake), and its profile carrying the table."""
    crane = crane_of(request.param)
    grid = (round(0.5 * (crane.l1_min + crane.l1_max), 6), crane.l1_max)
    table = solve_checked_optimal(crane, 0, grid)
    profile = load_profile(PROFILES[request.param]).model_copy(update={"optimal": table})
    return crane, table, profile


def residual_deg(crane: CraneParams, l1: float, t: np.ndarray, v: np.ndarray, end: float) -> float:
    """max |theta1 + theta2| over AFTER_S seconds from ``end`` (deg), nonlinear model."""
    history = simulate(DmpModel.for_lengths(crane, [l1]), v, H)
    after = (t >= end - 1e-12) & (t <= end + AFTER_S)
    return math.degrees(float(np.abs(history.dmp_angle[after, 0]).max()))


def two_mode_limit(crane: CraneParams, l1: float, near_s: float) -> float:
    """The limit, searched from ``near_s`` (the hint only saves LPs: the search bisects to
    the shortest feasible length wherever it starts)."""
    problem = TransitionProblem(
        ModalPlant.at(crane, l1),
        0.01,
        crane.a_max,
        0.0,
        crane.v_max,
        0.0,
        crane.v_max,
        np.zeros((2, 2)),
    )
    return shortest(problem, 3000, hint=round(near_s / 0.01)).duration_s


def test_every_checked_length_is_within_the_limit_ratio_and_the_residual(
    solved: Solved,
) -> None:
    """Grid points and between them: <= 1.03x the limit, <= 0.0005 deg after a v_max step,
    |a| <= a_max, 0 <= v <= v_max, braking where that is shorter."""
    crane, table, _ = solved
    shaper = OptimalShaper(crane, table)
    grid = np.asarray(table.l1)
    between = 0.5 * (grid[1:] + grid[:-1])
    quarter = grid[:-1] + 0.3 * np.diff(grid)  # not where the table's own check looks
    brakes = False
    for l1 in map(float, np.sort(np.r_[grid, between, quarter])):
        shape = shaper.transition(l1)
        assert shape.duration <= 1.03 * two_mode_limit(crane, l1, shape.duration / 1.03), l1
        assert shape.peak_acceleration() * crane.v_max <= crane.a_max * (1 + 1e-6)
        brakes |= not shape.monotone
        t = np.arange(int((shape.duration + AFTER_S) / H) + 2) * H
        v = crane.v_max * shape.values(t)
        assert v.min() >= -1e-6 * crane.v_max and v.max() <= crane.v_max * (1 + 1e-6)
        assert residual_deg(crane, l1, t, v, shape.duration) <= TARGET_DEG, l1
    assert brakes  # at the limit the long ropes' transitions brake


def test_no_rope_length_asks_for_more_than_a_max(solved: Solved) -> None:
    """Densely over the table (lookups only): the shape's rectangles touch without
    overlapping, so a braking run and the next never add up for an instant."""
    crane, table, _ = solved
    shaper = OptimalShaper(crane, table)
    for l1 in np.linspace(*table.range, 41):
        assert shaper.transition(float(l1)).peak_acceleration() * crane.v_max <= crane.a_max * (
            1 + 1e-6
        ), l1


def test_a_press_hold_release_ends_calm(solved: Solved) -> None:
    """Released after the acceleration has ended: each transition's leftover <= the target,
    so the stop leaves at most their sum; the planned velocity stays in 0 .. v_max."""
    crane, table, _ = solved
    l1 = 0.4 * table.range[0] + 0.6 * table.range[1]
    shaper = make_shaper("optimal", crane, optimal=table)
    hold = shaper.transition(l1).duration + 1.3
    plan = press_hold_release(shaper, l1, crane.v_max, hold, H)
    end = plan.transitions[-1][1]
    t = np.arange(int((end + AFTER_S) / H) + 2) * H
    v = np.interp(t, plan.t, plan.v)
    assert v.min() >= -1e-6 and v.max() <= crane.v_max * (1 + 1e-6)
    assert abs(v[-1]) < 1e-9
    assert residual_deg(crane, l1, t, v, end) <= 2 * TARGET_DEG


def test_compare_and_mismatch_list_optimal_against_the_limit(
    solved: Solved,
) -> None:
    """`compare` runs optimal with the rest and prints each transition over the limit;
    `compare --mismatch` swings it on the plant set with the others."""
    crane, table, profile = solved
    l1 = float(np.mean(table.range))
    comparison = compare(profile, l1)
    row = next(r for r in comparison.rows if r.method == "optimal")
    limit = two_mode_limit(crane, l1, row.transition_s / 1.03)
    assert comparison.limit_s == pytest.approx(limit, abs=1e-9)
    assert row.transition_s <= 1.03 * limit
    assert row.residual_dmp_deg <= 2 * TARGET_DEG and row.max_accel <= crane.a_max * (1 + 1e-6)
    [line] = [x for x in format_table(comparison).splitlines() if x.startswith("optimal ")]
    assert line.split()[1:3] == [f"{row.transition_s:.3f}", f"{row.transition_s / limit:.3f}"]
    payload = profile.payload(0)
    assert payload is not None
    mismatch = mismatch_table(payload, l1, PlantSet(m2_factor=(1.0, 1.0)))
    listed = {m.method: m for m in mismatch.methods}
    assert listed["optimal"].transition_s == pytest.approx(row.transition_s)
    assert listed["optimal"].residual_deg[0] <= TARGET_DEG  # the nominal plant
    assert mismatch.limit_s == comparison.limit_s


def test_lookup_outside_the_table_is_refused(solved: Solved) -> None:
    crane, table, _ = solved
    shaper = OptimalShaper(crane, table)
    with pytest.raises(RopeLengthOutOfRange, match="optimal table"):
        shaper.transition(table.range[1] + 0.05)
    with pytest.raises(RopeLengthOutOfRange):
        shaper.transition(table.range[0] - 0.05)


def test_erl_solve_optimal_writes_a_current_table_another_shape_is_stale(
    tmp_path: Path,
) -> None:
    """`erl solve --optimal` writes the table, stamped shape 1; a table stamped 2 (a later
    shape of the method) is stale, 0 does not exist; `check` asks for the tables missing."""
    profile = tmp_path / "lab.toml"
    shutil.copy(PROFILES["lab"], profile)
    code = _cli(["erl", "solve", "--profile", str(profile), "--relation", "exact",
                 "--payload", "0", "--grid", "0.8,1.3", "--optimal"])  # fmt: skip
    assert code == 0
    payload = load_profile(profile).payload(0)
    assert payload is not None
    table = payload.table("optimal")
    assert isinstance(table, OptimalTable) and table.provenance is not None
    assert table.provenance.shape == 1 and table_problem(payload, "optimal") is None
    reshaped = table.model_copy(
        update={"provenance": table.provenance.model_copy(update={"shape": 2})}
    )
    stale = payload.tables | {"optimal": reshaped}
    problem = table_problem(type(payload)(0, payload.name, payload.crane, stale, ""), "optimal")
    assert problem is not None and "shape 2" in problem
    with pytest.raises(ValidationError):
        table.provenance.model_validate(table.provenance.model_dump() | {"shape": 0})
    # `check` with the method set to optimal: payload 0 has its table, payload 1 not yet
    text = profile.read_text().replace('method = "erl"', 'method = "optimal"', 1)
    profile.write_text(text)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert cli.main(["check", "--profile", str(profile)]) == 0
    to_do = [line for line in out.getvalue().splitlines() if line.startswith("to do")]
    assert to_do == [
        "to do before run: payload 1: method 'optimal' needs a solved optimal table: run "
        "`crane-gateway erl solve` --optimal"
    ]


def _cli(argv: list[str]) -> int:
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        return cli.main(argv)


def test_a_table_that_leaves_its_velocity_window_is_refused() -> None:
    """Samples that overshoot the step on the way (v > v_max) cannot be stored."""
    samples = (120.0, -20.0) + (0.0,) * 98
    with pytest.raises(ValidationError, match="velocity leaves"):
        OptimalTable(
            l1=(1.0, 2.0),
            limit_s=(1.0, 1.0),
            duration_s=(1.0, 1.0),
            accel=(samples, samples),
        )
