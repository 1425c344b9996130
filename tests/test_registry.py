"""The controller registry: a kind declared once runs everywhere, unknown kinds are refused.

A toy controller (a constant-gain proportional-derivative law on the mean
position, plus the reference's feedforward) is registered here, in this file
only, and runs through ``simulate``, ``compare`` and the Monte Carlo study and
the command line, with no other file touched.
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from lti_microbots.base.errors import InputError
from lti_microbots.cli.entry import main
from lti_microbots.controllers.plan import LoopPlan
from lti_microbots.controllers.registry import (
    ControllerKind,
    OptionSpec,
    get_kind,
    integer_check,
    kind_names,
    number_check,
    register_kind,
    unregister_kind,
)
from lti_microbots.engine.simulation import prepare_loop, simulate
from lti_microbots.studies.comparison import compare
from lti_microbots.studies.montecarlo.study import run_study


def _gain(key, value):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
        raise InputError(key, value, "must be a number > 0", "T/m per m")
    return float(value)


TOY_GAIN = OptionSpec("toy_gain", _gain, default=20.0, doc="toy proportional gain [T/m per m]")


def plan_toy(request) -> LoopPlan:
    """``u = u_r - g (mean position error) - 0.05 g (mean velocity error)``, constant gains."""
    ref, t = request.reference, request.t
    ctl = request.scenario.controller
    g = ctl.option("toy_gain")
    n = ref.state(t[:1]).shape[1] // 2
    row = np.concatenate([np.full(n, -g / n), np.full(n, -0.05 * g / n)])
    return LoopPlan(ref, t, ref.state(t), ref.input(t), np.tile(row, (t.size, 1)),
                    request.sample_time, ctl.u_max, kind="toy")


@pytest.fixture
def toy():
    kind = register_kind(ControllerKind("toy", plan_toy, description="a toy PD law",
                                        options=(TOY_GAIN,), max_robots=None))
    yield kind
    unregister_kind("toy")


def test_the_builtin_kinds_are_registered():
    assert kind_names()[:4] == ("backstepping", "tvlqr", "lqg", "adaptive")
    assert kind_names(n_robots=3) == ("tvlqr", "nmpc")
    assert get_kind("lqg").measures and not get_kind("tvlqr").measures
    assert get_kind("backstepping").required == ("gains",)


def test_an_unknown_kind_lists_the_known_ones():
    with pytest.raises(InputError, match="must be one of backstepping, tvlqr, lqg, adaptive"):
        get_kind("nope")


def test_a_toy_controller_runs_through_simulate(toy, short):
    s = short.with_controller(kind="toy")
    plan = prepare_loop(s)
    assert plan.kind == "toy" and plan.K.shape == (plan.t.size, 4)
    r = simulate(s, plan=plan, noise_std=0.0)
    assert r.completed and r.summary()["verdict"] in ("converged", "not converged")
    # the law is what the toy says: u = u_r + K (x - x_r) at every sample (unsaturated ones)
    free = ~r.saturated
    u = plan.u_ref[: r.t.size] + np.einsum("ki,ki->k", plan.K[: r.t.size], r.x_meas - r.x_ref)
    assert_allclose(r.u_cmd[free], u[free], rtol=1e-12, atol=1e-15)


def test_a_toy_controller_runs_through_compare_and_montecarlo(toy, short):
    rows = compare(short, controllers=("toy", "tvlqr"), sample_times=(1e-3,))
    assert [r.controller for r in rows] == ["toy", "tvlqr"]
    study = run_study(short.with_controller(kind="toy"), 4, 0.01, seed=1, workers=1)
    assert study.controller == "toy" and len(study.outputs["success"]) == 4


def test_a_toy_kind_brings_its_own_key_and_its_check(toy, short_toml, tmp_path):
    path = tmp_path / "toy.toml"
    path.write_text(short_toml.replace("[controller]", '[controller]\nkind = "toy"\n'
                                       "toy_gain = 30.0"))
    from lti_microbots.scenario.load import load_scenario

    s = load_scenario(str(path))
    assert s.controller.option("toy_gain") == 30.0
    path.write_text(short_toml.replace("[controller]", '[controller]\nkind = "toy"\n'
                                       "toy_gain = -1"))
    with pytest.raises(InputError, match="controller.toy_gain = -1 T/m per m: must be"):
        load_scenario(str(path))


def test_the_command_line_runs_a_toy_controller(toy, short_toml, tmp_path, capsys):
    path = tmp_path / "toy.toml"
    path.write_text(short_toml)
    code = main(["simulate", str(path), "--controller", "toy", "--json"])
    assert code in (0, 3)
    assert '"controller": "toy"' in capsys.readouterr().out


def test_an_n_robot_scenario_with_a_two_robot_kind_is_refused(capsys):
    code = main(["simulate", "analysis/scenarios/row3.toml", "--controller", "lqg"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert "--controller = 'lqg'" in err and "N = 3" in err and "tvlqr" in err




@pytest.fixture(scope="module")
def row3_small(tmp_path_factory, row3_small_text):
    path = tmp_path_factory.mktemp("row3") / "row3-small.toml"
    path.write_text(row3_small_text)
    return path


def test_simulate_runs_a_row_of_three_through_the_one_kernel(row3_small, tmp_path, capsys):
    """N = 3 through the command line: the tvlqr kind, the kernel's 2N lanes, N-robot files."""
    import json

    code = main(["simulate", str(row3_small), "--json", "--out", str(tmp_path)])
    summary = json.loads(capsys.readouterr().out)
    assert summary["n_robots"] == 3 and len(summary["final_error"]) == 6
    assert code == (0 if summary["verdict"] == "converged" else 3)
    (csv_path,) = tmp_path.glob("*_simulation.csv")
    header = csv_path.read_text().splitlines()[0].split(",")
    assert header[1:7] == ["p1_m", "p2_m", "p3_m", "v1_m_s", "v2_m_s", "v3_m_s"]
    assert header[7] == "p1_ref_m" and header[-1] == "saturated"
    # the run equals the engine's own N-robot tracking of the same plan
    from lti_microbots.engine.simulation import track_maneuver
    from lti_microbots.scenario.load import load_scenario

    s = load_scenario(str(row3_small))
    plan = prepare_loop(s).reference
    tr = track_maneuver(plan, s.simulation.x0, sample_time=s.simulation.sample_time,
                        position_scale=s.controller.position_scale,
                        velocity_scale=s.controller.velocity_scale)
    assert_allclose(summary["final_position_error"], tr.final_position_error, rtol=1e-9)


def test_compare_runs_a_row_of_three_with_the_kinds_for_n_3(row3_small, capsys):
    import json

    code = main(["compare", str(row3_small), "--sample-time", "0.01", "--json"])
    assert code == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert [r["controller"] for r in rows] == [k for k in kind_names(n_robots=3)
                                               if get_kind(k).in_compare]
    assert all(len(r["tracking_std"]) == 6 for r in rows)
    code = main(["compare", str(row3_small), "--sample-time", "0.01", "--controller", "lqg"])
    err = capsys.readouterr().err
    assert code == 2 and "--controller = 'lqg'" in err and "N = 3" in err


@pytest.mark.parametrize("make, good, bad", [
    (lambda optional: number_check("s", above=0.0, optional=optional), 0.5, -1.0),
    (lambda optional: integer_check(minimum=1, maximum=64, optional=optional), 3, 0),
])
def test_an_optional_check_passes_none_and_checks_the_rest(make, good, bad):
    """Only an optional check returns None for None; both check every other value."""
    for optional in (False, True):
        check = make(optional)
        assert check("controller.k", good) == good
        with pytest.raises(InputError, match=r"controller\.k"):
            check("controller.k", bad)
        with pytest.raises(InputError, match=r"controller\.k"):
            check("controller.k", True)  # a bool is not a number
    assert make(True)("controller.k", None) is None
    with pytest.raises(InputError, match=r"controller\.k = None"):
        make(False)("controller.k", None)


def test_a_study_batches_a_kind_as_its_registration_says(toy):
    """The regions-of-attraction study asks the registry, not a list of names, whether a
    kind's runs share one kernel batch: a new kind with ``batch=False`` runs one at a time."""
    from lti_microbots.studies.attraction import ControllerSetting

    assert ControllerSetting("tvlqr", "tvlqr").batched
    assert ControllerSetting("toy", "toy").batched  # registered with the default
    assert not ControllerSetting("nmpc", "nmpc").batched  # an NLP every step
    assert not ControllerSetting("toy", "toy", "optimal").batched  # a plan per state
    unregister_kind("toy")
    register_kind(ControllerKind("toy", plan_toy, options=(TOY_GAIN,), batch=False))
    assert not ControllerSetting("toy", "toy").batched
    with pytest.raises(InputError, match="controller.kind"):
        ControllerSetting("pid", "pid")


def test_the_builtin_kind_names_of_the_scenario_layer_match_the_registry():
    """``scenario.specs.CONTROLLER_KINDS`` (the scenario layer cannot import the
    registry) names the built-in kinds the registry registers, in its order."""
    from lti_microbots.controllers.registry import BUILTIN_KINDS
    from lti_microbots.scenario.specs import CONTROLLER_KINDS

    assert CONTROLLER_KINDS == tuple(k.name for k in BUILTIN_KINDS)
