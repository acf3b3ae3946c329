"""Profiles: one TOML file per PLC / inverter / crane combination.

A profile holds everything the gateway needs for one crane: crane parameters, the solved
ERL table, the shaping method, inverter scaling, cycle and watchdog times and the PLC map.
Loading validates all of it up front (every number finite, strictly typed and within a
plausible range, see ``gateway.bounds``; the values that must agree with each other
cross-checked) and reports every problem at once, each naming its field; saving is
atomic (temporary file, fsync, rename) so that an interrupted write or a crash never
leaves a half-written profile behind, and keeps the file's mode, owner and comments.
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Self

import tomlkit
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from pydantic_core import ErrorDetails

from gateway.atomic_file import atomic_write_text
from gateway.bounds import (
    DRIVE_FREQUENCY,
    HOIST_SPEED,
    HZ_PER_MPS,
    PAYLOAD_LENGTH,
    RAMP_TIME,
    TROLLEY_ACCELERATION,
    TROLLEY_SPEED,
    Bound,
    Flag,
    Loc,
    Real,
    Refusal,
)
from gateway.payloads import Payload, PayloadRecipe, plane_crane
from gateway.physics.erl_table import ErlTable
from gateway.physics.optimal_table import OptimalTable
from gateway.physics.params import CraneParams
from gateway.physics.robust_spec import RobustSpec
from gateway.physics.robust_table import RobustTable
from gateway.plc.maps import ModbusMap, OpcUaMap
from gateway.plc.modbus_requests import requests_per_cycle
from gateway.plc.signal_names import TROLLEY, AxisName, axes_of, check_axis_name, spell
from gateway.shaping.registry import TABLE_KEYS, ShaperName
from gateway.toml_merge import merge_patch, omitted, set_location
from gateway.validation_report import problems


class ShapingConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    method: ShaperName = "erl"
    robust: RobustSpec = Field(
        default_factory=RobustSpec,
        description="the uncertainty set and tolerances the `robust` method's tables hold for",
    )
    cancel_present_sway: bool = Field(
        default=True,
        description="transitions start from the swing estimate: sway present at a start is "
        "cancelled, a transition the drive lagged is solved again (false: as planned)",
    )
    settle_hold_to_run: bool = Field(
        default=False,
        description="a settle move runs only while the PLC holds its settle bit (released: "
        "a shaped stop; REST cannot hold it, so it cannot settle)",
    )


class InverterConfig(BaseModel):
    """Trolley speed to drive frequency, and the drive's own limits; register units come
    from the map's scale.

    The scaling (``hz_per_mps``, ``max_frequency_hz``, ``direction``) is what the gateway
    writes; the drive's limits (``rated_frequency_hz``, ``drive_max_frequency_hz``,
    ``ramp_time_s``) are what the drive is set up to do, copied from its parameters, so
    that the profile can check the gateway never asks for more than the drive delivers.
    A scaling that does not match the drive is otherwise obeyed silently: the drive clamps
    at its own maximum and runs the trolley at a speed the gateway did not plan. The
    profile cross-checks them with every payload's v_max and a_max (``Profile``).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    hz_per_mps: Real = HZ_PER_MPS.field(
        "drive frequency per trolley speed (lab rig: 50 Hz = 0.30 m/s)", 50.0 / 0.30
    )
    max_frequency_hz: Real = DRIVE_FREQUENCY.field(
        "highest setpoint the gateway writes, at most drive_max_frequency_hz", 50.0
    )
    direction: Literal["reverse_bit", "signed"] = Field(
        default="reverse_bit",
        description="reverse_bit: magnitude + reverse bit; signed: negative setpoint for reverse",
    )
    rated_frequency_hz: Real = DRIVE_FREQUENCY.field(
        "the motor's rated frequency (nameplate; SINAMICS p0310, Delta 05-01)", 50.0
    )
    drive_max_frequency_hz: Real = DRIVE_FREQUENCY.field(
        "the drive's own maximum output frequency (SINAMICS p1082, Delta 01-00), at most "
        "2 * rated_frequency_hz",
        50.0,
    )
    ramp_time_s: Real = RAMP_TIME.field(
        "the drive's ramp time from 0 to drive_max_frequency_hz, the longer of up and down "
        "(SINAMICS p1120/p1121, Delta 01-12/01-13); 0: the drive follows its setpoint at once",
        1.0,
    )
    response_s: Real = Bound(0.0, 0.5, "s").field(
        "from a new setpoint to the trolley following it: the drive's dead time plus its "
        "speed lag (a transition that cancels sway present is timed by it)",
        0.04,
    )

    @property
    def ramp_hz_per_s(self) -> float:
        """The drive's ramp rate (infinite for a drive without a ramp)."""
        if self.ramp_time_s == 0.0:
            return math.inf
        return self.drive_max_frequency_hz / self.ramp_time_s


class ControlConfig(BaseModel):
    """Cycle and supervision times.

    Bounded so that no value can switch supervision off (a heartbeat timeout of infinity
    never expires), and cross-checked so that the times make sense together: a request
    ends within its cycle; the heartbeat timeout and the link-loss time span more than a
    cycle (one late answer is no fault); and the link counts as lost before the PLC's own
    watchdog trips, so the gateway has latched its fault (run off, setpoint 0) by then and
    never resumes a move the PLC has stopped when the link comes back.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    cycle_s: Real = Bound(0.005, 0.2, "s").field("control cycle period", 0.020)
    request_timeout_s: Real = Bound(0.001, 1.0, "s").field(
        "longest wait for one PLC request, shorter than cycle_s", 0.015
    )
    plc_heartbeat_timeout_s: Real = Bound(0.05, 2.0, "s").field(
        "PLC heartbeat unchanged this long latches a fault, longer than cycle_s", 0.200
    )
    link_loss_s: Real = Bound(0.01, 2.0, "s").field(
        "time without a successful read, or without a successful write, after which the link "
        "counts as lost (a closed connection counts at once), at least 2 * cycle_s and below "
        "plc_watchdog_s, so that the gateway's own stop comes before the PLC trips",
        0.1,
    )
    plc_watchdog_s: Real = Bound(0.02, 5.0, "s").field(
        "the PLC's watchdog on the gateway heartbeat (what the PLC does; the gateway does "
        "not time it, link_loss_s is checked against it)",
        0.2,
    )
    reconnect_min_s: Real = Bound(0.01, 60, "s").field("first delay before a reconnect", 0.1)
    reconnect_max_s: Real = Bound(0.01, 600, "s").field(
        "longest delay between reconnects (the delay doubles up to it), at least reconnect_min_s",
        5.0,
    )
    hoist_speed_max_mps: Real = HOIST_SPEED.field(
        "fastest plausible rope-length change; faster = bad encoder", 0.5
    )
    hoist_inhibit_during_transition: Flag = True
    drive_enable_timeout_s: Real = Bound(0.1, 10.0, "s").field(
        "where the map carries drive_enabled: a start waits this long at most for the drive's "
        "'operation enabled' (magnetisation, brake opening), then latches fault 7; "
        "at least 2 * cycle_s",
        2.0,
    )

    @model_validator(mode="after")
    def _timings(self) -> Self:
        refusal = Refusal("ControlConfig")
        cycle = ("cycle_s", self.cycle_s)
        if self.request_timeout_s >= self.cycle_s:
            refusal.add(
                f"request_timeout_s = {self.request_timeout_s} s must be shorter than "
                f"cycle_s = {self.cycle_s} s: a request ends within its cycle",
                ("request_timeout_s", self.request_timeout_s),
                cycle,
            )
        if self.plc_heartbeat_timeout_s <= self.cycle_s:
            refusal.add(
                f"plc_heartbeat_timeout_s = {self.plc_heartbeat_timeout_s} s must be longer "
                f"than cycle_s = {self.cycle_s} s: the heartbeat is read once a cycle",
                ("plc_heartbeat_timeout_s", self.plc_heartbeat_timeout_s),
                cycle,
            )
        if self.link_loss_s < 2 * self.cycle_s:
            refusal.add(
                f"link_loss_s = {self.link_loss_s} s must be at least 2 * cycle_s = "
                f"{2 * self.cycle_s:g} s: one late answer is not a lost link",
                ("link_loss_s", self.link_loss_s),
                cycle,
            )
        if self.link_loss_s >= self.plc_watchdog_s:
            refusal.add(
                f"link_loss_s = {self.link_loss_s} s must be shorter than plc_watchdog_s = "
                f"{self.plc_watchdog_s} s: the gateway must see the loss before the PLC trips",
                ("link_loss_s", self.link_loss_s),
                ("plc_watchdog_s", self.plc_watchdog_s),
            )
        if self.drive_enable_timeout_s < 2 * self.cycle_s:
            refusal.add(
                f"drive_enable_timeout_s = {self.drive_enable_timeout_s} s must be at least "
                f"2 * cycle_s = {2 * self.cycle_s:g} s: the drive's answer takes a cycle",
                ("drive_enable_timeout_s", self.drive_enable_timeout_s),
                cycle,
            )
        if self.reconnect_max_s < self.reconnect_min_s:
            refusal.add(
                f"reconnect_max_s = {self.reconnect_max_s} s must not be below "
                f"reconnect_min_s = {self.reconnect_min_s} s",
                ("reconnect_max_s", self.reconnect_max_s),
                ("reconnect_min_s", self.reconnect_min_s),
            )
        refusal.raise_any()
        return self


class ObserverConfig(BaseModel):
    """How well the sway observer's model knows the crane (``gateway.control.sway_observer``).

    The observer propagates the swing open loop from the motion the trolley made, so its
    estimate drifts with the model's error: a rope length 10 % off moves the first mode's
    frequency about 5 %, and the phase error grows with the time since the motion that
    excited the swing. The accuracy stated here sizes that drift (the uncertainty reported,
    and where a correction would no longer be trusted) and, where the PLC has a swing
    sensor, the Kalman filter's process noise; the sensor's noise weighs its readings.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    rope_accuracy: Real = Bound(0.0, 0.5, "(relative)").field(
        "how far the rope length the model swings with may be off the real pendulum's "
        "(0.1: +-10 %; rigging and masses included as their effect on the frequencies)",
        0.1,
    )
    sensor_noise_deg: Real = Bound(0.001, 10.0, "deg").field(
        "standard deviation of the swing sensor's hook angle, where the map carries one", 0.1
    )


TRAVEL = Bound(-10_000, 10_000, "m")  # trolley position, as the PLC's encoder counts it


class PositioningConfig(BaseModel):
    """Where ``go_to_target`` may take the trolley, and how close it must end.

    A target outside [travel_min_m, travel_max_m] is refused (code 19) rather than driven
    towards: the limit switches are the last line of defence, not the planner's.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    travel_min_m: Real = TRAVEL.field("lowest target the trolley may be sent to")
    travel_max_m: Real = TRAVEL.field("highest target the trolley may be sent to")
    tolerance_m: Real = Bound(0.0005, 0.5, "m").field(
        "a positioning move ends at rest within this of its target; a target closer than "
        "this to the trolley starts no move",
        0.005,
    )

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if self.travel_max_m <= self.travel_min_m:
            refusal = Refusal("PositioningConfig")
            refusal.add(
                f"travel_max_m = {self.travel_max_m} m must be above travel_min_m = "
                f"{self.travel_min_m} m",
                ("travel_max_m", self.travel_max_m),
                ("travel_min_m", self.travel_min_m),
            )
            refusal.raise_any()
        return self


class TravelAxisConfig(BaseModel):
    """A travel axis besides the trolley (``[bridge]``, ``[axes.<name>]``): its own drive,
    limits, method and tables.

    The bridge moves the hook perpendicular to the trolley, so it swings the payload in the
    other vertical plane. The rope, hook, rigging and mass are the same; what differs is
    the payload's extent in that plane (``l_p``): a beam hung along the trolley, which is
    a distributed mass in the trolley's plane, is nearly a point mass in the bridge's (its
    width). Small angles decouple the two planes, so each axis is shaped on its own plane
    exactly as the trolley is (``gateway.payloads.plane_crane``).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    v_max: Real = TROLLEY_SPEED.field("the axis's cruise speed")
    a_max: Real = TROLLEY_ACCELERATION.field("the axis's acceleration the drive allows")
    l_p: Real = PAYLOAD_LENGTH.field(
        "payload 0's extent in the axis's plane (the bridge's: a beam along the trolley: its width)"
    )
    shaping: ShapingConfig = ShapingConfig()
    inverter: InverterConfig = InverterConfig()
    positioning: PositioningConfig | None = Field(
        default=None, description="travel limits of the axis for its go_to_target"
    )
    erl: ErlTable | None = Field(default=None, description="the axis plane's ERL table")
    erl_paper: ErlTable | None = None
    robust: RobustTable | None = None
    optimal: OptimalTable | None = None


@dataclass(frozen=True)
class AxisSettings:
    """What one axis is configured with, wherever the profile keeps it."""

    name: AxisName
    shaping: ShapingConfig
    inverter: InverterConfig
    positioning: PositioningConfig | None
    location: str  # where its settings live in the profile: "", "bridge." or "axes.<name>."


class PlcConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    transport: Literal["modbus", "opcua"]
    modbus: ModbusMap | None = None
    opcua: OpcUaMap | None = None

    @model_validator(mode="after")
    def _transport_present(self) -> Self:
        if getattr(self, self.transport) is None:
            raise ValueError(f"transport '{self.transport}' needs a [plc.{self.transport}] table")
        return self

    @property
    def link_map(self) -> ModbusMap | OpcUaMap:
        """The map of the transport in use (the only one the gateway reads and writes)."""
        link_map = self.modbus if self.transport == "modbus" else self.opcua
        assert link_map is not None
        return link_map


class Profile(BaseModel):
    """Everything about one crane installation."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field(min_length=1)
    description: str = ""
    crane: CraneParams = Field(description="the crane with payload 0 on its hook")
    payload_name: str = Field(
        default="payload 0", min_length=1, max_length=64, description="name of payload 0"
    )
    erl: ErlTable | None = Field(default=None, description="ERL table, exact two-pulse relation")
    erl_paper: ErlTable | None = Field(
        default=None, description="ERL table solved with the paper's printed relation (compare)"
    )
    robust: RobustTable | None = Field(default=None, description="the `robust` method's table")
    optimal: OptimalTable | None = Field(default=None, description="the `optimal` method's table")
    payloads: tuple[PayloadRecipe, ...] = Field(
        default=(), description="payloads 1-15 besides payload 0, each with its own tables"
    )
    shaping: ShapingConfig = ShapingConfig()
    inverter: InverterConfig = InverterConfig()
    control: ControlConfig = ControlConfig()
    observer: ObserverConfig = Field(
        default_factory=ObserverConfig, description="the sway observer's model accuracy"
    )
    positioning: PositioningConfig | None = Field(
        default=None, description="travel limits for go_to_target; without them it is refused"
    )
    bridge: TravelAxisConfig | None = Field(
        default=None, description="the bridge axis; without it the profile has the trolley only"
    )
    axes: dict[AxisName, TravelAxisConfig] = Field(
        default_factory=dict,
        description="further travel axes by name, each configured as the bridge is",
    )
    plc: PlcConfig | None = None
    simulator: dict[str, Any] = Field(
        default_factory=dict, description="read by crane-sim only and validated there"
    )

    @model_validator(mode="after")
    def _payloads_distinct(self) -> Self:
        seen: set[int] = set()
        for recipe in self.payloads:
            if recipe.id in seen:
                raise ValueError(f"payloads: id {recipe.id} is given twice")
            seen.add(recipe.id)
            try:
                recipe.crane_on(self.crane)
            except ValidationError as error:
                raise ValueError(
                    f"payloads: payload {recipe.id} ({recipe.name}) on this crane: "
                    f"{format_validation_error(error)}"
                ) from None
            planes = {**({"bridge": recipe.bridge} if recipe.bridge else {}), **recipe.axes}
            for axis in planes:
                if axis not in self.axis_names:
                    raise ValueError(
                        f"payloads: payload {recipe.id} ({recipe.name}) has a table for axis "
                        f"'{axis}' but the profile has no such axis"
                    )
        return self

    @model_validator(mode="after")
    def _axes_mapped(self) -> Self:
        """Every axis needs its buttons and drive in the map, and every axis the map carries
        needs its settings here: either half alone is an axis whose buttons are silently
        ignored."""
        for name in self.axes:
            check_axis_name(name)
            if name in (TROLLEY, "bridge"):
                raise ValueError(f"axes.{name}: the {name} is configured as [{name}] already")
        if self.plc is None:
            return self
        link_map = self.plc.link_map
        mapped = axes_of(link_map.signals_of("inputs"), "inputs") | axes_of(
            link_map.signals_of("outputs"), "outputs"
        )
        unknown = sorted(mapped - set(self.axis_names))
        if unknown:
            raise ValueError(
                f"plc.{self.plc.transport}: the map carries signals of axis '{unknown[0]}' "
                f"but the profile has no such axis (axes: {', '.join(self.axis_names)})"
            )
        signals = link_map.signals()
        for axis in self.axis_names:
            needed = [
                spell(axis, field)
                for field in ("forward", "reverse", "run", "frequency_setpoint_hz")
            ]
            missing = [name for name in needed if name not in signals]
            if missing:
                raise ValueError(
                    f"plc.{self.plc.transport}: axis '{axis}' needs {', '.join(missing)} in the map"
                )
        return self

    @model_validator(mode="after")
    def _cruise_within_the_drive(self) -> Self:
        """drive_command clamps at max_frequency_hz, and a clamped cruise silently distorts
        the anti-sway profile: every payload's v_max must be reachable unclamped."""
        refusal = Refusal("Profile")
        for axis in self.axis_names:
            settings = self.axis(axis)
            inverter, at = settings.inverter, _loc(settings.location)
            for where, v_max in self._payload_values(axis, "v_max"):
                hz = v_max * inverter.hz_per_mps
                if hz > inverter.max_frequency_hz * (1 + 1e-9):
                    refusal.add(
                        f"v_max = {v_max} m/s at hz_per_mps = {inverter.hz_per_mps:g} asks "
                        f"{hz:.4g} Hz, above max_frequency_hz = "
                        f"{inverter.max_frequency_hz:g} Hz",
                        (where, v_max),
                        ((*at, "inverter", "hz_per_mps"), inverter.hz_per_mps),
                        ((*at, "inverter", "max_frequency_hz"), inverter.max_frequency_hz),
                    )
        refusal.raise_any()
        return self

    @model_validator(mode="after")
    def _plan_within_the_drive_limits(self) -> Self:
        """The gateway's setpoints and accelerations within what the drive is set up to do.

        A setpoint above the drive's own maximum is clamped by the drive, which then runs
        the trolley at a speed the gateway did not plan (1000 Hz per m/s against the lab
        rig's 167: 176 Hz asked, 50 Hz run, 0.30 m/s against a planned 0.176); a ramp
        slower than a_max smooths every shaped pulse, and the swing it leaves no longer
        cancels; beyond twice its rated frequency a motor is so deep in field weakening
        that its torque (under half the rated) cannot hold the trolley to a plan.
        """
        refusal = Refusal("Profile")
        for axis in self.axis_names:
            settings = self.axis(axis)
            inverter, at = settings.inverter, _loc(settings.location)
            here = (*at, "inverter")
            drive_max = ((*here, "drive_max_frequency_hz"), inverter.drive_max_frequency_hz)
            if inverter.max_frequency_hz > inverter.drive_max_frequency_hz:
                refusal.add(
                    f"max_frequency_hz = {inverter.max_frequency_hz:g} Hz is above the "
                    f"drive's drive_max_frequency_hz = {inverter.drive_max_frequency_hz:g} Hz",
                    ((*here, "max_frequency_hz"), inverter.max_frequency_hz),
                    drive_max,
                )
            if inverter.drive_max_frequency_hz > 2 * inverter.rated_frequency_hz:
                refusal.add(
                    f"drive_max_frequency_hz = {inverter.drive_max_frequency_hz:g} Hz is above "
                    f"2 * rated_frequency_hz = {2 * inverter.rated_frequency_hz:g} Hz",
                    drive_max,
                    ((*here, "rated_frequency_hz"), inverter.rated_frequency_hz),
                )
            for where, a_max in self._payload_values(axis, "a_max"):
                asked = a_max * inverter.hz_per_mps
                if asked > inverter.ramp_hz_per_s * (1 + 1e-9):
                    refusal.add(
                        f"a_max = {a_max} m/s^2 at hz_per_mps = {inverter.hz_per_mps:g} asks "
                        f"{asked:.4g} Hz/s of the drive, whose ramp (drive_max_frequency_hz / "
                        f"ramp_time_s) gives {inverter.ramp_hz_per_s:.4g} Hz/s",
                        (where, a_max),
                        ((*here, "hz_per_mps"), inverter.hz_per_mps),
                        ((*here, "ramp_time_s"), inverter.ramp_time_s),
                    )
        refusal.raise_any()
        return self

    @model_validator(mode="after")
    def _requests_fit_the_link_loss(self) -> Self:
        """A cycle sends its Modbus requests one after the other, each bounded by
        request_timeout_s: a PLC that stops answering holds the cycle for all of them
        before the link's verdict is asked again, so together they must end within
        link_loss_s, or the lost link (and the gateway's stop) would come late."""
        if self.plc is None or self.plc.transport != "modbus" or self.plc.modbus is None:
            return self
        requests = requests_per_cycle(self.plc.modbus)
        timeout, loss = self.control.request_timeout_s, self.control.link_loss_s
        if requests * timeout >= loss:
            refusal = Refusal("Profile")
            refusal.add(
                f"the map costs {requests} requests a cycle; at request_timeout_s = {timeout:g} s "
                f"they may take {requests * timeout:g} s, not below link_loss_s = {loss:g} s "
                "(fewer requests: declared blocks, max_gap, write = 'multiple')",
                (("control", "request_timeout_s"), timeout),
                (("control", "link_loss_s"), loss),
            )
            refusal.raise_any()
        return self

    @model_validator(mode="after")
    def _setpoints_fit_registers(self) -> Self:
        """The largest setpoints must fit the entries they are written to, in both signs
        where they take both: else the codec refuses them in every cycle of a move."""
        if self.plc is None:
            return self
        refusal = Refusal("Profile")
        link_map = self.plc.link_map
        limits: list[tuple[str, Loc, float, str | None]] = []
        for axis in self.axis_names:
            settings = self.axis(axis)
            inverter = settings.inverter
            speed_at, fastest = max(self._payload_values(axis, "v_max"), key=lambda where: where[1])
            limits += [
                (
                    spell(axis, "frequency_setpoint_hz"),
                    (*_loc(settings.location), "inverter", "max_frequency_hz"),
                    inverter.max_frequency_hz,
                    "direction 'signed' writes reverse setpoints negative"
                    if inverter.direction == "signed"
                    else None,
                ),
                (
                    spell(axis, "planned_speed_mps"),
                    speed_at,
                    fastest,
                    "reverse moves plan negative speeds",
                ),
            ]
        for signal, where, largest, negative in limits:
            found = link_map.output_entry(signal)
            if found is None:
                continue
            entry_loc, entry = found
            for value in (largest, -largest) if negative else (largest,):
                try:
                    entry.check_value(value)
                except ValueError as error:
                    because = f" ({negative})" if value < 0 else ""
                    refusal.add(
                        f"{signal} must hold {value:g}{because}: {error}",
                        (where, largest),
                        (("plc", self.plc.transport, *entry_loc), entry.model_dump()),
                    )
                    break
        refusal.raise_any()
        return self

    def _payload_values(
        self, axis: AxisName, key: Literal["v_max", "a_max"]
    ) -> list[tuple[Loc, float]]:
        """Payload 0's ``key`` (v_max or a_max) on ``axis`` and each recipe's own, where
        set in the profile, with their locations."""
        values: list[tuple[Loc, float]]
        if axis == TROLLEY:
            values = [(("crane", key), getattr(self.crane, key))]
            for index, recipe in enumerate(self.payloads):
                if getattr(recipe, key) is not None:
                    values.append((("payloads", index, key), getattr(recipe, key)))
            return values
        travel, location = self.travel_axes()[axis]
        values = [((*_loc(location), key), getattr(travel, key))]
        for index, recipe in enumerate(self.payloads):
            own, at = recipe.axis_plane(axis)
            if own is not None and getattr(own, key) is not None:
                values.append((("payloads", index, *_loc(at), key), getattr(own, key)))
        return values

    def travel_axes(self) -> dict[AxisName, tuple[TravelAxisConfig, str]]:
        """Every axis besides the trolley, in the profile's order, with the location of its
        settings ("bridge.", "axes.<name>.")."""
        found = {"bridge": (self.bridge, "bridge.")} if self.bridge is not None else {}
        found.update((name, (config, f"axes.{name}.")) for name, config in self.axes.items())
        return found

    @property
    def axis_names(self) -> tuple[AxisName, ...]:
        """The travel axes this crane has: the trolley, then the bridge and any further
        axes where configured."""
        return (TROLLEY, *self.travel_axes())

    def axis(self, name: AxisName) -> AxisSettings:
        """``name``'s method, inverter and travel; ValueError for an axis the crane lacks."""
        if name == TROLLEY:
            return AxisSettings(name, self.shaping, self.inverter, self.positioning, "")
        travel = self.travel_axes().get(name)
        if travel is None:
            raise ValueError(f"axis '{name}': this crane has {', '.join(self.axis_names)} only")
        config, location = travel
        return AxisSettings(name, config.shaping, config.inverter, config.positioning, location)

    @property
    def payload_ids(self) -> tuple[int, ...]:
        return (0, *(recipe.id for recipe in self.payloads))

    def payload(self, payload_id: int, axis: AxisName = TROLLEY) -> Payload | None:
        """Payload ``payload_id`` as ``axis`` swings it: the crane of that plane and the
        tables solved for it; None if the profile has no such payload. ValueError for an
        axis the crane lacks."""
        settings = self.axis(axis)
        travel = None if axis == TROLLEY else self.travel_axes()[axis][0]
        if payload_id == 0:
            if travel is None:
                tables = {key: getattr(self, key) for key in TABLE_KEYS}
                return Payload(0, self.payload_name, self.crane, tables, "")
            crane = plane_crane(self.crane, travel.l_p, travel.v_max, travel.a_max)
            tables = {key: getattr(travel, key) for key in TABLE_KEYS}
            return Payload(0, self.payload_name, crane, tables, settings.location)
        for index, recipe in enumerate(self.payloads):
            if recipe.id == payload_id:
                crane = recipe.crane_on(self.crane)
                location = f"payloads.{index}."
                if travel is not None:
                    return recipe.on_axis(crane, axis, travel, location)
                tables = {key: getattr(recipe, key) for key in TABLE_KEYS}
                return Payload(recipe.id, recipe.name, crane, tables, location)
        return None

    def all_payloads(self, axis: AxisName = TROLLEY) -> list[Payload]:
        found = (self.payload(pid, axis) for pid in self.payload_ids)
        return [p for p in found if p is not None]


def _loc(location: str) -> Loc:
    """A dotted location prefix ("bridge.", "payloads.1.") as a validation ``loc``."""
    return tuple(int(part) if part.isdigit() else part for part in location.split(".") if part)


class ProfileError(ValueError):
    """A profile file that cannot be read or does not validate; the message is one line.

    ``errors`` are the validation errors behind it, each with its location in the profile
    (empty when the problem is not one of validation), so the REST API can name the field.
    """

    def __init__(self, message: str, errors: list[ErrorDetails] | None = None) -> None:
        super().__init__(message)
        self.errors: list[ErrorDetails] = errors or []


def format_validation_error(
    error: ValidationError, model: type[BaseModel] | None = None, at: tuple[str, ...] = ()
) -> str:
    """Every validation problem on one line, 'field.path: message; ...', unknown fields
    first (with the closest field name of ``model``, when given), each location under
    ``at``: ``gateway.validation_report``."""
    return "; ".join(problems(error.errors(include_url=False), model, at))


def parse_profile(data: dict[str, Any], origin: str = "profile") -> Profile:
    try:
        return Profile.model_validate(data)
    except ValidationError as error:
        message = f"{origin}: {format_validation_error(error, Profile)}"
        raise ProfileError(message, error.errors(include_url=False)) from None


def load_profile(path: str | os.PathLike[str]) -> Profile:
    """Read and validate a profile; ProfileError with one clear line otherwise."""
    file = Path(path)
    try:
        data = tomllib.loads(file.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ProfileError(f"{file}: no such profile file") from None
    except tomllib.TOMLDecodeError as error:
        raise ProfileError(f"{file}: not valid TOML: {error}") from None
    return parse_profile(data, str(file))


def profile_to_toml(profile: Profile) -> str:
    return tomlkit.dumps(profile.model_dump(mode="json", exclude_none=True))


def save_profile(path: str | os.PathLike[str], profile: Profile) -> None:
    atomic_write_text(path, profile_to_toml(profile))


@dataclass(frozen=True)
class ProfileEdit:
    """A profile file with tables replaced, validated, not written: the profile and the
    file's new text."""

    profile: Profile
    text: str


EditMode = Literal["replace", "full", "merge"]


def edit_profile_file(
    path: str | os.PathLike[str], tables: dict[str, Any], how: EditMode = "replace"
) -> ProfileEdit:
    """Replace tables of a profile file, keeping its comments and layout, without writing.

    Keys are top-level table names or dotted locations into arrays of tables
    ("payloads.0.erl"); a table is changed key by key (``gateway.toml_merge``), so the
    comments in it and the comment block before the next table stay as they were.
    ``how``:

    - "replace": each table becomes its value; a key the value leaves out is removed
      (it takes its default);
    - "full": the same, but a key the file sets that a value leaves out is refused,
      each named, before anything else is checked (a REST PUT: a partial body must not
      reset a commissioned value to the lab rig's default without a word);
    - "merge": each value is a JSON merge patch (RFC 7396) of its table (a REST PATCH).

    The result is validated as a whole, once. A field the file already got wrong is
    refused by that one validation like a field of the change, named by its path.
    Commissioning engineers annotate profiles, so rewriting the file from the model (and
    losing every comment) is not acceptable.
    """
    file = Path(path)
    try:
        document = tomlkit.parse(file.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ProfileError(f"{file}: no such profile file") from None
    except tomlkit.exceptions.ParseError as error:
        raise ProfileError(f"{file}: not valid TOML: {error}") from None
    if how == "full":
        _refuse_dropped(document, tables, str(file))
    for key, value in tables.items():
        (merge_patch if how == "merge" else set_location)(document, key, value)
    return ProfileEdit(parse_profile(document.unwrap(), str(file)), tomlkit.dumps(document))


def _refuse_dropped(document: tomlkit.TOMLDocument, tables: dict[str, Any], origin: str) -> None:
    saved = document.unwrap()
    errors: list[ErrorDetails] = []
    for key, value in tables.items():
        for name in omitted(document, key, value):
            loc = (*_loc(key), *_loc(name))
            current: Any = saved
            for part in loc:
                current = current[part]
            errors.append(
                {
                    "type": "missing",
                    "loc": loc,
                    "msg": f"left out, but the saved profile sets it ({current!r}): a PUT "
                    "replaces the whole section, so it would go back to its default; send "
                    "it too, or PATCH only the fields that change",
                    "input": None,
                }
            )
    if errors:
        names = ", ".join(".".join(map(str, e["loc"])) for e in errors)
        raise ProfileError(
            f"{origin}: {names}: left out of a full replacement (PUT) but set in the saved "
            "profile: send them too, or PATCH only the fields that change",
            errors,
        )


def update_profile_file(path: str | os.PathLike[str], tables: dict[str, Any]) -> Profile:
    """``edit_profile_file``, then written atomically; on any error the file is left
    exactly as it was."""
    edit = edit_profile_file(path, tables)
    atomic_write_text(path, edit.text)
    return edit.profile
