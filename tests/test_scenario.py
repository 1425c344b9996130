"""Tests of scenario files (docs/contract.md section 1): loading, every rule, robustness."""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import tomllib
from importlib import resources

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from lti_microbots.base.errors import InputError
from lti_microbots.numerics.expressions import TimeFunction
from lti_microbots.scenario.load import (
    BUILTIN_SCENARIOS,
    Scenario,
    load_scenario,
    scenario_from_dict,
    scenario_from_text,
)
from lti_microbots.studies.atlas.grid import scenario_data

SIM_TEXT = {
    name: resources.files("lti_microbots").joinpath(f"scenarios/{name}.toml").read_text()
    for name in BUILTIN_SCENARIOS
}
SIM1 = tomllib.loads(SIM_TEXT["sim1"])

NORMALIZED_TEXT = """
name = "norm"
description = "sim1, normalized (docs/contract.md example)"

[normalized]
a = [255.3, 174.6]
alpha = [151.0, 163.0]
e = [3.01e-8, 1.65e-8]

[gap]
expr = "1e-3*(12 - exp(0.01*chi4/chi3*t))"

[reference]
x1 = 5.54e-3
v1 = -39.0e-3

[controller]
gains = [25.0, 25.0, 25.0, 3.0]

[simulation]
x0 = [1e-9, 0.0, 0.2, 0.2]
duration = 2.0
sample_time = 1e-3
"""
NORMALIZED = tomllib.loads(NORMALIZED_TEXT)


# ---------------------------------------------------------------------------
# a tiny TOML writer (enough for the documents of these tests)


def _toml_string(text: str) -> str:
    out = json.dumps(text, ensure_ascii=False)  # JSON escapes are TOML escapes
    return out.replace("\x7f", "\\u007f")


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return _toml_string(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{_toml_string(k)} = {_toml_value(v)}"
                               for k, v in value.items()) + "}"
    raise TypeError(type(value))


def to_toml(doc: dict) -> str:
    """Top-level scalars and lists first, then one [table] per dict (inline below that)."""
    lines = [f"{_toml_string(k)} = {_toml_value(v)}" for k, v in doc.items()
             if not isinstance(v, dict)]
    for key, table in doc.items():
        if isinstance(table, dict):
            lines.append(f"\n[{_toml_string(key)}]")
            lines += [f"{_toml_string(k)} = {_toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def test_writer_round_trips_sim1():
    assert tomllib.loads(to_toml(SIM1)) == SIM1
    odd = {"a": [1, 2.5, "x\x7f\n", True, [], {"b": -math.inf}], "t": {"k": {"z": 1}}}
    back = tomllib.loads(to_toml(odd))
    assert back["a"][:5] == [1, 2.5, "x\x7f\n", True, []]
    assert back["a"][5]["b"] == -math.inf and back["t"] == {"k": {"z": 1}}


# ---------------------------------------------------------------------------
# loading


@pytest.mark.parametrize("name", BUILTIN_SCENARIOS)
def test_builtin_scenarios_load(name):
    sc = load_scenario(name)
    assert isinstance(sc, Scenario)
    assert sc.name == name and sc.source == name
    assert sc.design is not None
    assert isinstance(sc.gap, TimeFunction)
    # sim2 ships 0.2 ms: at 1 ms its sampled loop is unstable (see test_closed_loop_report)
    assert sc.simulation.duration == 5.0
    assert sc.simulation.sample_time == {"sim1": 1e-3, "sim2": 2e-4}[name]
    assert sc.simulation.noise_std == (1e-4,) * 4
    assert sc.simulation.stats_window == (3.0, 5.0)
    assert sc.controller.u_max == 0.2
    assert_allclose(sc.coefficients.contact_distance,
                    sum(r.radius for r in sc.design.robots), rtol=1e-15)


def test_sim1_contents():
    sc = load_scenario("sim1")
    assert sc.simulation.x0 == (8e-3, -7.5e-3, 0.2, 0.2)
    assert sc.controller.gains == (25.0, 25.0, 25.0, 3.0)
    assert sc.reference.x1 == 5.54e-3 and sc.reference.v1 == -39.0e-3
    c = sc.coefficients
    # f(0) = 1e-3 (12 - 1) = 11 mm; f(t) = 1e-3 (12 - exp(0.01 chi4/chi3 t))
    assert_allclose(sc.gap(0.0), 11e-3, rtol=1e-14)
    t = 2.5
    assert_allclose(sc.gap(t), 1e-3 * (12 - math.exp(0.01 * c.chi4 / c.chi3 * t)), rtol=1e-13)


def test_sim2_contents():
    sc = load_scenario("sim2")
    assert sc.reference.v1 is None  # chi3 = 0: the velocity follows from f
    assert sc.coefficients.same_sensitivity
    assert sc.simulation.x0 == (8e-3, -6e-3, -0.2, -0.2)
    t = 0.7
    expected = 1.25e-2 * (1 - 0.75 * math.sin(3 * t) * math.exp(-0.5 * t)) ** -0.25
    assert_allclose(sc.gap(t), expected, rtol=1e-13)


def test_normalized_scenario_loads():
    sc = scenario_from_text(NORMALIZED_TEXT, "norm.toml")
    assert sc.design is None and sc.source == "norm.toml"
    c = sc.coefficients
    assert c.a == (255.3, 174.6) and c.alpha == (151.0, 163.0) and c.e == (3.01e-8, 1.65e-8)
    assert c.contact_distance == 0.0  # with [normalized] the robots touch at p1 = p2
    assert sc.controller.u_max is None
    assert sc.simulation.noise_std == (0.0,) * 4
    assert sc.simulation.seed == 0 and sc.simulation.stats_window is None
    assert_allclose(sc.gap(0.0), 11e-3, rtol=1e-14)


def test_load_from_path(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text(SIM_TEXT["sim2"].replace('name = "sim2"', 'name = "mine"'))
    sc = load_scenario(path)
    assert sc.name == "mine" and sc.source == str(path)
    assert sc.coefficients == load_scenario("sim2").coefficients
    assert load_scenario(str(path)).name == "mine"


@pytest.mark.parametrize("kind", ["missing", "directory", "binary", "not toml"])
@pytest.mark.parametrize("depth", [0, 12], ids=["short", "long path"])
def test_load_bad_paths(tmp_path, kind, depth):
    # the message names the whole path, however long the machine's tmp_path is
    # (CI's /tmp/pytest-of-root/pytest-101/popen-gw0/... once pushed it past 80)
    folder = tmp_path.joinpath(*["a_folder_of_ten"] * depth)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "x.toml"
    assert depth == 0 or len(str(path)) > 200
    if kind == "directory":
        path.mkdir()
    elif kind == "binary":
        path.write_bytes(b"\xff\xfe\x00name = 1")
    elif kind == "not toml":
        path.write_text("name = = 1")
    with pytest.raises(InputError) as info:
        load_scenario(path)
    assert info.value.key == "scenario"
    assert f"scenario = {str(path)!r}: " in str(info.value)
    with pytest.raises(InputError) as info:
        scenario_data(path)  # the atlas reads a scenario through the same door
    assert f"scenario = {str(path)!r}: " in str(info.value)


def test_extension_table_kept():
    doc = copy.deepcopy(SIM1)
    doc["observer"] = {"kind": "ekf"}
    sc = scenario_from_dict(doc)
    assert sc.extensions == {"observer": {"kind": "ekf"}}
    doc["observer"] = 3
    with pytest.raises(InputError, match=r"^observer = 3: must be a table"):
        scenario_from_dict(doc)


def test_optional_keys():
    doc = copy.deepcopy(SIM1)
    del doc["design"]["density"], doc["description"], doc["controller"]["u_max"]
    for key in ("noise_std", "seed", "stats_window"):
        del doc["simulation"][key]
    sc = scenario_from_text(to_toml(doc))
    assert sc.description == "" and sc.controller.u_max is None
    assert_allclose([r.density for r in sc.design.robots], [5700.0, 7320.0], rtol=1e-13)
    assert sc.simulation.noise_std == (0.0,) * 4
    doc["simulation"]["noise_std"] = [1e-4, 1e-4, 1e-3, 1e-3]
    assert scenario_from_dict(doc).simulation.noise_std == (1e-4, 1e-4, 1e-3, 1e-3)


# ---------------------------------------------------------------------------
# every rule: (mutation, key fragment, rule fragment)


def _set(path, value, base=None):
    def mutate(doc):
        *tables, key = path.split(".")
        node = doc
        for t in tables:
            node = node[t]
        node[key] = value
    mutate.base = base
    return mutate


def _del(path, base=None):
    def mutate(doc):
        *tables, key = path.split(".")
        node = doc
        for t in tables:
            node = node[t]
        del node[key]
    mutate.base = base
    return mutate


def _both(doc):
    doc["normalized"] = dict(NORMALIZED["normalized"])


NAN, INF = float("nan"), float("inf")
R12 = 0.36e-3 + 0.405e-3  # contact distance of sim1

RULES = [
    # exactly one of [design] / [normalized]
    (_both, "design/normalized", "exactly one"),
    (_del("design"), "design/normalized", "exactly one"),
    # unknown keys at every level
    (_set("colour", "red"), "colour", "unknown key"),
    (_set("design.colour", 1), "design.colour", "unknown key"),
    (_set("normalized.b", [1.0, 2.0], base="norm"), "normalized.b", "unknown key"),
    (_set("gap.expr2", "t"), "gap.expr2", "unknown key"),
    (_set("reference.x2", 0.0), "reference.x2", "unknown key"),
    (_set("controller.k", 1.0), "controller.k", "unknown key"),
    (_set("simulation.dt", 1e-3), "simulation.dt", "unknown key"),
    # each missing required key
    (_del("name"), "name", "is required"),
    (_del("design.radius"), "design.radius", "is required"),
    (_del("design.magnetic_ratio"), "design.magnetic_ratio", "is required"),
    (_del("design.magnetization"), "design.magnetization", "is required"),
    (_del("design.wall_ratio"), "design.wall_ratio", "is required"),
    (_del("design.viscosity"), "design.viscosity", "is required"),
    (_del("normalized.a", base="norm"), "normalized.a", "is required"),
    (_del("normalized.alpha", base="norm"), "normalized.alpha", "is required"),
    (_del("normalized.e", base="norm"), "normalized.e", "is required"),
    (_del("gap.expr"), "gap.expr", "is required"),
    (_del("reference.x1"), "reference.x1", "is required"),
    (_del("controller.gains"), "controller.gains", "is required"),
    (_del("simulation.x0"), "simulation.x0", "is required"),
    (_del("simulation.duration"), "simulation.duration", "is required"),
    (_del("simulation.sample_time"), "simulation.sample_time", "is required"),
    # wrong lengths and types
    (_set("design.radius", [1e-4, 1e-4, 1e-4]), "design.magnetic_ratio", "must have 3 values"),
    (_set("design.radius", [1e-4]), "design.radius", "must have N >= 2 values"),
    (_set("design.magnetic_ratio", [0.5]), "design.magnetic_ratio", "must have 2 values"),
    (_set("design.wall_ratio", []), "design.wall_ratio", "must have 2 values"),
    (_set("design.density", [1.0, 2.0, 3.0]), "design.density", "must have 2 values"),
    (_set("normalized.a", [1.0], base="norm"), "normalized.a", "must have N >= 2 values"),
    (_set("normalized.e", [0.0, 0.0, 0.0], base="norm"), "normalized.e", "must have 2"),
    (_set("controller.gains", [1.0, 2.0, 3.0]), "controller.gains", "must have 4 values"),
    (_set("simulation.x0", [1.0, 0.0, 0.0]), "simulation.x0", "must have 4 values"),
    (_set("simulation.noise_std", [0.0, 0.0, 0.0]), "simulation.noise_std", "must have 4"),
    (_set("simulation.stats_window", [1.0, 2.0, 3.0]), "simulation.stats_window", "must have 2"),
    (_set("design.radius", 1e-4), "design.radius", "must be a list of N >= 2"),
    (_set("simulation.x0", "fast"), "simulation.x0", "must be a list of 4"),
    (_set("design.viscosity", "thick"), "design.viscosity", "must be a number"),
    (_set("design.viscosity", True), "design.viscosity", "must be a number"),
    (_set("design.radius", [1e-4, [1e-4]]), "design.radius[1]", "must be a number"),
    (_set("design", 5), "design", "must be a table"),
    (_set("gap", "t"), "gap", "must be a table"),
    (_set("gap.expr", 5), "gap.expr", "must be a string"),
    (_set("name", ""), "name", "non-empty string"),
    (_set("name", 3), "name", "non-empty string"),
    (_set("description", 3), "description", "must be a string"),
    # non-finite numbers (TOML nan / inf literals)
    (_set("design.radius", [NAN, 1e-4]), "design.radius[0]", "must be finite"),
    (_set("design.viscosity", INF), "design.viscosity", "must be finite"),
    (_set("design.magnetization", -INF), "design.magnetization", "must be finite"),
    (_set("design.wall_ratio", [0.5, NAN]), "design.wall_ratio[1]", "must be finite"),
    (_set("design.density", [NAN, 1e3]), "design.density[0]", "must be finite"),
    (_set("normalized.alpha", [INF, 1.0], base="norm"), "normalized.alpha[0]", "finite"),
    (_set("reference.x1", NAN), "reference.x1", "must be finite"),
    (_set("reference.v1", INF), "reference.v1", "must be finite"),
    (_set("controller.gains", [1.0, 1.0, NAN, 1.0]), "controller.gains[2]", "finite"),
    (_set("controller.u_max", INF), "controller.u_max", "must be finite"),
    (_set("simulation.x0", [NAN, 0.0, 0.0, 0.0]), "simulation.x0[0]", "must be finite"),
    (_set("simulation.duration", INF), "simulation.duration", "must be finite"),
    (_set("simulation.sample_time", NAN), "simulation.sample_time", "must be finite"),
    (_set("simulation.noise_std", NAN), "simulation.noise_std", "must be finite"),
    (_set("simulation.stats_window", [0.0, INF]), "simulation.stats_window[1]", "finite"),
    (_set("simulation.duration", 10**400), "simulation.duration", "must be finite"),
    # non-positive radius, viscosity, wall ratio, gains, magnetization, density
    (_set("design.radius", [0.36e-3, -0.0004]), "design.radius[1]", "must be > 0"),
    (_set("design.radius", [0.0, 0.4e-3]), "design.radius[0]", "must be > 0"),
    (_set("design.viscosity", 0.0), "design.viscosity", "must be > 0"),
    (_set("design.viscosity", -0.0211), "design.viscosity", "must be > 0"),
    (_set("design.wall_ratio", [0.0, 0.4]), "design.wall_ratio[0]", "must be > 0"),
    (_set("design.wall_ratio", [0.5, -0.4]), "design.wall_ratio[1]", "must be > 0"),
    (_set("design.magnetization", 0), "design.magnetization", "must be > 0"),
    (_set("design.density", [5700.0, 0.0]), "design.density[1]", "must be > 0"),
    (_set("controller.gains", [25.0, 0.0, 25.0, 3.0]), "controller.gains[1]", "must be > 0"),
    (_set("controller.gains", [-1.0, 1.0, 1.0, 1.0]), "controller.gains[0]", "must be > 0"),
    (_set("normalized.a", [0.0, 1.0], base="norm"), "normalized.a[0]", "must be > 0"),
    (_set("normalized.alpha", [1.0, -1.0], base="norm"), "normalized.alpha[1]", "must be > 0"),
    (_set("normalized.e", [-1e-9, 0.0], base="norm"), "normalized.e[0]", "must be >= 0"),
    # derived coefficients out of double range
    (_set("design.radius", [1e-200, 1e-200]), "derived a[0]", "must be finite"),
    (_set("design.magnetization", 1e300), "derived e[0]", "must be finite"),
    # magnetic ratio outside (0, 1]
    (_set("design.magnetic_ratio", [0.0, 0.97]), "design.magnetic_ratio[0]", "(0, 1]"),
    (_set("design.magnetic_ratio", [0.7, 1.2]), "design.magnetic_ratio[1]", "(0, 1]"),
    (_set("design.magnetic_ratio", [-0.7, 0.9]), "design.magnetic_ratio[0]", "(0, 1]"),
    # x0: robot 1 ahead, not touching
    (_set("simulation.x0", [-1e-2, 1e-2, 0.0, 0.0]), "simulation.x0", "p1 - p2 > r1 + r2"),
    (_set("simulation.x0", [1e-2, 1e-2, 0.0, 0.0]), "simulation.x0", "p1 - p2 > r1 + r2"),
    (_set("simulation.x0", [R12, 0.0, 0.0, 0.0]), "simulation.x0", "not touching"),
    (_set("simulation.x0", [0.5e-3, 0.0, 0.0, 0.0]), "simulation.x0", "not touching"),
    (_set("simulation.x0", [0.0, 0.0, 0.0, 0.0], base="norm"), "simulation.x0", "p1 > p2"),
    (_set("simulation.x0", [0.0, 1e-9, 0.0, 0.0], base="norm"), "simulation.x0", "p1 > p2"),
    # u_max, times
    (_set("controller.u_max", 0.0), "controller.u_max", "must be > 0"),
    (_set("controller.u_max", -0.2), "controller.u_max", "must be > 0"),
    (_set("simulation.sample_time", 0.0), "simulation.sample_time", "must be > 0"),
    (_set("simulation.sample_time", -1e-3), "simulation.sample_time", "must be > 0"),
    (_set("simulation.sample_time", 5.5), "simulation.sample_time", "<= duration"),
    (_set("simulation.duration", 0.0), "simulation.duration", "must be > 0"),
    (_set("simulation.duration", -5.0), "simulation.duration", "must be > 0"),
    (_set("simulation.stats_window", [-1.0, 5.0]), "simulation.stats_window", "0 <= start"),
    (_set("simulation.stats_window", [3.0, 5.5]), "simulation.stats_window", "<= duration"),
    (_set("simulation.stats_window", [4.0, 3.0]), "simulation.stats_window", "start <= end"),
    (_set("simulation.duration", 2.0), "simulation.stats_window", "<= duration = 2 s"),
    # noise and seed
    (_set("simulation.noise_std", -1e-4), "simulation.noise_std", "must be >= 0"),
    (_set("simulation.noise_std", [1e-4, -1e-4, 0.0, 0.0]), "simulation.noise_std[1]", ">= 0"),
    (_set("simulation.noise_std", "big"), "simulation.noise_std", "must be a number"),
    (_set("simulation.seed", -1), "simulation.seed", "integer >= 0"),
    (_set("simulation.seed", 1.5), "simulation.seed", "integer >= 0"),
    (_set("simulation.seed", "0"), "simulation.seed", "integer >= 0"),
    (_set("simulation.seed", True), "simulation.seed", "integer >= 0"),
    # reference
    (_del("reference.v1"), "reference.v1", "chi3"),
    # gap formula: a whitelist, never code
    (_set("gap.expr", "__import__('os').system('true')"), "gap.expr", "not allowed"),
    (_set("gap.expr", "open('/etc/passwd').read()"), "gap.expr", "not allowed"),
    (_set("gap.expr", "t.__class__"), "gap.expr", "attribute access"),
    (_set("gap.expr", "lambda: 1"), "gap.expr", "not allowed"),
    (_set("gap.expr", "1e-3*(12 - "), "gap.expr", "invalid syntax"),
    (_set("gap.expr", "x + t"), "gap.expr", "name 'x' is not allowed"),
    (_set("gap.expr", ""), "gap.expr", "empty"),
]


def _apply(mutation) -> dict:
    base = NORMALIZED if getattr(mutation, "base", None) == "norm" else SIM1
    doc = copy.deepcopy(base)
    mutation(doc)
    return doc


@pytest.mark.parametrize(("mutation", "key", "rule"), RULES,
                         ids=[f"{i}-{k}-{r}" for i, (_, k, r) in enumerate(RULES)])
def test_each_rule(mutation, key, rule):
    doc = _apply(mutation)
    with pytest.raises(InputError) as info:
        scenario_from_text(to_toml(doc))
    message = str(info.value)
    assert info.value.key == key or info.value.key.startswith(key), message
    assert message.startswith(f"{info.value.key} = "), message
    assert rule in message, message
    assert "\n" not in message
    # the dict entry point gives the same refusal
    with pytest.raises(InputError) as again:
        scenario_from_dict(_apply(mutation))
    assert str(again.value) == message


def test_radius_message_exact():
    doc = copy.deepcopy(SIM1)
    doc["design"]["radius"] = [0.36e-3, -0.0004]
    with pytest.raises(InputError) as info:
        scenario_from_text(to_toml(doc))
    assert str(info.value) == "design.radius[1] = -0.0004 m: must be > 0"


def test_unknown_key_lists_allowed_keys():
    with pytest.raises(InputError) as info:
        scenario_from_dict(_apply(_set("simulation.dt", 1e-3)))
    assert "duration" in str(info.value) and "sample_time" in str(info.value)


@pytest.mark.parametrize(
    "text",
    [
        'name = "x"\nname = "y"\n',  # duplicate key
        "name = \n",
        "[design\n",
        'name = "unterminated\n',
        SIM_TEXT["sim1"].replace("viscosity = 0.0211", "viscosity = 0,0211"),
        SIM_TEXT["sim1"] + "\n[design]\nradius = [1, 2]\n",  # table defined twice
        "x = " + "[" * 5000 + "]" * 5000,  # recursion
        "x = 1" + "0" * 5000,  # integer beyond Python's str -> int limit
    ],
)
def test_invalid_toml(text):
    with pytest.raises(InputError) as info:
        scenario_from_text(text, "bad.toml")
    assert info.value.key == "scenario"
    assert str(info.value).startswith("scenario = 'bad.toml': ")
    assert "TOML" in str(info.value)


@pytest.mark.parametrize("literal", ["nan", "+nan", "-nan", "inf", "+inf", "-inf"])
def test_toml_nonfinite_literals(literal):
    text = SIM_TEXT["sim1"].replace("viscosity = 0.0211", f"viscosity = {literal}")
    with pytest.raises(InputError, match=r"^design\.viscosity = .*: must be finite"):
        scenario_from_text(text)


def test_gap_formula_does_not_run_code(tmp_path):
    sentinel = tmp_path / "pwned"
    doc = copy.deepcopy(SIM1)
    doc["gap"]["expr"] = f"__import__('os').system('touch {sentinel}')"
    with pytest.raises(InputError, match=r"^gap\.expr = "):
        scenario_from_text(to_toml(doc))
    doc["gap"]["expr"] = f"exp(__import__('pathlib').Path('{sentinel}').touch())"
    with pytest.raises(InputError, match=r"^gap\.expr = "):
        scenario_from_text(to_toml(doc))
    assert not sentinel.exists()


def test_v1_optional_when_chi3_is_zero():
    sc = load_scenario("sim2")
    assert sc.reference.v1 is None
    text = SIM_TEXT["sim2"].replace("x1 = 6.29e-3", "x1 = 6.29e-3\nv1 = -49.4e-3")
    assert scenario_from_text(text).reference.v1 == -49.4e-3


def test_x0_boundary_just_apart_is_accepted():
    doc = _apply(_set("simulation.x0", [R12 * (1 + 1e-9), 0.0, 0.0, 0.0]))
    assert scenario_from_dict(doc).simulation.x0[0] > R12


# ---------------------------------------------------------------------------
# with_simulation / with_controller validate again


@pytest.mark.parametrize(
    ("changes", "key"),
    [
        ({"x0": (0.0, 1e-3, 0.0, 0.0)}, "simulation.x0"),
        ({"x0": (1e-2, 0.0, 0.0)}, "simulation.x0"),
        ({"x0": (1e-2, 0.0, NAN, 0.0)}, "simulation.x0[2]"),
        ({"duration": -1.0}, "simulation.duration"),
        ({"duration": "5"}, "simulation.duration"),
        ({"duration": 2.0}, "simulation.stats_window"),
        ({"sample_time": 0.0}, "simulation.sample_time"),
        ({"sample_time": 6.0}, "simulation.sample_time"),
        ({"noise_std": -1.0}, "simulation.noise_std"),
        ({"noise_std": (0.0, 0.0)}, "simulation.noise_std"),
        ({"seed": -3}, "simulation.seed"),
        ({"seed": 2.0}, "simulation.seed"),
        ({"stats_window": (0.0, 9.0)}, "simulation.stats_window"),
    ],
)
def test_with_simulation_revalidates(changes, key):
    sc = load_scenario("sim1")
    with pytest.raises(InputError) as info:
        sc.with_simulation(**changes)
    assert info.value.key == key, str(info.value)


def test_with_simulation_normalizes():
    sc = load_scenario("sim1")
    new = sc.with_simulation(noise_std=0.0, x0=[1e-2, 0, 0, 0], duration=4, seed=7,
                             stats_window=None)
    assert new.simulation.noise_std == (0.0,) * 4
    assert new.simulation.x0 == (1e-2, 0.0, 0.0, 0.0)
    assert isinstance(new.simulation.duration, float) and new.simulation.seed == 7
    assert sc.simulation.noise_std == (1e-4,) * 4  # the original is unchanged
    assert new.coefficients is sc.coefficients and new.gap is sc.gap
    hash(new.simulation)  # tuples only, so hashable


@pytest.mark.parametrize(
    ("changes", "key"),
    [
        ({"gains": (1.0, 1.0, 1.0)}, "controller.gains"),
        ({"gains": (1.0, 0.0, 1.0, 1.0)}, "controller.gains[1]"),
        ({"gains": (1.0, NAN, 1.0, 1.0)}, "controller.gains[1]"),
        ({"u_max": 0.0}, "controller.u_max"),
        ({"u_max": INF}, "controller.u_max"),
        ({"u_max": "0.2"}, "controller.u_max"),
    ],
)
def test_with_controller_revalidates(changes, key):
    sc = load_scenario("sim2")
    with pytest.raises(InputError) as info:
        sc.with_controller(**changes)
    assert info.value.key == key, str(info.value)


def test_with_controller_valid():
    sc = load_scenario("sim2")
    new = sc.with_controller(gains=[1, 2, 3, 4], u_max=None)
    assert new.controller.gains == (1.0, 2.0, 3.0, 4.0) and new.controller.u_max is None
    assert sc.controller.u_max == 0.2
    with pytest.raises(dataclasses.FrozenInstanceError):
        new.controller.u_max = 1.0


# ---------------------------------------------------------------------------
# robustness: arbitrary documents give a Scenario or an InputError, nothing else

KNOWN_KEYS = ["name", "description", "design", "normalized", "gap", "reference", "controller",
              "simulation", "observer", "radius", "magnetic_ratio", "magnetization", "density",
              "wall_ratio", "viscosity", "a", "alpha", "e", "expr", "x1", "v1", "gains", "u_max",
              "x0", "duration", "sample_time", "noise_std", "seed", "stats_window"]
EXPRESSIONS = ["t", "1e-3*(12 - exp(0.01*chi4/chi3*t))", "1/t", "log(t)", "sqrt(-1)",
               "1.25e-2*(1 + (-0.75)*sin(3*t)*exp(-0.5*t))**(-1/4)", "t**1000",
               "exp(exp(exp(t)))", "__import__('os')", "0*t", "1e-2", "e1/e2*t"]

keys = st.one_of(st.sampled_from(KNOWN_KEYS),
                 st.text(st.characters(exclude_categories=("Cs",)), max_size=6))
scalars = st.one_of(
    st.booleans(),
    st.integers(min_value=-(10**30), max_value=10**30),
    st.integers(min_value=-(2**64), max_value=2**64).map(lambda n: n * 10**300),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-1e-1, max_value=1e-1),
    st.sampled_from(EXPRESSIONS),
    st.text(st.characters(exclude_categories=("Cs",)), max_size=10),
)
values = st.recursive(
    scalars,
    lambda inner: st.one_of(st.lists(inner, max_size=5),
                            st.dictionaries(keys, inner, max_size=4)),
    max_leaves=12,
)
documents = st.dictionaries(keys, values, max_size=8)
# values close to valid ones, to reach the deeper rules of a near-valid document
plausible = st.one_of(
    st.floats(-2e-2, 2e-2), st.floats(0.0, 6.0), st.integers(-2, 10),
    st.lists(st.one_of(st.floats(-1e-2, 1.0), st.floats(allow_nan=True)), min_size=1,
             max_size=5),
    st.lists(st.floats(1e-300, 1e300), min_size=2, max_size=2),
    st.sampled_from(EXPRESSIONS),
)


def _must_be_scenario_or_input_error(text: str):
    try:
        result = scenario_from_text(text)
    except InputError as exc:
        assert "\n" not in str(exc), str(exc)
        event("refused")
        return None
    assert isinstance(result, Scenario)
    event("accepted")
    return result


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(documents)
def test_random_documents(doc):
    _must_be_scenario_or_input_error(to_toml(doc))


def _sim1_paths():
    out = []
    for key, value in SIM1.items():
        out.append((key,))
        if isinstance(value, dict):
            out += [(key, sub) for sub in value]
    return out


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.sampled_from(_sim1_paths()), st.sampled_from(["set", "del"]),
                          st.one_of(plausible, values)), min_size=1, max_size=3))
def test_random_changes_of_sim1(changes):
    doc = copy.deepcopy(SIM1)
    for path, action, value in changes:
        node = doc
        for p in path[:-1]:
            node = node.get(p) if isinstance(node, dict) else None
        if not isinstance(node, dict):
            continue
        if action == "del":
            node.pop(path[-1], None)
        else:
            node[path[-1]] = value
    _must_be_scenario_or_input_error(to_toml(doc))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_random_text_mutations_of_sim1(data):
    text = SIM_TEXT["sim1"]
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(text)))
        j = data.draw(st.integers(i, min(len(text), i + 8)))
        new = data.draw(st.one_of(
            st.text(st.sampled_from("0123456789.-+e[]=,\"'#\n abtinf"), max_size=4),
            st.sampled_from(["nan", "inf", "-", "0", "1e400", "[", "\n[design]\n", "true"]),
        ))
        text = text[:i] + new + text[j:]
    _must_be_scenario_or_input_error(text)


def test_truth_table_sets_the_simulated_plant():
    """[truth]: the controller keeps the model, the simulation integrates the true plant."""
    from lti_microbots.engine.simulation import simulate

    base = load_scenario("sim1").with_simulation(duration=0.2, stats_window=(0.0, 0.2))
    path_text = SIM_TEXT["sim1"].replace("duration = 5.0", "duration = 0.2").replace(
        "stats_window = [3.0, 5.0]", "stats_window = [0.0, 0.2]")
    c = base.coefficients
    truth = (f"\n[truth]\na = [{c.a[0] * 1.01!r}, {c.a[1]!r}]\nalpha = [{c.alpha[0]!r}, "
             f"{c.alpha[1]!r}]\ne = [{c.e[0]!r}, {c.e[1]!r}]\n")
    sc = scenario_from_text(path_text + truth, "truth")
    assert sc.coefficients == base.coefficients
    assert sc.plant_coefficients.a[0] == pytest.approx(c.a[0] * 1.01)
    assert sc.plant_coefficients.contact_distance == c.contact_distance
    same = simulate(base, noise_std=0.0)
    other = simulate(sc, noise_std=0.0)
    assert not np.allclose(same.x, other.x, rtol=0, atol=1e-12)
    assert_allclose(same.x_ref, other.x_ref, rtol=0, atol=0)  # same controller and reference
    with pytest.raises(InputError, match=r"truth\.a\[0\]"):
        scenario_from_text(path_text + truth.replace(f"{c.a[0] * 1.01!r}", "-1.0"), "bad")
    with pytest.raises(InputError, match="truth.bogus"):
        scenario_from_text(path_text + truth + "bogus = 1\n", "bad")
