"""Payload recipes: the beams and moulds one crane carries, each with its own tables.

The equivalent rope length depends on the payload (its length, rigging and mass move both
swing modes), so a profile lists every payload the crane carries and the tables solved for
each. Payload 0 is the one the profile's ``[crane]`` section describes, as every profile did
before recipes existed; recipes 1-15 override its payload fields (and, where a payload needs
it, the speed and acceleration limits) on the same hook, ropes and trolley.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, Protocol, Self, overload

from pydantic import BaseModel, ConfigDict, Field, model_validator

from gateway.bounds import (
    PAYLOAD_LENGTH,
    PAYLOAD_MASS,
    SLING_LENGTH,
    TROLLEY_ACCELERATION,
    TROLLEY_SPEED,
    Count,
    Real,
)
from gateway.physics.erl_table import ErlTable
from gateway.physics.optimal_table import OptimalTable
from gateway.physics.params import CraneParams
from gateway.physics.robust_table import RobustTable

MAX_PAYLOAD_ID = 15  # four bits of the PLC's status word
Table = ErlTable | RobustTable | OptimalTable


class RecipeAxis(BaseModel):
    """A recipe on a further travel axis (``[payloads.bridge]``, ``[payloads.axes.<name>]``):
    its extent in that axis's plane, own limits there, tables."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    l_p: Real = PAYLOAD_LENGTH.field("the payload's extent in the axis's plane")
    v_max: Real | None = TROLLEY_SPEED.field("own cruise speed on the axis", None)
    a_max: Real | None = TROLLEY_ACCELERATION.field("own acceleration limit on the axis", None)
    erl: ErlTable | None = None
    erl_paper: ErlTable | None = None
    robust: RobustTable | None = None
    optimal: OptimalTable | None = None


class PayloadRecipe(BaseModel):
    """One payload besides payload 0: geometry, mass, optional own limits and tables."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    id: Count = Field(ge=1, le=MAX_PAYLOAD_ID, description="the id the PLC selects it by")
    name: str = Field(min_length=1, max_length=64)
    l_p: Real = PAYLOAD_LENGTH.field("payload length")
    l_2: Real | None = SLING_LENGTH.field("rigging rope length", None)
    l_h: Real | None = SLING_LENGTH.field("hook-to-payload distance", None)
    m2: Real = PAYLOAD_MASS.field("payload mass")
    v_max: Real | None = TROLLEY_SPEED.field("own cruise speed", None)
    a_max: Real | None = TROLLEY_ACCELERATION.field("own acceleration limit", None)
    erl: ErlTable | None = None
    erl_paper: ErlTable | None = None
    robust: RobustTable | None = None
    optimal: OptimalTable | None = None
    bridge: RecipeAxis | None = Field(
        default=None,
        description="the bridge plane on a two-axis crane; without it, payload 0's extent "
        "there and the bridge's limits, and no tables",
    )
    axes: dict[str, RecipeAxis] = Field(
        default_factory=dict, description="further travel axes' planes, as for the bridge"
    )

    @model_validator(mode="after")
    def _geometry_given(self) -> Self:
        if self.l_2 is None and self.l_h is None:
            raise ValueError("give l_2 (rigging rope length) or l_h (hook-to-payload distance)")
        return self

    def crane_on(self, crane: CraneParams) -> CraneParams:
        """The crane with this payload on its hook (validated like any crane)."""
        fields: dict[str, Any] = crane.model_dump(exclude={"l_2", "l_h"})
        fields.update(
            l_p=self.l_p,
            l_2=self.l_2,
            l_h=self.l_h,
            m2=self.m2,
            v_max=self.v_max or crane.v_max,
            a_max=self.a_max or crane.a_max,
        )
        return CraneParams.model_validate(fields)

    def axis_plane(self, axis: str) -> tuple[RecipeAxis | None, str]:
        """This recipe's own settings on travel axis ``axis`` (not the trolley) and where
        they live in the recipe."""
        if axis == "bridge":
            return self.bridge, "bridge."
        return self.axes.get(axis), f"axes.{axis}."

    def on_axis(self, crane: CraneParams, axis: str, travel: AxisLike, location: str) -> Payload:
        """This payload as travel axis ``axis`` swings it (``crane``: ``crane_on`` the
        profile's; ``travel``: the axis's settings for payload 0)."""
        own, at = self.axis_plane(axis)
        plane = plane_crane(
            crane,
            own.l_p if own is not None else travel.l_p,
            (own.v_max if own is not None else None) or travel.v_max,
            (own.a_max if own is not None else None) or travel.a_max,
        )
        tables = {key: getattr(own, key, None) for key in ("erl", "erl_paper", "robust", "optimal")}
        return Payload(self.id, self.name, plane, tables, f"{location}{at}")


class AxisLike(Protocol):
    """What ``on_axis`` reads of a travel axis's settings: payload 0's extent and limits."""

    @property
    def l_p(self) -> float: ...
    @property
    def v_max(self) -> float: ...
    @property
    def a_max(self) -> float: ...


def plane_crane(crane: CraneParams, l_p: float, v_max: float, a_max: float) -> CraneParams:
    """``crane`` as seen in the other vertical plane: the payload's extent there is ``l_p``.

    The slings run from the hook to the payload's ends in the trolley's plane; seen along
    the trolley they are one link from the hook to the payload's centre, of the same
    vertical length l_h, and the payload rotates about the hook with its cross-section's
    inertia m2 l_p^2 / 12. That is the same double pendulum with a distributed mass, with
    l_h kept and l_p replaced (the sling length l_2 is derived again from the two). Valid
    for small angles, where the two planes decouple.
    """
    fields: dict[str, Any] = crane.model_dump(exclude={"l_2", "l_h", "l_p", "v_max", "a_max"})
    fields.update(l_p=l_p, l_h=crane.hook_to_dmp, v_max=v_max, a_max=a_max)
    return CraneParams.model_validate(fields)


@dataclass(frozen=True)
class Payload:
    """A payload resolved against its crane: what the planner and the supervisor use."""

    id: int
    name: str
    crane: CraneParams
    tables: dict[str, Table | None]
    location: str  # where its tables live in the profile, for messages: "" or "payloads.N."

    @overload
    def table(self, key: Literal["erl", "erl_paper"]) -> ErlTable | None: ...
    @overload
    def table(self, key: str) -> Table | None: ...
    def table(self, key: str) -> Table | None:
        return self.tables.get(key)
