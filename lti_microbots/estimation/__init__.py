"""Measurement models, Kalman and extended Kalman filters (filterpy), augmented and
adaptive filters, observability, camera/MRI-like sensing.

The names below load lazily (PEP 562): importing the package imports none of its
modules.
"""

from ..base.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "augmented": (
        "PARAMETER_NAMES", "VF_UNIT", "THETA_BOUND", "VF_BOUND", "check_parameters",
        "AugmentedDesign", "coefficients_of", "augmented_rhs_jacobian", "augmented_step",
    ),
    "consistency": ("observer_summary", "consistency_verdict"),
    "ekf": (
        "expm_small", "linearized_transition", "process_noise", "TwoRobotEKF", "quadratic_form",
        "nees", "BatchEKF", "chi2_bounds",
    ),
    "filter_design": (
        "OBSERVER_KEYS", "ACCEL_FRACTION", "INITIAL_STD", "VF_STD", "VF_WALK", "ObserverOptions",
        "observer_options", "FilterDesign", "default_accel_std", "actuator_limit", "design_filter",
        "resolve_observer",
    ),
    "identifiability": (
        "RESOLVED_FRACTION", "TARGET_STD", "VF_TARGET", "Identifiability", "point_observability",
        "reference_transitions", "covariance_along",
    ),
    "kalman": (
        "KalmanEstimator", "SingleRunEstimator", "accel_input", "ACCEL_INPUT", "kalman_gains",
        "filter_warnings",
    ),
    "measurement": (
        "MEASUREMENT_MODELS", "MODEL_DEFINITIONS", "MeasurementModel", "measurement_model",
        "check_model_name", "positive_number", "positive_numbers", "nonnegative_number",
    ),
    "observability": (
        "observability_matrices", "equilibrated_condition", "ObservabilityProfile",
        "observability_profile", "unobservable_warning", "WEAK_FRACTION", "observer_warnings",
        "sampled_information", "EARLY_SAMPLES", "CramerRaoBounds", "crlb_bounds", "crlb_std",
        "ModelObservability", "ObservabilityAnalysis", "analyze_observability",
    ),
    "sensing": (
        "Schedule", "with_sensing", "resolve_schedule", "artifact_diameters", "artifact_centroid",
        "centroid_jacobian", "measurement_grid_gains", "SampledKalmanEstimator", "state_predictor",
        "sensing_summary",
    ),
    "sensing_table": (
        "PRESETS", "SENSING_KEYS", "PERIOD_RTOL", "SensingSpec", "sensing_spec", "check_period",
        "check_delay", "check_latency",
    ),
})
