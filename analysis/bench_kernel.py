"""Benchmark of the closed-loop kernel: study sizes and controllers, measured side by side.

Writes ``reports/performance/kernel.json`` (read by ``analysis/bench_report.py``).
Run: ``python analysis/bench_kernel.py [--runs N] [--batch N] [--workers N]``.

A. The Monte Carlo study API on sim1 (5 s at 1 ms, noise 0.1 mm / 0.1 mm/s, 5 %
   spread), 10^4 runs by default, 1 process and 2 worker processes.
B. One batch of R runs (default 1000, 0.1 % spread so that none touches) for each
   controller through the same kernel: backstepping and tvlqr (full-state
   feedback of the noisy state) and lqg (Kalman filter from positions); the
   ratio lqg / full-state is the cost of the filter.
C. One run: the float-lane fast path against the same run in array lanes (R = 1).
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

from lti_microbots import load_scenario  # noqa: E402
from lti_microbots.engine.simulation import (  # noqa: E402
    measurement_noise,
    prepare_loop,
    simulate_batch,
)
from lti_microbots.reports.outputs import command_recorded, script_command, write_json  # noqa: E402
from lti_microbots.studies.montecarlo.study import run_study  # noqa: E402


def _sim1(duration=None):
    """sim1 as shipped, or shortened to ``duration`` [s] (the tests' smoke run)."""
    s = load_scenario("sim1")
    return s if duration is None else s.with_simulation(duration=duration, stats_window=None)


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
    return {"float_lanes_s": t_f, "array_lanes_s": t_a, "ratio": t_a / t_f,
            "max_abs_difference_m": float(np.max(np.abs(a["x"] - b["x"])))}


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
    ap.add_argument("--out", default=str(ROOT / "reports" / "performance" / "kernel.json"))
    ap.add_argument("--duration", type=float, default=None,
                    help="shorten sim1's 5 s horizon [s] (smoke runs; not for the report)")
    args = ap.parse_args(argv)
    d = args.duration
    result = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                          "numpy": np.__version__, "loadavg_at_start": list(os.getloadavg())}}
    for name, fn in (("single_run", lambda: part_c(d)),
                     ("controllers_batch", lambda: part_b(args.batch, d)),
                     ("study", lambda: part_a(args.runs, args.workers, d))):
        t0 = time.perf_counter()
        result[name] = fn()
        print(f"{name}: {time.perf_counter() - t0:.1f} s", json.dumps(result[name]), flush=True)
    result["machine"]["loadavg_at_end"] = list(os.getloadavg())
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out, result, indent=2)
    print(f"wrote {out}")
    return result


if __name__ == "__main__":
    main()
