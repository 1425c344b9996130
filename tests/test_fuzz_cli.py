"""A property test of the whole CLI on mutated scenario files (issue 13, docs/outputs.md).

Files derived from sim1 and sim2 (at the SHORT horizon, 0.2 s) with fields
perturbed (scaled, zeroed, negated, made NaN/inf, replaced by strings, lists,
tables or booleans, removed), hostile names and unknown keys, run through
``lti_microbots.cli.entry.main`` in this process. Every run must end with exit 0, 1
or 2, exactly one stderr line on 1 and 2, strict JSON on stdout for ``--json``,
no traceback, and no file outside ``--out``. The magnitudes stay moderate
(factors 1e-3 to 1e3) so that the CI size fits in seconds; the extreme ones
(1e308, 1e-300, 1e12 times) are the job of ``analysis/fuzz_cli.py``, which runs
each case under a timeout.
"""

from __future__ import annotations

import json
import os
import signal
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lti_microbots.cli.entry import main

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "lti_microbots" / "scenarios"
#: Wall-clock limit of one example [s]; a run over it fails the test (it does not hang CI).
EXAMPLE_LIMIT = 20.0


def _short(text: str) -> dict:
    data = tomllib.loads(text)
    sim = data["simulation"]
    sim["duration"] = 0.2
    sim["stats_window"] = [0.0, 0.2]
    return data


BASES = {name: _short((SCENARIOS / f"{name}.toml").read_text()) for name in ("sim1", "sim2")}
#: Keys whose value sets the number of steps: only mild factors, so CI stays fast.
TIMING = {("simulation", "duration"), ("simulation", "sample_time"),
          ("simulation", "stats_window")}


def _fuzz_script():
    """analysis/fuzz_cli.py as a module (it has no side effects on import)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("fuzz_cli", ROOT / "analysis" / "fuzz_cli.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_FUZZ = _fuzz_script()
#: TOML writers and the leaf walk, shared with the fuzz campaign (one copy).
toml_value, to_toml, leaves = _FUZZ.toml_value, _FUZZ.to_toml, _FUZZ.leaves


ODD_VALUES = st.sampled_from([0, -1, 0.0, -0.0, float("nan"), float("inf"), -float("inf"),
                              "", "x", "1e-3", True, [], [1.0], [[1.0]], {"k": 1}])
FACTORS = st.sampled_from([-1.0, 0.0, 1e-3, 0.1, 0.5, 2.0, 10.0, 1e3])
MILD = st.sampled_from([-1.0, 0.0, 0.5, 2.0])
NAMES = st.sampled_from(["../../ESCAPED", "/abs/x", "a/b", "nul\x00b", "sp ace", "x" * 250,
                         ".", "   ", "é/ü"])
GAPS = st.sampled_from(["1e-3*(12 - exp(t))", "t/0", "__import__('os').system('true')",
                        "1e-2 + 1e-3*sin(1e3*t)", "1e-2*(2 + t)", "-1e-3", "sqrt(-t)",
                        "1e-2*t**t", "(" * 50 + "t" + ")" * 50, "chi4/chi3"])


@st.composite
def mutated(draw):
    """(base name, mutated dict, list of the mutations applied)."""
    import copy

    base = draw(st.sampled_from(sorted(BASES)))
    data = copy.deepcopy(BASES[base])
    done = []
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["scale", "scale", "odd", "odd", "delete", "name", "gap",
                                     "unknown", "observer"]))
        table, key, idx = draw(st.sampled_from(leaves(data) or [("", "name", None)]))
        holder = data.get(table, data) if table else data
        if key not in holder:
            continue
        if kind == "scale":
            old = holder[key] if idx is None else holder[key][idx]
            f = draw(MILD if (table, key) in TIMING else FACTORS)
            if isinstance(old, bool) or not isinstance(old, int | float):
                continue
            new = old * f
            if idx is None:
                holder[key] = new
            else:
                holder[key][idx] = new
        elif kind == "odd":
            if (table, key) in TIMING:
                continue
            new = draw(ODD_VALUES)
            if idx is None:
                holder[key] = new
            else:
                holder[key][idx] = new
        elif kind == "delete":
            del holder[key]
        elif kind == "name":
            data["name"] = draw(NAMES)
        elif kind == "gap":
            data["gap"] = {"expr": draw(GAPS)}
        elif kind == "unknown":
            data.setdefault("simulation", {})["surprise"] = 1
        elif kind == "observer":
            data["observer"] = {draw(st.sampled_from(["accel_std", "initial_std", "noise_std",
                                                     "model"])): draw(
                st.sampled_from([0.0, 1e-6, -1.0, "full", "none", [0.1, 0.1], 1e3]))}
        done.append((kind, table, key, idx))
    return base, data, done


COMMANDS = st.sampled_from([
    ("params", "--out", "out"), ("params", "--json"),
    ("plan", "--points", "3"), ("plan", "--points", "3", "--json"),
    ("controllability", "--points", "3"), ("controllability", "--points", "3", "--json"),
    ("simulate",), ("simulate", "--json"),
])


class _Overtime(BaseException):
    """One example ran past EXAMPLE_LIMIT (a BaseException: main() does not catch it)."""


def _overtime(signum, frame):
    raise _Overtime()


def files_in(root: Path) -> set[Path]:
    return {p for p in root.rglob("*") if p.is_file()}


@pytest.mark.skipif(not hasattr(signal, "setitimer"), reason="needs SIGALRM")
@settings(max_examples=30, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                 HealthCheck.data_too_large])
@given(case=mutated(), command=COMMANDS)
def test_any_mutated_file_gives_0_1_or_2_with_one_line(tmp_path_factory, capsys, case, command):
    base, data, done = case
    where = tmp_path_factory.mktemp("fuzz")
    path = where / "t.toml"
    path.write_text(to_toml(data), encoding="utf-8", errors="surrogatepass")
    argv = [command[0], str(path), *command[1:]]
    argv = [str(where / "out") if a == "out" else a for a in argv]
    cwd = os.getcwd()
    previous = signal.signal(signal.SIGALRM, _overtime)
    signal.setitimer(signal.ITIMER_REAL, EXAMPLE_LIMIT)
    try:
        os.chdir(where)  # a file written relative to the working directory shows up here
        code = main(argv)
    except _Overtime:
        pytest.fail(f"over {EXAMPLE_LIMIT} s: {argv[0]} on {base} with {done}")
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
        os.chdir(cwd)
    cap = capsys.readouterr()
    what = f"{argv[0]} on {base} with {done}: exit {code}, stderr {cap.err!r}"
    # 0 converged, 3 ran but did not converge (engine.verdicts.EXIT_CODES), 1 failed, 2 refused
    assert code in (0, 1, 2, 3), what
    assert "Traceback" not in cap.err and "internal error" not in cap.err, what
    if code in (1, 2):
        assert cap.err.count("\n") == 1 and cap.err.endswith("\n"), what
    if code in (0, 3) and "--json" in argv:
        assert cap.out.count("\n") == 1, what
        json.loads(cap.out, parse_constant=lambda c: pytest.fail(f"{c} in JSON: {what}"))
    out = (where / "out").resolve()
    stray = {p for p in files_in(where) if p != path and out not in p.resolve().parents}
    assert not stray, what


def test_the_toml_writer_round_trips():
    for data in BASES.values():
        assert tomllib.loads(to_toml(data)) == data
    odd = {"name": "a\x00b\"\\", "t": {"x": [float("inf"), -0.0, True], "y": {"k": "v"}}}
    back = tomllib.loads(to_toml(odd))
    assert back["name"] == odd["name"] and back["t"]["y"] == {"k": "v"}
    assert back["t"]["x"][0] == float("inf") and back["t"]["x"][2] is True


def _edit(base: str, **tables) -> dict:
    import copy

    data = copy.deepcopy(BASES[base])
    for table, values in tables.items():
        if table == "drop":
            for t in values:
                data.pop(t, None)
        else:
            data.setdefault(table, {}).update(values)
    return data


NORMALIZED = {"a": [255.3, 174.6], "alpha": [1e300, 163.0], "e": [3.01e-8, 1.65e-8]}
#: Issue 13's reproducers (at the SHORT horizon) whose symptom was a traceback, several
#: stderr lines or NaN in JSON: now exit 0 with strict JSON, or 1/2 with one line.
REPRODUCERS = {
    "viscosity 1e300": (_edit("sim2", design={"viscosity": 1e300}), ["simulate", "--json"]),
    "wall_ratio 1e-300": (_edit("sim2", design={"wall_ratio": [1e-300, 0.4529]}),
                          ["controllability", "--points", "3", "--json"]),
    "alpha 1e300": (_edit("sim1", drop=["design"], normalized=NORMALIZED),
                    ["controllability", "--points", "3", "--json"]),
    "accel_std 0": (_edit("sim1", observer={"accel_std": 0.0}),
                    ["simulate", "--observer", "ekf", "--json"]),
    "accel_std 1e300": (_edit("sim1", observer={"accel_std": 1e300}),
                        ["simulate", "--observer", "ekf", "--json"]),
    "noise_std 1e-300": (_edit("sim1", observer={"noise_std": 1e-300}),
                         ["simulate", "--observer", "ekf", "--json"]),
    "magnetic_ratio 1e-300": (_edit("sim1", design={"magnetic_ratio": [1e-300, 1e-300]}),
                              ["controllability", "--points", "3", "--json"]),
}


@pytest.mark.parametrize("label", list(REPRODUCERS))
def test_issue_reproducers_end_in_one_line_or_strict_json(tmp_path, capsys, label):
    data, command = REPRODUCERS[label]
    path = tmp_path / "t.toml"
    path.write_text(to_toml(data))
    code = main([command[0], str(path), *command[1:]])
    cap = capsys.readouterr()
    assert "Traceback" not in cap.err
    assert code in (0, 1, 2, 3)
    if code in (1, 2):
        assert cap.err.count("\n") == 1, cap.err
    if code == 2:
        assert cap.out == ""
    if cap.out:  # exit 0, or 1 for a run that stopped early (its summary, then the line)
        assert cap.out.count("\n") == 1
        json.loads(cap.out, parse_constant=lambda c: pytest.fail(f"{c} in JSON"))


#: The CI size of the seeded campaign (issue 22 item 5; ~1 minute at most): the long one is
#: ``python analysis/fuzz_cli.py --cases 1600`` (docs/outputs.md).
CI_CASES = 16


def test_the_seeded_fuzz_campaign_is_clean(tmp_path):
    """analysis/fuzz_cli.py at CI size, in its worker process, each case under a timeout: no
    traceback, no internal error, strict JSON, nothing outside --out, no hang."""
    fuzz = _FUZZ
    cases = fuzz.make_cases(CI_CASES, seed=22)
    assert [c["index"] for c in cases] == list(range(CI_CASES)) and all(c["text"] for c in cases)
    assert fuzz.make_cases(CI_CASES, seed=22) == cases  # reproducible from the seed
    kinds = {m[0] for c in cases for m in c["mutations"]}
    assert {"typed", "extra"} & kinds  # the new mutations are drawn
    result = fuzz.run_campaign(cases, timeout=60.0, workdir=tmp_path)
    c = result["counts"]
    assert c["tried"] == CI_CASES
    assert c["refused"] + c["failed"] + c["accepted"] + c["other_status"] + c["over_timeout"] \
        + c["crashed"] == CI_CASES
    assert c["package"] == str(ROOT / "lti_microbots" / "__init__.py")
    assert c["tracebacks"] == c["outside_out"] == c["multiline_stderr"] == 0, result
    assert c["internal_errors"] == c["bad_json"] == c["over_timeout"] == c["crashed"] == 0, result
    assert c["other_status"] == 0, result


def test_the_campaign_flags_what_it_must(tmp_path):
    """The checks can fail: non-strict JSON and a stray file are counted."""
    fuzz = _FUZZ
    assert fuzz._strict_json('{"a": 1}\n') and not fuzz._strict_json('{"a": NaN}\n')
    assert not fuzz._strict_json('{"a": 1}\n{"b": 2}\n') and not fuzz._strict_json("{")
    assert fuzz.toml_value(__import__("datetime").date(1979, 5, 27)) == "1979-05-27"
