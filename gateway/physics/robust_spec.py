"""What a robust transition must withstand: the uncertainty set and the tolerances.

The fast methods (``erl``, ZV-ZV, the minimum-time profile) null the swing of one plant and
leave 0.05-0.18 deg when the rope length, the payload's mass or its rigging is off by the
amounts a crane really sees (docs/DESIGN.md section 4.8). A robust profile is asked instead to keep
the residual within ``tolerance_deg`` on *every* plant of a stated set, and within the much
tighter ``nominal_tolerance_deg`` on the crane as configured. The set is a box of factors on
the nominal crane, plus hoisting during the transition; ``robust_lp`` turns it into plants.

Tolerances are stated for a velocity step of the crane's v_max: on the linear model the
residual scales with the step, so a smaller step stays within them too.
"""

from __future__ import annotations

import math
from typing import Literal, Self

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator

Factors = tuple[float, float]

FACTOR_FIELDS = ("l1_factor", "m2_factor", "l_p_factor", "l_2_factor")


class RobustSpec(BaseModel):
    """Uncertainty set (factors on the nominal crane) and residual tolerances.

    ``l_p_factor`` scales the payload length with the rigging ropes l_2 kept (the hook-to-
    payload distance l_h follows); ``l_2_factor`` scales the rigging with l_p kept. Every
    factor range must contain 1: the crane as configured is a plant of its own set.

    ``vary = "jointly"`` (the default) means every combination of the factors, a box: the
    errors are independent, so a heavier payload on a mis-measured rope is as likely as
    either alone. ``"one_at_a_time"`` takes only the box's axes through the nominal crane
    (one error at a time); it is what docs/DESIGN.md section 4.8 measured (2.62 .. 3.42 s on the
    lab rig), and a profile robust to it can leave more on a combination of errors.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    l1_factor: Factors = Field(default=(0.9, 1.1), description="hoist rope length l1, measured")
    m2_factor: Factors = Field(default=(0.5, 2.0), description="payload mass m2")
    l_p_factor: Factors = Field(default=(0.75, 1.25), description="payload length, l_2 kept")
    l_2_factor: Factors = Field(default=(0.9, 1.1), description="rigging rope length, l_p kept")
    vary: Literal["jointly", "one_at_a_time"] = "jointly"
    hoist_speed_mps: float = Field(
        default=0.0,
        ge=0.0,
        allow_inf_nan=False,
        description="hoisting (either direction) at up to this speed during a transition, m/s",
    )
    tolerance_deg: float = Field(
        default=0.01,
        gt=0.0,
        allow_inf_nan=False,
        description="residual DMP swing allowed on every plant of the set, v_max step, deg",
    )
    nominal_tolerance_deg: float = Field(
        default=0.0005,
        gt=0.0,
        allow_inf_nan=False,
        description="residual DMP swing allowed on the nominal crane, v_max step, deg: half "
        "of 0.001 deg, because a full move's two transitions may leave theirs in phase",
    )
    step_s: float = Field(
        default=0.02,
        gt=0.0,
        le=0.1,
        allow_inf_nan=False,
        description="acceleration sample step, s: the 20 ms control cycle, at which the drive "
        "sees the setpoint anyway",
    )
    max_duration_periods: float = Field(
        default=2.0,
        gt=0.0,
        allow_inf_nan=False,
        description="longest transition worth having, in nominal first-mode periods 2 pi / "
        "omega1 (2 = the command smoother's length); a set that needs more is infeasible",
    )

    @field_validator(*FACTOR_FIELDS)
    @classmethod
    def _factor_range(cls, value: Factors, info: ValidationInfo) -> Factors:
        low, high = value
        if not (math.isfinite(low) and math.isfinite(high)):
            raise ValueError(f"{info.field_name} bounds must be finite, got {value}")
        if not 0.0 < low <= 1.0 <= high:
            raise ValueError(
                f"{info.field_name} = {value} must satisfy 0 < low <= 1 <= high "
                "(the nominal crane belongs to its own uncertainty set)"
            )
        return value

    @model_validator(mode="after")
    def _nominal_is_tighter(self) -> Self:
        if self.nominal_tolerance_deg > self.tolerance_deg:
            raise ValueError(
                f"nominal_tolerance_deg = {self.nominal_tolerance_deg} must not exceed "
                f"tolerance_deg = {self.tolerance_deg} (the nominal crane is in the set)"
            )
        return self

    def collapsed(self, field: str) -> RobustSpec:
        """The same spec with one dimension of the set shrunk to the nominal crane."""
        if field == "hoist_speed_mps":
            return self.model_copy(update={field: 0.0})
        if field not in FACTOR_FIELDS:
            raise ValueError(f"{field} is not a dimension of the uncertainty set")
        return self.model_copy(update={field: (1.0, 1.0)})

    def dimensions(self) -> tuple[str, ...]:
        """The dimensions that are not already at the nominal crane."""
        wide = [name for name in FACTOR_FIELDS if getattr(self, name) != (1.0, 1.0)]
        return (*wide, "hoist_speed_mps") if self.hoist_speed_mps > 0 else tuple(wide)
