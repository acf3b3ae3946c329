"""Deployment settings (flags over CRANE_GATEWAY_* over defaults) and the state directory."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from gateway.profiles import ProfileError
from gateway.settings import SYSTEMD_STATE_ENV, SettingsError, load_settings
from gateway.state_dir import WORKING_PROFILE, working_profile
from tests.sim_support import LAB_RIG_MODBUS


@pytest.fixture(autouse=True)
def clean_env(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in list(os.environ):
        if name.startswith("CRANE_GATEWAY_") or name == SYSTEMD_STATE_ENV:
            monkeypatch.delenv(name)


def test_flags_win_over_the_environment_which_wins_over_defaults(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    assert load_settings({}).api == "127.0.0.1:8080" and load_settings({}).log_level == "info"
    monkeypatch.setenv("CRANE_GATEWAY_API", "0.0.0.0:9000")
    monkeypatch.setenv("CRANE_GATEWAY_PROFILE", "/etc/crane/rig.toml")
    monkeypatch.setenv("CRANE_GATEWAY_LOG_LEVEL", "WARNING")
    monkeypatch.setenv("CRANE_GATEWAY_LOG_FORMAT", "")  # empty counts as unset
    settings = load_settings({"api": None, "state_dir": "/var/lib/x"})
    assert settings.listen == ("0.0.0.0", 9000)
    assert settings.profile == Path("/etc/crane/rig.toml")
    assert settings.log_level == "warning" and settings.log_format == "text"
    assert settings.state_dir == Path("/var/lib/x")
    assert load_settings({"api": "127.0.0.1:1"}).listen == ("127.0.0.1", 1)


def test_systemd_state_directory_is_the_default_state_dir(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv(SYSTEMD_STATE_ENV, "/var/lib/crane-gateway/rig:/var/lib/other")
    assert load_settings({}).state_dir == Path("/var/lib/crane-gateway/rig")
    monkeypatch.setenv("CRANE_GATEWAY_STATE_DIR", "/srv/state")
    assert load_settings({}).state_dir == Path("/srv/state")


def test_the_stop_door_is_on_loopback_next_to_the_api_unless_told(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    assert load_settings({}).stop_listen == ("127.0.0.1", 8081)
    assert load_settings({"api": "0.0.0.0:9000"}).stop_listen == ("127.0.0.1", 9001)
    assert load_settings({"api": "127.0.0.1:0"}).stop_listen == ("127.0.0.1", 0)
    monkeypatch.setenv("CRANE_GATEWAY_STOP_API", "off")
    assert load_settings({}).stop_listen is None
    assert load_settings({"stop_api": "[::1]:7000"}).stop_listen == ("::1", 7000)
    with pytest.raises(SettingsError, match="--stop-api auto: the API's port is 65535"):
        _ = load_settings({"api": "127.0.0.1:65535", "stop_api": "auto"}).stop_listen
    with pytest.raises(SettingsError, match="--stop-api: Value error, '8081': expected"):
        load_settings({"stop_api": "8081"})


@pytest.mark.parametrize(
    ("env", "flags", "named"),
    [
        ({"CRANE_GATEWAY_API": "8080"}, {}, "CRANE_GATEWAY_API: Value error, '8080': expected"),
        ({}, {"api": "localhost"}, "--api: Value error, 'localhost': expected HOST:PORT"),
        ({"CRANE_GATEWAY_LOG_FORMAT": "xml"}, {}, "CRANE_GATEWAY_LOG_FORMAT: Input should be"),
        ({"CRANE_GATEWAY_TOKN": "x"}, {}, "CRANE_GATEWAY_TOKN: no such setting"),
    ],
)
def test_a_bad_setting_is_refused_naming_its_source(
    monkeypatch: pytest.MonkeyPatch, env: dict[str, str], flags: dict[str, str], named: str
) -> None:
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    with pytest.raises(SettingsError) as refused:
        load_settings(flags)
    assert str(refused.value).startswith(named), refused.value
    assert "\n" not in str(refused.value)


def test_the_state_dir_is_seeded_once_from_a_read_only_profile(tmp_path: Path) -> None:
    seed = tmp_path / "rig.toml"
    seed.write_bytes(LAB_RIG_MODBUS.read_bytes())
    seed.chmod(0o444)
    state = tmp_path / "state" / "rig"
    working = working_profile(seed, state)
    assert working == state / WORKING_PROFILE
    assert working.read_bytes() == seed.read_bytes()
    assert os.access(working, os.W_OK) and working.stat().st_mode & 0o777 == 0o600
    working.write_text(working.read_text(encoding="utf-8") + "\n# tuned\n", encoding="utf-8")
    assert working_profile(seed, state).read_text(encoding="utf-8").endswith("# tuned\n")
    assert working_profile(seed, None) == seed, "without a state dir the profile itself"


def test_a_bad_seed_leaves_no_working_copy(tmp_path: Path) -> None:
    seed = tmp_path / "bad.toml"
    seed.write_text('name = "bad"\n[crane]\nm2 = -1\n', encoding="utf-8")
    with pytest.raises(ProfileError):
        working_profile(seed, tmp_path / "state")
    assert not (tmp_path / "state" / WORKING_PROFILE).exists()
