"""The ``optimal`` method: minimum-time transitions with both modes nulled, braking allowed.

The profiles come from a solved ``OptimalTable`` (``gateway.physics.optimal_table``): per
unit velocity step, signed piecewise-constant accelerations on the table's sample step,
blended and nulled between grid rope lengths (``OptimalLookup``). The shaper only turns a
looked-up transition into constant-acceleration rectangles: runs of equal samples become
one rectangle, idle samples none. The shape brakes, so it is not ``monotone``.

A step smaller than v_max is the full profile scaled: the table holds the full step's
minimum-time profile only, and one for another step is a new LP search (0.2-0.5 s), which
the cycle cannot afford.
"""

from __future__ import annotations

import numpy as np

from gateway.physics.model import FloatArray
from gateway.physics.optimal_table import OptimalLookup, OptimalTable
from gateway.physics.params import CraneParams
from gateway.shaping.methods import Shaper
from gateway.shaping.shape import TransitionShape, rectangles


class OptimalShaper(Shaper):
    """Minimum-time transitions looked up in a solved table; refuses lengths outside it."""

    brakes = True

    name = "optimal"

    def __init__(self, crane: CraneParams, table: OptimalTable) -> None:
        super().__init__(crane)
        self.table = table
        self._lookup = OptimalLookup(crane, table)

    def transition(self, l1: float) -> TransitionShape:
        found = self._lookup.at(l1)
        accel, edges = found.accel, found.edges
        change = np.flatnonzero(~np.isclose(accel[1:], accel[:-1], rtol=1e-12, atol=0.0)) + 1
        starts = np.r_[0, change]
        stops = np.r_[change, len(accel)]
        areas = np.add.reduceat(accel * np.diff(edges), starts)
        busy = accel[starts] != 0.0
        return rectangles(
            edges[starts[busy]].tolist(),
            _widths(edges[starts[busy]], edges[stops[busy]]),
            areas[busy].tolist(),
        )


def _widths(starts: FloatArray, stops: FloatArray) -> list[float]:
    """stop - start, shortened by an ulp where start + width would pass stop: two runs
    that touch must not overlap by a rounding, where a braking run and the next one would
    add up to twice a_max for an instant."""
    widths = stops - starts
    while np.any(past := starts + widths > stops):
        widths[past] = np.nextafter(widths[past], 0.0)
    return widths.tolist()
