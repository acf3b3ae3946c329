"""What the sway observer reports of one axis: the view every client reads.

Kept apart from the observer itself (``gateway.control.sway_observer``, which carries the
modal state and its plant) so that the API process, which only shows the estimate, does
not need the observer's arithmetic to decode it.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

SwaySource = Literal["speed", "frequency", "setpoint"]
SOURCES: tuple[SwaySource, ...] = ("speed", "frequency", "setpoint")


class SwayState(BaseModel):
    """One axis's estimated swing in its plane (degrees)."""

    model_config = ConfigDict(frozen=True)

    hook_deg: float = Field(default=0.0, description="the hook's angle theta1 now")
    payload_deg: float = Field(
        default=0.0, description="the payload's (DMP's) angle theta1 + theta2 now"
    )
    amplitude_deg: float = Field(
        default=0.0,
        description="the payload's swing envelope: the largest angle the free swing reaches "
        "once its two modes come into phase",
    )
    uncertainty_deg: float = Field(
        default=0.0,
        description="how far the estimate may be off (the envelope of its error): open loop "
        "it grows with the time since the motion that excited the swing; with a swing sensor "
        "it is two standard deviations of the filter's error",
    )
    trusted: bool = Field(
        default=False,
        description="the uncertainty is below the swing itself, so a correction acting on "
        "the estimate removes swing rather than adds it",
    )
    source: SwaySource = Field(
        default="setpoint",
        description="the motion the estimate is propagated from: the measured speed, the "
        "drive's actual frequency, or (where the map carries neither) the setpoint",
    )
    sensor: bool = Field(
        default=False, description="a swing sensor's reading corrected the estimate this cycle"
    )
    known: bool = Field(
        default=False,
        description="a model to propagate: false before the first valid rope length (and "
        "after a payload change), when the estimate restarts from rest",
    )
