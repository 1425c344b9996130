"""Scenario files: the TOML schema, its checks, loading and writing.

The names below load lazily (PEP 562): importing the package imports none of its
modules.
"""

from ..base.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "checks": (),
    "load": (
        "BUILTIN_SCENARIOS", "MAX_SCENARIO_BYTES", "MAX_NAME_LENGTH", "MAX_STRING_LENGTH",
        "MAX_NESTING_DEPTH",
        "Scenario", "load_scenario", "scenario_from_dict", "scenario_from_text",
    ),
    "specs": (
        "REFERENCE_STARTS", "DEFAULT_JOIN_TIME", "ReferenceSpec", "CONTROLLER_KINDS",
        "DEFAULT_SCALES", "DEFAULT_INTEGRAL_TIME", "ControllerSpec", "SimulationSpec",
        "MissingTable", "DEFAULT_MANEUVER_INTERVALS", "DEFAULT_MANEUVER_MARGIN", "ManeuverSpec",
    ),
    "write": ("scenario_to_dict", "scenario_toml", "toml_comment"),
}, former="scenario")
