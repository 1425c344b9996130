"""Tests of the Monte Carlo study (issue 6): batch = single runs, chunking and executors
never change results, statistics of a tiny study, bad input and the command."""

from __future__ import annotations

import json
import math
import tomllib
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
        # the same basic operations in the same order on every path (float lanes, array
        # lanes, the compiled loop): bit for bit
        assert bool(out["completed"][i]) == one.completed
        assert out["alive_until"][i] == one.t.size
        assert_allclose(out["final_error"][i], one.error[-1], rtol=0, atol=0)
        assert_allclose(out["tracking_std"][i], one.tracking_std, rtol=0, atol=0)
        assert out["saturation_fraction"][i] == one.saturation_fraction
        assert_allclose(out["max_abs_u"][i], np.max(np.abs(one.u)), rtol=0, atol=0)
        if not one.completed:
            assert_allclose(out["contact_time"][i], one.contact_time, rtol=0, atol=0)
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


# --- N robots: a row of three (docs/nrobots.md, "Monte Carlo") ---------------------------

#: A 4-piece 0.4 s three-robot maneuver (plans in a few seconds), with measurement noise;
#: its densities are given (the default rule's values), so a file and a text draw alike.
ROW_TEXT = """
name = "row3-mc"
[design]
radius = [0.30e-3, 0.36e-3, 0.42e-3]
magnetic_ratio = [0.6, 0.8, 0.97]
magnetization = 1.23e6
density = [5100.0, 6300.0, 7320.0]
wall_ratio = [0.5, 0.5, 0.5]
viscosity = 0.0211
[maneuver]
positions = [0.0, -15e-3, -30e-3]
gap_change = 0.4e-3
duration = 0.4
intervals = 4
[controller]
kind = "tvlqr"
u_max = 0.5
position_scale = 1e-4
[simulation]
x0 = [0.0, -15e-3, -30e-3, 0.02, 0.02, 0.02]
duration = 0.4
sample_time = 1e-2
noise_std = [1e-5, 1e-5, 1e-5, 1e-4, 1e-4, 1e-4]
seed = 4
"""
#: Settings of a row study in which some runs touch and the others end at various errors.
ROW_STUDY = {"runs": 10, "spread": 0.15, "x0_spread": 0.05, "seed": 0}


@pytest.fixture(scope="module")
def row():
    return scenario_from_text(ROW_TEXT, "row")


@pytest.fixture(scope="module")
def row_plan(row):
    return prepare_loop(row)


@pytest.fixture(scope="module")
def row_study(row, row_plan):
    return mc.run_study(row, plan=row_plan, **ROW_STUDY)


@pytest.fixture(scope="module")
def row_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("mcrow") / "row3-mc.toml"
    path.write_text(ROW_TEXT)
    return path


def _lognormal_factors(z, spread):
    """The documented rule m = exp(sigma z - sigma^2 / 2), sigma^2 = ln(1 + S^2)."""
    sigma = math.sqrt(math.log(1.0 + spread**2))
    return np.exp(sigma * z - sigma**2 / 2)


def test_row_draws_follow_the_documented_rule(row):
    """Run i of a row [design]: 3N + 1 standard normals from SeedSequence(K, spawn_key=(i,))'s
    first child -> r_1..r_N, tau_1..tau_N (clipped to 1), beta_1..beta_N, eta; then 2N for x0;
    the second child gives the noise seed. Reconstructed here from numpy alone."""
    n, spread, x0_spread, seed = 3, 0.1, 0.05, 9
    inputs = mc.draw_runs(row, 5, spread, x0_spread=x0_spread, seed=seed)
    rob = row.row_design.robots
    nominal = np.array([[r.radius for r in rob], [r.magnetic_ratio for r in rob],
                        [r.wall_ratio for r in rob]])
    for i in range(5):
        par, noise = np.random.SeedSequence(seed, spawn_key=(i,)).spawn(2)
        rng = np.random.default_rng(par)
        m = _lognormal_factors(rng.standard_normal(3 * n + 1), spread)
        z_x0 = rng.standard_normal(2 * n)
        d = inputs.design
        assert_allclose(d["radius"][i], nominal[0] * m[:n], rtol=1e-15)
        assert_allclose(d["magnetic_ratio"][i], np.minimum(nominal[1] * m[n:2 * n], 1.0),
                        rtol=1e-15)
        assert_allclose(d["wall_ratio"][i], nominal[2] * m[2 * n:3 * n], rtol=1e-15)
        assert_allclose(d["viscosity"][i], row.row_design.viscosity * m[3 * n], rtol=1e-15)
        assert_allclose(inputs.x0[i], np.asarray(row.simulation.x0) * (1 + x0_spread * z_x0),
                        rtol=1e-15)
        assert inputs.noise_seed[i] == int(noise.generate_state(1, np.uint64)[0] >> np.uint64(1))
    assert inputs.x0.shape == (5, 6) and inputs.e.shape == (5, 3, 3)
    assert inputs.contact_distance.shape == (5, 2)
    assert_allclose(inputs.design["density"], [[5100.0, 6300.0, 7320.0]] * 5, rtol=0)


def test_row_draws_re_derive_the_coefficients_as_a_design_table(tmp_path):
    """The drawn row's a, alpha, e_ij and contact distances are those of the [design] table
    of the drawn values (the loader's route); without density in the file, the densities
    follow each drawn tau."""
    from lti_microbots.model.parameters import default_density

    text = "\n".join(ln for ln in ROW_TEXT.splitlines() if not ln.startswith("density"))
    path = tmp_path / "nodensity.toml"
    path.write_text(text)
    s = load_scenario(path)
    assert mc.density_follows_tau(s) and not mc.density_follows_tau(load_scenario(
        _written(tmp_path / "given.toml", ROW_TEXT)))
    inputs = mc.draw_runs(s, 4, 0.2, seed=1)
    d = inputs.design
    assert not np.any(d["magnetic_ratio"] == [r.magnetic_ratio for r in s.row_design.robots])
    assert_allclose(d["density"], [[default_density(t) for t in row] for row in
                                   d["magnetic_ratio"]], rtol=0)
    header = text[text.index("[design]"):text.index("[maneuver]")]
    for j in range(4):
        table = ("[design]\n" + f"radius = {d['radius'][j].tolist()}\n"
                 f"magnetic_ratio = {d['magnetic_ratio'][j].tolist()}\n"
                 f"wall_ratio = {d['wall_ratio'][j].tolist()}\n"
                 f"viscosity = {float(d['viscosity'][j])!r}\nmagnetization = 1.23e6\n\n")
        drawn = scenario_from_text(text.replace(header, table), "drawn").row
        assert inputs.a[j].tolist() == list(drawn.a)
        assert inputs.alpha[j].tolist() == list(drawn.alpha)
        assert inputs.e[j].tolist() == [list(r) for r in drawn.e_matrix]
        assert inputs.contact_distance[j].tolist() == list(drawn.contact_distances)
        assert_allclose(drawn.contact_distances, d["radius"][j][:-1] + d["radius"][j][1:],
                        rtol=1e-15)
    # a ~ eta / (beta rho r^2), the drag (1), for every robot of every run
    ratio = inputs.a * d["wall_ratio"] * d["density"] * d["radius"] ** 2 / d["viscosity"][:, None]
    assert_allclose(ratio, 4.5, rtol=1e-12)


def _written(path, text):
    path.write_text(text)
    return path


def test_row_draws_mean_one_relative_std_s(row):
    s, runs = 0.2, 2000
    inputs = mc.draw_runs(row, runs, s, seed=11)
    rob = row.row_design.robots
    factors = np.hstack([inputs.design["radius"] / [r.radius for r in rob],
                         inputs.design["wall_ratio"] / [r.wall_ratio for r in rob],
                         inputs.design["viscosity"][:, None] / row.row_design.viscosity])
    assert np.all(factors > 0)
    assert_allclose(factors.mean(axis=0), 1.0, atol=4 * s / math.sqrt(runs))
    assert_allclose(factors.std(axis=0), s, rtol=0.1)
    # the factors are independent: no two columns correlate beyond sampling noise
    corr = np.corrcoef(factors.T) - np.eye(factors.shape[1])
    assert np.max(np.abs(corr)) < 4 / math.sqrt(runs)


def test_normalized_row_draws_perturb_a_alpha_and_each_e_ij():
    text = ROW_TEXT.replace(ROW_TEXT[ROW_TEXT.index("[design]"):ROW_TEXT.index("[maneuver]")],
                            "[normalized]\na = [300.0, 250.0, 200.0]\nalpha = [140.0, 150.0, "
                            "160.0]\ne_matrix = [[0.0, 1e-8, 1e-9], [2e-8, 0.0, 3e-8], [4e-9, "
                            "5e-8, 0.0]]\n")
    s = scenario_from_text(text, "rownorm")
    inputs = mc.draw_runs(s, 3, 0.1, seed=2)
    a, alpha, e = s.row.arrays()
    off = ~np.eye(3, dtype=bool)
    for i in range(3):
        rng = np.random.default_rng(np.random.SeedSequence(2, spawn_key=(i,)).spawn(2)[0])
        m = _lognormal_factors(rng.standard_normal(6 + 6), 0.1)
        assert_allclose(inputs.a[i], a * m[:3], rtol=1e-15)
        assert_allclose(inputs.alpha[i], alpha * m[3:6], rtol=1e-15)
        assert_allclose(inputs.e[i][off], e[off] * m[6:], rtol=1e-15)  # row-major e_12, e_13..
        assert np.all(np.diag(inputs.e[i]) == 0.0)
    assert inputs.design is None and np.all(inputs.contact_distance == 0.0)
    assert inputs.contact_distance.shape == (3, 2)
    obj = mc.assemble_study(s, inputs, {
        "completed": np.ones(3, bool), "contact_time": np.full(3, np.nan),
        "final_error": np.zeros((3, 6)), "tracking_std": np.zeros((3, 6)),
        "saturation_fraction": np.zeros(3), "max_abs_u": np.zeros(3),
        "success": np.ones(3, bool)}, runs=3, spread=0.1, x0_spread=0.0, seed=2,
        position_bound=1e-3, worst=1, elapsed=0.0, workers=1, chunk_size=3, sample_time=0.01,
        duration=0.4, notes=())
    assert "e_ij (per ordered pair)" in obj.distribution
    doc = tomllib.loads(obj.worst[0].scenario_toml)
    assert doc["truth"]["e_matrix"] == inputs.e[obj.worst[0].index].tolist()


def test_a_row_study_is_simulate_of_each_replayed_run(row, row_plan, row_study):
    """Every run of the batched row study = simulate() of its true-plant scenario, bit for
    bit (the one kernel on its float lanes there, its array lanes in the study)."""
    from lti_microbots.model.row import RowCoefficients

    out, inp = row_study.outputs, row_study.inputs
    assert 0 < row_study.n_contact < row_study.runs  # both kinds of run are compared
    assert out["final_error"].shape == (10, 6) and out["tracking_std"].shape == (10, 6)
    bound = row_study.position_bound
    ok = []
    for i in range(row_study.runs):
        true = mc.run_scenario(row, inp, i, spread=0.15)
        assert true.plant_coefficients == RowCoefficients(
            tuple(inp.a[i].tolist()), tuple(inp.alpha[i].tolist()),
            tuple(map(tuple, inp.e[i].tolist())), tuple(inp.contact_distance[i].tolist()))
        assert true.row == row.row  # the controller keeps the nominal row
        assert true.simulation.seed == inp.noise_seed[i]
        one = simulate(true, plan=row_plan)
        assert bool(out["completed"][i]) == one.completed
        assert out["alive_until"][i] == one.t.size
        # the study's vector lanes against one scalar run: the same arithmetic in another
        # order (equal bits on numpy 2.4; numpy 1.26's ufuncs round an ulp apart)
        assert_allclose(out["final_error"][i], one.error[-1], rtol=1e-9, atol=1e-15)
        assert_allclose(out["tracking_std"][i], one.tracking_std, rtol=1e-9, atol=1e-15)
        assert out["saturation_fraction"][i] == one.saturation_fraction
        assert out["max_abs_u"][i] == pytest.approx(np.max(np.abs(one.u)), rel=1e-12)
        if one.completed:
            assert np.isnan(out["contact_time"][i])
        else:
            assert out["contact_time"][i] == pytest.approx(one.contact_time, rel=1e-9)
        ok.append(one.completed and np.max(np.abs(one.error[-1][:3])) <= bound)
    assert row_study.n_success == sum(ok) and row_study.success_rate == sum(ok) / 10
    assert out["success"].tolist() == ok
    for w in row_study.worst:
        assert w.final_position_error == np.max(np.abs(out["final_error"][w.index, :3]))
    # chunking never changes a row study either
    assert mc.run_study(row, plan=row_plan, chunk_size=3, **ROW_STUDY).equals(row_study)


def test_a_row_replay_file_reproduces_its_run_bit_for_bit(row, row_plan, row_study, tmp_path):
    out = row_study.outputs
    completed = [w for w in row_study.worst if w.completed]
    touched = [w for w in row_study.worst if not w.completed]
    assert completed and touched
    for w in (touched[0], completed[0]):
        doc = tomllib.loads(w.scenario_toml)
        assert doc["truth"] == {"a": w.coefficients["a"], "alpha": w.coefficients["alpha"],
                                "e_matrix": row_study.inputs.e[w.index].tolist(),
                                "contact_distances":
                                    row_study.inputs.contact_distance[w.index].tolist()}
        back = scenario_from_text(w.scenario_toml, "replay")
        assert back.row == row.row and back.maneuver == row.maneuver
        assert back.controller == row.controller
        path = tmp_path / f"run{w.index}.toml"
        path.write_text(w.scenario_toml)
        rep = mc.replay_run(row, str(path), plan=row_plan)
        assert_allclose(rep.error[-1], out["final_error"][w.index], rtol=1e-9, atol=1e-15)
        assert rep.completed == w.completed
        assert_allclose(rep.error[-1], w.final_error, rtol=1e-9, atol=1e-15)
    # the file alone: the nominal row's maneuver planned again, the [truth] plant integrated
    alone = simulate(load_scenario(path))
    assert_allclose(alone.error[-1], out["final_error"][completed[0].index], rtol=1e-9,
                    atol=1e-15)
    assert_allclose(alone.tracking_std, out["tracking_std"][completed[0].index], rtol=1e-9,
                    atol=1e-15)


def _same_tree(got, want, where="summary"):
    """Equal keys and values; floats to 1e-9 relative (a batch of another size rounds the
    vector lanes' sums in another order: equal bits on numpy 2.4, an ulp apart on 1.26)."""
    if isinstance(want, dict):
        assert set(got) == set(want), where
        for k in want:
            _same_tree(got[k], want[k], f"{where}.{k}")
    elif isinstance(want, list):
        assert len(got) == len(want), where
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            _same_tree(g, w, f"{where}[{i}]")
    elif isinstance(want, float) and not isinstance(got, bool):
        assert got == pytest.approx(want, rel=1e-9, abs=1e-15), where
    else:
        assert got == want, where


def test_command_runs_a_row(capsys, row, row_plan, row_file, row_study, tmp_path):
    out_dir = tmp_path / "mc"
    code, out, err = run_main(capsys, "montecarlo", str(row_file), "--runs", "10",
                              "--spread", "0.15", "--x0-spread", "0.05", "--json", "--out",
                              str(out_dir))
    assert code == 0 and err == ""
    obj = json.loads(out)
    # the command is the library's study of the same file (its densities are given)
    got = {k: v for k, v in obj.items() if k not in ("elapsed_s", "workers", "chunk_size")}
    _same_tree(got, json.loads(json.dumps(row_study.summary(timing=False))))
    assert obj["n_robots"] == 3
    for key in ("tracking_std", "tracking_bias", "tracking_rms"):
        assert all(len(obj[key][q]) == 6 for q in ("median", "p5", "p95"))
    assert all(len(w["final_error"]) == 6 and len(w["tracking_std"]) == 6
               for w in obj["worst_runs"])
    stem = "row3-mc_s0.15_x0.05"
    rows = (out_dir / f"{stem}_runs.csv").read_text().splitlines()
    header = rows[0].split(",")
    assert len(rows) == 11
    states = ["p1_m", "p2_m", "p3_m", "v1_m_s", "v2_m_s", "v3_m_s"]
    assert header[5:11] == [f"final_error_{s}" for s in states]
    assert header[11:17] == [f"std_{s}" for s in states]
    assert header[19:25] == [f"x0_{s}" for s in states]
    assert header[25:31] == ["a1", "a2", "a3", "alpha1", "alpha2", "alpha3"]
    assert header[31:37] == ["e1_2", "e1_3", "e2_1", "e2_3", "e3_1", "e3_2"]
    assert header[37:39] == ["contact_distance1_m", "contact_distance2_m"]
    assert header[39:] == ["radius1_m", "radius2_m", "radius3_m", "magnetic_ratio1",
                           "magnetic_ratio2", "magnetic_ratio3", "wall_ratio1", "wall_ratio2",
                           "wall_ratio3", "viscosity_Pa_s"]
    inp = row_study.inputs
    for i, line in enumerate(rows[1:]):
        cells = line.split(",")
        assert len(cells) == len(header)
        assert [float(c) for c in cells[31:37]] == inp.e[i][~np.eye(3, dtype=bool)].tolist()
        assert [float(c) for c in cells[37:39]] == inp.contact_distance[i].tolist()
    for name in (f"{stem}_montecarlo.md", f"{stem}_hist.png", "row3-mc_success_vs_spread.png"):
        assert (out_dir / name).is_file(), name
    first = obj["worst_runs"][0]
    rep = mc.replay_run(row, out_dir / f"{stem}_run{first['index']}.toml", plan=row_plan)
    assert_allclose(rep.error[-1], first["final_error"], rtol=1e-9, atol=1e-15)
    md = (out_dir / f"{stem}_montecarlo.md").read_text()
    assert "| p3 |" in md and "| v3 |" in md and "e_matrix" in md


def test_command_text_of_a_row(capsys, row_file):
    code, out, err = run_main(capsys, "montecarlo", str(row_file), "--runs", "3",
                              "--spread", "0.05")
    assert code == 0 and err == ""
    lines = out.splitlines()
    assert [ln.split(":")[0].strip() for ln in lines if ln.startswith("  p") or
            ln.startswith("  v")] == ["p1", "p2", "p3", "v1", "v2", "v3"]
    worst = [ln for ln in lines if ln.startswith("  run ")]
    taus = [ln.split("tau = [")[1].split("]")[0] for ln in worst]
    assert worst and all(t.count(",") == 2 for t in taus)  # one magnetic ratio per robot


@pytest.mark.parametrize("argv, fragment", [
    (["--controller", "lqg"], "--controller = 'lqg': runs rows of at most 2 robots"),
    (["--controller", "backstepping"], "--controller = 'backstepping'"),
    (["--measure-period", "0.02"], "--measure-period = 0.02: applies to two robots only"),
    (["--delay", "1"], "--delay = 1: applies to two robots only"),
])
def test_command_refuses_what_a_row_does_not_have(capsys, row_file, argv, fragment):
    code, out, err = run_main(capsys, "montecarlo", str(row_file), "--runs", "2", *argv)
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and fragment in err and "N = 3" in err
