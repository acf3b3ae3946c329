"""Crane parameters: the geometry and limits every other module takes as given.

Validation lives here so that an impossible crane (a rigging rope too short to reach the
payload's ends, a zero mass, a speed of infinity) is refused once, with the offending field
named, instead of surfacing later as a NaN deep inside an integrator or as a setpoint no
drive should get. The ranges are in ``gateway.bounds``.
"""

from __future__ import annotations

import math
from typing import Self

from pydantic import BaseModel, ConfigDict, ValidationInfo, field_validator, model_validator

from gateway.bounds import (
    GRAVITY,
    HOOK_MASS,
    PAYLOAD_LENGTH,
    PAYLOAD_MASS,
    ROPE_LENGTH,
    SLING_LENGTH,
    TROLLEY_ACCELERATION,
    TROLLEY_SPEED,
    Real,
    Refusal,
)


class CraneParams(BaseModel):
    """Double-pendulum crane with a distributed-mass payload (DMP), paper notation.

    Give either ``l_2`` (rigging rope length) or ``l_h`` (vertical hook-to-DMP distance);
    the other is derived with l_h = sqrt(l_2^2 - (l_p/2)^2).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    l_p: Real = PAYLOAD_LENGTH.field("DMP length")
    l_2: Real | None = SLING_LENGTH.field("rigging rope length", None)
    l_h: Real | None = SLING_LENGTH.field("hook-to-DMP vertical distance", None)
    m1: Real = HOOK_MASS.field("hook mass")
    m2: Real = PAYLOAD_MASS.field("DMP mass")
    g: Real = GRAVITY.field("gravitational acceleration", 9.81)
    l1_min: Real = ROPE_LENGTH.field("shortest hoist rope length in service")
    l1_max: Real = ROPE_LENGTH.field("longest hoist rope length in service")
    v_max: Real = TROLLEY_SPEED.field("trolley cruise speed")
    a_max: Real = TROLLEY_ACCELERATION.field("trolley acceleration the drive allows")

    @field_validator("l_2")
    @classmethod
    def _rigging_reaches_payload(cls, value: float | None, info: ValidationInfo) -> float | None:
        l_p = info.data.get("l_p")
        if value is not None and l_p is not None and value <= l_p / 2:
            raise ValueError(
                f"rigging rope l_2 = {value} m must be longer than half the payload "
                f"length l_p/2 = {l_p / 2} m"
            )
        return value

    @field_validator("l1_max")
    @classmethod
    def _range_not_empty(cls, value: float, info: ValidationInfo) -> float:
        l1_min = info.data.get("l1_min")
        if l1_min is not None and value <= l1_min:
            raise ValueError(f"l1_max = {value} m must exceed l1_min = {l1_min} m")
        return value

    @model_validator(mode="after")
    def _derive_geometry(self) -> Self:
        if self.l_2 is None and self.l_h is None:
            raise ValueError("give l_2 (rigging rope length) or l_h (hook-to-DMP distance)")
        half = self.l_p / 2
        # Without squaring either length: l_2**2 overflows (OverflowError, not a ValueError
        # that pydantic would report) for lengths a client may send, such as 1e154.
        if self.l_2 is None:
            assert self.l_h is not None  # the check above: one of the two is given
            l_2 = math.hypot(self.l_h, half)
            # A saved table records both lengths, and that record has to load again.
            if l_2 > SLING_LENGTH.high:
                refusal = Refusal("CraneParams")
                refusal.add(
                    f"l_h = {self.l_h} m with l_p = {self.l_p} m makes the rigging rope "
                    f"l_2 = {l_2:.4g} m, longer than {SLING_LENGTH.high:g} m",
                    ("l_h", self.l_h),
                )
                refusal.raise_any()
            object.__setattr__(self, "l_2", l_2)
        elif self.l_h is None:
            object.__setattr__(self, "l_h", math.sqrt((self.l_2 - half) * (self.l_2 + half)))
        elif abs(math.hypot(self.l_h, half) - self.l_2) > 1e-6:
            raise ValueError(
                f"l_2 = {self.l_2} and l_h = {self.l_h} disagree with l_h^2 + (l_p/2)^2 = l_2^2"
            )
        return self

    @property
    def mass_ratio(self) -> float:
        """R = m2 / m1."""
        return self.m2 / self.m1

    @property
    def inertia_sq(self) -> float:
        """I^2 = l_p^2 / 12, the DMP's radius of gyration squared."""
        return self.l_p**2 / 12.0

    @property
    def hook_to_dmp(self) -> float:
        """l_h, always set after validation."""
        assert self.l_h is not None
        return self.l_h

    def check_rope_length(self, l1: float) -> None:
        """Raise ValueError if l1 is outside the crane's service range."""
        if not (self.l1_min <= l1 <= self.l1_max) or not math.isfinite(l1):
            raise ValueError(
                f"rope length l1 = {l1} m is outside the crane's range "
                f"[{self.l1_min}, {self.l1_max}] m"
            )
