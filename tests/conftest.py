"""Shared fixtures: the paper's scenarios and their planned references, built once per session.

Many test files need sim1 and sim2 and the admissible reference of Lemma 1
over the scenario's horizon (5 s, ``u_max`` from the file). Planning one
costs ~0.4 s; these session-scoped fixtures plan each once for the whole
run. Everything returned is immutable (frozen dataclasses), so sharing it
between test files cannot leak state; derive a modified copy with
``with_simulation`` / ``replace`` instead.

Fixtures
--------
sim_scenarios : dict[str, Scenario]
    ``{"sim1": ..., "sim2": ...}`` as shipped (:func:`lti_microbots.scenario.load_scenario`).
sim_coefficients : dict[str, Coefficients]
    Their coefficients of model (6).
sim_references : dict[str, Reference]
    Their Lemma 1 references on ``[0, simulation.duration]``
    (:func:`lti_microbots.controllability_study.plan_scenario`).
sim_case : tuple[str, Scenario, Reference]
    Parametrized over sim1 and sim2: ``(name, scenario, reference)``.
"""

from __future__ import annotations

import pytest

from lti_microbots.controllability_study import plan_scenario
from lti_microbots.scenario import load_scenario

#: The paper's two built-in scenarios.
SIM_NAMES = ("sim1", "sim2")


@pytest.fixture(scope="session")
def sim_scenarios():
    """The built-in scenarios sim1 and sim2, loaded once."""
    return {name: load_scenario(name) for name in SIM_NAMES}


@pytest.fixture(scope="session")
def sim_coefficients(sim_scenarios):
    """Coefficients of (6) of sim1 and sim2."""
    return {name: s.coefficients for name, s in sim_scenarios.items()}


@pytest.fixture(scope="session")
def sim_references(sim_scenarios):
    """Lemma 1 references of sim1 and sim2 over their own horizon, planned once."""
    return {name: plan_scenario(s) for name, s in sim_scenarios.items()}


@pytest.fixture(scope="session", params=SIM_NAMES)
def sim_case(request, sim_scenarios, sim_references):
    """``(name, scenario, reference)`` for sim1, then sim2."""
    name = request.param
    return name, sim_scenarios[name], sim_references[name]
