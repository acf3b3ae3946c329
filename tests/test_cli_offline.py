"""`crane-gateway plan / compare / erl solve`: output contracts and bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from gateway import cli
from gateway.profiles import load_profile

LAB_RIG = Path(__file__).resolve().parents[1] / "plc_profiles" / "lab-rig-modbus.toml"


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_plan_csv_runs_from_press_until_rest(capsys) -> None:
    code, out, _ = run(capsys, "plan", "--profile", str(LAB_RIG), "--l1", "1.0", "--hold", "6")
    assert code == 0
    lines = out.strip().splitlines()
    assert lines[0] == "t,v"
    rows = [tuple(map(float, line.split(","))) for line in lines[1:]]
    assert rows[0] == (0.0, 0.0)
    assert rows[1][0] == pytest.approx(0.01)
    assert max(v for _, v in rows) == pytest.approx(0.176, abs=1e-6)
    assert rows[-1][1] == pytest.approx(0.0, abs=1e-6)
    assert rows[-2][1] > 0  # the rows stop as soon as the velocity is back at 0
    assert 6.0 < rows[-1][0] < 6.0 + 3.0


def test_plan_json_has_the_same_samples(capsys) -> None:
    args = ("plan", "--profile", str(LAB_RIG), "--l1", "0.5", "--method", "zv-zv", "--dt", "0.05")
    _, csv_out, _ = run(capsys, *args)
    code, json_out, _ = run(capsys, *args, "--format", "json")
    data = json.loads(json_out)
    assert code == 0 and data["method"] == "zv-zv"
    csv_v = [float(line.split(",")[1]) for line in csv_out.strip().splitlines()[1:]]
    assert data["v"] == pytest.approx(csv_v, abs=1e-6)


@pytest.mark.slow
def test_compare_prints_every_method_and_writes_the_figure(capsys, tmp_path) -> None:
    figure = tmp_path / "fig7.png"
    code, out, _ = run(
        capsys, "compare", "--profile", str(LAB_RIG), "--l1", "1.0", "--plot", str(figure)
    )
    assert code == 0
    for method in ("erl", "erl-paper", "zv-zv", "smoother", "trapezoid", "none"):
        assert f"\n{method} " in out
    assert figure.stat().st_size > 10_000


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (("plan", "--profile", str(LAB_RIG), "--l1", "1.5"), "outside the crane's range"),
        (("plan", "--profile", str(LAB_RIG), "--l1", "1.0", "--v-max", "0.5"), "--v-max"),
        (("plan", "--profile", "/nonexistent.toml", "--l1", "1.0"), "no such profile"),
        (("compare", "--profile", str(LAB_RIG), "--l1", "0.1"), "outside the crane's range"),
        (("compare", "--profile", str(LAB_RIG), "--l1", "2", "--mismatch"), "outside the crane"),
        (
            ("compare", "--profile", str(LAB_RIG), "--l1", "1", "--mismatch", "--payload", "7"),
            "--payload",
        ),
        (
            ("compare", "--profile", str(LAB_RIG), "--l1", "1", "--mismatch", "--plot", "f.png"),
            "--plot",
        ),
        (("erl", "solve", "--profile", str(LAB_RIG), "--grid", "1.0"), "--grid"),
        (("erl", "solve", "--profile", str(LAB_RIG), "--grid", "0.1:1.0:4"), "outside"),
    ],
)
def test_bad_input_gives_one_clear_line_and_a_nonzero_exit(capsys, argv, message) -> None:
    code, out, err = run(capsys, *argv)
    assert code != 0
    assert out == ""
    assert len(err.strip().splitlines()) == 1
    assert message in err


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda s: s.replace("l_h = 0.86", "l_2 = 0.2", 1), "crane.l_2"),
        (lambda s: s.replace("m2 = 5.5", "m2 = -5.5", 1), "crane.m2"),
        (lambda s: s.replace("cycle_s = 0.020", "cycle_s = 0.010"), "control"),
        (lambda s: s.replace("[crane]", "[crane"), "not valid TOML"),
        (lambda s: s.replace('transport = "modbus"', 'transport = "profinet"'), "plc.transport"),
    ],
)
def test_malformed_profiles_are_refused_naming_the_field(capsys, tmp_path, edit, field) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(edit(LAB_RIG.read_text()))
    code, _, err = run(capsys, "plan", "--profile", str(bad), "--l1", "1.0")
    assert code != 0
    assert len(err.strip().splitlines()) == 1
    assert field in err


@pytest.mark.slow
def test_erl_solve_writes_the_table_and_keeps_the_comments(capsys, tmp_path) -> None:
    profile = tmp_path / "rig.toml"
    shutil.copy(LAB_RIG, profile)
    code, _, _ = run(
        capsys,
        "erl",
        "solve",
        "--profile",
        str(profile),
        "--grid",
        "0.9:1.1:3",
        "--relation",
        "exact",
        "--fitness",
        "iae",
        "--no-robust",  # the robust tables stay current; their LPs take minutes
    )
    assert code == 0
    solved = load_profile(profile)
    assert solved.erl is not None and solved.erl.l1 == (0.9, 1.0, 1.1)
    assert solved.erl.fitness == "iae"
    assert solved.erl_paper == load_profile(LAB_RIG).erl_paper  # untouched
    assert "# Lab rig of the paper" in profile.read_text()


def test_interrupted_erl_solve_leaves_the_old_profile(capsys, tmp_path, monkeypatch) -> None:
    profile = tmp_path / "rig.toml"
    shutil.copy(LAB_RIG, profile)
    before = profile.read_bytes()

    def crash(*_args, **_kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr("gateway.planning.table_solve.solve_table", crash)
    code, _, err = run(capsys, "erl", "solve", "--profile", str(profile), "--grid", "0.9:1.1:3")
    assert code == 130 and "interrupted" in err
    assert profile.read_bytes() == before
    assert list(tmp_path.iterdir()) == [profile]  # no temporary file left behind
