"""Units of the numbers in the ``--json`` objects (the ``"units"`` key).

Every command's JSON is SI (docs/contract.md). The ``"units"`` object of
``params``, ``controllability``, ``simulate`` and ``observability`` maps each
numeric key to its unit string: one string for the whole value, or a list
with one string per component (``[p1, p2, v1, v2]`` -> ``["m", "m", "m/s",
"m/s"]``). ``"1"`` marks a dimensionless number; nested keys are written
``outer.inner`` (``design.radius``, ``models.*.crlb_x0``).

The units of the coefficients of (6): a [1/s], alpha [m/s^2 per T/m] =
m^2/(T s^2), e [m^5/s^2]; hence chi1 = alpha2 e1 + alpha1 e2 [m^7/(T s^4)],
chi2 = alpha1 alpha2 (a1 - a2) [m^4/(T^2 s^5)], chi3 = alpha1 - alpha2
[m^2/(T s^2)], chi4 = alpha2 a1 - alpha1 a2 [m^2/(T s^3)]. det Gamma of (8)
with x = [m, m, m/s, m/s] and u [T/m]: column k of Gamma (k = 0..3) is in
x_i / (u s^(k+1)), so det Gamma is in m^8/(T^4 s^12), as (13) gives.
"""

from __future__ import annotations

__all__ = [
    "STATE_UNITS",
    "DET_GAMMA_UNIT",
    "PARAMS_UNITS",
    "CONTROLLABILITY_UNITS",
    "SIMULATE_UNITS",
    "OBSERVABILITY_UNITS",
    "units_for",
]

#: [p1, p2, v1, v2].
STATE_UNITS = ["m", "m", "m/s", "m/s"]
#: det Gamma(t) of (8) in SI (x = [m, m, m/s, m/s], u in T/m).
DET_GAMMA_UNIT = "m^8/(T^4 s^12)"

PARAMS_UNITS = {
    "a": "1/s", "alpha": "m/s^2 per T/m", "e": "m^5/s^2",
    "chi": ["m^7/(T s^4)", "m^4/(T^2 s^5)", "m^2/(T s^2)", "m^2/(T s^3)"],
    "contact_distance": "m", "contact_distances": "m", "n_robots": "1",
    "e_matrix": "m^5/s^2",
    "design.radius": "m", "design.magnetic_ratio": "1", "design.density": "kg/m^3",
    "design.wall_ratio": "1", "design.magnetization": "A/m", "design.viscosity": "Pa s",
    "design.mass": "kg", "design.magnetic_moment": "A m^2",
}

CONTROLLABILITY_UNITS = {
    "t": "s", "det": DET_GAMMA_UNIT, "det_closed_form": DET_GAMMA_UNIT,
    "critical_gaps": "m", "rank": "1", "det_relative_difference": "1",
    "gramian.t0": "s", "gramian.t1": "s",
    "gramian.eigenvalues": "SI mixed: W = int Phi B B^T Phi^T dt with x = [m, m, m/s, m/s], "
                           "u in T/m (entry ij in x_i x_j / (T/m)^2 s)",
    "gramian.condition_number": "1", "sliding.window": "s",
    # the nonlinear keys (lti_microbots.reports.nonlinear)
    "accessibility.rank": "1", "accessibility.depth": "1", "accessibility.full_rank": "1",
    "accessibility.drop_times": "s", "accessibility.points": "1", "accessibility.t": "s",
    "accessibility.ranks": "1", "accessibility.depths": "1", "accessibility.max_depth": "1",
    "accessibility.sigma_ratio": "1", "accessibility.rel_tol": "1",
    "accessibility.linear_rank": "1", "accessibility.linear_sigma_ratio": "1",
    "accessibility.bracket_depths": "1",
    "accessibility.vf": "m/s", "accessibility.silverman_meadows_rank": "1",
    "invariants.k": "m/s per T/m", "invariants.members": "1", "invariants.lambda": "1",
    "invariants.pair_weights": "m^5/s", "invariants.vf_weights": "1", "invariants.vf": "m/s",
    "invariants.t": "s", "invariants.values": "m", "invariants.rates": "m/s",
    "invariants.rate_closed_form": "m/s", "invariants.front_tail.lambda": "1",
    "invariants.front_tail.values": "m", "invariants.front_tail.rates": "m/s",
}

SIMULATE_UNITS = {
    "t_end": "s", "final_error": STATE_UNITS, "tracking_std": STATE_UNITS,
    "tracking_bias": STATE_UNITS, "tracking_rms": STATE_UNITS, "final_position_error": "m",
    "full_state_loop_exponent": "1/s",
    "saturation_fraction": "1", "max_abs_u": "T/m", "samples": "1", "stats_window": "s",
    "n_robots": "1",
    "contact_time": "s", "contact_gap": "m", "sampled_loop_exponent": "1/s", "vf": "m/s",
    "measure_std": "m (m/s for the velocities of 'full')", "accel_std": "m/s^2",
    "estimation_rmse": STATE_UNITS, "estimation_rmse_all": STATE_UNITS,
    "nees_mean": "1", "nis_mean": "1", "nees_bounds_95": "1", "nis_bounds_95": "1",
    "vf_estimate_final": "m/s", "vf_std_final": "m/s",
    "measure_period": "s", "delay": "measurement periods", "artifact_diameters": "m",
    # the nmpc kind (lti_microbots.controllers.nmpc)
    "solve_time.median": "s", "solve_time.p95": "s", "solve_time.max": "s",
    "solve_cpu_time.median": "s", "solve_cpu_time.p95": "s", "solve_cpu_time.max": "s",
    "real_time_factor": "1 (total solve time / simulated time)", "nmpc_failures": "1",
    "nmpc_solves": "1", "nmpc_iterations.median": "1", "nmpc_iterations.max": "1",
    "nmpc.horizon": "s", "nmpc.step": "s", "nmpc.pieces": "1", "nmpc.substeps": "1",
    "nmpc.margin": "m", "nmpc.max_iter": "1", "nmpc.final_weight": "1",
    "join_time": "s", "join_solve_time": "s", "join_max_abs_u": "T/m", "join_miss": "m",
}

OBSERVABILITY_UNITS = {
    "t": "s", "window": "s", "sample_time": "s", "min_gap": "m",
    "models.*.rank_min": "1", "models.*.condition_max": "1", "models.*.condition_max_at": "s",
    "models.*.condition_median": "1", "models.*.condition": "1", "models.*.rank": "1",
    "models.*.rank_deficient_times": "s",
    "models.*.noise_std": "m (m/s for the velocities of 'full')",
    "models.*.gramian.t0": "s", "models.*.gramian.t1": "s",
    "models.*.gramian.scaling": STATE_UNITS,
    "models.*.gramian.eigenvalues": "in the coordinates x_i / gramian.scaling_i",
    "models.*.gramian.eigenvalues_computed": "in the coordinates x_i / gramian.scaling_i",
    "models.*.gramian.eigenvalue_upper_bounds": "in the coordinates x_i / gramian.scaling_i",
    "models.*.gramian.digits": "1", "models.*.gramian.condition_number": "1",
    "models.*.gramian.condition_at_least": "1",
    "models.*.crlb_x0": STATE_UNITS, "models.*.crlb_x0_bounds": STATE_UNITS,
    "models.*.info_condition_x0": "1", "models.*.sliding_t0": "s",
    "models.*.sliding_crlb": STATE_UNITS, "models.*.sliding_condition": "1",
}


def units_for(obj: dict, table: dict) -> dict:
    """The entries of ``table`` whose top-level key is present in ``obj``.

    Parameters
    ----------
    obj : dict
        A command's JSON object.
    table : dict
        One of the ``*_UNITS`` tables (keys ``name`` or ``outer.inner``).

    Returns
    -------
    dict
        ``{key: unit}`` for the keys that ``obj`` has (``"*"`` stands for any
        measurement model name).
    """
    return {k: v for k, v in table.items() if k.split(".")[0] in obj}
