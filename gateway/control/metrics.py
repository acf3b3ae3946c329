"""Prometheus metrics of the control cycle and the PLC link (served at /metrics).

The cycle process updates them, the API process serves them. Every value is a float64 in a
buffer both processes map (``shared_block``): the cycle alone writes it, one aligned
8-byte store per update (a reader sees the old value or the new one), and a
prometheus_client collector in the API process reads the buffer when /metrics is scraped.
So a cycle pays a few float stores, never a lock or a message, and the counters run on
across a restart of the cycle process. Names, help texts, buckets and the exposition are
those prometheus_client's own Counter, Gauge and Histogram give.

Prometheus's conventions (https://prometheus.io/docs/practices/naming/): base units
(seconds, metres per second), counters ending in ``_total`` for everything that counts,
gauges only for levels (link up, state, fault code, setpoint), and a ``crane`` label with
the profile's name on every series, so that one Prometheus can scrape several gateways and
a dashboard can tell them apart. ``gateway.control.metrics_export`` adds build and process
metrics to the same registry.

What each travel axis does, ``crane_axis_state``, ``crane_axis_fault_code``,
``crane_axis_setpoint_meters_per_second`` and the sway observer's
``crane_axis_swing_estimate_degrees`` and ``crane_axis_swing_uncertainty_degrees``,
carries an ``axis`` label (the profile's axis names: "trolley", "bridge" ...), one
series per axis the crane has, so a further axis is a further series of the same family
and no query changes.

``CycleMetrics()`` without a buffer keeps its values in memory of its own (one process, as
in the schedule tests). Each service owns its own registry (tests run several gateways in
one process).
"""

from __future__ import annotations

import bisect
import functools
import time
from collections.abc import Iterator
from typing import TYPE_CHECKING, Protocol

from gateway.plc.signal_names import TROLLEY, AxisName

if TYPE_CHECKING:  # prometheus_client is the API process's: the cycle only stores floats
    from prometheus_client import CollectorRegistry
    from prometheus_client.core import Metric

# 50 µs to 50 ms: the cycle is 20 ms, its target p99 lateness 1 ms (README, "Benchmarks").
JITTER_BUCKETS_S = (5e-5, 1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 3e-3, 5e-3, 1e-2, 2e-2, 5e-2)
# 0.5 ms to 0.5 s: a loopback soft-PLC answers in well under a millisecond, a PLC that
# answers at the end of its scan in up to one scan time (5-100 ms), a loaded host adds stalls.
REQUEST_BUCKETS_S = (5e-4, 1e-3, 2e-3, 5e-3, 1e-2, 1.5e-2, 2e-2, 3e-2, 5e-2, 0.1, 0.2, 0.5)
METRIC_SLOTS = 96  # float64 values the buffer holds; CycleMetrics uses 47 + 5 per axis
METRICS_BYTES = METRIC_SLOTS * 8


class _Exposed(Protocol):
    def family(self, created: float, labels: dict[str, str]) -> Metric: ...


class _Slots:
    """Hands out consecutive float64 slots of the buffer."""

    def __init__(self, buffer: memoryview) -> None:
        self.values = buffer.cast("d")
        self._used = 0

    def take(self, count: int) -> int:
        first = self._used
        if first + count > len(self.values):
            raise ValueError(f"the metrics buffer holds {len(self.values)} values, not more")
        self._used += count
        return first


class Counter:
    """Only ever goes up (``name`` without ``_total``: the exposition appends it)."""

    def __init__(self, slots: _Slots, name: str, documentation: str) -> None:
        self._values, self._at = slots.values, slots.take(1)
        self.name, self.documentation = name, documentation

    def inc(self, amount: float = 1.0) -> None:
        self._values[self._at] += amount

    def family(self, created: float, labels: dict[str, str]) -> Metric:
        from prometheus_client.core import CounterMetricFamily

        family = CounterMetricFamily(self.name, self.documentation, labels=list(labels))
        family.add_metric(list(labels.values()), self._values[self._at], created=created)
        return family


class Gauge:
    def __init__(self, slots: _Slots, name: str, documentation: str) -> None:
        self._values, self._at = slots.values, slots.take(1)
        self.name, self.documentation = name, documentation

    def set(self, value: float) -> None:
        self._values[self._at] = value

    def family(self, created: float, labels: dict[str, str]) -> Metric:
        from prometheus_client.core import GaugeMetricFamily

        family = GaugeMetricFamily(self.name, self.documentation, labels=list(labels))
        family.add_metric(list(labels.values()), self._values[self._at])
        return family


class AxisGauge:
    """A gauge per travel axis of the crane (a slot each), served with an ``axis`` label."""

    def __init__(
        self, slots: _Slots, name: str, documentation: str, axes: tuple[AxisName, ...]
    ) -> None:
        self._values = slots.values
        self._slot = {axis: slots.take(1) for axis in axes}
        self.name, self.documentation = name, documentation

    def set(self, axis: AxisName, value: float) -> None:
        self._values[self._slot[axis]] = value

    def family(self, created: float, labels: dict[str, str]) -> Metric:
        from prometheus_client.core import GaugeMetricFamily

        family = GaugeMetricFamily(self.name, self.documentation, labels=[*labels, "axis"])
        for axis, slot in self._slot.items():
            family.add_metric([*labels.values(), axis], self._values[slot])
        return family


class Histogram:
    """Counts per bucket (the last one above every bound: +Inf), then the sum."""

    def __init__(
        self, slots: _Slots, name: str, documentation: str, buckets: tuple[float, ...]
    ) -> None:
        self._bounds = buckets
        self._values, self._at = slots.values, slots.take(len(buckets) + 2)
        self._sum_at = self._at + len(buckets) + 1
        self.name, self.documentation = name, documentation

    def observe(self, value: float) -> None:
        self._values[self._at + bisect.bisect_left(self._bounds, value)] += 1.0
        self._values[self._sum_at] += value

    def family(self, created: float, labels: dict[str, str]) -> Metric:
        from prometheus_client.core import HistogramMetricFamily
        from prometheus_client.utils import floatToGoString

        cumulative, buckets = 0.0, []
        for i, bound in enumerate((*self._bounds, float("inf"))):
            cumulative += self._values[self._at + i]
            buckets.append((floatToGoString(bound), cumulative))
        family = HistogramMetricFamily(self.name, self.documentation, labels=list(labels))
        family.add_metric(list(labels.values()), buckets, self._values[self._sum_at])
        family.add_sample(f"{self.name}_created", labels, created)
        return family


class _Collector:
    def __init__(self, metrics: list[_Exposed], labels: dict[str, str], created: float) -> None:
        self._metrics = metrics
        self._labels = labels
        self._created = created

    def collect(self) -> Iterator[Metric]:
        for metric in self._metrics:
            yield metric.family(self._created, self._labels)


class CycleMetrics:
    """The cycle's metrics; ``crane`` (the profile's name) labels every series served,
    and the per-axis gauges have a series for each of ``axes`` (the crane's)."""

    def __init__(
        self,
        buffer: memoryview | None = None,
        crane: str = "",
        axes: tuple[AxisName, ...] = (TROLLEY,),
    ) -> None:
        slots = _Slots(buffer if buffer is not None else memoryview(bytearray(METRICS_BYTES)))
        self.jitter = Histogram(
            slots,
            "crane_cycle_lateness_seconds",
            "How late each control cycle started against its schedule",
            JITTER_BUCKETS_S,
        )
        self.work = Histogram(
            slots,
            "crane_cycle_work_seconds",
            "Read + decide + write time per control cycle",
            JITTER_BUCKETS_S,
        )
        self.request_latency = Histogram(
            slots,
            "crane_link_request_seconds",
            "Round trip of each PLC request the PLC answered (size request_timeout_s to it)",
            REQUEST_BUCKETS_S,
        )
        self.cycles = Counter(slots, "crane_cycles", "Control cycles run")
        self.late = Counter(
            slots, "crane_cycles_late", "Cycles that overran into the next cycle's slot"
        )
        self.link_errors = Counter(slots, "crane_link_errors", "Failed PLC requests")
        self.reconnects = Counter(slots, "crane_link_reconnects", "PLC link reconnects")
        self.link_up = Gauge(slots, "crane_link_up", "1 when the PLC link is connected")
        self.axis_state = AxisGauge(
            slots, "crane_axis_state", "Gateway state code of each travel axis", axes
        )
        self.axis_fault = AxisGauge(
            slots,
            "crane_axis_fault_code",
            "Fault or refusal code each travel axis reports to the PLC (0 none)",
            axes,
        )
        self.axis_setpoint = AxisGauge(
            slots,
            "crane_axis_setpoint_meters_per_second",
            "Planned speed setpoint of each travel axis",
            axes,
        )
        self.axis_swing_estimate = AxisGauge(
            slots,
            "crane_axis_swing_estimate_degrees",
            "The sway observer's payload swing envelope in each travel axis's plane",
            axes,
        )
        self.axis_swing_uncertainty = AxisGauge(
            slots,
            "crane_axis_swing_uncertainty_degrees",
            "How far the sway observer's estimate may be off, per travel axis",
            axes,
        )
        self._labels = {"crane": crane}
        self._created = time.time()  # the series' start: when the metrics were made

    @functools.cached_property
    def registry(self) -> CollectorRegistry:
        """The registry /metrics serves, made on first use: the API process asks for it,
        the cycle process (which only stores the values) never does, so it never imports
        prometheus_client (5 MB of private memory per crane, with the http and email
        modules it brings)."""
        from prometheus_client import CollectorRegistry

        registry = CollectorRegistry()
        registry.register(
            _Collector(
                [
                    self.jitter,
                    self.work,
                    self.request_latency,
                    self.cycles,
                    self.late,
                    self.link_errors,
                    self.reconnects,
                    self.link_up,
                    self.axis_state,
                    self.axis_fault,
                    self.axis_setpoint,
                    self.axis_swing_estimate,
                    self.axis_swing_uncertainty,
                ],
                self._labels,
                self._created,
            )
        )
        return registry
