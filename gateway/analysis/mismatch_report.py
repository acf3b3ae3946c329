"""The model-mismatch table as fixed-width text, for `compare --mismatch` and the bench."""

from __future__ import annotations

from gateway.planning.mismatch import PARAMETERS, MismatchTable
from gateway.planning.residual_check import WINDOW_S


def format_mismatch(table: MismatchTable) -> str:
    """One row per plant (its factors, then each method's residual), then the worst row
    and the transition times; the header says what was planned and what was swung."""
    widths = [max(9, len(m.method)) for m in table.methods]
    factor_head = " ".join(f"{name:>5}" for name in PARAMETERS)
    lines = [
        f"model mismatch at l1 = {table.l1:.3f} m, payload {table.payload_id} "
        f"({table.payload_name}): each method planned for the profile's crane,",
        f"swung on the nonlinear model of {len(table.plants)} plants: nominal, then "
        f"{table.plant_set.describe()}",
        "one at a time and at every corner (factors of the profile's values)",
        f"residual DMP swing (deg): max |theta1 + theta2| over {WINDOW_S:g} s after a "
        f"0 -> {table.v_max:g} m/s step",
        factor_head
        + "  "
        + " ".join(f"{m.method:>{w}}" for m, w in zip(table.methods, widths, strict=True)),
    ]
    for index, plant in enumerate(table.plants):
        factors = " ".join(f"{getattr(plant, name):>5g}" for name in PARAMETERS)
        cells = [
            f"{m.residual_deg[index]:>{w}.4f}" for m, w in zip(table.methods, widths, strict=True)
        ]
        lines.append(factors + "  " + " ".join(cells))
    label_width = len(factor_head)
    lines.append(
        f"{'worst':<{label_width}}  "
        + " ".join(f"{m.worst_deg:>{w}.4f}" for m, w in zip(table.methods, widths, strict=True))
    )
    lines.append(
        f"{'transition s':<{label_width}}  "
        + " ".join(f"{m.transition_s:>{w}.3f}" for m, w in zip(table.methods, widths, strict=True))
    )
    lines.append(
        f"{'/ limit':<{label_width}}  "
        + " ".join(
            f"{m.transition_s / table.limit_s:>{w}.3f}"
            for m, w in zip(table.methods, widths, strict=True)
        )
    )
    lines.append(
        f"two-mode limit at {table.l1:.3f} m: {table.limit_s:.3f} s (nominal plant, both modes "
        "nulled, |a| <= a_max, braking allowed)"
    )
    lines.extend(f"worst {m.method}: {m.worst_plant}" for m in table.methods)
    lines.extend(f"note: {note}" for note in table.notes)
    return "\n".join(lines)
