"""The Monte Carlo gap rule (issue 19, item 6), checked by independent routes."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from lti_microbots import load_scenario
from lti_microbots.studies.montecarlo.results import gap_rms, gap_success_mask
from lti_microbots.studies.montecarlo.study import replay_run, run_study


@pytest.fixture(scope="module")
def study():
    s = load_scenario("sim1").with_controller(kind="tvlqr")
    return s, run_study(s, 4, 0.05, seed=3, controller="tvlqr", worst=4)


def test_gap_rms_of_a_replayed_run_against_numpy(study):
    """The study's gap RMS of each run = numpy on the replayed run against f(t) itself."""
    s, r = study
    lo, hi = s.simulation.stats_window
    checked = 0
    for rec in r.worst:
        res = replay_run(s, rec)
        sel = (res.t >= lo - 1e-12) & (res.t <= hi + 1e-12)
        if not rec.completed:
            continue
        gap = res.x[sel, 0] - res.x[sel, 1]
        f = np.asarray(s.gap(res.t[sel]), float)  # the scenario's commanded gap, not x_ref
        direct = np.sqrt(np.mean((gap - f) ** 2))
        assert_allclose(rec.gap_rms[0], direct, rtol=1e-9, atol=1e-12)
        assert_allclose(r.outputs["gap_rms"][rec.index, 0], direct, rtol=1e-9, atol=1e-12)
        assert rec.gap_success == (direct <= r.position_bound)
        checked += 1
    assert checked >= 2


def test_gap_rule_keys_and_rate(study):
    _, r = study
    s = r.summary()
    ok = r.outputs["completed"] & (r.outputs["gap_rms"][:, 0] <= r.position_bound)
    assert s["n_gap_success"] == int(ok.sum())
    assert_allclose(s["gap_success_rate"], ok.mean(), rtol=0, atol=0)
    lo, hi = s["gap_success_interval95"]
    assert lo <= s["gap_success_rate"] <= hi
    assert "commanded gap" in s["gap_success_rule"]
    for key in ("success_rate", "success_rule", "n_success", "success_interval95"):
        assert key in s  # the nominal rule's keys are kept
    assert s["success_rate"] == r.n_success / r.runs


def test_gap_rms_by_hand():
    """Three robots, a constant offset on each gap: the RMS is that offset."""
    t = np.linspace(0.0, 1.0, 11)
    x_ref = np.zeros((11, 6))
    x_ref[:, 0], x_ref[:, 1], x_ref[:, 2] = 0.02, 0.01, 0.0
    x = x_ref.copy()
    x[:, 0] += 3e-3          # gap 1 off by 3 mm
    x[:, 2] -= 4e-4 * t      # gap 2 off by 0.4 mm t
    got = gap_rms(t, x, x_ref, (0.5, 1.0))
    tt = t[t >= 0.5]
    assert_allclose(got, [3e-3, np.sqrt(np.mean((4e-4 * tt) ** 2))], rtol=1e-12)
    out = {"completed": np.array([True, True, False]),
           "gap_rms": np.array([got, [1e-4, np.nan], [1e-4, 1e-4]])}
    assert gap_success_mask(out, 1e-3).tolist() == [False, False, False]
    assert gap_success_mask(out, 4e-3).tolist() == [True, False, False]


def test_gap_rule_report_tiny(tmp_path):
    """analysis/gap_rule_report.py on 2 draws, two rows (the plain loop and the gap law from
    an optimal start, the row that goes through every stage): its floor row is gap_floor of
    those draws. (All nine rows took 100 s of a 2-core CI run; the other variants run in
    test_gap_target, test_adaptive and test_gap_rule_report_rows_and_confirmation.)"""
    import importlib.util
    from pathlib import Path

    from lti_microbots.engine.simulation import prepare_loop
    from lti_microbots.studies.montecarlo.draws import draw_runs
    from lti_microbots.studies.montecarlo.gap_floor import gap_floor

    path = Path(__file__).resolve().parents[1] / "analysis" / "gap_rule_report.py"
    spec = importlib.util.spec_from_file_location("gap_rule_report", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    rows = mod.main(["--runs", "2", "--spreads", "0.01", "--rows", "tvlqr,gap-optimal",
                     "--out", str(tmp_path)])
    assert [r["controller"] for r in rows] == ["floor", "tvlqr",
                                               mod.KEYS["gap-optimal"]]
    assert (tmp_path / "gap_rule.md").exists() and (tmp_path / "gap_rule.json").exists()
    s = load_scenario("sim1")
    p = prepare_loop(s, kind="tvlqr")
    fl = gap_floor(draw_runs(s, 2, 0.01, seed=0), p.t, p.x_ref, (3.0, 5.0), 0.2)
    assert rows[0]["gap_success_rate"] == fl["share"]
    assert all(0.0 <= r["gap_success_rate"] <= 1.0 for r in rows)


def test_gap_rule_report_rows_and_confirmation(tmp_path):
    """--rows keeps the rows named; --confirm-runs adds the goal's table on more draws, whose
    first draws are the main table's (draw i depends only on the seed and i)."""
    import importlib.util
    import json
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "analysis" / "gap_rule_report.py"
    spec = importlib.util.spec_from_file_location("gap_rule_report", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    rows = mod.main(["--runs", "2", "--spreads", "0.05", "--rows", "tvlqr",
                     "--confirm-runs", "3", "--confirm-rows", "tvlqr", "--confirm-seeds", "0,1",
                     "--out", str(tmp_path)])
    assert [(r["controller"], r["runs"], r["seed"]) for r in rows] == [
        ("floor", 2, 0), ("tvlqr", 2, 0), ("floor", 3, 0), ("tvlqr", 3, 0),
        ("floor", 3, 1), ("tvlqr", 3, 1)]
    data = json.loads((tmp_path / "gap_rule.json").read_text())
    assert data["goal"] == 0.97 and [r["runs"] for r in data["confirm"]] == [3, 3, 3, 3]
    first = set(data["rows"][1]["gap_failures"])
    assert first == {i for i in data["confirm"][1]["gap_failures"] if i < 2}
    lo, hi = data["confirm"][1]["gap_interval95"]
    assert lo <= data["confirm"][1]["gap_success_rate"] <= hi
    text = (tmp_path / "gap_rule.md").read_text()
    assert "## The goal at 5 % spread on 3 draws, study seed 0" in text and "| tvlqr |" in text
    assert "## The goal at 5 % spread on 3 draws, study seed 1" in text
    with pytest.raises(SystemExit) as exc:
        mod.main(["--confirm-runs", "3", "--confirm-seeds", "0,x", "--out", str(tmp_path)])
    assert exc.value.code == 2
    assert "adaptive, adapt_target" not in text.split("## The goal")[0]
    with pytest.raises(SystemExit):
        mod.main(["--rows", "nope", "--out", str(tmp_path)])
