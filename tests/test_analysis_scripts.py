"""The analysis scripts run at reduced size (they use only the public API)."""

import importlib.util
import json
from pathlib import Path

import pytest

from lti_microbots.reports.outputs import file_stem

ROOT = Path(__file__).resolve().parents[1]


def _load(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "analysis" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_block_diagram_script(tmp_path):
    out = _load("block_diagram").main(["--duration", "0.05", "--points", "11",
                                       "--out", str(tmp_path)])
    assert (tmp_path / "block_diagram_sim1.png").exists()
    # the finer period is closer to the continuous loop (first-order convergence)
    assert out[1e-4] < out[1e-3]


@pytest.mark.slow
def test_controllers_report_script(tmp_path):
    results = _load("controllers_report").main(["--quick", "--runs", "2", "--workers", "1",
                                                "--out", str(tmp_path)])
    rows = results["sim1"]
    assert {r["label"] for r in rows} >= {"backstepping", "tvlqr", "lqg"}
    assert all("error" not in r for r in rows)
    text = (tmp_path / "summary.md").read_text()
    assert "| tvlqr |" in text and (tmp_path / "errors_sim1.png").exists()
    assert (tmp_path / "results.json").exists()


def _renamed_sim1(tmp_path, name):
    """sim1's shipped file under another name, at an absolute path (the user's own file)."""
    src = ROOT / "lti_microbots" / "scenarios" / "sim1.toml"
    text = src.read_text().replace('name = "sim1"', f'name = "{name}"', 1)
    text = text.replace("Paper simulation 1", "A user's copy")
    assert f'name = "{name}"' in text
    path = tmp_path / "my scenarios" / "mine.toml"
    path.parent.mkdir()
    path.write_text(text)
    return path.resolve()


def test_observer_comparison_on_a_file_named_with_spaces(tmp_path):
    """Issue 12 item 5: --scenarios /abs/path.toml; file names from the scenario's own name,
    no sim1/sim2 sentence for another scenario."""
    path = _renamed_sim1(tmp_path, "my run 1")
    out = tmp_path / "out"
    summary = _load("observer_comparison").main(
        ["--scenarios", str(path), "--seeds", "2", "--duration", "0.04", "--workers", "1",
         "--windows", "2", "--models", "positions", "--out", str(out)])
    stem = file_stem("my run 1")  # readable, plus a hash of the name (characters replaced)
    assert stem.startswith("my_run_1_")
    for name in ("comparison.md", "observability.md", f"observability_{stem}.png",
                 f"consistency_{stem}.png", f"tracking_{stem}.png",
                 f"estimates_{stem}_positions.png"):
        assert (out / name).exists(), name
    text = (out / "comparison.md").read_text() + (out / "observability.md").read_text()
    assert "sim1" not in text and "sim2" not in text
    assert "## my run 1" in text and f"](consistency_{stem}.png)" in text
    # the quoted rule figures are this scenario's: sim1's noise 0.1 mm, Q rule 1 % alpha u_max
    assert "my run 1: 0.1, 0.1 mm and 0.1, 0.1 mm/s" in text
    obs = json.loads((out / "observability.json").read_text())
    assert obs.pop("generated_by")["command"].startswith("python analysis/observer_comparison.py")
    assert obs.keys() == {"my run 1"}
    assert {c["scenario"] for c in summary["cases"]} == {str(path)}


def test_bench_batch_tiny(tmp_path):
    res = _load("bench_batch").main(["--tiny", "--out", str(tmp_path)])
    data = json.loads((tmp_path / "batch_tiny.json").read_text())
    assert data.pop("generated_by")["command"].startswith("python analysis/bench_batch.py --tiny")
    assert data["thousand"]["runs"] == 4 and data == json.loads(json.dumps(res))
    # the batched study and the single runs agree on the same draws
    assert data["thousand"]["max_final_error_diff_study_vs_single_m"] < 1e-9
    assert [r["runs"] for r in data["batch_sizes"]] == [1, 2]
    assert all("error" not in r and r["peak_rss_bytes"] > 0 for r in data["memory"]), \
        data["memory"]
    assert (tmp_path / "scaling_tiny.png").exists()
    # re-running one part keeps the others from the file and stamps the new command only
    argv = ["--tiny", "--parts", "plan_shipping", "--out", str(tmp_path)]
    _load("bench_batch").main(argv)
    again = json.loads((tmp_path / "batch_tiny.json").read_text())
    assert again.pop("generated_by")["command"] == "python analysis/bench_batch.py " + " ".join(
        argv)
    assert again["batch_sizes"] == data["batch_sizes"] and again["memory"] == data["memory"]


def test_bench_engine_tiny(tmp_path):
    out = tmp_path / "engine.json"
    # (the continuous-loop parts plan at Ts = 10-40 us: seconds even at 0.1 s, left out here)
    res = _load("bench_engine").main(["--tiny", "--parts", "sampled,vector_profile",
                                      "--out", str(out)])
    assert json.loads(out.read_text()).keys() == res.keys() | {"generated_by"}
    a = res["sampled"]
    assert "0.1 s" in a["what"] and a["samples"] == 101
    # the engine against python-control's piecewise integration and a tight solve_ivp
    assert a["max_pos_diff_ours_vs_python_control_m"] < 1e-6
    assert a["max_pos_diff_vector_vs_scalar_m"] < 1e-12
    assert res["vector_profile"]["runs"] == 4


def test_bench_kernel_short(tmp_path):
    out = tmp_path / "kernel.json"
    res = _load("bench_kernel").main(["--runs", "4", "--batch", "2", "--workers", "1",
                                      "--duration", "0.1", "--contact-runs", "12",
                                      "--out", str(out)])
    assert json.loads(out.read_text())["study"]["runs"] == 4
    assert res["single_run"]["max_abs_difference_m"] < 1e-12  # float lanes = array lanes
    assert res["controllers_batch"]["backstepping"]["completed"] == 2
    assert "0.1 s" in res["study"]["what"]
    rows = res["rows"]  # N = 2, 3, 4 on the same kernel, each run to its end
    assert [rows[f"n{n}"]["completed"] for n in (2, 3, 4)] == [2, 2, 2]
    assert {rows[f"n{n}"]["samples"] for n in (2, 3, 4)} == {101}  # one grid: 0.1 s at 1 ms
    assert res["python_control_run"]["seconds"] > 0
    sampled = res["python_control_sampled_run"]  # the same sampled loop as python-control blocks
    assert sampled["max_abs_difference_from_engine"] < 1e-12 and sampled["over_study_per_run"] > 0
    contact = res["contact_location"]  # batched contact location against solve_ivp's events
    assert contact["touched"] > 0 and contact["same_runs_touch"]
    assert contact["max_abs_difference_s"] < 1e-12


def test_bench_report_from_the_committed_results(tmp_path):
    """The report is a pure function of reports/performance/*.json: it reproduces the file."""
    out = tmp_path / "performance.md"
    assert _load("bench_report").main(["--out", str(out)]) == 0

    def body(text):  # the provenance lines ("Generated by ...") may carry a version/commit
        return [line for line in text.splitlines() if "generated by" not in line.lower()]

    assert body(out.read_text()) == body((ROOT / "reports" / "performance.md").read_text())


def test_montecarlo_reports_small_say_where_they_came_from(tmp_path):
    """A 20-run study. Issue 12 item 6: every Markdown, JSON, PNG and TOML file the script
    writes names the script (with its arguments), the package version and the commit; one
    provenance line per page."""
    from PIL import Image

    from lti_microbots.base.provenance import package_commit, package_version
    from lti_microbots.reports.outputs import current_command

    argv = ["--quick", "--scenarios", "sim1", "--spreads", "0.05", "--workers", "1",
            "--out", str(tmp_path)]
    _load("montecarlo_reports").main(argv)
    summary = json.loads((tmp_path / "summary.json").read_text())
    (study,) = summary["studies"]
    assert study["scenario"] == "sim1" and study["runs"] == 20 and study["spread"] == 0.05
    assert 0.0 <= study["success_rate"] <= 1.0
    assert (tmp_path / "success_vs_spread.png").exists()
    assert "sim1" in (tmp_path / "summary.md").read_text()
    assert not (tmp_path / "README.md").exists()  # a generated page is not named README
    command = "python analysis/montecarlo_reports.py " + " ".join(argv)
    line = (f"Generated by `{command}` (lti-microbots {package_version()}, commit "
            f"{package_commit()}); do not edit by hand.")
    md = sorted(tmp_path.glob("*.md"))
    assert {p.name for p in md} == {"summary.md", "sim1_s0.05_montecarlo.md"}
    for p in md:
        text = p.read_text()
        assert text.endswith("\n\n" + line + "\n"), p.name
        assert text.lower().count("generated by") == 1, p.name  # no second, older sentence
    js = sorted(tmp_path.glob("*.json"))
    assert {p.name for p in js} == {"summary.json", "sim1_s0.05_montecarlo.json"}
    for p in js:
        stamp = json.loads(p.read_text())["generated_by"]
        assert stamp == {"command": command, "version": package_version(),
                         "commit": package_commit(), "note": "generated; do not edit by hand"}
    for p in tmp_path.glob("*.png"):
        with Image.open(p) as im:
            assert im.info["Software"] == line, p.name
    # the TOML files of the worst runs open with the same line as a comment
    for p in tmp_path.glob("*.toml"):
        assert p.read_text().startswith(f"# {line}\n"), p.name
    # the script's command does not leak into later writes of this process
    assert "montecarlo_reports.py" not in current_command()


def test_controllability_reports_short_on_a_named_file(tmp_path, capsys):
    """The full-size run of both paper scenarios is tests/test_cli_plan.py (slow); here one
    user file (a name with spaces) on a 0.5 s horizon."""
    path = _renamed_sim1(tmp_path, "my run 1")
    out = tmp_path / "out"
    assert _load("controllability_reports").main(
        ["--scenario", str(path), "--duration", "0.5", "--points", "3", "--no-cross-check",
         "--out", str(out)]) == 0
    assert capsys.readouterr().out.startswith("my run 1: conditions")
    folder = out / file_stem("my run 1")
    d = json.loads((folder / "controllability.json").read_text())
    assert len(d["t"]) == 3 and d["t"][-1] == 0.5
    assert "## Proposition 1" in (folder / "controllability.md").read_text()


def test_every_analysis_script_runs_somewhere_in_the_tests():
    """Each analysis/*.py is loaded by a test (here or next to the module it reports on)."""
    tests = {p.name: p.read_text() for p in (ROOT / "tests").glob("test_*.py")}
    for script in sorted((ROOT / "analysis").glob("*.py")):
        stem = script.stem
        users = [name for name, text in tests.items()
                 if f'_load("{stem}")' in text or f'"{stem}.py"' in text]
        assert users, f"analysis/{script.name} is run by no test"


def test_paper_start_report_tiny(tmp_path):
    from lti_microbots import load_scenario
    from lti_microbots.engine.simulation import simulate

    rows = _load("paper_start_report").main(["--tiny", "--scenario", "sim1",
                                             "--out", str(tmp_path)])
    # one noisy and one noise-free run per (controller, period); sim1's own 1 ms once
    assert len(rows) == 2 * 6  # a named start (adaptive's optimal join) is not in --tiny
    assert {(r["controller"], r["sample_time"]) for r in rows} == {
        ("backstepping", 1e-3), ("tvlqr", 1e-3), ("tvlqr", 1e-2), ("lqg", 1e-2),
        ("nmpc", 1e-2), ("adaptive", 1e-3)}
    # a row is the run it names: simulate the noise-free tvlqr at 10 ms on its own
    s = load_scenario("sim1").with_simulation(duration=0.3, stats_window=None)
    r = simulate(s.with_controller(kind="tvlqr").with_simulation(sample_time=1e-2),
                 noise_std=0.0)
    row = next(x for x in rows if x["controller"] == "tvlqr" and x["sample_time"] == 1e-2
               and not x["noise"])
    assert row["verdict"] == r.verdict and row["start"] == "optimal"
    assert [x["start"] for x in rows if x["controller"] == "adaptive"] == [
        "reference", "reference"]
    assert row["final_position_error"] == pytest.approx(r.summary()["final_position_error"],
                                                        rel=1e-12)
    assert all("solve_time" in x for x in rows if x["controller"] == "nmpc")
    text = (tmp_path / "paper_start.md").read_text()
    assert text.count("| sim1 |") == 12 and (tmp_path / "figure2_sim1.png").exists()
    assert json.loads((tmp_path / "paper_start.json").read_text())["runs"] == \
        json.loads(json.dumps(rows))
