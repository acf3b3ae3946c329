"""Numbers in configuration: finite, strictly typed, within what real cranes do.

A profile value drives a crane, so a value no crane has is refused where it is entered,
naming the field, instead of being obeyed:

- ``Real`` is a finite float. NaN and infinity are refused because a timeout of infinity
  never expires (a frozen PLC heartbeat would raise nothing) and NaN fails every
  comparison a check makes. It is strict: ``true`` and ``"1"`` are refused (JSON and TOML
  have numbers, a bool or a string where one belongs is a mistake), but an integer is
  taken, because TOML writes 50 kg as ``m1 = 50``.
- ``Count`` and ``Flag`` are the strict int and bool.
- ``Bound`` is a plausible range and its unit; ``Bound.field`` makes the pydantic field
  and writes the range into its description, so the documented range is the enforced one.
- ``Refusal`` reports a cross-field problem at every field involved, so that a REST client
  (and the one-line message of a profile file) points at a value to change.

The shared ranges below serve the crane, the payload recipes and the simulated drive alike.
Lengths and the payload mass have no positive minimum: a vanishing payload is the hook
alone, a limit in which the double-pendulum model still holds (and which tests check).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any

from pydantic import AllowInfNan, Field, Strict, ValidationError
from pydantic_core import InitErrorDetails, PydanticCustomError, PydanticUndefined

Real = Annotated[float, Strict(), AllowInfNan(False)]
Count = Annotated[int, Strict()]
Flag = Annotated[bool, Strict()]
Loc = tuple[str | int, ...]


@dataclass(frozen=True)
class Bound:
    """A closed range [low, high], or (low, high] with ``low_open`` (a mass of exactly 0)."""

    low: float
    high: float
    unit: str
    low_open: bool = False

    def field(self, what: str, default: Any = PydanticUndefined) -> Any:
        """A pydantic field within this range whose description states the range."""
        lower: dict[str, Any] = {"gt": self.low} if self.low_open else {"ge": self.low}
        bracket = "(" if self.low_open else "["
        span = f"{bracket}{self.low:g}, {self.high:g}] {self.unit}"
        return Field(default, le=self.high, description=f"{what}; {span}", **lower)


PAYLOAD_LENGTH = Bound(0, 50, "m", low_open=True)
SLING_LENGTH = Bound(0, 50, "m", low_open=True)
HOOK_MASS = Bound(0.01, 50_000, "kg")
PAYLOAD_MASS = Bound(0, 500_000, "kg", low_open=True)
GRAVITY = Bound(9.7, 9.9, "m/s^2")  # 9.78 at the equator to 9.83 at the poles
ROPE_LENGTH = Bound(0.05, 200, "m")
TROLLEY_SPEED = Bound(0.01, 5, "m/s")
# A travel drive accelerates through its driven wheels' adhesion: steel on a dry steel rail
# transmits at most about 0.2 g of the load on the driven wheels, and a crane drives half of
# its wheels as a rule, so beyond 0.2 * 0.5 * 9.81 = 0.98 m/s^2 the wheels slip and the
# trolley no longer follows the plan (crane drives are sized for 0.1-0.6 m/s^2).
TROLLEY_ACCELERATION = Bound(0.01, 1.0, "m/s^2")
HOIST_SPEED = Bound(0.01, 5, "m/s")
HZ_PER_MPS = Bound(5, 1000, "Hz per m/s")  # 50 Hz = 10 m/s .. 50 Hz = 0.05 m/s
DRIVE_FREQUENCY = Bound(5, 650, "Hz")  # trolley drives top out at 599-650 Hz
RAMP_TIME = Bound(0, 600, "s")  # a drive's ramp time; drives set 0-3600 s, cranes a few s


class Refusal:
    """Cross-field problems of one model, each reported at every field involved.

    Raised as a pydantic ValidationError from a model validator, its locations nest under
    the model's own (pydantic prefixes them), so ``control.request_timeout_s`` is named,
    not just ``control``.
    """

    def __init__(self, model: str) -> None:
        self._model = model
        self._errors: list[InitErrorDetails] = []

    def add(self, message: str, *fields: tuple[str | Loc, Any]) -> None:
        """Refuse ``message`` at each (location, value) of ``fields``."""
        error = PydanticCustomError("cross_field", message)
        for loc, value in fields:
            where = loc if isinstance(loc, tuple) else (loc,)
            self._errors.append(InitErrorDetails(type=error, loc=where, input=value))

    def raise_any(self) -> None:
        if self._errors:
            raise ValidationError.from_exception_data(self._model, self._errors)
