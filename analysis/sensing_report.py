"""Success rate against the measurement period and delay, per measurement model.

Writes ``reports/robustness/sensing.md``, ``sensing.json``, ``sensing.png`` (success
rate against the measurement period, one line per delay, one panel per scenario and
measurement model) and ``sensing_centroid.png`` (the ``centroid`` model at 20 Hz:
success against the noise std and the parameter spread) for sim1, sim2 and the
blood-viscosity design ``analysis/scenarios/blood.toml``.

Every cell is a Monte Carlo study (:func:`lti_microbots.studies.montecarlo.study.run_study`) of
the ``lqg`` controller (the tvlqr law on a time-varying Kalman filter whose gains are
on the measurement grid and whose estimate is re-predicted through the stored inputs
over the delay; docs/sensing.md) with the success rule of the Monte Carlo study.

Run: ``python analysis/sensing_report.py [--runs N] [--quick] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from lti_microbots import load_scenario  # noqa: E402
from lti_microbots.engine.simulation import prepare_loop, scenario_reference  # noqa: E402
from lti_microbots.estimation.sensing import PRESETS, SensingSpec, with_sensing  # noqa: E402
from lti_microbots.reports.markdown import markdown_table  # noqa: E402
from lti_microbots.reports.outputs import (  # noqa: E402
    command_recorded,
    save_figure,
    script_command,
    write_json,
    write_text,
)
from lti_microbots.studies.montecarlo.study import run_study  # noqa: E402

#: Control period of every study [s] (sim2's own 0.2 ms is 5x more expensive; tvlqr/lqg
#: are designed on the exact discretization at any period).
CONTROL_PERIOD = 1e-3
SCENARIOS = {"sim1": "sim1", "sim2": "sim2", "blood": str(ROOT / "analysis/scenarios/blood.toml")}
MEASURES = ("full", "positions", "centroid")
#: (measurement period [s], delay [periods]) cells of the sweep (30 ms: the goal's section).
CELLS = ((1e-3, 0), (10e-3, 0), (10e-3, 1), (10e-3, 2), (50e-3, 0), (50e-3, 1), (50e-3, 2))
#: The centroid study at 20 Hz: noise std of the blob's centroid [m] and parameter spreads.
CENTROID_NOISE = (1e-5, 1e-4)
CENTROID_SPREADS = (0.0, 0.005, 0.01)
#: A study "works" when this share of its runs succeed (the positions goal's figure).
WORKS = 0.95


def scenario_for(name, quick):
    """The scenario as studied: 1 ms control, tvlqr/lqg planned from the measured start for
    sim1 and sim2 (as in reports/controllers), the blood design from its reference."""
    s = load_scenario(SCENARIOS[name]).with_simulation(sample_time=CONTROL_PERIOD)
    if name in ("sim1", "sim2"):
        s = s.with_reference(start="measured")
    if quick:
        s = s.with_simulation(duration=0.3, stats_window=(0.0, 0.3))
    return s.with_controller(kind="lqg", integral=False)


def gap_std(plan) -> float:
    """Posterior std [m] of the gap p1 - p2 at the filter's last measurement."""
    P = plan.estimator.P_post[-1]
    d = np.array([1.0, -1.0, 0.0, 0.0])
    return float(np.sqrt(d @ P @ d))


def study(s, measure, period, delay, runs, spread=0.0, reference=None):
    s = with_sensing(s, period=period, delay=delay)
    t0 = time.perf_counter()
    plan = prepare_loop(s, kind="lqg", measure=measure, reference=reference)
    r = run_study(s, runs, spread, plan=plan, controller="lqg", measure=measure)
    fpe = r.final_position_error
    fe = r.outputs["final_error"][r.outputs["completed"]]
    split = {"final_gap_error_median": float(np.median(np.abs(fe[:, 0] - fe[:, 1])))
             if fe.size else float("nan"),
             "final_mean_error_median": float(np.median(np.abs(fe[:, 0] + fe[:, 1]) / 2))
             if fe.size else float("nan")}
    return {**split, "measure": measure, "period": period, "delay": delay, "spread": spread,
            "noise_std": list(plan.estimator.std), "runs": runs,
            "success_rate": r.success_rate, "interval95": list(r.success_interval),
            "n_contact": r.n_contact, "final_error_median": fpe.median,
            "final_error_p95": fpe.p95, "gap_posterior_std": gap_std(plan),
            "seconds": time.perf_counter() - t0}


def sweep(name, s, runs, quick, log, rows):
    ref = scenario_reference(s)
    for m in (("positions",) if quick else MEASURES):
        for p, d in (CELLS[2:3] if quick else CELLS):
            row = study(s, m, p, d, runs, reference=ref)
            row["scenario"] = name
            rows.append(row)
            log(f"{name} {m} Tp = {p * 1e3:g} ms, delay {d}: "
                f"{100 * row['success_rate']:.0f} % ({row['seconds']:.0f} s)", "sweep", rows)
    return rows


def centroid_grid(s, runs, quick, log, rows, artifact=None, delays=(0, 1), spreads=None):
    ref = scenario_reference(s)
    noise = CENTROID_NOISE[1:2] if quick else CENTROID_NOISE
    spreads = CENTROID_SPREADS[:1] if quick else (spreads or CENTROID_SPREADS)
    if artifact is not None:  # the MRI blob: the union of the two artifacts
        s = replace(s, sensing=SensingSpec(period=0.05, artifact_size=artifact))
    for std in noise:
        sn = s.with_simulation(noise_std=(std, std) + tuple(s.simulation.noise_std[2:]))
        for spread in spreads:
            for d in ((0,) if quick else delays):
                row = study(sn, "centroid", 0.05, d, runs, spread=spread, reference=ref)
                row["artifact_size"] = artifact
                rows.append(row)
                log(f"centroid 20 Hz, noise {std * 1e3:g} mm, spread {spread:g}, delay {d}"
                    f"{'' if artifact is None else f', artifact {artifact * 1e3:g} mm'}: "
                    f"{100 * row['success_rate']:.0f} %, gap posterior std "
                    f"{row['gap_posterior_std'] * 1e3:.3g} mm", "centroid", rows)
    return rows


def centroid_floor(s, log, rows, quick=False):
    """The centroid filter's posterior std of the gap at the end [m] (no simulation): noise
    std x measurement period, with the filter's Q rule and with a 10x smaller acceleration
    noise (the rule covers model error; a smaller Q trusts the model more)."""
    from lti_microbots.estimation.filter_design import default_accel_std

    ref = scenario_reference(s)
    base = default_accel_std(s.coefficients, s.controller.u_max)
    for std in ((1e-5,) if quick else (1e-6, 1e-5, 1e-4)):
        sn = s.with_simulation(noise_std=(std, std) + tuple(s.simulation.noise_std[2:]))
        for period in ((0.05,) if quick else (1e-3, 0.05)):
            for scale in ((1.0,) if quick else (1.0, 0.1)):
                sa = replace(sn, extensions={**sn.extensions, "observer": {
                    "accel_std": [scale * a for a in base]}})
                plan = prepare_loop(with_sensing(sa, period=period), kind="lqg",
                                    measure="centroid", reference=ref)
                rows.append({"noise_std": std, "period": period, "accel_scale": scale,
                             "gap_posterior_std": gap_std(plan)})
                log(f"centroid floor: noise {std * 1e3:g} mm, Tp {period * 1e3:g} ms, Q x "
                    f"{scale:g}: gap std {rows[-1]['gap_posterior_std'] * 1e3:.3g} mm",
                    "floor", rows)
    # where the final error sits in a centroid study: gap (p1 - p2) or common mode
    sn = s.with_simulation(noise_std=(1e-5, 1e-5) + tuple(s.simulation.noise_std[2:]))
    row = study(sn, "centroid", 0.05, 0, 2 if quick else 50, reference=ref)
    row.update(split_study=True)
    rows.append(row)
    log(f"centroid split: final |gap error| median {row['final_gap_error_median'] * 1e3:.3g} "
        f"mm, |mean error| {row['final_mean_error_median'] * 1e3:.3g} mm", "floor", rows)
    return rows


def centroid_small_q(log, rows, runs, quick=False):
    """The centroid at 20 Hz with a filter that trusts the model more (acceleration noise
    std 10x below the Q rule): exact model and a 0.5 % spread."""
    from lti_microbots.estimation.filter_design import default_accel_std

    s = scenario_for("sim1", quick)
    ref = scenario_reference(s)
    base = default_accel_std(s.coefficients, s.controller.u_max)
    s = replace(s, extensions={**s.extensions, "observer": {
        "accel_std": [0.1 * a for a in base]}})
    for std in ((1e-5,) if quick else (1e-5, 1e-6)):
        sn = s.with_simulation(noise_std=(std, std) + tuple(s.simulation.noise_std[2:]))
        for spread in ((0.0,) if quick else (0.0, 0.005)):
            row = study(sn, "centroid", 0.05, 0, runs, spread=spread, reference=ref)
            row.update(accel_scale=0.1, artifact_size=None)
            rows.append(row)
            log(f"centroid 20 Hz, Q x 0.01, noise {std * 1e3:g} mm, spread {spread:g}: "
                f"{100 * row['success_rate']:.0f} %", "smallq", rows)
    return rows


def preset_rows(log, rows, runs, quick=False):
    """sim1 under each preset: camera with `positions`, MRI with `positions` and with
    `centroid` (its artifact), lqg at 1 ms control."""
    s0 = scenario_for("sim1", quick)
    ref = scenario_reference(s0)
    cases = (("camera", "positions"),) if quick else (
        ("camera", "positions"), ("mri", "positions"), ("mri", "centroid"))
    for preset, measure in cases:
        v = PRESETS[preset]
        s = replace(s0, sensing=SensingSpec(preset, v["period"], v["delay"], v["position_std"],
                                            v["artifact_size"]))
        s = s.with_simulation(noise_std=tuple(v["position_std"]) + s0.simulation.noise_std[2:])
        row = study(s, measure, v["period"], v["delay"], runs, reference=ref)
        row.update(preset=preset, artifact_size=v["artifact_size"] if measure == "centroid"
                   else None)
        rows.append(row)
        log(f"preset {preset}, {measure}: {100 * row['success_rate']:.0f} %", "presets", rows)
    return rows


def plot_sweep(rows, names, path):
    fig, axes = plt.subplots(len(names), len(MEASURES), figsize=(11, 3.1 * len(names)),
                             squeeze=False, constrained_layout=True, sharey=True)
    for i, name in enumerate(names):
        for j, m in enumerate(MEASURES):
            ax = axes[i, j]
            sel = [r for r in rows if r["scenario"] == name and r["measure"] == m]
            for d in sorted({r["delay"] for r in sel}):
                rr = sorted((r for r in sel if r["delay"] == d), key=lambda r: r["period"])
                x = [1e3 * r["period"] + 0.7 * (d - 1) for r in rr]  # offset: legible
                y = np.array([100 * r["success_rate"] for r in rr])
                lo = np.array([100 * r["interval95"][0] for r in rr])
                hi = np.array([100 * r["interval95"][1] for r in rr])
                ax.errorbar(x, y, yerr=np.clip([y - lo, hi - y], 0, None),
                            marker="osD"[d % 3], capsize=3, label=f"delay {d} image(s)")
            ax.set_title(f"{name}: lqg, {m}", fontsize=10)
            ax.set_xlabel("measurement period [ms]")
            ax.set_ylabel("success rate [%]")
            ax.set_ylim(-3, 103)
            ax.grid(alpha=0.3)
            if not sel:
                ax.text(0.5, 0.5, "not run", ha="center", transform=ax.transAxes)
            else:
                ax.legend(fontsize=7, loc="center right")
    fig.suptitle("Success (completed, max_i |p_i - p_ri| <= 1 mm at the end) against the "
                 "measurement period and delay\ncontrol at 1 ms; delays drawn 0.7 ms apart for "
                 "legibility")
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def plot_centroid(rows, path):
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), constrained_layout=True, sharey=True)
    for ax, d in zip(axes, (0, 1), strict=True):
        for art in sorted({r["artifact_size"] or 0.0 for r in rows}):
            for spread in sorted({r["spread"] for r in rows}):
                rr = sorted((r for r in rows if r["delay"] == d and r["spread"] == spread
                             and (r["artifact_size"] or 0.0) == art),
                            key=lambda r: r["noise_std"][0])
                if not rr:
                    continue
                x = [1e3 * r["noise_std"][0] for r in rr]
                y = [100 * r["success_rate"] for r in rr]
                lab = f"spread {100 * spread:g} %" + (f", artifact {art * 1e3:g} mm" if art
                                                       else "")
                ax.plot(x, y, marker="o", ls="-" if not art else "--", label=lab)
        ax.axhline(100 * WORKS, color="k", lw=0.8, ls=":")
        ax.set_xscale("log")
        ax.set_xlabel("centroid noise std [mm]")
        ax.set_ylabel("success rate [%]")
        ax.set_title(f"sim1, centroid at 20 Hz, delay {d} image(s)", fontsize=10)
        ax.set_ylim(-3, 103)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def _mmf(v):
    """mm with 3 digits; "n/a" for a missing (null) figure."""
    return "n/a" if v is None or not np.isfinite(v) else f"{v * 1e3:.3g}"


def _pct(r):
    lo, hi = r["interval95"]
    return f"{100 * r['success_rate']:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}]"


def markdown(rows, cent, goal, runs, elapsed, names, floor=(), pres=(), smallq=()):
    lines = ["# Sensing: success against measurement period and delay", "",
             "Every cell is a Monte Carlo study (runs per table below; noise and, where "
             f"stated, parameter draws; {elapsed:.0f} s of computation in all). The numbers "
             "are in `sensing.json`. This copy was made part by part (the same code): "
             "`--only sweep --runs 50` (blood in a second process with `--scenario blood`, "
             "merged by `--render --merge DIR`), `--only goal --runs 100`, `--only centroid "
             "--runs 50`, `--only floor`, `--only presets --runs 50`, `--only smallq --runs "
             "50`, then `--render`.",
             "",
             "**Set-up.** Controller `lqg` (the tvlqr law on a time-varying Kalman filter) at "
             f"a control period of {CONTROL_PERIOD * 1e3:g} ms for every scenario (sim2's own "
             "0.2 ms is not needed by tvlqr/lqg, which are designed on the exact "
             "discretization). A measurement is taken every `period` and reaches the "
             "controller `delay` periods later; the filter's gains are on the measurement "
             "grid, it only predicts between images, and it compensates the delay by updating "
             "at the instant measured and re-predicting through the stored inputs "
             "(docs/sensing.md). sim1 and sim2 plan from the measured start (as "
             "reports/controllers); the blood design from its reference. Noise: the "
             "scenarios' 0.1 mm on positions (and 0.1 mm/s on velocities for `full`); "
             "`centroid` is (p1 + p2)/2 with the 0.1 mm std. Parameter spread 0 in the sweep "
             "(noise draws only). Success: completed and max_i |p_i - p_ri| <= 1 mm at the "
             "last sample; brackets give the Wilson 95 % interval.", "",
             "![success against measurement period](sensing.png)", ""]
    for name in names:
        sel = [r for r in rows if r["scenario"] == name]
        if not sel:
            continue
        periods = sorted({r["period"] for r in sel})
        head = ["measure", "delay"] + [f"Tp = {1e3 * p:g} ms" for p in periods]
        body = []
        for m in MEASURES:
            for d in sorted({r["delay"] for r in sel}):
                cells = {r["period"]: r for r in sel if r["measure"] == m and r["delay"] == d}
                if cells:
                    body.append([m, str(d)] + [_pct(cells[p]) if p in cells else "-"
                                               for p in periods])
        lines += [f"## {name} ({sel[0]['runs']} runs per cell)", "",
                  markdown_table(head, body), ""]
    if goal:
        lines += ["## Goal: `positions` at a 30 ms image period, 1-image delay, 0.1 mm noise",
                  "", markdown_table(["scenario", "start", "runs", "success", "contacts",
                                      "median final error [mm]"],
                                     [[g["scenario"], g["start"], str(g["runs"]), _pct(g),
                                       str(g["n_contact"]),
                                       _mmf(g['final_error_median'])] for g in goal]),
                  "", "Goal: at least 95 % of 100 seeds converge on sim1 (lqg, control at "
                  f"{CONTROL_PERIOD * 1e3:g} ms). "
                  + ("Reached." if all(g["success_rate"] >= WORKS for g in goal
                                       if g["scenario"] == "sim1") else "Not reached."), ""]
    if cent:
        body = [[f"{r['noise_std'][0] * 1e3:g}", f"{100 * r['spread']:g} %", str(r["delay"]),
                 "-" if r["artifact_size"] is None else f"{r['artifact_size'] * 1e3:g}",
                 _pct(r), f"{r['gap_posterior_std'] * 1e3:.3g}",
                 _mmf(r['final_error_median']), str(r["n_contact"])] for r in cent]
        works = [r for r in cent if r["success_rate"] >= WORKS]
        lines += [f"## `centroid` at 20 Hz (sim1, {cent[0]['runs']} runs per cell)", "",
                  "![centroid at 20 Hz](sensing_centroid.png)", "",
                  markdown_table(["noise std [mm]", "spread", "delay", "artifact [mm]",
                                  "success", "gap posterior std [mm]",
                                  "median final error [mm]", "contacts"], body), ""]
        if works:
            best = max(works, key=lambda r: (r["spread"], r["noise_std"][0]))
            lines += [f"**Largest spread and noise at which it works** (>= {100 * WORKS:g} % "
                      f"success): spread {100 * best['spread']:g} %, noise "
                      f"{best['noise_std'][0] * 1e3:g} mm, delay {best['delay']}.", ""]
        else:
            g = min(r["gap_posterior_std"] for r in cent)
            lines += [f"**No cell reaches {100 * WORKS:g} % success.** One blob for both "
                      "robots measures the common mode (p1 + p2)/2; the gap p1 - p2 is seen "
                      "only through the dipole coupling e_i/(p1 - p2)^4 and the robots' "
                      "different responses to u. The filter's own posterior std of the gap at "
                      f"the end is at least {g * 1e3:.3g} mm in every cell above. The next "
                      "paragraphs measure how much of the failure that explains.", ""]
    split = [x for x in floor if x.get("split_study")]
    floor = [x for x in floor if not x.get("split_study")]
    if floor:
        def f(std, period, scale):
            r = [x for x in floor if x["noise_std"] == std and x["period"] == period
                 and x["accel_scale"] == scale]
            return f"{r[0]['gap_posterior_std'] * 1e3:.3g}" if r else "-"

        stds = sorted({x["noise_std"] for x in floor})
        cols = sorted({(x["period"], x["accel_scale"]) for x in floor},
                      key=lambda c: (c[0], -c[1]))
        lines += ["### The filter's resolution of the gap", "",
                  "Posterior std [mm] of p1 - p2 at the end of the horizon from the lqg "
                  "filter's own covariance recursion (no simulation), sim1 `centroid`, "
                  "against the blob's noise std, at every control step (1 ms) and at "
                  "20 Hz, with the filter's Q rule (acceleration noise 1 % of alpha_i "
                  "u_max, which covers model error) and with a 10x smaller acceleration "
                  "noise.", "",
                  markdown_table(["noise std [mm]"] + [
                      f"Tp = {1e3 * p:g} ms, Q x {q ** 2:g}" for p, q in cols],
                      [[f"{sd * 1e3:g}"] + [f(sd, p, q) for p, q in cols] for sd in stds]),
                  ""]
        lo = min(x["gap_posterior_std"] for x in floor)
        best = min(floor, key=lambda x: x["gap_posterior_std"])
        lines += [f"The smallest gap std in this table is {lo * 1e3:.3g} mm (noise "
                  f"{best['noise_std'] * 1e3:g} mm, Tp = {best['period'] * 1e3:g} ms, Q x "
                  f"{best['accel_scale'] ** 2:g}).", ""]
        by = {(x["noise_std"], x["period"], x["accel_scale"]): x["gap_posterior_std"]
              for x in floor}
        for (sd, p, q), v in sorted(by.items()):
            low = [x for x in stds if np.isclose(x, sd / 10, rtol=1e-9)]
            finer = by.get((low[0], p, q)) if low else None
            if finer is not None and low[0] == min(stds):
                lines.append(f"* Tp = {p * 1e3:g} ms, Q x {q ** 2:g}: 10x less noise "
                             f"({sd * 1e3:g} to {sd / 10 * 1e3:g} mm) shrinks the gap std "
                             f"by {v / finer:.2f}x ({v * 1e3:.3g} to {finer * 1e3:.3g} mm)"
                             + (": the filter's Q (model error), not the sensor, sets the "
                                "limit there." if v / finer < 1.5 else "."))
        lines.append("")
    if smallq:
        lines += ["With a filter that trusts the model more (acceleration noise std 10x "
                  "below the Q rule, so Q x 0.01), centroid at 20 Hz, no delay:", "",
                  markdown_table(["noise std [mm]", "spread", "runs", "success",
                                  "gap posterior std [mm]", "median final error [mm]",
                                  "contacts"],
                                 [[f"{r['noise_std'][0] * 1e3:g}", f"{100 * r['spread']:g} %",
                                   str(r["runs"]), _pct(r), _mmf(r["gap_posterior_std"]),
                                   _mmf(r["final_error_median"]), str(r["n_contact"])]
                                  for r in smallq]), ""]
        ok = [r for r in smallq if r["success_rate"] >= WORKS]
        if ok:
            b = max(ok, key=lambda r: (r["spread"], r["noise_std"][0]))
            lines += [f"With that filter the centroid at 20 Hz works (>= {100 * WORKS:g} %) up "
                      f"to spread {100 * b['spread']:g} % and noise "
                      f"{b['noise_std'][0] * 1e3:g} mm (largest in this table).", ""]
        else:
            lines += [f"Even with that filter no cell reaches {100 * WORKS:g} %.", ""]
    for r in split:
        gap, mean = r["final_gap_error_median"], r["final_mean_error_median"]
        where = ("mostly in the common mode, which the blob measures directly" if gap is not None
                 and mean is not None and mean > gap else "mostly in the gap")
        lines += [f"Where the error sits (a {r['runs']}-run study at 20 Hz, 0.01 mm noise, no "
                  f"spread, no delay: {_pct(r)} success): the median final |gap error| "
                  f"|e1 - e2| is {_mmf(r['final_gap_error_median'])} mm, the median final "
                  f"common-mode error |e1 + e2|/2 {_mmf(r['final_mean_error_median'])} mm: "
                  f"{where}. The gap's resolution alone does not explain the failures; with "
                  "one input, a wrong gap estimate can leave the tvlqr law with a common-mode "
                  "offset, but that mechanism is not measured here.", ""]
    lines += ["## Presets", "", markdown_table(
        ["preset", "period [ms]", "delay [images]", "position std [mm]", "artifact [mm]"],
        [[k, f"{v['period'] * 1e3:g}", str(v["delay"]),
          ", ".join(f"{x * 1e3:g}" for x in v["position_std"]),
          "-" if v["artifact_size"] is None else f"{v['artifact_size'] * 1e3:g}"]
         for k, v in PRESETS.items()]), "", "Figures they rest on: docs/sensing.md.", ""]
    if pres:
        lines += ["sim1 under the presets (lqg, control at 1 ms; the preset's period, delay "
                  "and noise; `centroid` with the preset's artifact):", "",
                  markdown_table(["preset", "measure", "runs", "success", "contacts",
                                  "median final error [mm]"],
                                 [[r["preset"], r["measure"], str(r["runs"]), _pct(r),
                                   str(r["n_contact"]), _mmf(r['final_error_median'])]
                                  for r in pres]), ""]
    return "\n".join(lines)


def main(argv=None):
    """Run the script with ``argv`` (default ``sys.argv[1:]``); the files it writes name it.

    Every Markdown, JSON and PNG file is written through :mod:`lti_microbots.reports.outputs`
    (atomically, with the provenance line of :mod:`lti_microbots.base.provenance` naming
    ``python analysis/sensing_report.py ARGS``).
    """
    with command_recorded(script_command("analysis/sensing_report.py", argv)):
        return _main(argv)


def _main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=100, help="runs per study (default 100)")
    ap.add_argument("--quick", action="store_true", help="reduced size (tests)")
    ap.add_argument("--out", default=str(ROOT / "reports" / "robustness"))
    ap.add_argument("--only", choices=["sweep", "goal", "centroid", "floor", "presets",
                                       "smallq"],
                    action="append", default=None, help="parts to run (default all)")
    ap.add_argument("--scenario", choices=tuple(SCENARIOS), action="append", default=None,
                    help="scenarios of the sweep (default all)")
    ap.add_argument("--merge", metavar="DIR", action="append", default=None,
                    help="with --render: add the sweep rows found in DIR/sensing_sweep.json")
    ap.add_argument("--render", action="store_true",
                    help="only write the report from the partial results in --out")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    parts = [] if args.render else (args.only or ["sweep", "goal", "centroid", "floor",
                                                   "presets", "smallq"])
    names = ("sim1",) if args.quick else tuple(args.scenario or SCENARIOS)
    t0 = time.perf_counter()

    def log(msg, part=None, vals=None):
        print(f"[{time.perf_counter() - t0:7.1f} s] {msg}", file=sys.stderr, flush=True)
        if part is not None:  # partial results after every study: parts may run apart
            write_json(out / f"sensing_{part}.json",
                       {"runs": args.runs, "rows": vals, "elapsed_s": time.perf_counter() - t0},
                       indent=2)

    rows, goal, cent, floor = [], [], [], []
    if "goal" in parts:
        for start in (("reference",) if args.quick else ("reference", "measured")):
            s = load_scenario("sim1").with_simulation(sample_time=CONTROL_PERIOD)
            s = s.with_reference(start=start)
            if args.quick:
                s = s.with_simulation(duration=0.3, stats_window=(0.0, 0.3))
            g = study(s, "positions", 0.03, 1, args.runs)
            g.update(scenario="sim1", start=start)
            goal.append(g)
            log(f"goal sim1 ({start} start): {100 * g['success_rate']:.0f} %", "goal", goal)
    if "sweep" in parts:
        for name in names:
            sweep(name, scenario_for(name, args.quick), args.runs, args.quick, log, rows)
    if "centroid" in parts:
        s = scenario_for("sim1", args.quick)
        centroid_grid(s, args.runs, args.quick, log, cent)
        if not args.quick:
            centroid_grid(s, args.runs, args.quick, log, cent,
                          artifact=PRESETS["mri"]["artifact_size"], delays=(1,), spreads=(0.0,))
    if "presets" in parts:
        preset_rows(log, [], args.runs, args.quick)
    if "smallq" in parts:
        centroid_small_q(log, [], args.runs, args.quick)
    if "floor" in parts:
        centroid_floor(scenario_for("sim1", args.quick), log, floor, args.quick)
    if args.render and args.merge:  # sweep rows computed elsewhere (another process)
        main_p = out / "sensing_sweep.json"
        data = json.loads(main_p.read_text())
        data.pop("generated_by", None)  # the earlier run's; write_json stamps this merge
        have = {(r["scenario"], r["measure"], r["period"], r["delay"]) for r in data["rows"]}
        for d in args.merge:
            extra = json.loads((Path(d) / "sensing_sweep.json").read_text())
            data["rows"] += [r for r in extra["rows"] if (r["scenario"], r["measure"],
                                                          r["period"], r["delay"]) not in have]
            data["elapsed_s"] += extra["elapsed_s"]
        write_json(main_p, data, indent=2)
    return render(out, tuple(SCENARIOS) if not args.quick else names)


def render(out, names=tuple(SCENARIOS)):
    """sensing.md, sensing.json and the plots from the partial results in ``out``."""
    found = {}
    for part in ("sweep", "goal", "centroid", "floor", "presets", "smallq"):
        p = out / f"sensing_{part}.json"
        if p.exists():
            found[part] = json.loads(p.read_text())
    rows = found.get("sweep", {}).get("rows", [])
    goal = found.get("goal", {}).get("rows", [])
    cent = found.get("centroid", {}).get("rows", [])
    floor = found.get("floor", {}).get("rows", [])
    pres = found.get("presets", {}).get("rows", [])
    smallq = found.get("smallq", {}).get("rows", [])
    runs = max((v["runs"] for v in found.values()), default=0)
    elapsed = sum(v["elapsed_s"] for v in found.values())
    names = [n for n in names if any(r["scenario"] == n for r in rows)]
    data = {"control_period": CONTROL_PERIOD, "runs": runs, "sweep": rows, "goal": goal,
            "centroid": cent, "floor": floor, "presets": pres, "small_q": smallq,
            "elapsed_s": elapsed}
    write_json(out / "sensing.json", data, indent=2)
    if rows:
        plot_sweep(rows, names, out / "sensing.png")
    if cent:
        plot_centroid(cent, out / "sensing_centroid.png")
    write_text(out / "sensing.md", markdown(rows, cent, goal, runs, elapsed, names, floor,
                                            pres, smallq))
    return data


if __name__ == "__main__":
    main()
