"""Every validation problem at once, unknown keys first with the closest field
(``gateway.validation_report``)."""

from __future__ import annotations

import pytest

from gateway.profiles import Profile, load_profile, parse_profile
from gateway.validation_report import field_names_at
from sim_plant.config import SimConfigError, sim_config_from_profile
from tests.sim_support import LAB_RIG_MODBUS


def test_the_field_names_at_a_location_step_through_optionals_tuples_and_dicts() -> None:
    assert {"l_p", "l_2", "m2", "v_max"} <= field_names_at(Profile, ("crane",))
    assert "id" in field_names_at(Profile, ("payloads", 3))  # tuple[PayloadRecipe, ...]
    assert field_names_at(Profile, ("axes", "gantry", "inverter")) == {
        "hz_per_mps",
        "max_frequency_hz",
        "direction",
        "rated_frequency_hz",
        "drive_max_frequency_hz",
        "ramp_time_s",
        "response_s",
    }
    assert "hz_per_mps" in field_names_at(Profile, ("bridge", "inverter"))  # Optional
    assert "address" in field_names_at(Profile, ("plc", "modbus", "inputs", "entries", 0))
    assert field_names_at(Profile, ("simulator",)) == set()  # a free-form table


def test_a_typo_in_a_map_entry_names_the_entry_s_field() -> None:
    data = load_profile(LAB_RIG_MODBUS).model_dump(mode="json", exclude_none=True)
    entry = data["plc"]["modbus"]["outputs"]["entries"][2]
    entry["sigal"] = entry.pop("signal")
    with pytest.raises(ValueError) as refused:
        parse_profile(data, "rig")
    assert str(refused.value).startswith(
        "rig: plc.modbus.outputs.entries.2.sigal: unknown field; did you mean signal?"
    )


def test_the_simulator_table_names_every_problem_under_simulator() -> None:
    data = load_profile(LAB_RIG_MODBUS).model_dump(mode="json", exclude_none=True)
    data["simulator"]["step_sz"] = data["simulator"].pop("step_s")
    data["simulator"]["hoist_speed_mps"] = -1.0
    with pytest.raises(SimConfigError) as refused:
        sim_config_from_profile(Profile.model_validate(data), "rig")
    text = str(refused.value)
    assert text.startswith("rig: simulator.step_sz: unknown field; did you mean step_s?; ")
    assert "; simulator.hoist_speed_mps: " in text
