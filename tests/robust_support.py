"""Residuals of shaped moves on the nonlinear model, for the robust method's tests."""

from __future__ import annotations

import math

import numpy as np
import tomlkit

from gateway.physics.integrate import simulate
from gateway.physics.model import DmpModel
from gateway.physics.modes import linear_modes
from gateway.physics.params import CraneParams
from gateway.shaping.shape import TransitionShape

AFTER_S = 10.0  # residual: max |theta1 + theta2| over this long after the move


def full_move_residual_deg(
    crane: CraneParams, l1: float, shape: TransitionShape, cruise_s: float, h: float
) -> float:
    """A full move on eqs. (3)-(4): 0 -> v_max through ``shape``, ``cruise_s`` at v_max,
    v_max -> 0 through the same shape; max |theta1 + theta2| over 10 s after it stops. The
    two transitions' leftovers add or cancel depending on the cruise."""
    stop_at = shape.duration + cruise_s
    end = stop_at + shape.duration
    t = np.arange(math.ceil((end + AFTER_S) / h) + 1) * h
    velocity = shape.values(t) - shape.values(t - stop_at)
    position = shape.displacements(t) - shape.displacements(t - stop_at)
    swing = simulate(
        DmpModel.for_lengths(crane, [l1]),
        crane.v_max * velocity,
        h,
        position=crane.v_max * position,
    )
    return math.degrees(float(np.abs(swing.dmp_angle[t >= end, 0]).max()))


def worst_full_move_deg(crane: CraneParams, l1: float, shape: TransitionShape, h: float) -> float:
    """The largest full-move residual over cruises spread across one first-mode period (the
    phase at which the two leftovers meet), the first a whole period long."""
    period = 2.0 * math.pi / float(linear_modes(crane, [l1]).omega1[0])
    cruises = period * (1.0 + np.arange(8) / 8.0)
    return max(full_move_residual_deg(crane, l1, shape, float(c), h) for c in cruises)


def without_robust_tables(text: str) -> str:
    """A profile's text without its solved robust tables (top level and per payload): for
    tests that re-solve a changed crane's ERL tables and need not wait for the robust LP."""
    document = tomlkit.parse(text)
    document.pop("robust", None)
    for payload in document.get("payloads", []):
        payload.pop("robust", None)
    return tomlkit.dumps(document)
