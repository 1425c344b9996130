"""The "units" object of the --json outputs (issue 12): complete, and dimensionally right."""

from __future__ import annotations

import json
from importlib import resources

import pytest
import sympy as sp

from lti_microbots.base.json_units import (
    DET_GAMMA_UNIT,
    PARAMS_UNITS,
    STATE_UNITS,
)
from lti_microbots.cli.entry import main


def _short_sim1(tmp_path, duration=0.3):
    text = resources.files("lti_microbots").joinpath("scenarios/sim1.toml").read_text()
    text = text.replace("duration = 5.0", f"duration = {duration}").replace(
        "stats_window = [3.0, 5.0]", f"stats_window = [{duration / 2}, {duration}]")
    path = tmp_path / "short.toml"
    path.write_text(text)
    return path


def _numeric_paths(obj, prefix=""):
    """Key paths of the numeric leaves (numbers, lists of numbers) of a JSON object."""
    out = set()
    for k, v in obj.items():
        path = f"{prefix}{k}"
        if isinstance(v, dict):
            out |= _numeric_paths(v, path + ".")
        elif isinstance(v, bool) or v is None or isinstance(v, str):
            continue
        elif isinstance(v, (int, float)):
            out.add(path)
        elif isinstance(v, list) and v and not any(isinstance(x, (str, dict, bool)) for x in
                                                   _flat(v)):
            out.add(path)
    return out


def _flat(v):
    for x in v:
        if isinstance(x, list):
            yield from _flat(x)
        else:
            yield x


def _covered(path, units, models=()):
    if path in units:
        return True
    for m in models:  # models.<name>.key -> models.*.key
        if path.startswith(f"models.{m}."):
            return "models.*." + path[len(f"models.{m}."):] in units
    return False


def _json(capsys, *argv):
    code = main(list(argv))
    obj = json.loads(capsys.readouterr().out)
    assert code == (0 if obj.get("verdict", "converged") == "converged" else 3)  # ran
    return obj


def _check(obj, skip=(), models=()):
    units = obj["units"]
    missing = sorted(p for p in _numeric_paths(obj) - {"units"} if not p.startswith("units.")
                     and not p.startswith(skip) and not _covered(p, units, models))
    assert missing == []
    for k in units:  # no unit for a key the object does not have
        assert k.split(".")[0] in obj


def test_params_units_cover_every_number(capsys):
    obj = _json(capsys, "params", "sim1", "--json")
    _check(obj)
    assert obj["units"]["a"] == "1/s" and obj["units"]["design.radius"] == "m"


def test_simulate_units_cover_every_number(tmp_path, capsys):
    path = _short_sim1(tmp_path)
    obj = _json(capsys, "simulate", str(path), "--json", "--observer", "ekf", "--measure",
                "positions", "--controller", "tvlqr")
    _check(obj)
    assert obj["units"]["final_error"] == STATE_UNITS and obj["units"]["max_abs_u"] == "T/m"


def test_controllability_units_cover_every_number(tmp_path, capsys):
    from lti_microbots.ltv.controllability import analyze_controllability
    from lti_microbots.reports.controllability import controllability_dict, plan_scenario
    from lti_microbots.scenario.load import load_scenario

    ref = plan_scenario(load_scenario(_short_sim1(tmp_path, 0.5)))
    d = json.loads(json.dumps(controllability_dict(
        analyze_controllability(ref, 5, sliding_points=2))))
    # the Gramian's own resolution figures share the eigenvalues' unit (docs/gramians.md)
    _check(d, skip=("gramian.", "sliding.", "far_apart."))
    assert d["units"]["det"] == DET_GAMMA_UNIT


def test_observability_units_cover_every_number(tmp_path, capsys):
    path = _short_sim1(tmp_path, 0.5)
    obj = _json(capsys, "observability", str(path), "--json", "--measure", "positions",
                "--points", "21")
    _check(obj, models=tuple(obj["models"]))


def _unit(text):
    """Parse a unit string of json_units into sympy (m, s, T, kg, A)."""
    m, s, T = sp.symbols("m s T", positive=True)
    text = text.replace("m/s^2 per T/m", "(m/s^2)/(T/m)").replace("^", "**")
    text = text.replace(") (", ")*(").replace("T s", "T*s").replace("T**2 s", "T**2*s")
    text = text.replace("T**4 s", "T**4*s")
    return sp.sympify(text, locals={"m": m, "s": s, "T": T}), (m, s, T)


def test_chi_and_det_units_follow_from_a_alpha_e():
    """chi1..chi4 and det Gamma (13) by dimensional analysis with sympy."""
    a, (m, s, T) = _unit(PARAMS_UNITS["a"])
    alpha, _ = _unit(PARAMS_UNITS["alpha"])
    e, _ = _unit(PARAMS_UNITS["e"])
    assert alpha == m**2 / (T * s**2)
    chi = [alpha * e, alpha * alpha * a, alpha, alpha * a]  # Proposition 1
    for got, want in zip(PARAMS_UNITS["chi"], chi, strict=True):
        assert sp.simplify(_unit(got)[0] / want) == 1
    f = m
    det13 = chi[0] / f**10 * chi[0] * chi[2] ** 2  # each term of (13) has this unit
    assert sp.simplify(_unit(DET_GAMMA_UNIT)[0] / det13) == 1
    assert sp.simplify(det13 / (chi[0] / f**10 * chi[1] * chi[3] * f**5)) == 1


@pytest.mark.parametrize("table", ["PARAMS_UNITS", "CONTROLLABILITY_UNITS", "SIMULATE_UNITS",
                                   "OBSERVABILITY_UNITS"])
def test_tables_are_strings_or_per_component_lists(table):
    from lti_microbots.base import json_units

    for v in getattr(json_units, table).values():
        assert isinstance(v, str) or (isinstance(v, list) and all(isinstance(x, str) for x in v))
