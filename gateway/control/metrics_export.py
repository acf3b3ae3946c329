"""What /metrics serves besides the cycle's own metrics: the build and both processes.

- ``crane_gateway_build_info{crane, version}`` = 1, the usual info metric: which release
  runs where (a join on ``crane`` puts the version beside any series).
- ``process_*``: prometheus_client's process collector for the gateway's own process (the
  API, telemetry, solve jobs), CPU, memory, open files, start time.
- ``crane_cycle_process_*``: the same for the control cycle's process, found by its pid
  at each scrape (nothing while none runs; a restarted process is a new start time).
- ``python_info``: the platform collector.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

from prometheus_client import CollectorRegistry, PlatformCollector, ProcessCollector
from prometheus_client.core import GaugeMetricFamily, Metric

from gateway.version import gateway_version


class _BuildInfo:
    def __init__(self, crane: str) -> None:
        self._labels = {"crane": crane, "version": gateway_version()}

    def collect(self) -> Iterator[Metric]:
        family = GaugeMetricFamily(
            "crane_gateway_build_info",
            "The running crane-gateway release",
            labels=list(self._labels),
        )
        family.add_metric(list(self._labels.values()), 1.0)
        yield family


def register_service_metrics(
    registry: CollectorRegistry, crane: str, cycle_pid: Callable[[], int | None]
) -> None:
    registry.register(_BuildInfo(crane))
    ProcessCollector(registry=registry)
    # A missing pid reads /proc/None/stat, which fails: the collector then yields nothing.
    ProcessCollector(namespace="crane_cycle", pid=lambda: str(cycle_pid()), registry=registry)
    PlatformCollector(registry=registry)
