"""Errors, work limits, JSON helpers, provenance and interrupts: what every layer may use.

The names below load lazily (PEP 562): importing the package imports none of its
modules.
"""

from .lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "deprecation": ("keyword_only_since",),
    "docstrings": ("PLACEHOLDER", "Fragments"),
    "errors": (
        "PathText", "InputError", "ComputationError", "ContactError", "format_value",
        "describe_times",
    ),
    "former_names": (),
    "interrupts": (
        "Terminated", "WATCHDOG_PERIOD", "terminate_as_exception", "received", "worker_pool",
        "stop_pool",
    ),
    "json_units": (
        "STATE_UNITS", "DET_GAMMA_UNIT", "PARAMS_UNITS", "CONTROLLABILITY_UNITS", "SIMULATE_UNITS",
        "OBSERVABILITY_UNITS", "units_for",
    ),
    "jsonable": ("json_safe", "finite_or_none"),
    "lazy": ("attach", "former_attribute", "install_former_modules"),
    "limits": (
        "MAX_SAMPLES", "MAX_POINTS", "MAX_DRAG_TIME_CONSTANTS", "MAX_TIME_CONSTANTS",
        "MIN_TIME_CONSTANTS", "MIN_WINDOW_FRACTION", "MAX_GAP_TIME_SCALES", "GAP_CHECK_POINTS",
        "GAP_TAYLOR_TOL", "POSITION_RANGE", "NOISE_GAP_FRACTION", "COEFFICIENT_RANGE", "STD_RANGE",
        "NOMINAL_INPUT_SCALE", "MAX_MANEUVER_INTERVALS", "MAX_MANEUVER_EVALUATIONS", "Scales",
        "check_samples", "check_points", "check_time_scales",
        "check_window", "check_magnitudes", "input_reach", "check_gap_rates",
        "check_observer_stds", "check_std_ceiling", "scales_of",
    ),
    "progress": ("ENABLED", "Progress", "progress_bar", "set_enabled", "report"),
    "provenance": ("generated_line", "package_commit", "package_version"),
    "warnings": (
        "LtiMicrobotsWarning", "ConvergenceWarning", "AccuracyWarning", "ObservabilityWarning",
        "warn",
    ),
})
