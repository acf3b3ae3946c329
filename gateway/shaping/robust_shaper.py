"""The ``robust`` method: minimum-time transitions that stay calm over an uncertainty set.

The profiles come from a solved ``RobustTable`` (``gateway.physics.robust_table``): per unit
velocity step, piecewise-constant accelerations on the table's sample step, blended between
grid rope lengths. The shaper only turns a looked-up transition into constant-acceleration
rectangles; runs of equal samples become one rectangle, idle samples none (a braking sample
is a rectangle of negative area), so a profile of a few hundred samples is a few dozen
segments (``TransitionShape`` evaluates any number in O(log n) anyway).

A step smaller than v_max is the full profile scaled: the table holds minimum-time profiles
for the full step only, and a profile for another step is a new linear program over the
whole uncertainty set (seconds of solver time), which the cycle cannot afford.
"""

from __future__ import annotations

import numpy as np

from gateway.physics.params import CraneParams
from gateway.physics.robust_table import RobustTable
from gateway.shaping.methods import Shaper
from gateway.shaping.shape import TransitionShape, rectangles

# Table samples carry 7 significant digits: a_max may be exceeded by rounding only.
ACCEL_ROUNDING = 1e-6


class RobustShaper(Shaper):
    """Robust transitions looked up in a solved table; refuses lengths outside it."""

    brakes = True  # its LP may brake where that is shorter

    name = "robust"

    def __init__(self, crane: CraneParams, table: RobustTable) -> None:
        super().__init__(crane)
        self.table = table

    def transition(self, l1: float) -> TransitionShape:
        found = self.table.lookup(l1)
        peak = float(np.abs(found.accel).max()) * self.crane.v_max
        if peak > self.crane.a_max * (1 + ACCEL_ROUNDING):
            raise ValueError(
                f"robust table at l1 = {l1:.3f} m asks for {peak:.3f} m/s^2, more than the "
                f"drive's a_max {self.crane.a_max} m/s^2: it was solved for another crane"
            )
        accel, edges = found.accel, found.edges
        # a new run starts wherever the sample changes
        change = np.flatnonzero(~np.isclose(accel[1:], accel[:-1], rtol=1e-12, atol=0.0)) + 1
        starts = np.r_[0, change]
        stops = np.r_[change, len(accel)]
        areas = np.add.reduceat(accel * np.diff(edges), starts)
        busy = accel[starts] != 0.0
        return rectangles(
            edges[starts[busy]].tolist(),
            (edges[stops[busy]] - edges[starts[busy]]).tolist(),
            areas[busy].tolist(),
        )
