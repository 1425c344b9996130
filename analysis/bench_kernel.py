"""Benchmark of the closed-loop kernel: study sizes and controllers, measured side by side.

Writes ``reports/performance/kernel.json`` (read by ``analysis/bench_report.py``).
Run: ``python analysis/bench_kernel.py [--runs N] [--batch N] [--workers N]
[--contact-runs N]``.

A. The Monte Carlo study API on sim1 (5 s at 1 ms, noise 0.1 mm / 0.1 mm/s, 5 %
   spread), 10^4 runs by default, 1 process and 2 worker processes.
B. One batch of R runs (default 1000, 0.1 % spread so that none touches) for each
   controller through the same kernel: backstepping and tvlqr (full-state
   feedback of the noisy state) and lqg (Kalman filter from positions); the
   ratio lqg / full-state is the cost of the filter. The full-state batches run
   again on the numpy path (engine="vector"), side by side with the default
   (the compiled loop when numba is installed), and their states are compared.
C. One run: the float-lane fast path against the same run in array lanes (R = 1)
   and in the compiled loop (engine/compiled.py, numba; its first call not timed).
D. N robots: one batch of R runs for N = 2 (sim1, tvlqr along the paper's
   reference) and rows of N = 3, 4 (row4's design laid out for N, tvlqr along a
   4-piece 0.4 s maneuver to the gaps of the coast under u = 0), 0.4 s at 1 ms,
   every robot 0.1 mm off: the kernel's cost per run and step against N = 2 (the
   plans are made before the clock starts; best of 3).
E. One python-control run of the same loop: ``control.input_output_response`` of
   ``closed_loop_system(sim1)`` (LSODA, rtol 1e-8, output on the 1 ms grid), and
   its time over the per-run time of part A's study on the most workers.
F. The same sampled loop as python-control blocks:
   :func:`lti_microbots.blocks.sampled.state_feedback_loop_system` (plant, controller and
   saturation joined by ``control.interconnect``; the
   scheme of part A: backstepping held for 1 ms, the plant's exact step), one
   ``input_output_response`` of sim1's 5 s, noise free (the noise enters as an
   input and costs the same at any value); building the blocks timed apart; the
   largest difference from the engine's run of the same loop; its time over part
   A's per-run time.
G. Exact contact location: the contact times of R = 400 sim1 states closing at up to
   1 m/s within 1 ms (the kind of stop a Monte Carlo study has hundreds of), located
   in one batch by :func:`lti_microbots.model.contact.locate_contacts` and one at a
   time by ``solve_ivp``'s DOP853 events
   (:func:`lti_microbots.model.held.integrate_held`), side by side; their largest
   difference.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from scipy.integrate import solve_ivp  # noqa: E402

from lti_microbots import load_scenario  # noqa: E402
from lti_microbots.engine import compiled  # noqa: E402
from lti_microbots.engine.simulation import (  # noqa: E402
    measurement_noise,
    plant_contact,
    prepare_loop,
    simulate_batch,
)
from lti_microbots.model.row import dynamics, gaps  # noqa: E402
from lti_microbots.reports.outputs import command_recorded, script_command, write_json  # noqa: E402
from lti_microbots.scenario.load import scenario_from_dict  # noqa: E402
from lti_microbots.studies.montecarlo.study import run_study  # noqa: E402


def _sim1(duration=None):
    """sim1 as shipped, or shortened to ``duration`` [s] (the tests' smoke run)."""
    s = load_scenario("sim1")
    return s if duration is None else s.with_simulation(duration=duration, stats_window=None)


def _cpu_model() -> str:
    """The processor: model name and family (Linux ``/proc/cpuinfo``), or ``platform``'s."""
    try:
        info = dict(line.split(":", 1) for line in Path("/proc/cpuinfo").read_text()
                    .splitlines() if ":" in line)
        info = {k.strip(): v.strip() for k, v in info.items()}
        return f"{info.get('model name', '?')} family {info.get('cpu family', '?')}"
    except OSError:
        return platform.processor() or "unknown"


def timed(fn, repeat=1):
    best, out = None, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        dt = time.perf_counter() - t0
        best = dt if best is None else min(best, dt)
    return best, out


def part_a(runs, workers, duration=None):
    s = _sim1(duration)
    plan = prepare_loop(s)
    out = {"runs": runs, "spread": 0.05,
           "what": f"sim1, {s.simulation.duration:g} s at 1 ms, noise 1e-4, backstepping"}
    for w in sorted({1, workers}):
        t, st = timed(lambda w=w: run_study(s, runs, 0.05, plan=plan, workers=w, worst=0))
        out[f"workers_{w}_s"] = t
        out["success_rate"] = st.success_rate
        out["n_contact"] = st.n_contact
    return out


def part_b(R, duration=None):
    base = _sim1(duration).with_reference(start="measured")
    rng = np.random.default_rng(0)
    c = base.coefficients
    params = {k: np.asarray(getattr(c, k)) * np.exp(0.001 * rng.standard_normal((R, 2)))
              for k in ("a", "alpha", "e")}
    x0 = np.tile(base.simulation.x0, (R, 1))
    out = {"runs": R, "what": f"sim1 (measured start), {base.simulation.duration:g} s at 1 ms, "
                               "one batch per controller"}
    for label, kind, measure in (("backstepping", "backstepping", None),
                                 ("tvlqr", "tvlqr", None), ("lqg_positions", "lqg", "positions"),
                                 ("lqg_full", "lqg", "full")):
        s = base.with_reference(start="reference") if kind == "backstepping" else base
        s = s.with_controller(kind=kind)
        t_plan, plan = timed(lambda s=s, measure=measure: prepare_loop(s, measure=measure))
        std = plan.estimator.std if plan.estimator is not None else s.simulation.noise_std
        noise = np.stack([measurement_noise(std, plan.t.size, k) for k in range(R)])
        t_run, res = timed(lambda plan=plan, noise=noise: simulate_batch(
            plan, params, x0, noise, contact_distance=c.contact_distance))
        out[label] = {"plan_s": t_plan, "batch_s": t_run,
                      "completed": int(np.sum(res["alive_until"] == plan.t.size))}
        if measure is None:  # the numpy path of the same batch, side by side
            t_np, res_np = timed(lambda plan=plan, noise=noise: simulate_batch(
                plan, params, x0, noise, contact_distance=c.contact_distance, engine="vector"))
            out[label].update(numpy_batch_s=t_np, numpy_over_default=t_np / t_run,
                              equal=bool(np.array_equal(res["x"], res_np["x"],
                                                        equal_nan=True)))
    full = min(out["backstepping"]["batch_s"], out["tvlqr"]["batch_s"])
    out["lqg_positions_over_full_state"] = out["lqg_positions"]["batch_s"] / full
    return out


def part_c(duration=None):
    s = _sim1(duration)
    plan = prepare_loop(s)
    noise = measurement_noise(s.simulation.noise_std, plan.t.size, 0)[None]
    x0 = np.asarray(s.simulation.x0)[None]
    t_f, a = timed(lambda: simulate_batch(plan, s.coefficients, x0, noise, engine="scalar"), 5)
    t_a, b = timed(lambda: simulate_batch(plan, s.coefficients, x0, noise, engine="vector"), 2)
    out = {"float_lanes_s": t_f, "array_lanes_s": t_a, "ratio": t_a / t_f,
           "max_abs_difference_m": float(np.max(np.abs(a["x"] - b["x"])))}
    if compiled.available():  # the compiled loop (its first call, numba's start, not timed)
        simulate_batch(plan, s.coefficients, x0, noise, engine="compiled")
        t_c, c = timed(lambda: simulate_batch(plan, s.coefficients, x0, noise,
                                              engine="compiled"), 5)
        out.update(compiled_s=t_c, float_over_compiled=t_f / t_c,
                   compiled_max_abs_difference_m=float(np.max(np.abs(a["x"] - c["x"]))))
    return out


def _row(n, duration=None, change=None):
    """A row of ``n`` robots (row4's design laid out for ``n``), tvlqr along a 4-piece
    maneuver whose gap targets are the coast's under u = 0 (so a plan surely exists)."""
    ends = lambda lo, hi: [float(v) for v in np.linspace(lo, hi, n)]  # noqa: E731
    positions = [-15e-3 * i for i in range(n)]
    s = scenario_from_dict({
        "name": f"row{n}-bench",
        "design": {"radius": ends(0.30e-3, 0.42e-3), "magnetic_ratio": ends(0.6, 0.97),
                   "magnetization": 1.23e6, "wall_ratio": [0.5] * n, "viscosity": 0.0211},
        "maneuver": {"positions": positions, "gap_change": change or 0.0, "duration": 0.4,
                     "intervals": 4, "margin": 1e-4},
        "controller": {"kind": "tvlqr", "u_max": 0.5, "position_scale": 1e-4,
                       "velocity_scale": 1e-2},
        "simulation": {"x0": [p + 1e-4 for p in positions] + [0.0] * n,
                       "duration": 0.4 if duration is None else duration, "sample_time": 1e-3},
    }, f"<row{n}>")
    if change is not None:
        return s
    coast = solve_ivp(dynamics, (0.0, 0.4), positions + [0.0] * n, rtol=1e-10, atol=1e-13,
                      args=(0.0, s.row))
    return _row(n, duration, [float(g) for g in gaps(coast.y[:, -1]) - gaps(coast.y[:, 0])])


def part_d(R, duration=None):
    out = {"runs": R, "what": "N = 2: sim1, tvlqr on the paper's reference; N = 3, 4: rows "
                              "(row4's design laid out for N), tvlqr along a 4-piece maneuver "
                              "to the coast's gaps in 0.4 s; 0.4 s at 1 ms, one batch of R runs"}
    rng = np.random.default_rng(0)
    for n in (2, 3, 4):
        if n == 2:  # a two-robot [maneuver] has no loop plan: the paper's pair instead
            s = _sim1(0.4 if duration is None else duration).with_controller(kind="tvlqr")
            s = s.with_reference(start="reference")
        else:
            s = _row(n, duration)
        t_plan, plan = timed(lambda s=s: prepare_loop(s))
        start = s.simulation.x0 if n > 2 else plan.x_ref[0] + [1e-4, 1e-4, 0.0, 0.0]
        x0 = np.asarray(start) + np.concatenate(
            [1e-5 * rng.standard_normal((R, n)), np.zeros((R, n))], axis=1)
        noise = np.stack([measurement_noise(s.simulation.noise_std, plan.t.size, k)
                          for k in range(R)])
        c = s.plant_coefficients
        t_run, res = timed(lambda plan=plan, x0=x0, noise=noise, c=c: simulate_batch(
            plan, c, x0, noise, contact_distance=plant_contact(c)), 3)
        out[f"n{n}"] = {"plan_s": t_plan, "batch_s": t_run, "samples": int(plan.t.size),
                        "per_run_step_us": 1e6 * t_run / (R * plan.t.size),
                        "completed": int(np.sum(res["alive_until"] == plan.t.size))}
    for n in (3, 4):
        out[f"n{n}_over_n2"] = out[f"n{n}"]["per_run_step_us"] / out["n2"]["per_run_step_us"]
    return out


def part_e(duration=None):
    import control

    from lti_microbots.engine.simulation import closed_loop_system, scenario_reference

    s = _sim1(duration)
    T = np.arange(int(round(s.simulation.duration / 1e-3)) + 1) * 1e-3
    t, _ = timed(lambda: control.input_output_response(
        closed_loop_system(s, scenario_reference(s)), T, np.zeros_like(T),
        X0=np.asarray(s.simulation.x0),
        solve_ivp_kwargs={"method": "LSODA", "rtol": 1e-8, "atol": 1e-12}))
    return {"what": f"input_output_response(closed_loop_system(sim1)), {T[-1]:g} s, LSODA "
                    "rtol 1e-8, building the loop included", "seconds": t}


def part_f(duration=None):
    import control

    from lti_microbots.blocks.sampled import state_feedback_loop_system
    from lti_microbots.engine.simulation import simulate

    s = _sim1(duration).with_simulation(noise_std=0.0)

    def build():
        plan = prepare_loop(s)
        return plan, *state_feedback_loop_system(plan, s.coefficients)

    t_build, (plan, loop, x0_of) = timed(build)
    t, resp = timed(lambda: control.input_output_response(
        loop, plan.t, 0.0, x0_of(s.simulation.x0)))
    engine = simulate(s, plan=plan)
    diff = float(np.max(np.abs(resp.outputs[:4].T - engine.x)))
    return {"what": "input_output_response(blocks.sampled.state_feedback_loop_system: plant, "
                    f"backstepping, saturation), sim1 {plan.t[-1]:g} s at 1 ms, noise free",
            "seconds": t, "build_s": t_build, "max_abs_difference_from_engine": diff}


def part_g(runs=400):
    from lti_microbots.model.contact import locate_contacts
    from lti_microbots.model.held import integrate_held

    c = load_scenario("sim1").coefficients
    cd = c.contact_distance
    rng = np.random.default_rng(0)
    gaps = cd * (1.0 + rng.uniform(0.05, 0.6, runs))
    x = np.stack([np.full(runs, 0.02), 0.02 - gaps, -rng.uniform(0.0, 1.0, runs),
                  rng.uniform(-0.5, 0.5, runs)], axis=1)
    u, t0, h = rng.uniform(-0.2, 0.2, runs), rng.uniform(0.0, 5.0, runs), 1e-3
    t_batch, got = timed(lambda: locate_contacts(c, x, u, t0, h, cd))

    def one_by_one():
        return np.array([np.nan if (tc := integrate_held(
            c, x[r], [t0[r], t0[r] + h], [u[r]], contact=cd).contact_time) is None else tc
            for r in range(runs)])

    t_single, want = timed(one_by_one)
    touched = ~np.isnan(want)
    same = bool(np.array_equal(touched, ~np.isnan(got.time)))
    return {"what": f"{runs} sim1 states closing, 1 ms period", "runs": runs,
            "touched": int(touched.sum()), "batch_s": t_batch, "solve_ivp_s": t_single,
            "solve_ivp_over_batch": t_single / t_batch,
            "per_run_batch_ms": 1e3 * t_batch / runs, "per_run_solve_ivp_ms": 1e3 * t_single / runs,
            "same_runs_touch": same,
            "max_abs_difference_s": float(np.max(np.abs(got.time[touched] - want[touched])))}


def main(argv=None):
    """Run the script with ``argv`` (default ``sys.argv[1:]``); the files it writes name it.

    Every Markdown, JSON and PNG file is written through :mod:`lti_microbots.reports.outputs`
    (atomically, with the provenance line of :mod:`lti_microbots.base.provenance` naming
    ``python analysis/bench_kernel.py ARGS``).
    """
    with command_recorded(script_command("analysis/bench_kernel.py", argv)):
        return _main(argv)


def _main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10000)
    ap.add_argument("--batch", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--contact-runs", type=int, default=400,
                    help="states whose contact part G locates")
    ap.add_argument("--out", default=str(ROOT / "reports" / "performance" / "kernel.json"))
    ap.add_argument("--duration", type=float, default=None,
                    help="shorten sim1's 5 s horizon [s] (smoke runs; not for the report)")
    args = ap.parse_args(argv)
    d = args.duration
    result = {"machine": {"cpus": os.cpu_count(), "cpu": _cpu_model(),
                          "python": platform.python_version(),
                          "numpy": np.__version__, "loadavg_at_start": list(os.getloadavg())}}
    for name, fn in (("single_run", lambda: part_c(d)),
                     ("controllers_batch", lambda: part_b(args.batch, d)),
                     ("rows", lambda: part_d(args.batch, d)),
                     ("study", lambda: part_a(args.runs, args.workers, d)),
                     ("python_control_run", lambda: part_e(d)),
                     ("python_control_sampled_run", lambda: part_f(d)),
                     ("contact_location", lambda: part_g(args.contact_runs))):
        t0 = time.perf_counter()
        result[name] = fn()
        print(f"{name}: {time.perf_counter() - t0:.1f} s", json.dumps(result[name]), flush=True)
    study = result["study"]
    per_run = study[f"workers_{max(1, args.workers)}_s"] / study["runs"]
    for name in ("python_control_run", "python_control_sampled_run"):
        result[name]["over_study_per_run"] = result[name]["seconds"] / per_run
    result["machine"]["loadavg_at_end"] = list(os.getloadavg())
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out, result, indent=2)
    print(f"wrote {out}")
    return result


if __name__ == "__main__":
    main()
