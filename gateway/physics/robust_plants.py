"""The sampled uncertainty set of a robust transition, and each plant's residual.

On the linear model (``modes.linear_matrices``) the swing a transition leaves in mode j of a
plant is a complex linear functional of its acceleration a(t): the DMP part of mode j
evolves as one undamped oscillator, so after the transition its amplitude is
|g_j F(omega_j)| with F(omega) = integral of a(t) exp(-i omega (t - T/2)) dt, in closed form
for piecewise-constant a(t). Hoisting makes the plant time-varying; the final state is
still linear in the samples (``HoistPlants``).

Residuals are kept in units of the set's tolerance for a v_max step, so a family's bound is
1 for the set and nominal / tolerance for the nominal crane. ``robust_lp`` asks the families
for LP rows (``weights``) and for the plants that violate the current solution
(``violators``); ``polygon`` helpers give the gauge that makes |z| <= r a linear bound.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from gateway.physics.model import DmpModel, FloatArray
from gateway.physics.modes import linear_matrices
from gateway.physics.params import CraneParams
from gateway.physics.robust_spec import FACTOR_FIELDS, Factors, RobustSpec

ComplexArray = NDArray[np.complex128]
IndexArray = NDArray[np.int64]

POLYGON_SIDES = 16
FACES = np.exp(-2j * np.pi * np.arange(POLYGON_SIDES) / POLYGON_SIDES)  # exp(-i phi_m)
INSCRIBED = math.cos(math.pi / POLYGON_SIDES)
_FACE_ANGLE = 2.0 * np.pi / POLYGON_SIDES

POINTS_PER_LOBE = 8  # sample: neighbours differ by <= (2 pi / T) / 8 in either frequency
MAX_POINTS_PER_DIMENSION = 64
SCREEN_POINTS_PER_LOBE = 512  # frequency table of the screen (see StaticPlants)
SCREEN_CHUNK = 256  # plants evaluated exactly at a time, worst screened first
HOIST_POINTS_PER_DIMENSION = 3
HOIST_SPEED_FRACTIONS = (-1.0, -0.5, 0.5, 1.0)  # of hoist_speed_mps; 0 is the static set
HOIST_STEP_RAD = 0.1  # RK4 sub-step: omega h at most this (local error ~ 1e-8)
SLACK = 1e-6  # relative: what the LP's own feasibility tolerance may leave over


def gauge(z: ComplexArray) -> FloatArray:
    """max_m Re(z exp(-i phi_m)) = |z| cos(angle to the nearest face normal).

    The gauge of the regular polygon circumscribing the unit circle: gauge(z) <= r cos(pi/P)
    puts z inside the polygon inscribed in the circle of radius r, hence |z| <= r.
    """
    angle = np.angle(z)
    return np.abs(z) * np.cos(angle - _FACE_ANGLE * np.round(angle / _FACE_ANGLE))


def faces(z: ComplexArray) -> IndexArray:
    """The face m at which the gauge of z is attained."""
    return np.round(np.angle(z) / _FACE_ANGLE).astype(np.int64) % POLYGON_SIDES


def payload_variant(crane: CraneParams, m2: float, l_p: float, l_2: float) -> CraneParams:
    """The nominal crane with its payload scaled (l_h re-derived from l_2 and l_p)."""
    assert crane.l_2 is not None
    update = {"m2": crane.m2 * m2, "l_p": crane.l_p * l_p, "l_2": crane.l_2 * l_2, "l_h": None}
    return CraneParams(**{**crane.model_dump(), **update})


def check_geometry(crane: CraneParams, spec: RobustSpec) -> None:
    """Refuse a set whose shortest rigging cannot reach the ends of its longest payload."""
    assert crane.l_2 is not None
    shortest = crane.l_2 * spec.l_2_factor[0]
    half_longest = crane.l_p * spec.l_p_factor[1] / 2
    if shortest <= half_longest:
        raise ValueError(
            f"l_2_factor {spec.l_2_factor} and l_p_factor {spec.l_p_factor} allow rigging of "
            f"{shortest:.3f} m on a payload of half-length {half_longest:.3f} m: the ropes "
            "must be longer than l_p/2; narrow one of the two ranges"
        )


def matrices(
    crane: CraneParams, l1: float, factors: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """M, K, B of the linear model for each row of factors (l1, m2, l_p, l_2)."""
    payloads, which = np.unique(factors[:, 1:], axis=0, return_inverse=True)
    mass = np.empty((len(factors), 2, 2))
    stiffness = np.empty((len(factors), 2, 2))
    inputs = np.empty((len(factors), 2))
    for p, (m2, l_p, l_2) in enumerate(payloads):
        mine = np.flatnonzero(which == p)
        model = DmpModel.for_lengths(payload_variant(crane, m2, l_p, l_2), l1 * factors[mine, 0])
        mass[mine], stiffness[mine], inputs[mine] = linear_matrices(model)
    return mass, stiffness, inputs


def modal_gains(
    mass: FloatArray, stiffness: FloatArray, inputs: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """omega (P, 2), DMP rows c^T P_j (P, 2, 2) and gains c^T P_j M^-1 B / omega_j (P, 2).

    P_j = (Q - lambda_k I) / (lambda_j - lambda_k) projects onto mode j of Q = M^-1 K and
    c = [1, 1] reads the DMP angle theta1 + theta2, so the DMP part of mode j is one
    undamped oscillator driven by (c^T P_j M^-1 B) a(t): no eigenvector normalisation.
    """
    q = np.linalg.solve(mass, stiffness)
    b = np.linalg.solve(mass, inputs[..., None])[..., 0]
    half_trace = 0.5 * (q[:, 0, 0] + q[:, 1, 1])
    det = q[:, 0, 0] * q[:, 1, 1] - q[:, 0, 1] * q[:, 1, 0]
    disc = np.sqrt(half_trace**2 - det)
    lam = np.stack([half_trace - disc, half_trace + disc], axis=1)
    c_q = q.sum(axis=1)  # c^T Q
    rows = np.empty((len(q), 2, 2))
    for j in (0, 1):
        other = lam[:, 1 - j]
        rows[:, j] = (c_q - other[:, None]) / (lam[:, j] - other)[:, None]
    omega = np.sqrt(lam)
    return omega, rows, np.einsum("pjk,pk->pj", rows, b) / omega


def kernel(omega: FloatArray, edges: FloatArray) -> ComplexArray:
    """exp(-i omega (t - T/2)) integrated over each cell between ``edges``: (..., cells).

    The phase origin at mid-transition halves how fast F(omega) turns with omega, which is
    what the screen's interpolation error depends on.
    """
    width = np.diff(edges)
    centre = 0.5 * (edges[1:] + edges[:-1]) - 0.5 * edges[-1]
    w = omega[..., None]
    return width * np.sinc(w * width / (2.0 * np.pi)) * np.exp(-1j * w * centre)


def step_edges(n: int, dt: float) -> FloatArray:
    return dt * np.arange(n + 1, dtype=np.float64)


class Plants(Protocol):
    """A family of plants sharing one residual bound (in tolerances of the set).

    ``worst_case`` families are the uncertainty set, whose worst residual the LP minimises;
    the nominal plant's bound is a fixed constraint.
    """

    bound: float
    worst_case: bool

    @property
    def size(self) -> int: ...

    def weights(self, n: int, index: IndexArray) -> ComplexArray:
        """Complex residual weights (len(index), 2, n) of n samples, in tolerances."""
        ...

    def violators(self, n: int, accel: FloatArray, limit: float) -> tuple[IndexArray, ComplexArray]:
        """Plants whose gauge sum exceeds ``limit``, with their modal residuals (k, 2)."""
        ...

    def worst(self, n: int, accel: FloatArray) -> float:
        """Largest |mode 1| + |mode 2| over the family, exactly, in tolerances."""
        ...


@dataclass
class StaticPlants:
    """Time-invariant plants: residual of mode j = gain_j F(omega_j), in closed form.

    Evaluating tens of thousands of plants exactly would cost plants x samples complex
    exponentials per LP round. The screen evaluates F on a fine frequency table per mode and
    interpolates linearly; |F''| <= (T/2)^2 A with A = integral |a(t)| dt (the unit area when
    a(t) >= 0, more where the profile brakes), so the interpolation error is at most
    sqrt(2) delta^2 (T/2)^2 A / 8, which is added before a plant counts as a candidate.
    Candidates are then evaluated exactly: the screen only saves work.
    """

    omega: FloatArray  # (P, 2)
    gain: FloatArray  # (P, 2), tolerances per unit |F|
    bound: float
    worst_case: bool
    dt: float
    blocks: tuple[tuple[int, ...], ...]  # the sample as grids, in order, to find its peaks
    _table: tuple[int, list[FloatArray], list[ComplexArray], float] | None = field(
        default=None, repr=False
    )

    @property
    def size(self) -> int:
        return len(self.omega)

    def weights(self, n: int, index: IndexArray) -> ComplexArray:
        return self._weights(step_edges(n, self.dt), index)

    def _weights(self, edges: FloatArray, index: IndexArray) -> ComplexArray:
        return self.gain[index][..., None] * kernel(self.omega[index], edges)

    def _screen(
        self, edges: FloatArray, accel: FloatArray, reuse: bool
    ) -> tuple[ComplexArray, FloatArray]:
        """Interpolated residuals (P, 2) and a bound on their error per plant (P,).

        The table's error is per unit of integral |a| dt, the bound on |F''| it rests on.

        ``reuse``: the edges are the regular steps of this many samples, whose table serves
        every LP round of one candidate duration.
        """
        n = len(edges) - 1
        if reuse and self._table is not None and self._table[0] == n:
            _, grids, kernels, error = self._table
        else:
            duration = float(edges[-1])
            delta = 2.0 * np.pi / duration / SCREEN_POINTS_PER_LOBE
            grids = [
                np.arange(self.omega[:, j].min(), self.omega[:, j].max() + delta, delta)
                for j in (0, 1)
            ]
            kernels = [kernel(g, edges) for g in grids]
            error = math.sqrt(2.0) * delta**2 * (duration / 2.0) ** 2 / 8.0
            if reuse:
                self._table = (n, grids, kernels, error)
        z = np.empty(self.omega.shape, dtype=np.complex128)
        for j in (0, 1):
            spectrum = kernels[j] @ accel
            w = self.omega[:, j]
            z[:, j] = self.gain[:, j] * (
                np.interp(w, grids[j], spectrum.real) + 1j * np.interp(w, grids[j], spectrum.imag)
            )
        total = float(np.abs(accel) @ np.diff(edges))
        return z, np.abs(self.gain).sum(axis=1) * error * total

    def _peaks(self, values: FloatArray) -> NDArray[np.bool_]:
        parts, start = [], 0
        for shape in self.blocks:
            size = math.prod(shape)
            parts.append(_local_maxima(values[start : start + size].reshape(shape)).ravel())
            start += size
        return np.concatenate(parts)

    def violators(self, n: int, accel: FloatArray, limit: float) -> tuple[IndexArray, ComplexArray]:
        edges = step_edges(n, self.dt)
        z, error = self._screen(edges, accel, reuse=True)
        screened = gauge(z).sum(axis=1) + error
        flagged = screened > limit
        peaks = flagged & self._peaks(screened)
        # Peaks first: neighbours of one peak would add nearly the same row many times.
        for group in (np.flatnonzero(peaks), np.flatnonzero(flagged & ~peaks)):
            group = group[np.argsort(-screened[group])]
            for chunk in np.array_split(group, max(1, len(group) // SCREEN_CHUNK)):
                exact = self._weights(edges, chunk) @ accel
                bad = gauge(exact).sum(axis=1) > limit * (1 + SLACK)
                if np.any(bad):
                    return chunk[bad], exact[bad]
        return np.zeros(0, dtype=np.int64), np.zeros((0, 2), dtype=np.complex128)

    def worst(self, n: int, accel: FloatArray) -> float:
        return self._worst(step_edges(n, self.dt), accel, reuse=True)

    def worst_for(self, edges: FloatArray, accel: FloatArray) -> float:
        """Largest |mode 1| + |mode 2| for any piecewise-constant a(t) on ``edges``."""
        return self._worst(edges, accel, reuse=False)

    def _worst(self, edges: FloatArray, accel: FloatArray, reuse: bool) -> float:
        """The screen narrows the plants down to those that can be the worst; those are
        evaluated exactly."""
        z, error = self._screen(edges, accel, reuse)
        screened = np.abs(z).sum(axis=1)
        contenders = np.flatnonzero(screened + error >= np.max(screened - error))
        exact = self._weights(edges, contenders) @ accel
        return float(np.abs(exact).sum(axis=1).max())


def _local_maxima(values: FloatArray) -> NDArray[np.bool_]:
    """Points not below any neighbour along any axis of a sample grid."""
    peak = np.ones(values.shape, dtype=bool)
    for axis in range(values.ndim):
        if values.shape[axis] < 2:
            continue
        ahead = np.diff(values, axis=axis)  # v[i+1] - v[i]
        pad = [(0, 0)] * values.ndim
        pad[axis] = (0, 1)
        peak &= np.pad(ahead, pad, constant_values=-np.inf) <= 0  # not below the next
        pad[axis] = (1, 0)
        peak &= np.pad(-ahead, pad, constant_values=-np.inf) <= 0  # not below the previous
    return peak


class HoistPlants:
    """Plants hoisting at constant speed s during the transition: l1(t) = l1 + s t.

    Linearised with the rope-rate terms of docs/DESIGN.md section 4.4 (l1'' = 0 while hoisting at
    constant speed), the Coriolis term 2 l1' theta1' enters exactly like a trolley
    acceleration: M(l1) q'' + K(l1) q = B(l1) (a - 2 l1' theta1'). Every matrix is quadratic
    in l1 (the Lagrangian is), so three evaluations of ``linear_matrices`` give it at every
    rope length. For x' = A(t) x + E(t) a the final state is Psi(T) sum_k G_k a_k with
    G_k the integral over step k of Psi^-1 E; Y = Psi^-1 (Y' = -Y A) and the G_k are
    integrated once, by RK4 on sub-steps and for all plants at once, up to the longest
    candidate duration. The residual is read at the end of the transition, with the modes
    of the rope length reached then.
    """

    def __init__(
        self,
        crane: CraneParams,
        l1: float,
        factors: FloatArray,
        speeds: FloatArray,
        scale: float,
        dt: float,
        n_max: int,
    ) -> None:
        self.bound = 1.0
        self.worst_case = True
        self.size = len(factors)
        self.dt = dt
        self.scale = scale
        self.l1 = l1 * factors[:, 0]
        self.speed = speeds
        payload = np.c_[np.ones(len(factors)), factors[:, 1:]]
        v1, v2, v3 = (matrices(crane, length, payload) for length in (1.0, 2.0, 3.0))
        # the quadratic through l1 = 1, 2, 3 of each of M, K, B: c0 + c1 l1 + c2 l1^2
        self._coeffs = []
        for at1, at2, at3 in zip(v1, v2, v3, strict=True):
            c2 = 0.5 * (at1 - 2.0 * at2 + at3)
            c1 = at2 - at1 - 3.0 * c2
            self._coeffs.append((at1 - c1 - c2, c1, c2))
        self._integrate(n_max)

    def _at(self, t: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """M, K (P, 2, 2) and B (P, 2) at time t into the transition."""
        length = self.l1 + self.speed * t
        ell = (length[:, None, None], length[:, None, None], length[:, None])
        mass, stiffness, inputs = (
            c0 + x * (c1 + x * c2) for (c0, c1, c2), x in zip(self._coeffs, ell, strict=True)
        )
        return mass, stiffness, inputs

    def _rates(self, t: float, y: FloatArray) -> tuple[FloatArray, FloatArray]:
        """-Y A(t) and Y E(t) for Y (P, 4, 4), state [theta1, theta2, theta1', theta2']."""
        mass, stiffness, inputs = self._at(t)
        minv_k = np.linalg.solve(mass, stiffness)
        minv_b = np.linalg.solve(mass, inputs[..., None])  # (P, 2, 1)
        coriolis = np.zeros_like(minv_k)  # q'' gets -2 s M^-1 B theta1'
        coriolis[:, :, 0] = -2.0 * self.speed[:, None] * minv_b[:, :, 0]
        upper, lower = y[:, :, :2], y[:, :, 2:]
        ya = np.concatenate([lower @ -minv_k, upper + lower @ coriolis], axis=2)
        return -ya, (lower @ minv_b)[:, :, 0]

    def _integrate(self, n_max: int) -> None:
        omega_max = float(np.max(modal_gains(*self._at(0.0))[0]))
        sub = max(1, math.ceil(omega_max * self.dt / HOIST_STEP_RAD))
        h = self.dt / sub
        y = np.broadcast_to(np.eye(4), (self.size, 4, 4)).copy()
        self._y = np.empty((n_max + 1, self.size, 4, 4))
        self._g = np.empty((self.size, 4, n_max))
        self._y[0] = y
        for k in range(n_max):
            g = np.zeros((self.size, 4))
            for s in range(sub):
                t = k * self.dt + s * h
                d1, e1 = self._rates(t, y)
                d2, e2 = self._rates(t + 0.5 * h, y + 0.5 * h * d1)
                d3, e3 = self._rates(t + 0.5 * h, y + 0.5 * h * d2)
                d4, e4 = self._rates(t + h, y + h * d3)
                y = y + h / 6.0 * (d1 + 2.0 * (d2 + d3) + d4)
                g += h / 6.0 * (e1 + 2.0 * (e2 + e3) + e4)
            self._y[k + 1] = y
            self._g[:, :, k] = g

    def _readout(self, n: int) -> ComplexArray:
        """Modal residual rows (P, 2, 4) after n samples, applied to sum_k G_k a_k."""
        omega, rows, _ = modal_gains(*self._at(n * self.dt))
        read = np.concatenate([rows, 1j * rows / omega[:, :, None]], axis=2, dtype=np.complex128)
        return self.scale * read @ np.linalg.inv(self._y[n])

    def weights(self, n: int, index: IndexArray) -> ComplexArray:
        return self._readout(n)[index] @ self._g[index, :, :n]

    def residuals(self, n: int, accel: FloatArray) -> ComplexArray:
        """Modal residuals (P, 2) of every hoisting plant, in tolerances."""
        return (self._readout(n) @ (self._g[:, :, :n] @ accel)[:, :, None])[:, :, 0]

    def violators(self, n: int, accel: FloatArray, limit: float) -> tuple[IndexArray, ComplexArray]:
        z = self.residuals(n, accel)
        bad = np.flatnonzero(gauge(z).sum(axis=1) > limit * (1 + SLACK))
        return bad, z[bad]

    def worst(self, n: int, accel: FloatArray) -> float:
        return float(np.abs(self.residuals(n, accel)).sum(axis=1).max())


def sample_counts(
    crane: CraneParams, l1: float, spec: RobustSpec, duration: float
) -> dict[str, int]:
    """Points per dimension such that neighbours differ by <= (2 pi / T) / 8 in omega.

    F varies with omega on the scale 2 pi / T, so this is what "dense" has to mean for a
    profile of duration T; a dimension that barely moves either mode gets 3 points.
    """
    counts = {}
    for d, name in enumerate(FACTOR_FIELDS):
        low, high = getattr(spec, name)
        if low == high:
            counts[name] = 1
            continue
        ends = np.ones((2, 4))
        ends[:, d] = (low, high)
        omega, _, _ = modal_gains(*matrices(crane, l1, ends))
        lobes = float(np.max(np.abs(omega[1] - omega[0]))) * duration / (2.0 * math.pi)
        points = 1 + math.ceil(POINTS_PER_LOBE * lobes)
        counts[name] = min(max(points, 3), MAX_POINTS_PER_DIMENSION)
    return counts


def factor_sample(
    spec: RobustSpec, counts: dict[str, int]
) -> tuple[FloatArray, tuple[tuple[int, ...], ...]]:
    """Factor rows (n, 4) in FACTOR_FIELDS order, and the grids they form.

    Jointly: one grid, every combination. One at a time: one line per dimension through
    the nominal crane.
    """
    spans: dict[str, Factors] = {name: getattr(spec, name) for name in FACTOR_FIELDS}
    axes = [np.linspace(*spans[name], counts[name]) for name in FACTOR_FIELDS]
    if spec.vary == "jointly":
        grid = np.array(list(itertools.product(*axes)))
        return grid, (tuple(counts[name] for name in FACTOR_FIELDS),)
    lines = []
    for d, axis in enumerate(axes):
        if len(axis) > 1:
            line = np.ones((len(axis), 4))
            line[:, d] = axis
            lines.append(line)
    if not lines:
        return np.ones((1, 4)), ((1,),)
    return np.concatenate(lines), tuple((len(line),) for line in lines)


def static_plants(
    crane: CraneParams,
    l1: float,
    factors: FloatArray,
    blocks: tuple[tuple[int, ...], ...],
    scale: float,
    bound: float,
    worst_case: bool,
    dt: float,
) -> StaticPlants:
    omega, _, gain = modal_gains(*matrices(crane, l1, factors))
    return StaticPlants(omega, gain * scale, bound, worst_case, dt, blocks)


def sample_set(
    crane: CraneParams, l1: float, spec: RobustSpec, n_max: int, nominal_bound: float
) -> list[Plants]:
    """The nominal plant, the static sample of the set and, with hoisting, hoisting plants.

    The sample is dense for the longest candidate (n_max samples), hence for all shorter.
    """
    dt = spec.step_s
    scale = crane.v_max / math.radians(spec.tolerance_deg)
    nominal = static_plants(crane, l1, np.ones((1, 4)), ((1,),), scale, nominal_bound, False, dt)
    counts = sample_counts(crane, l1, spec, n_max * dt)
    factors, blocks = factor_sample(spec, counts)
    families: list[Plants] = [
        nominal,
        static_plants(crane, l1, factors, blocks, scale, 1.0, True, dt),
    ]
    if spec.hoist_speed_mps > 0:
        shortest = l1 * spec.l1_factor[0] - spec.hoist_speed_mps * n_max * dt
        if shortest <= 0:
            raise ValueError(
                f"hoisting at {spec.hoist_speed_mps} m/s for up to {n_max * dt:.2f} s would "
                f"wind a {l1 * spec.l1_factor[0]:.2f} m rope in completely"
            )
        coarse = {name: min(c, HOIST_POINTS_PER_DIMENSION) for name, c in counts.items()}
        base, _ = factor_sample(spec, coarse)
        speeds = spec.hoist_speed_mps * np.array(HOIST_SPEED_FRACTIONS)
        families.append(
            HoistPlants(
                crane,
                l1,
                np.repeat(base, len(speeds), axis=0),
                np.tile(speeds, len(base)),
                scale,
                dt,
                n_max,
            )
        )
    return families
