"""Regions of attraction (lti_microbots.studies.attraction) on small grids, short horizons."""

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from lti_microbots.base.errors import InputError
from lti_microbots.engine.runs import VECTOR_MIN_RUNS
from lti_microbots.engine.simulation import prepare_loop, simulate
from lti_microbots.model.invariants import pair_invariant
from lti_microbots.scenario.load import load_scenario
from lti_microbots.studies.attraction import (
    DEFAULT_SETTINGS,
    REFUSED,
    ControllerSetting,
    attraction_grid,
    slice_offsets,
)

ROOT = Path(__file__).resolve().parents[1]
T = 0.5  # [s] short horizon
TVLQR = ControllerSetting("tvlqr", "tvlqr")


@pytest.fixture(scope="module")
def sim1():
    return load_scenario("sim1")


@pytest.fixture(scope="module")
def tvlqr_grid(sim1):
    """7 x 7 = 49 runs: at least VECTOR_MIN_RUNS, so the batch takes the vector lanes."""
    return attraction_grid(sim1, TVLQR, slice="position", points=7, duration=T)


def test_slice_offsets_split_the_difference_about_the_mean():
    d = slice_offsets("velocity", 0.1, -0.2)
    assert d.tolist() == [0.0, 0.0, -0.2 + 0.05, -0.2 - 0.05]
    assert d[2] - d[3] == pytest.approx(0.1) and (d[2] + d[3]) / 2 == pytest.approx(-0.2)


@pytest.mark.filterwarnings("ignore::lti_microbots.base.warnings.ConvergenceWarning")
def test_batched_point_equals_simulate_of_that_state(sim1, tvlqr_grid):
    """The batched route (simulate_runs on one plan) against one simulate of its own plan."""
    g = tvlqr_grid
    assert g.points >= VECTOR_MIN_RUNS
    for iy, ix in [(0, 6), (5, 2), (3, 0), (6, 4)]:
        s = (sim1.with_controller(kind="tvlqr").with_reference(start="reference")
             .with_simulation(noise_std=0.0, duration=T, stats_window=None,
                              x0=tuple(g.x0[iy, ix])))
        r = simulate(s, plan=prepare_loop(s))
        assert r.verdict == g.status[iy, ix]
        assert r.final_position_error == pytest.approx(g.final_error[iy, ix], rel=1e-9, abs=1e-12)


def test_reference_start_converges_for_tvlqr(tvlqr_grid):
    g = tvlqr_grid
    assert np.allclose(g.x0[3, 3], g.x_ref0, rtol=0, atol=1e-15)
    assert g.status[3, 3] == "converged" and g.final_error[3, 3] < 1e-6


def test_fractions_are_counts_over_the_grid(tvlqr_grid):
    g = tvlqr_grid
    counts = g.counts()
    assert sum(counts.values()) == g.points == 49
    assert g.converged == (int(np.sum(g.status == "converged")), 49)
    d = json.loads(json.dumps(g.to_dict()))
    assert d["converged"] == counts["converged"] and d["points"] == 49
    assert d["converged_fraction"] == counts["converged"] / 49


def test_invariant_exclusion_holds_for_every_controller(sim1):
    """A point the invariant excludes converges for no controller (2x2 corners, T = 0.5 s)."""
    grids = [attraction_grid(sim1, st, slice="position", points=2, duration=T)
             for st in DEFAULT_SETTINGS]
    excluded = grids[0].excluded
    assert excluded.any()  # the corner (-6 mm, -6 mm): W short of every converged end
    for g in grids:
        assert np.array_equal(g.excluded, excluded)
        assert not np.any(g.status[excluded] == "converged"), g.setting.label
        assert g.excluded_but_converged == 0
    # independently: W(x0) of the excluded corner is below W(x_r(0)) (W only falls)
    c = sim1.coefficients
    iy, ix = np.argwhere(excluded)[0]
    assert pair_invariant(grids[0].x0[iy, ix], c) < pair_invariant(grids[0].x_ref0, c)


def test_refused_point_is_marked_not_failed(sim1):
    """delta(p1 - p2) = -12 mm puts robot 2 ahead: the scenario refuses x0; the grid says so."""
    g = attraction_grid(sim1, TVLQR, slice="position", points=3, box=(12e-3, 1e-3),
                        duration=0.1)
    assert np.all(g.status[:, 0] == REFUSED)
    assert g.counts()[REFUSED] == 3 and all(math.isnan(v) for v in g.final_error[:, 0])
    assert {(iy, ix) for iy, ix, _ in g.notes} == {(0, 0), (1, 0), (2, 0)}
    assert all("x0" in why for _, _, why in g.notes)
    assert not np.any(g.status[:, 1:] == REFUSED)


@pytest.mark.parametrize("kwargs, key, value", [
    ({"points": 1}, "points", 1),
    ({"points": 2.5}, "points", 2.5),
    ({"box": (-1e-3, 1e-3)}, "box[0]", -1e-3),
    ({"box": (1e-3, 0.0)}, "box[1]", 0.0),
    ({"slice": "gap"}, "slice", "gap"),
])
def test_bad_input_names_key_value_and_rule(sim1, kwargs, key, value):
    with pytest.raises(InputError) as info:
        attraction_grid(sim1, TVLQR, duration=T, **kwargs)
    assert info.value.key == key and info.value.value == value and info.value.rule
    assert key in str(info.value)


def test_unknown_controller_is_refused():
    with pytest.raises(InputError) as info:
        ControllerSetting("pid", "pid")
    assert info.value.key == "controller.kind" and info.value.value == "pid"
    assert "must be one of" in info.value.rule
    with pytest.raises(InputError, match="points"):
        ControllerSetting("tvlqr", "tvlqr", points=1)


def test_roa_report_tiny_writes_its_files(tmp_path):
    spec = importlib.util.spec_from_file_location("roa_report", ROOT / "analysis" / "roa_report.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    results = mod.main(["--tiny", "--scenario", "sim1", "--out", str(tmp_path), "--quiet"])
    for name in ("roa.json", "roa.md", "roa_sim1_position.png", "roa_sim1_velocity.png"):
        assert (tmp_path / name).exists(), name
    data = json.loads((tmp_path / "roa.json").read_text())
    assert "roa_report.py --tiny" in data["command"]
    assert len(data["grids"]) == 2 * len(DEFAULT_SETTINGS) == len(results["grids"])
    for g in data["grids"]:
        assert g["points"] == 9 and sum(g["counts"].values()) == 9
        assert g["excluded_but_converged"] == 0
    text = (tmp_path / "roa.md").read_text()
    assert "| tvlqr |" in text and "roa_report.py --tiny" in text
