"""The ``plan`` and ``controllability`` subcommands (docs/contract.md section 3), reports."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

from lti_microbots.cli.entry import main

ROOT = Path(__file__).resolve().parents[1]
PLAN_KEYS = {"t", "xr", "ur", "f", "residual_max", "warnings"}
CTRB_KEYS = {"t", "det", "det_closed_form", "conditions", "critical_gaps", "gramian"}


def strict_json(text: str) -> dict:
    """Exactly one JSON object and nothing else; NaN/Infinity refused."""

    def refuse(name):
        raise AssertionError(f"non-standard JSON constant {name}")

    obj, end = json.JSONDecoder(parse_constant=refuse).raw_decode(text)
    assert text[end:].strip() == "", "more than one JSON value on stdout"
    assert isinstance(obj, dict)
    return obj


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_plan_json_has_the_contract_keys_and_lengths(capsys):
    code, out, err = run(capsys, "plan", "sim1", "--json", "--points", "7")
    assert code == 0 and err == ""
    d = strict_json(out)
    assert PLAN_KEYS <= set(d)
    assert len(d["t"]) == len(d["xr"]) == len(d["ur"]) == len(d["f"]) == 7
    assert all(len(row) == 4 for row in d["xr"])
    assert d["t"][0] == 0.0 and d["t"][-1] == 5.0
    assert d["residual_max"] < 1e-8
    assert d["warnings"] == []  # sim1: no contact, stable internal dynamics, |u_r| < u_max
    assert d["xr"][0][0] == 5.54e-3 and abs(d["f"][0] - 11e-3) < 1e-15  # SI units
    assert d["x_r0"] == d["xr"][0]


def test_plan_json_of_sim2_warns_about_the_actuator_limit(capsys):
    code, out, _ = run(capsys, "plan", "sim2", "--json", "--points", "3")
    d = strict_json(out)
    assert code == 0 and len(d["t"]) == 3
    assert len(d["warnings"]) == 1 and "u_max = 0.2 T/m" in d["warnings"][0]


def test_controllability_json_has_the_contract_keys(capsys):
    code, out, err = run(capsys, "controllability", "sim2", "--json", "--points", "5")
    assert code == 0 and err == ""
    d = strict_json(out)
    assert CTRB_KEYS <= set(d)
    assert len(d["t"]) == len(d["det"]) == len(d["det_closed_form"]) == 5
    assert d["conditions"] == {"C1": True, "C2": True, "C3": True}
    assert all(isinstance(v, bool) for v in d["conditions"].values())
    assert d["critical_gaps"] == []
    g = d["gramian"]
    assert g["t0"] == 0.0 and g["t1"] == 5.0 and len(g["eigenvalues"]) == 4
    assert g["eigenvalues"] == sorted(g["eigenvalues"])
    for k in range(5):
        assert abs(d["det"][k] - d["det_closed_form"][k]) <= 1e-8 * abs(d["det_closed_form"][k])
    assert d["scaling"]["gramian"]["eigenvalues"][0] > 0
    assert len(d["sliding"]["t"]) == 5  # min(41, N) windows


def test_controllability_json_of_sim1_lists_the_critical_gap(capsys):
    code, out, _ = run(capsys, "controllability", "sim1", "--json", "--points", "3",
                       "--window", "1.0")
    d = strict_json(out)
    assert code == 0
    assert len(d["critical_gaps"]) == 1 and abs(d["critical_gaps"][0] - 2.683e-3) < 1e-6
    assert d["sliding"]["window"] == 1.0


def test_text_outputs_read_in_mm(capsys):
    code, out, _ = run(capsys, "plan", "sim1", "--points", "4")
    assert code == 0 and "mm" in out and "mm/s" in out and "residual_max" in out
    code, out, _ = run(capsys, "controllability", "sim2", "--points", "3")
    assert code == 0 and "C3: holds" in out and "u_max" in out


def test_plan_out_writes_the_report(capsys, tmp_path):
    code, out, _ = run(capsys, "plan", "sim2", "--json", "--points", "5", "--out",
                       str(tmp_path / "p"))
    assert code == 0
    strict_json(out)  # --out does not add anything to stdout
    files = {p.name: p for p in (tmp_path / "p").iterdir()}
    assert {"sim2_plan.json", "sim2_plan.md", "sim2_plan_reference.png",
            "sim2_plan_input.png"} <= set(files)  # <stem>_<what>.<ext> (docs/outputs.md)
    assert files["sim2_plan_reference.png"].read_bytes()[:4] == b"\x89PNG"
    assert len(json.loads(files["sim2_plan.json"].read_text())["t"]) == 5
    md = files["sim2_plan.md"].read_text()
    assert "Table I" in md and "sim2_plan_input.png" in md and "u_max" in md


@pytest.mark.slow
def test_controllability_out_writes_the_report(capsys, tmp_path):
    code, _, _ = run(capsys, "controllability", "sim1", "--points", "3", "--out",
                     str(tmp_path / "c"))
    assert code == 0
    names = {p.name for p in (tmp_path / "c").iterdir()}
    assert {"sim1_controllability.md", "sim1_controllability.json",
            "sim1_controllability_det.png", "sim1_controllability_gramian.png",
            "sim1_controllability_reference.png", "sim1_controllability_input.png"} <= names
    md = (tmp_path / "c" / "sim1_controllability.md").read_text()
    assert "**Verdict:" in md and "2.6833 mm" in md and "Table I" in md
    assert "within their stated error bounds" in md  # the cross-check agrees with the figure
    assert "(sim1_controllability_det.png)" in md
    d = json.loads((tmp_path / "c" / "sim1_controllability.json").read_text())
    assert {"gramian_cross_check", "replay", "scaling"} <= set(d)


@pytest.mark.parametrize("argv, what", [
    (["plan", "sim1", "--points", "1"], "--points = 1: must be >= 2"),
    (["plan", "sim1", "--points", "abc"], "must be an integer"),
    (["controllability", "sim1", "--points", "0"], "must be >= 2"),
    (["plan", "no-such-scenario"], "built-in name"),
    (["controllability", "no-such-scenario", "--json"], "built-in name"),
    (["controllability", "sim1", "--window", "9"], "window"),
])
def test_bad_input_exits_2_with_one_line(capsys, argv, what):
    code, out, err = run(capsys, *argv)
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and what in err and "Traceback" not in err


def test_console_script_refuses_a_bad_scenario():
    proc = subprocess.run([sys.executable, "-m", "lti_microbots", "plan", "nope.toml", "--json"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and "nope.toml" in proc.stderr


@pytest.mark.slow
def test_report_script_runs_at_reduced_size(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location(
        "controllability_reports", ROOT / "analysis" / "controllability_reports.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.main(["--out", str(tmp_path), "--points", "3", "--no-cross-check"]) == 0
    out = capsys.readouterr().out
    assert "sim1:" in out and "sim2:" in out
    for name in ("sim1", "sim2"):
        folder = tmp_path / name
        md = (folder / "controllability.md").read_text()
        assert "## Proposition 1" in md and "## Gramians" in md
        for png in ("reference", "input", "det", "gramian"):
            assert (folder / f"controllability_{png}.png").stat().st_size > 10_000
        d = json.loads((folder / "controllability.json").read_text())
        assert len(d["t"]) == 3 and CTRB_KEYS <= set(d)
