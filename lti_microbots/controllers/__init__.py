"""The control laws (backstepping, TV-LQR, LQG, adaptive) as kernel controllers with
precomputed schedules.

The names below load lazily (PEP 562): importing the package imports none of its
modules.
"""

from ..base.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "adaptive": (
        "PARAMETER_NAMES", "VF_UNIT", "PARAM_WALK", "ACCEL_FRACTION", "THETA_BOUND", "VF_BOUND",
        "COVARIANCE_BLOWUP", "REDESIGN_STD", "REDESIGN_SIGMA", "MAX_OFFSET", "AugmentedDesign",
        "parameter_prior", "check_parameters", "coefficients_of", "augmented_rhs_jacobian",
        "augmented_step", "AugmentedEKF", "FilterpyAugmentedEKF", "replan_offset",
        "AdaptiveController", "gain_sensitivities", "adaptive_estimator_data", "adaptive_loop",
    ),
    "backstepping": (
        "charpoly_jet", "TriangularForm", "triangular_form", "strict_feedback_gains",
        "lyapunov_rate", "GainSchedule", "gain_schedule", "paper_q", "paper_tz_inverse",
        "paper_delta", "controller_system", "saturation_system",
    ),
    "schedule": (
        "GainScheduleController", "KalmanEstimator", "SingleRunEstimator", "ACCEL_INPUT",
        "COMMON_MODE", "reference_model", "lqr_weights", "tvlqr_gains", "kalman_gains",
        "sampled_feedforward", "filter_warnings",
    ),
}, former="controllers")
