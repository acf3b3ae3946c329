"""A planned velocity from a given moment on: the answer of a transition solved from a state.

A shaped step (``TransitionShape``) is a unit shape scaled by its step and summed with the
others; a transition solved from the present state (the sway there, the velocity the
trolley has) is not a step of anything: it is the velocity itself, from ``start`` on,
piecewise linear between samples ``dt`` apart (piecewise-constant acceleration, as the LP
planned it). After its last sample it holds the last velocity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from gateway.physics.model import FloatArray


@dataclass(frozen=True)
class VelocityPlan:
    """Velocity from ``start`` on: ``v0`` plus the integral of ``accel`` (steps of ``dt``)."""

    start: float
    dt: float
    v0: float
    accel: tuple[float, ...]
    _velocities: list[float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.dt <= 0 or not all(math.isfinite(a) for a in self.accel):
            raise ValueError("a velocity plan needs dt > 0 and finite accelerations")
        velocities = self.v0 + np.r_[0.0, np.cumsum(self.accel) * self.dt]
        object.__setattr__(self, "_velocities", velocities.tolist())

    @classmethod
    def of(cls, start: float, dt: float, v0: float, accel: FloatArray) -> VelocityPlan:
        return cls(start, dt, v0, tuple(float(a) for a in accel))

    @property
    def end(self) -> float:
        return self.start + self.dt * len(self.accel)

    @property
    def v_end(self) -> float:
        return self._velocities[-1]

    def value(self, t: float) -> float:
        """The velocity at ``t`` (v0 before the start, v_end after the end)."""
        if t <= self.start:
            return self.v0
        k = (t - self.start) / self.dt
        i = int(k)
        if i >= len(self.accel):
            return self.v_end
        return self._velocities[i] + self.accel[i] * (k - i) * self.dt
