"""Anti-sway quality over the rope-length range, every method, on the nonlinear model.

Any profile and payload. Where the payload has no current `erl` table (the industrial
example ships unsolved), the bench solves one into a temporary copy of the profile and
prints how long that took; the paper's relation is tried too and reported where it has
no feasible table.

Part 1, per rope length (the `erl` table's grid and 3 points inside every interval):
every method runs press -> cruise 10 s -> release with the ideal drive; printed are the
transition time, the two-mode limit there (both modes nulled on the linear model, |a| <=
a_max, braking allowed: ``transition_lp``, 10 ms steps) and the ratio, peak
acceleration, residual DMP swing after the acceleration and after the stop (max |theta1 +
theta2| over the 10 s after the velocity stops changing) and the worse of the two as a
ratio of the unshaped step's residual at that length (the `none` row's, after its
acceleration). The paper's own method (`erl-paper` with its PSO table) is the baseline row
where the payload has its table.

Part 2, model mismatch at the ends and the middle of the range: each method planned for
the profile's crane, swung on the plants of gateway.planning.mismatch.PlantSet.

Targets (docs/DESIGN.md section 8): `erl` residual <= 3e-4 of the unshaped step's at every
length checked (0.001 deg on the lab rig), acceleration within a_max, each transition no
longer than the paper's method at the same length where that method has a table; where
the payload has an `optimal` table (``--optimal`` solves one), `optimal` within 1.03x the
limit and <= 0.0005 deg after each transition at every length. Part 2
has no target yet (the robust method's will be <= 0.01 deg on that set); its worst per
method is summarised with the smoother's, the slow method that shrugs mismatch off.

    python bench/antisway.py [--profile plc_profiles/lab-rig-modbus.toml] [--payload 0]
        [--robust] [--optimal]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gateway.analysis.compare import comparison_shapers
from gateway.analysis.metrics import MoveMetrics, measure, plan_cycle, simulate_moves
from gateway.analysis.mismatch_report import format_mismatch
from gateway.payloads import Payload
from gateway.physics.optimal_table import MAX_LIMIT_RATIO, TARGET_DEG, limit_s
from gateway.planning.freshness import table_problem
from gateway.planning.mismatch import MismatchTable, PlantSet, mismatch_table
from gateway.planning.residual_check import TARGET_RATIO, dense_lengths
from gateway.planning.solve_tables import SolveRequest, solve_tables
from gateway.planning.table_solve import TableCheckFailed
from gateway.profiles import Profile, load_profile, update_profile_file

CRUISE_S = 10.0
BETWEEN = 3  # checked points inside every grid interval
LENGTHS_PER_BATCH = 8  # bounds memory: a batch holds every method's whole move at 1 ms
BASELINE = "erl-paper"


def payload_with_tables(
    profile_path: str, payload_id: int, robust: bool, optimal: bool = False
) -> tuple[Payload, list[str]]:
    """The payload, with its tables solved into a temporary copy if it has no current erl
    table (or, with ``robust`` / ``optimal``, to solve those too); and what was done, for
    the report."""
    profile = load_profile(profile_path)
    payload = _payload(profile, payload_id)
    erl_ok = payload.table("erl") is not None and table_problem(payload, "erl") is None
    if erl_ok and not robust and not optimal:
        return payload, []
    why = "no erl table" if payload.table("erl") is None else table_problem(payload, "erl")
    with tempfile.TemporaryDirectory(prefix="antisway-") as tmp:
        copy = Path(tmp) / Path(profile_path).name
        shutil.copy(profile_path, copy)
        done = []
        if robust or optimal:
            started = time.perf_counter()
            request = SolveRequest(
                relation="exact", payload_id=payload_id, robust=robust, optimal=optimal
            )
            update_profile_file(copy, solve_tables(load_profile(copy), request).tables)
            which = " and ".join(["erl"] + ["robust"] * robust + ["optimal"] * optimal)
            done.append(f"payload {payload_id}: {which} solved in {_since(started)}")
            return _payload(load_profile(copy), payload_id), done
        done.append(f"payload {payload_id}: {why}; solving into a temporary copy")
        for relation in ("exact", "paper"):
            started = time.perf_counter()
            request = SolveRequest(relation=relation, payload_id=payload_id)
            try:
                solved = solve_tables(load_profile(copy), request)
            except TableCheckFailed as error:
                raise SystemExit(f"erl solve failed: {error}") from None
            update_profile_file(copy, solved.tables)
            done.append(f"{relation} relation solved in {_since(started)}")
            done.extend(solved.notes)  # the paper's relation where it has no table
        return _payload(load_profile(copy), payload_id), done


def _since(started: float) -> str:
    return f"{time.perf_counter() - started:.1f} s"


def _payload(profile: Profile, payload_id: int) -> Payload:
    payload = profile.payload(payload_id)
    if payload is None:
        raise SystemExit(f"no payload {payload_id} in profile '{profile.name}'")
    return payload


@dataclass(frozen=True)
class LengthRows:
    """Every method's measured cycle at one rope length, in comparison order."""

    l1: float
    on_grid: bool
    rows: dict[str, MoveMetrics]
    infeasible: dict[str, str]
    limit_s: float  # the two-mode limit of the v_max step here

    def over_limit(self, method: str) -> float:
        return self.rows[method].transition_s / self.limit_s

    @property
    def unshaped(self) -> float:
        """Residual (deg) of the unshaped v_max step: `none` after its acceleration."""
        return self.rows["none"].cruise_residual_dmp_deg

    def ratio(self, method: str) -> float:
        row = self.rows[method]
        return max(row.cruise_residual_dmp_deg, row.residual_dmp_deg) / self.unshaped


def measure_lengths(payload: Payload, lengths: np.ndarray, grid: np.ndarray) -> list[LengthRows]:
    crane = payload.crane
    measured: list[LengthRows] = []
    for start in range(0, len(lengths), LENGTHS_PER_BATCH):
        plans, keys = [], []
        infeasible: dict[float, dict[str, str]] = {}
        for l1 in map(float, lengths[start : start + LENGTHS_PER_BATCH]):
            infeasible[l1] = {}
            for label, shaper in comparison_shapers(payload, l1)[0]:
                try:
                    plans.append(plan_cycle(shaper, crane, l1, CRUISE_S))
                except ValueError as error:  # eq. (13) near its ends, or a table's point
                    infeasible[l1][label] = str(error)
                    continue
                keys.append((label, shaper, l1))
        moves = simulate_moves(crane, plans, [k[2] for k in keys])
        rows: dict[float, dict[str, MoveMetrics]] = {l1: {} for l1 in infeasible}
        for (label, shaper, l1), move in zip(keys, moves, strict=True):
            rows[l1][label] = measure(shaper, crane, l1, move)
        for l1 in rows:
            hint = measured[-1].limit_s if measured else None
            on_grid = bool(np.any(np.isclose(l1, grid)))
            limit = limit_s(crane, l1, hint)
            measured.append(LengthRows(l1, on_grid, rows[l1], infeasible[l1], limit))
    return measured


def print_lengths(measured: list[LengthRows]) -> None:
    print(
        f"{'l1 m':>6} {'grid':>4}  {'method':<16} {'t_trans s':>9} {'limit s':>7} "
        f"{'/limit':>6} {'a_max':>7} "
        f"{'res acc°':>9} {'res stop°':>9} {'max DMP°':>8} {'res/step':>9}"
    )
    for length in measured:
        on_grid = "yes" if length.on_grid else "mid"
        order = [*length.rows, *length.infeasible]
        order = sorted(order, key=lambda label: label != BASELINE)  # baseline first
        for label in order:
            if label in length.infeasible:
                print(
                    f"{length.l1:>6.3f} {on_grid:>4}  {label:<16} infeasible: the table's profile"
                )
                continue
            r = length.rows[label]
            accel = "step" if r.max_accel == float("inf") else f"{r.max_accel:.3f}"
            tag = " (baseline)" if label == BASELINE else ""
            print(
                f"{length.l1:>6.3f} {on_grid:>4}  {label:<16} {r.transition_s:>9.3f} "
                f"{length.limit_s:>7.3f} {length.over_limit(label):>6.3f} {accel:>7} "
                f"{r.cruise_residual_dmp_deg:>9.5f} {r.residual_dmp_deg:>9.5f} "
                f"{r.max_dmp_deg:>8.3f} {length.ratio(label):>9.2e}{tag}"
            )
        print()


def target_failures(measured: list[LengthRows], a_max: float) -> list[str]:
    failures = []
    for length in measured:
        l1 = length.l1
        if "erl" in length.infeasible:
            failures.append(f"l1 {l1:.3f}: erl cannot plan: {length.infeasible['erl']}")
            continue
        erl = length.rows["erl"]
        if length.ratio("erl") > TARGET_RATIO:
            after = "stop" if erl.residual_dmp_deg > erl.cruise_residual_dmp_deg else "acceleration"
            failures.append(
                f"l1 {l1:.3f}: erl residual after the {after} {length.ratio('erl'):.2e} of the "
                f"unshaped step's > {TARGET_RATIO:.0e}"
            )
        if erl.max_accel > a_max * (1 + 1e-9):
            failures.append(f"l1 {l1:.3f}: erl acceleration {erl.max_accel:.4f} > a_max")
        baseline = length.rows.get(BASELINE)
        if baseline is not None and erl.transition_s > baseline.transition_s + 1e-9:
            failures.append(
                f"l1 {l1:.3f}: erl transition {erl.transition_s:.3f} s longer than the "
                f"paper's {baseline.transition_s:.3f} s"
            )
        failures.extend(_optimal_failures(length, a_max))
    return failures


def _optimal_failures(length: LengthRows, a_max: float) -> list[str]:
    """`optimal`'s targets at one length, where the payload has its table."""
    where = f"l1 {length.l1:.3f}: optimal"
    if "optimal" in length.infeasible:
        return [f"{where} cannot plan: {length.infeasible['optimal']}"]
    row = length.rows.get("optimal")
    if row is None:
        return []
    failures = []
    if length.over_limit("optimal") > MAX_LIMIT_RATIO:
        failures.append(f"{where} takes {length.over_limit('optimal'):.3f}x the limit")
    if row.cruise_residual_dmp_deg > TARGET_DEG:
        failures.append(f"{where} leaves {row.cruise_residual_dmp_deg:.5f} deg after a transition")
    if row.max_accel > a_max * (1 + 1e-6):
        failures.append(f"{where} acceleration {row.max_accel:.4f} > a_max")
    return failures


def print_summary(
    measured: list[LengthRows], tables: list[MismatchTable], failures: list[str]
) -> None:
    has_baseline = any(BASELINE in length.rows for length in measured)
    present = {label for length in measured for label in length.rows}
    methods = [m for m in ("erl", BASELINE, "robust", "optimal", "none") if m in present]
    print("summary (per-length cycles)" + "".join(f"{m:>14}" for m in methods))
    figures: dict[str, list[float]] = {
        "worst residual DMP (deg)": [],
        "worst res / unshaped step": [],
        "longest transition (s)": [],
        "worst t / limit": [],
    }
    for method in methods:
        lengths = [length for length in measured if method in length.rows]
        rows = [length.rows[method] for length in lengths]
        figures["worst residual DMP (deg)"].append(
            max(max(r.cruise_residual_dmp_deg, r.residual_dmp_deg) for r in rows)
        )
        figures["worst res / unshaped step"].append(max(x.ratio(method) for x in lengths))
        figures["longest transition (s)"].append(max(r.transition_s for r in rows))
        figures["worst t / limit"].append(max(x.over_limit(method) for x in lengths))
    for title, values in figures.items():
        print(f"  {title:<25}" + "".join(f"{value:>14.5g}" for value in values))
    if has_baseline:
        speed = max(
            x.rows["erl"].transition_s / x.rows[BASELINE].transition_s
            for x in measured
            if BASELINE in x.rows
        )
        print(f"  {'worst t_erl / t_paper':<25}{speed:>14.3f}")
    timed = ", t_erl <= t_paper" if has_baseline else " (no erl-paper table to time against)"
    optimal = (
        f"; optimal <= {MAX_LIMIT_RATIO}x the limit, <= {TARGET_DEG} deg per transition"
        if "optimal" in present
        else ""
    )
    print(
        f"  target: erl residual <= {TARGET_RATIO:.0e} of the unshaped step at "
        f"{len(measured)} rope lengths, a <= a_max{timed}{optimal}: "
        f"{'MET' if not failures else 'NOT MET'}"
    )
    for failure in failures:
        print("  - " + failure)
    print("summary (model mismatch: worst over the plants, transition time; no target yet)")
    names = dict.fromkeys(m.method for table in tables for m in table.methods)
    for name in names:
        cells = []
        for table in tables:
            row = next((m for m in table.methods if m.method == name), None)
            cell = "left out" if row is None else f"{row.worst_deg:.4f}° {row.transition_s:.2f} s"
            cells.append(f"l1 {table.l1:.2f}: {cell:<18}")
        print(f"  {name:<16}" + "  ".join(cells).rstrip())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default="plc_profiles/lab-rig-modbus.toml")
    parser.add_argument("--payload", type=int, default=0, help="payload id (default 0)")
    parser.add_argument(
        "--robust",
        action="store_true",
        help="solve the payload's robust table into a temporary copy first (1-3 min), so "
        "`robust` is measured with the rest",
    )
    parser.add_argument(
        "--optimal",
        action="store_true",
        help="solve the payload's optimal table into a temporary copy first (5-40 s), so "
        "`optimal` is measured with the rest",
    )
    args = parser.parse_args()
    started = time.perf_counter()
    payload, solved = payload_with_tables(args.profile, args.payload, args.robust, args.optimal)
    crane = payload.crane
    erl_table = payload.table("erl")
    assert erl_table is not None
    grid = np.asarray(erl_table.l1)
    lengths = dense_lengths(grid, BETWEEN)
    print(f"profile {args.profile}, payload {payload.id} ({payload.name})")
    print(
        f"  v_max {crane.v_max} m/s, a_max {crane.a_max} m/s^2, l1 {crane.l1_min}..{crane.l1_max} m"
    )
    for line in solved:
        print("  " + line)

    simulated = time.perf_counter()
    measured = measure_lengths(payload, lengths, grid)
    moves = sum(len(length.rows) for length in measured)
    elapsed = time.perf_counter() - simulated
    print(
        f"\npart 1: {moves} moves at {len(lengths)} rope lengths (grid and {BETWEEN} between "
        f"every two points), 1 ms RK4, nonlinear model, in {elapsed:.1f} s\n"
    )
    print_lengths(measured)

    simulated = time.perf_counter()
    mismatch_lengths = (crane.l1_min, 0.5 * (crane.l1_min + crane.l1_max), crane.l1_max)
    plants = PlantSet.of_spec(load_profile(args.profile).shaping.robust)
    tables = [mismatch_table(payload, l1, plants) for l1 in mismatch_lengths]
    print(f"part 2: model mismatch in {time.perf_counter() - simulated:.1f} s\n")
    for table in tables:
        print(format_mismatch(table) + "\n")

    failures = target_failures(measured, crane.a_max)
    print_summary(measured, tables, failures)
    print(f"bench run in {time.perf_counter() - started:.1f} s")
    return 0 if not failures else 1


if __name__ == "__main__":
    raise SystemExit(main())
