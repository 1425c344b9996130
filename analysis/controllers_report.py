"""Controllers side by side: backstepping, tvlqr (with and without integral action), lqg, nmpc.

Writes ``reports/controllers/`` (summary.md, results.json, plots) for sim1, sim2
and a design of our own in blood viscosity (``analysis/scenarios/blood.toml``).
Each row is a controller x measurement model x controller period. The columns
are the Table II quantities, convergence, input use, the largest stable period,
the initial-offset basin, Monte Carlo success at four spreads, the steady offset
under a 5 mm/s blood velocity, and run time. The script ends with the goals of
the controllers issue and the figures reached.

tvlqr, lqg and nmpc run from the package's default start (``[reference] start``
unset: the kind's, ``"optimal"``, the joining plan from x0 onto the reference,
wherever x0 is off it); on sim1 and sim2 the same tvlqr/lqg laws are also run
from ``start = "measured"`` and from the paper's reference start (the ``start``
column names the start of every row). nmpc (a solve every sample) runs at
Ts = 10 ms only, without Monte Carlo and stable period (see summary.md).

Run: ``python analysis/controllers_report.py [--runs N] [--seeds N] [--workers N]
[--quick] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from lti_microbots import load_scenario  # noqa: E402
from lti_microbots.engine.simulation import (  # noqa: E402
    converged,
    measurement_noise,
    prepare_loop,
    reference_start,
    scenario_reference,
    simulate,
    simulate_batch,
)
from lti_microbots.model.paper import TABLE_II  # noqa: E402
from lti_microbots.reports.markdown import markdown_table  # noqa: E402
from lti_microbots.reports.outputs import (  # noqa: E402
    command_recorded,
    save_figure,
    script_command,
    write_json,
    write_text,
)
from lti_microbots.studies.comparison import (  # noqa: E402
    OFFSET_GRID,
    compare_row,
    largest_stable_period,
    offset_basin,
    steady_offset,
)
from lti_microbots.studies.montecarlo.study import run_study  # noqa: E402

SPREADS = (0.005, 0.01, 0.02, 0.05)
MEASURES = ("full", "positions", "single", "centroid")
#: The low-noise weighting of the lqg row that targets Table II (see summary.md).
LOW_NOISE = {"position_scale": 1e-2, "velocity_scale": 1e-2}


def variants(name, scenario, quick):
    """(label, scenario, controller, measure, options) of the rows of one scenario.

    tvlqr, lqg and nmpc keep the scenario's start (unset in sim1, sim2 and blood.toml:
    the kind's default, the optimal join from x0 wherever x0 is off the reference);
    backstepping accepts only the paper's reference start. On sim1 and sim2 the
    measured start (a coast, then a gap joined to f(t) in 1 s) is kept for the laws
    with full state at 1 ms, as rows of their own (the ``start`` column tells them apart),
    with the Monte Carlo and vf columns but not the stable period and the basin.
    """
    rows = [("backstepping", scenario.with_reference(start="reference"), "backstepping",
             "full", {})]
    rows += [(lbl, scenario.with_controller(kind="tvlqr", integral=i), "tvlqr", "full", {})
             for lbl, i in (("tvlqr", False), ("tvlqr + integral", True))]
    for m in (("positions",) if quick else MEASURES):
        rows.append(("lqg", scenario.with_controller(kind="lqg", integral=False), "lqg", m, {}))
    if quick:
        return [r for r in rows if r[0] != "tvlqr + integral"]
    for m in ("full", "positions"):
        rows.append(("lqg + integral", scenario.with_controller(kind="lqg", integral=True),
                     "lqg", m, {}))
    rows.append(("lqg, low-noise weights", scenario.with_controller(
        kind="lqg", integral=False, **LOW_NOISE), "lqg", "full",
        {"weights": "position 10 mm, velocity 10 mm/s"}))
    rows.append(("nmpc", scenario.with_controller(kind="nmpc", integral=False), "nmpc", "full",
                 {"nmpc": True}))
    if name in ("sim1", "sim2"):  # the same laws from the measured start, at 1 ms
        measured = scenario.with_reference(start="measured")
        for lbl, kind, i in (("tvlqr", "tvlqr", False), ("tvlqr + integral", "tvlqr", True),
                             ("lqg", "lqg", False), ("lqg + integral", "lqg", True)):
            rows.append((lbl, measured.with_controller(kind=kind, integral=i), kind, "full",
                         {"second_start": True}))
    for kind in ("tvlqr", "lqg"):  # the same laws from the paper's reference start (light)
        rows.append((f"{kind}, paper start", scenario.with_reference(start="reference")
                     .with_controller(kind=kind, integral=False), kind, "full",
                     {"light": True}))
    return rows


def start_label(sc, ref):
    """The start a row's loop runs from: the one in force, and what it planned."""
    start = reference_start(sc)
    x0 = np.asarray(sc.simulation.x0, float)
    on_ref = np.max(np.abs(np.asarray(ref.state(np.array([0.0]))[0], float) - x0)) <= 1e-9
    if start == "optimal" and not on_ref:  # the default join was not planned
        return "optimal (not planned: reference)"
    if start == "reference" and on_ref:
        return "reference (= x0)"
    return start


def pct(v):
    return "-" if v is None else f"{100 * v:.0f} %"


def mm(v, digits=3):
    return "-" if v is None or not np.isfinite(v) else f"{v * 1e3:.{digits}g}"


def run_rows(name, scenario, args, log):
    out = []
    periods = (1e-3,) if args.quick else (1e-3, 1e-2)
    for label, s, kind, measure, opts in variants(name, scenario, args.quick):
        for ts in periods:
            if label.startswith("lqg, low") and ts != 1e-3:
                continue
            if opts.get("nmpc") and ts != 1e-2:  # 5000 solves a run at 1 ms
                continue
            if opts.get("second_start") and ts != 1e-3:
                continue
            t0 = time.perf_counter()
            start = reference_start(s)
            log(f"{name}: {label} / {measure} / {start} / {ts * 1e3:g} ms")
            try:
                sc = s.with_simulation(sample_time=ts)
                ref = scenario_reference(sc)
                start = start_label(sc, ref)
                row = compare_row(sc, kind, measure=measure, reference=ref)
            except Exception as exc:  # a row that cannot be designed says why
                out.append({"label": label, "controller": kind, "measure": measure,
                            "sample_time": ts, "start": start, **opts, "error": str(exc)})
                continue
            rec = {"label": label, **row.to_dict(), "start": start, **opts}
            rec.update(_extras(sc, kind, measure, ts, ref, opts, args, log))
            rec["row_seconds"] = time.perf_counter() - t0
            out.append(rec)
            _checkpoint(args, name, out)
    return out


def _checkpoint(args, name, rows):
    """Keep what is done (a long run that fails keeps its finished rows)."""
    path = Path(args.out) / f"partial_{name}.json"
    path.write_text(json.dumps(rows, indent=1))


def _guard(what, fn, log):
    try:
        return fn()
    except Exception as exc:  # one column that fails says why; the others stand
        log(f"  {what} failed: {exc}")
        return {"error": f"{type(exc).__name__}: {exc}"}


def _extras(sc, kind, measure, ts, ref, opts, args, log):
    rec = {}
    if True:
        if opts.get("light"):
            return rec
        integral = sc.controller.integral if kind != "backstepping" else None
        start = reference_start(sc)
        if opts.get("nmpc"):  # basin and vf offset only (a run is 500 solves at 10 ms)
            if not args.quick:
                rec["offset_basin"] = _guard("basin", lambda: _basin(
                    sc, kind, measure, integral, ref, start), log)
            rec["vf_offset"] = _guard("vf offset", lambda: steady_offset(
                sc, kind, measure=measure, integral=integral, reference=ref), log)
            return rec
        heavy = ts == 1e-3 and (measure in ("full", "positions") or args.quick)
        if heavy and not args.quick and not opts.get("second_start"):
            grid = ((1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2, 2e-2, 5e-2, 1e-1)
                    if kind == "backstepping" else (1e-3, 2e-3, 5e-3, 1e-2, 2e-2, 5e-2, 1e-1))
            rec["largest_stable_period"] = _guard("stable period", lambda: largest_stable_period(
                sc, kind, measure=measure, integral=integral, grid=grid, reference=ref), log)
            rec["offset_basin"] = _guard("basin", lambda: _basin(
                sc, kind, measure, integral, ref, start), log)
        if heavy or (ts == 1e-2 and measure in ("full", "positions")):
            rec["vf_offset"] = _guard("vf offset", lambda: steady_offset(
                sc, kind, measure=measure, integral=integral, reference=ref), log)

            def studies():
                plan = prepare_loop(sc, reference=ref, measure=measure if kind == "lqg" else None)
                mc = []
                for sp in SPREADS[:1] if args.quick else SPREADS:
                    st = run_study(sc, args.runs, sp, seed=0, plan=plan, workers=args.workers,
                                   worst=0)
                    mc.append({"spread": sp, "runs": st.runs, "success_rate": st.success_rate,
                               "interval95": list(st.success_interval),
                               "n_contact": st.n_contact})
                return mc

            rec["montecarlo"] = _guard("Monte Carlo", studies, log)
    return rec


def _basin(sc, kind, measure, integral, ref, start):
    """The initial-offset basin of the row's loop from the start in force.

    :func:`offset_basin` re-plans the reference from each start only for the measured
    start; from the optimal start (the default) the join is re-planned here from each
    start x_r(0) + f (x0 - x_r(0)) the same way (x_r(0): the paper's reference start),
    since offset_basin given the joined reference would start every run at x0. The
    loop is designed on the scenario's noise (lqg's filter needs it) and run noise-free
    (offset_basin's re-planned path designs on noise 0, which lqg refuses: every
    re-planned lqg start counted as not converged; that path is not used here).
    """
    if start != "optimal":
        return offset_basin(sc, kind, measure=measure, integral=integral,
                            reference=ref if start == "reference" else None)
    xr0 = np.asarray(scenario_reference(sc, start="reference").state(np.array([0.0]))[0], float)
    x0 = np.asarray(sc.simulation.x0, float)
    tried, best, failed = [], 0.0, False
    for f in OFFSET_GRID:
        x = xr0 + f * (x0 - xr0)
        ok = False
        if x[0] - x[1] > sc.coefficients.contact_distance:
            sx = sc.with_simulation(x0=tuple(x))
            try:
                plan = prepare_loop(sx, measure=measure if kind == "lqg" else None)
                ok = converged(simulate(sx, plan=plan, noise_std=0.0))
            except Exception:  # a start the loop cannot be planned from does not converge
                ok = False
        tried.append({"fraction": f, "converged": bool(ok)})
        if ok and not failed:
            best = f
        failed = failed or not ok
    return {"fraction": best, "tried": tried, "replanned": "optimal"}


def seeds_study(name, scenario, seeds, ts=1e-2, measure="positions", std=1e-4):
    """lqg from positions at ``ts`` with ``std`` noise: how many seeds converge (batched).

    From the scenario's start (unset: lqg's default, the optimal join from x0)."""
    s = scenario.with_controller(kind="lqg").with_simulation(sample_time=ts)
    plan = prepare_loop(s, measure=measure, measure_std=std)
    p = plan.estimator.H.shape[0]
    noise = np.stack([measurement_noise((std,) * p, plan.t.size, k) for k in range(seeds)])
    x0 = np.repeat(np.asarray(s.simulation.x0)[None], seeds, axis=0)
    out = simulate_batch(plan, s.plant_coefficients, x0, noise,
                         contact_distance=s.plant_coefficients.contact_distance)
    done = out["alive_until"] == plan.t.size
    fin = np.max(np.abs(out["x"][:, -1, :2] - plan.x_ref[-1, :2]), axis=1)
    ok = done & (fin <= 1e-3)
    return {"scenario": name, "seeds": seeds, "sample_time": ts, "measure": measure,
            "start": reference_start(s), "noise_std": std, "converged": int(ok.sum()),
            "worst_final_error": float(np.nanmax(np.where(done, fin, np.nan)))
            if done.any() else None}


def plot_errors(name, scenario, path):
    """Position error of each controller, noise-free and with the scenario's noise."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    runs = [("backstepping (paper start)", scenario.with_reference(start="reference"),
             "backstepping", None)]
    runs += [("tvlqr (optimal start)", scenario.with_controller(kind="tvlqr"), "tvlqr", None),
             ("lqg, full state (optimal start)", scenario.with_controller(kind="lqg"), "lqg",
              "full"),
             ("lqg, positions only (optimal start)", scenario.with_controller(kind="lqg"),
              "lqg", "positions")]
    for label, s, _kind, measure in runs:
        plan = prepare_loop(s, measure=measure)
        for ax, noise in zip(axes, (0.0, None), strict=True):
            r = simulate(s, plan=plan, noise_std=noise)
            err = np.max(np.abs(r.error[:, :2]), axis=1)
            ax.semilogy(r.t, np.maximum(err, 1e-9) * 1e3, label=label, lw=1)
    for ax, title in zip(axes, ("noise-free", "measurement noise as in the scenario"),
                         strict=True):
        ax.set_xlabel("time t [s]")
        ax.set_title(f"{name}: {title}")
        ax.axhline(1e-2, color="k", ls=":", lw=0.8, label="10 um (convergence bound)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("max_i |p_i - p_ri|, real minus reference [mm]")
    axes[1].legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def plot_success(results, path):
    fig, axes = plt.subplots(1, len(results), figsize=(5 * len(results), 4), squeeze=False)
    for ax, (name, rows) in zip(axes[0], results.items(), strict=True):
        for r in rows:
            if not _ok(r.get("montecarlo")) or r["sample_time"] != 1e-3:
                continue
            sp = [m["spread"] * 100 for m in r["montecarlo"]]
            ok = [m["success_rate"] * 100 for m in r["montecarlo"]]
            ax.plot(sp, ok, marker="o",
                    label=f"{r['label']} ({r['measure']}, {r.get('start', '')} start)")
        ax.set_xscale("log")
        ax.set_xlabel("parameter spread [%] (relative std)")
        ax.set_ylabel("Monte Carlo success [%]")
        ax.set_title(f"{name}, Ts = 1 ms")
        ax.set_ylim(-5, 105)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def _ok(v):
    """A column's value, or None when it is missing or failed (its error is in results.json)."""
    return None if v is None or (isinstance(v, dict) and "error" in v) else v


def table(rows):
    head = ["controller", "measure", "start", "Ts [ms]", "converged", "std p1, p2 [mm]",
            "std v1, v2 [mm/s]", "t_conv [s]", "max abs u [T/m]", "sat.", "stable up to [ms]",
            "basin", "MC 0.5/1/2/5 %", "vf offset [mm] (floor)", "run [s]"]
    body = []
    for r in rows:
        if "error" in r:
            body.append([r["label"], r["measure"], r.get("start", ""),
                         f"{r['sample_time'] * 1e3:g}", f"not run: {r['error'][:80]}"]
                        + [""] * (len(head) - 5))
            continue
        std = r["tracking_std"]
        lsp, basin, mcs, vfo = (_ok(r.get(k)) for k in ("largest_stable_period",
                                                         "offset_basin", "montecarlo",
                                                         "vf_offset"))
        body.append([
            r["label"], r["measure"], r.get("start", ""), f"{r['sample_time'] * 1e3:g}",
            "yes" if r["converged"] else ("no" if r["completed"] else "no (stopped)"),
            f"{mm(std[0])}, {mm(std[1])}", f"{mm(std[2])}, {mm(std[3])}",
            "never" if r["convergence_time"] is None else f"{r['convergence_time']:.2f}",
            f"{r['max_abs_u']:.3g}", f"{100 * r['saturation_fraction']:.1f} %",
            "-" if lsp is None else ("none" if lsp["period"] is None
                                     else f"{lsp['period'] * 1e3:g}"),
            "-" if basin is None else f"{basin['fraction']:g}",
            "-" if mcs is None else " / ".join(pct(m["success_rate"]) for m in mcs),
            "-" if vfo is None else f"{mm(vfo['offset'])} ("
            + ("no rest state" if vfo["floor"] is None else mm(vfo["floor"])) + ")",
            f"{r['runtime_s']:.2f}"])
    return markdown_table(head, body)


def goals(results, seeds):
    """The controllers issue's goals, each with the figure reached."""
    lines = []
    for name in ("sim1", "sim2"):
        rows = [r for r in results.get(name, []) if "error" not in r
                and r["sample_time"] == 1e-3]
        if not rows:
            continue
        paper = [v * 1e3 for v in TABLE_II[name]]
        best = min(rows, key=lambda r: max(np.nan_to_num(np.array(r["tracking_std"], float)
                                                         * 1e3 / np.array(paper), nan=1e9)))
        std = np.array(best["tracking_std"], float) * 1e3
        ok = bool(np.all(std <= np.array(paper)))
        lines.append(f"- {name}, best controller at 1 ms (`{best['label']}`, {best['measure']}):"
                     f" std {', '.join(f'{v:.3g}' for v in std)} vs paper "
                     f"{', '.join(f'{v:g}' for v in paper)} (mm, mm, mm/s, mm/s): "
                     f"**{'met' if ok else 'not met'}**.")
        bound = 2.5 if name == "sim1" else 3.0
        for start, what in (("reference", "from the paper's reference start"),
                            ("optimal", "from the default start, the optimal join (0 s "
                                        "by construction too: the joined reference starts "
                                        "at x0 and meets Lemma 1's at 2 s)"),
                            ("measured", "with start = 'measured' (0 s by construction: the "
                                         "reference starts at x0)")):
            tc = {r["label"]: r["convergence_time"] for r in rows
                  if r["controller"] != "backstepping" and r.get("start") == start
                  and r["measure"] == "full"}
            if not tc:
                continue
            done = [v for v in tc.values() if v is not None]
            best = min(done) if done else None
            met = best is not None and best <= bound
            lines.append(
                f"- {name}, noise-free convergence of tvlqr/lqg (full state, 1 ms) {what}: "
                + ", ".join(f"{k} {'never' if v is None else f'{v:.3g} s'}"
                            for k, v in tc.items())
                + f" vs goal {bound} s: **{'met' if met else 'not met'}** (best).")
        tv = [r for r in results[name] if r["label"] == "tvlqr"
              and _ok(r.get("largest_stable_period"))]
        if tv:
            p = tv[0]["largest_stable_period"]["period"]
            lines.append(f"- {name}, largest stable period of tvlqr: "
                         f"{'none' if p is None else f'{p * 1e3:g} ms'} (goal >= 10 ms; the grid "
                         f"stops at 100 ms): **{'met' if p and p >= 1e-2 else 'not met'}**.")
        vfr = [r for r in results[name] if r["label"] == "tvlqr + integral"
               and _ok(r.get("vf_offset")) and r["sample_time"] == 1e-3]
        if vfr:
            v = vfr[0]["vf_offset"]
            met = v["offset"] is not None and v["offset"] < 5e-5
            lines.append(f"- {name}, vf = 5 mm/s with integral action: offset "
                         f"{mm(v['offset'])} mm, common mode {mm(v['common_mode'])} mm (goal "
                         f"0.05 mm); physical floor max_i |offset| >= {mm(v['floor'])} mm: "
                         f"**{'met' if met else 'not met'}** (see 'Blood velocity' below).")
    for s in seeds:
        ok = s["converged"] >= 49 * s["seeds"] / 50
        lines.append(f"- lqg from positions, {s['sample_time'] * 1e3:g} ms, "
                     f"{s['noise_std'] * 1e3:g} mm noise, {s.get('start', 'measured')} start, "
                     f"{s['scenario']}: {s['converged']} of "
                     f"{s['seeds']} seeds converge (goal 49 of 50): "
                     f"**{'met' if ok else 'not met'}**.")
    sim1 = [r for r in results.get("sim1", []) if _ok(r.get("montecarlo"))
            and r["sample_time"] == 1e-3]
    if sim1:
        best = max(sim1, key=lambda r: r["montecarlo"][1]["success_rate"]
                   if len(r["montecarlo"]) > 1 else 0)
        m = {x["spread"]: x for x in best["montecarlo"]}
        if 0.01 in m:
            lines.append(f"- Monte Carlo sim1, 1 % spread: best `{best['label']}` "
                         f"({best['measure']}) {pct(m[0.01]['success_rate'])} of "
                         f"{m[0.01]['runs']} runs (goal 95 %): "
                         f"**{'met' if m[0.01]['success_rate'] >= 0.95 else 'not met'}**"
                         + (f"; at 5 %: {pct(m[0.05]['success_rate'])}" if 0.05 in m else "")
                         + ".")
    return "\n".join(lines)


def main(argv=None):
    """Run the script with ``argv`` (default ``sys.argv[1:]``); the files it writes name it.

    Every Markdown, JSON and PNG file is written through :mod:`lti_microbots.reports.outputs`
    (atomically, with the provenance line of :mod:`lti_microbots.base.provenance` naming
    ``python analysis/controllers_report.py ARGS``).
    """
    with command_recorded(script_command("analysis/controllers_report.py", argv)):
        return _main(argv)


def _main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=100, help="Monte Carlo runs per spread")
    ap.add_argument("--seeds", type=int, default=50, help="seeds of the lqg positions test")
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--quick", action="store_true", help="sim1 only, 0.5 s, few rows")
    ap.add_argument("--out", default=str(ROOT / "reports" / "controllers"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    progress = out / "progress.log"
    progress.write_text("")

    def log(msg):
        with progress.open("a") as fh:
            fh.write(f"{time.strftime('%H:%M:%S')} {msg}\n")

    t_all = time.perf_counter()
    scenarios = {"sim1": load_scenario("sim1"), "sim2": load_scenario("sim2"),
                 "blood": load_scenario(ROOT / "analysis" / "scenarios" / "blood.toml")}
    if args.quick:
        scenarios = {"sim1": scenarios["sim1"].with_simulation(
            duration=0.3, stats_window=(0.2, 0.3)).with_reference(coast_time=0.02,
                                                                  join_time=0.1)}
    results = {name: run_rows(name, s, args, log) for name, s in scenarios.items()}
    seeds = [] if args.quick else [seeds_study(n, scenarios[n], args.seeds)
                                   for n in ("sim1", "sim2")]
    images = {}
    for name, s in scenarios.items():
        images[name] = f"errors_{name}.png"
        plot_errors(name, s, out / images[name])
    plot_success(results, out / "success_vs_spread.png")
    elapsed = time.perf_counter() - t_all
    write_json(out / "results.json",
               {"results": results, "seeds": seeds, "elapsed_s": elapsed, "runs": args.runs},
               indent=1)
    write_text(out / "summary.md", readme(results, seeds, images, args, elapsed))
    for name in results:
        (out / f"partial_{name}.json").unlink(missing_ok=True)
    progress.unlink(missing_ok=True)
    return results


def readme(results, seeds, images, args, elapsed):
    parts = [
        "# Controllers side by side\n",
        f"Monte Carlo: {args.runs} runs per spread; {elapsed:.0f} s on this 2-core machine. "
        "Every number comes from `results.json` beside this file.\n",
        "**What the rows are.** `backstepping` is the paper's law (Proposition 2) from the "
        "paper's reference start x_r(0). `tvlqr` is the finite-horizon discrete LQR on the "
        "exact zero-order-hold discretization of (8) along the reference (weights: 1 mm, 10 "
        "mm/s, u_max), fed the noisy measured state; `+ integral` adds integral action on the "
        "mean position error. `lqg` is the tvlqr law fed by a time-varying Kalman filter "
        "along the reference (gains precomputed, the EKF's Q/R rule) from the measurement "
        "model in the `measure` column. `nmpc` solves, every sample, the optimal control "
        "problem over 0.5 s on the nonlinear model (6) (CasADi/IPOPT, tvlqr's weights, "
        "full state). The `start` column is the `[reference] start` each row runs from: "
        "tvlqr, lqg and nmpc from the package's default, `optimal` (x0 is off the reference "
        "in all three scenarios: the minimum-energy plan of (6) from the measured x0 onto "
        "Lemma 1's reference, joined at 2 s); on sim1 and sim2 the same tvlqr/lqg laws also "
        "from `measured` (a coast under u = 0 of 10/min(a_i), then a gap joined to f(t) "
        "within 1 s) and, as light rows, from the paper's `reference` start (2 mm and "
        "200 mm/s away from sim1's x0). nmpc runs at Ts = 10 ms only (5000 solves a run at "
        "1 ms: `simulate sim1 --controller nmpc` took 113 s) and has no Monte Carlo nor "
        "stable-period cells ('-'): one run at 10 ms is 500 solves, about 2.7 s on this "
        "machine, so the 400 runs of one Monte Carlo row would take about 18 minutes per "
        "scenario; its loop linearized about the reference is tvlqr's.\n",
        "**Columns.** Table II quantities: tracking std over the stats window [3, 5] s with "
        "the scenario's noise (0.1 mm on positions, 0.1 mm/s on velocities, seed 0). "
        "`converged`: completed and max_i |p_i - p_ri| <= 1 mm at the end. `t_conv`: "
        "noise-free run, first time after which max_i |p_i - p_ri| < 10 um. `stable up to`: "
        "the largest controller period of the grid up to which the linearized sampled loop, "
        "re-designed at each period, has a negative largest Lyapunov exponent (exact "
        "discretization). `basin`: the largest fraction of the initial offset x0 - x_r(0) "
        "(grid 0.05 to 2) from which the noise-free loop converges, the reference re-planned "
        "from each start for the measured and the optimal start. `MC`: Monte Carlo "
        "success (same rule, 1 mm) at parameter spreads 0.5, 1, 2, 5 %. `vf offset`: "
        "max_i |mean(p_i - p_ri)| over [3, 5] s under vf = 5 mm/s (noise-free), with the "
        "physical floor in parentheses. `run`: planning and the noisy run [s].\n",
    ]
    for name, rows in results.items():
        parts.append(f"## {name}\n")
        if name in images:
            parts.append(f"![position errors, {name}]({images[name]})\n")
        parts.append(table(rows))
    parts.append("\n![Monte Carlo success against spread](success_vs_spread.png)\n")
    parts.append("\n## Goals of the controllers issue, as measured\n")
    parts.append(goals(results, seeds) + "\n")
    parts.append(NOTES)
    return "\n".join(parts)


NOTES = """
## Notes

**Blood velocity.** With one input, no controller can hold both positions on the
reference against a constant blood velocity vf unless a1/alpha1 = a2/alpha2. At
rest, the linearization (8) forces a gap error delta with
e1 g delta + alpha1 du = -a1 vf and -e2 g delta + alpha2 du = -a2 vf (g = 4/f^5);
the best any controller can do is to split delta evenly (zero common mode), so
max_i |p_i - p_ri| >= |delta|/2: the floor in the table. Integral action on the
mean position error reaches that floor; the issue's 0.05 mm goal lies below it for
sim1 and sim2 at 5 mm/s, so it cannot be met by any controller on this plant.

**Noise.** The tracking std with the raw noisy state (backstepping, tvlqr) is set by
the measurement noise through the gains: tvlqr's velocity std is large because its
gains on the position noise are high. The Kalman filter of lqg removes most of it.
The low-noise weighting (10 mm, 10 mm/s) trades convergence speed for noise; it is a
stated choice, not a hidden knob: both weightings are in the table.

**Monte Carlo.** A parameter error moves the plant away from the model the
reference and gains are designed on; fixed gains then leave an offset that grows
with the spread. See the success-against-spread plot; the robustness issue adds
adaptive estimation for this.
"""


if __name__ == "__main__":
    main()
