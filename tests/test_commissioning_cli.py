"""`crane-gateway init`, `check` and `config diff`: a new crane's profile without another
crane in it, every profile problem at once, and the state directory's copy compared with
its source."""

from __future__ import annotations

import io
import logging
import shutil
import tomllib
from pathlib import Path

import pytest
import tomlkit

from gateway import cli
from gateway.exit_codes import ExitCode
from gateway.profiles import ProfileError, load_profile
from gateway.state_dir import working_profile

REPO = Path(__file__).resolve().parents[1]
LAB_RIG = REPO / "plc_profiles" / "lab-rig-modbus.toml"
TEMPLATES = {
    "gateway": "lab-rig-modbus.toml",
    "sinamics": "sinamics-stw1-template.toml",
    "delta": "delta-vfd-template.toml",
}

# The warehouse crane of issue 18: 1-6 m ropes, 0.63 m/s, a 4 m / 1.2 t beam, Modbus.
WAREHOUSE = {
    "--address": "192.168.10.7:1502",
    "--l1-min": "1.0",
    "--l1-max": "6.0",
    "--v-max": "0.63",
    "--a-max": "0.3",
    "--payload-length": "4.0",
    "--payload-mass": "1200",
    "--hook-mass": "150",
    "--sling": "2.5",
    "--hz-per-mps": "79",
    "--drive-max-frequency-hz": "60",
    "--ramp-time-s": "2.0",
}


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def init_args(path: Path, **changes: str | None) -> list[str]:
    flags = WAREHOUSE | {f"--{k.replace('_', '-')}": v for k, v in changes.items()}
    argv = ["init", "--profile", str(path), "--no-prompt"]
    for flag, value in flags.items():
        if value is not None:
            argv += [flag, value]
    return argv


def test_init_writes_the_crane_given_and_nothing_of_another(capsys, tmp_path) -> None:
    target = tmp_path / "warehouse.toml"
    code, out, _ = run(capsys, *init_args(target))
    assert code == 0 and "wrote" in out
    profile = load_profile(target)
    crane = profile.crane
    assert (crane.l1_min, crane.l1_max, crane.v_max, crane.a_max) == (1.0, 6.0, 0.63, 0.3)
    assert (crane.l_p, crane.m2, crane.m1, crane.l_2) == (4.0, 1200.0, 150.0, 2.5)
    assert profile.inverter.hz_per_mps == 79.0
    limits = profile.inverter
    assert (limits.rated_frequency_hz, limits.drive_max_frequency_hz, limits.ramp_time_s) == (
        50.0,
        60.0,
        2.0,
    )
    assert profile.name == "warehouse" and profile.payloads == ()
    assert profile.erl is None and profile.robust is None and profile.simulator == {}
    assert profile.plc is not None and profile.plc.modbus is not None
    link = profile.plc.modbus
    assert (link.host, link.port, link.unit_id) == ("192.168.10.7", 1502, 1)
    assert link.sensors is None  # the soft-PLC's evaluation registers
    text = target.read_text(encoding="utf-8").lower()
    for trace in ("lab", "paper", "soft-plc", "short beam", "0.48", "5.5"):
        assert trace not in text


def test_a_new_profile_passes_check_with_the_solve_still_to_do(capsys, tmp_path) -> None:
    target = tmp_path / "warehouse.toml"
    run(capsys, *init_args(target))
    code, out, _ = run(capsys, "check", "--profile", str(target))
    assert code == 0
    assert "valid" in out
    assert "to do before run: payload 0: method 'erl' needs a solved erl table" in out


@pytest.mark.parametrize("map_name", ["gateway", "sinamics", "delta"])
def test_every_map_template_gives_a_profile_that_checks(capsys, tmp_path, map_name) -> None:
    target = tmp_path / f"{map_name}.toml"
    assert run(capsys, *init_args(target, map=map_name))[0] == 0
    assert run(capsys, "check", "--profile", str(target))[0] == 0
    data = tomllib.loads(target.read_text(encoding="utf-8"))
    assert set(data) == {"name", "payload_name", "crane", "shaping", "inverter", "control", "plc"}
    template = tomllib.loads((REPO / "plc_profiles" / TEMPLATES[map_name]).read_text("utf-8"))
    for block in ("inputs", "outputs"):  # the data path as the template maps it
        mapped = data["plc"]["modbus"][block]
        assert mapped == template["plc"]["modbus"][block]


def test_init_over_opc_ua_on_loopback_and_refused_off_it_without_security(capsys, tmp_path) -> None:
    target = tmp_path / "ua.toml"
    argv = init_args(target, transport="opcua", address="opc.tcp://127.0.0.1:4840/crane")
    assert run(capsys, *argv, "--namespace", "urn:plant:crane")[0] == 0
    profile = load_profile(target)
    assert profile.plc is not None and profile.plc.opcua is not None
    assert profile.plc.opcua.namespace == "urn:plant:crane"
    off = tmp_path / "ua-plant.toml"
    code, _, err = run(
        capsys, *init_args(off, transport="opcua", address="opc.tcp://10.0.0.9:4840")
    )
    assert code == ExitCode.CONFIG and "(not loopback" in err and not off.exists()
    argv = init_args(off, transport="opcua", address="opc.tcp://10.0.0.9:4840")
    assert run(capsys, *argv, "--allow-insecure")[0] == 0
    assert run(capsys, "check", "--profile", str(off))[0] == 0


def test_init_refuses_an_existing_file_without_force(capsys, tmp_path) -> None:
    target = tmp_path / "crane.toml"
    target.write_text("# someone's work\n", encoding="utf-8")
    code, _, err = run(capsys, *init_args(target))
    assert code == ExitCode.CONFIG and "--force" in err
    assert target.read_text(encoding="utf-8") == "# someone's work\n"
    assert run(capsys, *init_args(target), "--force")[0] == 0
    load_profile(target)


def test_init_names_every_missing_flag_and_writes_nothing(capsys, tmp_path) -> None:
    target = tmp_path / "crane.toml"
    code, _, err = run(capsys, *init_args(target, v_max=None, hook_mass=None, address=None))
    assert code == ExitCode.CONFIG
    assert "missing --address, --v-max, --hook-mass" in err and not target.exists()


@pytest.mark.parametrize(
    ("address", "host", "port"),
    [
        ("plc-7", "plc-7", 502),
        ("10.0.0.5:1502", "10.0.0.5", 1502),
        ("[fd00::7]:1502", "fd00::7", 1502),
        ("fd00::7", "fd00::7", 502),
    ],
)
def test_init_takes_the_plc_address_as_written(capsys, tmp_path, address, host, port) -> None:
    target = tmp_path / "crane.toml"
    assert run(capsys, *init_args(target, address=address))[0] == 0
    profile = load_profile(target)
    assert profile.plc is not None and profile.plc.modbus is not None
    assert (profile.plc.modbus.host, profile.plc.modbus.port) == (host, port)


def test_init_names_the_flags_of_a_crane_the_profile_refuses(capsys, tmp_path) -> None:
    target = tmp_path / "crane.toml"
    # 0.63 m/s at 100 Hz per m/s asks 63 Hz of a 50 Hz drive; a 1 m payload on 0.4 m slings
    code, _, err = run(
        capsys, *init_args(target, hz_per_mps="100", sling="0.4", payload_length="1")
    )
    assert code == ExitCode.CONFIG and not target.exists()
    assert "crane.l_2 (--sling): Value error, rigging rope l_2 = 0.4 m" in err


def test_init_refuses_a_drive_whose_ramp_is_slower_than_a_max(capsys, tmp_path) -> None:
    target = tmp_path / "crane.toml"
    # 0.3 m/s2 at 79 Hz per m/s needs 23.7 Hz/s; 60 Hz in 5 s ramps 12 Hz/s
    code, _, err = run(capsys, *init_args(target, ramp_time_s="5"))
    assert code == ExitCode.CONFIG and not target.exists()
    assert "crane.a_max (--a-max)" in err and "inverter.ramp_time_s" in err


def test_init_asks_for_what_the_flags_leave_out(capsys, tmp_path, monkeypatch) -> None:
    target = tmp_path / "asked.toml"
    argv = ["init", "--profile", str(target), "--prompt", "--address", "10.1.1.1"]
    answers = ["1", "6", "0.63", "fast", "0.3", "4", "1200", "150", "2.5", "79"]
    monkeypatch.setattr("sys.stdin", io.StringIO("\n".join(answers) + "\n"))
    code, out, err = run(capsys, *argv)
    assert code == 0, err
    assert "longest hoist rope in service, m: " in out
    assert "'fast' is not a number" in err  # asked again
    crane = load_profile(target).crane
    assert (crane.l1_max, crane.a_max, crane.l_2) == (6.0, 0.3, 2.5)


def _lab_copy(tmp_path: Path) -> Path:
    target = tmp_path / "rig.toml"
    shutil.copy(LAB_RIG, target)
    return target


def _edit(path: Path, edit) -> None:
    document = tomlkit.parse(path.read_text(encoding="utf-8"))
    edit(document)
    path.write_text(tomlkit.dumps(document), encoding="utf-8")


def test_check_lists_every_problem_with_the_unknown_key_first(capsys, tmp_path) -> None:
    target = _lab_copy(tmp_path)

    def typos(document) -> None:
        document["crane"]["lp"] = document["crane"].pop("l_p")
        document["control"]["cycle_s"] = 5.0
        document["inverter"]["hz_per_mp"] = 100.0

    _edit(target, typos)
    code, out, err = run(capsys, "check", "--profile", str(target))
    assert code == ExitCode.CONFIG and "3 problems" not in err and "problems" in err
    lines = [line.removeprefix("problem: ") for line in out.splitlines()]
    assert lines[:2] == [
        "crane.lp: unknown field; did you mean l_p?",
        "inverter.hz_per_mp: unknown field; did you mean hz_per_mps?",
    ]
    assert "crane.l_p: Field required" in lines
    assert any(line.startswith("control.cycle_s: ") for line in lines)
    assert len(lines) == 4 and f"{len(lines)} problems" in err
    with pytest.raises(ProfileError) as refused:  # the one-line message names them all
        load_profile(target)
    assert str(refused.value) == f"{target}: {'; '.join(lines)}"


def test_check_refuses_a_table_solved_for_another_crane(capsys, tmp_path) -> None:
    target = _lab_copy(tmp_path)
    _edit(target, lambda d: d["crane"].__setitem__("m2", 6.0))
    code, out, _ = run(capsys, "check", "--profile", str(target))
    assert code == ExitCode.CONFIG
    stale = [line for line in out.splitlines() if "crane or payload changed" in line]
    assert {line.split(":")[1].strip() for line in stale} == {"erl", "erl_paper", "robust"}


def test_check_passes_a_bundled_profile_ready_to_run(capsys) -> None:
    code, out, _ = run(capsys, "check", "--profile", str(LAB_RIG))
    assert code == 0 and "ready to run" in out


def test_a_start_names_the_keys_the_state_copy_changed(tmp_path, caplog) -> None:
    source = _lab_copy(tmp_path)
    state = tmp_path / "state"
    with caplog.at_level(logging.INFO, logger="gateway.state_dir"):
        working = working_profile(source, state)
        working_profile(source, state)  # the same: no warning
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]
    _edit(source, lambda d: d["crane"].__setitem__("v_max", 0.15))
    _edit(working, lambda d: d["control"].__setitem__("cycle_s", 0.025))
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="gateway.state_dir"):
        assert working_profile(source, state) == working
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1
    assert "differs from" in warnings[0] and "2 key(s): crane.v_max, control.cycle_s" in warnings[0]


def test_config_diff_shows_both_values_key_by_key(capsys, tmp_path) -> None:
    source = _lab_copy(tmp_path)
    state = tmp_path / "state"
    argv = ("config", "diff", "--profile", str(source), "--state-dir", str(state))
    code, _, err = run(capsys, *argv)
    assert code == ExitCode.CONFIG and "no working copy" in err
    working = working_profile(source, state)
    code, out, _ = run(capsys, *argv)
    assert code == 0 and "is the same as" in out
    _edit(working, lambda d: d["payloads"][0].__setitem__("m2", 3.5))
    _edit(working, lambda d: d.__setitem__("description", "tuned"))
    code, out, _ = run(capsys, *argv)
    assert code == 0
    assert "differs from" in out and "2 key(s)" in out
    assert "  description: profile 'Paper lab rig" in out and "running copy 'tuned'" in out
    assert "  payloads.0.m2: profile 3.0, running copy 3.5" in out


@pytest.mark.parametrize("name", ["sinamics-stw1-template.toml", "delta-vfd-template.toml"])
def test_a_drive_template_solves_one_payload_and_sends_the_integrator_to_init(name) -> None:
    path = REPO / "plc_profiles" / name
    profile = load_profile(path)
    assert profile.payload_ids == (0,) and profile.axis_names == ("trolley",)
    text = path.read_text(encoding="utf-8")
    assert "lab rig" not in text.lower()
    assert "crane-gateway init --map" in text
