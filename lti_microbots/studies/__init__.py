"""Studies over many runs: Monte Carlo, the design atlas, controller comparison,
controllability studies, the paper's reproduction.

The names below load lazily (PEP 562): importing the package imports none of its
modules.
"""

from ..base.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "atlas.figures": (
        "GAP_CHANGE", "AtlasSettings", "GramianFigure", "resolved_eigenvalues", "gramian_figure",
    ),
    "atlas.gramian": ("MagnusGramian", "expm_batch_ps", "magnus_reachability_gramian"),
    "atlas.grid": (
        "DEFAULT_POINTS_PER_AXIS", "MAX_POINTS", "VaryAxis", "scenario_data", "parse_vary",
        "resolve_axis", "check_axes", "grid_values", "set_value",
    ),
    "atlas.grid_runner": (
        "ROW_EVALUATORS", "AtlasChunk", "AtlasResult", "evaluate_point", "evaluate_chunk",
        "run_atlas",
    ),
    "atlas.pair": ("gap_change_energies", "two_robot_figures"),
    "atlas.row": (
        "ROW_PROBE_INPUT", "ROW_PROBE_GAP", "ROW_PROBE_DURATION", "row_probe", "row_state_matrix",
        "row_gap_change_energies", "row_figures",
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
    "montecarlo.draws": ("RunInputs", "draw_runs", "density_follows_tau", "check_study_args"),
    "montecarlo.replay": ("scenario_toml", "run_scenario", "replay_run"),
    "montecarlo.results": (
        "REPORT_BOUNDS", "Quantiles", "RunRecord", "StudyResult", "success_mask",
        "wilson_interval", "assemble_study",
    ),
    "montecarlo.study": (
        "DEFAULT_POSITION_BOUND", "CHUNK_MEMORY", "MAX_CHUNK", "MonteCarloError", "ChunkTask",
        "run_chunk", "run_study", "default_chunk_size", "execute_chunks",
    ),
    "reproduction": (
        "ReproductionCase", "SensitivityRow", "StabilityRow", "BasinRow", "Reproduction",
        "error_at", "run_reproduction", "initial_error_study",
    ),
})
