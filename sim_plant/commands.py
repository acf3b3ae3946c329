"""The operator's vocabulary: one set of commands for scenario files, the operator API and tests.

A command is what a person at the crane does (press a button, hit the e-stop, turn the
remote selector, hoist, have another payload hooked on) or what a test injects (a drive
fault). Scenario entries are the same commands with a time attached, so a scenario step
and a REST call cannot mean different things.

A two-axis crane's bridge has the trolley's buttons and pendant values under the same
names with ``bridge`` in them (``press_bridge_forward``, ``bridge_speed_reference``,
``bridge_target``, ``bridge_drive_fault`` ...), validated alike; a crane without a bridge
refuses them (``BRIDGE_COMMANDS``), the soft-PLC and scenario files with a clear error.
"""

from __future__ import annotations

from typing import Annotated, Literal, get_args

from pydantic import BaseModel, ConfigDict, Field

from gateway.payloads import MAX_PAYLOAD_ID

SimpleCommandName = Literal[
    "press_forward",
    "release_forward",
    "press_reverse",
    "release_reverse",
    "estop",
    "estop_release",
    "reset",
    "remote_enable",
    "remote_disable",
    "drive_fault",
    "drive_fault_clear",
    "press_fault_reset",
    "release_fault_reset",
    "bypass_on",
    "bypass_off",
    "press_go_to_target",
    "release_go_to_target",
    "press_bridge_forward",
    "release_bridge_forward",
    "press_bridge_reverse",
    "release_bridge_reverse",
    "press_bridge_go_to_target",
    "release_bridge_go_to_target",
    "bridge_drive_fault",
    "bridge_drive_fault_clear",
    "end",
]


class SimpleCommand(BaseModel):
    """A command without arguments. ``reset`` is the operator's reset pushbutton (one press,
    the PLC's own latches); ``press_fault_reset`` / ``release_fault_reset`` the pendant's
    gateway reset (its rising edge resets the gateway), ``bypass_on`` / ``bypass_off`` the
    anti-sway bypass switch, ``press_go_to_target`` / ``release_go_to_target`` the
    positioning button; ``end`` ends the simulation."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    do: SimpleCommandName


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
    """Set the pendant's speed reference (a two-step switch, a joystick). The PLC passes it
    on as it is, so a test can also send what the gateway must refuse (above 1)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    do: Literal["speed_reference"]
    fraction: Fraction


class TargetCommand(BaseModel):
    """Set the target position go_to_target drives the trolley to."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    do: Literal["target"]
    position_m: Position


class BridgeSpeedReferenceCommand(BaseModel):
    """The bridge's speed reference, as ``speed_reference`` is the trolley's."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    do: Literal["bridge_speed_reference"]
    fraction: Fraction


class BridgeTargetCommand(BaseModel):
    """The target bridge_go_to_target drives the bridge to."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    do: Literal["bridge_target"]
    position_m: Position


Command = (
    SimpleCommand
    | HoistCommand
    | PayloadCommand
    | SpeedReferenceCommand
    | TargetCommand
    | BridgeSpeedReferenceCommand
    | BridgeTargetCommand
)
BRIDGE_COMMANDS = frozenset(
    {
        *(name for name in get_args(SimpleCommandName) if "bridge" in name),
        "bridge_speed_reference",
        "bridge_target",
    }
)


def axis_problem(command: Command, has_bridge: bool) -> str | None:
    """Why ``command`` cannot be carried out on this crane (None: it can)."""
    if command.do in BRIDGE_COMMANDS and not has_bridge:
        return f"'{command.do}': this crane has no bridge axis (the profile has no [bridge])"
    return None


OperatorCommand = Annotated[Command, Field(discriminator="do")]


class _Timed(BaseModel):
    t: float = Field(ge=0, description="simulated time since start, s")


class TimedSimpleCommand(SimpleCommand, _Timed):
    pass


class TimedHoistCommand(HoistCommand, _Timed):
    pass


class TimedPayloadCommand(PayloadCommand, _Timed):
    pass


class TimedSpeedReferenceCommand(SpeedReferenceCommand, _Timed):
    pass


class TimedTargetCommand(TargetCommand, _Timed):
    pass


class TimedBridgeSpeedReferenceCommand(BridgeSpeedReferenceCommand, _Timed):
    pass


class TimedBridgeTargetCommand(BridgeTargetCommand, _Timed):
    pass


TimedCommand = Annotated[
    TimedSimpleCommand
    | TimedHoistCommand
    | TimedPayloadCommand
    | TimedSpeedReferenceCommand
    | TimedTargetCommand
    | TimedBridgeSpeedReferenceCommand
    | TimedBridgeTargetCommand,
    Field(discriminator="do"),
]
