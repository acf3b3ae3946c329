"""A short burst of reads at start: does the profile's timing fit the PLC it is about to run?

A profile written for a fast PLC and run against one that answers at the end of a 50 ms
scan would time out most requests and latch a lost link at once, with nothing saying why.
Before the cycle starts, ``run`` reads the map's own cycle reads ``BURST`` times over one
connection of its own (nothing is written) and judges the profile's timings by
``gateway.plc.timing.judge``: a refusal stops the start (exit 2, naming the field and the
measured figure), the rest are logged as warnings.

A PLC that cannot be reached, or does not answer the reads, is not measured: the link's
own reconnects and faults report that once the gateway runs, as they always did. The burst
is bounded by ``BUDGET_S`` in all, so an unreachable PLC delays the start by that at most.
An OPC UA map is timed by its cycle's Read of every input (policy None only: a secure
policy is not measured).
"""

from __future__ import annotations

import asyncio
import logging

from gateway.plc.maps import ModbusMap
from gateway.plc.modbus_requests import requests_per_cycle
from gateway.plc.opcua_tag_reader import OPCUA_REQUESTS, OpcUaTagReader
from gateway.plc.tag_reader import PlcAnswer, TagReader
from gateway.plc.timing import LatencySummary, TimingVerdict, judge
from gateway.profiles import Profile

log = logging.getLogger(__name__)

BURST = 24
BUDGET_S = 2.0
ANSWER_S = 0.5  # the longest single answer waited for: measure the PLC, do not judge it here


def _reader(profile: Profile) -> tuple[TagReader | OpcUaTagReader, int] | None:
    """A reader for the profile's map and the requests one cycle costs; None for a map this
    cannot time (OPC UA over a secure policy)."""
    plc = profile.plc
    if plc is None:
        return None
    link_map = plc.link_map
    if isinstance(link_map, ModbusMap):
        return TagReader(link_map, ANSWER_S), requests_per_cycle(link_map)
    if link_map.security.secure:
        return None
    return OpcUaTagReader(link_map, ANSWER_S), OPCUA_REQUESTS


async def _burst(reader: TagReader | OpcUaTagReader) -> LatencySummary | None:
    try:
        async with asyncio.timeout(BUDGET_S), reader:
            return await reader.latency(BURST)
    except (TimeoutError, ConnectionError, PlcAnswer, OSError) as error:
        # the link's own connection attempts report an unreachable PLC once the gateway runs
        log.debug("PLC response time not measured at start: %s", error or type(error).__name__)
        return None


def start_timing(profile: Profile) -> TimingVerdict | None:
    """The verdict on ``profile``'s timings against a burst measured now (None: not
    measured); its misfits and warnings are logged here."""
    found = _reader(profile)
    if found is None:
        return None
    reader, requests = found
    latency = asyncio.run(_burst(reader))
    if latency is None:
        return None
    control = profile.control
    verdict = judge(
        latency, requests, control.cycle_s, control.request_timeout_s, control.link_loss_s
    )
    log.info("PLC response time at start, %s; %d requests a cycle", latency.line(), requests)
    for line in (*verdict.misfits, *verdict.warnings):
        log.warning("timing: %s", line)
    return verdict
