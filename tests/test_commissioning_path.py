"""The README's commissioning path, walked from an empty folder.

`init` writes a profile for a new crane (the warehouse crane of issue 18: 1-6 m ropes,
0.63 m/s, a 4 m / 1.2 t beam, Modbus), `check` lists what is still to do, `erl solve`
solves its table, `check` says it is ready; the bench copy gets a `[simulator]` table with
the crane's drive, `crane-sim` serves it on 127.0.0.1 (port 0, printed), `io check` reads
every tag and proposes timings, which go into the profile, and `crane-gateway run` (its own
process) drives a press-cruise-release that comes to rest, its requests counted in
`/metrics`. A move the gateway's log shows faulted by a measured stall of its cycle (fault
40: the host did not schedule it) is run again, at most ``ATTEMPTS`` times in all.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import pytest
import tomlkit

from gateway import cli
from gateway.codes import GatewayState
from gateway.demo.runner import point_at
from gateway.demo.simulator import SimulatorProcess
from gateway.profiles import load_profile
from tests.host_faults import ATTEMPTS, HostStall
from tests.test_commissioning_cli import init_args, run

pytestmark = [pytest.mark.hil, pytest.mark.slow]

# What the crane's drive and PLC are, for the bench copy (init's flags: 79 Hz per m/s, 60 Hz,
# a 2 s ramp; a PLC watchdog of 0.5 s on the gateway heartbeat); the rope starts mid-range.
SIMULATOR = """
[simulator]
initial_rope_length_m = 3.0

[simulator.plc]
watchdog_s = 0.5

[simulator.drive]
hz_per_mps = 79.0
max_frequency_hz = 60.0
ramp_hz_per_s = 60.0
emergency_ramp_hz_per_s = 120.0
"""


@pytest.fixture
def gateway_run() -> Iterator[list[subprocess.Popen[str]]]:
    """The `run` processes a test starts, ended in order (SIGTERM) or killed at the end."""
    processes: list[subprocess.Popen[str]] = []
    yield processes
    for process in processes:
        if process.poll() is None:
            process.kill()
            process.wait(10)


def _until(condition: Callable[[], bool], timeout_s: float, what: str, log: Path) -> None:
    """Wait for ``condition``; a timeout that the gateway's log explains by a measured stall
    of its cycle (fault 40) is the host's, and runs the test again (HostStall)."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            stalls = [line for line in log.read_text().splitlines() if "fault 40 latched" in line]
            if stalls:
                raise HostStall(f"waiting for {what}: {stalls[0]}")
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def _take_proposal(profile: Path, out: str) -> None:
    """The timings io check proposed, into the profile's [control], as the integrator
    would; the PLC's watchdog stays what the PLC has (0.5 s), above the proposed loss."""
    found = re.search(
        r"proposed for this PLC: cycle_s = ([\d.]+), request_timeout_s = ([\d.]+), "
        r"link_loss_s = ([\d.]+) \(and the PLC's watchdog, plc_watchdog_s, at least ([\d.]+)\)",
        out,
    )
    assert found is not None, out
    cycle, timeout, loss, watchdog = (float(x) for x in found.groups())
    assert watchdog <= 0.5, out
    document = tomlkit.parse(profile.read_text(encoding="utf-8"))
    control = document.setdefault("control", tomlkit.table())
    control.update(cycle_s=cycle, request_timeout_s=timeout, link_loss_s=loss, plc_watchdog_s=0.5)
    profile.write_text(tomlkit.dumps(document), encoding="utf-8")


@pytest.mark.flaky(reruns=ATTEMPTS - 1, only_rerun=[HostStall.__name__])
def test_init_check_solve_io_check_run_from_an_empty_folder(
    capsys: pytest.CaptureFixture[str],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    gateway_run: list[subprocess.Popen[str]],
) -> None:
    monkeypatch.chdir(tmp_path)
    profile = Path("crane.toml")
    assert run(capsys, *init_args(profile, address="127.0.0.1:5020"))[0] == 0
    code, out, _ = run(capsys, "check", "--profile", "crane.toml")
    assert code == 0 and "to do before run" in out
    code, out, err = run(capsys, "erl", "solve", "--profile", "crane.toml", "--relation", "exact")
    assert code == 0, err
    assert "[erl] fitness itae" in out
    code, out, _ = run(capsys, "check", "--profile", "crane.toml")
    assert code == 0 and "ready to run" in out
    solved = load_profile(profile)
    assert solved.erl is not None and solved.erl.range == (1.0, 6.0)
    assert [p.name for p in tmp_path.iterdir()] == ["crane.toml"]

    with profile.open("a", encoding="utf-8") as handle:
        handle.write(SIMULATOR)
    sim = SimulatorProcess(profile, tmp_path / "recording.csv", modbus_port=0)
    sim.start()
    try:
        assert sim.modbus_port
        print(f"crane-sim serves crane.toml on 127.0.0.1:{sim.modbus_port}")
        point_at(profile, "modbus", sim.modbus_port)
        status = cli.main(["io", "check", "--profile", "crane.toml"])
        out = capsys.readouterr().out
        print(out)
        # every tag reads; the timing may not fit a loaded host's answers, which is what
        # the proposal, taken next, is for
        tally = re.search(r"io check: (\d+) of (\d+) tags read", out)
        assert tally is not None and tally[1] == tally[2], out
        misfits = "timing does not fit" in out or "timing refused" in out
        assert status == (2 if misfits else 0), out
        _take_proposal(profile, out)

        log_path = tmp_path / "gateway.log"
        log = log_path.open("w", encoding="utf-8")
        argv = ["run", "--profile", "crane.toml", "--api", "127.0.0.1:0"]
        process = subprocess.Popen(
            [sys.executable, "-m", "gateway.cli", *argv],
            stdout=subprocess.PIPE,
            stderr=log,  # a file, not a pipe: a full pipe would stall the gateway's logging
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        gateway_run.append(process)
        assert process.stdout is not None
        banner = process.stdout.readline()
        assert "API on " in banner, banner + (tmp_path / "gateway.log").read_text()
        url = banner.split("API on ")[1].split("/api/v1")[0]
        with httpx.Client(base_url=url, timeout=5) as api:
            _until(lambda: api.get("/api/v1/ready").status_code == 200, 20, "ready", log_path)

            def state() -> GatewayState:
                return GatewayState(api.get("/api/v1/state").json()["supervisor"]["state"])

            sim.operate("press_forward")
            _until(lambda: state() is GatewayState.CRUISING, 20, "cruising", log_path)
            time.sleep(2.0)
            sim.operate("release_forward")
            _until(lambda: state() is GatewayState.IDLE, 30, "at rest", log_path)
            assert api.get("/api/v1/ready").status_code == 200, "no fault on the way"
            metrics = api.get("/metrics").text
        count = next(
            float(line.rsplit(" ", 1)[1])
            for line in metrics.splitlines()
            if line.startswith("crane_link_request_seconds_count")
        )
        assert count > 100  # the cycle's requests, counted as they were answered
        process.send_signal(signal.SIGTERM)
        process.communicate(timeout=20)
        assert process.returncode == 143, (tmp_path / "gateway.log").read_text()
    finally:
        sim.close()
