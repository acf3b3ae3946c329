"""The operator's vocabulary: one set of commands for scenario files, the operator API and tests.

A command is what a person at the crane does (press a button, hit the e-stop, turn the
remote selector, press settle, hoist, have another payload hooked on) or what a test
injects (a drive fault; a drive that runs faster than commanded, the other way or not at all:
``drive_speed_gain``). Scenario entries are the same commands with a time attached, so a
scenario step and a REST call cannot mean different things.

A travel axis's buttons, pendant values and drive fault are one command each with an
``axis`` field (default ``"trolley"``): ``{"do": "press_forward", "axis": "bridge"}``.
A crane without that axis refuses it (``axis_problem``), the soft-PLC and scenario files
with a clear error. The spelling with the axis in the action's name
(``press_<axis>_forward``, ``<axis>_speed_reference``, ``<axis>_target``,
``<axis>_drive_fault`` ...), which scenario files and clients have used for the bridge, is
read as the same command (``canonical``): this module is the one place that parses it.
"""

from __future__ import annotations

import re
from collections.abc import Collection, Mapping
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    RootModel,
    TypeAdapter,
    model_validator,
)

from gateway.payloads import MAX_PAYLOAD_ID
from gateway.plc.signal_names import AXIS_NAME, TROLLEY

CraneCommandName = Literal[
    "estop",
    "estop_release",
    "reset",
    "remote_enable",
    "remote_disable",
    "press_fault_reset",
    "release_fault_reset",
    "bypass_on",
    "bypass_off",
    "press_settle",
    "release_settle",
    "end",
]
AxisCommandName = Literal[
    "press_forward",
    "release_forward",
    "press_reverse",
    "release_reverse",
    "press_go_to_target",
    "release_go_to_target",
    "drive_fault",
    "drive_fault_clear",
]

# What each switch command does to the operator panel (``sim_plant.plc_logic``): the
# crane's own switches, and each axis's buttons (its drive faults act on the drive instead).
PANEL_SWITCHES: dict[str, tuple[str, bool]] = {
    "estop": ("estop_pressed", True),
    "estop_release": ("estop_pressed", False),
    "reset": ("reset_pressed", True),
    "remote_enable": ("remote_enable", True),
    "remote_disable": ("remote_enable", False),
    "press_fault_reset": ("fault_reset_request", True),
    "release_fault_reset": ("fault_reset_request", False),
    "bypass_on": ("anti_sway_bypass", True),
    "bypass_off": ("anti_sway_bypass", False),
    "press_settle": ("settle_request", True),
    "release_settle": ("settle_request", False),
}
AXIS_BUTTONS: dict[str, tuple[str, bool]] = {
    "press_forward": ("forward", True),
    "release_forward": ("forward", False),
    "press_reverse": ("reverse", True),
    "release_reverse": ("reverse", False),
    "press_go_to_target": ("go_to_target", True),
    "release_go_to_target": ("go_to_target", False),
}

AxisField = Annotated[
    str,
    Field(
        default=TROLLEY,
        pattern=AXIS_NAME.pattern,
        description="the travel axis (the profile's axis_names)",
    ),
]


class SimpleCommand(BaseModel):
    """A command of the crane's own, without arguments. ``reset`` is the operator's reset
    pushbutton (one press, the PLC's own latches); ``press_fault_reset`` /
    ``release_fault_reset`` the pendant's gateway reset (its rising edge resets the gateway),
    ``bypass_on`` / ``bypass_off`` the anti-sway bypass switch; ``press_settle`` /
    ``release_settle`` the pendant's settle button (held for hold-to-run, its rising edge
    asks the gateway to damp the swing at rest); ``end`` ends the simulation."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    do: CraneCommandName


class AxisCommand(BaseModel):
    """A button of one travel axis (forward, reverse, the positioning button), or a fault
    injected into its drive."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    do: AxisCommandName
    axis: AxisField


class HoistCommand(BaseModel):
    """Hoist (or lower) the hook until the rope has the given length."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    do: Literal["hoist"]
    length_m: float = Field(gt=0, description="target rope length l1, m")


class PayloadSelection(BaseModel):
    """Which payload to carry, by the id the profile gives it (0: the one `[crane]` describes)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    id: int = Field(ge=0, le=MAX_PAYLOAD_ID, description="payload id")


class PayloadCommand(PayloadSelection):
    """Have payload ``id`` hooked on, once the crane is at rest (`sim_plant.rigging`)."""

    do: Literal["change_payload"]


Fraction = Annotated[
    float,
    Field(ge=0, le=65.535, description="of v_max; 0 = full (the register holds up to 65.535)"),
]
Position = Annotated[float, Field(ge=-2147483.648, le=2147483.647, description="position, m")]


class SpeedReferenceCommand(BaseModel):
    """Set an axis's pendant speed reference (a two-step switch, a joystick). The PLC passes
    it on as it is, so a test can also send what the gateway must refuse (above 1)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    do: Literal["speed_reference"]
    fraction: Fraction
    axis: AxisField


class DriveGainCommand(BaseModel):
    """Make an axis's drive run at ``gain`` times what it is commanded (and reports): a fault
    injected for the gateway's comparison of speed and plan (``sim_plant.inverter``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    do: Literal["drive_speed_gain"]
    gain: float = Field(ge=-2, le=2, description="1: as commanded; 1.2: 20 % fast; -1: reversed")
    axis: AxisField


class TargetCommand(BaseModel):
    """Set the target position go_to_target drives the axis to."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    do: Literal["target"]
    position_m: Position
    axis: AxisField


class DriveHoldCommand(BaseModel):
    """Make an axis's drive hold its output frequency for ``seconds`` whatever it is
    commanded (a current limit, a slow PLC, a stall): the motion lags the gateway's plan."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    do: Literal["drive_hold"]
    seconds: float = Field(gt=0, le=10, description="how long the ramp output stays frozen")
    axis: AxisField


class SwingCommand(BaseModel):
    """Set the payload in ``axis``'s plane swinging in its first mode with ``deg`` of DMP
    amplitude, passing through the vertical now (a push; wind): sway already there when
    the gateway plans."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    do: Literal["swing"]
    deg: float = Field(ge=0, le=10, description="DMP swing amplitude, deg")
    axis: AxisField


Command = (
    SimpleCommand
    | AxisCommand
    | HoistCommand
    | PayloadCommand
    | SpeedReferenceCommand
    | TargetCommand
    | DriveGainCommand
    | DriveHoldCommand
    | SwingCommand
)
# commands with an axis
AXIS_BOUND = (
    AxisCommand,
    SpeedReferenceCommand,
    TargetCommand,
    DriveGainCommand,
    DriveHoldCommand,
    SwingCommand,
)

# An axis's action with the axis in its name: press_<axis>_forward, <axis>_drive_fault_clear,
# <axis>_speed_reference, <axis>_target. The trolley's name never appears in one.
_NAMED_AXIS = re.compile(
    r"^(?:(?P<edge>press|release)_(?P<button_axis>[a-z][a-z0-9]*)_"
    r"(?P<button>forward|reverse|go_to_target)"
    r"|(?P<axis>[a-z][a-z0-9]*)_(?P<action>drive_fault_clear|drive_fault|speed_reference|target))$"
)


def canonical(data: Any) -> Any:
    """A command as the models read it: ``press_<axis>_forward`` becomes ``press_forward``
    on axis ``<axis>`` (see the module). Anything else passes as it is."""
    if not isinstance(data, dict) or not isinstance(data.get("do"), str) or "axis" in data:
        return data
    found = _NAMED_AXIS.match(data["do"])
    if found is None or TROLLEY in (found["button_axis"], found["axis"]):
        return data
    if found["edge"] is not None:
        do, axis = f"{found['edge']}_{found['button']}", found["button_axis"]
    else:
        do, axis = found["action"], found["axis"]
    if axis in ("press", "release"):  # press_fault_reset and the like are not an axis's
        return data
    return {**data, "do": do, "axis": axis}


def axis_problem(command: Command, axes: Collection[str]) -> str | None:
    """Why ``command`` cannot be carried out on a crane with travel axes ``axes`` (None:
    it can)."""
    if not isinstance(command, AXIS_BOUND) or command.axis in axes:
        return None
    return (
        f"'{command.do}' on axis '{command.axis}': this crane has no {command.axis} axis "
        f"(its axes: {', '.join(axes)})"
    )


OperatorCommand = Annotated[Command, Field(discriminator="do"), BeforeValidator(canonical)]
_OPERATOR_COMMAND: TypeAdapter[Command] = TypeAdapter(OperatorCommand)


class OperatorRequest(RootModel[Annotated[Command, Field(discriminator="do")]]):
    """An operator command as a request body: FastAPI validates a body model as a whole,
    so the spelling with the axis in the name is read here (``canonical``)."""

    @model_validator(mode="before")
    @classmethod
    def _canonical(cls, data: Any) -> Any:
        return canonical(data)


def parse_command(data: Mapping[str, Any]) -> Command:
    """The command ``data`` (a scenario entry without ``t``, a request body) spells."""
    return _OPERATOR_COMMAND.validate_python(dict(data))


class _Timed(BaseModel):
    t: float = Field(ge=0, description="simulated time since start, s")


class TimedSimpleCommand(SimpleCommand, _Timed):
    pass


class TimedAxisCommand(AxisCommand, _Timed):
    pass


class TimedHoistCommand(HoistCommand, _Timed):
    pass


class TimedPayloadCommand(PayloadCommand, _Timed):
    pass


class TimedSpeedReferenceCommand(SpeedReferenceCommand, _Timed):
    pass


class TimedTargetCommand(TargetCommand, _Timed):
    pass


class TimedDriveGainCommand(DriveGainCommand, _Timed):
    pass


class TimedDriveHoldCommand(DriveHoldCommand, _Timed):
    pass


class TimedSwingCommand(SwingCommand, _Timed):
    pass


TimedCommand = Annotated[
    TimedSimpleCommand
    | TimedAxisCommand
    | TimedHoistCommand
    | TimedPayloadCommand
    | TimedSpeedReferenceCommand
    | TimedTargetCommand
    | TimedDriveGainCommand
    | TimedDriveHoldCommand
    | TimedSwingCommand,
    Field(discriminator="do"),
    BeforeValidator(canonical),
]
