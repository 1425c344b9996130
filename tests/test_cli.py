"""Tests of the command line (docs/contract.md section 3): ``params`` and argument errors.

(``plan``, ``controllability``, ``simulate`` and ``reproduce`` are tested with their
implementations; only their argument parsing, which runs before them, is tested here.)
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from numpy.testing import assert_allclose

from lti_microbots.cli.entry import build_parser, main
from lti_microbots.scenario.load import load_scenario

SIM1_TEXT = (Path(__file__).resolve().parents[1] / "lti_microbots" / "scenarios"
             / "sim1.toml").read_text()
CONSOLE_SCRIPT = Path(sys.executable).parent / "lti-microbots"


def run_main(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def run_process(cmd, cwd):
    env = dict(os.environ, PYTHONIOENCODING="utf-8")
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=cwd, env=env)


def check_params_json(out: str, name: str):
    """Exactly one JSON object on stdout with the contract keys, matching the library."""
    lines = out.splitlines()
    assert len(lines) == 1, out
    obj = json.loads(lines[0])
    assert isinstance(obj, dict)
    for key, n in (("a", 2), ("alpha", 2), ("e", 2), ("chi", 4)):
        assert isinstance(obj[key], list) and len(obj[key]) == n, key
        assert all(type(v) is float for v in obj[key]), (key, obj[key])
    c = load_scenario(name).coefficients
    assert_allclose(obj["a"], c.a, rtol=1e-15)
    assert_allclose(obj["alpha"], c.alpha, rtol=1e-15)
    assert_allclose(obj["e"], c.e, rtol=1e-15)
    assert_allclose(obj["chi"], c.chi, rtol=1e-15)
    return obj


def check_bad_input(code: int, out: str, err: str, *fragments: str):
    assert code == 2
    assert out == ""
    assert err.endswith("\n") and err.count("\n") == 1, repr(err)
    assert "Traceback" not in err
    assert err.startswith("lti-microbots: error: ")
    for fragment in fragments:
        assert fragment in err, (fragment, err)


# ---------------------------------------------------------------------------
# params


@pytest.mark.parametrize("name", ["sim1", "sim2"])
def test_params_json_in_process(capsys, name):
    code, out, err = run_main(capsys, "params", name, "--json")
    assert code == 0 and err == ""
    obj = check_params_json(out, name)
    assert obj["name"] == name


def test_params_json_values_sim1(capsys):
    _, out, _ = run_main(capsys, "params", "sim1", "--json")
    obj = json.loads(out)
    # hand values, Table I: a1 = 9*0.0211/(2*0.5034*5700*0.36e-3**2), alpha1 = 0.7*1.23e6/5700
    assert_allclose(obj["a"][0], 9 * 0.0211 / (2 * 0.5034 * 5700 * 0.36e-3**2), rtol=1e-13)
    assert_allclose(obj["alpha"], [0.7 * 1.23e6 / 5700, 0.97 * 1.23e6 / 7320], rtol=1e-13)
    assert obj["chi"][2] < 0  # chi3 != 0: simulation 1


def test_params_json_from_path(capsys, tmp_path):
    path = tmp_path / "copy.toml"
    path.write_text(SIM1_TEXT)
    code, out, err = run_main(capsys, "params", str(path), "--json")
    assert code == 0 and err == ""
    check_params_json(out, "sim1")


@pytest.mark.parametrize("name", ["sim1", "sim2"])
def test_params_human_output(capsys, name):
    code, out, err = run_main(capsys, "params", name)
    assert code == 0 and err == ""
    sc = load_scenario(name)
    radius_line = next(line for line in out.splitlines() if line.startswith("radius"))
    assert radius_line.rstrip().endswith("mm")
    shown = [float(v) for v in radius_line.split()[2:4]]
    assert_allclose(shown, [r.radius * 1e3 for r in sc.design.robots], rtol=1e-6)
    assert "chi3" in out and "1/s" in out
    assert "mm (r1 + r2)" in out
    with pytest.raises(json.JSONDecodeError):
        json.loads(out)


def test_params_human_output_normalized(capsys, tmp_path):
    path = tmp_path / "norm.toml"
    text = SIM1_TEXT.split("[design]")[0] + (
        "[normalized]\na = [255.3, 174.6]\nalpha = [151.0, 163.0]\ne = [3.01e-8, 1.65e-8]\n")
    text += "[gap]" + SIM1_TEXT.split("[gap]")[1]
    path.write_text(text)
    code, out, err = run_main(capsys, "params", str(path))
    assert code == 0 and err == "", err
    assert "radius" not in out and "255.3" in out


def test_params_out_writes_files(capsys, tmp_path):
    out_dir = tmp_path / "deep" / "reports"
    code, out, err = run_main(capsys, "params", "sim2", "--json", "--out", str(out_dir))
    assert code == 0 and err == ""
    obj = check_params_json(out, "sim2")
    files = sorted(p.name for p in out_dir.iterdir())
    assert files == ["sim2_params.json", "sim2_params.md"]
    saved = json.loads((out_dir / "sim2_params.json").read_text())
    assert saved.pop("generated_by")["command"].startswith("lti-microbots params sim2")
    assert saved == obj
    md = (out_dir / "sim2_params.md").read_text()
    assert md.startswith("# Coefficients of scenario `sim2`")
    assert "| radius r_i | 0.2 | 0.22 | mm |" in md


def test_params_out_file_names_are_safe(capsys, tmp_path):
    """The scenario name comes from an untrusted file: it must not pick the output path."""
    path = tmp_path / "evil.toml"
    path.write_text(SIM1_TEXT.replace('name = "sim1"', 'name = "../../escaped"'))
    out_dir = tmp_path / "a" / "b"
    code, _, err = run_main(capsys, "params", str(path), "--out", str(out_dir))
    assert code == 0 and err == ""
    written = sorted(p.name for p in out_dir.iterdir())
    from lti_microbots.reports.markdown import file_stem

    assert written == [f"{file_stem('../../escaped')}_params.json",
                       f"{file_stem('../../escaped')}_params.md"], written
    assert "/" not in written[0] and not written[0].startswith(".")
    assert [p.parent for p in tmp_path.rglob("*escaped*")] == [out_dir, out_dir]


def test_params_out_unwritable(capsys, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code, out, err = run_main(capsys, "params", "sim1", "--json", "--out", str(blocker))
    check_bad_input(code, out, err, "--out", str(blocker))


# ---------------------------------------------------------------------------
# bad input: exit 2, one line on stderr, no traceback


def _bad_radius_file(tmp_path) -> Path:
    path = tmp_path / "bad.toml"
    path.write_text(SIM1_TEXT.replace("radius = [0.360e-3, 0.405e-3]",
                                      "radius = [0.360e-3, -0.0004]"))
    return path


BAD_ARGS = [
    (["params", "no/such/file.toml"], ["scenario", "no/such/file.toml"]),
    (["params", "sim3"], ["sim3", "built-in"]),
    (["bogus", "sim1"], ["invalid choice", "bogus"]),
    (["params"], ["SCENARIO"]),
    (["params", "--json"], ["SCENARIO"]),
    ([], ["command"]),
    (["params", "sim1", "--frobnicate"], ["unrecognized arguments", "--frobnicate"]),
    (["plan", "sim1", "--points", "many"], ["--points", "'many'", "integer"]),
    (["plan", "sim1", "--points", "1"], ["--points", ">= 2"]),
    (["controllability", "sim1", "--points", "-5"], ["--points"]),
    (["controllability", "sim1", "--window", "wide"], ["--window"]),
    (["plan"], ["SCENARIO"]),
    (["simulate"], ["SCENARIO"]),
]


@pytest.mark.parametrize(("argv", "fragments"), BAD_ARGS)
def test_bad_arguments(capsys, argv, fragments):
    code, out, err = run_main(capsys, *argv)
    check_bad_input(code, out, err, *fragments)


def test_bad_argument_message_quotes_the_given_argv(capsys, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["lti-microbots", "something", "else"])
    code, out, err = run_main(capsys, "plan", "sim1", "--points", "x")
    check_bad_input(code, out, err, "plan sim1 --points x")
    assert "something" not in err


def test_bad_radius_file(capsys, tmp_path):
    path = _bad_radius_file(tmp_path)
    code, out, err = run_main(capsys, "params", str(path), "--json")
    check_bad_input(code, out, err, "design.radius[1] = -0.0004 m: must be > 0")


@pytest.mark.parametrize(
    "text",
    ['name = "x"\nname = "y"\n', "a = [\n", SIM1_TEXT.replace("seed = 0", "seed = -1"),
     SIM1_TEXT.replace('expr = "1e-3', 'expr = "__import__(\'os\')*1e-3')],
)
def test_bad_files(capsys, tmp_path, text):
    path = tmp_path / "f.toml"
    path.write_text(text)
    code, out, err = run_main(capsys, "params", str(path), "--json")
    check_bad_input(code, out, err)


def test_parser_knows_the_contract_subcommands():
    parser = build_parser()
    for sub in ("params", "plan", "controllability", "simulate"):
        args = parser.parse_args([sub, "sim1", "--json", "--out", "x"])
        assert args.command == sub and args.scenario == "sim1" and args.json and args.out == "x"
    args = parser.parse_args(["reproduce"])
    assert args.out == "reports" and not args.json
    assert parser.parse_args(["plan", "sim2", "--points", "7"]).points == 7


# ---------------------------------------------------------------------------
# as separate processes


def test_python_dash_m(tmp_path):
    proc = run_process([sys.executable, "-m", "lti_microbots", "params", "sim1", "--json"],
                       tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    check_params_json(proc.stdout, "sim1")


def test_python_dash_m_bad_input(tmp_path):
    path = _bad_radius_file(tmp_path)
    proc = run_process([sys.executable, "-m", "lti_microbots", "params", str(path)], tmp_path)
    check_bad_input(proc.returncode, proc.stdout, proc.stderr,
                    "design.radius[1] = -0.0004 m: must be > 0")


@pytest.mark.skipif(not CONSOLE_SCRIPT.exists(), reason="console script not installed")
def test_console_script(tmp_path):
    proc = run_process([str(CONSOLE_SCRIPT), "params", "sim2", "--json", "--out", "o"],
                       tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    check_params_json(proc.stdout, "sim2")
    assert (tmp_path / "o" / "sim2_params.json").is_file()
    bad = run_process([str(CONSOLE_SCRIPT), "bogus"], tmp_path)
    check_bad_input(bad.returncode, bad.stdout, bad.stderr, "invalid choice")
