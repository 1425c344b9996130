"""lti-microbots: two (and N) magnetic microrobots driven by one shared input, on python-control.

Reproduces and extends Fruchard, Sadelli and Ferreira, "Local controllability,
trajectory planning and stabilization of a two-agent underactuated
microrobotic system". SI units throughout.

The package is layered, one folder a layer, imports pointing down only
(docs/architecture.md)::

    base < numerics < model < ltv < planning < estimation < controllers
         < scenario < engine < blocks < studies < reports < cli

This namespace holds the names most scripts need; every layer's package
exports its own (``lti_microbots.ltv``, ``lti_microbots.engine`` ...). Names
load lazily: ``import lti_microbots`` imports neither python-control nor
scipy.signal, sympy or matplotlib.
"""

from .base.lazy import attach, install_former_modules

__version__ = "0.1.0"

install_former_modules()  # the flat modules of earlier releases, with a DeprecationWarning

__getattr__, __dir__, __all__ = attach(__name__, {
    "base.errors": ("InputError", "ComputationError", "ContactError"),
    "base.warnings": ("LtiMicrobotsWarning", "ConvergenceWarning", "AccuracyWarning",
                      "ObservabilityWarning"),
    "model.parameters": ("Robot", "Design", "Coefficients"),
    "model.row": ("RowCoefficients",),
    "model.plant": ("dynamics", "jacobian_state", "jacobian_input", "plant_system"),
    "scenario.load": ("Scenario", "load_scenario", "scenario_from_text"),
    "planning.trajectory": ("Reference", "plan_reference"),
    "planning.maneuver": ("ManeuverPlan", "plan_maneuver"),
    "ltv.system": ("LTVSystem", "silverman_meadows"),
    "ltv.gramians": ("controllability_gramian", "sliding_gramian"),
    "ltv.steering": ("minimum_energy_input",),
    "ltv.controllability": ("analyze_controllability", "check_conditions", "critical_gaps"),
    "estimation.measurement": ("measurement_model",),
    "estimation.filter_design": ("design_filter",),
    "estimation.ekf": ("TwoRobotEKF",),
    "estimation.observability": ("analyze_observability",),
    "engine.kernel": ("run_loop",),
    "engine.simulation": ("prepare_loop", "simulate", "simulate_batch", "SimulationResult",
                          "closed_loop_system"),
    "blocks.sampled": ("sampled_plant_system", "sampled_controller_system",
                       "observer_loop_system"),
    "studies.montecarlo.study": ("run_study",),
    "studies.comparison": ("compare",),
    "studies.atlas.grid_runner": ("run_atlas",),
    "studies.reproduction": ("run_reproduction",),
}, former="")
