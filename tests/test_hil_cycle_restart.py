"""Hardware-in-the-loop: the cycle process killed mid-move, against crane-sim.

The crane is made safe by the PLC (its watchdog stops the drive once the gateway's
heartbeat stops), the gateway starts a new cycle process that holds the crane at rest
with CYCLE_RESTARTED latched, and a reset and a fresh press move it again. The REST API,
served by uvicorn in this process as `crane-gateway run` serves it, answers /state all
along: a client polls it from its own thread and every answer is kept.
"""

from __future__ import annotations

import asyncio
import os
import signal
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest

from gateway.api.app import create_app
from gateway.api.server import ApiServer
from gateway.codes import FaultCode, GatewayState
from gateway.demo.runner import DemoRig
from tests.api_support import AUTH, TOKEN
from tests.hil_support import idle, press_until_cruising, state, wait_until
from tests.host_faults import rerun_after_host_stalls

pytestmark = [pytest.mark.hil]

POLL_S = 0.02


@dataclass
class StatePoller:
    """GET /api/v1/state every POLL_S from a thread of its own, until stopped."""

    url: str
    answers: list[tuple[float, int, dict]] = field(default_factory=list)  # (latency, code, body)
    errors: list[str] = field(default_factory=list)
    _stop: threading.Event = field(default_factory=threading.Event)

    def run(self) -> None:
        with httpx.Client(base_url=self.url, timeout=2.0) as client:
            while not self._stop.wait(POLL_S):
                sent = time.monotonic()
                try:
                    response = client.get("/api/v1/state")
                except httpx.HTTPError as error:
                    self.errors.append(f"{type(error).__name__}: {error}")
                    continue
                self.answers.append(
                    (time.monotonic() - sent, response.status_code, response.json())
                )

    def stop(self) -> None:
        self._stop.set()


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[tuple[DemoRig, str]]:
    with DemoRig("modbus", tmp_path) as rig:
        server = ApiServer(create_app(rig.service, TOKEN, tmp_path), "127.0.0.1", 0)
        serving = threading.Thread(target=asyncio.run, args=(server.serve(),), daemon=True)
        serving.start()
        try:
            wait_until(lambda: server.server.started, 10, "uvicorn to start")
            yield rig, server.url
        finally:
            server.request_exit()
            serving.join(10)


@rerun_after_host_stalls
def test_killed_cycle_mid_move_the_plc_stops_the_crane_and_a_new_cycle_needs_reset_and_press(
    rig: tuple[DemoRig, str],
) -> None:
    rig_, url = rig
    sim, service = rig_.sim, rig_.service
    poller = StatePoller(url)
    polling = threading.Thread(target=poller.run, daemon=True)
    polling.start()
    try:
        press_until_cruising(rig_)
        assert sim.state()["inputs"]["trolley_speed_mps"] > 0.1
        pid = service.snapshot().process.pid
        assert pid is not None
        os.kill(pid, signal.SIGKILL)

        # The PLC's watchdog sees the heartbeat stop and stops the drive with its ramp.
        wait_until(lambda: sim.state()["watchdog_tripped"], 3, "the PLC's watchdog to trip")
        wait_until(lambda: sim.state()["inputs"]["trolley_speed_mps"] == 0.0, 5, "stopped")

        # A new cycle process, at rest, with the restart latched.
        wait_until(lambda: service.snapshot().process.running, 30, "a new cycle process")
        snapshot = service.snapshot()
        assert snapshot.process.pid != pid and snapshot.process.restarts == 1
        wait_until(lambda: service.snapshot().link.state == "connected", 10, "link up")
        time.sleep(0.5)  # the forward button is still held: nothing may start
        status = service.snapshot().supervisor
        assert status.state is GatewayState.FAULT and status.fault is FaultCode.CYCLE_RESTARTED
        assert status.setpoint_mps == 0.0 and status.direction == 0
        assert sim.state()["inputs"]["trolley_speed_mps"] == 0.0
        assert not sim.state()["outputs"]["run"]

        # An operator releases, resets (over REST), and presses afresh: the crane moves.
        sim.operate("release_forward")
        with httpx.Client(base_url=url, timeout=5) as client:
            assert client.post("/api/v1/reset", headers=AUTH).status_code == 202
        wait_until(lambda: idle(rig_), 10, "idle after the reset")
        assert not sim.state()["watchdog_tripped"]  # the reset pulse cleared the PLC's trip
        press_until_cruising(rig_)
        sim.operate("release_forward")
        wait_until(lambda: idle(rig_), 15, "at rest")
    finally:
        poller.stop()
        polling.join(5)
        sim.operate("release_forward")

    # /state answered all along: before, while no cycle process ran, and after.
    assert not poller.errors, poller.errors[:3]
    assert {code for _latency, code, _body in poller.answers} == {200}
    down = [body for _l, _c, body in poller.answers if not body["process"]["running"]]
    assert down, "no answer came while the cycle process was being replaced"
    assert all(body["supervisor"]["fault"] == FaultCode.CYCLE_RESTARTED for body in down)
    assert state(rig_) is GatewayState.IDLE
