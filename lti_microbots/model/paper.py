"""Published numbers of the paper, kept in one place for comparisons (SI units).

These are the paper's own figures, used only to print them beside ours; no
computation of the toolbox depends on them.
"""

__all__ = ["TABLE_I_X_R0", "TABLE_II"]

#: Table I: x_r(0) = [p1, p2, v1, v2] [m, m, m/s, m/s] of the two simulations.
TABLE_I_X_R0 = {
    "sim1": (5.54e-3, -5.54e-3, -39.0e-3, -48.7e-3),
    "sim2": (6.29e-3, -6.29e-3, -49.4e-3, -56.5e-3),
}
#: Table II: std of x - x_r over [3, 5] s, [m, m, m/s, m/s].
TABLE_II = {
    "sim1": (0.008e-3, 0.010e-3, 0.060e-3, 0.086e-3),
    "sim2": (0.106e-3, 0.121e-3, 0.668e-3, 0.773e-3),
}
