"""Monte Carlo robustness reports for sim1 and sim2 into ``reports/montecarlo/``.

For each scenario and each spread (0, i.e. the nominal plant with noise only,
then 0.5 %, 1 %, 2 %, and the headline 5 %, 10 %, 20 %) runs a study with
:func:`lti_microbots.studies.montecarlo.study.run_study` and writes its Markdown, JSON,
histograms and worst-run scenario files, then ``summary.md`` (summary tables)
and ``success_vs_spread.png`` (both scenarios).

Run: ``python analysis/montecarlo_reports.py [--runs-sim1 N] [--runs-sim2 N]
[--workers N] [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from lti_microbots.engine.simulation import prepare_loop  # noqa: E402
from lti_microbots.reports import montecarlo as mr  # noqa: E402
from lti_microbots.reports.markdown import markdown_table  # noqa: E402
from lti_microbots.reports.outputs import command_recorded, script_command, write_json, write_text  # noqa: E402
from lti_microbots.scenario.load import load_scenario  # noqa: E402
from lti_microbots.studies.montecarlo import study as mc  # noqa: E402

SPREADS = (0.0, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2)
HEADLINE = (0.05, 0.1, 0.2)


def pct(v, digits=1):
    return "n/a" if v is None else f"{100 * v:.{digits}f} %"


def mm(v, digits=3):
    return "n/a" if v is None else f"{v * 1e3:.{digits}g}"


def main(argv=None):
    """Run the script with ``argv`` (default ``sys.argv[1:]``); the files it writes name it.

    Every Markdown, JSON and PNG file is written through :mod:`lti_microbots.reports.outputs`
    (atomically, with the provenance line of :mod:`lti_microbots.base.provenance` naming
    ``python analysis/montecarlo_reports.py ARGS``).
    """
    with command_recorded(script_command("analysis/montecarlo_reports.py", argv)):
        return _main(argv)


def _main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs-sim1", type=int, default=1000)
    ap.add_argument("--runs-sim2", type=int, default=500)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="20 runs, headline spreads only")
    ap.add_argument("--scenarios", default="sim1,sim2")
    ap.add_argument("--spreads", default=None, help="comma-separated (default: all)")
    ap.add_argument("--out", default=str(ROOT / "reports" / "montecarlo"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    spreads = HEADLINE if args.quick else SPREADS
    if args.spreads:
        spreads = tuple(float(s) for s in args.spreads.split(","))
    t_all = time.perf_counter()
    wanted = args.scenarios.split(",")
    for name, runs in (("sim1", args.runs_sim1), ("sim2", args.runs_sim2)):
        if name not in wanted:
            continue
        runs = 20 if args.quick else runs
        scenario = load_scenario(name)
        plan = prepare_loop(scenario)
        for spread in spreads:
            res = mc.run_study(scenario, runs, spread, seed=args.seed, workers=args.workers,
                               plan=plan)
            mr.write_study_files(res, out, csv=False)
            print(f"{name} spread {spread:g}: success {100 * res.success_rate:.1f} % "
                  f"({res.n_contact} contact) in {res.elapsed:.1f} s", flush=True)
    elapsed = time.perf_counter() - t_all
    summaries = []  # every study in the directory made with this seed (earlier runs too)
    for path in sorted(out.glob("*_montecarlo.json")):
        d = json.loads(path.read_text())
        if d["seed"] == args.seed and not d["x0_spread"]:
            summaries.append(d)
    summaries.sort(key=lambda d: (d["scenario"], d["spread"]))
    elapsed = sum(d["elapsed_s"] for d in summaries)
    mr.plot_success_vs_spread(summaries, out / "success_vs_spread.png",
                              title="Success rate vs spread (controller nominal)")
    keys = ("scenario", "spread", "runs", "success_rate", "success_interval95", "n_contact",
            "success_rate_by_bound", "final_position_error", "tracking_std",
            "saturation_fraction", "elapsed_s")
    write_json(out / "summary.json",
               {"elapsed_s": elapsed, "loadavg": list(os.getloadavg()),
                "studies": [{k: s[k] for k in keys} for s in summaries]}, indent=2)
    write_text(out / "summary.md", readme(summaries, elapsed, args))
    print(f"wrote {out} in {elapsed:.0f} s")


def readme(summaries, elapsed, args) -> str:
    first = summaries[0]
    lines = [
        "# Monte Carlo robustness of the nominal controller (sim1, sim2)", "",
        f"Total run time of the studies {elapsed:.0f} s on this machine, shared with other "
        "jobs.",
        "",
        "The controller keeps the scenario's nominal model (reference, u_r and gains); each "
        "run's true plant has its physical parameters drawn around nominal, with its own "
        "measurement noise (the scenario's, 1e-4 SI on all four states) from the nominal "
        "initial state.", "",
        f"* **Distribution**: {first['distribution']}. Spread 0 is the nominal plant "
        "(noise only).",
        f"* **Success rule**: {first['success_rule']}.",
        "* Seeds: run i of the study with seed K uses `SeedSequence(K, spawn_key=(i,))`; "
        f"study seed {args.seed}.",
        "* Each study has its own page (`<scenario>_s<spread>_montecarlo.md`) with "
        "histograms and the worst runs as replayable scenario files "
        "(`<scenario>_s<spread>_run<i>.toml`, replay with "
        "`lti_microbots.studies.montecarlo.study.replay_run(\"sim1\", path)`).", "",
        "![success rate vs spread](success_vs_spread.png)", "",
        "## Success rate (bound 1 mm)", ""]
    rows = []
    for s in summaries:
        lo, hi = s["success_interval95"]
        fpe = s["final_position_error"]
        ts = s["tracking_std"]
        stem = f"{s['scenario']}_s{s['spread']:g}_montecarlo.md"
        rows.append([f"[{s['scenario']}]({stem})", pct(s["spread"], 1), str(s["runs"]),
                     f"**{pct(s['success_rate'])}** [{pct(lo)}, {pct(hi)}]",
                     pct(s["n_contact"] / s["runs"]), mm(fpe["median"]),
                     f"{mm(fpe['p5'])} to {mm(fpe['p95'])}",
                     mm(ts["median"][0] if ts["count"] else None),
                     f"{s['saturation_fraction']['mean']:.3f}", f"{s['elapsed_s']:.1f}"])
    lines.append(markdown_table(
        ["scenario", "spread", "runs", "success [95 % CI]", "contact", "final pos. err. "
         "median [mm]", "5-95 % [mm]", "std p1 median [mm]", "mean saturation", "time [s]"],
        rows))
    lines += ["", "## Success rate by position bound", ""]
    bounds = [b["bound"] for b in first["success_rate_by_bound"]]
    rows = [[s["scenario"], pct(s["spread"], 1)]
            + [pct(b["success_rate"]) for b in s["success_rate_by_bound"]] for s in summaries]
    lines.append(markdown_table(["scenario", "spread"] + [f"{b * 1e3:g} mm" for b in bounds],
                                rows))
    lines += ["", "## Reading", "",
              "* Spread 0 shows what noise alone does to the nominal loop: sim1 ends within "
              "a fraction of a millimetre; sim2's slow transient (see `reports/"
              "reproduction.md`) leaves it millimetres off at t = 5 s even on the nominal "
              "plant, so at a 1 mm bound sim2 fails for reasons unrelated to the parameter "
              "spread (the by-bound table shows the looser bounds).",
              "* The loop controls the gap only through the dipole interaction (an "
              "authority that falls like (p1 - p2)^-5) and the difference alpha1 - alpha2, "
              "so a percent-level mismatch of the true alpha_i, a_i against the nominal "
              "ones, which the controller feeds forward in u_r, already moves the final "
              "positions by millimetres: the design has little robustness to parametric "
              "uncertainty, which is the open problem the paper closes on.",
              "* Contact runs are failures and are counted, never dropped; the worst runs "
              "(contact first) are listed with their parameters on each study page.", ""]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
