"""The columns of a DMP model's coefficient array, by name (``DmpModel.coeffs``).

Apart from the compiled kernels that read them (``kernels``), so that what only builds the
model's matrices (the linear modes, the transition planner's worker) does not import numba.
"""

COEFFS = (
    "a11",
    "c11",
    "a12",
    "c12",
    "a21",
    "c21",
    "m22",
    "b1",
    "k1",
    "r_lh",
    "lh",
    "g_lh",
    "rg_lh",
)
