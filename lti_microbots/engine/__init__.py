"""The sampled-data closed-loop kernel, loop plans, single and batched simulation, results.

The names below load lazily (PEP 562): importing the package imports none of its
modules.
"""

from ..base.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "continuous": ("OrderedInterconnection", "ordered_interconnect"),
    "kernel": ("LoopOutput", "run_loop"),
    "loop_plan": ("LoopPlan", "loop_controller", "loop_estimator"),
    "loop_stability": ("closed_loop_matrices", "LoopExponents", "sampled_loop_exponents"),
    "maneuver_tracking": ("TrackingResult", "track_maneuver"),
    "observer_batch": ("BatchResult", "run_batch"),
    "responses": ("result_response", "batch_response"),
    "runs": ("VECTOR_MIN_RUNS", "run_key", "simulate_runs"),
    "simulation": (
        "prepare_loop", "scenario_reference", "SimulationResult", "simulate_batch", "simulate",
        "tracking_statistics", "CONVERGED_BOUND", "CONVERGED_RULE", "converged",
        "convergence_time", "final_position_error", "closed_loop_system", "measurement_noise",
        "sample_grid",
    ),
})
