"""Both commands' `--version` and exit statuses, each from a real subprocess of the CLI.

The statuses are ``gateway.exit_codes``'s (README, "Operations"): 2 configuration, 3 a port
held (here by a socket of this test on 127.0.0.1), 4 the gateway cannot run on this host,
143 after SIGTERM (that one in tests/test_api_run.py and tests/test_sim_cli.py, which stop
real runs, and tests/test_sd_notify.py). The processes run concurrently: each spends most of
its few seconds importing.
"""

from __future__ import annotations

import asyncio
import os
import socket
import sys
from collections.abc import Iterator
from multiprocessing.process import BaseProcess
from pathlib import Path
from types import FrameType

import pytest
import tomlkit

from gateway.cli import main as gateway_main
from gateway.exit_codes import ExitCode
from gateway.version import gateway_version
from sim_plant.cli import main as sim_main
from tests.sim_support import LAB_RIG_MODBUS, LAB_RIG_OPCUA

pytestmark = [pytest.mark.slow]

GATEWAY = (sys.executable, "-m", "gateway.cli")
SIM = (sys.executable, "-m", "sim_plant.cli")


@pytest.fixture
def held_port() -> Iterator[int]:
    with socket.create_server(("127.0.0.1", 0)) as held:
        yield held.getsockname()[1]


def _env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if not k.startswith("CRANE_GATEWAY_")}


async def _run(*argv: str, env: dict[str, str] | None = None) -> tuple[int, str, str]:
    process = await asyncio.create_subprocess_exec(
        *argv,
        env=env or _env(),
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
    )
    out, err = await asyncio.wait_for(process.communicate(), 180)  # imports, on a loaded host
    assert process.returncode is not None
    return process.returncode, out.decode(), err.decode()


def _secure_opcua_profile(folder: Path) -> Path:
    """The lab rig over OPC UA, secured with certificates that are not on this host."""
    document = tomlkit.parse(LAB_RIG_OPCUA.read_text(encoding="utf-8"))
    security = document["plc"]["opcua"]["security"]  # type: ignore[index]
    missing = folder / "absent"
    security["policy"] = "Basic256Sha256"  # type: ignore[index]
    security["mode"] = "SignAndEncrypt"  # type: ignore[index]
    security["certificate"] = str(missing / "gateway.der")  # type: ignore[index]
    security["private_key"] = str(missing / "gateway.pem")  # type: ignore[index]
    security["server_certificate"] = str(missing / "plc.der")  # type: ignore[index]
    path = folder / "secure.toml"
    path.write_text(tomlkit.dumps(document), encoding="utf-8")
    return path


@pytest.mark.timeout(240)
async def test_version_and_every_exit_status(tmp_path: Path, held_port: int) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(
        LAB_RIG_MODBUS.read_text(encoding="utf-8").replace("m2 = ", "m2 = -", 1),
        encoding="utf-8",
    )
    profile = tmp_path / "rig.toml"
    profile.write_bytes(LAB_RIG_MODBUS.read_bytes())
    held = f"127.0.0.1:{held_port}"
    runs = {
        "gateway version": _run(*GATEWAY, "--version"),
        "sim version": _run(*SIM, "--version"),
        "gateway bad profile": _run(*GATEWAY, "run", "--profile", str(bad)),
        "gateway port held": _run(*GATEWAY, "run", "--profile", str(profile), "--api", held),
        "sim port held": _run(*SIM, "--profile", str(profile), "--modbus", held),
        "gateway link unusable": _run(
            *GATEWAY, "run", "--profile", str(_secure_opcua_profile(tmp_path)), "--api",
            "127.0.0.1:0",
        ),
    }  # fmt: skip
    results = dict(zip(runs, await asyncio.gather(*runs.values()), strict=True))

    def status(name: str) -> int:
        return results[name][0]

    def err(name: str) -> str:
        text = results[name][2]
        assert text.count("\n") == 1, f"{name}: one line on stderr, got {text!r}"
        return text

    version = gateway_version()
    assert version != "unknown", "the project is installed: its metadata has a version"
    assert results["gateway version"][:2] == (0, f"crane-gateway {version}\n")
    assert results["sim version"][:2] == (0, f"crane-sim {version}\n")
    assert status("gateway bad profile") == ExitCode.CONFIG and "crane.m2" in err(
        "gateway bad profile"
    )
    for name in ("gateway port held", "sim port held"):
        assert status(name) == ExitCode.ADDRESS_IN_USE, results[name]
        assert "in use" in err(name) and str(held_port) in err(name)
    assert status("gateway link unusable") == ExitCode.RUNTIME, results["gateway link unusable"]
    assert "plc.opcua.security.certificate" in err("gateway link unusable")
    assert "no such file" in err("gateway link unusable")


def test_an_unknown_setting_and_a_held_operator_api_port_in_process(
    tmp_path: Path,
    held_port: int,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """The same mains, called in this process (their startup is what the subprocesses paid)."""
    monkeypatch.setenv("CRANE_GATEWAY_STATEDIR", str(tmp_path))  # a typo of STATE_DIR
    assert gateway_main(["run", "--profile", str(LAB_RIG_MODBUS)]) == ExitCode.CONFIG
    assert "CRANE_GATEWAY_STATEDIR: no such setting" in capsys.readouterr().err
    argv = ["--profile", str(LAB_RIG_MODBUS), "--modbus", "127.0.0.1:0"]
    assert sim_main([*argv, "--api", f"127.0.0.1:{held_port}"]) == ExitCode.ADDRESS_IN_USE
    assert "in use" in capsys.readouterr().err


def test_a_stale_table_at_run_is_a_configuration_error_before_any_process_starts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Refused at load with exit 2, as `plan` refuses it, naming the table and the change;
    no process is started (counted with the profiling hook, which replaces nothing)."""
    stale = tmp_path / "rig.toml"
    stale.write_text(
        LAB_RIG_MODBUS.read_text(encoding="utf-8").replace("m1 = 0.4", "m1 = 0.5", 1),
        encoding="utf-8",
    )
    starts = 0

    def hook(frame: FrameType, event: str, _arg: object) -> None:
        nonlocal starts
        if event == "call" and frame.f_code is BaseProcess.start.__code__:
            starts += 1

    sys.setprofile(hook)
    try:
        code = gateway_main(["run", "--profile", str(stale), "--api", "127.0.0.1:0"])
    finally:
        sys.setprofile(None)
    err = capsys.readouterr().err
    assert (code, starts) == (ExitCode.CONFIG, 0), err
    [line] = err.splitlines()
    assert "erl: crane or payload changed: m1 was 0.4" in line
    assert "solve again: crane-gateway erl solve" in line
