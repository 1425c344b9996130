"""Studies over many runs: Monte Carlo, the design atlas, controller comparison,
controllability studies, the paper's reproduction, regions of attraction.

The names below load lazily (PEP 562): importing the package imports none of its
modules. It also exports every name of its subpackages ``atlas`` and
``montecarlo`` (their tables are in their own ``__init__``).
"""

from ..base.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "attraction": (
        "SLICES", "STANDARD_BOX", "REFUSED", "PLANNING_FAILED", "STATUSES", "ControllerSetting",
        "DEFAULT_SETTINGS", "ExclusionBound", "convergence_excluded", "slice_offsets",
        "setting_join_time", "AttractionGrid", "attraction_grid",
    ),
    "closed_loop": (
        "INFEASIBLE_PREFIXES", "ClosedLoopRun", "infeasible_warnings", "unstable_loop_advice",
        "run_closed_loop",
    ),
    "comparison": (
        "CONVERGENCE_BOUND", "ComparisonRow", "convergence_time", "compare_row", "compare",
        "largest_stable_period", "offset_basin", "steady_offset", "row_extras",
    ),
    "controllability": (
        "CROSS_CHECK_RUNS", "plan_scenario", "OpenLoopReplay", "replay_open_loop",
        "ScaledGramians", "scaled_gramians", "CrossCheckRun", "gramian_cross_check",
        "frozen_growth_rate", "default_replay_horizon",
    ),
    "reproduction": (
        "ReproductionCase", "SensitivityRow", "StabilityRow", "BasinRow", "Reproduction",
        "error_at", "run_reproduction", "initial_error_study",
    ),
}, subpackages=("atlas", "montecarlo"))
