"""Monte Carlo robustness studies: draws, runs, replay files, results.

The names below load lazily (PEP 562): importing the package imports none of its
modules.
"""

from ...base.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "draws": ("RunInputs", "draw_runs", "density_follows_tau", "physical_design",
              "check_study_args"),
    "replay": ("scenario_toml", "run_scenario", "replay_run"),
    "results": (
        "REPORT_BOUNDS", "Quantiles", "RunRecord", "StudyResult", "success_mask",
        "gap_rms", "gap_success_mask", "wilson_interval", "assemble_study",
    ),
    "study": (
        "DEFAULT_POSITION_BOUND", "CHUNK_MEMORY", "MAX_CHUNK", "MonteCarloError", "ChunkTask",
        "run_chunk", "run_study", "default_chunk_size", "execute_chunks",
    ),
})
