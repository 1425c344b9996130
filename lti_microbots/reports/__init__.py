"""Markdown, PNG, CSV and JSON writers of the results (every file goes through
:mod:`lti_microbots.reports.outputs`).

The names below load lazily (PEP 562): importing the package imports none of its
modules.
"""

from ..base.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "atlas": ("display_unit", "plot_atlas", "atlas_markdown", "write_atlas_files", "atlas_text"),
    "closed_loop": (
        "PAPER_TABLE_II", "TABLE_I_REFERENCE", "STATE_LABELS", "UNITS_MM", "run_label", "run_stem",
        "simulation_text", "simulation_notes", "write_simulation_files", "plot_run",
        "plot_figure2", "write_reproduction", "reproduction_summary", "reproduction_text",
    ),
    "comparison": ("compare_markdown", "compare_dict", "write_compare_files"),
    "controllability": (
        "SLIDING_WINDOWS", "UNRESOLVED_HINT", "controllability_dict", "controllability_text",
        "plot_det", "plot_gramians", "write_controllability_report", "controllability_report",
    ),
    "estimate": ("plot_estimates", "write_estimate_files"),
    "gramian": (
        "gramian_json", "sliding_json", "cross_check_json", "cross_check_agreement",
        "gramian_verdict", "sliding_range",
    ),
    "maneuver": ("maneuver_report", "tracking_summary", "tracking_text"),
    "markdown": (
        "params_dict", "row_params_dict", "params_text", "markdown_table", "file_stem",
        "json_safe",
    ),
    "montecarlo": (
        "study_text", "study_markdown", "study_stem", "plot_histograms", "plot_success_vs_spread",
        "write_study_files",
    ),
    "nonlinear": (
        "ACCESSIBILITY_POINTS", "sample_indices", "accessibility_dict", "invariants_dict",
        "add_nonlinear_keys", "nonlinear_text", "maneuver_reachability", "reachability_dict",
        "reachability_text",
    ),
    "observability": (
        "observability_dict", "observability_verdict", "observability_markdown",
        "plot_observability", "observability_report", "write_observability_files",
        "observability_text",
    ),
    "outputs": (
        "OutputError", "prepare_out", "output_path", "atomic_open", "write_text", "write_json",
        "agg_figure", "save_figure", "dumps_json", "emit_json", "written_files", "forget_written",
        "set_command", "current_command", "command_recorded", "script_command", "stamp_text",
    ),
    "plan": (
        "PAPER_X_R0", "RESIDUAL_CHECK_POINTS", "check_points", "plot_reference", "plot_input",
        "coefficients_markdown", "initial_state_markdown", "write_plan_report",
    ),
    "pointwise": ("pointwise_dict", "pointwise_text", "identical_robots_dict", "rank_line"),
}, former="reports")
