"""Accepted-shaped hostile input (issue 22 item 1): no internal error, whatever the type.

The outside fuzz pass found two internal errors on input of a shape the loader
accepts: a dotted table header 1000 levels deep (``RecursionError``) and
``[controller] adapt = true`` / ``adapt = 1`` (``TypeError``). Both are exit 2
now, with the key named. Then every key of the contract (docs/contract.md,
docs/sensing.md, docs/adaptive.md, docs/nrobots.md) is given every TOML type
-- string, integer, float (inf, nan, -0.0, huge), boolean, array, inline
table, offset/local datetime, date, time, nested arrays -- first one fixed
value per type (every pair is tried), then hypothesis values: each run of
the command line is a success or a clean refusal (exit 0, 1 or 2, one stderr
line on 1 and 2, no traceback, never "internal error").
"""

from __future__ import annotations

import contextlib
import copy
import datetime as dt
import io
import signal
import tomllib
from pathlib import Path

import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lti_microbots.cli.entry import main

ROOT = Path(__file__).resolve().parents[1]
SIM1 = (ROOT / "lti_microbots" / "scenarios" / "sim1.toml").read_text()
ROW3 = (ROOT / "analysis" / "scenarios" / "row3.toml").read_text()
#: Wall-clock limit of one command [s] (a run past it fails the test; it does not hang).
LIMIT = 30.0


def _short(text: str, duration: float = 0.01) -> dict:
    data = tomllib.loads(text)
    data["simulation"]["duration"] = duration
    data["simulation"]["stats_window"] = [0.0, duration]
    return data


def _bases() -> dict:
    sim1 = _short(SIM1)
    sim1["simulation"]["vf"] = 0.0
    sim1["design"].setdefault("density", [5700.0, 7320.0])
    norm = copy.deepcopy(sim1)
    del norm["design"]
    norm["normalized"] = {"a": [255.3, 174.6], "alpha": [151.05, 162.99],
                          "e": [3.01e-8, 1.65e-8]}
    truth = copy.deepcopy(norm)
    truth["truth"] = {**norm["normalized"], "contact_distance": 7.65e-4}
    measured = copy.deepcopy(sim1)
    measured["controller"] = {"kind": "tvlqr", "u_max": 0.2, "position_scale": 1e-3,
                              "velocity_scale": 1e-2, "input_scale": 0.2, "integral": True,
                              "integral_scale": 1e-4}
    measured["reference"].update(start="measured", join_time=0.005, coast_time=0.002)
    adaptive = copy.deepcopy(sim1)
    adaptive["controller"] = {"kind": "adaptive", "u_max": 0.2, "adapt": ["a1", "vf"],
                              "adapt_spread": 0.05, "adapt_vf_std": 0.01,
                              "adapt_schedule": False}
    sensing = copy.deepcopy(sim1)
    sensing["sensing"] = {"preset": "camera", "period": 0.002, "delay": 1,
                          "position_std": [2e-5, 2e-5], "artifact_size": 1e-3}
    observer = copy.deepcopy(sim1)
    observer["observer"] = {"model": "positions", "noise_std": 1e-4, "estimate_vf": True,
                            "accel_std": 0.3, "initial_std": [5e-3, 5e-3, 0.5, 0.5],
                            "vf_std": 1e-2, "vf_walk": 1e-3}
    row = tomllib.loads(ROW3)
    row["maneuver"].update(duration=0.1, intervals=2, velocities=[0.0, 0.0, 0.0],
                           settle=False)
    row["simulation"].update(duration=0.1)
    rownorm = {"name": "rownorm", "normalized": {
        "a": [300.0, 250.0, 200.0], "alpha": [140.0, 150.0, 160.0],
        "e_matrix": [[0.0, 1e-8, 1e-9], [1e-8, 0.0, 1e-8], [1e-9, 1e-8, 0.0]]}}
    rowtruth = copy.deepcopy(rownorm)  # a row's true plant (a Monte Carlo replay of a row)
    rowtruth["truth"] = {"a": [310.0, 240.0, 210.0], "alpha": [141.0, 152.0, 158.0],
                         "e_matrix": [[0.0, 1.1e-8, 1e-9], [1e-8, 0.0, 1.2e-8],
                                      [1e-9, 0.9e-8, 0.0]], "contact_distances": [1e-4, 2e-4]}
    return {"sim1": sim1, "norm": norm, "truth": truth, "measured": measured,
            "adaptive": adaptive, "sensing": sensing, "observer": observer, "row": row,
            "rownorm": rownorm, "rowtruth": rowtruth}


BASES = _bases()
#: The command that uses each base's keys (after ``params`` accepted the file).
COMMANDS = {"sim1": ["simulate", "--json"], "norm": ["simulate", "--json"],
            "truth": ["simulate", "--json"], "measured": ["simulate", "--json"],
            "adaptive": ["simulate", "--json"], "sensing": ["simulate", "--json"],
            "observer": ["simulate", "--observer", "ekf", "--json"],
            "row": ["plan", "--json", "--points", "3"], "rownorm": ["params", "--json"],
            "rowtruth": ["params", "--json"]}
TABLE_BASE = {"design": "sim1", "normalized": "norm", "truth": "truth", "gap": "sim1",
              "reference": "measured", "simulation": "sim1", "sensing": "sensing",
              "observer": "observer", "maneuver": "row"}


def _keys() -> list[tuple[str, tuple]]:
    """(base, path) of every key of the contract; a path is (table, key[, index])."""
    out = [("sim1", ("name",)), ("sim1", ("description",))]
    out += [("sim1", (t,)) for t in ("design", "normalized", "gap", "reference", "controller",
                                      "simulation", "truth", "maneuver", "sensing",
                                      "observer")]
    for table, base in TABLE_BASE.items():
        for key in BASES[base][table]:
            out.append((base, (table, key)))
    ctl = {"sim1": ("gains", "u_max", "kind"),
           "measured": ("position_scale", "velocity_scale", "input_scale", "integral",
                        "integral_scale"),
           "adaptive": ("adapt", "adapt_spread", "adapt_vf_std", "adapt_schedule")}
    out += [(base, ("controller", key)) for base, keys in ctl.items() for key in keys]
    out += [("rownorm", ("normalized", key)) for key in ("a", "alpha", "e_matrix")]
    out += [("rowtruth", ("truth", key)) for key in ("a", "alpha", "e_matrix",
                                                     "contact_distances")]
    # one element of every list-valued key
    out += [(base, (*path, 0)) for base, path in list(out)
            if len(path) == 2 and isinstance(BASES[base][path[0]].get(path[1]), list)]
    return out


KEYS = _keys()
#: One value of every TOML type (plus the numbers that break naive checks).
TYPED = {"string": "x", "empty string": "", "integer": 3, "zero": 0, "negative": -1,
         "huge integer": 2**63 - 1, "float": 0.5, "inf": float("inf"), "-inf": -float("inf"),
         "nan": float("nan"), "-0.0": -0.0, "1e308": 1e308, "true": True, "false": False,
         "array": [1.0, 2.0], "empty array": [], "string array": ["a1", "b"],
         "inline table": {"k": 1}, "empty table": {},
         "datetime": dt.datetime(1979, 5, 27, 7, 32, tzinfo=dt.UTC),
         "local datetime": dt.datetime(1979, 5, 27, 7, 32), "date": dt.date(1979, 5, 27),
         "time": dt.time(7, 32), "nested arrays": [[1.0, [2.0]], [[]]]}


def _set(data: dict, path: tuple, value) -> dict:
    data = copy.deepcopy(data)
    if len(path) == 1:
        data[path[0]] = value
    elif len(path) == 2:
        data.setdefault(path[0], {})[path[1]] = value
    else:
        data[path[0]][path[1]][path[2]] = value
    return data


class _Overtime(BaseException):
    """A command ran past LIMIT (a BaseException: main() does not catch it)."""


def _overtime(signum, frame):
    raise _Overtime()


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    """``main(argv)`` in this process: (exit status, stdout, stderr), within LIMIT."""
    out, err = io.StringIO(), io.StringIO()
    previous = signal.signal(signal.SIGALRM, _overtime)
    signal.setitimer(signal.ITIMER_REAL, LIMIT)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(argv)
    except _Overtime:
        pytest.fail(f"over {LIMIT} s: {argv}")
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    return code, out.getvalue(), err.getvalue()


def _clean(code: int, err: str, what: str) -> None:
    # 0 converged, 3 ran but did not converge (engine.verdicts.EXIT_CODES), 1 failed, 2 refused
    assert code in (0, 1, 2, 3), what
    assert "Traceback" not in err and "internal error" not in err, what
    if code in (1, 2):
        assert err.count("\n") == 1 and err.endswith("\n"), what


def _dotted(path: tuple) -> str:
    text = ".".join(str(p) for p in path[:2])
    return text + (f"[{path[2]}]" if len(path) == 3 else "")


def check_case(tmp: Path, base: str, path: tuple, value) -> int:
    """Write the base with ``path = value``, run ``params`` then the base's command."""
    file = tmp / "t.toml"
    file.write_text(tomli_w.dumps(_set(BASES[base], path, value)), encoding="utf-8")
    what = f"{_dotted(path)} = {value!r} on {base}"
    code, out, err = run_cli(["params", str(file), "--out", str(tmp / "out")])
    _clean(code, err, f"params: {what}: {err!r}")
    assert code in (0, 2), what
    if code == 0:
        argv = [COMMANDS[base][0], str(file), *COMMANDS[base][1:]]
        from lti_microbots.base import limits

        saved = limits.MAX_MANEUVER_EVALUATIONS, limits.MAX_SHOOTING_WORK
        limits.MAX_MANEUVER_EVALUATIONS = 20_000  # a row plans within seconds (its own test)
        limits.MAX_SHOOTING_WORK = 20_000  # and its reachability check too
        try:
            code, out, err = run_cli(argv)
        finally:
            limits.MAX_MANEUVER_EVALUATIONS, limits.MAX_SHOOTING_WORK = saved
        _clean(code, err, f"{argv[0]}: {what}: {err!r}")
    return code


# --- the two reproducers ----------------------------------------------------------------


@pytest.mark.parametrize("depth", [17, 100, 999, 1000, 100_000])
def test_deep_dotted_table_header_is_refused_with_the_key(tmp_path, depth):
    file = tmp_path / "deep.toml"
    file.write_text(SIM1 + "\n[" + ".".join(["a"] * depth) + "]\n")
    code, out, err = run_cli(["params", str(file)])
    assert code == 2 and out == ""
    assert err.startswith("lti-microbots: error: a.a.a.a.a.a.a.a... = '<table>': is nested "
                          "more than 16 levels deep"), err
    assert err.count("\n") == 1


def test_sixteen_levels_are_walked_and_refused_as_an_unknown_key(tmp_path):
    file = tmp_path / "deep.toml"
    file.write_text(SIM1 + "\n[" + ".".join(["a"] * 16) + "]\n")
    code, _, err = run_cli(["params", str(file)])
    assert code == 2 and "error: a = " in err and "unknown key" in err


def test_deep_nested_arrays_are_refused(tmp_path):
    for depth in (20, 3000):
        file = tmp_path / "deep.toml"
        file.write_text(SIM1.replace("x0 = [", "x0 = " + "[" * depth + "]" * depth + " # ["))
        code, out, err = run_cli(["params", str(file)])
        assert code == 2 and out == "" and err.count("\n") == 1, err
        assert "simulation.x0" in err or "cannot be read as TOML" in err, err


@pytest.mark.parametrize("line", ["adapt = true", "adapt = 1", "adapt = 1.5", "adapt = 'a1'",
                                  "adapt = {a1 = 1}", "adapt = 1979-05-27",
                                  "adapt = [1, 2]", "adapt = []", "adapt = ['a1', 'a1']"])
def test_scalar_adapt_is_refused_with_the_key(tmp_path, line):
    file = tmp_path / "adapt.toml"
    file.write_text(SIM1.replace("[controller]\n", f"[controller]\n{line}\n"))
    code, out, err = run_cli(["params", str(file)])
    assert code == 2 and out == ""
    assert err.startswith("lti-microbots: error: controller.adapt = "), err
    assert "must be a" in err and "list of" in err


def test_unknown_key_message_lists_every_top_level_table(tmp_path):
    file = tmp_path / "t.toml"
    file.write_text("colour = 1\n" + SIM1)
    code, _, err = run_cli(["params", str(file)])
    assert code == 2
    allowed = err.split("allowed in [top level]: ")[1].rstrip(")\n").split(", ")
    assert allowed == sorted(["controller", "description", "design", "gap", "maneuver",
                              "name", "normalized", "observer", "reference", "sensing",
                              "simulation", "truth"])


# --- every key with every TOML type ---------------------------------------------------


def test_every_base_is_accepted(tmp_path):
    """The bases themselves run: a refusal in the matrix is the value's, not the base's."""
    for base in BASES:
        file = tmp_path / f"{base}.toml"
        file.write_text(tomli_w.dumps(BASES[base]))
        argv = [COMMANDS[base][0], str(file), *COMMANDS[base][1:]]
        code, _, err = run_cli(argv)
        assert code in (0, 3), (base, err)  # it ran (3: ran, did not converge)


def test_the_matrix_covers_every_key_of_the_schema():
    from lti_microbots.estimation.sensing_table import SENSING_KEYS
    from lti_microbots.scenario.checks import _SCHEMA

    named = {_dotted(p) for _, p in KEYS}
    for table, keys in _SCHEMA.items():
        for key in keys:
            assert (f"{table}.{key}" if table else key) in named, (table, key)
    assert {f"sensing.{k}" for k in SENSING_KEYS} <= named
    assert {f"observer.{k}" for k in ("model", "noise_std", "estimate_vf", "accel_std",
                                      "initial_std", "vf_std", "vf_walk")} <= named


#: Types that are wrong for every key but the ones listed (their refusal must name the key).
WRONG = {"inline table", "datetime", "local datetime", "date", "time"}


@pytest.mark.parametrize("base, path", KEYS, ids=[f"{b}:{_dotted(p)}" for b, p in KEYS])
def test_every_key_with_every_toml_type(tmp_path, base, path):
    refused = []
    for label, value in TYPED.items():
        code = check_case(tmp_path, base, path, value)
        if code == 2:
            refused.append(label)
    # a table or a date is never a valid value of a key that is not itself a table
    if len(path) > 1:
        assert WRONG <= set(refused), (path, set(WRONG) - set(refused))


def test_a_wrong_type_names_its_key(tmp_path):
    """The message of a wrong type names the key itself (sample of every table)."""
    for base, path in KEYS:
        if len(path) < 2 or base == "observer":  # [observer] is checked when the filter is
            continue                             # designed (simulate), not by params
        file = tmp_path / "t.toml"
        file.write_text(tomli_w.dumps(_set(BASES[base], path, dt.time(7, 32))))
        code, _, err = run_cli(["params", str(file)])
        assert code == 2
        names = {_dotted(path), _dotted(path[:2])}  # an element, or the list it is in
        assert any(f"error: {n} = " in err for n in names), (path, err)


def _scalars():
    return st.one_of(
        st.text(max_size=12), st.integers(-(2**63), 2**63 - 1),
        st.floats(allow_nan=True, allow_infinity=True), st.booleans(),
        st.datetimes(timezones=st.sampled_from([None, dt.UTC])), st.dates(),
        st.times())


TOML_VALUES = st.recursive(
    _scalars(),
    lambda inner: st.one_of(st.lists(inner, max_size=4),
                            st.dictionaries(st.text(min_size=1, max_size=6), inner,
                                            max_size=3)),
    max_leaves=8)


@settings(max_examples=150, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(case=st.sampled_from(KEYS), value=TOML_VALUES)
def test_any_toml_value_anywhere_is_clean(tmp_path_factory, case, value):
    base, path = case
    check_case(tmp_path_factory.mktemp("typed"), base, path, value)


# --- item 4: the smaller holes ----------------------------------------------------------


def test_empty_out_is_refused_before_any_work(tmp_path):
    for argv in (["params", "sim1", "--out", ""], ["plan", "sim1", "--out", "", "--json"],
                 ["reproduce", "--out", ""]):
        code, out, err = run_cli(argv)
        assert code == 2 and out == "", argv
        assert err == "lti-microbots: error: --out = '': must name a directory\n", err


def test_distinct_non_ascii_names_write_distinct_files(tmp_path):
    from lti_microbots.reports.markdown import file_stem

    names = ["é" * 200, "𝔸" * 200, "a b", "a/b", "a?b", "../../ESCAPED", "_.._ESCAPED"]
    stems = [file_stem(n) for n in names]
    assert len(set(stems)) == len(names), stems
    assert file_stem("sim1") == "sim1" and file_stem("row3-small_2.x") == "row3-small_2.x"
    assert file_stem("a b").startswith("a_b_") and file_stem("../../ESCAPED").startswith(
        "ESCAPED_")
    out = tmp_path / "out"
    for name in names[:2]:
        data = copy.deepcopy(BASES["sim1"])
        data["name"] = name
        (tmp_path / "t.toml").write_text(tomli_w.dumps(data), encoding="utf-8")
        code, _, err = run_cli(["params", str(tmp_path / "t.toml"), "--out", str(out)])
        assert code == 0, err
    written = sorted(p.name for p in out.iterdir())
    assert len(written) == 4 and "__params.json" not in written, written


@pytest.mark.parametrize("table, rule", [
    ({"period": 1e9}, "sensing.period = 1e+09 s: must be <= the horizon duration = 0.01 s"),
    ({"period": 1e308}, "sensing.period = 1e+308 s: must be <= the horizon"),
    ({"delay": 10**9}, "sensing.delay = 1000000000: the latency delay x period = 1000000000 x "
                       "0.001 s = 1e+06 s must be < the horizon duration = 0.01 s"),
    ({"period": 0.005, "delay": 2}, "sensing.delay = 2: the latency delay x period = 2 x "
                                    "0.005 s = 0.01 s must be < the horizon"),
])
def test_sensing_period_and_delay_are_bounded_by_the_horizon(tmp_path, table, rule):
    data = copy.deepcopy(BASES["sim1"])
    data["sensing"] = table
    (tmp_path / "t.toml").write_text(tomli_w.dumps(data))
    code, _, err = run_cli(["params", str(tmp_path / "t.toml")])
    assert code == 2 and f"error: {rule}" in err, err


def test_sensing_flags_are_bounded_by_the_horizon_too(tmp_path):
    (tmp_path / "t.toml").write_text(tomli_w.dumps(BASES["sim1"]))
    code, _, err = run_cli(["simulate", str(tmp_path / "t.toml"), "--measure-period", "1e9"])
    assert code == 2 and "--measure-period = 1e+09 s: must be <= the horizon" in err, err
    code, _, err = run_cli(["simulate", str(tmp_path / "t.toml"), "--delay", "100"])
    assert code == 2 and "--delay = 100: the latency" in err, err
    code, _, err = run_cli(["simulate", str(tmp_path / "t.toml"), "--delay", "3", "--json"])
    assert code in (0, 3), err  # 3 ms of latency in a 10 ms run: accepted (it ran)


def test_a_hash_inside_the_gap_formula_is_refused_not_a_comment(tmp_path):
    """Python's tokenizer took ``#`` in the string as a comment: ``"1e-3*12 # + 5"`` was the
    formula 1e-3*12. It is refused now; a TOML comment after the closing quote is fine."""
    file = tmp_path / "t.toml"
    text = SIM1.split("[gap]")[0] + "[gap]\nEXPR\n" + "[reference]" + SIM1.split("[reference]")[1]
    file.write_text(text.replace("EXPR", 'expr = "1e-3*(12 - t) # + 5"'))
    code, _, err = run_cli(["params", str(file)])
    assert code == 2, err
    assert "gap.expr = '1e-3*(12 - t) # + 5': '#' at column 15 is not part of a formula" in err
    file.write_text(text.replace("EXPR", 'expr = "1e-3*(12 - t)"  # a TOML comment: fine'))
    code, _, err = run_cli(["params", str(file)])
    assert code == 0, err
