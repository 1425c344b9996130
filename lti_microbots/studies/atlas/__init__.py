"""The design atlas: controllability over a grid of designs.

The names below load lazily (PEP 562): importing the package imports none of its
modules.
"""

from ...base.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "figures": (
        "GAP_CHANGE", "MM_SCALING", "AtlasSettings", "GramianFigure", "resolved_eigenvalues",
        "gramian_figure",
    ),
    "gramian": ("MagnusGramian", "expm_batch_ps", "magnus_reachability_gramian"),
    "grid": (
        "DEFAULT_POINTS_PER_AXIS", "MAX_POINTS", "VaryAxis", "scenario_data", "parse_vary",
        "resolve_axis", "check_axes", "grid_values", "set_value",
    ),
    "grid_runner": (
        "ROW_EVALUATORS", "AtlasChunk", "AtlasResult", "evaluate_point", "evaluate_chunk",
        "run_atlas",
    ),
    "pair": ("gap_change_energies", "two_robot_figures"),
    "row": (
        "ROW_PROBE_INPUT", "ROW_PROBE_GAP", "ROW_PROBE_DURATION", "row_probe", "row_state_matrix",
        "row_gap_change_energies", "row_figures",
    ),
})
