"""Model mismatch (`compare --mismatch`): plans for the nominal crane, swung on other plants.

Checked against the table check's own code path, against the single-pendulum limit
(an unshaped step leaves v omega / g), against the figures of docs/DESIGN.md section 4.8,
and through the CLI on the lab rig and on the industrial example crane with freshly solved
tables.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from gateway import cli
from gateway.analysis.compare import comparison_shapers
from gateway.payloads import Payload
from gateway.physics.params import CraneParams
from gateway.planning.mismatch import MismatchTable, PlantSet, mismatch_table
from gateway.planning.residual_check import step_residuals
from gateway.profiles import load_profile
from tests.solved_profiles import SolvedProfile

PROFILES = Path(__file__).resolve().parents[1] / "plc_profiles"
LAB_RIG = PROFILES / "lab-rig-modbus.toml"
LAB = load_profile(LAB_RIG)


def residual(table: MismatchTable, method: str, plant: str) -> float:
    row = next(m for m in table.methods if m.method == method)
    return row.residual_deg[[p.label for p in table.plants].index(plant)]


def test_default_plant_set_is_designs_uncertainty_set_nominal_edges_and_corners() -> None:
    plant_set = PlantSet()
    assert plant_set.l1_factor == (0.9, 1.1) and plant_set.m2_factor == (0.5, 2.0)
    assert plant_set.l_p_factor == (0.75, 1.25) and plant_set.l_2_factor == (0.9, 1.1)
    plants = plant_set.perturbations()
    assert plants[0].label == "nominal"
    assert len(plants) == len(set(plants)) == 1 + 4 * 2 + 2**4
    with pytest.raises(ValidationError, match="low <= 1 <= high"):
        PlantSet(m2_factor=(1.2, 2.0))


@pytest.mark.parametrize(("payload_id", "l1"), [(0, 1.0), (1, 0.5)])
def test_nominal_column_is_what_the_table_check_reports(payload_id: int, l1: float) -> None:
    """Two code paths agree: this batch (one model of many plants) and step_residuals."""
    payload = LAB.payload(payload_id)
    assert payload is not None
    table = mismatch_table(payload, l1)
    shapers, _ = comparison_shapers(payload, l1)
    assert [m.method for m in table.methods] == [label for label, _ in shapers]
    for label, shaper in shapers:
        check = step_residuals(payload.crane, shaper, np.array([l1]))
        assert residual(table, label, "nominal") == pytest.approx(
            math.degrees(check.shaped[0]), rel=1e-9, abs=1e-12
        )
    none = step_residuals(payload.crane, shapers[0][1], np.array([l1])).unshaped[0]
    assert residual(table, "none", "nominal") == pytest.approx(math.degrees(none), rel=1e-9)


def test_unshaped_step_on_a_single_pendulum_leaves_v_omega_over_g() -> None:
    """A velocity step v gives the pendulum theta' = v / L, so an amplitude v / (L omega) =
    v omega / g. Single-pendulum limit: a payload of 1e-6 of the hook's mass, 0.1 mm long on
    0.1 mm rigging, so that the DMP hangs at the hook and follows the hook rope (its own
    swing adds about sqrt(l_h / l1) = 0.7 %). A rope-length error swings L = l1 x factor."""
    crane = CraneParams(
        l_p=1e-4, l_2=1e-4, m1=1.0, m2=1e-6, l1_min=0.5, l1_max=3.0, v_max=0.2, a_max=0.2
    )
    l1 = 2.0
    table = mismatch_table(Payload(0, "point mass", crane, {}, ""), l1)
    none = next(m for m in table.methods if m.method == "none")
    lengths = np.array([l1 * plant.l1 for plant in table.plants])
    expected = crane.v_max * np.sqrt(crane.g / lengths) / crane.g
    assert np.radians(none.residual_deg) == pytest.approx(expected, rel=0.015)
    assert any("no erl table" in note for note in table.notes)


def test_lab_rig_at_one_metre_leaves_designs_figures_and_the_smoother_stays_small() -> None:
    """docs/DESIGN.md section 4.8: erl and ZV-ZV leave 0.10 deg at a 10 % rope error, 0.13
    at half the mass, 0.18 at 10 % shorter rigging; the smoother under 0.01 on each of them."""
    payload = LAB.payload(0)
    assert payload is not None
    table = mismatch_table(payload, 1.0)
    figures = {"l1 x0.9": 0.10, "l1 x1.1": 0.10, "m2 x0.5": 0.13, "l_2 x0.9": 0.18}
    for method in ("erl", "zv-zv"):
        assert residual(table, method, "nominal") < 0.001
        for plant, figure in figures.items():
            assert figure / 10 < residual(table, method, plant) < 2 * figure, (method, plant)
    singles = [p.label for p in table.plants[1:] if len(p.label.split()) == 2]
    assert len(singles) == 8
    assert all(residual(table, "smoother", plant) < 0.01 for plant in singles)


@pytest.mark.slow
def test_designs_figures_are_the_worst_over_the_rope_lengths() -> None:
    """At 1.0 m the mass and rigging errors cost erl less than the figures of docs/DESIGN.md
    section 4.8: those figures are its worst over the range, at the short rope (0.31 m).
    5 % rope error: 0.05."""
    payload = LAB.payload(0)
    assert payload is not None
    tables = [mismatch_table(payload, l1) for l1 in (0.31, 1.0, 1.3)]
    figures = {"l1 x0.9": 0.10, "m2 x0.5": 0.13, "l_2 x0.9": 0.18}
    for plant, figure in figures.items():
        worst = max(residual(table, "erl", plant) for table in tables)
        assert worst == pytest.approx(figure, rel=0.25), plant
    near = mismatch_table(payload, 1.0, PlantSet(l1_factor=(0.95, 1.05)))
    assert residual(near, "erl", "l1 x0.95") == pytest.approx(0.05, rel=0.25)


def test_a_plant_whose_rigging_cannot_reach_the_payload_is_skipped_with_a_note() -> None:
    payload = LAB.payload(0)
    assert payload is not None
    table = mismatch_table(payload, 1.0, PlantSet(l_2_factor=(0.3, 1.1)))
    skipped = [note for note in table.notes if "skipped" in note]
    assert len(skipped) == 4  # l_2 x0.3 with l_p x1.25, at each l1 x m2 corner
    assert all("l_p x1.25 l_2 x0.3" in note for note in skipped)
    labels = [p.label for p in table.plants]
    assert "l_2 x0.3" in labels and not any("l_p x1.25 l_2 x0.3" in x for x in labels)
    assert all(len(m.residual_deg) == len(labels) for m in table.methods)


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_prints_the_table_with_every_method_and_the_plant_set(capsys) -> None:
    code, out, _ = run(capsys, "compare", "--profile", str(LAB_RIG), "--l1", "1.0", "--mismatch")
    assert code == 0
    lines = out.splitlines()
    assert "l1 x0.9..1.1, m2 x0.5..2, l_p x0.75..1.25, l_2 x0.9..1.1" in out
    header = next(line for line in lines if line.split()[:4] == ["l1", "m2", "l_p", "l_2"])
    for method in ("erl", "erl-paper", "zv-zv", "smoother", "trapezoid", "none"):
        assert method in header.split()
    rows = lines[lines.index(header) + 1 :]
    assert rows[0].split()[:4] == ["1", "1", "1", "1"]  # the nominal plant first
    assert sum(1 for row in rows if row[:5].strip().replace(".", "").isdigit()) == 25
    assert any(row.startswith("worst") for row in rows)
    assert any(row.startswith("transition s") for row in rows)


def test_cli_json_carries_the_same_table(capsys) -> None:
    argv = ("compare", "--profile", str(LAB_RIG), "--l1", "0.5", "--payload", "1", "--mismatch")
    code, out, _ = run(capsys, *argv, "--format", "json")
    assert code == 0
    data = MismatchTable.model_validate(json.loads(out))
    payload = LAB.payload(1)
    assert payload is not None
    assert data == mismatch_table(payload, 0.5)
    assert data.payload_id == 1 and data.plants[0].label == "nominal"


@pytest.mark.slow
def test_cli_on_the_industrial_crane_with_tables_solved_here(
    capsys, industrial_solved: SolvedProfile
) -> None:
    """The example crane's tables solved into a copy, by the README's `erl solve` once a
    session (tests/conftest.py), then the table is printed (`compare` only reads). The
    paper's relation is listed where the solve could write its table (feasible between
    the grid points), and named as left out where it could not."""
    assert industrial_solved.code == 0, industrial_solved.err
    profile = industrial_solved.path
    code, out, _ = run(capsys, "compare", "--profile", str(profile), "--l1", "5", "--mismatch")
    assert code == 0
    assert "payload 0 (6 m beam)" in out and "0 -> 0.8 m/s step" in out
    paper = ["erl-paper"] if load_profile(profile).erl_paper is not None else []
    assert ("note: erl-paper: left out" in out) == (not paper)
    code, out, _ = run(
        capsys, "compare", "--profile", str(profile), "--l1", "5", "--mismatch", "--format", "json"
    )
    table = MismatchTable.model_validate(json.loads(out))
    methods = ["erl", *paper, "zv-zv", "smoother", "trapezoid", "none"]
    assert [m.method for m in table.methods] == methods
    ratio = residual(table, "erl", "nominal") / residual(table, "none", "nominal")
    assert ratio <= 3e-4  # the table check's target holds on the nominal plant
    assert residual(table, "erl", "l1 x0.9") > 100 * residual(table, "erl", "nominal")
