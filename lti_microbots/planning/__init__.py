"""References and plans: Lemma 1, joining from a measured state, N-robot maneuvers.

The names below load lazily (PEP 562): importing the package imports none of its
modules.
"""

from ..base.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "attraction_bound": ("AttractionBoundCheck", "attraction_bound_check"),
    "joining": (
        "join_gap", "plan_from_state", "smoothstep_weight", "shift_gap", "CoastJoinReference",
        "measured_reference", "default_coast_time",
    ),
    "maneuver": ("ManeuverPlan", "plan_maneuver", "maneuver_from_input", "reference_segments"),
    "maneuver_linearization": (
        "ManeuverControllability", "maneuver_ltv", "maneuver_matrices", "maneuver_controllability",
        "RESOLVED_AGREEMENT", "row_coordinates", "row_scales", "state_scales",
    ),
    "optimal": (
        "SCALE", "SUCCESS_STATUS", "default_substeps", "OptimalResult", "solve_optimal", "replay",
        "Replay", "MinimumTime", "minimum_time",
    ),
    "optimal_join": (
        "PLAN_INPUT_SHARE", "JOIN_MARGIN", "JOIN_PIECE", "OptimalJoinReference",
        "optimal_join_reference", "start_summary",
    ),
    "optimal_problem": (
        "OBJECTIVES", "TARGET_KINDS", "TerminalTarget", "OptimalControlProblem", "join_problem",
        "maneuver_problem",
    ),
    "optimal_pycontrol": ("PythonControlResult", "piece_system", "solve_with_python_control"),
    "reachability": ("InputBoundCheck", "input_bound_check", "ReachabilityVerdict"),
    "trajectory": ("Reference", "plan_reference", "as_gap", "describe_times",
                   "StackedDenseOutput"),
})
