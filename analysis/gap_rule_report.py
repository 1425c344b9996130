"""Success under the nominal rule and the gap rule, with both floors (issue 19, item 6).

Writes ``reports/robustness/gap_rule.md`` and ``gap_rule.json``: on sim1, per spread
(default 1, 2 and 5 %), every controller on the same draws (study seed 0):

* the **nominal rule**: completed and final max_i |p_i - p_ri| <= 1 mm;
* the **gap rule**: completed and RMS over the stats window of (p1 - p2 - f) <= 1 mm
  (:func:`lti_microbots.studies.montecarlo.results.gap_success_mask`);
* the **tracking floor** (nominal rule: the share of draws whose true plant can
  hold the nominal reference at T within 1 mm, the gap offset split evenly) and
  the **gap floor** (gap rule: the share whose true plant holds the commanded gap
  over the window with |u| <= u_max, :func:`lti_microbots.studies.montecarlo.gap_floor.gap_floor`).

Run: ``python analysis/gap_rule_report.py [--runs N] [--spreads S,S,...] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "analysis"))

from robustness_report import tracking_floor  # noqa: E402

from lti_microbots import load_scenario  # noqa: E402
from lti_microbots.engine.simulation import prepare_loop  # noqa: E402
from lti_microbots.reports.markdown import markdown_table  # noqa: E402
from lti_microbots.reports.outputs import (  # noqa: E402
    command_recorded,
    script_command,
    write_json,
    write_text,
)
from lti_microbots.studies.montecarlo.gap_floor import gap_floor  # noqa: E402
from lti_microbots.studies.montecarlo.study import draw_runs, run_study  # noqa: E402

SPREADS = (0.01, 0.02, 0.05)
#: (label, kind, integral, [reference] start (None: the kind's default: tvlqr's is the
#: optimal join from x0, adaptive's the reference itself), adapt_target)
CONTROLLERS = (
    ("tvlqr", "tvlqr", False, None, None),
    ("tvlqr + integral", "tvlqr", True, None, None),
    ("tvlqr + integral (measured start)", "tvlqr", True, "measured", None),
    ("adaptive", "adaptive", False, None, None),
    ("adaptive (measured start)", "adaptive", False, "measured", None),
    ("adaptive (optimal start)", "adaptive", False, "optimal", None),
    ("adaptive, adapt_target = gap", "adaptive", False, None, "gap"),
    ("adaptive, adapt_target = gap (measured start)", "adaptive", False, "measured", "gap"),
    ("adaptive, adapt_target = gap (optimal start)", "adaptive", False, "optimal", "gap"),
)


def variant(scenario, kind, integral, start, target):
    s = scenario.with_controller(kind=kind, integral=integral,
                                 options={"adapt_target": target} if target else {})
    return s.with_reference(start=start) if start else s


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--spreads", default=",".join(f"{s:g}" for s in SPREADS))
    ap.add_argument("--out", default=str(ROOT / "reports" / "robustness"))
    args = ap.parse_args(argv)
    spreads = [float(v) for v in args.spreads.split(",")]
    out = Path(args.out)
    t0 = time.perf_counter()
    scenario = load_scenario("sim1")
    plans = {c[0]: prepare_loop(variant(scenario, *c[1:]), kind=c[1]) for c in CONTROLLERS}
    sim = scenario.simulation
    rows = []
    for s in spreads:
        inputs = draw_runs(scenario, args.runs, s, seed=0)
        nominal_floor, _ = tracking_floor(scenario, inputs, plan=plans["adaptive"])
        p = plans["adaptive"]
        gf = gap_floor(inputs, p.t, p.x_ref, tuple(sim.stats_window), scenario.controller.u_max)
        rows.append({"controller": "floor", "spread": s, "runs": args.runs,
                     "success_rate": nominal_floor, "gap_success_rate": gf["share"],
                     "max_abs_held_u": float(np.max(np.abs(gf["u"])))})
        print(f"spread {s:g}: floors {nominal_floor:.2f} / {gf['share']:.2f}", flush=True)
        for label, kind, integral, start, target in CONTROLLERS:
            t1 = time.perf_counter()
            r = run_study(variant(scenario, kind, integral, start, target), args.runs, s,
                          seed=0, controller=kind, plan=plans[label])
            rows.append({"controller": label, "spread": s, "runs": args.runs,
                         "success_rate": r.success_rate, "gap_success_rate": r.gap_success_rate,
                         "interval95": list(r.success_interval),
                         "gap_interval95": list(r.gap_success_interval),
                         "n_contact": r.n_contact,
                         "gap_failures": np.flatnonzero(~r.outputs["gap_success"]).tolist(),
                         "elapsed_s": time.perf_counter() - t1})
            print(f"  {label}: nominal {r.success_rate:.2f}, gap {r.gap_success_rate:.2f}, "
                  f"{r.n_contact} contact ({rows[-1]['elapsed_s']:.0f} s)", flush=True)
    elapsed = time.perf_counter() - t0
    cmd = script_command("analysis/gap_rule_report.py", argv)
    with command_recorded(cmd):
        write_json(out / "gap_rule.json", {"command": cmd, "elapsed_s": elapsed, "rows": rows})
        write_text(out / "gap_rule.md", render(rows, spreads, args.runs, cmd, elapsed))
    print(f"wrote {out / 'gap_rule.md'} ({elapsed:.0f} s)")
    return rows


def _pct(v):
    return f"{100 * v:.0f} %"


def render(rows, spreads, runs, cmd, elapsed) -> str:
    head = ["controller"] + [f"{100 * s:g} %: nominal / gap" for s in spreads]
    table = []
    for label in ["floor"] + [c[0] for c in CONTROLLERS]:
        line = ["floor (tracking floor / gap floor)" if label == "floor" else label]
        for s in spreads:
            r = next(x for x in rows if x["controller"] == label and x["spread"] == s)
            cell = f"{_pct(r['success_rate'])} / {_pct(r['gap_success_rate'])}"
            if r.get("n_contact"):
                cell += f" ({r['n_contact']} contact)"
            line.append(cell)
        table.append(line)
    return "\n".join([
        "# Nominal rule and gap rule on sim1", "",
        f"Generated by `{cmd}` ({elapsed:.0f} s on the shared 2-core machine); do not edit "
        "by hand. Numbers: `gap_rule.json` beside this file. Rules and floors: "
        "docs/adaptive.md.", "",
        f"Monte Carlo success, {runs} runs per spread, study seed 0, the same draws for "
        "every controller. *Nominal*: completed and final max_i |p_i - p_ri| <= 1 mm. "
        "*Gap*: completed and the RMS over the stats window [3, 5] s of (p1 - p2 - f) "
        "<= 1 mm. Floors: the share of draws whose true plant can meet the rule at all "
        "(nominal: hold the nominal reference at T within 1 mm, the gap offset split "
        "evenly; gap: hold f over the window with |u| <= u_max). Start: the kind's default "
        "when not named (tvlqr: the optimal join from x0 onto the reference; adaptive: the "
        "reference itself from x0, 2 mm and 200 mm/s off).", "",
        markdown_table(head, table), ""])


if __name__ == "__main__":
    main()
