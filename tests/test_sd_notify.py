"""`crane-gateway run` under a systemd-like supervisor, against the soft-PLC, in one run.

A real unix datagram socket of this test is the ``NOTIFY_SOCKET`` and ``WATCHDOG_USEC``
asks for a ping every 0.5 s. The gateway runs from a read-only profile with a state
directory given by the environment (``CRANE_GATEWAY_STATE_DIR``). The run shows:

- READY=1 arrives once, and by then the API answers and the cycle runs;
- WATCHDOG=1 keeps arriving, also after the PLC is gone, when readiness turns 503 with the
  link and the latched fault as reasons (a restart must not clear that fault);
- the pings stop once the cycle is dead (its process stopped with SIGSTOP: no cycles);
- a config change is saved in the state directory's working copy, the profile untouched;
- SIGTERM: STOPPING=1 and exit status 143.
"""

from __future__ import annotations

import asyncio
import itertools
import os
import signal
import socket
import stat
import sys
import threading
import time
from collections.abc import Awaitable, Callable
from pathlib import Path

import httpx
import pytest

from gateway.cli_commands.run_command import TOKEN_FILE_ENV
from gateway.state_dir import WORKING_PROFILE
from tests.api_support import AUTH, TOKEN, SoftPlcProcess, profile_copy

pytestmark = [pytest.mark.hil]

WATCHDOG_USEC = 1_000_000  # systemd's WatchdogSec=1: the gateway pings every 0.5 s
DEADLINE_S = WATCHDOG_USEC / 1e6  # a longer gap and systemd would kill the unit


class NotifySocket:
    """The systemd end: every datagram with the time it arrived."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._socket.bind(str(path))
        self._socket.settimeout(0.1)
        self.messages: list[tuple[float, str]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._receive, daemon=True)
        self._thread.start()

    def _receive(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._socket.recv(4096)
            except TimeoutError:
                continue
            self.messages.append((time.monotonic(), data.decode()))

    def times(self, key: str) -> list[float]:
        return [t for t, text in self.messages if key in text.splitlines()]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self._socket.close()


async def _until(condition: Callable[[], Awaitable[bool]], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not await condition():
        assert time.monotonic() < deadline, f"waiting for {what}"
        await asyncio.sleep(0.05)


@pytest.mark.timeout(300)
async def test_ready_watchdog_readiness_state_dir_and_sigterm(tmp_path: Path) -> None:
    plc = SoftPlcProcess()
    plc.start()
    seed_dir = tmp_path / "profiles"
    seed_dir.mkdir()
    seed = profile_copy(seed_dir, plc.port)
    seed_bytes = seed.read_bytes()
    seed.chmod(0o444)
    seed_dir.chmod(0o555)
    state_dir = tmp_path / "state"
    token_file = tmp_path / "token"
    token_file.write_text(TOKEN, encoding="utf-8")
    notify = NotifySocket(tmp_path / "notify")
    env = {k: v for k, v in os.environ.items() if not k.startswith("CRANE_GATEWAY_")}
    env |= {
        "NOTIFY_SOCKET": str(notify.path),
        "WATCHDOG_USEC": str(WATCHDOG_USEC),
        "CRANE_GATEWAY_STATE_DIR": str(state_dir),
        TOKEN_FILE_ENV: str(token_file),
    }
    process = await asyncio.create_subprocess_exec(
        *(sys.executable, "-m", "gateway.cli", "run", "--profile", str(seed)),
        *("--api", "127.0.0.1:0"),
        env=env,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
    )
    assert process.stdout is not None
    try:
        banner = (await asyncio.wait_for(process.stdout.readline(), 120)).decode()
        assert str(state_dir / WORKING_PROFILE) in banner, banner
        url = banner.split("API on ")[1].split("/api/v1")[0]
        async with httpx.AsyncClient(base_url=url, timeout=10) as client:
            await _until(lambda: _has(notify, "READY=1"), 60, "READY=1")
            # READY=1 came after the API listened and the cycle ran: both hold at once.
            health = await client.get("/api/v1/health")
            assert health.status_code == 200 and health.json()["cycle_alive"], health.text

            async def ready() -> bool:
                return (await client.get("/api/v1/ready")).status_code == 200

            await _until(ready, 30, "the gateway to be ready (link up, no fault)")
            put = await client.put("/api/v1/config/shaping", json={"method": "none"}, headers=AUTH)
            assert put.status_code == 200, put.text
            await asyncio.sleep(2.0)
            pings = notify.times("WATCHDOG=1")
            gaps = [b - a for a, b in itertools.pairwise(pings)]
            assert len(pings) >= 4 and max(gaps[-3:]) < DEADLINE_S, gaps

            plc.stop()  # the PLC is gone: the link is lost and LINK_LOST latches

            async def not_ready() -> bool:
                answer = await client.get("/api/v1/ready")
                return answer.status_code == 503 and "PLC link" in str(answer.json())

            await _until(not_ready, 15, "readiness to turn 503 with the link down")
            body = (await client.get("/api/v1/ready")).json()
            reasons = " | ".join(body["reasons"])
            # Either fault is the PLC being gone: a soft-PLC that stops its scan before it
            # closes its server leaves the heartbeat stale (2) before the link drops (1).
            latched = "fault 1 latched" in reasons or "fault 2 latched" in reasons
            assert "PLC link" in reasons and latched, body
            assert (await client.get("/api/v1/health")).status_code == 200, "still alive"
            before = len(notify.times("WATCHDOG=1"))
            await asyncio.sleep(2.0)
            assert len(notify.times("WATCHDOG=1")) >= before + 3, "pings go on while faulted"

            cycle_pid = (await client.get("/api/v1/state")).json()["process"]["pid"]
            os.kill(cycle_pid, signal.SIGSTOP)  # no more cycles: the cycle is dead to all
            stopped_at = time.monotonic()
            try:
                await asyncio.sleep(3.0)
                after = [t - stopped_at for t in notify.times("WATCHDOG=1") if t > stopped_at]
                # The last cycle ran just before the stop; liveness gives up 0.5 s later
                # and the pinger notices at its next tick (0.5 s): after a margin for this
                # loaded host, silence (systemd would kill the unit 1 s after the last).
                assert not [t for t in after if t > 1.5], f"pings after the stop at {after}"
                assert (await client.get("/api/v1/health")).status_code == 503
            finally:
                os.kill(cycle_pid, signal.SIGCONT)
        process.send_signal(signal.SIGTERM)
        _out, err = await asyncio.wait_for(process.communicate(), 60)
    finally:
        if process.returncode is None:
            process.kill()
            await process.wait()
        notify.close()
        plc.stop()
        seed_dir.chmod(0o755)
    assert process.returncode == 143, err.decode()
    assert notify.times("STOPPING=1"), notify.messages
    assert len(notify.times("READY=1")) == 1
    working = state_dir / WORKING_PROFILE
    assert 'method = "none"' in working.read_text(encoding="utf-8")
    assert seed.read_bytes() == seed_bytes and stat.S_IMODE(seed.stat().st_mode) == 0o444
    pings = notify.times("WATCHDOG=1")
    gaps = sorted(b - a for a, b in itertools.pairwise(pings) if b - a < 1.0)
    print(
        f"\nwatchdog: {len(pings)} pings, interval median {gaps[len(gaps) // 2] * 1e3:.0f} ms, "
        f"max {gaps[-1] * 1e3:.0f} ms (asked 500 ms)"
    )


async def _has(notify: NotifySocket, key: str) -> bool:
    return bool(notify.times(key))
