"""python-control factories: sampled plant, controller, estimator blocks and their
interconnections.

The names below load lazily (PEP 562): importing the package imports none of its
modules.
"""

from ..base.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "sampled": (
        "PLANT_PARAMS", "HAT", "check_params", "sampled_plant_system", "controller_block",
        "sampled_controller_system", "sampled_saturation_system", "ekf_system", "kalman_block",
        "kalman_x0", "state_feedback_loop_system", "observer_loop_system", "lqg_loop_system",
    ),
}, former="blocks")
