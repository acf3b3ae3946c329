"""A real MQTT broker for the Sparkplug B tests, and a subscriber that records what it gets.

The broker is Debian's mosquitto (``.ci/run`` installs it where missing), started on a
free loopback port with a config of its own in the test's folder. It cannot say which port
a bind to port 0 took, so a port is picked by binding a socket to 0 and closing it, and
another is tried if mosquitto fails to bind it (another process took it meanwhile). The
subscriber is paho-mqtt, not the product's client (gmqtt): what it records is what the
broker delivered, decoded by ``tests.sparkplug_wire``.
"""

from __future__ import annotations

import asyncio
import getpass
import json
import shutil
import socket
import subprocess
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import paho.mqtt.client as paho

from tests.sparkplug_wire import WirePayload, decode_payload


def mosquitto_binary() -> str:
    found = shutil.which("mosquitto") or shutil.which("mosquitto", path="/usr/sbin:/usr/bin")
    assert found, "mosquitto is not installed (.ci/run installs Debian's)"
    return found


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def _accepts(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.5):
            return True
    except OSError:
        return False


class Mosquitto:
    """One broker process at a time on ``port`` (kept across ``stop`` / ``start``)."""

    def __init__(self, folder: Path, extra_config: str = "allow_anonymous true\n") -> None:
        """``extra_config``: the listener's further lines (TLS files, a password file)."""
        self.folder = folder
        self.extra_config = extra_config
        self.port = 0
        self.log = folder / "mosquitto.log"
        self._process: subprocess.Popen[bytes] | None = None
        self._started_once = False

    def start(self, timeout_s: float = 10.0) -> None:
        """Start it (on a new free port the first time, on the same one after) and wait
        until it accepts connections."""
        if self._started_once:  # a restart after an outage: the port the clients know
            if not self._try_start(timeout_s):
                raise AssertionError(f"mosquitto did not restart: {self._log_tail()}")
            return
        for _attempt in range(5):
            self.port = _free_port()
            if self._try_start(timeout_s):
                self._started_once = True
                return
        raise AssertionError(f"mosquitto did not start: {self._log_tail()}")

    def _log_tail(self) -> str:
        return self.log.read_text()[-2000:] if self.log.exists() else "(no log)"

    def _try_start(self, timeout_s: float) -> bool:
        config = self.folder / "mosquitto.conf"
        config.write_text(
            # started as root, mosquitto drops to user "mosquitto", which may not read the
            # test's folder (0700): it stays the user who runs the tests
            f"user {getpass.getuser()}\n"
            f"listener {self.port} 127.0.0.1\n"
            f"{self.extra_config}"
            "persistence false\n"
            f"log_dest file {self.log}\n"
            "log_type error\nlog_type warning\nlog_type notice\nlog_type information\n"
        )
        process = subprocess.Popen(
            [mosquitto_binary(), "-c", str(config)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if process.poll() is not None:
                return False  # a bind failure ends it at once
            if _accepts(self.port):
                self._process = process
                return True
            time.sleep(0.05)
        process.kill()
        process.wait()
        return False

    def stop(self) -> None:
        """SIGTERM, as a broker's restart or a power cycle of its host would."""
        process, self._process = self._process, None
        if process is not None:
            process.terminate()
            try:
                process.wait(10)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


@dataclass(frozen=True)
class Received:
    at: float  # time.monotonic() at arrival
    topic: str
    payload: bytes
    retain: bool

    @property
    def kind(self) -> str:
        """NBIRTH, DDATA, ... (STATE for a host's)."""
        parts = self.topic.split("/")
        return parts[1] if parts[1] == "STATE" else parts[2]

    @property
    def device(self) -> str | None:
        parts = self.topic.split("/")
        return parts[4] if len(parts) == 5 else None

    def decoded(self) -> WirePayload:
        return decode_payload(self.payload)


class Subscriber:
    """Everything on ``spBv1.0/#``, in the order the broker delivered it."""

    def __init__(
        self,
        port: int,
        client_id: str = "test-host",
        host_id: str | None = None,
        ca_file: Path | None = None,
        credentials: tuple[str, str] | None = None,
    ) -> None:
        """``host_id``: act as that primary host application, publishing its STATE online
        (retained, Sparkplug 3.0's JSON) after each connect, as host applications do."""
        self.port = port
        self.host_id = host_id
        self._lock = threading.Lock()
        self._received: list[Received] = []
        self._subscribed = threading.Event()
        self._client = paho.Client(client_id=client_id, clean_session=True)
        self._client.on_message = self._on_message
        self._client.on_connect = self._on_connect
        self._client.on_subscribe = self._on_subscribe
        self._client.reconnect_delay_set(min_delay=1, max_delay=2)
        if ca_file is not None:
            self._client.tls_set(ca_certs=str(ca_file))
        if credentials is not None:
            self._client.username_pw_set(*credentials)

    def start(self) -> Subscriber:
        self._client.connect("127.0.0.1", self.port, keepalive=30)
        self._client.loop_start()
        assert self._subscribed.wait(10), "the test subscriber did not subscribe"
        return self

    def stop(self) -> None:
        self._client.disconnect()
        self._client.loop_stop()

    def publish(self, topic: str, payload: bytes, retain: bool = False, qos: int = 1) -> None:
        self._client.publish(topic, payload, qos=qos, retain=retain).wait_for_publish(10)

    def _on_connect(self, client: paho.Client, *_args: object) -> None:
        client.subscribe("spBv1.0/#", qos=1)  # again after a reconnect (a broker restart)

    def _on_subscribe(self, client: paho.Client, *_args: object) -> None:
        if self.host_id is not None:  # subscribed first: the births it causes are seen
            online = json.dumps({"online": True, "timestamp": time.time_ns() // 1_000_000})
            client.publish(f"spBv1.0/STATE/{self.host_id}", online.encode(), qos=1, retain=True)
        self._subscribed.set()

    def _on_message(
        self, _client: paho.Client, _userdata: object, message: paho.MQTTMessage
    ) -> None:
        got = Received(time.monotonic(), message.topic, bytes(message.payload), message.retain)
        with self._lock:
            self._received.append(got)

    def received(self, kind: str | None = None, device: str | None = None) -> list[Received]:
        with self._lock:
            got = list(self._received)
        return [
            m
            for m in got
            if (kind is None or m.kind == kind) and (device is None or m.device == device)
        ]

    async def wait_for(
        self,
        kind: str,
        device: str | None = None,
        timeout_s: float = 20.0,
        after: int = 0,
        what: str = "",
    ) -> Received:
        """The first ``kind`` message (of ``device``) among those after the first ``after``
        received; AssertionError after ``timeout_s``. Asynchronous: the node under test
        runs on the same event loop."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            with self._lock:
                got = self._received[after:]
            for m in got:
                if m.kind == kind and (device is None or m.device == device):
                    return m
            await asyncio.sleep(0.02)
        kinds = [f"{m.kind}/{m.device}" for m in self.received()[-20:]]
        raise AssertionError(f"no {kind} of {device} within {timeout_s} s {what}: last {kinds}")

    def count(self) -> int:
        with self._lock:
            return len(self._received)
