"""Benchmark: one sim1 closed-loop run, our engine vs python-control, side by side.

Writes ``reports/performance/engine.json`` (read by ``analysis/bench_report.py``).
Run: ``python analysis/bench_engine.py [--quick]``.

What is compared, and why (see reports/performance.md for the discussion):

A. The **sampled-data loop** (docs/contract.md section 2: Ts = 1 ms, zero-order hold,
   noise 0, 5 s), the loop our engine simulates. python-control integrates the
   same loop: ``control.input_output_response`` of ``plant_system`` over each
   sample period with the held input, the same control law in between. Matched
   accuracy: both are checked against a tight ``solve_ivp`` (DOP853, rtol 1e-12)
   of the same loop; positions must agree within 1 micrometre.
B. The **continuous loop** ``closed_loop_system(scenario)`` (no hold) with
   ``input_output_response``. The sampled loop differs from it by O(Ts)
   (millimetres at 1 ms with the paper's gains), so our engine reaches it only
   with a small Ts; we use Richardson extrapolation 2 x(Ts/2) - x(Ts) of two
   sampled runs (first-order hold error) and report the accuracy reached.
C. A profile of the batched kernel (``kernel.run_loop`` on contiguous per-component
   lanes, the structure-of-arrays layout once prototyped here and now adopted).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import platform
import pstats
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

import control  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

from lti_microbots.engine.simulation import (  # noqa: E402
    ETDStepper,
    closed_loop_system,
    prepare_loop,
    simulate,
    simulate_batch,
)
from lti_microbots.model.plant import dynamics, plant_system  # noqa: E402
from lti_microbots.reports.outputs import command_recorded, script_command, write_json  # noqa: E402
from lti_microbots.scenario.load import load_scenario  # noqa: E402


def best_of(fn, repeat=3):
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def machine() -> dict:
    return {"python": platform.python_version(), "numpy": np.__version__,
            "control": control.__version__, "cpus": os.cpu_count(),
            "loadavg_at_start": list(os.getloadavg()), "platform": platform.platform()}


# --- A: the sampled-data loop --------------------------------------------------------------


def sampled_loop_python_control(scenario, plan, rtol=1e-10, atol=1e-13):
    """The ZOH loop with python-control integrating each sample period."""
    plant = plant_system(scenario.coefficients)
    x = np.array(scenario.simulation.x0, float)
    n = plan.t.size
    xs = np.empty((n, 4))
    u_max = plan.u_max
    for k in range(n):
        xs[k] = x
        if k == n - 1:
            break
        u = plan.u_ref[k] + (x - plan.x_ref[k]) @ plan.K[k]
        u = u / max(1.0, abs(u) / u_max) if u_max is not None else u
        resp = control.input_output_response(
            plant, [plan.t[k], plan.t[k + 1]], U=np.array([[u, u], [0.0, 0.0]]), X0=x,
            solve_ivp_method="DOP853", solve_ivp_kwargs={"rtol": rtol, "atol": atol})
        x = np.asarray(resp.states)[:, -1]
    return xs


def sampled_loop_reference(scenario, plan):
    """The same ZOH loop, each period by solve_ivp DOP853 at rtol 1e-12 (accuracy yardstick)."""
    c = scenario.coefficients
    x = np.array(scenario.simulation.x0, float)
    n = plan.t.size
    xs = np.empty((n, 4))
    for k in range(n):
        xs[k] = x
        if k == n - 1:
            break
        u = plan.u_ref[k] + (x - plan.x_ref[k]) @ plan.K[k]
        u = u / max(1.0, abs(u) / plan.u_max)
        sol = solve_ivp(lambda t, y, u=u: dynamics(t, y, u, c), (plan.t[k], plan.t[k + 1]), x,
                        method="DOP853", rtol=1e-12, atol=1e-15)
        x = sol.y[:, -1]
    return xs


def part_a(scenario):
    plan = prepare_loop(scenario)
    t_plan, _ = best_of(lambda: prepare_loop(scenario), 1)
    t_ours, res = best_of(lambda: simulate(scenario, plan=plan, noise_std=0.0), 10)
    t_vec, vec = best_of(lambda: simulate_batch(
        plan, scenario.coefficients, np.asarray(scenario.simulation.x0)[None],
        np.zeros((1, plan.t.size, 4)), contact_distance=scenario.coefficients.contact_distance,
        engine="vector"), 3)
    t_pc, xs_pc = best_of(lambda: sampled_loop_python_control(scenario, plan), 2)
    t_ref, xs_ref = best_of(lambda: sampled_loop_reference(scenario, plan), 1)
    pos = slice(0, 2)
    substeps = {}
    for q in (1, 2, 4, 8):  # accuracy vs cost of the engine's own integration
        tq, rq = best_of(lambda q=q: simulate(scenario, plan=plan, noise_std=0.0, substeps=q), 10)
        substeps[str(q)] = {"s": tq, "max_pos_err_vs_reference_m":
                            float(np.max(np.abs(rq.x[:, pos] - xs_ref[:, pos])))}
    return {
        "substeps": substeps,
        "what": f"sampled-data loop, sim1, Ts = 1 ms, {scenario.simulation.duration:g} s, noise 0",
        "samples": int(plan.t.size),
        "prepare_loop_s": t_plan,
        "ours_scalar_s": t_ours,
        "ours_vector_R1_s": t_vec,
        "python_control_piecewise_s": t_pc,
        "solve_ivp_piecewise_rtol1e-12_s": t_ref,
        "ratio_python_control_over_ours": t_pc / t_ours,
        "ratio_python_control_over_ours_incl_plan": t_pc / (t_ours + t_plan),
        "max_pos_diff_ours_vs_python_control_m": float(np.max(np.abs(res.x[:, pos]
                                                                      - xs_pc[:, pos]))),
        "max_pos_err_ours_vs_reference_m": float(np.max(np.abs(res.x[:, pos] - xs_ref[:, pos]))),
        "max_pos_err_python_control_vs_reference_m": float(np.max(np.abs(xs_pc[:, pos]
                                                                         - xs_ref[:, pos]))),
        "max_pos_diff_vector_vs_scalar_m": float(np.max(np.abs(vec["x"][0, :, pos]
                                                               - res.x[:, pos]))),
    }


# --- B: the continuous loop ----------------------------------------------------------------


def part_b(scenario, quick=False):
    duration = min(1.0, scenario.simulation.duration) if quick else scenario.simulation.duration
    s = scenario.with_simulation(duration=duration, stats_window=None)
    t_out = np.linspace(0.0, duration, int(round(duration * 100)) + 1)
    loop = closed_loop_system(s)
    x0 = list(s.simulation.x0)
    t0 = time.perf_counter()
    resp = control.input_output_response(loop, t_out, 0.0, X0=x0, solve_ivp_method="LSODA",
                                         solve_ivp_kwargs={"rtol": 1e-8, "atol": 1e-12})
    t_iores = time.perf_counter() - t0
    cont = np.asarray(resp.outputs)[:2].T
    ours = {}
    for ts in (4e-5, 2e-5):
        t0 = time.perf_counter()
        plan = prepare_loop(s, sample_time=ts, reference=loop_reference(s))
        t_plan = time.perf_counter() - t0
        t0 = time.perf_counter()
        r = simulate(s, plan=plan, noise_std=0.0)
        t_run = time.perf_counter() - t0
        idx = np.round(t_out / ts).astype(int)
        ours[ts] = {"plan_s": t_plan, "run_s": t_run, "pos": r.x[idx, :2],
                    "completed": r.completed}
    coarse, fine = ours[4e-5], ours[2e-5]
    rich = 2 * fine["pos"] - coarse["pos"]
    t_total = sum(v["plan_s"] + v["run_s"] for v in ours.values())
    t_runs = sum(v["run_s"] for v in ours.values())
    plan_1ms = prepare_loop(s)
    r1 = simulate(s, plan=plan_1ms, noise_std=0.0)
    idx1 = np.round(t_out / plan_1ms.sample_time).astype(int)
    return {
        "what": f"continuous loop (closed_loop_system), sim1, {duration:g} s, noise 0",
        "python_control_iores_LSODA_rtol1e-8_s": t_iores,
        "ours_richardson_Ts_4e-5_2e-5_runs_s": t_runs,
        "ours_richardson_incl_plans_s": t_total,
        "ratio_iores_over_ours_runs": t_iores / t_runs,
        "ratio_iores_over_ours_incl_plans": t_iores / t_total,
        "max_pos_diff_richardson_vs_iores_m": float(np.max(np.abs(rich - cont))),
        "max_pos_diff_Ts2e-5_vs_iores_m": float(np.max(np.abs(fine["pos"] - cont))),
        "max_pos_diff_Ts1e-3_vs_iores_m": float(np.max(np.abs(r1.x[idx1, :2] - cont))),
    }


_REF_CACHE = {}


def loop_reference(s):
    key = s.simulation.duration
    if key not in _REF_CACHE:
        _REF_CACHE[key] = prepare_loop(s).reference
    return _REF_CACHE[key]


# --- C: profile of the batched kernel (array lanes) --------------------------------------


def part_c(scenario, R=1000):
    plan = prepare_loop(scenario)
    c = scenario.coefficients
    rng = np.random.default_rng(0)
    params = {k: np.asarray(getattr(c, k)) * np.exp(0.001 * rng.standard_normal((R, 2)))
              for k in ("a", "alpha", "e")}  # 0.1 % spread: no run touches
    x0 = np.tile(scenario.simulation.x0, (R, 1))
    noise = rng.standard_normal((R, plan.t.size, 4)) * 1e-4
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    out = simulate_batch(plan, params, x0, noise, contact_distance=c.contact_distance,
                         engine="vector")
    prof.disable()
    t_prof = time.perf_counter() - t0
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(8)
    t_vec, out = best_of(lambda: simulate_batch(plan, params, x0, noise,
                                                contact_distance=c.contact_distance,
                                                engine="vector"), 2)
    t_stepper, stepper = best_of(lambda: ETDStepper(params, plan.sample_time / 4), 2)
    # micro-benchmarks of the pieces
    x = np.array(x0)
    v = np.ascontiguousarray(x[:, 2:])
    b = np.ones((R, 2))
    n_rep = 2000
    t_strided = _per_call(lambda: x[:, 2:] * b, n_rep)
    t_contig = _per_call(lambda: v * b, n_rep)
    gap = x[:, 0] - x[:, 1]
    t_pow = _per_call(lambda: gap ** -4, n_rep)
    t_recip = _per_call(lambda: 1.0 / ((gap * gap) * (gap * gap)), n_rep)
    t_alloc, _ = best_of(lambda: np.full((R, plan.t.size, 4), np.nan), 2)
    return {
        "what": f"vector engine, sim1 ({scenario.simulation.duration:g} s, Ts = 1 ms), R = {R} "
                "runs in one batch",
        "runs": R,
        "vector_engine_s": t_vec,
        "vector_engine_per_run_ms": 1e3 * t_vec / R,
        "profiled_s": t_prof,
        "profile_top": buf.getvalue(),
        "etd_stepper_init_s": t_stepper,
        "op_strided_R2_us": 1e6 * t_strided,
        "op_contiguous_R2_us": 1e6 * t_contig,
        "op_pow_minus4_us": 1e6 * t_pow,
        "op_reciprocal_squares_us": 1e6 * t_recip,
        "alloc_one_R_n_4_array_s": t_alloc,
    }


def part_d(scenario, duration=1.0):
    """Is the continuous loop well posed to 1 um? Integrators against each other, and the
    sampled loop against them as Ts shrinks (1 s horizon)."""
    s = scenario.with_simulation(duration=duration, stats_window=None)
    loop = closed_loop_system(s)
    t_out = np.linspace(0.0, duration, 101)
    runs = {}
    for meth, tol in (("LSODA", 1e-8), ("LSODA", 1e-10), ("DOP853", 1e-10)):
        t0 = time.perf_counter()
        r = control.input_output_response(loop, t_out, 0.0, X0=list(s.simulation.x0),
                                          solve_ivp_method=meth,
                                          solve_ivp_kwargs={"rtol": tol, "atol": tol * 1e-4})
        runs[f"{meth} rtol {tol:g}"] = (time.perf_counter() - t0, np.asarray(r.outputs)[:2].T)
    ref = runs["DOP853 rtol 1e-10"][1]
    out = {"what": f"continuous loop, sim1, {duration:g} s: consistency", "iores": {
        k: {"s": v[0], "max_pos_diff_vs_DOP853_1e-10_m": float(np.max(np.abs(v[1] - ref)))}
        for k, v in runs.items()}, "sampled": {}}
    reference = prepare_loop(s).reference
    pos = {}
    for ts in (1e-3, 4e-5, 2e-5, 1e-5):
        plan = prepare_loop(s, sample_time=ts, reference=reference)
        t0 = time.perf_counter()
        r = simulate(s, plan=plan, noise_std=0.0)
        pos[ts] = r.x[np.round(t_out / ts).astype(int), :2]
        out["sampled"][f"{ts:g}"] = {"s": time.perf_counter() - t0, "max_pos_diff_vs_continuous_m":
                                     float(np.max(np.abs(pos[ts] - ref)))}
    out["richardson_2e-5_1e-5_max_pos_diff_m"] = float(np.max(np.abs(2 * pos[1e-5] - pos[2e-5]
                                                                     - ref)))
    return out


def _per_call(fn, n):
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n


def main(argv=None):
    """Run the script with ``argv`` (default ``sys.argv[1:]``); the files it writes name it.

    Every Markdown, JSON and PNG file is written through :mod:`lti_microbots.reports.outputs`
    (atomically, with the provenance line of :mod:`lti_microbots.base.provenance` naming
    ``python analysis/bench_engine.py ARGS``).
    """
    with command_recorded(script_command("analysis/bench_engine.py", argv)):
        return _main(argv)


def _main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1 s continuous loop (part B)")
    ap.add_argument("--out", default=str(ROOT / "reports" / "performance" / "engine.json"))
    ap.add_argument("--parts", default="sampled,vector_profile,continuous,consistency",
                    help="comma-separated parts to (re)run; the others are kept from --out")
    ap.add_argument("--tiny", action="store_true",
                    help="sim1 shortened to 0.1 s, 4 runs (the tests' smoke run; not the report)")
    args = ap.parse_args(argv)
    scenario = load_scenario("sim1")
    if args.tiny:
        scenario = scenario.with_simulation(duration=0.1, stats_window=None)
    horizon = scenario.simulation.duration  # [s]
    out = Path(args.out)
    result = json.loads(out.read_text()) if out.exists() else {}
    result.pop("generated_by", None)  # the earlier run's; write_json stamps this one
    result["machine"] = machine()
    parts = {"sampled": lambda: part_a(scenario),
             "vector_profile": lambda: part_c(scenario, 4 if args.tiny else 1000),
             "continuous": lambda: part_b(scenario, args.quick or args.tiny),
             "consistency": lambda: part_d(scenario, min(1.0, horizon))}
    for name in args.parts.split(","):
        fn = parts[name]
        t0 = time.perf_counter()
        result[name] = fn()
        print(f"{name}: done in {time.perf_counter() - t0:.1f} s", flush=True)
        print(json.dumps({k: v for k, v in result[name].items() if k != "profile_top"},
                         indent=1), flush=True)
    result["machine"]["loadavg_at_end"] = list(os.getloadavg())
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out, result, indent=2)
    print(f"wrote {out}")
    return result


if __name__ == "__main__":
    main()
