"""Former home of the observer: a compatibility facade over the modules it was split into.

Lifting Assumption 1 (measurement models, observability along the reference,
an EKF) now lives in one module per idea; import from them:

* :mod:`lti_microbots.measurement`: the measurement models ``y = H x + w``;
* :mod:`lti_microbots.filter_design`: the ``[observer]`` table and the noise rule;
* :mod:`lti_microbots.ekf`: the filterpy EKF, its batched twin, NEES and chi-square bounds;
* :mod:`lti_microbots.observability`: rank, conditioning, Gramian and Cramer-Rao bounds;
* :mod:`lti_microbots.blocks`: the python-control blocks (EKF, sampled plant, controller);
* :mod:`lti_microbots.observer_batch`: many closed loops with the EKF at once;
* :mod:`lti_microbots.observability_report`, :mod:`lti_microbots.estimate_report`:
  Markdown, figures and CSV (the ``observability`` command handler is
  :func:`lti_microbots.commands.observability`).

Every name this module used to define is still importable from it (the
facade imports the reports layer, so library code below the reports must
import from the modules above instead).
"""

# ruff: noqa: F401  (a facade: every import is a re-export)
from __future__ import annotations

from .blocks import (
    ekf_system,
    observer_loop_system,
    sampled_controller_system,
    sampled_plant_system,
)
from .ekf import (
    BatchEKF,
    TwoRobotEKF,
    chi2_bounds,
    expm_small,
    linearized_transition,
    nees,
    process_noise,
)
from .estimate_report import observer_summary, plot_estimates, write_estimate_files
from .filter_design import (
    ACCEL_FRACTION,
    INITIAL_STD,
    OBSERVER_KEYS,
    VF_STD,
    VF_WALK,
    FilterDesign,
    ObserverOptions,
    _u_lim,
    actuator_limit,
    default_accel_std,
    design_filter,
    observer_options,
    resolve_observer,
)
from .measurement import MEASUREMENT_MODELS, MeasurementModel, measurement_model
from .observability import (
    EARLY_SAMPLES,
    WEAK_FRACTION,
    ObservabilityProfile,
    analyze_observability,
    crlb_bounds,
    crlb_std,
    equilibrated_condition,
    observability_matrices,
    observability_profile,
    observer_warnings,
    sampled_information,
    unobservable_warning,
)
from .observability_report import (
    observability_dict,
    observability_markdown,
    plot_observability,
)
from .observer_batch import BatchResult, run_batch

#: The names this module used to define (all importable from it).
FORMER_NAMES = (
    "MEASUREMENT_MODELS", "OBSERVER_KEYS", "ACCEL_FRACTION", "INITIAL_STD", "VF_STD", "VF_WALK",
    "MeasurementModel", "measurement_model", "ObserverOptions", "observer_options",
    "FilterDesign", "design_filter", "resolve_observer", "default_accel_std", "actuator_limit",
    "expm_small", "linearized_transition", "process_noise", "TwoRobotEKF", "nees", "BatchEKF",
    "run_batch", "BatchResult", "ekf_system", "sampled_plant_system",
    "sampled_controller_system", "observer_loop_system", "observability_matrices",
    "equilibrated_condition", "ObservabilityProfile", "observability_profile",
    "sampled_information", "crlb_std", "crlb_bounds", "EARLY_SAMPLES", "analyze_observability",
    "observability_dict", "observability_markdown", "plot_observability",
    "unobservable_warning", "observer_warnings", "WEAK_FRACTION", "observer_summary",
    "write_estimate_files", "plot_estimates", "chi2_bounds",
)
__all__: list[str] = []  # nothing is defined here: the API reference documents the new homes
_PRIVATE = (_u_lim,)  # kept importable for callers not yet moved to filter_design.actuator_limit
