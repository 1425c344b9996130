"""Robustness to the body: parameter spread, identification, blood velocity (adaptive loop).

Writes ``reports/robustness/`` (summary.md, results_<scenario>.json, PNGs) for sim1, sim2 and
the blood-viscosity design (``analysis/scenarios/blood.toml``):

* Monte Carlo success rate against the parameter spread (0.5 to 20 %) per
  controller, every controller on the same draws (study seed 0), with the
  **tracking floor**: the share of draws whose true plant can hold the nominal
  reference at the final sample within 1 mm at all (the gap offset the true
  coefficients force, split evenly; :func:`lti_microbots.controllers.adaptive.replan_offset`
  with the true coefficients);
* the identification of each parameter: the posterior std along the reference
  (linearized, the adaptive prior at 5 %) and the estimation error of one
  closed-loop adaptive run on a plant drawn at 5 % with vf = 5 mm/s, with the
  time after which each error stays within 1 % (vf: 0.05 mm/s);
* the steady offset under vf (mean of p_i - p_ri over the stats window) per
  controller against vf, with the floor of one input (comparison.steady_offset_floor).

The same runs are also scored under the **gap rule** (completed and RMS over the
stats window of p1 - p2 - f <= 1 mm, ``gap_success_*``), against the **gap floor**
(:func:`lti_microbots.studies.montecarlo.gap_floor.gap_floor`); one controller more,
the adaptive loop with ``adapt_target = "gap"`` (measured start), is the one built
for that rule. Every row runs from the start named in its label, else the kind's
default (tvlqr and lqg: the optimal join from x0; adaptive: the reference itself;
backstepping: the paper's reference); the ``start`` column says which.

Run: ``python analysis/robustness_report.py [--runs N] [--spreads S,S,...]
[--scenarios sim1,sim2,blood] [--quick] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from lti_microbots import load_scenario  # noqa: E402
from lti_microbots.controllers.adaptive import (  # noqa: E402
    PARAMETER_NAMES,
    VF_UNIT,
    AdaptiveController,
    AugmentedEKF,
    replan_offset,
)
from lti_microbots.engine.simulation import (  # noqa: E402
    prepare_loop,
    reference_start,
    simulate_batch,
)
from lti_microbots.reports.markdown import markdown_table  # noqa: E402
from lti_microbots.reports.outputs import (  # noqa: E402
    command_recorded,
    save_figure,
    script_command,
    write_json,
    write_text,
)
from lti_microbots.studies.comparison import steady_offset  # noqa: E402
from lti_microbots.studies.montecarlo.gap_floor import gap_floor  # noqa: E402
from lti_microbots.studies.montecarlo.study import draw_runs, run_study  # noqa: E402

SPREADS = (0.005, 0.01, 0.02, 0.05, 0.1, 0.2)
VFS = (2.5e-3, 5e-3, 1e-2)
#: (label, controller kind, scenario changes)
CONTROLLERS = (("adaptive", "adaptive", {}), ("tvlqr", "tvlqr", {}),
               ("adaptive (measured start)", "adaptive", {"start": "measured"}),
               ("tvlqr + integral (measured start)", "tvlqr", {"integral": True,
                                                                "start": "measured"}),
               ("lqg", "lqg", {}), ("backstepping", "backstepping", {}),
               ("adaptive, adapt_target = gap (measured start)", "adaptive",
                {"start": "measured", "adapt_target": "gap"}))
COLORS = {"adaptive": "C3", "adaptive (measured start)": "C4", "tvlqr": "C0",
          "tvlqr + integral (measured start)": "C2",
          "lqg": "C1", "backstepping": "C7",
          "adaptive, adapt_target = gap (measured start)": "C5"}


def variant(scenario, kind, changes):
    opts = {"adapt_target": changes["adapt_target"]} if "adapt_target" in changes else {}
    s = scenario.with_controller(kind=kind, integral=bool(changes.get("integral", False)),
                                 options=opts)
    if "start" in changes and kind != "backstepping":
        s = s.with_reference(start=changes["start"])
    return s


def tracking_floor(scenario, inputs, bound=1e-3, plan=None):
    """Share of drawn plants that can hold the nominal reference at T within ``bound``."""
    plan = prepare_loop(scenario, kind="adaptive") if plan is None else plan
    d = plan.estimator.design
    c = scenario.coefficients
    th = np.zeros((len(inputs), d.m))
    for j, name in enumerate(d.names):
        if name != "vf":
            field, i = name[:-1], int(name[-1]) - 1
            th[:, j] = np.log(getattr(inputs, field)[:, i] / getattr(c, field)[i])
    _, delta = replan_offset(th, d, plan.x_ref[-1], float(plan.feedforward[-1]), iterations=12)
    return float(np.mean(np.abs(delta) / 2 <= bound)), plan


def spread_study(name, scenario, spreads, runs, log, controllers=CONTROLLERS):
    rows, plans = [], {}
    for label, kind, ch in controllers:  # each plan once, shared by the spreads
        try:
            plans[label] = prepare_loop(variant(scenario, kind, ch), kind=kind)
        except Exception as exc:
            plans[label] = exc
    for s in spreads:
        inputs = draw_runs(scenario, runs, s, seed=0)
        floor, _ = tracking_floor(scenario, inputs, plan=plans.get("adaptive"))
        p = plans.get("adaptive")
        gf = gap_floor(inputs, p.t, p.x_ref, tuple(scenario.simulation.stats_window),
                       scenario.controller.u_max)
        rows.append({"controller": "tracking floor", "spread": s, "success_rate": floor,
                     "gap_success_rate": gf["share"], "runs": runs})
        for label, kind, ch in controllers:
            t0 = time.perf_counter()
            try:
                if isinstance(plans[label], Exception):
                    raise plans[label]
                r = run_study(variant(scenario, kind, ch), runs, s, seed=0, controller=kind,
                              plan=plans[label])
                rows.append({"controller": label, "spread": s, "success_rate": r.success_rate,
                             "interval95": list(r.success_interval), "n_contact": r.n_contact,
                             "gap_success_rate": r.gap_success_rate,
                             "gap_interval95": list(r.gap_success_interval),
                             "start": reference_start(variant(scenario, kind, ch), kind),
                             "runs": runs, "elapsed_s": time.perf_counter() - t0})
            except Exception as exc:  # a controller that cannot run here: say so, go on
                rows.append({"controller": label, "spread": s, "error": str(exc)[:200],
                             "runs": runs})
            log(f"{name} spread {s:g} {label}: {rows[-1].get('success_rate')}")
    return rows


class _Recording(AugmentedEKF):
    """The augmented filter keeping its parameter estimates and std at every sample."""

    def start(self, runs):
        super().start(runs)
        self.history, self.sd_history = [], []

    def update(self, k, y):
        out = super().update(k, y)
        self.history.append(self.theta[0].copy())
        self.sd_history.append(self.theta_std[0].copy())
        return out


def identification(name, scenario, *, spread=0.05, vf=5e-3, index=1):
    """Closed-loop identification of one drawn plant (run ``index`` of seed 0) with vf."""
    plan = prepare_loop(scenario, kind="adaptive")
    d = plan.estimator.design
    inp = draw_runs(scenario, index + 1, spread, seed=0).take(index, index + 1)
    c = scenario.coefficients
    true = np.zeros(d.m)
    for j, n in enumerate(d.names):
        true[j] = vf / VF_UNIT if n == "vf" else np.log(
            getattr(inp, n[:-1])[0, int(n[-1]) - 1] / getattr(c, n[:-1])[int(n[-1]) - 1])
    est = _Recording(d)
    rng = np.random.default_rng(0)
    noise = rng.standard_normal((1, plan.t.size, d.H.shape[0])) * np.asarray(
        plan.estimator.std)
    out = simulate_batch(plan, {"a": inp.a, "alpha": inp.alpha, "e": inp.e}, inp.x0, noise,
                         vf=vf, estimator=est, controller=AdaptiveController(plan, est),
                         measurement=d.H, contact_distance=inp.contact_distance)
    th = np.array(est.history)
    t = plan.t[:th.shape[0]]
    err = np.abs(th - true)
    target = np.array([0.05 if n == "vf" else 0.01 for n in d.names])
    times = []
    for j in range(d.m):
        bad = np.flatnonzero(~(err[:, j] <= target[j]))
        times.append(None if bad.size and bad[-1] == t.size - 1 else
                     float(t[bad[-1] + 1]) if bad.size else 0.0)
    ident = plan.estimator.identifiability
    return {"status": out["status"][0], "t": t, "error": err, "true": true.tolist(),
            "final_estimate": th[-1].tolist(), "time_to_1pct": dict(zip(d.names, times,
                                                                           strict=True)),
            "reference": ident, "names": d.names,
            "reference_std": _reference_std(plan)}


def _reference_std(plan):
    from lti_microbots.estimation.identifiability import identifiability

    d = plan.estimator.design
    return identifiability(d, plan.t, plan.x_ref, plan.feedforward).std


def vf_study(name, scenario, vfs, log, controllers=CONTROLLERS):
    rows = []
    for label, kind, ch in controllers:
        if kind == "backstepping":
            continue
        for vf in vfs:
            try:
                o = steady_offset(variant(scenario, kind, ch), kind, vf=vf,
                                  integral=bool(ch.get("integral", False)))
            except Exception as exc:
                o = {"vf": vf, "error": str(exc)[:200]}
            o["start"] = reference_start(variant(scenario, kind, ch), kind)
            o["controller"] = label
            rows.append(o)
            log(f"{name} vf {vf:g} {label}: {o.get('offset')}")
    return rows


def plot_spread(name, rows, path):
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for label in ["tracking floor"] + [c[0] for c in CONTROLLERS]:
        sel = sorted((r for r in rows if r["controller"] == label and "success_rate" in r),
                     key=lambda r: r["spread"])
        if not sel:
            continue
        x = np.array([r["spread"] for r in sel]) * 100
        y = np.array([r["success_rate"] for r in sel]) * 100
        if label == "tracking floor":
            ax.plot(x, y, "k--", label="tracking floor (any controller)")
            continue
        lo = np.array([r["interval95"][0] for r in sel]) * 100
        hi = np.array([r["interval95"][1] for r in sel]) * 100
        ax.errorbar(x, y, yerr=[y - lo, hi - y], marker="o", capsize=3, label=label,
                    color=COLORS[label])
    ax.set_xscale("log")
    ax.set_xlabel("relative spread of the design parameters [%]")
    ax.set_ylabel("success rate [%] (final max |p_i - p_ri| <= 1 mm)")
    ax.set_title(f"{name}: Monte Carlo success against parameter spread (same draws)")
    ax.set_ylim(-3, 103)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def plot_identification(name, ident, path):
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    names = ident["names"]
    t = ident["t"]
    ref_std = ident["reference_std"]
    for j, n in enumerate(names):
        scale = 1.0 if n == "vf" else 100.0
        unit_lbl = "mm/s" if n == "vf" else "%"
        axes[0].semilogy(t[:ref_std.shape[0]], ref_std[:t.size, j] * scale,
                         label=f"{n} [{unit_lbl}]")
        axes[1].semilogy(t, np.maximum(ident["error"][:, j] * scale, 1e-6),
                         label=f"{n} [{unit_lbl}]")
    for ax in axes:
        ax.axhline(1.0, color="k", ls=":", lw=1)
        ax.set_xlabel("time [s]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
    axes[0].set_ylabel("posterior std along the reference [% or mm/s]")
    axes[0].set_title("linearized along the reference (prior at 5 %)")
    axes[1].set_ylabel("|estimate - truth| [% or mm/s]")
    axes[1].set_title("one closed-loop run, 5 % draw, vf = 5 mm/s")
    axes[1].axhline(5.0, color="grey", ls=":", lw=1)
    fig.suptitle(f"{name}: identification (dotted: 1 % / 1 mm/s; grey: 5 mm/s)")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def plot_vf(name, rows, path):
    fig, ax = plt.subplots(figsize=(7, 4.2))
    labels = sorted({r["controller"] for r in rows}, key=[c[0] for c in CONTROLLERS].index)
    floor = None
    for label in labels:
        sel = sorted((r for r in rows if r["controller"] == label and r.get("offset")),
                     key=lambda r: r["vf"])
        if sel:
            ax.loglog([r["vf"] * 1e3 for r in sel], [r["offset"] * 1e3 for r in sel], "o-",
                      label=label, color=COLORS[label])
        floor = floor or [r for r in rows if r.get("floor")]
    if floor:
        f = sorted({(r["vf"], r["floor"]) for r in floor})
        ax.loglog([v * 1e3 for v, _ in f], [x * 1e3 for _, x in f], "k--",
                  label="floor of one input")
    ax.axhline(0.05, color="grey", ls=":", label="goal 0.05 mm")
    ax.set_xlabel("blood velocity vf [mm/s]")
    ax.set_ylabel("steady offset max_i |mean(p_i - p_ri)| [mm]")
    ax.set_title(f"{name}: steady offset under a constant blood velocity")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def _pct(v):
    return "-" if v is None else f"{100 * v:.0f} %"


def _spread_table(rows, spreads, key, floor_label):
    """One row per controller (its start in force), one column per spread, of ``key``."""
    head = ["controller", "start"] + [f"{s * 100:g} %" for s in spreads]
    table = []
    for label in ["tracking floor"] + [c[0] for c in CONTROLLERS]:
        mine = [r for r in rows if r["controller"] == label]
        if not mine or (label == "tracking floor" and not any(key in r for r in mine)):
            continue
        cells = [floor_label if label == "tracking floor" else label,
                 "" if label == "tracking floor" else next(
                     (r["start"] for r in mine if "start" in r), "-")]
        for s in spreads:
            r = next((r for r in mine if r["spread"] == s), None)
            if r is None or r.get(key) is None:
                cells.append("error" if r is not None and "error" in r else "-")
            else:
                c = _pct(r[key])
                if r.get("n_contact"):
                    c += f" ({r['n_contact']} contact)"
                cells.append(c)
        table.append(cells)
    return markdown_table(head, table)


def readme(results):
    lines = ["# Robustness: parameter spread, identification, blood velocity", "",
             "Each section says the size it was run at and its time on this shared 2-core "
             "machine. Every number comes from the `results_<scenario>.json` beside this file. "
             "The loop and its rules: docs/adaptive.md.", ""]
    for name, res in results.items():
        spreads = res["spreads"]
        lines += [f"## {name}", "", f"`{res['command']}` ({res['elapsed_s']:.0f} s).", ""]
        rows = res["spread"]
        lines += [f"Monte Carlo success ({res['runs']} runs per spread, study seed 0, the same "
                  "draws for every controller; the floor is the share of draws whose true "
                  "plant can hold the nominal reference at the final sample within 1 mm):", "",
                  _spread_table(rows, spreads, "success_rate", "tracking floor"), "",
                  f"![success against spread, {name}](success_{name}.png)", ""]
        if any("gap_success_rate" in r for r in rows):
            lines += ["The same runs under the gap rule (completed and RMS over the stats "
                      "window of p1 - p2 - f <= 1 mm; the floor is the gap floor, the share "
                      "of draws whose true plant can hold f over the window with |u| <= "
                      "u_max). sim1 on more draws, and every start of the adaptive loops: "
                      "`gap_rule.md` beside this file.", "",
                      _spread_table(rows, spreads, "gap_success_rate", "gap floor"), ""]
        ident = res["identification"]
        ref = {p["name"]: p for p in ident["reference"]["parameters"]}
        trows = [[n, f"{ref[n]['prior_std'] * (1 if n == 'vf' else 100):.3g}",
                  f"{ref[n]['final_std'] * (1 if n == 'vf' else 100):.3g}",
                  "-" if ref[n]["time_to_target"] is None else f"{ref[n]['time_to_target']:.3g}",
                  "yes" if ref[n]["identifiable"] else "no",
                  "never" if ident["time_to_1pct"][n] is None
                  else f"{ident['time_to_1pct'][n]:.3g}"] for n in ident["names"]]
        lines += ["Identification (log coefficients in %, vf in mm/s). *Along the reference*: "
                  "the linearized filter from the 5 % prior (`time to 1 %`: its std stays "
                  "<= 1 % / 0.05 mm/s). *Closed loop*: one run on draw 1 of the 5 % study with "
                  f"vf = 5 mm/s ({ident['status']}); the time after which |estimate - truth| "
                  "stays within 1 % (vf: 0.05 mm/s).", "",
                  markdown_table(["parameter", "prior std", "final std (ref.)",
                                  "time to 1 % (ref.) [s]", "identified (ref.)",
                                  "closed loop: time to 1 % [s]"], trows), "",
                  f"Fisher information rank along the reference: "
                  f"{ident['reference']['fisher_rank']} of {len(ident['names'])}.", "",
                  f"![identification, {name}](identification_{name}.png)", ""]
        vrows = [[r["controller"], r.get("start", "-"), f"{r['vf'] * 1e3:g}",
                  "-" if r.get("offset") is None else f"{r['offset'] * 1e3:.3g}",
                  "-" if r.get("floor") is None else f"{r['floor'] * 1e3:.3g}"]
                 for r in res["vf"]]
        lines += ["Steady offset under vf (noise-free run, mean over the stats window):", "",
                  markdown_table(["controller", "start", "vf [mm/s]", "offset [mm]",
                                  "floor [mm]"],
                                 vrows), "", f"![offset under vf, {name}](vf_{name}.png)", ""]
    return "\n".join(lines) + "\n"


def _clean(o):
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items() if k not in ("t", "error",
                                                                 "reference_std")}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, (np.floating, float)):
        return None if not np.isfinite(o) else float(o)
    if isinstance(o, np.ndarray):
        return _clean(o.tolist())
    if isinstance(o, (np.integer,)):
        return int(o)
    return o


def main(argv=None):
    """Run the script with ``argv`` (default ``sys.argv[1:]``); the files it writes name it.

    Every Markdown, JSON and PNG file is written through :mod:`lti_microbots.reports.outputs`
    (atomically, with the provenance line of :mod:`lti_microbots.base.provenance` naming
    ``python analysis/robustness_report.py ARGS``).
    """
    with command_recorded(script_command("analysis/robustness_report.py", argv)):
        return _main(argv)


def _main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=100, help="Monte Carlo runs per spread")
    ap.add_argument("--sim2-runs", type=int, default=None,
                    help="runs per spread for sim2 (5x the samples of sim1; default --runs)")
    ap.add_argument("--spreads", type=lambda s: tuple(float(v) for v in s.split(",")),
                    default=SPREADS)
    ap.add_argument("--scenarios", default="sim1,sim2,blood")
    ap.add_argument("--vfs", type=lambda s: tuple(float(v) for v in s.split(",")),
                    default=VFS, help="blood velocities [m/s] of the offset study")
    ap.add_argument("--quick", action="store_true", help="sim1 only, 0.4 s, 2 spreads")
    ap.add_argument("--out", default=str(ROOT / "reports" / "robustness"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    progress = out / "progress.log"
    progress.write_text("")

    def log(msg):
        with progress.open("a") as fh:
            fh.write(f"{time.strftime('%H:%M:%S')} {msg}\n")

    all_s = {"sim1": lambda: load_scenario("sim1"), "sim2": lambda: load_scenario("sim2"),
             "blood": lambda: load_scenario(ROOT / "analysis" / "scenarios" / "blood.toml")}
    scenarios = {n: all_s[n]() for n in args.scenarios.split(",")}
    vfs, controllers = args.vfs, CONTROLLERS
    if args.quick:
        scenarios = {"sim1": scenarios.get("sim1", all_s["sim1"]()).with_simulation(
            duration=0.2, stats_window=(0.1, 0.2))}
        args.spreads = (0.05,)
        vfs, controllers = (5e-3,), CONTROLLERS[:2]
    results = {}
    for name, s in scenarios.items():
        t0 = time.perf_counter()
        runs = args.sim2_runs if (name == "sim2" and args.sim2_runs) else args.runs
        res = {"spread": spread_study(name, s, args.spreads, runs, log, controllers),
               "identification": identification(name, s),
               "vf": vf_study(name, s, vfs, log, controllers), "runs": runs}
        plot_spread(name, res["spread"], out / f"success_{name}.png")
        plot_identification(name, res["identification"], out / f"identification_{name}.png")
        plot_vf(name, res["vf"], out / f"vf_{name}.png")
        res.update({"spreads": list(args.spreads), "elapsed_s": time.perf_counter() - t0,
                    "command": "python analysis/robustness_report.py --scenarios "
                               f"{name} --runs {runs} --spreads "
                               + ",".join(f"{v:g}" for v in args.spreads) + " --vfs "
                               + ",".join(f"{v:g}" for v in vfs)
                               + (" --quick" if args.quick else "")})
        results[name] = res
        write_json(out / f"results_{name}.json",
                   _clean({"parameters": list(PARAMETER_NAMES), **res}), indent=1)
        log(f"{name} done")
    collected = {}
    order = ["sim1", "sim2", "blood"]
    for f in sorted(out.glob("results_*.json"),
                    key=lambda p: (order.index(p.stem[8:]) if p.stem[8:] in order else 9,
                                   p.stem)):
        collected[f.stem[8:]] = json.loads(f.read_text())
    write_text(out / "summary.md", readme(collected))
    progress.unlink(missing_ok=True)
    return results


if __name__ == "__main__":
    main()
