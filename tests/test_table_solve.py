"""Tables that hold everywhere in the range: solved, checked between the grid points,
refined where they fall short, refused where they cannot hold; on cranes that are not the
lab rig. The independent check here simulates rope lengths the solver never looked at."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from gateway import cli
from gateway.physics.erl_table import ErlTable
from gateway.physics.params import CraneParams
from gateway.planning.residual_check import TARGET_RATIO, step_residuals
from gateway.planning.solve_tables import crane_grid
from gateway.planning.table_solve import TableCheckFailed, TableSolveSettings, solve_checked_table
from gateway.profiles import load_profile
from gateway.shaping.methods import ErlShaper
from tests.solved_profiles import SolvedProfile
from tests.tiers import SHARED_SOLVE

pytestmark = [pytest.mark.slow, SHARED_SOLVE]

STEP_RATIO = TARGET_RATIO / 2  # a press and its release together stay within the target
PROFILES = Path(__file__).resolve().parents[1] / "plc_profiles"
LAB_RIG = PROFILES / "lab-rig-modbus.toml"
INDUSTRIAL = PROFILES / "industrial-example-modbus.toml"
# Our own second crane, in other proportions than both: a foundry crane with short ropes,
# a fast drive and a compact mould on short slings (payload heavy against the hook).
FOUNDRY = CraneParams(
    l_p=2.0, l_2=1.5, m1=20.0, m2=500.0, l1_min=1.0, l1_max=4.0, v_max=0.5, a_max=0.5
)


def unseen_lengths(crane: CraneParams, count: int = 24) -> np.ndarray:
    """Rope lengths drawn at random in the range: not the solver's grid or check points."""
    return np.sort(np.random.default_rng(11).uniform(crane.l1_min, crane.l1_max, count))


def default_solve(crane: CraneParams, request: pytest.FixtureRequest) -> ErlTable:
    """``crane``'s payload 0 table, solved with every default. The industrial crane's is
    the one the README's `erl solve` wrote, solved once a session (tests/conftest.py's
    ``industrial_solved``): the same seeded solve, read back from the profile."""
    industrial = load_profile(INDUSTRIAL)
    if crane != industrial.crane:
        return solve_checked_table(crane, 0, crane_grid(crane, None), TableSolveSettings())
    solved: SolvedProfile = request.getfixturevalue("industrial_solved")
    assert solved.code == 0, solved.err
    payload = load_profile(solved.path).payload(0)
    table = payload.table("erl") if payload is not None else None
    assert table is not None
    return table


@pytest.mark.parametrize(
    "crane",
    [load_profile(INDUSTRIAL).crane, FOUNDRY],
    ids=["industrial-2-8m", "foundry-1-4m"],
)
def test_the_table_holds_at_rope_lengths_the_solver_never_saw(
    crane: CraneParams, request: pytest.FixtureRequest
) -> None:
    table = default_solve(crane, request)
    assert table.provenance is not None
    assert table.provenance.check.worst_ratio <= STEP_RATIO
    assert (table.l1[0], table.l1[-1]) == (crane.l1_min, crane.l1_max)
    residuals = step_residuals(crane, ErlShaper(crane, table, "exact"), unseen_lengths(crane))
    assert residuals.ratio.max() <= STEP_RATIO
    # the unshaped reference is the physical swing of a v_max step: v_max omega1 / g at least
    assert np.all(residuals.unshaped > 0.5 * crane.v_max * np.sqrt(crane.g / crane.l1_max) / 9.81)


def test_on_the_industrial_crane_whole_pulses_leave_a_gap_that_split_pulses_close(
    request: pytest.FixtureRequest,
) -> None:
    """Between about 2.65 and 3.15 m no pulse length nulls the second mode within a_max
    (one second-mode period needs more than a_max, two are longer than the half period the
    exact relation allows): the whole-pulse table cannot be refined into shape there."""
    crane = load_profile(INDUSTRIAL).crane
    with pytest.raises(TableCheckFailed, match=r"at l1 = [23]\.\d+ m"):
        solve_checked_table(
            crane,
            0,
            crane_grid(crane, None),
            TableSolveSettings(),
            second_modes=("pulse",),
        )
    assert default_solve(crane, request).second_mode == "zv"


def test_a_coarse_grid_is_refined_until_it_holds() -> None:
    crane = load_profile(LAB_RIG).crane
    table = solve_checked_table(crane, 0, (0.31, 0.8, 1.3), TableSolveSettings())
    assert len(table.l1) > 3 and {0.31, 0.8, 1.3} <= set(table.l1)
    residuals = step_residuals(crane, ErlShaper(crane, table, "exact"), unseen_lengths(crane))
    assert residuals.ratio.max() <= STEP_RATIO


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_the_readme_solve_command_works_as_written_on_the_industrial_crane(
    capsys: pytest.CaptureFixture[str], industrial_solved: SolvedProfile
) -> None:
    """`erl solve --profile my-crane.toml` on a copy of the shipped profile, run once a
    session by the fixture (tests/solved_profiles.py); `plan` and `compare` only read it."""
    profile, code, out, err = (
        industrial_solved.path,
        industrial_solved.code,
        industrial_solved.out,
        industrial_solved.err,
    )
    assert code == 0, err
    solved = load_profile(profile)
    for payload in solved.all_payloads():
        erl = payload.table("erl")
        assert erl is not None and erl.provenance is not None
        assert erl.provenance.crane == payload.crane and erl.provenance.payload_id == payload.id
        assert erl.provenance.check.worst_ratio <= STEP_RATIO
    assert "worst residual" in out and "# An industrial example crane" in profile.read_text()
    code, plan, _ = run(capsys, "plan", "--profile", str(profile), "--l1", "2.9", "--hold", "8")
    assert code == 0 and max(float(row.split(",")[1]) for row in plan.split()[1:]) == 0.8
    code, out, _ = run(capsys, "compare", "--profile", str(profile), "--l1", "5.0")
    assert code == 0 and "note: erl-paper eq.13: left out" in out and "\nerl " in out


def test_a_table_that_cannot_meet_the_target_is_refused_and_nothing_is_written(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    profile = tmp_path / "rig.toml"
    shutil.copy(LAB_RIG, profile)
    before = profile.read_bytes()
    # Two grid points over the whole range: refinement gets four rounds to try, both second
    # modes are tried, and the refusal is the same as from the default ten (which takes
    # twice the CPU to come to it: 37 solved points a mode instead of 17).
    code, _, err = run(
        capsys,
        "erl", "solve", "--profile", str(profile), "--payload", "0",
        "--relation", "exact", "--target-ratio", "1e-7", "--grid", "0.31,1.3",
    )  # fmt: skip
    assert code == 2
    assert "no ERL table meets 1e-07 of the unshaped swing" in err and "nothing written" in err
    assert profile.read_bytes() == before
