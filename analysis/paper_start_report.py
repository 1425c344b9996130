"""The paper's two simulations from the paper's own initial state, under every controller.

Run from the repository root::

    python analysis/paper_start_report.py                  # into reports/nonlinear/
    python analysis/paper_start_report.py --tiny --out DIR  # a 0.3 s smoke run (tests)

For sim1 and sim2 as shipped (Table I's x0, the paper's noise and seed), each
controller runs from that x0 with its own default start (docs/contract.md:
``reference`` for backstepping, ``optimal`` for tvlqr, lqg and nmpc when x0 is
off the reference), once with the paper's noise and once noise-free:

* backstepping at the scenario's period (the paper's own loop);
* tvlqr at the scenario's period, at 1 ms and at 10 ms;
* lqg (its Kalman filter on the full state) and nmpc at 10 ms (a camera rate;
  nmpc solves one NLP per sample, so it runs at 10 ms only);
* adaptive (its augmented filter on the full state, the position target) at the
  scenario's period, from its default start (the reference itself) and from an
  optimal join (``[reference] start = "optimal"``).

Writes ``paper_start.json``, ``paper_start.md`` (Table II's quantities, the
tracking std over the stats window, beside the bias, the RMS, the final error,
the convergence time to 10 um and the verdict) and ``figure2_sim1.png``,
``figure2_sim2.png`` (Figure 2 from the paper's start: positions against the
reference, the tracking error of every controller, the inputs).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from lti_microbots.base.progress import progress_bar  # noqa: E402
from lti_microbots.engine.results import convergence_time  # noqa: E402
from lti_microbots.engine.simulation import prepare_loop, reference_start, simulate  # noqa: E402
from lti_microbots.reports.markdown import markdown_table  # noqa: E402
from lti_microbots.reports.outputs import (  # noqa: E402
    agg_figure,
    command_recorded,
    prepare_out,
    save_figure,
    script_command,
    write_json,
    write_text,
)
from lti_microbots.scenario.load import load_scenario  # noqa: E402

#: (controller, period [s] or None for the scenario's own) of every run.
RUNS = (("backstepping", None), ("tvlqr", None), ("tvlqr", 1e-3), ("tvlqr", 1e-2),
        ("lqg", 1e-2), ("nmpc", 1e-2), ("adaptive", None), ("adaptive", None, "optimal"))
#: Settled means max_i |p_i - p_ri| below this from then on [m] (the convergence time).
SETTLED = 1e-5


def _label(kind, ts, start=None):
    return f"{kind} at {1e3 * ts:g} ms" + (f", {start} start" if start else "")


def _case(s, kind, ts, start=None):
    """The scenario of one controller at one period, from Table I's x0, from ``start``
    (None: the kind's default)."""
    s = s.with_controller(kind=kind)
    s = s if start is None else s.with_reference(start=start)
    return s if ts is None else s.with_simulation(sample_time=ts)


def _row(name, kind, ts, r, noisy: bool, elapsed):
    d = r.summary()
    row = {"scenario": name, "controller": kind, "sample_time": ts, "noise": noisy,
           "start": None, "verdict": r.verdict,
           "final_position_error": d["final_position_error"],
           "tracking_std": d["tracking_std"], "tracking_bias": d["tracking_bias"],
           "tracking_rms": d["tracking_rms"], "saturation_fraction": d["saturation_fraction"],
           "convergence_time": convergence_time(r, SETTLED), "seconds": elapsed}
    for key in ("solve_time", "real_time_factor", "nmpc_failures"):
        if key in d:
            row[key] = d[key]
    return row


def run_scenario(name, duration=None, bar=None):
    """Every run of :data:`RUNS` on ``name`` (Table I's x0), noisy and noise-free."""
    base = load_scenario(name)
    if duration is not None:
        base = base.with_simulation(duration=duration, stats_window=None)
    rows, traces, done = [], {}, set()
    for kind, ts, *start in RUNS:
        start = start[0] if start else None
        if start is not None and duration is not None:
            continue  # a named start joins at 2 s: not in a shortened (--tiny) run
        s = _case(base, kind, ts, start)
        ts = s.simulation.sample_time
        if (kind, ts, start) in done:  # the scenario's own period is one of the listed
            continue
        done.add((kind, ts, start))
        t0 = time.perf_counter()
        plan = prepare_loop(s)
        t_plan = time.perf_counter() - t0
        for noisy in (True, False):
            t0 = time.perf_counter()
            r = simulate(s, plan=plan, noise_std=None if noisy else 0.0)
            rows.append(_row(name, kind, ts, r, noisy, t_plan + time.perf_counter() - t0))
            rows[-1]["start"] = reference_start(s)
            if not noisy:
                traces[_label(kind, ts, start)] = r
            if bar is not None:
                bar(f"{name} {kind}")
                bar(1)
    return rows, traces


def figure2(name, traces, path):
    """Figure 2 from the paper's start: positions vs the reference, errors, inputs."""
    fig = agg_figure((11, 9), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    first = next(iter(traces.values()))
    ref = first.x_ref
    tvlqr = next((r for k, r in traces.items() if k.startswith("tvlqr")), first)
    ax = axes[0]
    for i, color in ((0, "C0"), (1, "C1")):
        ax.plot(tvlqr.t, 1e3 * tvlqr.x[:, i], color=color,
                label=f"p{i + 1}, tvlqr (optimal join from x0, then the reference)")
        ax.plot(first.t, 1e3 * ref[:, i], "--", color=color,
                label=f"p{i + 1} reference of the paper (Lemma 1 from x_r(0))")
    ax.set_ylabel("position [mm]")
    ax.set_title(f"{name}: from Table I's initial state (Figure 2 of the paper, from its "
                 "start), noise-free runs")
    ax.legend(fontsize=8, ncol=2)
    for label, r in traces.items():
        err = np.max(np.abs(r.error[:, :2]), axis=1)
        axes[1].semilogy(r.t, np.maximum(1e3 * err, 1e-9), label=label)
        axes[2].plot(r.t, r.u, label=label, lw=0.8)
    axes[1].axhline(1.0, color="k", lw=0.6, ls=":")
    axes[1].set_ylabel("max_i |p_i - p_ri| [mm]\n(against the reference in force)")
    axes[1].set_title("tracking error (floored at 1e-9 mm); the dotted line is the 1 mm "
                      "of the converged rule", fontsize=9)
    axes[1].legend(fontsize=8, ncol=3)
    axes[2].set_ylabel("input u [T/m]")
    axes[2].set_xlabel("time t [s]")
    axes[2].legend(fontsize=8, ncol=3)
    return save_figure(fig, path)


def _mm(v):
    return "-" if v is None else f"{1e3 * v:.4g}"


def markdown(rows, elapsed):
    lines = ["# sim1 and sim2 from the paper's initial state, under every controller", "",
             "Each controller runs from Table I's x0 with its own default start (backstepping "
             "and adaptive: the paper's reference; tvlqr, lqg, nmpc: an optimal join from x0 "
             "onto the reference, docs/contract.md; adaptive: its filter on the full state, "
             "the position target). Table II's quantity is the tracking std over the "
             "stats window; bias (mean) and RMS stand beside it because the std hides a bias. "
             f"Convergence time: first time after which max_i |p_i - p_ri| < {SETTLED * 1e6:g} "
             "um to the end ('-': never). Errors are taken against the reference in force: "
             "for an optimal start that is the joining plan (which starts at x0, so a run "
             "can be settled at t = 0), then the paper's reference from the join time (2 s) "
             "on, so the final error and the stats window are the paper's. Verdict rule: "
             "converged = completed and max_i |p_i - p_ri| <= 1 mm at the last sample.", ""]
    head = ["scenario", "controller", "Ts [ms]", "noise", "start", "verdict",
            "final max \\|p_i - p_ri\\| [mm]", "std p1, p2 [mm]", "bias p1, p2 [mm]",
            "RMS p1, p2 [mm]", "std v1, v2 [mm/s]", "settled at [s]", "solve time median / "
            "max [ms]", "run [s]"]
    body = []
    for r in rows:
        solve = r.get("solve_time")
        body.append([r["scenario"], r["controller"], f"{1e3 * r['sample_time']:g}",
                     "paper's" if r["noise"] else "none", r["start"], r["verdict"],
                     _mm(r["final_position_error"]),
                     ", ".join(_mm(v) for v in r["tracking_std"][:2]),
                     ", ".join(_mm(v) for v in r["tracking_bias"][:2]),
                     ", ".join(_mm(v) for v in r["tracking_rms"][:2]),
                     ", ".join(_mm(v) for v in r["tracking_std"][2:4]),
                     "-" if r["convergence_time"] is None else f"{r['convergence_time']:.3g}",
                     "-" if solve is None else f"{1e3 * solve['median']:.3g} / "
                     f"{1e3 * solve['max']:.3g}", f"{r['seconds']:.1f}"])
    lines += [markdown_table(head, body), "", f"All runs took {elapsed:.0f} s.", ""]
    return "\n".join(lines)


def main(argv=None):
    """Run the script with ``argv`` (default ``sys.argv[1:]``); the files it writes name it."""
    with command_recorded(script_command("analysis/paper_start_report.py", argv)):
        return _main(argv)


def _main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "reports" / "nonlinear"))
    ap.add_argument("--tiny", action="store_true", help="0.3 s horizons (smoke run, tests)")
    ap.add_argument("--scenario", action="append", choices=("sim1", "sim2"))
    args = ap.parse_args(argv)
    out = prepare_out(args.out)
    names = args.scenario or ["sim1", "sim2"]
    t0 = time.perf_counter()
    rows, figures = [], []
    bar = progress_bar(None, unit="run", desc="paper start")
    try:
        for name in names:
            scenario_rows, traces = run_scenario(name, 0.3 if args.tiny else None, bar)
            rows += scenario_rows
            figures.append(figure2(name, traces, out / f"figure2_{name}.png"))
    finally:
        bar.close()
    elapsed = time.perf_counter() - t0
    write_json(out / "paper_start.json", {"settled_bound_m": SETTLED, "runs": rows,
                                          "elapsed_s": elapsed}, indent=2)
    write_text(out / "paper_start.md", markdown(rows, elapsed))
    print(f"wrote {out / 'paper_start.md'}, {out / 'paper_start.json'} and "
          f"{', '.join(str(f) for f in figures)} in {elapsed:.0f} s")
    return rows


if __name__ == "__main__":
    main()
