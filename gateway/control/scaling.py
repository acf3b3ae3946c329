"""Inverter scaling: signed trolley speed (m/s) -> frequency setpoint and direction bits.

Register units (0.01 Hz, 16384 = 100 % ...) come from the map's scale in the codec; this
module only knows the drive's m/s -> Hz relation, its frequency limit and how direction is
expressed (a reverse bit, or a signed setpoint).
"""

from __future__ import annotations

from dataclasses import dataclass

from gateway.profiles import InverterConfig

CLAMP_TOLERANCE = 1e-6  # relative: a shaper's rounding at exactly v_max is no clamp


@dataclass(frozen=True)
class DriveCommand:
    frequency_hz: float  # what goes into frequency_setpoint_hz
    reverse: bool
    clamped: bool = False  # the speed asked more than max_frequency_hz (SETPOINT_CLAMPED)


def drive_command(speed_mps: float, direction: int, inverter: InverterConfig) -> DriveCommand:
    """Setpoint for ``speed_mps`` >= 0 in ``direction`` (+1 forward, -1 reverse, 0 at rest).

    The one place the direction is applied, in one of two ways and never both: as the
    reverse bit beside the magnitude (``reverse_bit``), or as the setpoint's sign with the
    bit left off (``signed``). A PLC that got a negative setpoint and the bit would reverse
    twice and drive the trolley the wrong way. The magnitude is clamped to
    [0, max_frequency_hz]: a shaper never asks for more, and a drive must never be sent
    more even if one did; ``clamped`` says it had to (beyond a rounding error), so that
    the axis latches SETPOINT_CLAMPED instead of driving a distorted profile.
    """
    asked = max(speed_mps, 0.0) * inverter.hz_per_mps
    hz = min(asked, inverter.max_frequency_hz)
    clamped = asked > inverter.max_frequency_hz * (1 + CLAMP_TOLERANCE)
    reverse = direction < 0
    if inverter.direction == "signed":
        return DriveCommand(frequency_hz=-hz if reverse else hz, reverse=False, clamped=clamped)
    return DriveCommand(frequency_hz=hz, reverse=reverse, clamped=clamped)
