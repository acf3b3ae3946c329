"""The soft-PLC's own configuration: the `[simulator]` table of a profile.

The profile's `[inverter]` table is what the *gateway* believes about the drive; this table is
what the simulated drive, encoder and PLC *are*. Keeping them apart lets a test give the
gateway a wrong belief (a mis-scaled drive, a slower ramp) and watch what happens.

Every default is the lab rig's (docs/DESIGN.md sections 4.7 and 6.1), so a profile without a
`[simulator]` table simulates the lab rig. Every travel axis besides the trolley has a table of
its own (`AxisSimConfig`): the bridge's ``[simulator.bridge]``, a further axis's
``[simulator.axes.<name>]``. Numbers are finite, strictly typed and bounded
like the gateway's own settings (``gateway.bounds``); the simulated drive shares the
gateway's frequency ranges, and its ramps reach up to an ideal drive's (any setpoint
within one 1 ms step).
"""

from __future__ import annotations

from typing import Any, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from gateway.bounds import (
    DRIVE_FREQUENCY,
    HOIST_SPEED,
    HZ_PER_MPS,
    ROPE_LENGTH,
    Bound,
    Count,
    Flag,
    Real,
)
from gateway.payloads import MAX_PAYLOAD_ID
from gateway.plc.signal_names import TROLLEY, AxisName
from gateway.profiles import TRAVEL, Profile, format_validation_error
from sim_plant.delta_vfd import DeltaConfig
from sim_plant.rigging import no_such_payload
from sim_plant.sinamics import SinamicsConfig

RAMP = Bound(0, 1e6, "Hz/s", low_open=True)  # 1e6: any setpoint within a 1 ms step


class DriveConfig(BaseModel):
    """The trolley inverter: ramp-function generator, speed lag and dead time.

    Lab-rig defaults: 50 Hz = 0.30 m/s; normal ramp 50 Hz/s (0.30 m/s^2, twice the profile's
    a_max = 0.15 m/s^2, so a planned profile is never clipped by the ramp); emergency ramp
    150 Hz/s (0.90 m/s^2, stops 0.176 m/s in 0.2 s); speed lag 30 ms (slip and inertia of a
    small V/f-controlled geared motor); dead time 10 ms (fieldbus and setpoint processing).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    model: Literal["lab_inverter", "sinamics_telegram1", "delta_vfd"] = Field(
        default="lab_inverter",
        description="lab_inverter: setpoint and run bit as the lab-rig map carries them; "
        "sinamics_telegram1 / delta_vfd: the vendor's state machine on the words the "
        "template writes ([simulator.sinamics] / [simulator.delta] say where)",
    )
    hz_per_mps: Real = HZ_PER_MPS.field("50 Hz = 0.30 m/s", 50.0 / 0.30)
    max_frequency_hz: Real = DRIVE_FREQUENCY.field("setpoints are clamped here", 50.0)
    ramp_hz_per_s: Real = RAMP.field("normal ramp (run / stop)", 50.0)
    emergency_ramp_hz_per_s: Real = RAMP.field("quick-stop ramp on e-stop and drive fault", 150.0)
    speed_lag_s: Real = Bound(0, 1, "s").field(
        "first-order lag from output frequency to motor speed", 0.030
    )
    dead_time_s: Real = Bound(0, 0.5, "s").field(
        "delay from setpoint/run to the ramp-function generator", 0.010
    )


class EncoderConfig(BaseModel):
    """Hoist rope-length encoder: quantised, optionally noisy and offset (seeded)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    resolution_m: Real = Bound(0, 0.1, "m", low_open=True).field("quantisation step", 0.001)
    noise_m: Real = Bound(0, 0.1, "m").field("standard deviation of white noise", 0.0)
    offset_m: Real = Bound(-1, 1, "m").field("constant calibration error", 0.0)
    seed: Count = Field(default=0, ge=0, le=2**32 - 1, description="noise generator seed")


class SwingSensorConfig(BaseModel):
    """A swing sensor on every travel axis's plane: the hook rope's angle theta1 as a
    rope-angle sensor or a trolley camera reports it, with white noise (seeded, one
    generator per axis), a calibration offset, quantised and sampled every ``period_s``
    (held between samples). Served where the map carries ``swing_angle_rad``; the
    evaluation sensors (``theta1_rad``) stay the simulator's noiseless truth."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    noise_deg: Real = Bound(0, 10, "deg").field("standard deviation of white noise", 0.05)
    offset_deg: Real = Bound(-10, 10, "deg").field("constant calibration error", 0.0)
    resolution_deg: Real = Bound(0, 1, "deg", low_open=True).field("quantisation step", 0.01)
    period_s: Real = Bound(0.001, 1, "s").field("a new reading this often, held between", 0.020)
    seed: Count = Field(default=0, ge=0, le=2**32 - 1, description="noise generator seed")


class PlcLogicConfig(BaseModel):
    """Supervision timings of the soft-PLC program."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    watchdog_s: Real = Bound(0.01, 5, "s").field(
        "gateway heartbeat unchanged this long -> trip", 0.200
    )
    heartbeat_period_s: Real = Bound(0.001, 1, "s").field(
        "PLC heartbeat increments this often", 0.050
    )


class ModbusServerConfig(BaseModel):
    """What the soft-PLC's Modbus server tolerates from its clients, as a PLC's CPU would.

    A PLC serves a small, fixed number of Modbus TCP connections, drops one that has been
    silent too long, and does not wait seconds for the rest of a request. Without these
    bounds 300 half-sent requests or 1 500 idle connections were held indefinitely. The
    gateway's link sends a whole request every cycle (20 ms), so none of these touches it.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    idle_timeout_s: float = Field(
        default=10.0,
        gt=0,
        description="a connection without a complete request this long is closed",
    )
    frame_timeout_s: float = Field(
        default=1.0,
        gt=0,
        description="a request must arrive whole this long after its first byte (slowloris)",
    )
    max_connections: int = Field(
        default=16,
        ge=1,
        description="connections held at once; a new one beyond takes the place of the one "
        "silent longest (never the output owner's), or is closed at once",
    )


class AxisSimConfig(BaseModel):
    """A simulated travel axis besides the trolley (``[simulator.bridge]``,
    ``[simulator.axes.<name>]``).

    Read only for an axis the profile has (a table for another is refused). Its drive is a
    drive of the same models as the trolley's, with the trolley's ``[simulator.drive]``
    unless it has its own; a vendor model takes its register addresses from its own
    ``sinamics`` / ``delta`` tables here, which must lie in the map's blocks of that axis.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    drive: DriveConfig | None = Field(
        default=None, description="the axis's inverter; without it, [simulator.drive]"
    )
    initial_position_m: Real = TRAVEL.field("the axis's position at start", 0.0)
    sinamics: SinamicsConfig = SinamicsConfig()
    delta: DeltaConfig = DeltaConfig()


class SimConfig(BaseModel):
    """Everything `crane-sim` simulates besides the crane and its payloads (`[crane]` and
    the profile's payload recipes), including which of those payloads hangs on the hook."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    step_s: Real = Bound(1e-5, 0.01, "s").field("plant integration step", 0.001)
    initial_rope_length_m: Real = ROPE_LENGTH.field("rope length at start", 1.0)
    hoist_speed_mps: Real = HOIST_SPEED.field("rope-length rate while hoisting", 0.10)
    # The plant integrates the rope-rate terms, so the hoist cannot jump to its speed: it
    # ramps like a small geared hoist motor on an inverter, 0.1 m/s in 0.2 s (10 mm of rope
    # to start or stop), and brakes at the same rate (target, inhibit, e-stop).
    hoist_accel_mps2: Real = Bound(0.01, 5, "m/s^2").field(
        "hoist ramp: rope acceleration up to speed and to rest", 0.5
    )
    record_period_s: Real = Bound(1e-5, 10, "s").field("recorder sample period", 0.010)
    remote_enable: Flag = Field(
        default=True, description="remote/local selector at start (on: the gateway may drive)"
    )
    payload_id: Count = Field(
        default=0, ge=0, le=MAX_PAYLOAD_ID, description="payload on the hook at start (0: [crane])"
    )
    payload_change_max_swing_deg: Real = Bound(0, 90, "deg", low_open=True).field(
        "a payload change waits until the DMP swings less than this (about 1.6 cm "
        "at the lab rig's 1.84 m equivalent length: a load a rigger can take hold of)",
        0.5,
    )
    drive: DriveConfig = DriveConfig()
    encoder: EncoderConfig = EncoderConfig()
    swing_sensor: SwingSensorConfig = SwingSensorConfig()
    plc: PlcLogicConfig = PlcLogicConfig()
    modbus: ModbusServerConfig = ModbusServerConfig()
    sinamics: SinamicsConfig = SinamicsConfig()
    delta: DeltaConfig = DeltaConfig()
    bridge: AxisSimConfig | None = Field(
        default=None, description="the bridge of a two-axis profile ([simulator.bridge])"
    )
    axes: dict[str, AxisSimConfig] = Field(
        default_factory=dict, description="further travel axes by name ([simulator.axes.<name>])"
    )

    @model_validator(mode="after")
    def _periods_are_whole_steps(self) -> Self:
        periods = [
            ("record_period_s", self.record_period_s),
            ("plc.heartbeat_period_s", self.plc.heartbeat_period_s),
            ("drive.dead_time_s", self.drive.dead_time_s),
            ("swing_sensor.period_s", self.swing_sensor.period_s),
        ]
        for name in self.axes:
            if name in (TROLLEY, "bridge"):
                raise ValueError(f"axes.{name}: the {name}'s table is [{axis_table(name)}]")
        for name, axis in self.travel_axes().items():
            if axis.drive is not None:
                location = axis_table(name).removeprefix("simulator.")
                periods.append((f"{location}.drive.dead_time_s", axis.drive.dead_time_s))
        for name, value in periods:
            steps = value / self.step_s
            if abs(steps - round(steps)) > 1e-6:
                raise ValueError(f"{name} = {value} s is not a whole number of steps")
        return self

    def steps(self, seconds: float) -> int:
        """Whole number of plant steps in ``seconds``."""
        return round(seconds / self.step_s)

    def travel_axes(self) -> dict[AxisName, AxisSimConfig]:
        """The tables of the axes besides the trolley, by axis name."""
        found = {"bridge": self.bridge} if self.bridge is not None else {}
        return found | self.axes

    def axis(self, name: AxisName) -> AxisSimConfig:
        """Axis ``name``'s table (the defaults where it has none; the trolley's settings
        are ``[simulator]``'s own)."""
        return self.travel_axes().get(name) or AxisSimConfig()

    def drive_of(self, name: AxisName) -> DriveConfig:
        """Axis ``name``'s inverter: its own table's ``drive``, else the trolley's."""
        own = self.axis(name).drive if name != TROLLEY else None
        return own or self.drive


def axis_table(name: AxisName) -> str:
    """Where axis ``name``'s table is in a profile: "simulator", "simulator.bridge",
    "simulator.axes.<name>"."""
    if name == TROLLEY:
        return "simulator"
    return "simulator.bridge" if name == "bridge" else f"simulator.axes.{name}"


class SimConfigError(ValueError):
    """A `[simulator]` table that does not validate; the message is one line."""


def sim_config_from_profile(profile: Profile, origin: str = "profile") -> SimConfig:
    """The profile's `[simulator]` table, validated (rope length checked against the crane,
    payload id against the profile's payloads)."""
    data: dict[str, Any] = profile.simulator
    try:
        config = SimConfig.model_validate(data)
    except ValidationError as error:
        found = format_validation_error(error, SimConfig, ("simulator",))
        raise SimConfigError(f"{origin}: {found}") from None
    try:
        profile.crane.check_rope_length(config.initial_rope_length_m)
    except ValueError as error:
        raise SimConfigError(f"{origin}: simulator.initial_rope_length_m: {error}") from None
    problem = no_such_payload(config.payload_id, profile.payload_ids)
    if problem is not None:
        raise SimConfigError(f"{origin}: simulator.payload_id: {problem}")
    for name in config.travel_axes():
        if name not in profile.axis_names:
            table = axis_table(name)
            raise SimConfigError(
                f"{origin}: {table}: the profile has no [{table.removeprefix('simulator.')}] "
                "axis to simulate"
            )
    return config
