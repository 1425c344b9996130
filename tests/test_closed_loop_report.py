"""simulate / reproduce commands and their files."""

import csv
import json

import numpy as np
import pytest

from lti_microbots.cli.entry import main
from lti_microbots.engine.simulation import convergence_time, sampled_loop_exponents, simulate
from lti_microbots.reports.closed_loop import PAPER_TABLE_II, write_reproduction
from lti_microbots.scenario.load import load_scenario
from lti_microbots.studies.reproduction import (
    BasinRow,
    Reproduction,
    StabilityRow,
    run_reproduction,
)

SHORT_X0 = "x0 = [5.6e-3, -5.5e-3, -0.03, -0.05]"


def _short_sim(text: str, **x0) -> str:
    vals = {"p1": 5.6e-3, "p2": -5.5e-3, "v1": -0.03, "v2": -0.05} | x0
    return text.replace(SHORT_X0, "x0 = [{p1}, {p2}, {v1}, {v2}]".format(**vals))


def _write(tmp_path, text, **x0):
    path = tmp_path / "short.toml"
    path.write_text(_short_sim(text, **x0))
    return path


def test_simulate_json_contract(short_toml, tmp_path, capsys):
    path = _write(tmp_path, short_toml)
    assert main(["simulate", str(path), "--json"]) == 0
    out = capsys.readouterr()
    data = json.loads(out.out)
    assert out.out.count("\n") == 1
    for key in ("t_end", "completed", "final_error", "tracking_std", "saturation_fraction",
                "max_abs_u"):
        assert key in data
    assert data["completed"] is True and data["t_end"] == pytest.approx(0.3)
    assert len(data["final_error"]) == 4 and len(data["tracking_std"]) == 4
    r = simulate(load_scenario(path))
    np.testing.assert_allclose(data["tracking_std"], r.tracking_std, rtol=1e-12)
    assert data["max_abs_u"] <= 0.2 + 1e-15


def test_simulate_out_files(short_toml, tmp_path, capsys):
    path = _write(tmp_path, short_toml)
    out = tmp_path / "out"
    assert main(["simulate", str(path), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert text.startswith("verdict: converged (final max |p_i - p_ri| = ")
    assert "completed" not in text  # never a success word
    assert text.splitlines()[1].startswith("run short: backstepping, full-state feedback")
    stem = "short_backstepping_state_ts1ms"  # what ran names the files
    rows = list(csv.reader((out / f"{stem}_simulation.csv").open()))
    assert rows[0][:5] == ["t_s", "p1_m", "p2_m", "v1_m_s", "v2_m_s"]
    assert len(rows) == 1 + 301
    assert (out / f"{stem}_simulation.png").stat().st_size > 10_000
    data = json.loads((out / f"{stem}_simulation.json").read_text())
    assert data["completed"] is True and data["verdict"] == "converged"
    # another run does not overwrite it
    assert main(["simulate", str(path), "--sample-time", "5e-4", "--out", str(out)]) == 0
    assert (out / "short_backstepping_state_ts0p5ms_simulation.json").exists()
    assert (out / f"{stem}_simulation.json").exists()


def test_simulate_contact_exit_1_keeps_samples(short_toml, tmp_path, capsys):
    path = _write(tmp_path, short_toml, p1=1.0e-3, p2=0.9e-3, v1=-0.2, v2=0.2)
    assert main(["simulate", str(path), "--json"]) == 1
    out = capsys.readouterr()
    data = json.loads(out.out)
    assert data["completed"] is False
    assert data["samples"] >= 1 and data["t_end"] < 0.01
    assert "contact_time" in data
    assert len(out.err.strip().splitlines()) == 1 and "touch" in out.err
    assert "Traceback" not in out.err


@pytest.mark.parametrize("argv", [["simulate", "sim1", "--sample-time", "0"],
                                  ["simulate", "sim1", "--sample-time", "10"],
                                  ["simulate", "sim1", "--noise-std", "-1"],
                                  ["simulate", "nope.toml"]])
def test_simulate_bad_input(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_sampled_loop_exponents_flag_unstable_period():
    """sim2's gains make the 1 ms sampled loop unstable, 0.2 ms stable (the shipped choice)."""
    from lti_microbots.engine.simulation import prepare_loop

    s = load_scenario("sim2")
    fast = sampled_loop_exponents(prepare_loop(s))
    slow = sampled_loop_exponents(prepare_loop(s, sample_time=1e-3))
    assert s.simulation.sample_time == 2e-4
    assert fast.exponents[0] < 0 < slow.exponents[0]


def test_reproduction_small(tmp_path):
    run = run_reproduction(seeds=2, sample_times=(1e-3,), duration=0.4)
    paths = write_reproduction(run, tmp_path, elapsed=1.0)
    names = {p.name for p in paths}
    assert {"figure2.png", "table2.md", "reproduction.md", "reproduction.json"} <= names
    table = (tmp_path / "table2.md").read_text()
    for v in PAPER_TABLE_II["sim1"]:
        assert f"{v:.3g}" in table
    for name in ("sim1", "sim2"):  # the shipped period, read from the scenario (issue 12)
        ts = load_scenario(name).simulation.sample_time
        assert f"`{name}`: Ts = {ts * 1e3:g} ms" in table
    notes = (tmp_path / "reproduction.md").read_text()
    assert "What we assumed" in notes and "Sensitivity" in notes and "Table I" in notes
    data = json.loads((tmp_path / "reproduction.json").read_text())
    assert set(data["cases"]) == {"sim1", "sim2"}
    assert isinstance(run, Reproduction)
    assert len(run.basin) == 10 and len(run.stability) == 3  # sim1: 1 ms; sim2: 1 and 0.2 ms
    assert all(isinstance(b, BasinRow) for b in run.basin)
    assert all(isinstance(r, StabilityRow) for r in run.stability)
    assert [r.sample_time for r in run.stability] == [1e-3, 1e-3, 2e-4]
    # a basin row's figures are the run's own: fraction 0 starts on the reference
    b0 = next(b for b in run.basin if b.scenario == "sim1" and b.fraction == 0.0)
    assert b0.offset == (0.0, 0.0, 0.0, 0.0)
    # the JSON carries the seed-0 tracking std in mm, as the case holds it in SI
    c = run.cases[0]
    assert data["cases"][c.scenario.name]["tracking_std_mm"] == pytest.approx(
        [v * 1e3 for v in c.result.tracking_std], rel=1e-12)
    with pytest.raises(AttributeError):  # frozen
        run.cases = ()


def test_convergence_time():
    class R:
        t = np.linspace(0, 1, 11)
        error = np.zeros((11, 4))

    r = R()
    r.error[:4, 0] = 1e-3
    assert convergence_time(r) == pytest.approx(0.4)
    r.error[-1, 1] = 1.0
    assert convergence_time(r) is None


def test_simulate_terminal_warns_when_not_converged(short_toml, tmp_path, capsys):
    """Issue 12: a run that ends far from the reference says so on the terminal too."""
    path = _write(tmp_path, short_toml, p1=8e-3, p2=-7.5e-3, v1=0.2, v2=0.2)
    assert main(["simulate", str(path), "--json"]) == 3  # ran, did not converge
    data = json.loads(capsys.readouterr().out)
    assert data["completed"] is True and data["converged"] is False
    assert data["verdict"] in ("not converged", "diverged")
    final = max(abs(e) for e in data["final_error"][:2])
    assert final > 1e-3  # the stated criterion fails by the measured figure
    assert main(["simulate", str(path)]) == 3
    out = capsys.readouterr()
    assert out.out.startswith(f"verdict: {data['verdict']} (final max |p_i - p_ri| = "
                              f"{final * 1e3:.4g} mm")
    line = next(ln for ln in out.out.splitlines()
                if ln.startswith(f"warning: {data['verdict']}: the rule of converged"))
    assert f"{final * 1e3:.4g} mm" in line
    assert "ConvergenceWarning" in out.err  # the library's warning, on stderr once
    assert out.err.count("ConvergenceWarning") == 1
    # and a converging run prints no such warning
    assert main(["simulate", str(_write(tmp_path, short_toml))]) == 0
    out = capsys.readouterr()
    assert "the rule of converged" not in out.out and "ConvergenceWarning" not in out.err


def test_ekf_markdown_has_the_terminal_lines_and_csv_units(short_toml, tmp_path, capsys):
    """Issue 12: the --out Markdown carries RMSE and NEES/NIS; the estimate CSV states units."""
    import re

    path = _write(tmp_path, short_toml)
    out = tmp_path / "o"
    argv = ["simulate", str(path), "--observer", "ekf", "--measure", "positions"]
    code = main(argv + ["--out", str(out)])
    terminal = capsys.readouterr().out
    verdict = terminal.splitlines()[0].split(" (")[0].removeprefix("verdict: ")
    assert code == {"converged": 0, "not converged": 3, "diverged": 3}[verdict]
    stem = "short_backstepping_ekf-positions_ts1ms"
    md = (out / f"{stem}_simulation.md").read_text()
    for start in ("estimation RMSE over", "NEES mean", "observer: EKF", "sampled-loop"):
        (line,) = [ln for ln in terminal.splitlines() if ln.startswith(start)]
        assert line in md.splitlines()
    rows = list(csv.reader((out / f"{stem}_estimates.csv").open()))
    assert rows[0] == ["t_s", "p1_hat_m", "p2_hat_m", "v1_hat_m_s", "v2_hat_m_s", "p1_sd_m",
                       "p2_sd_m", "v1_sd_m_s", "v2_sd_m_s", "nis_1"]
    # the RMSE in the Markdown, recomputed from the two CSVs (x_hat - x over [0.1, 0.3] s)
    est = np.array(rows[1:], float)
    sim = np.array(list(csv.reader((out / f"{stem}_simulation.csv").open()))[1:], float)
    m = min(len(est), len(sim))
    t, err = sim[:m, 0], est[:m, 1:5] - sim[:m, 1:5]
    sel = (t >= 0.1 - 1e-12) & (t <= 0.3 + 1e-12)
    rmse_mm = np.sqrt(np.mean(err[sel] ** 2, axis=0)) * 1e3
    line = next(ln for ln in md.splitlines() if ln.startswith("estimation RMSE"))
    got = [float(v) for v in re.findall(r"[pv][12] ([0-9.eE+-]+) mm", line)]
    assert_allclose = np.testing.assert_allclose
    assert_allclose(got, rmse_mm, rtol=1e-3)  # 4 significant digits printed


def test_contact_advice_follows_the_measured_cause(short_toml, tmp_path, capsys):
    """Issue 12: with an infeasible reference the advice names it; Ts advice only if measured."""
    from lti_microbots.engine.simulation import prepare_loop

    path = tmp_path / "weak.toml"
    path.write_text(short_toml.replace("u_max = 0.2", "u_max = 0.01"))
    assert main(["simulate", str(path), "--json"]) == 1
    out = capsys.readouterr()
    data = json.loads(out.out)
    assert data["completed"] is False and "touch" in out.err
    first = data["warnings"][0]
    assert "cannot be tracked as planned (infeasible under the actuator limit" in first
    assert any(w.startswith("infeasible under the actuator limit") for w in data["warnings"])
    # the sample-time part states the exponent measured at Ts / 5, and its sign decides
    s = load_scenario(path)
    plan = prepare_loop(s)
    small = prepare_loop(s, reference=plan.reference, sample_time=2e-4)
    lam_small = sampled_loop_exponents(small).exponents[0]
    assert "at Ts = 0.0002 s" in first and f"{lam_small:.3g} 1/s" in first
    assert ("does not help" in first) == (lam_small >= 0)
    assert ("fixes the instability" in first) == (lam_small < 0)


@pytest.mark.slow
def test_unstable_loop_advice_sample_time_when_it_helps():
    """sim2 at 1 ms (u_max raised so the reference is feasible): Ts / 5 is measured stable."""
    from lti_microbots.engine.simulation import prepare_loop
    from lti_microbots.studies.closed_loop import infeasible_warnings, unstable_loop_advice

    s = load_scenario("sim2")
    s = s.with_controller(u_max=0.25)
    s = s.with_simulation(sample_time=1e-3)
    plan = prepare_loop(s)
    assert sampled_loop_exponents(plan).exponents[0] > 0
    lam_small = sampled_loop_exponents(prepare_loop(
        s, reference=plan.reference, sample_time=2e-4)).exponents[0]
    assert lam_small < 0
    infeasible = infeasible_warnings(plan.reference.warnings)
    advice = unstable_loop_advice(s, plan, infeasible)
    assert f"stable (exponent {lam_small:.3g} 1/s), so a smaller --sample-time fixes" in advice
    assert ("cannot be tracked as planned" in advice) == bool(infeasible)


def test_unstable_loop_advice_past_the_work_limit_says_it_was_not_measured(short):
    """The long fuzz run of issue 22 (seed 8, case 428): at Ts = 2e-4 s over 5 s, Ts / 5
    needs 125 000 samples; the advice's re-plan raised the work limit's InputError about a
    sample time the user never gave (exit 2 after a minute). It now says so and goes on."""
    from lti_microbots.engine.simulation import prepare_loop
    from lti_microbots.studies.closed_loop import unstable_loop_advice

    s = short.with_simulation(sample_time=1e-5)  # 0.3 s: 30 000 samples, Ts / 5: 150 000
    plan = prepare_loop(s)
    advice = unstable_loop_advice(s, plan, [])
    assert advice.startswith("at Ts = 2e-06 s the loop was not measured (gives duration / "
                             "sample_time = 1.5e+05 samples; the work limit is 100000")


def test_contact_with_a_stable_loop_names_the_infeasible_reference(tmp_path, capsys):
    """sim1 with u_max = 5 mT/m: the robots touch although the sampled loop is stable."""
    from importlib import resources

    text = resources.files("lti_microbots").joinpath("scenarios/sim1.toml").read_text()
    weak = tmp_path / "weak1.toml"
    weak.write_text("\n".join("u_max = 0.005" if ln.startswith("u_max") else ln
                              for ln in text.splitlines()) + "\n")
    assert main(["simulate", str(weak), "--json"]) == 1
    data = json.loads(capsys.readouterr().out)
    assert data["completed"] is False and data["sampled_loop_exponent"] < 0
    first = data["warnings"][0]
    assert first.startswith("robots touch") and "not the sample time" in first
    assert f"{data['saturation_fraction']:.0%}" in first and "smaller --sample-time" not in first
    # the measured cause: the same loop with the shipped limit (feasible reference) completes
    s = load_scenario(weak)
    assert simulate(s.with_controller(u_max=0.2)).completed
