"""Linear time-varying systems: the LTV block, Silverman-Meadows, Gramians, minimum-energy
steering, sampled-data discretization and Riccati recursions, the linearization (8)
along a reference and Proposition 1.

The names below load lazily (PEP 562): importing the package imports none of its
modules.
"""

from ..base.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "controllability": (
        "det_gamma_closed_form", "det_gamma_scale", "Conditions", "check_conditions",
        "critical_gaps", "FarApart", "far_apart_analysis", "place_controllable",
        "ControllabilityResult", "analyze_controllability", "gamma_along", "PointwiseResult",
        "pointwise_controllability", "identical_robots",
    ),
    "gramians": (
        "GramianResult", "SlidingGramianResult", "SingularGramianError", "RESOLVED_FRACTION",
        "controllability_gramian", "observability_gramian", "sliding_gramian", "format_condition",
    ),
    "lie": (
        "MM", "vector_fields", "lie_bracket", "bracket_functions", "casadi_bracket_function",
        "bracket_matrix", "AccessibilityResult", "accessibility", "accessibility_along",
    ),
    "linearization": (
        "state_matrix_jet", "input_matrix_jet", "linearize_reference", "ltv_jet_function",
    ),
    "lqr": (
        "SampledLTV", "LQRSchedule", "KalmanSchedule", "discretize_ltv", "finite_horizon_lqr",
        "kalman_schedule", "process_noise_covariance", "lyapunov_exponents",
    ),
    "steering": ("MinimumEnergyInput", "minimum_energy_input", "SOLVE_LIMIT", "DEFAULT_TOL"),
    "symbolic": ("SymbolicJet", "as_matrix", "ltv_from_matrices", "ltv_from_model"),
    "silverman": ("silverman_meadows", "observability_matrix_ltv"),
    "matrices": ("LTVMatrices",),
    "system": ("LTVSystem",),
}, former="ltv")
