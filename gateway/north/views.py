"""The site's northbound views started and stopped together, beside the REST API.

They run on the API process's event loop: each reads the cranes' records from shared
memory and never waits for a cycle. The OPC UA server is started before the API serves
(asyncua builds its standard address space then, 1.4-1.8 s of CPU), and both are stopped
after it: the MQTT session's NDEATH says the gateway went, which it has only then.
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator, Sequence
from contextlib import AsyncExitStack, asynccontextmanager

from gateway.api.actions import Actions
from gateway.north.commands import NorthCommands
from gateway.north.crane_source import NorthCrane
from gateway.north.opcua_north import OpcUaNorth
from gateway.north.sparkplug_node import SparkplugNode
from gateway.site import NorthConfig

log = logging.getLogger(__name__)


@asynccontextmanager
async def north_views(
    config: NorthConfig, cranes: Sequence[NorthCrane], actions: Actions
) -> AsyncIterator[list[str]]:
    """Start what ``config`` enables for ``cranes`` (the environment already applied:
    ``gateway.site.site_from``); yields a line per view started (where a client finds it),
    stops them on leaving."""
    started: list[str] = []
    mqtt = config.mqtt
    async with AsyncExitStack() as stack:
        if config.opcua.enabled:
            server = OpcUaNorth(config.opcua, cranes, actions)
            await server.start()
            stack.push_async_callback(server.stop)
            started.append(f"OPC UA server on {server.endpoint}")
        if mqtt.enabled:
            commands = NorthCommands(actions, "mqtt", mqtt.reset_enabled)
            node = SparkplugNode(mqtt, cranes, commands)
            await node.start()
            stack.push_async_callback(node.stop)
            started.append(
                f"Sparkplug B edge node {mqtt.group_id}/{mqtt.edge_node_id} "
                f"to {mqtt.host}:{mqtt.port}"
            )
        for line in started:
            log.info("north: %s", line)
        yield started
