"""Benchmark: many noisy sim1 runs, batched vs one by one; scaling; memory.

Writes ``reports/performance/batch.json`` and ``reports/performance/scaling.png``
(read by ``analysis/bench_report.py``). Run: ``python analysis/bench_batch.py [--quick]``
(``--tiny --out DIR``: a 0.1 s smoke run of every part, what the tests run).

* 1000 noisy sim1 runs (5 s, Ts = 1 ms, nominal plant parameters perturbed by
  the study's 5 % spread): the Monte Carlo study API (batched engine, 1 and 2
  worker processes) vs a loop of single runs (``simulate`` of each run's
  scenario, scalar engine), on the same runs, in this process.
* Plan shipped to the workers vs recomputed per worker.
* Time per run vs batch size (1 to 10^4) and vs horizon (0.5 to 5 s).
* Memory peak (tracemalloc, and the peak RSS of a fresh process) for 10^4
  runs: in one batch of ``simulate_batch``, and through the chunked study.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from lti_microbots.engine.simulation import (  # noqa: E402
    ETDStepper,
    measurement_noise,
    prepare_loop,
    simulate,
    simulate_batch,
)
from lti_microbots.reports.outputs import command_recorded, save_figure, script_command, write_json  # noqa: E402
from lti_microbots.scenario.load import load_scenario  # noqa: E402
from lti_microbots.studies.montecarlo import study as mc  # noqa: E402

OUT = ROOT / "reports" / "performance"


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def thousand_runs(scenario, plan, runs):
    res = {"runs": runs}
    t_study1, st1 = timed(lambda: mc.run_study(scenario, runs, 0.05, plan=plan, workers=1))
    t_study2, st2 = timed(lambda: mc.run_study(scenario, runs, 0.05, plan=plan, workers=2))
    t_study2p, _ = timed(lambda: mc.run_study(scenario, runs, 0.05, workers=2))  # plan incl.
    assert st1.equals(st2)
    inputs = st1.inputs

    trues = [mc.run_scenario(scenario, inputs, i, spread=0.05) for i in range(runs)]

    def loop():  # the single-run API on each run's true-plant scenario (built beforehand)
        return [simulate(true, plan=plan) for true in trues]

    t_loop, singles = timed(loop)
    diff = np.array([float(np.nanmax(np.abs(r.error[-1] - st1.outputs["final_error"][i])))
                     for i, r in enumerate(singles)])
    scale = np.array([float(np.max(np.abs(r.x[-1, :2]))) for r in singles])
    rel = diff / scale
    worst = float(np.max(diff))
    res["max_rel_diff_completed_runs"] = float(np.max(rel[st1.outputs["completed"]]))
    res["median_rel_diff"] = float(np.median(rel))
    res["max_rel_diff"] = float(np.max(rel))
    res["worst_diff_run_final_position_m"] = float(scale[int(np.argmax(diff))])
    res.update({
        "study_workers1_s": t_study1, "study_workers2_s": t_study2,
        "study_workers2_incl_plan_s": t_study2p,
        "loop_of_single_runs_s": t_loop,
        "ratio_loop_over_study1": t_loop / t_study1,
        "ratio_loop_over_study2": t_loop / t_study2,
        "success_rate": st1.success_rate, "n_contact": st1.n_contact,
        "chunk_size_workers1": st1.chunk_size, "chunk_size_workers2": st2.chunk_size,
        "max_final_error_diff_study_vs_single_m": worst,
    })
    return res


def plan_shipping(scenario, plan):
    lite = replace(plan, reference=None)
    t_pickle, blob = timed(lambda: pickle.dumps(lite))
    t_unpickle, _ = timed(lambda: pickle.loads(blob))
    t_plan, _ = timed(lambda: prepare_loop(scenario))
    return {"plan_bytes": len(blob), "pickle_s": t_pickle, "unpickle_s": t_unpickle,
            "prepare_loop_s": t_plan}


def batch_sizes(scenario, plan, sizes):
    c = scenario.coefficients
    rows = []
    for R in sizes:
        inputs = mc.draw_runs(scenario, R, 0.001, seed=7)  # 0.1 %: no contact, pure engine
        noise = np.empty((R, plan.t.size, 4))
        for j in range(R):
            noise[j] = measurement_noise(scenario.simulation.noise_std, plan.t.size,
                                         int(inputs.noise_seed[j]))
        params = {"a": inputs.a, "alpha": inputs.alpha, "e": inputs.e}
        t = _engine_time(plan, params, inputs.x0, noise, c.contact_distance, "vector")
        row = {"runs": R, "vector_s": t, "vector_per_run_ms": 1e3 * t / R}
        if R == 1:
            row["scalar_s"] = _engine_time(plan, params, inputs.x0, noise, c.contact_distance,
                                           "scalar")
        rows.append(row)
        print(row, flush=True)
    return rows


def _engine_time(plan, params, x0, noise, contact, engine):
    t0 = time.perf_counter()
    simulate_batch(plan, params, x0, noise, contact_distance=contact, engine=engine)
    return time.perf_counter() - t0


def horizons(scenario, durations, runs):
    rows = []
    for d in durations:
        s = scenario.with_simulation(duration=d, stats_window=None)
        plan = prepare_loop(s)
        inp = mc.draw_runs(s, runs, 0.001)
        t_init, _ = timed(lambda: ETDStepper({"a": inp.a, "alpha": inp.alpha,  # noqa: B023
                                              "e": inp.e}, plan.sample_time / 4))  # noqa: B023
        t, _ = timed(lambda: mc.run_study(s, runs, 0.001, plan=plan))  # noqa: B023
        ts = min(timed(lambda: simulate(s, plan=plan))[0] for _ in range(3))  # noqa: B023
        rows.append({"duration_s": d, "samples": int(plan.t.size), "runs": runs,
                     "study_s": t, "per_run_ms": 1e3 * t / runs, "single_scalar_s": ts,
                     "plant_setup_s": t_init})
        print(rows[-1], flush=True)
    return rows


_MEM_CHILD = r"""
import json, sys, time, tracemalloc, resource
import numpy as np
from lti_microbots.studies.montecarlo import study as mc
from lti_microbots.scenario.load import load_scenario
from lti_microbots.engine.simulation import prepare_loop, simulate_batch, measurement_noise
s = load_scenario("sim1"); D = {duration!r}
if D is not None:
    s = s.with_simulation(duration=D, stats_window=None)
plan = prepare_loop(s); R = {runs}
mode = {mode!r}
trace = {trace!r}
def hwm():  # peak RSS of this process image (ru_maxrss would count the forked parent)
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) * 1024
if trace:
    tracemalloc.start()
t0 = time.perf_counter()
if mode == "batch":
    inputs = mc.draw_runs(s, R, 0.001, seed=7)
    noise = np.empty((R, plan.t.size, 4))
    for j in range(R):
        noise[j] = measurement_noise(s.simulation.noise_std, plan.t.size, int(inputs.noise_seed[j]))
    out = simulate_batch(plan, {{"a": inputs.a, "alpha": inputs.alpha, "e": inputs.e}},
                         inputs.x0, noise, contact_distance=s.coefficients.contact_distance,
                         engine="vector")
else:
    out = mc.run_study(s, R, 0.05, plan=plan)
elapsed = time.perf_counter() - t0
peak = tracemalloc.get_traced_memory()[1] if trace else None
print(json.dumps({{"mode": mode, "runs": R, "elapsed_s": elapsed, "tracemalloc": trace,
                  "tracemalloc_peak_bytes": peak, "peak_rss_bytes": hwm()}}))
"""


def memory(runs, modes=(("study", False), ("batch", False)), duration=None):
    rows = []
    for mode, trace in modes:
        code = _MEM_CHILD.format(runs=runs, mode=mode, trace=trace, duration=duration)
        # the child imports this checkout's package: `python -c` puts its cwd first on sys.path
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                              cwd=ROOT)
        if proc.returncode != 0:
            rows.append({"mode": mode, "runs": runs, "error": proc.stderr[-2000:]})
        else:
            rows.append(json.loads(proc.stdout.strip().splitlines()[-1]))
        print(rows[-1], flush=True)
    return rows


def plot(result, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    rows = result["batch_sizes"]
    R = [r["runs"] for r in rows]
    ax1.loglog(R, [r["vector_per_run_ms"] for r in rows], "o-", label="batched (vector) engine")
    scalar = [r for r in rows if "scalar_s" in r]
    if scalar:
        ax1.axhline(1e3 * scalar[0]["scalar_s"], color="C1", ls="--",
                    label="single run, scalar engine")
    ax1.set_xlabel("runs in one batch")
    ax1.set_ylabel("time per run [ms]")
    ax1.set_title("sim1, 5 s, Ts = 1 ms (5001 samples)")
    ax1.grid(alpha=0.3, which="both")
    ax1.legend(fontsize=8)
    hz = result["horizons"]
    ax2.plot([h["duration_s"] for h in hz], [h["per_run_ms"] for h in hz], "o-",
             label=f"study of {hz[0]['runs']} runs, per run (latest)")
    h0 = result.get("horizons_first_run")
    if h0:
        ax2.plot([h["duration_s"] for h in h0], [h["per_run_ms"] for h in h0], "o:",
                 label="same, first run")
    ax2.plot([h["duration_s"] for h in hz], [1e3 * h["single_scalar_s"] for h in hz], "s--",
             label="single run, scalar engine")
    ax2.set_xlabel("horizon [s] (Ts = 1 ms)")
    ax2.set_ylabel("time per run [ms]")
    ax2.set_title("time per run vs horizon")
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=8)
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def main(argv=None):
    """Run the script with ``argv`` (default ``sys.argv[1:]``); the files it writes name it.

    Every Markdown, JSON and PNG file is written through :mod:`lti_microbots.reports.outputs`
    (atomically, with the provenance line of :mod:`lti_microbots.base.provenance` naming
    ``python analysis/bench_batch.py ARGS``).
    """
    with command_recorded(script_command("analysis/bench_batch.py", argv)):
        return _main(argv)


def _main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller sizes (a smoke test)")
    ap.add_argument("--parts", default="thousand,plan_shipping,batch_sizes,horizons,memory",
                    help="comma-separated parts to (re)run; the others are kept from the JSON")
    ap.add_argument("--tiny", action="store_true",
                    help="a 0.1 s horizon and a handful of runs (the tests' smoke run)")
    ap.add_argument("--out", default=str(OUT), help="output directory")
    args = ap.parse_args(argv)
    out = Path(args.out)
    scenario = load_scenario("sim1")
    tiny = 0.1 if args.tiny else None  # [s]
    if tiny:
        scenario = scenario.with_simulation(duration=tiny, stats_window=None)
    plan = prepare_loop(scenario)
    tag = "_tiny" if args.tiny else "_quick" if args.quick else ""
    path = out / f"batch{tag}.json"
    result = json.loads(path.read_text()) if path.exists() else {}
    result.pop("generated_by", None)  # the earlier run's; write_json stamps this one
    result["machine"] = {"cpus": os.cpu_count(), "loadavg_at_start": list(os.getloadavg()),
                         "python": sys.version.split()[0], "numpy": np.__version__}
    runs = 4 if args.tiny else 100 if args.quick else 1000
    sizes = ([1, 2] if args.tiny else [1, 10, 100] if args.quick
             else [1, 3, 10, 30, 100, 300, 1000, 3000, 10000])
    durations = [0.05, 0.1] if args.tiny else [0.5, 1.0, 2.0, 5.0]  # [s]
    mem_runs = 4 if args.tiny else 1000 if args.quick else 10000
    steps = [
        ("thousand", lambda: thousand_runs(scenario, plan, runs)),
        ("plan_shipping", lambda: plan_shipping(scenario, plan)),
        ("batch_sizes", lambda: batch_sizes(scenario, plan, sizes)),
        ("horizons", lambda: horizons(scenario, durations, 2 if args.tiny else 100
                                      if args.quick else 500)),
        ("memory", lambda: memory(mem_runs, duration=tiny)),
        ("memory_traced", lambda: memory(mem_runs, (("study", True),), duration=tiny)),
    ]
    wanted = set(args.parts.split(","))
    for name, fn in steps:
        if name not in wanted:
            continue
        t0 = time.perf_counter()
        result.setdefault("loadavg", {})[name] = list(os.getloadavg())
        result[name] = fn()
        print(f"{name}: {time.perf_counter() - t0:.1f} s", json.dumps(result[name])[:2000],
              flush=True)
    result["machine"]["loadavg_at_end"] = list(os.getloadavg())
    out.mkdir(parents=True, exist_ok=True)
    write_json(path, result, indent=2)
    plot(result, out / f"scaling{tag}.png")
    print("wrote", out)
    return result


if __name__ == "__main__":
    main()
