"""The design atlas: key parsing and refusal, the Magnus Gramian against closed forms and
the Lyapunov route, u_r against the planner, energies against minimum_energy_input, the
executor, JSON and files, and the command line."""

from __future__ import annotations

import copy
import json
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from lti_microbots.base.errors import InputError
from lti_microbots.cli.entry import main
from lti_microbots.ltv.gramians import controllability_gramian
from lti_microbots.ltv.steering import minimum_energy_input
from lti_microbots.planning.trajectory import plan_reference
from lti_microbots.reports.atlas import write_atlas_files
from lti_microbots.scenario.load import load_scenario, scenario_from_dict
from lti_microbots.studies.atlas.figures import MM_SCALING, AtlasSettings, gramian_figure
from lti_microbots.studies.atlas.gramian import expm_batch_ps, magnus_reachability_gramian
from lti_microbots.studies.atlas.grid import check_axes, grid_values, parse_vary, scenario_data
from lti_microbots.studies.atlas.grid_runner import run_atlas
from lti_microbots.studies.atlas.pair import (
    _state_matrix_along,
    gap_change_energies,
    reference_input,
)

ROOT = Path(__file__).resolve().parents[1]
BLOOD = ROOT / "analysis" / "scenarios" / "blood.toml"


def _B(c):
    return np.array([[0.0], [0.0], [c.alpha[0]], [c.alpha[1]]])


def _ltv(sc):
    """(8) along the scenario's gap as an LTVSystem (the Gramian needs only f, not x_r)."""
    from lti_microbots.ltv.linearization import ltv_jet_function
    from lti_microbots.ltv.system import LTVSystem

    c, jet = sc.coefficients, ltv_jet_function(sc.coefficients, sc.gap)

    def A(t):
        t = np.asarray(t, float)
        out = jet(np.atleast_1d(t), 0)[0][0]
        return out[0] if t.ndim == 0 else out

    return LTVSystem(A, _B(c), jet=jet)


# ---------------------------------------------------------------------------
# --vary


def test_parse_vary_key_index_range_and_default_n():
    ax = parse_vary("design.radius[1]=0.3e-3:0.5e-3:5")
    assert (ax.table, ax.name, ax.index, ax.n) == ("design", "radius", 1, 5)
    np.testing.assert_allclose(ax.values, np.linspace(0.3e-3, 0.5e-3, 5))
    ax = parse_vary("design.viscosity=1e-3:3e-3")
    assert ax.index is None and ax.n == 10


@pytest.mark.parametrize("text, key, fragment", [
    ("design.radius[1]", "--vary", "KEY=LO:HI"),
    ("radius=1:2", "--vary", "TABLE.NAME"),
    ("design.radius[1]=__import__('os'):2", "design.radius[1]", "must be a number"),
    ("design.radius[1]=1:nan", "design.radius[1]", "must be finite"),
    ("design.radius[1]=1:2:0", "design.radius[1]", ">= 1"),
    ("design.radius[1]=1:2:x", "design.radius[1]", ">= 1"),
    ("design.radius[1]=2:1:3", "design.radius[1]", "LO < HI"),
    ("design.radius[1]=1:2:3:4", "design.radius[1]", "LO:HI:N"),
])
def test_parse_vary_refuses(text, key, fragment):
    with pytest.raises(InputError) as err:
        parse_vary(text)
    assert err.value.key == key and fragment in str(err.value)


@pytest.mark.parametrize("text, fragment", [
    ("design.radius[2]=1e-4:2e-4:2", "index 2 out of range"),
    ("design.radius=1e-4:2e-4:2", "give an index"),
    ("design.viscosity[0]=1e-3:2e-3:2", "drop the index"),
    ("design.colour=1:2:2", "is not a key of the scenario"),
    ("normalized.a[0]=1:2:2", "no [normalized] table"),
    ("design.magnetic_ratio[1]=0.5:1.2:3", "must be in (0, 1]"),
    ("design.radius[0]=-1e-4:1e-4:3", "must be > 0"),
])
def test_axes_refused_with_the_key_and_the_loader_rule(text, fragment):
    data, _ = scenario_data("sim1")
    ax = parse_vary(text)
    with pytest.raises(InputError) as err:
        check_axes(data, [ax])
    assert err.value.key == ax.key and fragment in str(err.value)


def test_axes_nominal_values_and_grid_order():
    data, _ = scenario_data("sim1")
    axes = [parse_vary("design.radius[1]=0.3e-3:0.5e-3:3"),
            parse_vary("design.magnetic_ratio[1]=0.8:1.0:2")]
    assert check_axes(data, axes) == (0.405e-3, 0.97)
    grid = grid_values(axes)
    assert len(grid) == 6 and grid[0] == (0.3e-3, 0.8) and grid[1] == (0.3e-3, 1.0)
    with pytest.raises(InputError, match="varied twice"):
        check_axes(data, [axes[0], axes[0]])


# ---------------------------------------------------------------------------
# the Gramian


def test_expm_batch_ps_equals_scipy():
    """Batches scaled together (as in a Gramian grid): rounding-level agreement."""
    rng = np.random.default_rng(0)
    for scale in (1e-3, 0.2, 3.0, 30.0):
        M = rng.normal(size=(10, 8, 8)) * scale
        got = expm_batch_ps(M)
        for g, m in zip(got, M, strict=True):
            r = scipy.linalg.expm(m)
            assert np.linalg.norm(g - r, 1) <= 1e-12 * np.linalg.norm(r, 1)


def test_magnus_gramian_lti_closed_form():
    """Stable LTI: W(T) = X - e^{AT} X e^{A^T T}, A X + X A^T + B B^T = 0 (stiff drag)."""
    A = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [-30.0, 30.0, -250.0, 0], [20.0, -25.0, 0, -170]])
    B = np.array([[0.0], [0.0], [150.0], [160.0]])
    T = 2.0
    X = scipy.linalg.solve_continuous_lyapunov(A, -B @ B.T)
    E = scipy.linalg.expm(A * T)
    exact = X - E @ X @ E.T
    g = magnus_reachability_gramian(lambda t: np.broadcast_to(A, (np.size(t), 4, 4)), B,
                                    0.0, T, rtol=1e-10)
    assert np.linalg.norm(g.W - exact, 2) <= 1e-9 * np.linalg.norm(exact, 2)
    # the stated floor bounds the true error, so every eigenvalue's (Weyl)
    assert np.linalg.norm(g.W - exact, 2) <= g.floor
    assert np.all(np.abs(g.eigenvalues - np.linalg.eigvalsh(exact)) <= g.floor)


def test_magnus_gramian_time_varying_closed_form():
    """A = [[0, t], [0, 0]], B = [0, 1]: W_r(0, T) = [[2T^5/15, T^3/3], [T^3/3, T]]."""
    T = 1.5

    def A_of(t):
        t = np.asarray(t, float)
        out = np.zeros(t.shape + (2, 2))
        out[..., 0, 1] = t
        return out

    g = magnus_reachability_gramian(A_of, [[0.0], [1.0]], 0.0, T, rtol=1e-10)
    exact = np.array([[2 * T**5 / 15, T**3 / 3], [T**3 / 3, T]])
    np.testing.assert_allclose(g.W, exact, rtol=1e-9)
    assert np.linalg.norm(g.W - exact, 2) <= g.floor <= 1e-10 * np.linalg.norm(exact, 2)


@pytest.mark.parametrize("name", ["sim1", "sim2", BLOOD])
def test_resolved_eigenvalues_agree_with_the_lyapunov_route(name):
    """What gramian_figure calls resolved agrees with LSODA at rtol 1e-12 to 10 %."""
    sc = load_scenario(name)
    c, T = sc.coefficients, sc.simulation.duration
    fig = gramian_figure(_state_matrix_along(c, sc.gap), _B(c), horizon=T, settings=AtlasSettings())
    lyap = controllability_gramian(_ltv(sc), 0.0, T, scaling=MM_SCALING, rtol=1e-12,
                                   ivp_method="LSODA")
    assert fig.resolved[-1]  # the largest one is always resolved
    ok = fig.resolved
    np.testing.assert_allclose(fig.eigenvalues[ok], lyap.eigenvalues[ok], rtol=0.1)
    assert fig.floor > 0 and np.all(fig.eigenvalues[ok] >= 10 * fig.floor)
    if str(name) == "sim2":  # well conditioned: everything resolved, and closely
        assert ok.all() and fig.condition is not None
        np.testing.assert_allclose(fig.eigenvalues, lyap.eigenvalues, rtol=1e-6)
    if str(name) == "sim1":  # condition ~5e14: beyond what either route resolves
        assert not ok[0] and fig.condition is None and fig.min_eigenvalue is None


def test_energies_equal_minimum_energy_input_on_sim2():
    sc = load_scenario("sim2")
    c, T = sc.coefficients, sc.simulation.duration
    fig = gramian_figure(_state_matrix_along(c, sc.gap), _B(c), horizon=T, settings=AtlasSettings())
    e = gap_change_energies(fig)
    sys_ = _ltv(sc)
    d = np.array([0.5e-3, -0.5e-3, 0.0, 0.0])
    full = minimum_energy_input(sys_, 0.0, T, np.zeros(4), d, scaling=MM_SCALING, rtol=1e-12,
                                ivp_method="LSODA")
    assert e["energy_gap_change"] == pytest.approx(full.energy, rel=1e-5)
    # rest free: the optimal target d* = W c / (c^T W c) (mm) costs 1 / (c^T W c)
    cvec = np.array([1.0, -1.0, 0.0, 0.0])
    dstar = fig.W @ cvec / (cvec @ fig.W @ cvec) * 1e-3
    assert dstar[0] - dstar[1] == pytest.approx(1e-3)
    free = minimum_energy_input(sys_, 0.0, T, np.zeros(4), dstar, scaling=MM_SCALING,
                                rtol=1e-12, ivp_method="LSODA")
    assert e["energy_gap_free"] == pytest.approx(free.energy, rel=1e-5)
    assert e["energy_gap_free"] < e["energy_gap_change"]


# ---------------------------------------------------------------------------
# u_r


@pytest.mark.parametrize("name, changes", [
    ("sim1", {}), ("sim2", {}),
    ("sim1", {"radius": [0.36e-3, 0.30e-3], "magnetic_ratio": [0.7, 0.5]}),
])
def test_reference_input_equals_the_planner(name, changes):
    data, _ = scenario_data(name)
    data["design"].update(changes)
    sc = scenario_from_dict(data)
    c, T = sc.coefficients, sc.simulation.duration
    t = np.linspace(0.0, T, 2001)
    ur = reference_input(c, sc.gap, sc.reference.x1, sc.reference.v1, T, t,
                         rtol=AtlasSettings().plan_rtol)
    planned = plan_reference(c, sc.gap, x1_0=sc.reference.x1, v1_0=sc.reference.v1,
                             duration=T).input(t)
    assert np.max(np.abs(ur - planned)) <= 1e-5 * np.max(np.abs(planned))


# ---------------------------------------------------------------------------
# the atlas


def test_atlas_points_reasons_executor_and_json(tmp_path):
    axes = ["design.radius[1]=0.30e-3:0.50e-3:2", "design.magnetic_ratio[1]=0.5:0.97:2"]
    res = run_atlas("sim1", axes)
    pts = res.points
    assert [p["values"] for p in pts] == [list(v) for v in grid_values(
        [parse_vary(a) for a in axes])]
    # (0.30 mm, 0.5) plans fine and its Gramian is resolved; (0.50 mm, 0.5) makes sim1's
    # gap formula 1e-3 (12 - exp(0.01 chi4/chi3 t)) negative; (0.50 mm, 0.97) is unstable
    ok, bad, unstable = pts[0], pts[2], pts[3]
    assert ok["reason"] is None and ok["controllable"] is True
    assert ok["peak_ur"] > 0 and None not in ok["gramian_eigenvalues"]
    assert ok["gramian_condition"] == pytest.approx(
        ok["gramian_eigenvalues"][-1] / ok["gramian_eigenvalues"][0])
    assert unstable["controllable"] is True and unstable["gramian_min_eigenvalue"] is None
    assert unstable["gramian_condition"] is None and unstable["gramian_eigenvalues"][0] is None
    assert unstable["gramian_min_resolved"] == unstable["gramian_eigenvalues"][-1]
    assert bad["reason"].startswith("gap:") and "must be > 0" in bad["reason"]
    assert bad["checked"] is False and bad["C3"] is False and bad["controllable"] is False
    assert bad["C1"] is True and bad["C2"] is True and bad["peak_ur"] is None
    assert all(isinstance(p[k], bool) for p in pts for k in ("C1", "C2", "C3"))
    # any executor, any chunking: the same figures
    with ThreadPoolExecutor(2) as pool:
        other = run_atlas("sim1", axes, executor=pool, chunk_size=1)

    def strip(points):
        return [{k: v for k, v in p.items() if k not in ("seconds", "cpu_seconds", "timing")}
                for p in points]

    assert strip(pts) == strip(other.points)
    d = res.to_dict()
    text = json.dumps(d, allow_nan=False)
    assert d["keys"] == ["design.radius[1]", "design.magnetic_ratio[1]"]
    assert {"values", "C1", "C2", "C3"} <= set(d["points"][0])
    assert json.loads(text)["points"][2]["gramian_eigenvalues"] is None
    paths = write_atlas_files(res, tmp_path)
    assert {p.suffix for p in paths} == {".json", ".png", ".md"}
    md = next(p for p in paths if p.suffix == ".md").read_text()
    assert "| 0.3 | ok | n/c |" in md and "must be > 0" in md


def test_atlas_nominal_point_matches_the_closed_form_verdict():
    from lti_microbots.ltv.controllability import check_conditions

    res = run_atlas("sim2", ["design.radius[1]=0.22e-3:0.22e-3:1"])
    p = res.points[0]
    sc = load_scenario("sim2")
    # the closed form (13) instead of the numeric Silverman-Meadows determinant
    cond = check_conditions(sc.coefficients, sc.gap, np.linspace(0.0, 5.0, 501))
    assert [p[k] for k in ("C1", "C2", "C3")] == [cond.satisfied[k] for k in ("C1", "C2", "C3")]
    assert p["ur_within_limit"] is False  # sim2's reference exceeds u_max near t = 0.12 s
    assert p["peak_ur"] == pytest.approx(0.2043, abs=1e-4)
    assert p["gramian_condition"] == pytest.approx(4.51437767e7 / 5.91003275e2, rel=1e-6)


def test_identical_robots_fail_c2_with_a_reason():
    data, _ = scenario_data("sim2")
    res = run_atlas(copy.deepcopy(data), ["design.radius[1]=0.2e-3:0.2e-3:1",
                                          "design.wall_ratio[1]=0.7252:0.7252:1"])
    p = res.points[0]
    assert p["C2"] is False and p["controllable"] is False
    assert p["reason"] is not None and "identical robots" in p["reason"]


# ---------------------------------------------------------------------------
# command line


def test_cli_atlas_json(capsys):
    assert main(["atlas", "sim2", "--vary", "design.magnetic_ratio[0]=0.73:0.73:1",
                 "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["keys"] == ["design.magnetic_ratio[0]"] and len(d["points"]) == 1
    assert d["points"][0]["C3"] is True


@pytest.mark.parametrize("argv, key", [
    (["--vary", "design.radius[5]=1e-4:2e-4:2"], "design.radius[5]"),
    (["--vary", "design.magnetic_ratio[1]=0.5:1.5:3"], "design.magnetic_ratio[1]"),
    (["--vary", "design.radius[1]=1e-4:2e-4:0"], "design.radius[1]"),
    (["--vary", "design.radius[1]=1e-4"], "design.radius[1]"),
    ([], "--vary"),
    (["--vary", "design.radius[0]=3e-4:3e-4:1", "--vary", "design.radius[1]=4e-4:4e-4:1",
      "--vary", "design.viscosity=0.02:0.02:1"], "--vary"),
])
def test_cli_atlas_bad_input_exits_2_naming_the_key(capsys, argv, key):
    assert main(["atlas", "sim1", *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"error: {key} = " in err


def test_atlas_report_script_at_reduced_size(tmp_path):
    import importlib.util

    spec = importlib.util.spec_from_file_location("atlas_report",
                                                  ROOT / "analysis" / "atlas_report.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = mod.main(["--n", "2", "--workers", "1", "--atlas", "fixed", "--out", str(tmp_path)])
    assert set(out) == {"fixed"} and len(out["fixed"]["result"].points) == 4
    text = (tmp_path / "atlas.md").read_text()
    assert "Cost (measured)" in text and "| gramian |" in text and "## Three robots" in text
    assert {p.suffix for p in out["fixed"]["paths"]} == {".json", ".png", ".md"}


def test_normalized_scenario_key(tmp_path):
    sc = load_scenario("sim1")
    c = sc.coefficients
    text = f"""
name = "norm"
[normalized]
a = {list(c.a)}
alpha = {list(c.alpha)}
e = {list(c.e)}
[gap]
expr = "1e-3*(12 - exp(0.01*chi4/chi3*t))"
[reference]
x1 = 5.54e-3
v1 = -39.0e-3
[controller]
gains = [25.0, 25.0, 25.0, 3.0]
u_max = 0.2
[simulation]
x0 = [8e-3, -7.5e-3, 0.2, 0.2]
duration = 5.0
sample_time = 1e-3
"""
    path = tmp_path / "norm.toml"
    path.write_text(text)
    a1 = c.alpha[1]
    res = run_atlas(str(path), [f"normalized.alpha[1]={a1}:{a1}:1"])
    p = res.points[0]
    # the same coefficients as sim1's design: the same figures as sim1's own point
    ref = run_atlas("sim1", ["design.radius[1]=0.405e-3:0.405e-3:1"]).points[0]
    assert p["controllable"] is True and p["contact"] is None
    assert p["peak_ur"] == pytest.approx(ref["peak_ur"], rel=1e-9)
    assert p["gramian_eigenvalues"][-1] == pytest.approx(ref["gramian_eigenvalues"][-1],
                                                         rel=1e-9)
    with pytest.raises(InputError, match="must be > 0"):
        run_atlas(str(path), ["normalized.alpha[1]=-1:1:3"])


def test_cli_atlas_unwritable_out_exits_2(capsys, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["atlas", "sim2", "--vary", "design.magnetic_ratio[0]=0.73:0.73:1",
                 "--out", str(blocker / "sub")]) == 2
    assert "--out" in capsys.readouterr().err


# ---------------------------------------------------------------------------
# rows of N >= 3 robots (along the probe)

ROW3 = ROOT / "analysis" / "scenarios" / "row3.toml"


@pytest.fixture(scope="module")
def row3_probe():
    from lti_microbots.model.row import input_matrix
    from lti_microbots.studies.atlas.row import row_probe, row_state_matrix

    c = load_scenario(ROW3).row
    plan = row_probe(c)
    fig = gramian_figure(row_state_matrix(plan), input_matrix(c)[:, :1], horizon=plan.duration,
                         settings=AtlasSettings(), rtol=AtlasSettings().row_gramian_rtol)
    return c, plan, fig


def test_row_probe_equals_maneuver_from_input(row3_probe):
    from lti_microbots.planning.maneuver import maneuver_from_input
    from lti_microbots.studies.atlas.row import ROW_PROBE_DURATION, ROW_PROBE_GAP, ROW_PROBE_INPUT

    c, plan, _ = row3_probe
    x0 = np.array([0.0, -ROW_PROBE_GAP, -2 * ROW_PROBE_GAP, 0.0, 0.0, 0.0])
    ref = maneuver_from_input(c, x0, duration=ROW_PROBE_DURATION, u=ROW_PROBE_INPUT)
    t = np.linspace(0.0, ROW_PROBE_DURATION, 37)
    np.testing.assert_array_equal(plan.state(t), ref.state(t))
    assert plan.min_clearance == ref.min_clearance > 0
    np.testing.assert_array_equal(plan.target_gaps, ref.target_gaps)


def test_row_gramian_against_the_lyapunov_route(row3_probe):
    """The N = 3 Gramian equals controllability_gramian on maneuver_ltv within its floor."""
    from lti_microbots.planning.maneuver_linearization import maneuver_ltv
    from lti_microbots.studies.atlas.row import row_gap_change_energies

    c, plan, fig = row3_probe
    ly = controllability_gramian(maneuver_ltv(plan), 0.0, plan.duration,
                                 scaling=np.full(6, 1e-3), rtol=1e-12, ivp_method="DOP853")
    assert fig.W.shape == (6, 6) and fig.floor > 0
    assert np.linalg.norm(fig.W - ly.W, 2) <= fig.floor
    assert fig.resolved.all()  # row3 along the probe: rank 6 resolved
    np.testing.assert_allclose(fig.eigenvalues, ly.eigenvalues, rtol=0.1)
    assert np.all(np.abs(fig.eigenvalues - ly.eigenvalues) <= fig.floor)
    # energies: from the independent W, with every gap +1 mm (d = [1, 0, -1] mm)
    e = row_gap_change_energies(fig, 3)
    d = np.array([1.0, 0.0, -1.0, 0.0, 0.0, 0.0])
    assert e["energy_gap_change"] == pytest.approx(d @ np.linalg.solve(ly.W, d), rel=1e-3)
    C = np.array([[1.0, -1.0, 0, 0, 0, 0], [0, 1.0, -1.0, 0, 0, 0]])
    free = np.ones(2) @ np.linalg.solve(C @ ly.W @ C.T, np.ones(2))
    assert e["energy_gap_free"] == pytest.approx(free, rel=1e-3)
    assert e["energy_gap_free"] < e["energy_gap_change"]


def test_row_energies_reduce_to_the_pair_for_two_robots():
    from lti_microbots.studies.atlas.row import row_gap_change_energies

    sc = load_scenario("sim2")
    c, T = sc.coefficients, sc.simulation.duration
    fig = gramian_figure(_state_matrix_along(c, sc.gap), _B(c), horizon=T, settings=AtlasSettings())
    pair, row = gap_change_energies(fig), row_gap_change_energies(fig, 2)
    assert row["energy_gap_change"] == pytest.approx(pair["energy_gap_change"], rel=1e-9)
    assert row["energy_gap_free"] == pytest.approx(pair["energy_gap_free"], rel=1e-9)


def _row3_data(**design):
    data, _ = scenario_data(str(ROW3))
    data = copy.deepcopy(data)
    data["design"].update(design)
    return data


def test_row_atlas_identical_robots_flagged_uncontrollable():
    data = _row3_data(radius=[0.36e-3] * 3, magnetic_ratio=[0.8] * 3)
    res = run_atlas(data, ["design.radius[2]=0.36e-3:0.36e-3:1"])
    p = res.points[0]
    assert p["n_robots"] == 3 and p["checked"] is True and p["C1"] is True
    assert p["C2"] is False and p["C3"] is False and p["controllable"] is False
    assert p["gramian_rank"] < 6 and p["gramian_min_eigenvalue"] is None
    assert p["gramian_condition"] is None and p["gramian_condition_limit"] > 0
    assert p["energy_gap_change"] is None


def test_row_atlas_json_keys_and_verdicts(tmp_path):
    from lti_microbots.studies.atlas.grid_runner import ROW_EVALUATORS
    from lti_microbots.studies.atlas.row import row_figures

    assert ROW_EVALUATORS.get(3) is row_figures and ROW_EVALUATORS.get(4) is row_figures
    res = run_atlas(str(ROW3), ["design.radius[2]=0.42e-3:0.5e-3:2",
                                "design.magnetic_ratio[2]=0.97:1.0:2"])
    d = json.loads(json.dumps(res.to_dict()))
    assert d["n_robots"] == 3 and d["probe"]["input"] == [0.02, -0.01, 0.016, -0.02, 0.01]
    assert "1e-12" in d["gramian"]["criterion"]
    keys = {"values", "n_robots", "C1", "C2", "C3", "controllable", "checked",
            "gramian_eigenvalues", "gramian_rank", "gramian_min_resolved",
            "gramian_min_eigenvalue", "gramian_condition", "gramian_condition_limit",
            "energy_gap_change", "energy_gap_free", "min_clearance", "contact", "peak_ur",
            "u_max", "ur_within_limit", "min_det_scaled", "critical_gaps", "warnings",
            "reason", "seconds", "timing"}
    for p in d["points"]:
        assert keys <= set(p)
        assert p["min_det_scaled"] is None and p["critical_gaps"] is None
        if p["checked"]:
            assert p["C3"] == (p["gramian_rank"] == 6) == all(
                v is not None for v in p["gramian_eigenvalues"])
            assert p["controllable"] == (p["C1"] and p["C2"] and p["C3"])
    nominal = d["points"][0]  # row3's own design: controllable along the probe
    assert nominal["controllable"] is True and nominal["reason"] is None
    assert nominal["gramian_condition"] is not None and nominal["min_clearance"] > 0
    # the largest radius and ratio of robot 3: the robots collide during the probe
    last = d["points"][-1]
    assert last["contact"] is True and last["reason"].startswith("planning: contact")
    paths = write_atlas_files(res, tmp_path)
    md = next(p for p in paths if p.suffix == ".md").read_text()
    assert "probe" in md and "Resolved Gramian rank (of 6)" in md


def test_cli_atlas_row3(capsys):
    assert main(["atlas", str(ROW3), "--vary", "design.magnetic_ratio[2]=0.97:0.97:1",
                 "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["n_robots"] == 3 and d["points"][0]["C3"] is True


def test_row_atlas_without_interaction_fails_c1_with_rank_n_plus_1():
    """e = 0: the N-1 differences of w_i are invariant, so at most N + 1 directions are reached."""
    data, _ = scenario_data(str(ROW3))
    data = copy.deepcopy(data)
    c = load_scenario(ROW3).row
    del data["design"]
    data["normalized"] = {"a": list(c.a), "alpha": list(c.alpha),
                          "e_matrix": [[0.0] * 3 for _ in range(3)]}
    p = run_atlas(data, [f"normalized.alpha[2]={c.alpha[2]!r}:{c.alpha[2]!r}:1"]).points[0]
    assert p["C1"] is False and p["C2"] is True and p["checked"] is True
    assert p["C3"] is False and p["controllable"] is False and p["gramian_rank"] == 4


def test_atlas_report_script_row3_at_reduced_size(tmp_path):
    import importlib.util

    spec = importlib.util.spec_from_file_location("atlas_report",
                                                  ROOT / "analysis" / "atlas_report.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = mod.main(["--n", "2", "--workers", "1", "--atlas", "row3", "--out", str(tmp_path)])
    res = out["row3"]["result"]
    assert res.n_robots == 3 and len(res.points) == 4
    text = (tmp_path / "atlas_row3.md").read_text()
    assert "Cost (measured)" in text and "| gramian |" in text and "probe" in text
    assert {p.suffix for p in out["row3"]["paths"]} == {".json", ".png", ".md"}


#: The former ``lti_microbots.atlas.__all__`` (before the split into one module per idea).
FORMER_ATLAS_ALL = (
    "GAP_CHANGE MM_SCALING DEFAULT_POINTS_PER_AXIS MAX_POINTS ROW_EVALUATORS AtlasSettings "
    "VaryAxis GramianFigure AtlasChunk AtlasResult scenario_data parse_vary resolve_axis "
    "check_axes grid_values resolved_eigenvalues gramian_figure gap_change_energies "
    "two_robot_figures ROW_PROBE_INPUT ROW_PROBE_GAP ROW_PROBE_DURATION row_probe "
    "row_state_matrix row_gap_change_energies row_figures evaluate_point evaluate_chunk "
    "run_atlas").split()


def test_names_moved_out_of_atlas_still_import_from_it_and_are_listed_once():
    import importlib

    from lti_microbots.studies.atlas import grid_runner as atlas

    homes = [importlib.import_module(f"lti_microbots.{m}")
             for m in ("studies.atlas.figures", "studies.atlas.grid", "studies.atlas.pair",
                       "studies.atlas.row")]
    for name in FORMER_ATLAS_ALL:
        obj = getattr(atlas, name)  # still importable from the former home
        listed = [m.__name__ for m in [atlas, *homes] if name in m.__all__]
        assert len(listed) == 1, (name, listed)  # one documented target (Sphinx -W)
        home = importlib.import_module(listed[0])
        assert getattr(home, name) is obj, name
        if callable(obj) and hasattr(obj, "__module__"):
            assert obj.__module__ == home.__name__, (name, obj.__module__)
    # every new module lists only names it defines, and atlas no longer lists moved ones
    assert set(atlas.__all__) == {"ROW_EVALUATORS", "AtlasChunk", "AtlasResult",
                                  "evaluate_point", "evaluate_chunk", "run_atlas"}


@pytest.mark.parametrize("name", ["studies.atlas.figures", "studies.atlas.grid_runner"])
def test_examples_of_the_split_atlas_modules_run(name):
    import doctest
    import importlib

    module = importlib.import_module(f"lti_microbots.{name}")
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0
