"""Model mismatch: every method planned for the crane the gateway believes in, swung on
the cranes it may really be.

The gateway plans from its profile: the rope length the encoder reports, the payload's
mass, length and rigging as the rigger entered them. None of these is exact, and a method
that cancels both swing modes exactly on the nominal model leaves swing on any other
(docs/DESIGN.md section 4.8). This use case measures how much: each method's v_max step is
planned once for the nominal crane at the nominal rope length, then simulated on the
nonlinear model of every plant of a ``PlantSet`` (all methods x plants in one batch). A
rope-length error means the plant swings on a rope of l1 x factor while the plan was made
for l1.

The measure is the one of ``residual_check`` (max |theta1 + theta2| over 10 s after the
velocity stops changing, ideal drive), so the nominal plant's column is the residual the
table check reports.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Self

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from gateway.analysis.compare import comparison_shapers
from gateway.payloads import Payload
from gateway.physics.integrate import simulate
from gateway.physics.model import DmpModel
from gateway.physics.optimal_table import limit_s
from gateway.physics.params import CraneParams
from gateway.physics.robust_spec import RobustSpec
from gateway.planning.residual_check import CHECK_STEP_S, WINDOW_S
from gateway.shaping.shape import TransitionShape

Range = tuple[float, float]
PARAMETERS: tuple[str, ...] = ("l1", "m2", "l_p", "l_2")


class PlantSet(BaseModel):
    """How far each plant parameter may lie from the profile's value, as (low, high) factors.

    Defaults: the uncertainty set of docs/DESIGN.md section 4.8 (rope length +-10 %, payload mass
    half to double, payload length +-25 %, rigging +-10 %), the set the robust method is
    to be held to.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    l1_factor: Range = Field(default=(0.9, 1.1), description="hook rope length l1")
    m2_factor: Range = Field(default=(0.5, 2.0), description="payload mass m2")
    l_p_factor: Range = Field(default=(0.75, 1.25), description="payload length l_p")
    l_2_factor: Range = Field(default=(0.9, 1.1), description="rigging rope length l_2")

    @model_validator(mode="after")
    def _contains_nominal(self) -> Self:
        for name in PARAMETERS:
            low, high = self.factors(name)
            if not 0 < low <= 1 <= high:
                raise ValueError(f"{name}_factor ({low}, {high}) must satisfy 0 < low <= 1 <= high")
        return self

    @classmethod
    def of_spec(cls, spec: RobustSpec) -> PlantSet:
        """The corners of the profile's own [shaping.robust] set: what `robust` is held to."""
        return cls(**{name: getattr(spec, name) for name in cls.model_fields})

    def factors(self, name: str) -> Range:
        value: Range = getattr(self, f"{name}_factor")
        return value

    def perturbations(self) -> list[Perturbation]:
        """The nominal plant, every parameter at each end alone, then every corner of the box.

        Corners where a factor is 1 repeat an earlier plant and are listed once.
        """
        nominal = Perturbation()
        singles = [
            Perturbation(**{name: factor})
            for name in PARAMETERS
            for factor in self.factors(name)
            if factor != 1.0
        ]
        corners = [
            Perturbation(**dict(zip(PARAMETERS, combo, strict=True)))
            for combo in itertools.product(*(self.factors(name) for name in PARAMETERS))
        ]
        return list(dict.fromkeys([nominal, *singles, *corners]))

    def describe(self) -> str:
        """One line for a report header: 'l1 x0.9..1.1, m2 x0.5..2, ...'."""
        ranges = {name: self.factors(name) for name in PARAMETERS}
        return ", ".join(f"{name} x{low:g}..{high:g}" for name, (low, high) in ranges.items())


@dataclass(frozen=True)
class Perturbation:
    """One plant: each parameter as a factor of the profile's value."""

    l1: float = 1.0
    m2: float = 1.0
    l_p: float = 1.0
    l_2: float = 1.0

    @property
    def label(self) -> str:
        factors = {name: getattr(self, name) for name in PARAMETERS}
        changed = [f"{name} x{factor:g}" for name, factor in factors.items() if factor != 1.0]
        return " ".join(changed) or "nominal"

    def rigging_problem(self, crane: CraneParams) -> str | None:
        """Why this plant cannot exist (rigging too short to reach the payload's ends)."""
        assert crane.l_2 is not None  # derived on validation
        l_2, half = crane.l_2 * self.l_2, crane.l_p * self.l_p / 2
        if l_2 > half:
            return None
        return f"rigging l_2 {l_2:.3f} m does not reach the payload's ends (l_p/2 {half:.3f} m)"

    def plant(self, crane: CraneParams) -> CraneParams:
        """The crane with this plant's payload; the rigging keeps its rope length l_2, so a
        longer payload hangs higher (l_h follows from l_2 and l_p)."""
        assert crane.l_2 is not None
        fields = crane.model_dump(exclude={"l_h"})
        fields.update(m2=crane.m2 * self.m2, l_p=crane.l_p * self.l_p, l_2=crane.l_2 * self.l_2)
        return CraneParams.model_validate(fields)


class MismatchPlant(BaseModel):
    """A plant of the table: its label and factors."""

    label: str
    l1: float
    m2: float
    l_p: float
    l_2: float


class MethodMismatch(BaseModel):
    """One method's residual DMP swing (deg) on each plant, in the table's plant order."""

    method: str
    transition_s: float
    residual_deg: list[float]
    worst_deg: float
    worst_plant: str


class MismatchTable(BaseModel):
    """Every applicable method against every plant of the set, at one rope length."""

    l1: float
    v_max: float
    limit_s: float = Field(description="the two-mode minimum-time limit of the step at l1, s")
    payload_id: int
    payload_name: str
    plant_set: PlantSet
    plants: list[MismatchPlant]
    methods: list[MethodMismatch]
    notes: list[str]


def mismatch_table(payload: Payload, l1: float, plant_set: PlantSet | None = None) -> MismatchTable:
    """Residual swing of each method's v_max step, planned at ``l1`` on the nominal crane,
    on every plant of ``plant_set`` (default: the uncertainty set of docs/DESIGN.md section 4.8).

    A method that cannot plan at l1, and a plant that cannot exist, are left out with a note.
    """
    plant_set = plant_set or PlantSet()
    crane = payload.crane
    crane.check_rope_length(l1)
    named, notes = comparison_shapers(payload, l1)
    methods: list[tuple[str, TransitionShape]] = []
    for label, shaper in named:
        try:
            methods.append((label, shaper.transition(l1)))
        except ValueError as error:
            notes.append(f"{label}: left out, {error}")
    perturbations: list[Perturbation] = []
    for perturbation in plant_set.perturbations():
        problem = perturbation.rigging_problem(crane)
        if problem is None:
            perturbations.append(perturbation)
        else:
            notes.append(f"plant {perturbation.label}: skipped, {problem}")
    residual = _step_residuals(crane, l1, [shape for _, shape in methods], perturbations)
    labels = [p.label for p in perturbations]
    rows = []
    for (label, shape), row in zip(methods, np.degrees(residual), strict=True):
        worst = int(np.argmax(row))
        rows.append(
            MethodMismatch(
                method=label,
                transition_s=shape.duration,
                residual_deg=[float(x) for x in row],
                worst_deg=float(row[worst]),
                worst_plant=labels[worst],
            )
        )
    return MismatchTable(
        l1=l1,
        v_max=crane.v_max,
        limit_s=limit_s(crane, l1),
        payload_id=payload.id,
        payload_name=payload.name,
        plant_set=plant_set,
        plants=[
            MismatchPlant(label=p.label, l1=p.l1, m2=p.m2, l_p=p.l_p, l_2=p.l_2)
            for p in perturbations
        ],
        methods=rows,
        notes=notes,
    )


def _step_residuals(
    crane: CraneParams,
    l1: float,
    shapes: list[TransitionShape],
    perturbations: list[Perturbation],
) -> np.ndarray:
    """Residual DMP swing (rad), shape (methods, plants), from one batch integration.

    Column m * P + p is method m's step, planned for ``crane`` at ``l1``, on plant p.
    """
    n_plants = len(perturbations)
    ends = np.array([shape.duration for shape in shapes])
    n = int(np.ceil((ends.max(initial=0.0) + WINDOW_S) / CHECK_STEP_S)) + 1
    t = np.arange(n, dtype=np.float64) * CHECK_STEP_S
    velocity = crane.v_max * np.stack([shape.values(t) for shape in shapes], axis=1)
    position = crane.v_max * np.stack([shape.displacements(t) for shape in shapes], axis=1)
    plants = [p.plant(crane) for p in perturbations] * len(shapes)
    lengths = np.tile([l1 * p.l1 for p in perturbations], len(shapes))
    swing = simulate(
        DmpModel.for_plants(plants, lengths),
        np.repeat(velocity, n_plants, axis=1),
        CHECK_STEP_S,
        position=np.repeat(position, n_plants, axis=1),
    )
    start = np.repeat(ends, n_plants)[None, :]
    window = (t[:, None] >= start - 1e-12) & (t[:, None] <= start + WINDOW_S + 1e-12)
    residual = np.where(window, np.abs(swing.dmp_angle), 0.0).max(axis=0)
    return residual.reshape(len(shapes), n_plants)
