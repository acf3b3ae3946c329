"""The shaping methods: one row each, from which everything that lists them derives.

The profile's method names, the CLI's choices, `compare` and its mismatch table, the API's
query parameters, the supervisor's payload plans and the dashboard all read this registry,
so a new closed-form method is one shaper class and one row here. A row says which profile
table the method plans from (None: closed form), and how to build it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

from gateway.physics.params import CraneParams
from gateway.shaping.methods import (
    ErlShaper,
    NoShaper,
    Shaper,
    SmootherShaper,
    TrapezoidShaper,
    ZvZvShaper,
)
from gateway.shaping.optimal_shaper import OptimalShaper
from gateway.shaping.robust_shaper import RobustShaper


@dataclass(frozen=True)
class Method:
    name: str
    label: str
    table: str | None  # the profile table it plans from ("erl", "erl_paper", "robust", ...)
    build: Callable[[CraneParams, Any], Shaper]


METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method(
            "erl", "ERL, exact two-pulse relation", "erl", lambda c, t: ErlShaper(c, t, "exact")
        ),
        Method(
            "erl-paper",
            "ERL, the paper's printed relation",
            "erl_paper",
            lambda c, t: ErlShaper(c, t, "paper"),
        ),
        Method("robust", "robust over the profile's uncertainty set", "robust", RobustShaper),
        Method(
            "optimal",
            "minimum time, both modes nulled (braking allowed)",
            "optimal",
            OptimalShaper,
        ),
        Method("zv-zv", "ZV-ZV input shaper (eq. 14)", None, lambda c, _: ZvZvShaper(c)),
        Method(
            "smoother", "Huang's command smoother (eq. 15)", None, lambda c, _: SmootherShaper(c)
        ),
        Method("trapezoid", "plain drive ramp at a_max", None, lambda c, _: TrapezoidShaper(c)),
        Method("none", "unshaped step", None, lambda c, _: NoShaper(c)),
    )
}
METHOD_NAMES: tuple[str, ...] = tuple(METHODS)
ShaperName = Literal[METHOD_NAMES]  # type: ignore[valid-type]
TABLE_OF_METHOD: dict[str, str] = {m.name: m.table for m in METHODS.values() if m.table}
TABLE_KEYS: tuple[str, ...] = tuple(dict.fromkeys(TABLE_OF_METHOD.values()))


class MissingTable(ValueError):
    """A table-driven method was asked for but the profile holds no solved table for it."""


def make_shaper(name: str, crane: CraneParams, **tables: Any) -> Shaper:
    """The shaper called ``name`` for ``crane``; table-driven methods take theirs from
    ``tables`` (keyword = profile table key, as ``Payload.tables`` holds them)."""
    method = METHODS.get(name)
    if method is None:
        raise ValueError(f"unknown shaping method '{name}' (known: {', '.join(METHOD_NAMES)})")
    table = None
    if method.table is not None:
        table = tables.get(method.table)
        if table is None:
            raise MissingTable(
                f"method '{name}' needs a solved {method.table} table: run `crane-gateway erl "
                f"solve`{f' --{name}' if name in ('robust', 'optimal') else ''}"
            )
    return method.build(crane, table)
