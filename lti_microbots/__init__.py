"""lti-microbots: two magnetic microrobots driven by one shared input, on python-control.

Reproduces and extends Fruchard, Sadelli and Ferreira, "Local controllability,
trajectory planning and stabilization of a two-agent underactuated
microrobotic system". SI units throughout.
"""

from .errors import ComputationError, ContactError, InputError
from .parameters import Coefficients, Design, Robot
from .plant import dynamics, jacobian_input, jacobian_state, plant_system
from .scenario import Scenario, load_scenario

__version__ = "0.1.0"

__all__ = [
    "Coefficients",
    "ComputationError",
    "ContactError",
    "Design",
    "InputError",
    "Robot",
    "Scenario",
    "dynamics",
    "jacobian_input",
    "jacobian_state",
    "load_scenario",
    "plant_system",
]
