"""Rebuild a published model only when what it is built from has changed.

The soft-PLC publishes its inputs and sensors as pydantic models (built when the image is
read, as of the latest 1 ms tick: ``ProcessImage.defer``), and validating six of them after
every tick was the largest part of an idle crane's tick (`bench/sim_many.py`; idle,
nothing they carry changes from one tick to the next). A ``Reused`` keeps the last
model with the field values it was built from and hands the same object back while the
new values compare equal to those: what is published is the same, at the cost of one
tuple comparison. Equal is Python's ``==`` (after identity), so 0.0 and -0.0 count as the
same value (the model keeps the sign it was built with), and a NaN computed anew as a
changed one.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Generic, TypeVar

from pydantic import BaseModel

Model = TypeVar("Model", bound=BaseModel)


class Reused(Generic[Model]):
    """One published model of type ``model``, rebuilt when its field values change."""

    def __init__(self, model: type[Model]) -> None:
        self._model = model
        self._values: tuple[Any, ...] | None = None
        self._last: Model | None = None

    def build(self, **fields: Any) -> Model:
        """``model(**fields)``, or the last one built if ``fields`` are the values it had.
        The caller passes the same fields, in the same order, every time."""
        return self.keyed(tuple(fields.values()), lambda: self._model(**fields))

    def keyed(self, values: tuple[Any, ...], build: Callable[[], Model]) -> Model:
        """``build()``, or the last model built if ``values`` (everything ``build`` reads,
        cheaper to compare than the fields it computes from them) are those it had."""
        if self._last is None or values != self._values:
            self._last = build()
            self._values = values
        return self._last
