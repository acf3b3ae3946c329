"""Tables know what they were solved for: every change of the crane or a payload that a
table depends on is refused by name, until the table is solved again."""

from __future__ import annotations

from pathlib import Path

import pytest

from gateway import cli
from gateway.control.payload_plans import plan_profile
from gateway.physics.provenance import SHAPE_VERSIONS
from gateway.planning.freshness import StaleTable, check_tables_current
from gateway.profiles import load_profile
from tests.robust_support import without_robust_tables

LAB_RIG = Path(__file__).resolve().parents[1] / "plc_profiles" / "lab-rig-modbus.toml"
CRANE_EDITS = [
    ("l_h = 0.86", "l_h = 0.90", "l_2"),  # l_2 is derived from l_h and compared first
    ("l_p = 0.48", "l_p = 0.50", "l_p"),
    ("m1 = 0.4", "m1 = 0.5", "m1"),
    ("m2 = 5.5", "m2 = 6.0", "m2"),
    ("g = 9.81", "g = 9.80665", "g"),
    ("l1_min = 0.31", "l1_min = 0.35", "l1_min"),
    ("l1_max = 1.30", "l1_max = 1.20", "l1_max"),
    ("v_max = 0.176", "v_max = 0.15", "v_max"),
    ("a_max = 0.15", "a_max = 0.12", "a_max"),
]


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def edited(tmp_path: Path, old: str, new: str) -> Path:
    """The lab-rig profile with the first ``old`` (in [crane] or the recipe) changed (its
    robust tables left out: a re-solve would wait minutes for their LPs)."""
    text = without_robust_tables(LAB_RIG.read_text(encoding="utf-8"))
    assert old in text
    path = tmp_path / "rig.toml"
    path.write_text(text.replace(old, new, 1), encoding="utf-8")
    return path


@pytest.mark.parametrize(("old", "new", "field"), CRANE_EDITS, ids=[e[2] for e in CRANE_EDITS])
def test_each_changed_crane_field_is_refused_with_its_name(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, old: str, new: str, field: str
) -> None:
    profile = edited(tmp_path, old, new)
    code, out, err = run(capsys, "plan", "--profile", str(profile), "--l1", "1.0")
    assert code == 2 and out == ""
    [line] = err.strip().splitlines()
    assert f"erl: crane or payload changed: {field} was " in line
    assert "solve again: crane-gateway erl solve" in line
    with pytest.raises(StaleTable, match=f"{field} was "):
        plan_profile(load_profile(profile))  # what `run` plans at load: no process starts


def test_a_changed_payload_recipe_names_its_own_table(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    recipe = "m2 = 3.0"  # payload 1's mass; [crane] has m2 = 5.5
    profile = edited(tmp_path, recipe, "m2 = 3.5")
    code, _, err = run(capsys, "compare", "--profile", str(profile), "--l1", "1.0")
    assert code == 2 and "payloads.0.erl: crane or payload changed: m2 was 3 " in err


@pytest.mark.slow
def test_a_solve_clears_the_refusal(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    profile = edited(tmp_path, "m1 = 0.4", "m1 = 0.5")  # the hook: both payloads' tables
    assert run(capsys, "plan", "--profile", str(profile), "--l1", "1.0")[0] == 2
    code, _, err = run(capsys, "erl", "solve", "--profile", str(profile), "--payload", "0")
    assert code == 0, err
    code, _, err = run(capsys, "plan", "--profile", str(profile), "--l1", "1.0")
    assert code == 2 and "payloads.0.erl: crane or payload changed: m1 was 0.4" in err
    code, _, err = run(capsys, "erl", "solve", "--profile", str(profile), "--payload", "1")
    assert code == 0, err
    assert run(capsys, "plan", "--profile", str(profile), "--l1", "1.0")[0] == 0
    solved = load_profile(profile)
    check_tables_current(solved)
    assert solved.erl is not None and solved.erl.provenance is not None
    assert solved.erl.provenance.crane.m1 == 0.5 and solved.erl.provenance.solver.startswith(
        "crane-gateway "
    )


def test_a_table_without_provenance_or_of_another_payload_is_refused(tmp_path: Path) -> None:
    profile = load_profile(LAB_RIG)
    assert profile.erl is not None and profile.erl.provenance is not None
    anonymous = profile.model_copy(
        update={"erl": profile.erl.model_copy(update={"provenance": None})}
    )
    with pytest.raises(StaleTable, match=r"^erl: no record of the crane it was solved for"):
        check_tables_current(anonymous)
    recipe = profile.payloads[0].model_copy(update={"erl": profile.erl})
    swapped = profile.model_copy(update={"payloads": (recipe,)})
    with pytest.raises(
        StaleTable, match=r"^payloads\.0\.erl: solved for payload 0, serves payload 1"
    ):
        check_tables_current(swapped)


@pytest.mark.slow
def test_an_unchanged_profile_passes_and_erl_solve_takes_a_stale_one(tmp_path: Path) -> None:
    check_tables_current(load_profile(LAB_RIG))
    stale = edited(tmp_path, "m2 = 5.5", "m2 = 6.0")
    argv = ["erl", "solve", "--profile", str(stale), "--payload", "0", "--relation", "exact"]
    assert cli.main(argv) == 0
    fresh = load_profile(stale)
    assert fresh.erl is not None and fresh.erl.provenance is not None
    assert fresh.erl.provenance.crane.m2 == 6.0


def test_a_table_solved_for_another_shape_of_its_method_is_refused(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The method now builds another shape from the same table (as when a method learns to
    brake): the stamped shape no longer matches, and the table is stale like a changed
    crane. The shipped table's stamp is what the shipped code builds."""
    profile = load_profile(LAB_RIG)
    assert profile.erl is not None and profile.erl.provenance is not None
    check_tables_current(profile)
    monkeypatch.setitem(SHAPE_VERSIONS, "erl", profile.erl.provenance.shape + 1)
    with pytest.raises(StaleTable, match=r"^erl: solved for shape \d+ of its method, which now"):
        check_tables_current(profile)
