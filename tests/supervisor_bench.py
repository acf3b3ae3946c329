"""A supervisor fed healthy PLC inputs every cycle, without I/O, for the rule-by-rule tests.

Inputs and outputs go by the map's signal names (``forward``, ``bridge_run`` ...), as the
PLC sees them (``tests.image_support``).

Time is injected (20 ms steps), so every run is a replay. The drives are ideal: each
axis's speed reads back its planned speed a cycle late (``followed``; a test that sets a
speed signal overrides it), and ``follow`` also integrates it into the trolley's position,
for the positioning rules.
"""

from __future__ import annotations

from types import SimpleNamespace

from gateway.control.supervisor import Supervisor
from gateway.plc.signals import PlcOutputs
from gateway.profiles import Profile
from tests.image_support import as_map, followed, inputs

DT = 0.02
HEALTHY = dict(estop_ok=True, drive_ready=True, remote_enable=True, rope_length_m=1.0)


class SupervisorBench:
    """Healthy inputs every DT; tests change fields as they go (``run(s, field=value)``)."""

    def __init__(self, profile: Profile, follow: bool = False, **overrides: object) -> None:
        self.profile = profile
        self.sup = Supervisor(profile, rope_full_scale_m=65.535)
        self.follow = follow
        self.t = 0.0
        self.heartbeat = 0
        self.position = 0.0
        self.written: PlcOutputs | None = None
        self.inputs: dict[str, object] = dict(HEALTHY) | overrides
        self.outputs: list[tuple[float, SimpleNamespace]] = []
        self.run(0.04)  # buttons seen released: a button held at start-up never starts a move

    def run(self, seconds: float, **changes: object) -> SimpleNamespace | None:
        self.inputs |= changes
        out = None
        for _ in range(round(seconds / DT)):
            self.heartbeat += 1
            fields = followed(self.profile.axis_names, self.written) | self.inputs
            if self.follow:
                fields["trolley_position_m"] = self.position
            image = inputs(self.profile.axis_names, plc_heartbeat=self.heartbeat, **fields)
            self.written = self.sup.step(self.t, image)
            out = as_map(self.written)
            self.position += out.planned_speed_mps * DT
            self.outputs.append((self.t, out))
            self.t += DT
        return out

    @property
    def speeds(self) -> list[float]:
        return [out.planned_speed_mps for _, out in self.outputs]
