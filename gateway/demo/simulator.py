"""The soft-PLC as a separate process, driven through its operator API.

The demo and the hardware-in-the-loop tests run `crane-sim` in its own process, so that it
has its own interpreter (no shared GIL with the gateway's cycle), talks to the gateway
only over real loopback sockets, and can be killed mid-move like a PLC losing power.

Where the OS permits, it also runs at SCHED_FIFO (``PLC_FIFO_PRIORITY``, below the
gateway cycle's own): a PLC answers on time however busy its host is. At normal
priority, on a loaded 2-core host, the soft-PLC answered later than the cycle's 15 ms
request timeout often enough for the cycle, which runs at SCHED_FIFO itself, to report
the PLC link lost.
"""

from __future__ import annotations

import contextlib
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import IO
from urllib.parse import urlsplit

import httpx

LOOPBACK = "127.0.0.1"
PLC_FIFO_PRIORITY = 10  # below the gateway cycle's 20 (RealtimeConfig.fifo_priority)
# What crane-sim prints once each listener is bound (sim_plant/cli.py).
_ANNOUNCED = {
    "modbus": re.compile(r"^crane-sim: Modbus TCP on \S+:(\d+)$"),
    "opcua": re.compile(r"^crane-sim: OPC UA on (opc\.tcp://\S+)$"),
    "api": re.compile(r"^crane-sim: operator API on http://\S+:(\d+)/docs$"),
}


class _Announcements:
    """crane-sim's stdout, copied line by line to its log (if any), and the ports it bound."""

    def __init__(self, stdout: IO[bytes], log: Path | None) -> None:
        self.ports: dict[str, int] = {}
        self.last_line = ""  # its error message, when it exits
        self._changed = threading.Condition()
        self._thread = threading.Thread(
            target=self._read, args=(stdout, log), name="crane-sim stdout", daemon=True
        )
        self._thread.start()

    def _read(self, stdout: IO[bytes], log: Path | None) -> None:
        with contextlib.ExitStack() as files:
            copy = files.enter_context(log.open("ab")) if log is not None else None
            for raw in stdout:
                if copy is not None:
                    copy.write(raw)
                    copy.flush()
                self._note(raw.decode("utf-8", errors="replace").strip())

    def _note(self, line: str) -> None:
        if line:
            self.last_line = line
        for what, pattern in _ANNOUNCED.items():
            match = pattern.match(line)
            if match is not None:
                text = match.group(1)
                port = urlsplit(text).port if what == "opcua" else int(text)
                with self._changed:
                    self.ports[what] = int(port or 0)
                    self._changed.notify_all()

    def join(self, timeout_s: float) -> None:
        """Until the output has ended (the process exited) or ``timeout_s``."""
        self._thread.join(timeout_s)

    def wait(self, what: set[str], timeout_s: float) -> bool:
        """Whether every listener in ``what`` was announced within ``timeout_s``."""
        with self._changed:
            return self._changed.wait_for(lambda: what <= self.ports.keys(), timeout_s)


class SimulatorProcess:
    """`crane-sim` serving Modbus and/or OPC UA, its operator API and a CSV recording.

    Each port is the one asked for, or (0) the one crane-sim bound: known once ``start``
    returns."""

    def __init__(
        self,
        profile: Path,
        record: Path,
        modbus_port: int | None = None,
        opcua_port: int | None = None,
        api_port: int | None = None,
        log: Path | None = None,
        maps_from: Path | None = None,
        scenario: Path | None = None,
    ) -> None:
        self.profile = profile
        self.record = record
        self.modbus_port = modbus_port
        self.opcua_port = opcua_port
        self.api_port = api_port or 0
        self.log = log
        self.maps_from = maps_from
        self.scenario = scenario
        self.process: subprocess.Popen[bytes] | None = None
        self._announced: _Announcements | None = None
        self._client = httpx.Client(timeout=2.0)

    def command_line(self) -> list[str]:
        argv = [sys.executable, "-m", "sim_plant.cli", "--profile", str(self.profile)]
        argv += ["--api", f"{LOOPBACK}:{self.api_port}", "--record", str(self.record)]
        if self.modbus_port is not None:
            argv += ["--modbus", f"{LOOPBACK}:{self.modbus_port}"]
        if self.opcua_port is not None:
            argv += ["--opcua", f"opc.tcp://{LOOPBACK}:{self.opcua_port}/crane"]
        if self.maps_from is not None:
            argv += ["--maps-from", str(self.maps_from)]
        if self.scenario is not None:
            argv += ["--scenario", str(self.scenario)]
        return argv

    def start(self, timeout_s: float = 20.0) -> None:
        self.process = subprocess.Popen(
            self.command_line(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT
        )
        assert self.process.stdout is not None
        announced = self._announced = _Announcements(self.process.stdout, self.log)
        # Set before it starts any thread (those inherit it); without the right: as it is.
        with contextlib.suppress(OSError, AttributeError):
            priority = os.sched_param(PLC_FIFO_PRIORITY)
            os.sched_setscheduler(self.process.pid, os.SCHED_FIFO, priority)
        listeners = {"api"} | {
            what
            for what, port in (("modbus", self.modbus_port), ("opcua", self.opcua_port))
            if port is not None
        }
        deadline = time.monotonic() + timeout_s
        while not announced.wait(listeners, 0.05):
            if self.process.poll() is not None or time.monotonic() > deadline:
                break
        self.modbus_port = announced.ports.get("modbus", self.modbus_port)
        self.opcua_port = announced.ports.get("opcua", self.opcua_port)
        self.api_port = announced.ports.get("api", self.api_port)
        self._client.base_url = httpx.URL(f"http://{LOOPBACK}:{self.api_port}")
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(
                    f"crane-sim exited with status {self.process.returncode}{self._last_words()}"
                )
            try:
                self._client.get("/api/v1/state").raise_for_status()
                return
            except httpx.HTTPError:
                time.sleep(0.05)
        self.kill()
        raise RuntimeError(f"crane-sim did not answer on port {self.api_port} in {timeout_s} s")

    def _last_words(self) -> str:
        """The last line crane-sim wrote (its error message), once its stdout has ended."""
        announced = self._announced
        if announced is None:
            return ""
        announced.join(1.0)
        return f": {announced.last_line}" if announced.last_line else ""

    def operate(self, do: str, **fields: float) -> dict:
        response = self._client.post("/api/v1/operator", json={"do": do, **fields})
        response.raise_for_status()
        return response.json()

    def change_payload(self, payload_id: int) -> dict:
        """Hang another payload on the hook; it waits (202) until the crane is at rest."""
        response = self._client.put("/api/v1/payload", json={"id": payload_id})
        response.raise_for_status()
        return response.json()

    def state(self) -> dict:
        response = self._client.get("/api/v1/state")
        response.raise_for_status()
        return response.json()

    def kill(self) -> None:
        """Power cut: SIGKILL, no goodbye on the sockets."""
        if self.process is not None and self.process.poll() is None:
            self.process.kill()
            self.process.wait(5)

    def stop(self) -> None:
        """Orderly end (SIGTERM): the recording is flushed and closed."""
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(10)
            except subprocess.TimeoutExpired:
                self.kill()

    def close(self) -> None:
        self.stop()
        self._client.close()

    def __enter__(self) -> SimulatorProcess:
        self.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
