"""Read an OPC UA node map tag by tag, never writing: ``io check`` over OPC UA.

The link (``gateway.plc.opcua_link``) refuses a connection whose first bad node it finds,
which is right for control and hides the rest from commissioning. Here one Read asks every
mapped node for its value and its data type, and each node's own status code is its
answer: "BadNodeIdUnknown" names the node that is not there, a data type other than the
map's is named as well. Values decode through the link's codec (``opcua_codec``).

Policy None only (a loopback or isolated endpoint, as ``OpcUaMap`` admits it): a secure
policy needs the link's certificate handling, and is refused here with a line saying so.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Sequence

from asyncua import Client, ua

from gateway.plc.maps import NodeEntry, OpcUaMap
from gateway.plc.opcua_codec import VARIANT_TYPES, entry_node_id, from_variant, namespaces_of
from gateway.plc.tag_list import Tag, opcua_tags
from gateway.plc.tag_reader import PlcAnswer, TagReading
from gateway.plc.timing import LatencySummary

OPCUA_REQUESTS = 2  # a cycle's requests: one Read of every input, one Write of every output
_TYPE_NAMES: dict[int, str] = {variant.value: name for name, variant in VARIANT_TYPES.items()}


def _type_name(node: object) -> str:
    """A DataType NodeId in words: "Int16" for a built-in type, else the NodeId."""
    if isinstance(node, ua.NodeId) and node.NamespaceIndex == 0:
        identifier = node.Identifier
        if isinstance(identifier, int):
            if identifier in _TYPE_NAMES:
                return _TYPE_NAMES[identifier]
            with contextlib.suppress(ValueError):
                return ua.VariantType(identifier).name
    return str(node)


def _params(nodes: Sequence[ua.NodeId], attribute: ua.AttributeIds) -> ua.ReadParameters:
    params = ua.ReadParameters()
    params.NodesToRead = [ua.ReadValueId(NodeId=node, AttributeId=attribute) for node in nodes]
    params.TimestampsToReturn = ua.TimestampsToReturn.Neither
    return params


class OpcUaTagReader:
    """One anonymous session that reads tags and nothing else."""

    def __init__(self, opcua_map: OpcUaMap, timeout_s: float) -> None:
        self._map = opcua_map
        self._timeout = timeout_s
        self._client: Client | None = None
        entries = (*opcua_map.inputs, *opcua_map.outputs, *opcua_map.sensors)
        self._entries: dict[tuple[str, str], NodeEntry] = {
            (tag.direction, tag.signal): entry
            for tag, entry in zip(opcua_tags(opcua_map), entries, strict=True)
        }
        self._namespaces: dict[str, int] = {}

    async def __aenter__(self) -> OpcUaTagReader:
        if self._map.security.secure:
            raise ConnectionError(
                f"io reads OPC UA over security policy None only; this map uses "
                f"{self._map.security.policy}"
            )
        client = Client(self._map.endpoint, timeout=self._timeout)
        try:
            async with asyncio.timeout(max(2.0, 2 * self._timeout)):
                await client.connect()
                for uri in sorted(namespaces_of(self._map)):
                    with contextlib.suppress(ValueError):  # its tags are named as failed
                        self._namespaces[uri] = await client.get_namespace_index(uri)
        except (TimeoutError, OSError) as error:
            client.disconnect_socket()
            raise ConnectionError(
                f"no OPC UA session at {self._map.endpoint} ({error or 'no answer in time'})"
            ) from None
        self._client = client
        return self

    async def __aexit__(self, *_: object) -> None:
        if self._client is not None:
            try:
                async with asyncio.timeout(2.0):
                    await self._client.disconnect()
            except Exception:  # the session may be gone already: nothing left to close
                self._client.disconnect_socket()

    def _node(self, entry: NodeEntry) -> ua.NodeId | None:
        try:
            return entry_node_id(entry, self._namespaces, self._map.namespace)
        except KeyError:
            return None

    async def _read(
        self, nodes: Sequence[ua.NodeId], attribute: ua.AttributeIds
    ) -> list[ua.DataValue]:
        client = self._client
        assert client is not None, "used outside 'async with'"
        try:
            async with asyncio.timeout(self._timeout):
                return list(await client.uaclient.read(_params(nodes, attribute)))
        except TimeoutError:
            raise PlcAnswer(f"no answer within {self._timeout * 1000:g} ms") from None
        except Exception as error:  # a failed service call answers for every node in it
            raise PlcAnswer(f"{type(error).__name__}: {error}") from None

    async def read_all(self, tags: Sequence[Tag]) -> list[TagReading]:
        """Every tag's value and data type in one Read each; each node's status its answer."""
        entries = [self._entries[(tag.direction, tag.signal)] for tag in tags]
        nodes = [self._node(entry) for entry in entries]
        known = [node for node in nodes if node is not None]
        try:
            values = iter(await self._read(known, ua.AttributeIds.Value))
            types = iter(await self._read(known, ua.AttributeIds.DataType))
        except PlcAnswer as failed:
            return [TagReading(tag=tag, status="failed", answer=str(failed)) for tag in tags]
        readings = []
        for tag, entry, node in zip(tags, entries, nodes, strict=True):
            if node is None:
                uri = entry.node.split(";")[0].removeprefix("nsu=")
                answer = f"namespace {uri} is not on the server"
                readings.append(TagReading(tag=tag, status="failed", answer=answer))
                continue
            readings.append(self._reading(tag, entry, next(values), next(types)))
        return readings

    def _reading(
        self, tag: Tag, entry: NodeEntry, value: ua.DataValue, data_type: ua.DataValue
    ) -> TagReading:
        status = value.StatusCode
        if status is not None and not status.is_good():
            return TagReading(tag=tag, status="failed", answer=status.name)
        declared = data_type.Value.Value if data_type.Value is not None else None
        if _type_name(declared) != entry.type:
            answer = f"data type {_type_name(declared)}, mapped {entry.type}"
            return TagReading(tag=tag, status="failed", answer=answer)
        try:
            scaled = from_variant(entry, value.Value)
        except ValueError as error:
            return TagReading(tag=tag, status="failed", answer=str(error))
        raw = value.Value.Value if value.Value is not None else None
        return TagReading(tag=tag, raw=raw, value=scaled)

    async def latency(self, rounds: int, readings: Sequence[TagReading] = ()) -> LatencySummary:
        """Round trips of one Read of every input that read (the cycle's own request)."""
        good = {(r.tag.direction, r.tag.signal) for r in readings if r.status == "ok"}
        inputs = [e for e in self._map.inputs if not good or ("input", e.signal) in good]
        nodes = [node for node in map(self._node, inputs) if node is not None]
        if not nodes:
            raise PlcAnswer("no input node to time")
        samples = []
        for _ in range(rounds):
            began = time.perf_counter()
            await self._read(nodes, ua.AttributeIds.Value)
            samples.append(time.perf_counter() - began)
        return LatencySummary.of(samples)

    async def heartbeat(self) -> int | None:
        """The heartbeat output's value now, None if the map has none or it does not read."""
        entry = self._entries.get(("output", "heartbeat"))
        node = None if entry is None else self._node(entry)
        if node is None:
            return None
        try:
            (value,) = await self._read([node], ua.AttributeIds.Value)
        except PlcAnswer:
            return None
        if value.Value is None or not isinstance(value.Value.Value, int):
            return None
        return int(value.Value.Value)
