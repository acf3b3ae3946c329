"""Profile validation and atomic persistence: mode, owner and comments kept."""

from __future__ import annotations

import os
import shutil
import stat
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from gateway.profiles import ControlConfig, ProfileError, load_profile, update_profile_file

REPO = Path(__file__).resolve().parents[1]
PROFILES = REPO / "plc_profiles"
SHIPPED = [*sorted(PROFILES.glob("*.toml")), *sorted((REPO / "docker" / "profiles").glob("*.toml"))]


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_every_shipped_profile_validates(path: Path) -> None:
    profile = load_profile(path)
    assert profile.plc is not None


def test_a_crash_during_the_rename_leaves_the_old_file(tmp_path, monkeypatch) -> None:
    target = tmp_path / "rig.toml"
    shutil.copy(PROFILES / "lab-rig-modbus.toml", target)
    before = target.read_bytes()

    def power_cut(*_args):
        raise OSError("simulated power cut")

    monkeypatch.setattr(os, "replace", power_cut)
    with pytest.raises(OSError, match="power cut"):
        update_profile_file(target, {"description": "changed"})
    assert target.read_bytes() == before
    assert list(tmp_path.iterdir()) == [target]


def test_an_invalid_update_is_refused_and_nothing_is_written(tmp_path) -> None:
    target = tmp_path / "rig.toml"
    shutil.copy(PROFILES / "lab-rig-modbus.toml", target)
    before = target.read_bytes()
    with pytest.raises(ProfileError, match=r"control\.cycle_s"):
        update_profile_file(target, {"control": {"cycle_s": 5.0}})
    assert target.read_bytes() == before


def test_a_crash_during_the_write_leaves_the_old_file(tmp_path, monkeypatch) -> None:
    target = tmp_path / "rig.toml"
    shutil.copy(PROFILES / "lab-rig-modbus.toml", target)
    before = target.read_bytes()

    def power_cut(_fd):
        raise OSError("simulated power cut before the data reached the disk")

    monkeypatch.setattr(os, "fsync", power_cut)
    with pytest.raises(OSError, match="power cut"):
        update_profile_file(target, {"control": {"hoist_speed_max_mps": 0.4}})
    assert target.read_bytes() == before
    assert list(tmp_path.iterdir()) == [target]


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o600, 0o664])
def test_a_save_keeps_the_file_mode_and_owner(tmp_path, mode: int) -> None:
    target = tmp_path / "rig.toml"
    shutil.copy(PROFILES / "lab-rig-modbus.toml", target)
    target.chmod(mode)
    before = target.stat()
    update_profile_file(target, {"control": {"hoist_speed_max_mps": 0.4}})
    after = target.stat()
    assert load_profile(target).control.hoist_speed_max_mps == 0.4
    assert after.st_ino != before.st_ino  # replaced, not rewritten in place
    assert stat.S_IMODE(after.st_mode) == mode
    assert (after.st_uid, after.st_gid) == (before.st_uid, before.st_gid)


def comments(text: str) -> list[str]:
    """Every comment of a profile, as written: whole comment lines and line-end comments."""
    return [line[line.index("#") :] for line in text.splitlines() if "#" in line]


def test_a_section_update_changes_only_its_values_and_keeps_every_comment(tmp_path) -> None:
    """Byte for byte: unchanged values keep their text (0.020 stays 0.020), a changed value
    keeps its comment, a key left out goes, a new key follows the section's last value
    ahead of the comment block that introduces the next table ([simulator])."""
    target = tmp_path / "rig.toml"
    text = (PROFILES / "lab-rig-modbus.toml").read_text(encoding="utf-8")
    missing = "hoist_speed_max_mps = 0.5\n"
    target.write_text(text.replace(missing, ""), encoding="utf-8")
    profile = load_profile(target)
    # drive_enable_timeout_s: not in the file, left out of the update, so not written.
    body = profile.control.model_dump(
        mode="json", exclude={"reconnect_min_s", "drive_enable_timeout_s"}
    )
    body.update(link_loss_s=0.08, hoist_speed_max_mps=0.4)
    inverter = {**profile.inverter.model_dump(mode="json"), "hz_per_mps": 200.0}
    update_profile_file(target, {"control": body, "inverter": inverter})
    last_value = "hoist_inhibit_during_transition = true\n"
    expected = (
        text.replace(missing, "")
        .replace("hz_per_mps = 166.66666666666666   #", "hz_per_mps = 200.0   #", 1)
        .replace("reconnect_min_s = 0.1\n", "", 1)
        .replace("link_loss_s = 0.100 ", "link_loss_s = 0.08 ", 1)
        .replace(last_value, last_value + "hoist_speed_max_mps = 0.4\n", 1)
    )
    assert target.read_text(encoding="utf-8") == expected
    assert "\n\n# Soft-PLC (crane-sim) only" in expected  # the block before [simulator]


CONTROL_VALUES = st.fixed_dictionaries(
    {},
    optional={
        "cycle_s": st.sampled_from([0.01, 0.02, 0.05]),
        "request_timeout_s": st.sampled_from([0.005, 0.008, 0.015]),
        "plc_heartbeat_timeout_s": st.floats(0.06, 2.0),
        "link_loss_s": st.floats(0.1, 0.19),
        "plc_watchdog_s": st.floats(0.2, 5.0),
        "reconnect_min_s": st.floats(0.01, 1.0),
        "reconnect_max_s": st.floats(1.0, 600.0),
        "hoist_speed_max_mps": st.floats(0.01, 5.0),
        "hoist_inhibit_during_transition": st.booleans(),
    },
)


@pytest.mark.slow
@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(body=CONTROL_VALUES)
def test_any_valid_control_update_keeps_the_comments_and_the_rest_of_the_file(
    tmp_path, body: dict
) -> None:
    try:
        ControlConfig.model_validate(body)
    except ValidationError:
        return  # refused before anything is written; the bounds tests cover refusals
    target = tmp_path / "rig.toml"
    shutil.copy(PROFILES / "lab-rig-modbus.toml", target)
    before = target.read_text(encoding="utf-8")
    profile = update_profile_file(target, {"control": body})
    after = target.read_text(encoding="utf-8")
    # A key the body leaves out is removed, and its line-end comment with it.
    left_out = tuple(f"{key} = " for key in ControlConfig.model_fields if key not in body)
    kept = [line for line in before.splitlines(keepends=True) if not line.startswith(left_out)]
    assert comments(after) == comments("".join(kept))
    assert load_profile(target) == profile
    assert profile.control == ControlConfig.model_validate(body)
    assert after.split("[control]")[0] == before.split("[control]")[0]
    assert after.split("[simulator]")[1] == before.split("[simulator]")[1]
