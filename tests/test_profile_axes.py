"""A crane's travel axes are the profile's list: a further axis is a table of settings
and its map rows, checked against each other like the bridge's."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path
from typing import Any

import pytest

from gateway.profiles import ProfileError, parse_profile

TWO_AXIS = Path(__file__).parents[1] / "plc_profiles" / "lab-rig-2axis-modbus.toml"


def _renamed(block: dict[str, Any], offset: int) -> dict[str, Any]:
    """The bridge's block as axis 'gantry' has it, ``offset`` registers further up."""
    moved = copy.deepcopy(block)
    moved["start"] += offset
    for entry in moved["entries"]:
        entry["address"] += offset
        if "signal" in entry:
            entry["signal"] = entry["signal"].replace("bridge_", "gantry_", 1)
    return moved


def three_axis_data() -> dict[str, Any]:
    """The two-axis lab profile with a third axis, 'gantry', copied from its bridge."""
    data = tomllib.loads(TWO_AXIS.read_text())
    bridge = copy.deepcopy(data["bridge"])
    bridge["l_p"] = 0.2
    bridge.pop("erl")  # its plane differs: a table solved for the bridge's would be stale
    bridge["shaping"] = {"method": "zv-zv"}
    data["axes"] = {"gantry": bridge}
    blocks = data["plc"]["modbus"]["bridge"]
    data["plc"]["modbus"]["axes"] = {
        "gantry": {kind: _renamed(block, 40) for kind, block in blocks.items()}
    }
    return data


def test_a_third_axis_is_a_row_of_the_profile() -> None:
    profile = parse_profile(three_axis_data())
    assert profile.axis_names == ("trolley", "bridge", "gantry")
    settings = profile.axis("gantry")
    assert settings.location == "axes.gantry." and settings.shaping.method == "zv-zv"
    payload = profile.payload(0, "gantry")
    assert payload is not None and payload.location == "axes.gantry."
    assert payload.crane.l_p == pytest.approx(0.2)
    assert payload.crane.hook_to_dmp == pytest.approx(profile.crane.hook_to_dmp)


def test_map_rows_of_an_axis_the_profile_lacks_are_refused() -> None:
    data = three_axis_data()
    del data["axes"]
    with pytest.raises(ProfileError, match="signals of axis 'gantry' but the profile has no"):
        parse_profile(data)


def test_an_axis_without_its_map_rows_is_refused() -> None:
    data = three_axis_data()
    del data["plc"]["modbus"]["axes"]
    with pytest.raises(ProfileError, match="axis 'gantry' needs gantry_forward"):
        parse_profile(data)


@pytest.mark.parametrize("name", ["trolley", "bridge", "Gantry", "gan_try"])
def test_an_axis_name_that_cannot_be_one_is_refused(name: str) -> None:
    data = three_axis_data()
    data["axes"] = {name: data["axes"]["gantry"]}
    with pytest.raises(ProfileError):
        parse_profile(data)


def test_an_unknown_axis_in_the_cli_is_refused_by_the_profile() -> None:
    profile = parse_profile(three_axis_data())
    with pytest.raises(ValueError, match="this crane has trolley, bridge, gantry only"):
        profile.axis("hoist")
