"""The physical model: parameters and coefficients, the plant (6) for two and N robots, its
Jacobian (8), ETDRK4 steps with the input held and exact contact location.

The names below load lazily (PEP 562): importing the package imports none of its
modules.
"""

from ..base.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "arrays": ("plant_arrays",),
    "contact": ("ContactTimes", "locate_contacts", "locate_contact"),
    "held": ("held_rhs", "HeldRun", "integrate_held"),
    "invariants": (
        "InputFreeFamily", "input_free_family", "q_coordinates", "pair_weights",
        "invariant_values", "invariant_rates", "pair_invariant", "pair_invariant_rate",
        "gap_subfamily", "distance_upper_bound", "AttainableChange", "attainable_change",
        "MemberCheck", "InvariantVerdict", "invariant_verdict",
    ),
    "paper": ("TABLE_I_X_R0", "TABLE_II"),
    "parameters": (
        "finite_number", "MU0", "NDFEB_DENSITY", "PAYLOAD_DENSITY", "NDFEB_MAGNETIZATION",
        "default_density", "Robot", "Design", "Coefficients", "interaction_coefficient",
        "RowDesign",
    ),
    "plant": (
        "STATE_NAMES", "INPUT_NAMES", "coefficient_arrays", "scalar_dynamics", "state_matrix",
        "jacobian_input", "plant_system",
    ),
    "row": (
        "RowCoefficients", "state_names", "input_matrix", "state_matrix_jet", "solution_jet",
        "gaps", "positions_from_gaps", "row_system",
    ),
    "stepping": ("ETDStepper", "saturate"),
})
