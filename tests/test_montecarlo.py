"""Tests of the Monte Carlo study (issue 6): batch = single runs, chunking and executors
never change results, statistics of a tiny study, bad input and the command."""

from __future__ import annotations

import json
import math
from concurrent.futures import Executor, Future, ProcessPoolExecutor, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from lti_microbots.base.errors import InputError
from lti_microbots.cli.entry import main
from lti_microbots.engine.simulation import prepare_loop, simulate
from lti_microbots.scenario.load import load_scenario, scenario_from_text
from lti_microbots.studies.montecarlo import study as mc

SIM1_TEXT = (Path(__file__).resolve().parents[1] / "lti_microbots" / "scenarios"
             / "sim1.toml").read_text()
SHORT_TEXT = (SIM1_TEXT.replace("duration = 5.0", "duration = 0.3")
              .replace("stats_window = [3.0, 5.0]", "stats_window = [0.1, 0.3]"))
# settings of a tiny study in which some runs touch and the rest spread widely
STUDY = {"runs": 16, "spread": 0.2, "x0_spread": 0.4, "seed": 1}


@pytest.fixture(scope="module")
def short():
    return scenario_from_text(SHORT_TEXT, "short")


@pytest.fixture(scope="module")
def plan(short):
    return prepare_loop(short)


@pytest.fixture(scope="module")
def study(short, plan):
    return mc.run_study(short, plan=plan, **STUDY)


def normalized_text(scenario) -> str:
    c = scenario.coefficients
    design = SHORT_TEXT[SHORT_TEXT.index("[design]"):SHORT_TEXT.index("[gap]")]
    return SHORT_TEXT.replace(design, f"[normalized]\na = {list(c.a)}\nalpha = "
                                      f"{list(c.alpha)}\ne = {list(c.e)}\n\n")


# --- item 1: the batch gives the numbers of single runs ----------------------------------


def test_batch_equals_single_runs(short, plan, study):
    """Every run of the batched study = simulate() of its true-plant scenario, to 1e-12."""
    out = study.outputs
    assert 0 < study.n_contact < study.runs  # both kinds of run are compared
    for i in range(study.runs):
        true = mc.run_scenario(short, study.inputs, i, spread=STUDY["spread"], seed=1)
        assert true.simulation.seed == study.inputs.noise_seed[i]
        assert_allclose(true.plant_coefficients.a, study.inputs.a[i], rtol=0)
        one = simulate(true, plan=plan)  # the single-run API (scalar engine)
        # the same arithmetic on float and array lanes: rounding only, of a few eps per
        # period (test_kernel.assert_lanes_agree); 1e-12 of these run-level sizes is room
        assert bool(out["completed"][i]) == one.completed
        assert out["alive_until"][i] == one.t.size
        assert_allclose(out["final_error"][i], one.error[-1], rtol=1e-12, atol=1e-15)
        assert_allclose(out["tracking_std"][i], one.tracking_std, rtol=1e-12, atol=1e-15)
        assert out["saturation_fraction"][i] == one.saturation_fraction
        assert_allclose(out["max_abs_u"][i], np.max(np.abs(one.u)), rtol=1e-12)
        if not one.completed:
            assert_allclose(out["contact_time"][i], one.contact_time, rtol=1e-12)
            assert one.contact_gap == pytest.approx(true.plant_coefficients.contact_distance)
        else:
            assert np.isnan(out["contact_time"][i])


def test_worst_run_replays_from_its_toml(short, plan, study, tmp_path):
    worst = study.worst[0]
    assert not worst.completed  # contact runs come first
    path = tmp_path / "worst.toml"
    path.write_text(worst.scenario_toml)
    replay = mc.replay_run(short, str(path), plan=plan)
    assert not replay.completed
    assert_allclose(replay.contact_time, worst.contact_time, rtol=1e-12)
    assert_allclose(replay.error[-1], worst.final_error, rtol=1e-12, atol=1e-15)
    again = mc.replay_run(short, worst, plan=plan)  # the record itself
    assert_allclose(again.error[-1], worst.final_error, rtol=1e-12, atol=1e-15)
    # the file alone replays it: nominal model for the controller, [truth] for the plant
    alone = simulate(load_scenario(path))
    assert_allclose(alone.error[-1], worst.final_error, rtol=1e-12, atol=1e-15)
    assert load_scenario(path).coefficients == short.coefficients


def test_noise_is_the_single_run_noise(short, plan):
    """The worker's noise for run i is measurement_noise(std, N+1, seed_i) = simulate's."""
    inputs = mc.draw_runs(short, 3, 0.1, seed=5)
    for i in range(3):
        true = mc.run_scenario(short, inputs, i, spread=0.1, seed=5)
        res = simulate(true, plan=plan)
        noise = res.x_meas - res.x
        rng = np.random.default_rng(int(inputs.noise_seed[i]))
        expected = rng.standard_normal((plan.t.size, 4)) * np.asarray(short.simulation.noise_std)
        assert_allclose(noise, expected[: res.t.size], atol=1e-15)


# --- item 3: chunking and executors never change results ---------------------------------


def test_draws_depend_on_seed_and_index_only(short):
    whole = mc.draw_runs(short, 7, 0.1, x0_spread=0.05, seed=3)
    head = mc.draw_runs(short, 3, 0.1, x0_spread=0.05, seed=3)
    tail = mc.draw_runs(short, 4, 0.1, x0_spread=0.05, seed=3, start=3)
    for key in ("noise_seed", "x0", "a", "alpha", "e", "contact_distance"):
        joined = np.concatenate([getattr(head, key), getattr(tail, key)])
        assert np.array_equal(getattr(whole, key), joined), key
    other = mc.draw_runs(short, 7, 0.1, x0_spread=0.05, seed=4)
    assert not np.array_equal(whole.a, other.a)
    assert len(set(whole.noise_seed.tolist())) == 7
    # x0 dispersion does not move the parameter draws
    still = mc.draw_runs(short, 7, 0.1, seed=3)
    assert np.array_equal(still.a, whole.a) and np.array_equal(still.noise_seed,
                                                                whole.noise_seed)


@pytest.mark.parametrize("chunk", [1, 3, 4])
def test_chunking_never_changes_results(short, plan, study, chunk):
    again = mc.run_study(short, plan=plan, chunk_size=chunk, **STUDY)
    assert again.chunk_size == chunk
    assert again.equals(study)
    assert [w.index for w in again.worst] == [w.index for w in study.worst]


def test_any_executor_gives_the_local_results(short, plan, study):
    with ThreadPoolExecutor(max_workers=3) as pool:
        threaded = mc.run_study(short, plan=plan, executor=pool, chunk_size=2, **STUDY)
    assert threaded.equals(study)
    with ProcessPoolExecutor(max_workers=2) as pool:  # tasks pickled to other processes
        pooled = mc.run_study(short, plan=plan, executor=pool, chunk_size=4, **STUDY)
    assert pooled.equals(study)
    own = mc.run_study(short, plan=plan, workers=2, **STUDY)  # the default process pool
    assert own.equals(study) and own.workers == 2


@pytest.mark.slow
def test_dask_distributed_gives_the_local_results(short, plan, study):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        remote = mc.run_study(short, plan=plan, executor=client.get_executor(), chunk_size=3,
                              **STUDY)
    assert remote.equals(study)
    assert remote.summary(timing=False) == study.summary(timing=False)


class _FailingExecutor(Executor):
    """Runs chunks inline; the chunk starting at ``bad`` raises as a worker would."""

    def __init__(self, bad):
        self.bad = bad

    def submit(self, fn, task, *args, **kwargs):
        fut = Future()
        if task.start == self.bad:
            fut.set_exception(MemoryError("worker ran out of memory"))
        else:
            fut.set_result(fn(task, *args, **kwargs))
        return fut


def test_a_failing_chunk_gives_a_clear_message(short, plan):
    with pytest.raises(mc.MonteCarloError, match=r"chunk of runs 3 to 5 failed in a worker: "
                                                 r"MemoryError: worker ran out of memory"):
        mc.run_study(short, 8, 0.1, plan=plan, executor=_FailingExecutor(3), chunk_size=3)


# --- the study's statistics on a tiny case ------------------------------------------------


def test_statistics_of_a_tiny_study(short, plan, study):
    out = study.outputs
    done = out["completed"]
    fpe = np.max(np.abs(out["final_error"][:, :2]), axis=1)
    # recompute the headline numbers from the single runs with a bound that splits them
    bound = float(np.median(fpe[done]))
    tiny = mc.run_study(short, plan=plan, position_bound=bound, **STUDY)
    singles = [simulate(mc.run_scenario(short, tiny.inputs, i, spread=0.2, seed=1), plan=plan)
               for i in range(tiny.runs)]
    ok = [r.completed and max(abs(r.error[-1][0]), abs(r.error[-1][1])) <= bound
          for r in singles]
    assert tiny.n_success == sum(ok) and 0 < tiny.n_success < tiny.runs
    assert tiny.success_rate == sum(ok) / tiny.runs
    assert tiny.n_contact == sum(not r.completed for r in singles) == study.n_contact
    assert tiny.n_completed + tiny.n_contact == tiny.runs
    std = np.array([r.tracking_std for r in singles if r.completed])
    assert tiny.tracking_std.count == len(std)
    assert_allclose(tiny.tracking_std.median, np.median(std, axis=0), rtol=1e-12)
    assert_allclose(tiny.tracking_std.p5, np.percentile(std, 5, axis=0), rtol=1e-12)
    assert_allclose(tiny.tracking_std.p95, np.percentile(std, 95, axis=0), rtol=1e-12)
    sat = np.array([r.saturation_fraction for r in singles])
    assert tiny.saturation["mean"] == pytest.approx(sat.mean(), rel=1e-12)
    assert tiny.saturation["max"] == pytest.approx(sat.max(), rel=1e-12)
    assert tiny.saturation["p5"] <= tiny.saturation["median"] <= tiny.saturation["p95"]
    # Wilson interval brackets the rate; success_rate_at agrees with the rule
    lo, hi = tiny.success_interval
    assert 0 <= lo < tiny.success_rate < hi <= 1
    assert tiny.success_rate_at(bound) == tiny.success_rate
    assert tiny.success_rate_at(1e3) == tiny.n_completed / tiny.runs
    assert tiny.success_rate_at(1e-12) == 0.0
    # worst runs: contact first (earliest first), then the largest final errors
    worst = tiny.worst
    assert len(worst) == 5
    n_c = tiny.n_contact
    assert all(not w.completed for w in worst[:n_c]) and all(w.completed for w in worst[n_c:])
    times = [w.contact_time for w in worst[:n_c]]
    assert times == sorted(times)
    errs = [w.final_position_error for w in worst[n_c:]]
    assert errs == sorted(errs, reverse=True)
    assert errs[0] == pytest.approx(np.max(fpe[done]), rel=1e-15)
    # the JSON summary is JSON (no NaN) and self-consistent
    obj = json.loads(json.dumps(tiny.summary(), allow_nan=False))
    assert obj["n_success"] == tiny.n_success and len(obj["worst_runs"]) == 5
    assert obj["worst_runs"][0]["completed"] is False


def test_wilson_interval_known_values():
    lo, hi = mc._wilson(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = mc._wilson(5, 10)
    assert (lo, hi) == (pytest.approx(0.2366, abs=1e-4), pytest.approx(0.7634, abs=1e-4))


def test_spread_zero_is_the_nominal_plant(short, plan):
    res = mc.run_study(short, 3, 0.0, plan=plan)
    c = short.coefficients
    assert np.all(res.inputs.a == np.asarray(c.a)) and np.all(res.inputs.e == np.asarray(c.e))
    one = simulate(short.with_simulation(seed=int(res.inputs.noise_seed[0])), plan=plan)
    assert_allclose(res.outputs["final_error"][0], one.error[-1], rtol=1e-12, atol=1e-15)


def test_distribution_mean_one_relative_std_s(short):
    s = 0.2
    inputs = mc.draw_runs(short, 3000, s, seed=11)
    rob = short.design.robots
    factor = inputs.design["radius"] / np.array([r.radius for r in rob])
    assert np.all(factor > 0)
    assert_allclose(factor.mean(axis=0), 1.0, atol=4 * s / math.sqrt(3000))
    assert_allclose(factor.std(axis=0), s, rtol=0.08)
    tau = inputs.design["magnetic_ratio"]
    assert np.all((tau > 0) & (tau <= 1)) and np.any(tau == 1.0)  # clipped at 1
    # coefficients re-derived from the physics: a ~ eta / (beta r^2)
    d = inputs.design
    ratio = (inputs.a * d["wall_ratio"] * d["radius"] ** 2) / d["viscosity"][:, None]
    assert_allclose(ratio, np.broadcast_to(ratio[0], ratio.shape), rtol=1e-12)
    assert_allclose(inputs.contact_distance, d["radius"].sum(axis=1), rtol=1e-15)


def test_normalized_scenario_perturbs_a_alpha_e(plan):
    norm = scenario_from_text(normalized_text(load_scenario("sim1")), "norm")
    res = mc.run_study(norm, 4, 0.1, seed=2, plan=plan)
    assert res.inputs.design is None and np.all(res.inputs.contact_distance == 0)
    assert "a, alpha, e" in res.distribution
    assert not np.any(res.inputs.a == np.asarray(norm.coefficients.a))
    true = mc.run_scenario(norm, res.inputs, 2, spread=0.1, seed=2)
    assert true.design is None
    one = simulate(true, plan=plan)
    assert_allclose(res.outputs["final_error"][2], one.error[-1], rtol=1e-12, atol=1e-15)


def test_runs_drawn_in_contact_are_failures(short, plan):
    res = mc.run_study(short, 12, 0.05, x0_spread=3.0, seed=0, plan=plan)
    start_gap = res.inputs.x0[:, 0] - res.inputs.x0[:, 1]
    bad = start_gap <= res.inputs.contact_distance
    assert bad.any() and not bad.all()
    assert np.all(res.outputs["contact_time"][bad] == 0.0)
    assert not np.any(res.outputs["completed"][bad])
    assert res.n_contact >= bad.sum()


def test_progress_callback_counts_every_run(short, plan):
    seen = []
    mc.run_study(short, 7, 0.1, plan=plan, chunk_size=3, progress=seen.append)
    assert seen == [3, 3, 1]


# --- bad input ----------------------------------------------------------------------------


@pytest.mark.parametrize("kw, fragment", [
    ({"spread": 1.2}, "spread = 1.2: must be in [0, 1)"),
    ({"spread": -0.1}, "spread = -0.1"),
    ({"spread": float("nan")}, "spread = nan"),
    ({"runs": 0}, "runs = 0: must be an integer >= 1"),
    ({"x0_spread": -1.0}, "x0_spread = -1"),
    ({"seed": -3}, "seed = -3"),
    ({"chunk_size": 0}, "chunk_size = 0"),
    ({"workers": 0}, "workers = 0"),
    ({"position_bound": 0.0}, "position_bound = 0"),
])
def test_bad_study_settings(short, plan, kw, fragment):
    args = {"runs": 2, "spread": 0.1} | kw
    with pytest.raises(InputError) as info:
        mc.run_study(short, plan=plan, **args)
    assert fragment in str(info.value)


def run_main(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize("argv, fragment", [
    (["--spread", "1.2"], "spread = 1.2: must be in [0, 1)"),
    (["--spread", "1"], "spread = 1: must be in [0, 1)"),
    (["--spread", "-0.1"], "--spread"),
    (["--controller", "pid"], "--controller"),
    (["--runs", "0"], "--runs"),
    (["--runs", "-5"], "--runs"),
])
def test_command_bad_input(capsys, argv, fragment):
    code, out, err = run_main(capsys, "montecarlo", "sim1", *argv)
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and "Traceback" not in err
    assert fragment in err


@pytest.fixture(scope="module")
def short_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("mc") / "short.toml"
    path.write_text(SHORT_TEXT)
    return path


def test_command_json_and_out(capsys, short_file, tmp_path):
    out_dir = tmp_path / "mc"
    code, out, err = run_main(capsys, "montecarlo", str(short_file), "--runs", "4",
                              "--spread", "0.05", "--seed", "2", "--json", "--out",
                              str(out_dir))
    assert code == 0 and err == ""  # no progress bar with --json (nor off a terminal)
    lines = out.splitlines()
    assert len(lines) == 1
    obj = json.loads(lines[0])
    for key in ("success_rate", "success_interval95", "success_rule", "distribution",
                "tracking_std", "saturation_fraction", "worst_runs", "n_contact"):
        assert key in obj, key
    assert obj["runs"] == 4 and obj["spread"] == 0.05 and obj["seed"] == 2
    assert set(obj["tracking_std"]) >= {"median", "p5", "p95"}
    files = {p.name for p in out_dir.iterdir()}
    for name in ("sim1_s0.05_k2_montecarlo.md", "sim1_s0.05_k2_montecarlo.json",
                 "sim1_s0.05_k2_runs.csv", "sim1_s0.05_k2_hist.png",
                 "sim1_success_vs_spread.png"):
        assert name in files, files
    tomls = sorted(out_dir.glob("*.toml"))
    assert tomls
    saved = json.loads((out_dir / "sim1_s0.05_k2_montecarlo.json").read_text())
    assert saved["success_rate"] == obj["success_rate"]
    # the API gives the same study
    api = mc.run_study(load_scenario(str(short_file)), 4, 0.05, seed=2)
    assert api.summary(timing=False) == {k: v for k, v in obj.items()
                                         if k not in ("elapsed_s", "workers", "chunk_size")}
    # a saved worst run replays to its recorded numbers
    first = obj["worst_runs"][0]
    rep = mc.replay_run(str(short_file), (out_dir / f"sim1_s0.05_k2_run{first['index']}.toml"))
    assert_allclose(rep.error[-1], first["final_error"], rtol=1e-12, atol=1e-15)
    md = (out_dir / "sim1_s0.05_k2_montecarlo.md").read_text()
    assert "Success rate" in md and "```toml" in md


def test_command_human_text(capsys, short_file):
    code, out, err = run_main(capsys, "montecarlo", str(short_file), "--runs", "3",
                              "--spread", "0.1")
    assert code == 0 and err == ""
    assert "success rate:" in out and "worst runs:" in out and "tracking std" in out


def test_density_follows_drawn_tau_when_design_omits_it(tmp_path):
    """Issue 12: a [design] without density re-derives it from each drawn magnetic ratio."""
    from importlib import resources

    from lti_microbots.model.parameters import Design, default_density

    text = resources.files("lti_microbots").joinpath("scenarios/sim1.toml").read_text()
    lines = text.splitlines()
    omitted = "\n".join(ln for ln in lines if not ln.startswith("density"))
    assert omitted != text
    path = tmp_path / "nodensity.toml"
    path.write_text(omitted)
    s = load_scenario(path)
    assert mc.density_follows_tau(s) and not mc.density_follows_tau(load_scenario("sim1"))
    inputs = mc.draw_runs(s, 6, 0.1, seed=4)
    tau, rho = inputs.design["magnetic_ratio"], inputs.design["density"]
    assert not np.allclose(tau, tau[0])  # tau was drawn
    assert_allclose(rho, 7500.0 * tau + 1500.0 * (1.0 - tau), rtol=1e-14)
    for j in range(len(inputs)):  # independent route: a design with that density given
        d = Design.from_lists(inputs.design["radius"][j].tolist(), tau[j].tolist(),
                              inputs.design["wall_ratio"][j].tolist(),
                              [default_density(t) for t in tau[j]], s.design.magnetization,
                              float(inputs.design["viscosity"][j]))
        c = d.coefficients()
        assert_allclose(inputs.a[j], c.a, rtol=1e-14)
        assert_allclose(inputs.alpha[j], c.alpha, rtol=1e-14)
        assert_allclose(inputs.e[j], c.e, rtol=1e-14)
    # sim1 gives density: it stays at the scenario's values whatever tau is drawn
    fixed = mc.draw_runs(load_scenario("sim1"), 6, 0.1, seed=4)
    assert_allclose(fixed.design["density"], [[5700.0, 7320.0]] * 6, rtol=0)
    assert not np.allclose(fixed.a, inputs.a)
