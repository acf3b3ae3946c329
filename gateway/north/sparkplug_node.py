"""The site's Sparkplug B edge node: one MQTT session for the gateway, a device per crane.

Two tasks share the event loop of the REST API and never block it (every publish is a
write into the socket's buffer; a command is sent from a worker thread):

- the *sampler* reads each crane's record every ``period_s`` (``NorthCrane.snapshot``:
  shared memory, no cycle waits) and reports by exception (``ExceptionReport``): DDATA
  while a session is born, the buffer (``ReportBuffer``) while none is. A crane whose
  cycle process is not running gets a DDEATH, and a DBIRTH once its cycle is back; the
  other cranes' data go on as before.
- the *session* connects with NDEATH (carrying this session's bdSeq) as the MQTT will,
  waits for the primary host's STATE online where one is named, publishes NBIRTH and a
  DBIRTH per crane whose cycle runs, replays the buffer as historical DDATA in order, then
  serves NCMD Rebirth and DCMD Stop / Reset until the connection is lost (reconnecting
  with a doubling backoff, a new bdSeq each time) or the primary host goes offline.

Topics and payloads follow Sparkplug 3.0 (Eclipse Tahu's ``sparkplug_b.proto``, encoded
by pysparkplug): ``seq`` 0-255 on every NBIRTH/DBIRTH/DDATA/DDEATH of a session, NBIRTH
at 0; ``bdSeq`` 0-255, one more for each session the broker accepted (kept in
``buffer_dir`` across restarts).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import ssl
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gmqtt
from gmqtt.mqtt.constants import MQTTv311
from pydantic import BaseModel, ValidationError
from pysparkplug import DataType, DBirth, DCmd, DData, DDeath, Metric, NBirth, NCmd, NDeath

from gateway.atomic_file import atomic_write_text
from gateway.north.commands import NorthCommands
from gateway.north.crane_source import NorthCrane
from gateway.north.sparkplug_buffer import BufferedReport, ReportBuffer
from gateway.north.sparkplug_config import SparkplugConfig
from gateway.north.sparkplug_metrics import (
    RESET,
    STOP,
    ExceptionReport,
    MetricSpec,
    Value,
    crane_values,
    metric_specs,
)
from gateway.tokens import Identity, Role

log = logging.getLogger(__name__)

NAMESPACE = "spBv1.0"
BD_SEQ, REBIRTH, DROPPED = "bdSeq", "Node Control/Rebirth", "Buffer/Dropped"
# gmqtt (checked on 0.8.0) reconnects by itself, with the will it was built with; a
# Sparkplug session needs a new will (bdSeq) per CONNECT, so this node reconnects itself.
# gmqtt reconnects while its failed-attempt count (from 0) is at most reconnect_retries,
# -1 meaning without end: -2 allows none.
NO_LIBRARY_RECONNECT = -2
REPLAY_BATCH = 200  # records replayed between two turns of the event loop


class _OwnReconnects(logging.Filter):
    """gmqtt logs its declining to reconnect (NO_LIBRARY_RECONNECT, or after a refused
    CONNECT) as an error; here that is the intended path, and the node logs the loss, the
    broker's refusal and its own reconnect itself."""

    def filter(self, record: logging.LogRecord) -> bool:
        text = record.getMessage()
        return "max number of failed connection attempts" not in text and (
            "not reconnecting" not in text
        )


GMQTT_LOG = logging.getLogger("gateway.north.gmqtt")
GMQTT_LOG.addFilter(_OwnReconnects())


BD_SEQ_FILE = "sparkplug-bdseq"


def _read_bd_seq(path: Path | None) -> int:
    """The bdSeq an earlier process left for its next session (0: none, or unreadable)."""
    if path is None:
        return 0
    try:
        return int(path.read_text().strip()) % 256
    except (OSError, ValueError):
        return 0


def now_ms() -> int:
    """Sparkplug's time: ms since the Unix epoch, UTC."""
    return time.time_ns() // 1_000_000


class HostState(BaseModel):
    """A primary host application's STATE (Sparkplug 3.0: JSON, retained)."""

    online: bool
    timestamp: int


@dataclass
class Device:
    """One crane as a Sparkplug device: its metrics, what it last reported, its birth."""

    crane: NorthCrane
    specs: list[MetricSpec]
    report: ExceptionReport
    birth: DBirth | None = None  # the DBIRTH of this session, None while not born
    birth_pid: int | None = None  # the cycle process that DBIRTH was for
    alias: dict[str, int] = field(default_factory=dict)


class SparkplugNode:
    """The site's edge node (``start`` / ``stop``; off unless ``config.enabled``)."""

    def __init__(
        self,
        config: SparkplugConfig,
        cranes: Sequence[NorthCrane],
        commands: NorthCommands,
    ) -> None:
        """``commands``: the site's ``NorthCommands(actions, "mqtt", config.reset_enabled)``."""
        names = [crane.name for crane in cranes]
        if len(set(names)) != len(names):
            raise ValueError(f"two cranes of the site share a name: {names}")
        if commands.reset_enabled != config.reset_enabled:
            raise ValueError("the commands' reset_enabled is not the MQTT config's")
        self.config = config
        self._commands = commands
        self.devices: dict[str, Device] = {}
        for crane in cranes:
            specs = metric_specs(list(crane.service.running.axis_names))
            self.devices[crane.name] = Device(
                crane,
                specs,
                ExceptionReport(specs, config.deadbands),
                alias={spec.name: index for index, spec in enumerate(specs)},
            )
        self.buffer = ReportBuffer(config.buffer_dir, config.buffer_max_bytes)
        self.identity = Identity(f"mqtt:{config.host}", Role.OPERATOR)
        """Who a DCMD is from: the broker's ACL decides who may publish one, so every DCMD
        of the session counts as an operator's."""
        self._bd_seq_file = config.buffer_dir / BD_SEQ_FILE if config.buffer_dir else None
        self.bd_seq = _read_bd_seq(self._bd_seq_file)
        """The bdSeq of the next session (its CONNECT's will, its NBIRTH): kept in
        ``buffer_dir`` where there is one, so that a host can tell the NBIRTH of a restarted
        gateway from an old one (Sparkplug 3.0 persists it across restarts)."""
        self.sent: Counter[str] = Counter()
        """Messages published, by type (NBIRTH, DDATA, ...), their bytes (``*_bytes``), and
        the DDATA of them that replayed the buffer (``historical``)."""
        self._client: gmqtt.Client | None = None
        self._session_bd_seq = 0
        self._nbirth: NBirth | None = None
        self._seq = 0
        self._born = False
        self._host_online = asyncio.Event()
        self._host_timestamp = -1
        self._lost = asyncio.Event()
        self._tasks: list[asyncio.Task[None]] = []

    # -- lifecycle ----------------------------------------------------------------------------

    async def start(self) -> None:
        """Start the sampler and the session (returns at once: the broker may be away)."""
        if not self.config.enabled:
            log.info("sparkplug: not enabled")
            return
        self._tasks = [
            asyncio.create_task(self._sample_forever(), name="sparkplug-sampler"),
            asyncio.create_task(self._session_forever(), name="sparkplug-session"),
        ]

    async def stop(self) -> None:
        """End the session as Sparkplug asks of a deliberate end: NDEATH, then DISCONNECT
        (a clean DISCONNECT makes the broker drop the will)."""
        client = self._client
        if client is not None and client.is_connected:
            self._publish("NDEATH", self._topic("NDEATH"), self._ndeath(), qos=1)
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._tasks = []
        await self._drop_client()  # the session's own end did it, unless it never began

    @property
    def born(self) -> bool:
        """A session is up and its NBIRTH was published."""
        return self._born

    # -- the sampler --------------------------------------------------------------------------

    async def _sample_forever(self) -> None:
        while True:
            for device in self.devices.values():
                try:
                    self._sample(device)
                except Exception:  # one crane's bad record must not silence the others
                    log.exception("sparkplug: sampling %s", device.crane.name)
            await asyncio.sleep(self.config.period_s)

    def _sample(self, device: Device) -> None:
        snapshot = device.crane.snapshot()
        process = snapshot.process
        if not self._born:
            if process.running:
                changes = device.report.changes(crane_values(snapshot))
                if changes:
                    stamp = now_ms()
                    report = BufferedReport(
                        device=device.crane.name, timestamp_ms=stamp, values=changes
                    )
                    self.buffer.append(report)
            return
        if device.birth is not None and (not process.running or process.pid != device.birth_pid):
            # its cycle died (and may already run again, faster than a period: a new pid)
            self._ddeath(device)
        if not process.running:
            return
        values = crane_values(snapshot)
        if device.birth is None:
            self._dbirth(device, values, process.pid)
            return
        changes = device.report.changes(values)
        if changes:
            stamp = now_ms()
            metrics = self._data_metrics(device, changes, stamp, historical=False)
            self._publish_device("DDATA", device, DData(stamp, self._next_seq(), metrics).encode())

    # -- the session --------------------------------------------------------------------------

    async def _session_forever(self) -> None:
        backoff = self.config.reconnect_min_s
        while True:
            try:
                await self._connect()
            except (OSError, TimeoutError, gmqtt.MQTTConnectError, ValueError) as error:
                # no broker, a refusal (credentials), TLS, a missing password file
                self._no_session(error or type(error).__name__, backoff)
            except Exception:  # whatever else: the node keeps trying, loudly
                log.exception("sparkplug: connecting failed")
                self._no_session("see the traceback", backoff)
            else:
                backoff = self.config.reconnect_min_s
                try:
                    await self._serve()
                except Exception:
                    log.exception("sparkplug: the session failed")
                finally:
                    self._unborn()
                    await self._drop_client()
                continue
            await self._drop_client()
            await asyncio.sleep(backoff)
            backoff = min(backoff * 2, self.config.reconnect_max_s)

    def _no_session(self, why: object, backoff: float) -> None:
        config = self.config
        log.warning(
            "sparkplug: no session with %s:%d (%s); again in %.1f s",
            config.host,
            config.port,
            why,
            backoff,
        )

    async def _connect(self) -> None:
        config = self.config
        bd_seq = self.bd_seq
        will = gmqtt.Message(self._topic("NDEATH"), self._ndeath(bd_seq), qos=1)
        client = gmqtt.Client(
            f"{config.group_id}.{config.edge_node_id}",
            clean_session=True,
            will_message=will,
            logger=GMQTT_LOG,
        )
        client.reconnect_retries = NO_LIBRARY_RECONNECT
        if config.username is not None:
            client.set_auth_credentials(config.username, config.password())
        client.on_message = self._on_message
        client.on_disconnect = self._on_disconnect
        self._lost.clear()
        self._client = client
        self._session_bd_seq = bd_seq
        await asyncio.wait_for(
            client.connect(
                config.host,
                config.port,
                ssl=self._tls() or False,
                keepalive=config.keepalive_s,
                version=MQTTv311,
            ),
            config.connect_timeout_s,
        )
        # counted once the broker took the CONNECT: an attempt that found no broker sent
        # none, and the host sees consecutive bdSeqs, one NBIRTH / NDEATH pair each
        self.bd_seq = (bd_seq + 1) % 256
        if self._bd_seq_file is not None:
            atomic_write_text(self._bd_seq_file, f"{self.bd_seq}\n")
        log.info("sparkplug: connected to %s:%d (bdSeq %d)", config.host, config.port, bd_seq)

    async def _serve(self) -> None:
        """One session: births once the primary host is online, then until it is lost."""
        client = self._client
        assert client is not None
        client.subscribe(self._topic("NCMD"), qos=0)
        client.subscribe(f"{NAMESPACE}/{self.config.group_id}/DCMD/{self.config.edge_node_id}/+")
        host = self.config.primary_host_id
        if host is not None:
            self._host_online.clear()
            client.subscribe(f"{NAMESPACE}/STATE/{host}", qos=1)
            await self._until_lost_or(self._host_online.wait())
            if self._lost.is_set():
                return
        self._births()
        await self._replay()
        await self._lost.wait()
        log.warning("sparkplug: session lost (bdSeq %d)", self._session_bd_seq)

    async def _until_lost_or(self, awaitable: Any) -> None:
        waiting = asyncio.ensure_future(awaitable)
        lost = asyncio.ensure_future(self._lost.wait())
        try:
            await asyncio.wait({waiting, lost}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            waiting.cancel()
            lost.cancel()

    async def _drop_client(self) -> None:
        client, self._client = self._client, None
        if client is not None:
            with contextlib.suppress(Exception):
                await client.disconnect()

    def _on_disconnect(self, _client: gmqtt.Client, _packet: Any, _exc: Any = None) -> None:
        self._unborn()
        self._lost.set()

    def _unborn(self) -> None:
        self._born = False
        for device in self.devices.values():
            device.birth = None

    def _tls(self) -> ssl.SSLContext | None:
        tls = self.config.tls
        if tls is None:
            return None
        context = ssl.create_default_context(
            cafile=str(tls.ca_file) if tls.ca_file is not None else None
        )
        if tls.cert_file is not None and tls.key_file is not None:
            context.load_cert_chain(str(tls.cert_file), str(tls.key_file))
        return context

    # -- births, deaths, data -----------------------------------------------------------------

    def _births(self) -> None:
        """NBIRTH (seq 0) and a DBIRTH for each crane whose cycle runs (the sampler gives
        the others theirs once their cycle is back)."""
        self._seq = 0
        stamp = now_ms()
        metrics = (
            Metric(stamp, BD_SEQ, DataType.INT64, value=self._session_bd_seq),
            Metric(stamp, REBIRTH, DataType.BOOLEAN, value=False),
            Metric(stamp, DROPPED, DataType.INT64, value=self.buffer.dropped),
        )
        self._nbirth = NBirth(stamp, self._next_seq(), metrics)
        self._publish("NBIRTH", self._topic("NBIRTH"), self._nbirth.encode())
        self._born = True
        for device in self.devices.values():
            device.birth = None
            snapshot = device.crane.snapshot()
            if snapshot.process.running:
                self._dbirth(device, crane_values(snapshot), snapshot.process.pid)

    def _dbirth(self, device: Device, values: dict[str, Value], pid: int | None) -> None:
        stamp = now_ms()
        metrics = tuple(
            self._metric(spec.name, spec.datatype, values.get(spec.name), stamp, alias=index)
            for index, spec in enumerate(device.specs)
        )
        birth = DBirth(stamp, self._next_seq(), metrics)
        self._publish_device("DBIRTH", device, birth.encode())
        device.birth, device.birth_pid = birth, pid
        device.report.born(values)

    def _ddeath(self, device: Device) -> None:
        self._publish_device("DDEATH", device, DDeath(now_ms(), self._next_seq()).encode())
        device.birth = None
        log.warning("sparkplug: %s has no running cycle: DDEATH", device.crane.name)

    async def _replay(self) -> None:
        """The buffer, oldest first, as historical DDATA of the devices born now (records of
        a crane not born in this session, its cycle down, are dropped and counted), then
        emptied. It yields to the event loop every REPLAY_BATCH records: an outage's buffer
        can hold 100 000 of them. A session lost during the replay leaves the buffer whole
        for the next one (the host may then get part of it twice, marked historical)."""
        replayed = 0
        for record in self.buffer.records():
            if not self._born:
                log.warning("sparkplug: session lost during the replay, %d sent", replayed)
                return
            device = self.devices.get(record.device)
            if device is None or device.birth is None:
                self.buffer.dropped += 1
                continue
            metrics = self._data_metrics(device, record.values, record.timestamp_ms, True)
            payload = DData(now_ms(), self._next_seq(), metrics).encode()
            self._publish_device("DDATA", device, payload)
            self.sent["historical"] += 1
            replayed += 1
            if replayed % REPLAY_BATCH == 0:
                await asyncio.sleep(0)
        if replayed:
            log.info("sparkplug: %d buffered reports replayed as historical", replayed)
        self.buffer.clear()

    def _data_metrics(
        self, device: Device, values: dict[str, Value], stamp: int, historical: bool
    ) -> tuple[Metric, ...]:
        kinds = {spec.name: spec.datatype for spec in device.specs}
        return tuple(
            self._metric(None, kinds[name], value, stamp, device.alias[name], historical)
            for name, value in values.items()
        )

    @staticmethod
    def _metric(
        name: str | None,
        datatype: DataType,
        value: Value,
        stamp: int,
        alias: int,
        historical: bool = False,
    ) -> Metric:
        if value is None:
            return Metric(
                stamp, name, datatype, alias=alias, is_null=True, is_historical=historical
            )
        return Metric(stamp, name, datatype, value=value, alias=alias, is_historical=historical)

    def _ndeath(self, bd_seq: int | None = None) -> bytes:
        seq = self._session_bd_seq if bd_seq is None else bd_seq
        return NDeath(now_ms(), Metric(None, BD_SEQ, DataType.INT64, value=seq)).encode()

    def _next_seq(self) -> int:
        seq = self._seq
        self._seq = (seq + 1) % 256
        return seq

    def _topic(self, kind: str, device: str | None = None) -> str:
        base = f"{NAMESPACE}/{self.config.group_id}/{kind}/{self.config.edge_node_id}"
        return base if device is None else f"{base}/{device}"

    def _publish_device(self, kind: str, device: Device, payload: bytes) -> None:
        self._publish(kind, self._topic(kind, device.crane.name), payload)

    def _publish(self, kind: str, topic: str, payload: bytes, qos: int = 0) -> None:
        client = self._client
        if client is None:
            return
        client.publish(topic, payload, qos=qos)
        self.sent[kind] += 1
        self.sent[f"{kind}_bytes"] += len(payload)

    # -- what the host sends ------------------------------------------------------------------

    def _on_message(
        self, _client: gmqtt.Client, topic: str, payload: bytes, _qos: int, _props: Any
    ) -> int:
        parts = topic.split("/")
        try:
            if parts[1] == "STATE":
                self._on_state(payload)
            elif parts[2] == "NCMD":
                self._on_ncmd(payload)
            elif parts[2] == "DCMD" and len(parts) == 5:
                self._on_dcmd(parts[4], payload)
        except (ValueError, KeyError, ValidationError) as error:  # a host's bad message
            log.warning("sparkplug: %s: not understood (%s)", topic, error)
        return 0

    def _on_state(self, payload: bytes) -> None:
        state = HostState.model_validate_json(payload)
        if state.timestamp < self._host_timestamp:  # an older STATE than one seen (3.0)
            return
        self._host_timestamp = state.timestamp
        if state.online:
            self._host_online.set()
            return
        self._host_online.clear()
        if self._born:  # Sparkplug 3.0: the primary host offline ends the session
            log.warning("sparkplug: primary host %s offline: NDEATH", self.config.primary_host_id)
            self._publish("NDEATH", self._topic("NDEATH"), self._ndeath(), qos=1)
            self._unborn()
            self._lost.set()

    def _on_ncmd(self, payload: bytes) -> None:
        command = NCmd.decode(payload, birth=self._nbirth)
        for metric in command.metrics:
            if metric.name == REBIRTH and metric.value is True and self._born:
                log.info("sparkplug: rebirth asked for")
                self._births()
            else:
                log.warning("sparkplug: NCMD %s=%r refused", metric.name, metric.value)

    def _on_dcmd(self, name: str, payload: bytes) -> None:
        device = self.devices.get(name)
        if device is None:
            log.warning("sparkplug: DCMD for %s, no such crane", name)
            return
        command = DCmd.decode(payload, birth=device.birth)
        for metric in command.metrics:
            if metric.name in (STOP, RESET) and metric.value is True:
                asyncio.get_running_loop().run_in_executor(
                    None, self._command, device.crane, metric.name
                )
            else:
                log.warning("sparkplug: DCMD %s: %s=%r refused", name, metric.name, metric.value)

    def _command(self, crane: NorthCrane, name: str | None) -> None:
        """In a worker thread: the audit log's file writes and the cycle's pipe stay off the
        event loop."""
        try:
            if name == STOP:
                outcome = self._commands.stop(crane, self.identity)
            else:
                outcome = self._commands.reset(crane, self.identity)
        except Exception:  # the audit log's disk, say: the session goes on
            log.exception("sparkplug: %s %s failed", crane.name, name)
            return
        if outcome.sent:
            log.info("sparkplug: %s %s sent", crane.name, outcome.command)
        else:
            log.warning("sparkplug: %s %s refused: %s", crane.name, outcome.command, outcome.reason)
