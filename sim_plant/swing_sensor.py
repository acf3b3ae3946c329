"""A swing sensor on one plane: what a crane with a rope-angle sensor or a trolley camera
gives its PLC, so an estimator can be tested against a measurement that is not the truth.

It reports theta1, the hook rope's angle from the vertical, as the plant has it at each
sample, plus a calibration offset and white noise, quantised to its resolution, and holds
that reading until the next sample (``period_s``). An accelerometer-based inclinometer
fixed to a swinging hook would not measure this (in a pendulum it sees the rope's
direction as "down"); a sensor that looks at the rope or the hook from the trolley does.
The noise comes from a generator of its own, seeded, so a run is repeatable and two axes'
sensors are independent.
"""

from __future__ import annotations

import math
import random

from sim_plant.config import SwingSensorConfig


class SwingSensor:
    """Sampled, noisy, quantised theta1 of one plane (see the module)."""

    def __init__(self, config: SwingSensorConfig, step_s: float, seed: int) -> None:
        self.config = config
        self._random = random.Random(seed)
        self._every = max(1, round(config.period_s / step_s))
        self._ticks = 0
        self.reading_rad = 0.0

    def sample(self, theta1_rad: float) -> float:
        """The reading after one plant step whose hook angle is ``theta1_rad``: a new
        sample every ``period_s`` (the first at once), the held one in between."""
        if self._ticks % self._every == 0:
            self.reading_rad = self._measure(theta1_rad)
        self._ticks += 1
        return self.reading_rad

    def _measure(self, theta1_rad: float) -> float:
        c = self.config
        noise = self._random.gauss(0.0, c.noise_deg) if c.noise_deg > 0 else 0.0
        degrees = math.degrees(theta1_rad) + c.offset_deg + noise
        return math.radians(round(degrees / c.resolution_deg) * c.resolution_deg)
