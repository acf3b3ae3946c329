"""Engineering units -> the integer a register or node holds, checked, for both codecs.

A value that does not fit its wire type is an error (a drive must never be sent a wrapped
setpoint), so both the Modbus and the OPC UA codec go through these two functions.
"""

from __future__ import annotations

import math


def scaled(
    signal: str | None, value: float | int | bool, scale: float, offset: float = 0.0
) -> float:
    """``(value - offset) / scale``; ValueError if that is not a finite number."""
    result = (float(value) - offset) / scale
    if not math.isfinite(result):
        raise ValueError(f"'{signal}': value {value} is not finite")
    return result


def scaled_integer(
    signal: str | None,
    value: float | int | bool,
    scale: float,
    kind: str,
    bounds: tuple[int, int],
    units: str,
    offset: float = 0.0,
) -> int:
    """``(value - offset) / scale`` rounded; ValueError naming the signal if outside ``bounds``."""
    if isinstance(value, int) and (scale, offset) == (1.0, 0.0):
        raw = int(value)  # exact: a 64-bit count would lose its low bits through a float
    else:
        raw = round(scaled(signal, value, scale, offset))
    low, high = bounds
    if not low <= raw <= high:
        raise ValueError(
            f"'{signal}': {value} is {raw} in {units} units, outside {kind} [{low}, {high}]"
        )
    return raw
