"""Scenario -> TOML document -> file -> scenario (issue 18): the writer and the replay files.

``scenario_to_dict`` gives every table and key of a loaded scenario and
``scenario_toml`` writes it with tomli_w; loading the text gives an equal
scenario, for every controller kind and its keys, ``[sensing]``, ``[truth]``,
``[observer]``, ``[normalized]`` and N-robot rows with their ``[truth]``
(hypothesis over generated scenarios). Monte Carlo replay files are that
document with the run's truth: an adaptive run replays bit for bit (its
``adapt*`` keys used to be dropped), and so does a run of a row of three robots.
"""

from __future__ import annotations

import ast
import copy
import re
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from lti_microbots.base.errors import InputError
from lti_microbots.engine.simulation import simulate
from lti_microbots.scenario.load import load_scenario, scenario_from_dict, scenario_from_text
from lti_microbots.scenario.write import scenario_to_dict, scenario_toml
from lti_microbots.studies.montecarlo import study as mc

ROOT = Path(__file__).resolve().parents[1]
FILES = [ROOT / "lti_microbots" / "scenarios" / "sim1.toml",
         ROOT / "lti_microbots" / "scenarios" / "sim2.toml",
         *sorted((ROOT / "analysis" / "scenarios").glob("*.toml"))]


def assert_round_trip(a):
    """load -> to_dict -> write -> load gives an equal scenario (and the same document)."""
    text = scenario_toml(a)
    b = scenario_from_text(text, a.source)
    assert replace(b, source=a.source) == a
    assert b.extensions == a.extensions
    assert b.to_dict() == a.to_dict() == scenario_to_dict(a)
    assert tomllib.loads(text) == a.to_dict()
    return b


@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_every_shipped_scenario_round_trips(path):
    assert_round_trip(load_scenario(path))


def test_the_document_has_every_key_the_loader_resolved():
    doc = load_scenario("sim1").to_dict()
    assert set(doc) == {"name", "description", "design", "gap", "reference", "controller",
                        "simulation"}
    assert doc["design"]["density"] == [5700.0, 7320.0]
    # no start, no join_time in the file: the controller kind's defaults, not written
    assert doc["reference"] == {"x1": 5.54e-3, "v1": -39.0e-3}
    assert doc["controller"] == {"kind": "backstepping", "gains": [25.0, 25.0, 25.0, 3.0],
                                 "u_max": 0.2, "position_scale": 1e-3, "velocity_scale": 1e-2,
                                 "integral": False}
    assert doc["simulation"]["noise_std"] == [1e-4] * 4 and doc["simulation"]["vf"] == 0.0


# --- hypothesis over generated scenarios -------------------------------------------------

SIM1 = tomllib.loads((ROOT / "lti_microbots" / "scenarios" / "sim1.toml").read_text())
ROW3 = tomllib.loads((ROOT / "analysis" / "scenarios" / "row3.toml").read_text())
POS = st.floats(1e-4, 1.0)


@st.composite
def controllers(draw):
    kind = draw(st.sampled_from(["backstepping", "tvlqr", "lqg", "adaptive"]))
    out = {"kind": kind}
    if kind == "backstepping" or draw(st.booleans()):
        out["gains"] = draw(st.lists(st.floats(0.5, 50.0), min_size=4, max_size=4))
    if draw(st.booleans()):
        out["u_max"] = draw(st.floats(0.05, 1.0))
    for key in ("position_scale", "velocity_scale", "input_scale"):
        if draw(st.booleans()):
            out[key] = draw(POS)
    if kind != "backstepping" and draw(st.booleans()):
        out["integral"] = True
        if draw(st.booleans()):
            out["integral_scale"] = draw(POS)
    if kind == "adaptive":
        if draw(st.booleans()):
            out["adapt"] = draw(st.lists(st.sampled_from(["a1", "a2", "alpha1", "alpha2",
                                                          "e1", "e2", "vf"]),
                                         min_size=1, max_size=7, unique=True))
        if draw(st.booleans()):
            out["adapt_spread"] = draw(st.floats(0.001, 0.5))
        if draw(st.booleans()):
            out["adapt_vf_std"] = draw(st.floats(1e-4, 1.0))
        if draw(st.booleans()):
            out["adapt_schedule"] = draw(st.booleans())
    return out


@st.composite
def two_robot_scenarios(draw):
    data = copy.deepcopy(SIM1)
    data["name"] = draw(st.text(min_size=1, max_size=30).filter(lambda s: s.strip()))
    data["description"] = draw(st.text(max_size=40))
    if draw(st.booleans()):  # the coefficients of (6) instead of the physics
        del data["design"]
        data["normalized"] = {"a": [255.3, 174.6], "alpha": [151.05, 162.99],
                              "e": draw(st.lists(st.floats(1e-9, 1e-7), min_size=2,
                                                 max_size=2))}
    elif draw(st.booleans()):
        del data["design"]["density"]  # the default density rule
    data["controller"] = draw(controllers())
    ref = data["reference"]
    if draw(st.booleans()):
        ref["start"] = draw(st.sampled_from(["reference", "measured"]))
        ref["join_time"] = draw(st.floats(0.01, 2.0))
        if draw(st.booleans()):
            ref["coast_time"] = draw(st.floats(0.0, 1.0))
    sim = data["simulation"]
    sim["seed"] = draw(st.integers(0, 2**63 - 1))
    sim["noise_std"] = draw(st.floats(0.0, 1e-3) | st.lists(st.floats(0.0, 1e-3), min_size=4,
                                                             max_size=4))
    if draw(st.booleans()):
        sim["vf"] = draw(st.floats(-1e-2, 1e-2))
    if draw(st.booleans()):
        del sim["stats_window"]
    if draw(st.booleans()):
        table = {}
        if draw(st.booleans()):
            table["preset"] = draw(st.sampled_from(["camera", "mri"]))
        if draw(st.booleans()):
            table["period"] = draw(st.integers(1, 50)) * sim["sample_time"]
        if draw(st.booleans()):
            table["delay"] = draw(st.integers(0, 3))
        if draw(st.booleans()):
            table["position_std"] = draw(st.floats(1e-6, 1e-3)
                                         | st.lists(st.floats(1e-6, 1e-3), min_size=2,
                                                    max_size=2))
        if draw(st.booleans()):
            table["artifact_size"] = draw(st.floats(1e-4, 2e-2))
        data["sensing"] = table
    if draw(st.booleans()):
        data["truth"] = {"a": draw(st.lists(st.floats(150.0, 300.0), min_size=2, max_size=2)),
                         "alpha": draw(st.lists(st.floats(140.0, 170.0), min_size=2,
                                                max_size=2)),
                         "e": [3.01e-8, 1.65e-8]}
        if draw(st.booleans()):
            data["truth"]["contact_distance"] = draw(st.floats(1e-4, 7e-4))
    if draw(st.booleans()):
        data["observer"] = draw(st.fixed_dictionaries({}, optional={
            "model": st.sampled_from(["full", "positions", "single", "centroid"]),
            "estimate_vf": st.booleans(), "accel_std": st.floats(1e-3, 1.0),
            "initial_std": st.lists(st.floats(1e-4, 1e-1), min_size=4, max_size=4),
            "vf_std": st.floats(1e-4, 1e-1), "vf_walk": st.floats(0.0, 1e-2)}))
    return data


@st.composite
def row_scenarios(draw):
    data = copy.deepcopy(ROW3)
    m = data["maneuver"]
    m["gap_change"] = draw(st.floats(-5e-3, 5e-3) | st.lists(st.floats(-5e-3, 5e-3),
                                                             min_size=2, max_size=2))
    m["duration"] = draw(st.floats(0.1, 5.0))
    m["intervals"] = draw(st.integers(1, 200))
    m["margin"] = draw(st.floats(0.0, 1e-3))
    if draw(st.booleans()):
        m["velocities"] = draw(st.lists(st.floats(-0.1, 0.1), min_size=3, max_size=3))
    if draw(st.booleans()):
        m["settle"] = draw(st.booleans())
    if draw(st.booleans()):
        del data["design"]
        data["normalized"] = {"a": [300.0, 250.0, 200.0], "alpha": [140.0, 150.0, 160.0],
                              "e_matrix": [[0.0, 1e-8, 1e-9], [1e-8, 0.0, 1e-8],
                                           [1e-9, 1e-8, 0.0]]}
    data["simulation"]["seed"] = draw(st.integers(0, 1000))
    if draw(st.booleans()):  # a row's true plant (a Monte Carlo replay of a row)
        e = [[0.0 if i == j else draw(st.floats(1e-10, 1e-7)) for j in range(3)]
             for i in range(3)]
        data["truth"] = {"a": draw(st.lists(st.floats(100.0, 500.0), min_size=3, max_size=3)),
                         "alpha": draw(st.lists(st.floats(100.0, 200.0), min_size=3,
                                                max_size=3)), "e_matrix": e}
        if draw(st.booleans()):
            data["truth"]["contact_distances"] = draw(st.lists(st.floats(0.0, 1e-3),
                                                               min_size=2, max_size=2))
    return data


@settings(max_examples=150, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(data=two_robot_scenarios() | row_scenarios())
def test_generated_scenarios_round_trip(data):
    try:
        a = scenario_from_dict(data, "<generated>")
    except InputError:
        assume(False)  # a drawn combination the rules refuse (e.g. x0 against truth)
    b = assert_round_trip(a)
    assert b.controller.kind == data.get("controller", {}).get("kind", b.controller.kind)


def test_a_scenario_with_a_non_finite_value_cannot_be_written():
    doc = load_scenario("sim1").to_dict()
    doc["simulation"]["vf"] = float("nan")
    with pytest.raises(InputError, match="simulation.vf = nan: must be finite"):
        scenario_toml(doc)


def _strings_outside_docstrings(tree):
    docs = {id(n.body[0].value) for n in ast.walk(tree)
            if isinstance(n, (ast.Module, ast.FunctionDef, ast.ClassDef, ast.AsyncFunctionDef))
            and n.body and isinstance(n.body[0], ast.Expr)
            and isinstance(n.body[0].value, ast.Constant)}
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) \
                and id(node) not in docs:
            yield node.value


TABLE_HEADER = re.compile(r"(^|\n)\[(design|normalized|gap|reference|controller|simulation|"
                          r"truth|sensing|observer|maneuver)\]\s*\n")
def _key_line():
    from lti_microbots.estimation.filter_design import OBSERVER_KEYS
    from lti_microbots.estimation.sensing_table import SENSING_KEYS
    from lti_microbots.scenario.checks import _SCHEMA

    keys = {k for table in _SCHEMA.values() for k in table} | set(SENSING_KEYS) \
        | set(OBSERVER_KEYS)
    return re.compile(r"^\s*(" + "|".join(sorted(keys)) + r") = $")


#: The start of an f-string that writes a scenario key: ``f"radius = {...}"``.
KEY_LINE = _key_line()


def test_no_hand_written_toml_in_the_package():
    """Every scenario file the package writes goes through scenario_toml (tomli_w): no table
    header in a string, no ``f"key = {value}"`` line (the former replay writer)."""
    for path in sorted((ROOT / "lti_microbots").rglob("*.py")):
        tree = ast.parse(path.read_text())
        for text in _strings_outside_docstrings(tree):
            assert not TABLE_HEADER.search(text), (path, text[:60])
        for node in ast.walk(tree):
            if isinstance(node, ast.JoinedStr) and node.values \
                    and isinstance(node.values[0], ast.Constant):
                assert not KEY_LINE.match(str(node.values[0].value)), (path, node.lineno)
        imports = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        imports |= {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
        assert path.name == "write.py" or "tomli_w" not in imports, path


# --- Monte Carlo replay files ------------------------------------------------------------

ADAPT = ('kind = "adaptive"\nadapt = ["a1", "alpha2", "vf"]\nadapt_spread = 0.08\n'
         'adapt_vf_std = 0.004\nadapt_schedule = false\n')


@pytest.fixture(scope="module")
def adaptive_study():
    text = (ROOT / "lti_microbots" / "scenarios" / "sim1.toml").read_text()
    text = text.replace("duration = 5.0", "duration = 0.25").replace(
        "stats_window = [3.0, 5.0]", "stats_window = [0.05, 0.25]").replace(
        "[controller]\n", "[controller]\n" + ADAPT)
    text += '\n[observer]\nmodel = "positions"\naccel_std = 0.5\n'
    nominal = scenario_from_text(text, "adaptive-short")
    return nominal, mc.run_study(nominal, runs=4, spread=0.1, x0_spread=0.05, seed=3,
                                 worst=4, measure="positions")


@pytest.mark.slow
def test_an_adaptive_run_replays_bit_for_bit(adaptive_study, tmp_path):
    nominal, study = adaptive_study
    assert study.controller == "adaptive"
    worst = study.worst[0]
    doc = tomllib.loads(worst.scenario_toml)
    ctl = doc["controller"]
    assert (ctl["kind"], ctl["adapt"], ctl["adapt_spread"], ctl["adapt_vf_std"],
            ctl["adapt_schedule"]) == ("adaptive", ["a1", "alpha2", "vf"], 0.08, 0.004, False)
    assert doc["observer"]["accel_std"] == 0.5 and doc["observer"]["model"] == "positions"
    path = tmp_path / "worst.toml"
    path.write_text(worst.scenario_toml)
    i = worst.index
    for replay in (mc.replay_run(nominal, str(path)), mc.replay_run(nominal, worst),
                   simulate(load_scenario(path))):  # the file alone, too
        assert np.array_equal(replay.error[-1], study.outputs["final_error"][i])
        assert np.array_equal(replay.tracking_std, study.outputs["tracking_std"][i])
        assert tuple(replay.error[-1].tolist()) == worst.final_error


def test_replay_files_round_trip_and_keep_every_table(adaptive_study):
    nominal, study = adaptive_study
    run = study.worst[0]
    back = scenario_from_text(run.scenario_toml)
    assert back.controller == replace(nominal.controller, kind="adaptive")
    assert back.coefficients == nominal.coefficients and back.gap == nominal.gap
    assert back.reference == nominal.reference
    assert back.truth.a == tuple(study.inputs.a[run.index].tolist())
    assert back.simulation.x0 == tuple(study.inputs.x0[run.index].tolist())
    assert back.simulation.seed == int(study.inputs.noise_seed[run.index])
    assert_round_trip(back)


def test_replay_files_of_a_row_round_trip_with_its_truth():
    """A row's replay file: the nominal row and [maneuver], a [truth] of e_matrix and
    contact_distances equal to the drawn run bit for bit (the study's bit-for-bit replay
    through simulate is in tests/test_montecarlo.py)."""
    nominal = scenario_from_dict(copy.deepcopy(ROW3), "row3")
    inputs = mc.draw_runs(nominal, 3, 0.1, x0_spread=0.01, seed=5)
    for i in range(3):
        text = mc.scenario_toml(nominal, inputs, i, spread=0.1, seed=5)
        back = scenario_from_text(text)
        assert back.row == nominal.row and back.maneuver == nominal.maneuver
        assert back.row_design == nominal.row_design
        t = back.truth
        assert t.a == tuple(inputs.a[i].tolist()) and t.alpha == tuple(inputs.alpha[i].tolist())
        assert [list(r) for r in t.e_matrix] == inputs.e[i].tolist()
        assert t.contact_distances == tuple(inputs.contact_distance[i].tolist())
        assert back.plant_coefficients == t and t != nominal.row
        assert back.simulation.x0 == tuple(inputs.x0[i].tolist())
        assert back.simulation.seed == int(inputs.noise_seed[i])
        assert "true design: radius = [" in text
        assert_round_trip(back)
