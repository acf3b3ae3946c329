"""The key-by-key difference of two parsed profiles (``gateway.profile_diff``)."""

from __future__ import annotations

from gateway.profile_diff import ABSENT, KeyChange, diff


def test_numbers_compare_as_toml_numbers_and_booleans_are_no_numbers() -> None:
    source = {"inverter": {"max_frequency_hz": 50, "hz_per_mps": 79.0}, "flag": True}
    working = {"inverter": {"max_frequency_hz": 50.0, "hz_per_mps": 79.0}, "flag": 1}
    assert diff(source, working) == [KeyChange("flag", True, 1)]


def test_tables_nest_and_keys_on_one_side_only_are_absent_on_the_other() -> None:
    source = {"crane": {"v_max": 0.63, "l_2": 2.5}, "positioning": {"travel_max_m": 4.0}}
    working = {"crane": {"v_max": 0.5, "l_h": 2.4}}
    assert diff(source, working) == [
        KeyChange("crane.v_max", 0.63, 0.5),
        KeyChange("crane.l_2", 2.5, ABSENT),
        KeyChange("crane.l_h", ABSENT, 2.4),
        KeyChange("positioning", {"travel_max_m": 4.0}, ABSENT),
    ]


def test_arrays_of_tables_go_entry_by_entry_and_other_arrays_are_one_value() -> None:
    source = {"payloads": [{"id": 1, "m2": 3.0}], "erl": {"l1": [1.0, 2.0]}}
    working = {"payloads": [{"id": 1, "m2": 3.5}, {"id": 2, "m2": 1.0}], "erl": {"l1": [1.0, 2.5]}}
    changes = diff(source, working)
    assert changes == [
        KeyChange("payloads.0.m2", 3.0, 3.5),
        KeyChange("payloads.1", ABSENT, {"id": 2, "m2": 1.0}),
        KeyChange("erl.l1", [1.0, 2.0], [1.0, 2.5]),
    ]
    assert changes[2].describe() == "erl.l1: source [1.0, 2.0], working [1.0, 2.5]"
    assert changes[1].describe() == "payloads.1: source (absent), working {table}"


def test_the_same_profile_has_no_difference() -> None:
    data = {"name": "x", "crane": {"v_max": 0.63}, "payloads": [{"id": 1}]}
    assert diff(data, data) == []
