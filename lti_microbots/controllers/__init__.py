"""The control laws (backstepping, TV-LQR, LQG, adaptive) as kernel controllers with
precomputed schedules, and the receding-horizon controller (nmpc) on the nonlinear model.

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
        "adaptive_runner", "plan_adaptive", "AdaptivePlan", "adaptive_learned", "adaptive_summary",
    ),
    "backstepping": (
        "charpoly_jet", "TriangularForm", "triangular_form", "strict_feedback_gains",
        "lyapunov_rate", "GainSchedule", "gain_schedule", "plan_backstepping", "paper_q",
        "paper_tz_inverse", "paper_delta", "controller_system", "saturation_system",
    ),
    "nmpc": ("DEFAULT_PIECE", "NMPCLaw", "NMPCProblem", "NMPCController", "plan_nmpc",
             "nmpc_runner", "nmpc_law"),
    "plan": ("LoopPlan", "KalmanPlan", "frozen_array"),
    "registry": (
        "OptionSpec", "ControllerKind", "PlanRequest", "COMMON_KEYS", "BUILTIN_KINDS",
        "NMPC_OPTIONS", "register_kind", "unregister_kind", "get_kind", "kind_names",
        "option_specs", "resolve", "number_check", "integer_check", "choice_check",
    ),
    "schedule": (
        "GainScheduleController", "COMMON_MODE", "common_mode", "reference_model", "lqr_weights",
        "tvlqr_gains", "sampled_feedforward",
    ),
    "tvlqr": ("held_reference_input", "tvlqr_plan", "plan_tvlqr", "plan_lqg"),
}, former="controllers")
