"""JSON merge patches (RFC 7396) and full replacements applied to a commented TOML file."""

from __future__ import annotations

import tomlkit

from gateway.toml_merge import merge_patch, omitted, set_location

TEXT = """\
[inverter]
hz_per_mps = 166.7   # 50 Hz = 0.30 m/s
max_frequency_hz = 50.0
direction = "reverse_bit"

# the next table's comment
[shaping]
method = "erl"

[shaping.robust]
vary = "jointly"
m2_factor = [0.5, 2.0]
"""


def test_a_patch_sets_removes_and_merges_and_keeps_every_comment() -> None:
    document = tomlkit.parse(TEXT)
    merge_patch(document, "inverter", {"max_frequency_hz": 45, "direction": None, "new": 1})
    merge_patch(document, "shaping", {"robust": {"vary": "one_at_a_time", "l1_factor": None}})
    merge_patch(document, "control", {"cycle_s": 0.02, "gone": None})
    assert document.unwrap() == {
        "inverter": {"hz_per_mps": 166.7, "max_frequency_hz": 45, "new": 1},
        "shaping": {"method": "erl", "robust": {"vary": "one_at_a_time", "m2_factor": [0.5, 2.0]}},
        "control": {"cycle_s": 0.02},
    }
    text = tomlkit.dumps(document)
    assert "hz_per_mps = 166.7   # 50 Hz = 0.30 m/s" in text
    assert "# the next table's comment\n[shaping]" in text


def test_omitted_names_what_a_replacement_would_drop_looking_into_sub_tables() -> None:
    document = tomlkit.parse(TEXT)
    assert omitted(document, "inverter", {"max_frequency_hz": 45}) == [
        "hz_per_mps",
        "direction",
    ]
    assert omitted(document, "shaping", {"method": "zv", "robust": {"vary": "jointly"}}) == [
        "robust.m2_factor"
    ]
    assert omitted(document, "shaping", {"method": "zv", "robust": None}) == []
    assert omitted(document, "control", {}) == []  # no such table: nothing to drop


def test_a_none_inside_a_replacement_is_a_key_not_given() -> None:
    document = tomlkit.parse(TEXT)
    set_location(document, "inverter", {"hz_per_mps": 200.0, "direction": None})
    assert document.unwrap()["inverter"] == {"hz_per_mps": 200.0}
