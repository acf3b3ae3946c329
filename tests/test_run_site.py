"""`crane-gateway run --site SITE.toml`: the site's northbound views started with the gateway.

Wired end to end as an integrator runs it: the real `run` command in a process of its own,
against crane-sim (the two-axis lab rig) and a real mosquitto broker on loopback, the
Sparkplug B payloads decoded by the test's own wire reader. A site file that does not
validate stops `run` before anything starts, naming the field.
"""

from __future__ import annotations

import asyncio
import os
import signal
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from gateway.cli import main
from gateway.cli_commands.run_command import TOKEN_ENV, TOKEN_FILE_ENV
from gateway.profiles import load_profile
from gateway.site import load_site
from tests.api_support import TOKEN, SoftPlcProcess, two_axis_profile_copy
from tests.mosquitto_support import Mosquitto, Subscriber
from tests.sim_support import LAB_RIG_MODBUS, REPO


@pytest.fixture(autouse=True)
def no_token_in_env(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(TOKEN_ENV, raising=False)
    monkeypatch.delenv(TOKEN_FILE_ENV, raising=False)


@pytest.mark.parametrize(
    ("site", "named"),
    [
        ("[north.mqtt]\nenabled = true\nport = 0\n", "north.mqtt.port"),
        ("[north.opcua]\nenabled = true\n", "north.opcua"),
        ("[north.modbus]\nenabled = true\n", "north.modbus"),
    ],
)
def test_a_site_file_that_does_not_validate_stops_run_naming_the_field(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, site: str, named: str
) -> None:
    site_file = tmp_path / "site.toml"
    site_file.write_text(site, encoding="utf-8")
    argv = ["run", "--profile", str(LAB_RIG_MODBUS), "--api", "127.0.0.1:0"]
    status = main([*argv, "--site", str(site_file)])
    err = capsys.readouterr().err
    assert status == 2 and err.count("\n") == 1 and named in err and str(site_file) in err, err


@pytest.fixture
def plc() -> Iterator[SoftPlcProcess]:
    plc = SoftPlcProcess(two_axis=True)
    plc.start()
    yield plc
    plc.stop()


@pytest.mark.hil
async def test_run_with_a_site_file_births_its_crane_over_sparkplug_and_dies_cleanly(
    tmp_path: Path, plc: SoftPlcProcess, broker: Mosquitto
) -> None:
    profile = two_axis_profile_copy(tmp_path, plc.port)
    site_file = tmp_path / "site.toml"
    site_file.write_text(
        f'[north.mqtt]\nenabled = true\nport = {broker.port}\ngroup_id = "plant"\n'
        'edge_node_id = "bay-gw"\nbuffer_dir = "mqtt-buffer"\n',
        encoding="utf-8",
    )
    token_file = tmp_path / "token"
    token_file.write_text(TOKEN, encoding="utf-8")
    host = Subscriber(broker.port).start()
    process = await asyncio.create_subprocess_exec(
        *(sys.executable, "-m", "gateway.cli", "run", "--profile", str(profile)),
        *("--api", "127.0.0.1:0", "--site", str(site_file)),
        env={**os.environ, TOKEN_FILE_ENV: str(token_file)},
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
    )
    assert process.stdout is not None
    try:
        await asyncio.wait_for(process.stdout.readline(), 30)  # the API's banner
        north = (await asyncio.wait_for(process.stdout.readline(), 30)).decode()
        assert f"Sparkplug B edge node plant/bay-gw to 127.0.0.1:{broker.port}" in north, north
        nbirth = await host.wait_for("NBIRTH", timeout_s=30)
        assert nbirth.topic == "spBv1.0/plant/NBIRTH/bay-gw"
        dbirth = await host.wait_for("DBIRTH", timeout_s=30)
        crane = dbirth.topic.rsplit("/", 1)[1]
        names = {m.name for m in dbirth.decoded().metrics}
        assert {"State", "RopeLength", "Axes/trolley/SetpointSpeed"} <= names, names
        assert "Axes/bridge/SetpointSpeed" in names  # the two-axis crane's both axes
        process.send_signal(signal.SIGTERM)
        out, err = await asyncio.wait_for(process.communicate(), 20)
    finally:
        if process.returncode is None:
            process.kill()
            await process.wait()
        host.stop()
    assert process.returncode == 143, err.decode()
    assert out.decode().strip().endswith("crane-gateway: stopped")
    # a deliberate end: NDEATH published by the node itself before its DISCONNECT
    assert host.received("NDEATH"), [m.kind for m in host.received()]
    assert crane == load_profile(profile).name  # the crane is a device by its profile's name
    assert (tmp_path / "mqtt-buffer").is_dir()  # relative to the site file, not the cwd


def test_the_documented_site_example_validates_with_relative_paths_from_its_folder() -> None:
    example = REPO / "docs" / "site-example.toml"
    site = load_site(example)
    assert site.north.opcua.enabled and site.north.mqtt.enabled
    assert site.north.opcua.certificate == example.parent / "opcua" / "server-cert.der"
    assert site.north.mqtt.tls is not None and site.north.mqtt.tls.ca_file is not None
    assert site.north.mqtt.tls.ca_file.parent == example.parent / "mqtt"
    assert site.cranes["bay-1"].profile == example.parent / "cranes" / "bay-1.toml"
    assert list(site.cranes) == ["bay-1", "bay-2"]


def test_the_mqtt_environment_is_checked_before_anything_starts(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """No site file, the broker from the environment: a bad port stops `run` at once,
    naming the variable (nothing was started, so nothing had to be stopped)."""
    monkeypatch.setenv("CRANE_GATEWAY_MQTT_ENABLED", "true")
    monkeypatch.setenv("CRANE_GATEWAY_MQTT_PORT", "0")
    status = main(["run", "--profile", str(LAB_RIG_MODBUS), "--api", "127.0.0.1:0"])
    err = capsys.readouterr().err
    assert status == 2 and err.count("\n") == 1 and "CRANE_GATEWAY_MQTT_PORT" in err, err


@pytest.mark.parametrize(
    ("site", "with_profile", "named"),
    [
        ('[cranes."bay 1"]\nprofile = "a.toml"\n', False, "cranes"),
        ('[cranes.bay-1]\nprofile = "missing.toml"\n', False, "crane bay-1"),
        ('[cranes.bay-1]\nprofil = "a.toml"\n', False, "cranes.bay-1"),
        (f'[cranes.bay-1]\nprofile = "{LAB_RIG_MODBUS}"\n', True, "give no --profile"),
    ],
)
def test_a_site_s_cranes_are_checked_before_anything_starts(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, site: str, with_profile: bool, named: str
) -> None:
    site_file = tmp_path / "site.toml"
    site_file.write_text(site, encoding="utf-8")
    argv = ["run", "--site", str(site_file), "--api", "127.0.0.1:0"]
    status = main([*argv, *(["--profile", str(LAB_RIG_MODBUS)] if with_profile else [])])
    err = capsys.readouterr().err
    assert status == 2 and err.count("\n") == 1 and named in err, err
