"""Issue 20's smaller defects, each with its test (what a new user meets)."""

import subprocess
import sys

import numpy as np
import pytest

from lti_microbots import __version__, load_scenario, plan_reference
from lti_microbots.base.errors import InputError
from lti_microbots.cli.entry import build_parser, main


def test_plan_reference_takes_a_formula_and_refuses_a_python_function():
    c = load_scenario("sim1").coefficients
    with pytest.raises(InputError, match="must be a TimeFunction or a formula in t"):
        plan_reference(c, lambda t: 1e-2 + 0 * t, x1_0=5e-3, v1_0=0.0, duration=1.0)
    ref = plan_reference(c, "1e-2*(1 + 0.1*t)", x1_0=5e-3, v1_0=-0.039, duration=1.0)
    t = np.array([0.0, 1.0])
    np.testing.assert_allclose(ref.state(t)[:, 0] - ref.state(t)[:, 1], [1e-2, 1.1e-2],
                               rtol=1e-12)


def test_version_flag(capsys):
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"lti-microbots {__version__}"


def test_help_texts_say_what_they_mean():
    p = build_parser()
    sub = p._subparsers._group_actions[0].choices
    compare = sub["compare"].format_help()
    assert "default: all" not in compare and "adaptive only when named" in compare
    simulate = " ".join(sub["simulate"].format_help().split())
    assert "[m/s] for the velocities of 'full'" in simulate
    assert "--integral" in simulate and "--quiet" in simulate


def test_rank_line_says_where_the_rank_drops():
    from lti_microbots.reports.controllability import rank_line

    assert rank_line([4, 4, 4], True) == "rank Gamma(t) at the 3 samples: 4 to 4"
    assert "drops below full only at the isolated instants" in rank_line([4, 4], False)


def test_a_run_that_touched_prints_no_rows_of_nan(tmp_path, capsys, short_toml):
    text = short_toml.replace("x0 = [", "x0 = [1.0e-3, 0.9e-3, -0.2, 0.2] #")
    path = tmp_path / "touch.toml"
    path.write_text(text)
    assert main(["simulate", str(path)]) == 1
    out = capsys.readouterr()
    assert out.out.startswith("verdict: contact")
    assert "nan" not in out.out
    assert "no tracking statistics: no sample in the stats window" in out.out


def test_integral_flag_runs_integral_action(tmp_path, capsys, short_toml):
    """--integral sets [controller] integral: the header and the file stem say so."""
    path = tmp_path / "short.toml"
    path.write_text(short_toml)
    code = main(["simulate", str(path), "--controller", "tvlqr", "--integral", "--out",
                 str(tmp_path / "o")])
    out = capsys.readouterr().out
    assert code in (0, 3)
    assert out.splitlines()[1].startswith("run short: tvlqr + integral, full-state feedback")
    assert (tmp_path / "o" / "short_tvlqr-int_state_ts1ms_simulation.json").exists()


def test_python_dash_m_version():
    out = subprocess.run([sys.executable, "-m", "lti_microbots", "--version"],
                         capture_output=True, text=True, check=True).stdout
    assert out.strip() == f"lti-microbots {__version__}"


def test_controllability_across_the_critical_gap_keeps_the_pointwise_answer():
    """A gap crossing sim1's critical gap: the Gramian overflows; C1-C3 and det Gamma remain."""
    from lti_microbots import analyze_controllability, critical_gaps
    from lti_microbots.base.errors import ComputationError
    from lti_microbots.ltv.controllability import PointwiseResult

    c = load_scenario("sim1").coefficients
    g = critical_gaps(c)[0]
    ref = plan_reference(c, f"{g!r}*(1.2 - 0.2*t)", x1_0=5e-3, v1_0=0.0, duration=2.0)
    with pytest.raises(ComputationError, match="pointwise answer") as exc:
        analyze_controllability(ref, 201)
    pw = exc.value.partial
    assert isinstance(pw, PointwiseResult)
    assert pw.conditions.satisfied["C3"] is False  # f crosses the critical gap at t = 1 s
    assert pw.t.size == 201 and np.min(np.abs(pw.det)) < 1e-3 * np.max(np.abs(pw.det))


def test_tracking_response_plots_real_over_reference():
    """TimeResponseData.plot with p1 and p1_ref on the same axes (tracking_response)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from lti_microbots.engine.responses import tracking_response
    from lti_microbots.engine.simulation import SimulationResult

    t = np.linspace(0, 1, 11)
    xr = np.column_stack([1e-2 + 0 * t, 0 * t, 0 * t, 0 * t])
    x = xr + 1e-4 * np.exp(-t)[:, None]
    r = SimulationResult(t, x, xr, x, 0 * t, 0 * t, np.zeros(11, bool), True, "ok", (0, 1))
    resp = tracking_response(r)
    assert resp.outputs.shape == (4, 2, 11) and resp.trace_labels == ["real", "reference"]
    cplt = resp.plot(overlay_traces=True)
    ax_p1 = cplt.axes[0, 0]
    assert len(ax_p1.get_lines()) == 2  # real and reference on the p1 axes
    np.testing.assert_allclose(ax_p1.get_lines()[1].get_ydata(), xr[:, 0])
    plt.close("all")


def test_a_diverged_ekf_keeps_stdout_and_says_estimator_diverged(monkeypatch, tmp_path, capsys,
                                                                 short_toml):
    """The EKF raising at t = 0.1 s: the run stops there, stdout has the verdict, exit 1."""
    from lti_microbots.base.errors import ComputationError
    from lti_microbots.estimation.ekf import TwoRobotEKF

    original = TwoRobotEKF.update

    def update(self, k, t, y):
        if k == 100:
            raise ComputationError(f"the EKF diverged at t = {t:.6g} s (estimate [nan])")
        return original(self, k, t, y)

    monkeypatch.setattr(TwoRobotEKF, "update", update)
    path = tmp_path / "short.toml"
    path.write_text(short_toml)
    code = main(["simulate", str(path), "--observer", "ekf", "--measure", "positions"])
    out = capsys.readouterr()
    assert code == 1
    assert out.out.startswith("verdict: estimator diverged")
    assert "samples = 100" in out.out and "the EKF diverged at t = 0.1 s" in out.out
    assert "estimator diverged" in out.err and len(out.err.strip().splitlines()) == 1


def test_progress_bar_only_on_a_terminal(capsys):
    from lti_microbots.base import progress

    with progress.progress_bar(3, desc="x") as bar:  # pytest's stderr is no terminal
        assert not bar.active
        bar(1)
        bar("step")
    assert capsys.readouterr().err == ""
    with progress.progress_bar(2, desc="forced", enabled=True) as bar:
        assert bar.active
        bar("one")
        bar("two")  # a named step counts the previous one as done
        assert bar.bar.n == 1
    progress.set_enabled(False)
    try:
        assert not progress.progress_bar(1, enabled=None).active
    finally:
        progress.set_enabled(True)


def test_reproduce_lines_end_with_the_verdict():
    from types import SimpleNamespace

    from lti_microbots.engine.simulation import SimulationResult
    from lti_microbots.reports.closed_loop import reproduction_text

    t = np.linspace(0, 1, 5)
    xr = np.zeros((5, 4))
    x = xr.copy()
    x[:, 0] = 1.33e-3  # 1.33 mm off at the end: not converged
    r = SimulationResult(t, x, xr, x, 0 * t, 0 * t, np.zeros(5, bool), True, "ran", (0, 1))
    case = SimpleNamespace(scenario=SimpleNamespace(name="sim2"), result=r)
    line = reproduction_text(SimpleNamespace(cases=[case]))
    assert line.rstrip().endswith("| verdict: not converged") and "completed" not in line


def test_observer_warnings_reach_scripts(monkeypatch, short):
    """The EKF's observability warnings go through warnings.warn (ObservabilityWarning)."""
    from lti_microbots import ObservabilityWarning
    from lti_microbots.estimation import observability
    from lti_microbots.studies import closed_loop

    # closed_loop imports it where it runs an EKF (python-control: not at start-up)
    monkeypatch.setattr(observability, "observer_warnings",
                        lambda ref, design: ["measurement model 'positions' observes weakly"])
    with pytest.warns(ObservabilityWarning, match="observes weakly"):
        run = closed_loop.run_closed_loop(short, observer="ekf", measure="positions")
    assert "measurement model 'positions' observes weakly" in run.warnings
