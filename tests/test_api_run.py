"""`crane-gateway run`: listener and token rules, and a real run stopped by SIGTERM."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from gateway.cli import main
from gateway.cli_commands.run_command import TOKEN_ENV, TOKEN_FILE_ENV, resolve_token
from tests.api_support import AUTH, TOKEN, SoftPlcProcess, profile_copy
from tests.sim_support import LAB_RIG_MODBUS, until


@pytest.fixture(autouse=True)
def no_token_in_env(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(TOKEN_ENV, raising=False)
    monkeypatch.delenv(TOKEN_FILE_ENV, raising=False)


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str]:
    status = main(["run", "--profile", str(LAB_RIG_MODBUS), *argv])
    return status, capsys.readouterr().err


@pytest.mark.parametrize("listen", ["0.0.0.0:8080", "[::]:8080", "gateway.example:8080"])
def test_refuses_a_non_loopback_listener_without_a_token(
    capsys: pytest.CaptureFixture[str], listen: str
) -> None:
    status, err = run(capsys, "--api", listen)
    assert status == 2
    assert err.count("\n") == 1 and "refusing to listen" in err and TOKEN_ENV in err


def test_refuses_a_non_loopback_stop_door_without_a_token(
    capsys: pytest.CaptureFixture[str],
) -> None:
    status, err = run(capsys, "--api", "127.0.0.1:0", "--stop-api", "0.0.0.0:8081")
    assert status == 2
    assert err.count("\n") == 1 and "refusing to listen on 0.0.0.0:8081" in err


def test_a_taken_stop_door_port_is_one_line_naming_its_option(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    profile = tmp_path / "rig.toml"
    profile.write_bytes(LAB_RIG_MODBUS.read_bytes())
    with socket.create_server(("127.0.0.1", 0)) as taken:
        door = f"127.0.0.1:{taken.getsockname()[1]}"
        argv = ["run", "--profile", str(profile), "--api", "127.0.0.1:0", "--stop-api", door]
        status = main(argv)
    err = capsys.readouterr().err
    assert status == 3 and err.count("\n") == 1 and f"{door} (--stop-api)" in err


@pytest.mark.parametrize("listen", ["8080", "127.0.0.1:", "127.0.0.1:http", "127.0.0.1:70000"])
def test_bad_listen_address_is_one_line(capsys: pytest.CaptureFixture[str], listen: str) -> None:
    status, err = run(capsys, "--api", listen)
    assert status == 2 and err.count("\n") == 1 and "HOST:PORT" in err


def test_taken_port_is_one_line(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    profile = tmp_path / "rig.toml"
    profile.write_bytes(LAB_RIG_MODBUS.read_bytes())
    with socket.create_server(("127.0.0.1", 0)) as taken:
        port = taken.getsockname()[1]
        status = main(["run", "--profile", str(profile), "--api", f"127.0.0.1:{port}"])
    err = capsys.readouterr().err
    assert status == 3 and err.count("\n") == 1 and "cannot listen" in err  # address in use


def test_token_sources_in_order(tmp_path: Path) -> None:
    file = tmp_path / "token"
    file.write_text(f"{TOKEN}\n", encoding="utf-8")
    other = "another-token-fedcba9876543210"
    assert resolve_token(str(file), {TOKEN_ENV: other}) == TOKEN
    assert resolve_token(None, {TOKEN_ENV: other, TOKEN_FILE_ENV: str(file)}) == other
    assert resolve_token(None, {TOKEN_ENV: " ", TOKEN_FILE_ENV: str(file)}) == TOKEN
    assert resolve_token(None, {}) is None
    with pytest.raises(ValueError, match="at least 16"):
        resolve_token(None, {TOKEN_ENV: "secret"})
    file.write_text("\n", encoding="utf-8")
    with pytest.raises(ValueError, match="is empty"):
        resolve_token(str(file), {})


@pytest.fixture
def plc() -> Iterator[SoftPlcProcess]:
    plc = SoftPlcProcess()
    plc.start()
    yield plc
    plc.stop()


@pytest.mark.hil
async def test_run_serves_until_sigterm_then_stops_in_order(
    tmp_path: Path, plc: SoftPlcProcess
) -> None:
    profile = profile_copy(tmp_path, plc.port)
    token_file = tmp_path / "token"
    token_file.write_text(TOKEN, encoding="utf-8")
    process = await asyncio.create_subprocess_exec(
        *(sys.executable, "-m", "gateway.cli", "run", "--profile", str(profile)),
        *("--api", "127.0.0.1:0", "--log-format", "json"),
        env={**os.environ, TOKEN_FILE_ENV: str(token_file)},
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
    )
    assert process.stdout is not None
    try:
        banner = (await asyncio.wait_for(process.stdout.readline(), 30)).decode()
        assert "PUT/POST need the bearer token" in banner, banner
        url = banner.split("API on ")[1].split("/api/v1")[0]
        door = banner.split("stop door on ")[1].split("/api/v1")[0]
        async with httpx.AsyncClient(base_url=door, timeout=5) as client:
            assert (await client.get("/api/v1/health")).status_code == 200
            assert (await client.get("/api/v1/ready")).status_code == 404  # stop, health only
        async with httpx.AsyncClient(base_url=url, timeout=5) as client:
            deadline = time.monotonic() + 10
            while (await client.get("/api/v1/ready")).status_code != 200:
                assert time.monotonic() < deadline, "the gateway to be ready"
                await asyncio.sleep(0.05)
            put = await client.put("/api/v1/config/shaping", json={"method": "none"}, headers=AUTH)
            assert put.status_code == 200, put.text
        process.send_signal(signal.SIGTERM)
        out, err = await asyncio.wait_for(process.communicate(), 15)
    finally:
        if process.returncode is None:
            process.kill()
            await process.wait()
    assert process.returncode == 143, err.decode()  # 128 + SIGTERM, after an orderly stop
    assert out.decode().strip().endswith("crane-gateway: stopped")
    assert 'method = "none"' in profile.read_text(encoding="utf-8")
    # Logged as JSON lines, one object each, the events among them with who did what.
    lines = [json.loads(line) for line in err.decode().splitlines()]
    events = {(line["kind"], line["who"]) for line in lines if line["logger"] == "gateway.events"}
    assert {("link", "gateway"), ("state", "gateway"), ("config", "admin")} <= events, lines
    assert all({"time", "level", "logger", "message"} <= line.keys() for line in lines)
    # The gateway's heartbeat stopped with it: the soft-PLC's watchdog noticed.
    await until(lambda: not plc.state()["gateway_live"], 2, "the PLC to see the gateway gone")
