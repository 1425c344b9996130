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
    ``{"sim1": ..., "sim2": ...}`` as shipped (:func:`lti_microbots.scenario.load.load_scenario`).
sim_coefficients : dict[str, Coefficients]
    Their coefficients of model (6).
sim_references : dict[str, Reference]
    Their Lemma 1 references on ``[0, simulation.duration]``
    (:func:`lti_microbots.studies.controllability.plan_scenario`).
sim_case : tuple[str, Scenario, Reference]
    Parametrized over sim1 and sim2: ``(name, scenario, reference)``.
short_toml : str
    A short sim1-like scenario (0.3 s, Ts = 1 ms, noise 0.1 mm, seed 3) as TOML
    text, for tests that edit it (``str.replace``) or write it to a file.
short : Scenario
    That scenario, loaded once.
"""

from __future__ import annotations

from importlib import resources

import pytest

from lti_microbots.scenario.load import load_scenario, scenario_from_text
from lti_microbots.studies.controllability import plan_scenario

#: The short scenario of ``short_toml`` (sim1's normalized coefficients, 0.3 s).
SHORT_TOML = """
name = "short"
[normalized]
a = [255.3, 174.6]
alpha = [151.05, 162.99]
e = [3.01e-8, 1.65e-8]
[gap]
expr = "1e-3*(12 - exp(0.01*chi4/chi3*t))"
[reference]
x1 = 5.54e-3
v1 = -39.0e-3
[controller]
gains = [25.0, 25.0, 25.0, 3.0]
u_max = 0.2
[simulation]
x0 = [5.6e-3, -5.5e-3, -0.03, -0.05]
duration = 0.3
sample_time = 1e-3
noise_std = 1e-4
seed = 3
stats_window = [0.1, 0.3]
"""

#: The paper's two built-in scenarios.
#: A small three-robot row: a 4-piece 0.4 s maneuver (plans in a few seconds), tracked by
#: tvlqr from a state off the plan; tests that need a row start from it
#: (:func:`row3_small_text`), changing only what they are about.
ROW3_SMALL = """
name = "row3-small"
[design]
radius = [0.30e-3, 0.36e-3, 0.42e-3]
magnetic_ratio = [0.6, 0.8, 0.97]
magnetization = 1.23e6
wall_ratio = [0.5, 0.5, 0.5]
viscosity = 0.0211
[maneuver]
positions = [0.0, -15e-3, -30e-3]
gap_change = 0.4e-3
duration = 0.4
intervals = 4
[controller]
kind = "tvlqr"
u_max = 0.5
position_scale = 1e-4
[simulation]
x0 = [0.0, -15e-3, -30e-3, 0.02, 0.02, 0.02]
duration = 0.4
sample_time = 1e-2
"""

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


@pytest.fixture(scope="session")
def short_toml():
    """The short scenario as TOML text."""
    return SHORT_TOML


@pytest.fixture(scope="session")
def short():
    """The short scenario, loaded once."""
    return scenario_from_text(SHORT_TOML, "<short>")


@pytest.fixture(scope="session")
def sim1_variant():
    """``sim1_variant(folder, stem, **subs)``: sim1.toml written to ``folder/stem.toml``
    with whole lines replaced (``subs = {line prefix: new line}``); returns the path."""
    def write(folder, stem, **subs):
        text = resources.files("lti_microbots").joinpath("scenarios/sim1.toml").read_text()
        lines = []
        for ln in text.splitlines():
            key = next((k for k in subs if ln.startswith(k)), None)
            lines.append(subs[key] if key else ln)
        path = folder / f"{stem}.toml"
        path.write_text("\n".join(lines) + "\n")
        return path

    return write


@pytest.fixture(scope="session")
def row3_small_text():
    """The text of :data:`ROW3_SMALL` (a small three-robot row scenario)."""
    return ROW3_SMALL
