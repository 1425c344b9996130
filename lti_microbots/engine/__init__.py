"""The sampled-data closed-loop kernel, loop plans, single and batched simulation, results.

The names below load lazily (PEP 562): importing the package imports none of its
modules.
"""

from ..base.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "continuous": ("OrderedInterconnection", "ordered_interconnect"),
    "kernel": ("LoopOutput", "run_loop"),
    "loop_plan": ("LoopPlan", "loop_controller", "plan_controller", "loop_estimator",
                  "loop_objects"),
    "loop_stability": (
        "closed_loop_matrices", "LoopExponents", "sampled_loop_exponents",
        "estimator_loop_exponents",
    ),
    "observer_batch": ("BatchResult", "run_batch"),
    "responses": ("result_response", "batch_response", "tracking_response"),
    "results": (
        "SimulationResult", "RAN_TO_THE_END", "tracking_statistics", "converged",
        "convergence_time", "final_position_error",
    ),
    "runs": ("VECTOR_MIN_RUNS", "run_key", "simulate_runs"),
    "simulation": (
        "prepare_loop", "scenario_reference", "simulate_batch", "simulate", "track_maneuver",
        "closed_loop_system", "measurement_noise", "sample_grid",
    ),
    "statistics": ("stats_mask", "error_statistics"),
    "verdicts": (
        "CONVERGED", "NOT_CONVERGED", "CONTACT", "DIVERGED", "ESTIMATOR_DIVERGED", "VERDICTS",
        "CONVERGED_BOUND", "CONVERGED_RULE", "DIVERGED_FACTOR", "DIVERGED_RULE", "EXIT_CODES",
        "verdict", "batch_verdicts", "exit_code", "result_verdict", "verdict_line", "warn_verdict",
        "summary_keys",
    ),
})
