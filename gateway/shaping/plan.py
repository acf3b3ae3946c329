"""Offline plans: the velocity a shaper produces for a given sequence of commands.

The steps are planned by the online form itself (``OnlineShaper.command``: a step from a
steady speed gets the shape for its size) and evaluated vectorised
on a time grid; tests compare the two so that what `plan` prints is what the control loop
will do.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gateway.physics.two_pulse import FloatArray
from gateway.shaping.methods import Shaper
from gateway.shaping.online import OnlineShaper


class OverlappingBrakingShape(ValueError):
    """An offline plan cannot sum a step with a running transition that brakes."""


@dataclass(frozen=True)
class Command:
    """At time ``t`` the operator asks for velocity ``v``."""

    t: float
    v: float


@dataclass(frozen=True)
class Plan:
    t: FloatArray
    v: FloatArray
    x: FloatArray  # trolley displacement, exact integral of v
    transitions: tuple[tuple[float, float], ...]  # (start, end) of each transition

    @property
    def end(self) -> float:
        return self.transitions[-1][1] if self.transitions else 0.0


def plan_commands(
    shaper: Shaper, commands: list[Command], l1: float, dt: float, t_end: float | None = None
) -> Plan:
    """Velocity on a grid of step ``dt`` until the last transition ends (or ``t_end``)."""
    online = OnlineShaper(shaper)
    for cmd in sorted(commands, key=lambda c: c.t):
        if not online.sums_safely(cmd.t):
            raise OverlappingBrakingShape(
                f"a command at {cmd.t:.3f} s falls inside a transition that brakes "
                f"({shaper.name}): online it is solved from the state there, offline plans "
                f"need each command after the last transition ended "
                f"({online.end_of_transitions():.3f} s)"
            )
        online.command(cmd.t, cmd.v, l1)
    steps = [(tr.start, tr.dv, tr.shape) for tr in online.transitions]
    transitions = tuple((tr.start, tr.end) for tr in online.transitions)
    last = max((end for _, end in transitions), default=0.0)
    horizon = last if t_end is None else t_end
    n = int(np.ceil(horizon / dt - 1e-9)) + 1
    t = np.arange(n, dtype=np.float64) * dt
    v = np.zeros(n)
    x = np.zeros(n)
    for t0, dv, shape in steps:
        v += dv * shape.values(t - t0)
        x += dv * shape.displacements(t - t0)
    return Plan(t=t, v=v, x=x, transitions=transitions)


def press_hold_release(
    shaper: Shaper, l1: float, v_max: float, hold_s: float, dt: float, t_end: float | None = None
) -> Plan:
    """Forward button pressed at t = 0, held ``hold_s`` seconds, released."""
    return plan_commands(shaper, [Command(0.0, v_max), Command(hold_s, 0.0)], l1, dt, t_end)
