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

With ``--confirm-runs M`` (M > 0) a second table gives the rows ``--confirm-rows``
(keys of :data:`KEYS`, default the three ``adapt_target = "gap"`` rows) at one spread
(``--confirm-spread``, default 5 %) on M draws, with the Wilson 95 % interval of the
gap-rule success, to state whether the goal (>= 97 %) is shown: the M draws begin with
the N of the main table (draw i depends only on the seed and i). ``--confirm-seeds``
(default 0) repeats that table on the draws of other study seeds: seed 0's draws are the
ones the gap law's constants were chosen on (docs/adaptive.md), another seed's are not.

Run: ``python analysis/gap_rule_report.py [--runs N] [--spreads S,S,...] [--rows K,K,...]
[--confirm-runs M] [--confirm-spread S] [--confirm-rows K,K,...] [--confirm-seeds K,K,...]
[--out DIR]``.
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

#: short keys for --rows and --confirm-rows, in the order of CONTROLLERS
KEYS = dict(zip(("tvlqr", "tvlqr-int", "tvlqr-int-measured", "adaptive", "adaptive-measured",
                 "adaptive-optimal", "gap", "gap-measured", "gap-optimal"),
                (c[0] for c in CONTROLLERS), strict=True))
CONFIRM_ROWS = ("gap", "gap-measured", "gap-optimal")
#: the goal of issue 19 for the gap rule at 5 % spread
GOAL = 0.97


def variant(scenario, kind, integral, start, target):
    s = scenario.with_controller(kind=kind, integral=integral,
                                 options={"adapt_target": target} if target else {})
    return s.with_reference(start=start) if start else s


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--spreads", default=",".join(f"{s:g}" for s in SPREADS))
    ap.add_argument("--rows", default=",".join(KEYS),
                    help="rows of the main table, keys among " + ", ".join(KEYS))
    ap.add_argument("--confirm-runs", type=int, default=0,
                    help="draws of the confirmation table (0: none)")
    ap.add_argument("--confirm-spread", type=float, default=0.05)
    ap.add_argument("--confirm-rows", default=",".join(CONFIRM_ROWS))
    ap.add_argument("--confirm-seeds", default="0",
                    help="study seeds of the confirmation tables (comma separated)")
    ap.add_argument("--out", default=str(ROOT / "reports" / "robustness"))
    args = ap.parse_args(argv)
    spreads = [float(v) for v in args.spreads.split(",")]
    labels = _labels(ap, "--rows", args.rows)
    confirm = _labels(ap, "--confirm-rows", args.confirm_rows) if args.confirm_runs > 0 else []
    if args.confirm_runs < 0:
        ap.error("--confirm-runs must be >= 0")
    try:
        seeds = [int(v) for v in args.confirm_seeds.split(",")]
    except ValueError:
        ap.error(f"--confirm-seeds = {args.confirm_seeds!r}: must be integers >= 0, "
                 "comma separated")
    if any(v < 0 for v in seeds):
        ap.error(f"--confirm-seeds = {args.confirm_seeds!r}: must be integers >= 0")
    out = Path(args.out)
    t0 = time.perf_counter()
    scenario = load_scenario("sim1")
    plans = {c[0]: prepare_loop(variant(scenario, *c[1:]), kind=c[1]) for c in CONTROLLERS
             if c[0] in labels or c[0] in confirm or c[0] == "adaptive"}
    rows = []
    for s in spreads:
        rows += _rows(scenario, plans, labels, args.runs, s)
    confirm_rows = [r for seed in (seeds if confirm else [])
                    for r in _rows(scenario, plans, confirm, args.confirm_runs,
                                   args.confirm_spread, seed=seed)]
    elapsed = time.perf_counter() - t0
    cmd = script_command("analysis/gap_rule_report.py", argv)
    data = {"command": cmd, "elapsed_s": elapsed, "rows": rows}
    if confirm:
        data["goal"] = GOAL
        data["confirm"] = confirm_rows
    with command_recorded(cmd):
        write_json(out / "gap_rule.json", data)
        write_text(out / "gap_rule.md", render(rows, spreads, args.runs, cmd, elapsed,
                                               labels=labels, confirm=confirm_rows))
    print(f"wrote {out / 'gap_rule.md'} ({elapsed:.0f} s)")
    return rows + confirm_rows


def _labels(ap, flag, text):
    keys = [k.strip() for k in text.split(",") if k.strip()]
    bad = [k for k in keys if k not in KEYS]
    if bad or not keys:
        ap.error(f"{flag}: unknown or no keys {bad} (known: {', '.join(KEYS)})")
    return [KEYS[k] for k in KEYS if k in keys]  # the order of CONTROLLERS


def _rows(scenario, plans, labels, runs, s, seed=0):
    """The floor row and one row per controller label at spread ``s`` on ``runs`` draws
    (study seed ``seed``)."""
    sim = scenario.simulation
    t1 = time.perf_counter()
    inputs = draw_runs(scenario, runs, s, seed=seed)
    nominal_floor, _ = tracking_floor(scenario, inputs, plan=plans["adaptive"])
    p = plans["adaptive"]
    gf = gap_floor(inputs, p.t, p.x_ref, tuple(sim.stats_window), scenario.controller.u_max)
    rows = [{"controller": "floor", "spread": s, "runs": runs, "seed": seed,
             "success_rate": nominal_floor, "gap_success_rate": gf["share"],
             "max_abs_held_u": float(np.max(np.abs(gf["u"]))),
             "gap_floor_failures": np.flatnonzero(~gf["holdable"]).tolist(),
             "elapsed_s": time.perf_counter() - t1}]
    print(f"spread {s:g}, {runs} runs, seed {seed}: floors {nominal_floor:.3f} / {gf['share']:.3f}",
          flush=True)
    for label, kind, integral, start, target in CONTROLLERS:
        if label not in labels:
            continue
        t1 = time.perf_counter()
        r = run_study(variant(scenario, kind, integral, start, target), runs, s,
                      seed=seed, controller=kind, plan=plans[label])
        rows.append({"controller": label, "spread": s, "runs": runs, "seed": seed,
                     "success_rate": r.success_rate, "gap_success_rate": r.gap_success_rate,
                     "interval95": list(r.success_interval),
                     "gap_interval95": list(r.gap_success_interval),
                     "n_contact": r.n_contact,
                     "gap_failures": np.flatnonzero(~r.outputs["gap_success"]).tolist(),
                     "elapsed_s": time.perf_counter() - t1})
        print(f"  {label}: nominal {r.success_rate:.3f}, gap {r.gap_success_rate:.3f}, "
              f"{r.n_contact} contact ({rows[-1]['elapsed_s']:.0f} s)", flush=True)
    return rows


def _pct(v):
    return f"{100 * v:.0f} %"


def _pct1(v):
    return f"{100 * v:.1f} %"


def render(rows, spreads, runs, cmd, elapsed, labels=None, confirm=()) -> str:
    labels = [c[0] for c in CONTROLLERS] if labels is None else labels
    head = ["controller"] + [f"{100 * s:g} %: nominal / gap" for s in spreads]
    table = []
    for label in ["floor"] + list(labels):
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
        markdown_table(head, table), ""] + _render_confirm(confirm))


def _render_confirm(confirm) -> list:
    """One confirmation table per study seed (each group begins with its floor row)."""
    starts = [i for i, r in enumerate(confirm) if r["controller"] == "floor"]
    if not starts:
        return []
    out = []
    for a, b in zip(starts, starts[1:] + [len(confirm)], strict=True):
        out += _render_confirm_seed(confirm[a:b])
    return out


def _render_confirm_seed(confirm) -> list:
    fl = confirm[0]
    n, s, seed = fl["runs"], fl["spread"], fl.get("seed", 0)
    head = ["controller", "gap rule: successes / draws", "rate", "Wilson 95 % interval",
            f"goal >= {_pct(GOAL)}", "contact", "gap failures (draw indices)",
            "failures beyond the gap floor", "nominal rule"]
    beyond = set(fl["gap_floor_failures"])
    k_fl = n - len(beyond)
    table = [["floor (tracking floor / gap floor)", f"{k_fl} / {n} holdable",
              _pct1(fl["gap_success_rate"]), "", "", "", "", "", _pct1(fl["success_rate"])]]
    for r in confirm[1:]:
        lo, hi = r["gap_interval95"]
        k = round(r["gap_success_rate"] * n)
        verdict = ("shown (lower bound above)" if lo >= GOAL else
                   "missed (upper bound below)" if hi < GOAL else "not shown")
        fails = r["gap_failures"]
        table.append([r["controller"], f"{k} / {n}", _pct1(r["gap_success_rate"]),
                      f"{_pct1(lo)} - {_pct1(hi)}", verdict, str(r["n_contact"]),
                      ", ".join(map(str, fails)) if len(fails) <= 20 else f"{len(fails)} draws",
                      f"{len(beyond & set(fails))} of {len(fails)}", _pct1(r["success_rate"])])
    which = ("the draws the gap law's constants (SETTLE_NAMES, SETTLE_RAMP, HOLD_SHARE) were "
             "chosen on, docs/adaptive.md; they begin with the draws of the table above at "
             "that spread, if it has it" if seed == 0 else
             "draws that played no part in choosing the gap law's constants")
    return [f"## The goal at {100 * s:g} % spread on {n} draws, study seed {seed}", "",
            f"The gap-rule goal is >= {_pct(GOAL)} success at 5 % spread. The same study "
            f"(seed {seed}: {which}; draw i depends only on the seed and i) on {n} draws. "
            "The goal is *shown* when the lower bound of "
            "the Wilson 95 % interval is at least the goal, *missed* when the upper bound "
            "is below it, otherwise *not shown* by these draws. *Beyond the gap floor*: "
            "failures on draws whose true plant cannot hold f over the window with |u| <= "
            "u_max at all (the floor row); the others are draws the floor counts holdable.", "",
            markdown_table(head, table), ""]


if __name__ == "__main__":
    main()
