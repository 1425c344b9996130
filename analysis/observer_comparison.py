"""Full-state vs observer-based feedback on sim1 and sim2 (lifting Assumption 1, issue 5).

For each scenario this script writes into ``reports/observer/`` (``<scenario>`` is
the scenario's name made file-safe, :func:`lti_microbots.reports.markdown.file_stem`):

* ``observability_<scenario>.{md,json,png}``: rank and conditioning of the
  observability matrix along the reference per measurement model, the
  observability Gramian and the Cramer-Rao bounds from the samples;
* ``comparison.{md,json}``: Monte Carlo over ``--seeds`` noise seeds of the
  noisy full-state loop (the paper's) against EKF feedback with each
  observable measurement model: tracking std over the stats window,
  convergence time, saturation fraction, estimation RMSE, and NEES / NIS
  against their chi-square 95 % bounds;
* ``estimates_<scenario>_<model>.png`` (estimate vs truth with the 3-sigma
  band, seed 0), ``consistency_<scenario>.png`` (average NEES / NIS over the
  runs against the bounds), ``tracking_<scenario>.png``.

Three settings per scenario: the shipped scenario (the paper's far-off
initial state), a local start (x_r(0) plus 10 % of the paper's offset) and
the local start with the Q model's acceleration noise acting on the true
plant ("matched": the filter's assumptions hold, the consistency check). A
last block runs a blood velocity vf = 5 mm/s unknown to the controller, with
and without vf in the filter state. One noise rule for every case
(:mod:`lti_microbots.observer`), never tuned per case.

Run: ``python analysis/observer_comparison.py [--scenarios sim1 sim2 | FILE.toml ...]
[--seeds 50] [--duration T] [--workers 2] [--out reports/observer]`` (about 5 minutes
on 2 cores at the defaults).

``lti-microbots compare`` puts the controllers (backstepping, TV-LQR, LQG on a
measurement model) side by side on one scenario; it does not replace this
study, which adds the observability along the reference, the EKF's NEES / NIS
consistency over many seeds, the local and matched-plant settings and the vf
block. The figures of the text (noise, prior, Q rule, start offsets) are
computed from the scenarios given, whatever their names.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # tiny matrices: threads only cost
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import functools  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402
from pathlib import Path  # noqa: E402
from types import SimpleNamespace  # noqa: E402

import matplotlib  # noqa: E402
import numpy as np  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from lti_microbots import load_scenario  # noqa: E402
from lti_microbots.engine.observer_batch import run_batch  # noqa: E402
from lti_microbots.engine.simulation import prepare_loop, sampled_loop_exponents, simulate  # noqa: E402
from lti_microbots.estimation.ekf import TwoRobotEKF, chi2_bounds  # noqa: E402
from lti_microbots.estimation.filter_design import (  # noqa: E402
    ACCEL_FRACTION,
    INITIAL_STD,
    VF_STD,
    VF_WALK,
    design_filter,
)
from lti_microbots.estimation.measurement import MEASUREMENT_MODELS  # noqa: E402
from lti_microbots.estimation.observability import analyze_observability, observer_warnings  # noqa: E402
from lti_microbots.reports.closed_loop import convergence_time  # noqa: E402
from lti_microbots.reports.estimate import plot_estimates  # noqa: E402
from lti_microbots.reports.markdown import file_stem, json_safe, markdown_table  # noqa: E402
from lti_microbots.reports.observability import (  # noqa: E402
    observability_dict,
    observability_markdown,
    plot_observability,
)
from lti_microbots.reports.outputs import (  # noqa: E402
    command_recorded,
    save_figure,
    script_command,
    write_json,
    write_text,
)

#: Convergence: both position errors stay below this bound [m] (5 x the 0.1 mm noise std).
CONVERGENCE_BOUND = 0.5e-3
#: The local start: x_r(0) + LOCAL_FRACTION (x0 - x_r(0)).
LOCAL_FRACTION = 0.1
#: Sensitivity row: the prior std scaled by this (the [observer].initial_std option).
PRIOR_SCALE = 0.1
#: Blood velocity of the vf study [m/s].
VF_TRUE = 5e-3
STATE = ("p1", "p2", "v1", "v2")


@functools.lru_cache(maxsize=4)
def _setup(name: str, duration: float | None):
    s = load_scenario(name)
    if duration is not None:
        lo, hi = s.simulation.stats_window or (0.0, s.simulation.duration)
        s = s.with_simulation(duration=duration,
                              stats_window=(min(lo, duration * 0.6), min(hi, duration)))
    return s, prepare_loop(s)


def _start(s, plan, start: str) -> np.ndarray:
    x0 = np.asarray(s.simulation.x0, float)
    if start == "paper":
        return x0
    return plan.x_ref[0] + LOCAL_FRACTION * (x0 - plan.x_ref[0])


def convergence_times(t, err, completed, bound=CONVERGENCE_BOUND) -> np.ndarray:
    """Per run, :func:`closed_loop_report.convergence_time` (inf: never, or the run stopped)."""
    out = np.full(err.shape[0], np.inf)
    for r in np.flatnonzero(completed):
        tc = convergence_time(SimpleNamespace(t=t, error=err[r]), bound)
        out[r] = np.inf if tc is None else tc
    return out


def run_case(spec: dict) -> dict:
    """One Monte Carlo case (runs in a worker): R seeds of one loop, reduced to figures."""
    s, plan = _setup(spec["scenario"], spec["duration"])
    R, N = spec["seeds"], plan.t.size
    x0 = np.repeat(_start(s, plan, spec["start"])[None], R, axis=0)
    design = None
    if spec["model"] != "state":
        design = design_filter(s, plan, measure=spec["model"],
                                  estimate_vf=spec.get("estimate_vf", False))
        if spec.get("prior_scale"):  # the [observer].initial_std option, not the rule
            design = dataclasses.replace(design, initial_std=tuple(
                spec["prior_scale"] * v for v in design.initial_std))
        std, p = design.measurement.std, design.measurement.p
    else:
        std, p = np.asarray(s.simulation.noise_std), 4
    noise = np.stack([np.random.default_rng(k).standard_normal((N, p)) * std for k in range(R)])
    accel = None
    if spec["world"] == "matched":  # the filter's Q model (its accel_std) made real
        q_design = design or design_filter(s, plan, measure="positions")
        a_std = np.asarray(q_design.accel_std)
        accel = np.stack([np.random.default_rng([k, 1]).standard_normal((N, 2)) * a_std
                          for k in range(R)])
    start = time.perf_counter()
    res = run_batch(plan, s.coefficients, x0, noise, design, accel_noise=accel,
                       vf=spec.get("vf", 0.0), contact_distance=s.coefficients.contact_distance)
    elapsed = time.perf_counter() - start
    t = plan.t
    lo, hi = s.simulation.stats_window or (0.0, s.simulation.duration)
    win = (t >= lo - 1e-12) & (t <= hi + 1e-12)
    err = res.x - plan.x_ref[None]
    ok = res.completed
    track = np.std(err[:, win], axis=1)  # (R, 4), NaN for stopped runs
    conv = convergence_times(t, err, ok)
    sat = np.array([np.mean(res.saturated[r, :res.alive_until[r]]) for r in range(R)])
    out = {**spec, "elapsed_s": elapsed, "runs": R, "completed": int(ok.sum()),
           "converged": int(np.sum(np.isfinite(conv))), "status": sorted(set(res.status)),
           "tracking_std_median": np.nanmedian(track, axis=0).tolist() if ok.any() else None,
           "tracking_std_max": np.nanmax(track, axis=0).tolist() if ok.any() else None,
           "tracking_std_converged_mean": (np.mean(track[np.isfinite(conv)], axis=0).tolist()
                                           if np.isfinite(conv).any() else None),
           "convergence_time_median": float(np.median(conv)),
           "convergence_time_max": float(np.max(conv)),
           "saturation_fraction_mean": float(np.mean(sat)),
           "stats_window": [lo, hi], "sample_time": plan.sample_time,
           "t": t, "seed0": {"x": res.x[0], "x_ref": plan.x_ref, "u": res.u[0]}}
    # the error fed back into the control law, K(t) (x_fed_back - x), over the window
    fed = (res.x + noise) if design is None else res.x_hat[..., :4]
    du = np.einsum("rni,ni->rn", (fed - res.x)[:, win], plan.K[win])[ok]
    if du.size:
        f = np.fft.rfftfreq(du.shape[1], plan.sample_time)
        psd = np.mean(np.abs(np.fft.rfft(du - du.mean(axis=1, keepdims=True), axis=1)) ** 2,
                      axis=0)
        out["input_error_std"] = float(np.std(du))
        out["input_error_high_share"] = float(psd[f > 0.25 / plan.sample_time].sum()
                                              / max(psd.sum(), 1e-300))
    if design is not None:
        n = design.n
        est = res.x_hat[..., :4] - res.x
        out["design"] = design.describe()
        out["estimation_rmse"] = np.sqrt(np.nanmean(est[:, win] ** 2, axis=(0, 1))).tolist()
        if design.estimate_vf:
            vf_err = res.x_hat[:, win, 4] - res.vf
            out["vf_rmse"] = float(np.sqrt(np.nanmean(vf_err**2)))
            out["vf_final_mean"] = float(np.nanmean(res.x_hat[:, -1, 4]))
            out["vf_final_sd_mean"] = float(np.nanmean(res.sd[:, -1, 4]))
        alive = np.isfinite(res.nees)
        cnt = alive.sum(axis=0)
        with np.errstate(invalid="ignore"):
            anees = np.nansum(res.nees, axis=0) / cnt
            anis = np.nansum(res.nis, axis=0) / cnt
        runs_w = int(cnt[win].min()) if win.any() else 0
        out["consistency"] = {}
        for key, series, dof in (("nees", anees, n), ("nis", anis, p)):
            lo_b, hi_b = chi2_bounds(dof, max(runs_w, 1))
            w = series[win]
            inside = float(np.mean((w >= lo_b) & (w <= hi_b))) if w.size else float("nan")
            below = float(np.mean(w < lo_b)) if w.size else float("nan")
            above = float(np.mean(w > hi_b)) if w.size else float("nan")
            verdict = ("consistent" if inside >= 0.9 else
                       "conservative (covariance too large)" if below > above else
                       "optimistic (covariance too small)")
            out["consistency"][key] = {"dof": dof, "runs": runs_w, "bounds_95": [lo_b, hi_b],
                                       "window_mean": float(np.mean(w)) if w.size else None,
                                       "fraction_inside": inside, "fraction_below": below,
                                       "fraction_above": above, "verdict": verdict}
        out["anees"], out["anis"] = anees, anis
        out["seed0"].update({"x_hat": res.x_hat[0, :, :4], "sd": res.sd[0, :, :4]})
    return out


def _cases(names, seeds, duration, models=MEASUREMENT_MODELS):
    specs = []
    for name in names:
        for start, world in (("paper", "nominal"), ("local", "nominal"), ("local", "matched")):
            for model in ("state",) + tuple(models):
                specs.append({"scenario": name, "start": start, "world": world, "model": model,
                              "seeds": seeds, "duration": duration})
        if "positions" in models:
            specs.append({"scenario": name, "start": "local", "world": "nominal",
                          "model": "positions", "prior_scale": PRIOR_SCALE, "seeds": seeds,
                          "duration": duration})
        for model, vf_state in (("state", False), ("positions", False), ("positions", True)):
            specs.append({"scenario": name, "start": "local", "world": "vf", "model": model,
                          "estimate_vf": vf_state, "vf": VF_TRUE, "seeds": seeds,
                          "duration": duration})
    # most samples first (sim2 has 5x sim1's) for a better spread over the workers
    return sorted(specs, key=lambda sp: (-_setup(sp["scenario"], sp["duration"])[1].t.size,
                                         sp["model"] == "state"))


def _fmt(v, scale=1e3, digits=3):
    if v is None or not np.isfinite(v):
        return "inf" if v is not None and np.isinf(v) else "n/a"
    return f"{v * scale:.{digits}g}"


def _label(c):
    if c["model"] == "state":
        return "noisy full state (paper)"
    extra = " + vf state" if c.get("estimate_vf") else ""
    if c.get("prior_scale"):
        extra += f", prior std x {c['prior_scale']:g} (option `initial_std`, not the rule)"
    return f"EKF `{c['model']}`{extra}"


def _comparison_table(cases) -> str:
    header = ["feedback", "runs completed / converged", "tracking std p1, p2 [mm] (median)",
              "v1, v2 [mm/s] (median)", "convergence time [s] (median; max)",
              "saturation fraction", "fed-back input error std [T/m] (power share above fs/4)",
              "estimation RMSE p1, p2 [mm]; v1, v2 [mm/s]",
              "ANEES in window (95 % bounds; share inside)", "ANIS (bounds; share inside)",
              "NEES / NIS verdict"]
    rows = []
    for c in cases:
        tr = c["tracking_std_median"] or [None] * 4
        row = [_label(c), f"{c['completed']}/{c['runs']} / {c['converged']}",
               ", ".join(_fmt(v) for v in tr[:2]), ", ".join(_fmt(v) for v in tr[2:]),
               f"{_fmt(c['convergence_time_median'], 1)}; {_fmt(c['convergence_time_max'], 1)}",
               f"{c['saturation_fraction_mean']:.3f}",
               f"{c['input_error_std']:.2g} ({c['input_error_high_share']:.0%})"
               if "input_error_std" in c else "n/a"]
        if "estimation_rmse" in c:
            e = c["estimation_rmse"]
            row.append(", ".join(_fmt(v) for v in e[:2]) + "; "
                       + ", ".join(_fmt(v) for v in e[2:]))
            for key in ("nees", "nis"):
                k = c["consistency"][key]
                row.append(f"{k['window_mean']:.3g} ({k['bounds_95'][0]:.3g}-"
                           f"{k['bounds_95'][1]:.3g}; {k['fraction_inside']:.0%})")
            row.append(f"{c['consistency']['nees']['verdict']} / "
                       f"{c['consistency']['nis']['verdict']}")
        else:
            row += ["(measured state fed back)", "", "", ""]
        rows.append(row)
    return markdown_table(header, rows)


def _vf_table(cases) -> str:
    header = ["feedback", "runs completed / converged", "tracking std p1, p2 [mm] (median)",
              "mean position error p1, p2 over the window [mm] (seed 0)",
              "estimation RMSE p1, p2 [mm]", "vf estimate at the end [mm/s] (mean; mean sd)",
              "ANEES (share inside)"]
    rows = []
    for c in cases:
        tr = c["tracking_std_median"] or [None] * 4
        x, xr = c["seed0"]["x"], c["seed0"]["x_ref"]
        t = c["t"]
        lo, hi = c["stats_window"]
        w = (t >= lo - 1e-12) & (t <= hi + 1e-12)
        bias = np.nanmean(x[w, :2] - xr[w, :2], axis=0)
        row = [_label(c), f"{c['completed']}/{c['runs']} / {c['converged']}",
               ", ".join(_fmt(v) for v in tr[:2]), ", ".join(_fmt(v) for v in bias)]
        if "estimation_rmse" in c:
            row.append(", ".join(_fmt(v) for v in c["estimation_rmse"][:2]))
            row.append(f"{_fmt(c['vf_final_mean'])}; {_fmt(c['vf_final_sd_mean'])}"
                       if "vf_final_mean" in c else "not estimated")
            k = c["consistency"]["nees"]
            row.append(f"{k['window_mean']:.3g} ({k['fraction_inside']:.0%})")
        else:
            row += ["", "", ""]
        rows.append(row)
    return markdown_table(header, rows)


def _plot_consistency(name, cases, path):
    models = sorted({c["model"] for c in cases} - {"state"}, key=MEASUREMENT_MODELS.index)
    fig, axes = plt.subplots(len(models), 2, figsize=(11, 2.3 * len(models) + 1), sharex=True,
                             squeeze=False)
    for i, m in enumerate(models):
        for c in cases:
            if c["model"] != m or c["start"] != "local" or c["world"] not in ("nominal",
                                                                               "matched"):
                continue
            for j, key in enumerate(("nees", "nis")):
                k = c["consistency"][key]
                ax = axes[i, j]
                ax.plot(c["t"], c["a" + key], lw=0.6,
                        label=f"{c['world']} plant (mean {k['window_mean']:.3g})")
                ax.axhline(k["bounds_95"][0], color="k", ls=":", lw=0.8)
                ax.axhline(k["bounds_95"][1], color="k", ls=":", lw=0.8)
                ax.set_ylabel(f"{m}: A{key.upper()}")
                ax.set_yscale("log")
                ax.legend(fontsize=7, loc="upper right")
                ax.grid(alpha=0.3, which="both")
    axes[0, 0].set_title(f"{name}: average NEES over the runs (dotted: chi-square 95 % bounds)")
    axes[0, 1].set_title("average NIS over the runs")
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    fig.tight_layout()
    save_figure(fig, path, dpi=90)
    plt.close(fig)


def _plot_tracking(name, cases, path):
    fig, axes = plt.subplots(2, 2, figsize=(11, 6.5), sharex=True)
    for j, start in enumerate(("paper", "local")):
        for c in cases:
            if c["start"] != start or c["world"] != "nominal":
                continue
            x, xr, t = c["seed0"]["x"], c["seed0"]["x_ref"], c["t"]
            for i in range(2):
                axes[i, j].plot(t, np.abs(x[:, i] - xr[:, i]) * 1e3, lw=0.7, label=_label(c))
        for i in range(2):
            axes[i, j].set_yscale("log")
            axes[i, j].axhline(CONVERGENCE_BOUND * 1e3, color="k", ls=":", lw=0.8)
            axes[i, j].set_ylabel(f"|{STATE[i]} - {STATE[i]}_r| [mm]")
            axes[i, j].grid(alpha=0.3, which="both")
        axes[0, j].set_title(f"{name}, {start} start, seed 0 (dotted: convergence bound)")
        axes[1, j].set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=90)
    plt.close(fig)


def _notes(arg, cases, name) -> list[str]:
    """How to read the tables of one scenario (``arg`` as given, shown as ``name``), with the
    numbers that explain them (all computed from that scenario)."""
    s, plan = _setup(arg, cases[0]["duration"])
    c = s.coefficients
    ts, sigma = plan.sample_time, float(s.simulation.noise_std[0])
    kv = np.abs(plan.K[0, 2:])
    dv = math.sqrt(2) * sigma / ts
    prior_v = INITIAL_STD[2]
    dv_eff = 1.0 / math.sqrt(1.0 / prior_v**2 + 1.0 / dv**2)  # prior and first difference
    lines = [f"**Reading the {name} tables.**", ""]
    lines.append(
        f"* *Start-up of a filter without velocity measurements.* With the rule's prior "
        f"({prior_v:g} m/s on the velocities) the first velocity estimates of `positions`, "
        "`single` and `centroid` weigh the prior against a finite difference of noisy "
        f"positions (std sqrt(2) sigma / Ts = {dv * 1e3:.3g} mm/s): errors of ~"
        f"{dv_eff * 1e3:.3g} mm/s. The velocity gains at t = 0 are |K_v| = "
        f"{kv[0]:.3g}, {kv[1]:.3g} T/m per m/s, so the first inputs carry ~"
        f"{float(np.max(kv)) * dv_eff:.2g} T/m of error (u_max = {s.controller.u_max:g} T/m) "
        "for a few samples, while the noisy full state perturbs u by ~"
        f"{float(np.linalg.norm(plan.K[0]) * sigma):.2g} T/m. Where the loop's gains are strongly "
        "non-normal (an offset grows before it decays), these early input errors decide "
        "whether a run converges or leaves for a saturated runaway.")
    lo, hi = s.simulation.stats_window or (0.0, s.simulation.duration)
    width = hi - lo  # [s]
    if c.alpha and s.controller.u_max is not None:
        v = [a * s.controller.u_max / k for a, k in zip(c.alpha, c.a, strict=True)]
        lines.append(
            f"* *Runaway.* With u = -u_max for good both robots drift at alpha_i u_max / a_i = "
            f"{v[0] * 1e3:.3g} and {v[1] * 1e3:.3g} mm/s: the tracking std over the "
            f"{width:g} s stats window is then that velocity error times {width:g} s / "
            "sqrt(12) (identical large numbers in the tables are such runs), and the gap "
            "opens at "
            f"{abs(v[0] - v[1]) * 1e3:.3g} mm/s, so the dipole coupling, the only thing that "
            "makes `single` and `centroid` observable, vanishes along the flown trajectory "
            "(observability along the reference says nothing there).")
    lam = sampled_loop_exponents(plan).exponents[0]
    lines.append(
        "* *Fed-back error.* The column K(t) (x_fed back - x) is what the noise or the "
        "estimation error adds to the input; the slowest mode of the sampled loop "
        f"(largest Lyapunov exponent {lam:.3g} 1/s at Ts = {ts:g} s) integrates it into the "
        "tracking std. With the gains' large velocity entries, velocity errors dominate it: "
        f"the noisy full state feeds its white {s.simulation.noise_std[2] * 1e3:.3g} mm/s; "
        "the `full` EKF follows the noisy "
        "velocity measurements (Q tells it the model is uncertain); `positions` rebuilds "
        "the velocities through the model, a low-pass, hence a smaller and slower input "
        "error where the plant is nominal.")
    lines += [
        "* *NEES below the bounds on the nominal plant* is the expected price of the rule: "
        "the nominal plant has no process noise, Q assumes some, so the covariance is larger "
        "than the error (conservative). On the matched plant (the Q model made real) the "
        "same filter is the check of the implementation.",
        "* *NEES above the bounds* (optimistic) with `single` and `centroid` is the EKF's "
        "inconsistency on weakly observable states: it linearizes the dipole coupling at a "
        "wrong gap in the first milliseconds and keeps too small a covariance on p2 (or "
        "p1 - p2) afterwards, the more so in runs that run away (the coupling vanishes).",
        "* *vf*: the control law has no integral action, so an unknown blood velocity "
        "biases the tracking whatever is fed back; estimating vf removes the bias of the "
        "estimate (and the filter's inconsistency), not the loop's."]
    return lines


def _rule_figures(args_scenarios, duration, label) -> dict:
    """The per-scenario numbers quoted in the report's header (noise, Q rule, start offset)."""
    noise, accel, offset = [], [], []
    for arg in args_scenarios:
        s, plan = _setup(arg, duration)
        n = np.asarray(s.simulation.noise_std, float)
        a = design_filter(s, plan, measure="positions").accel_std
        d = np.abs(np.asarray(s.simulation.x0, float) - plan.x_ref[0])
        noise.append(f"{label[arg]}: {n[0] * 1e3:.3g}, {n[1] * 1e3:.3g} mm and "
                     f"{n[2] * 1e3:.3g}, {n[3] * 1e3:.3g} mm/s")
        accel.append(f"{', '.join(f'{v:.2g}' for v in a)} m/s^2 for {label[arg]}")
        offset.append(f"{d[0] * 1e3:.3g}, {d[1] * 1e3:.3g} mm and {d[2]:.3g}, {d[3]:.3g} m/s "
                      f"for {label[arg]}")
    return {"noise": "; ".join(noise), "accel": "; ".join(accel), "offset": "; ".join(offset)}


def _strip(c):
    """JSON-safe case figures (no arrays)."""
    return json_safe({k: v for k, v in c.items() if k not in ("t", "seed0", "anees", "anis")})


def _engine_check(name, duration):
    """The batch loop against the engine with the filterpy class (seed 0, positions, as shipped)."""
    s, plan = _setup(name, duration)
    d = design_filter(s, plan, measure="positions")
    x0, P0 = d.prior(plan.x_ref[0])
    ekf = TwoRobotEKF(s.coefficients, d, x0, P0)
    r = simulate(s, plan=plan, estimator=ekf, measurement=d.measurement.H,
                 measurement_std=d.measurement.std, seed=0)
    noise = np.random.default_rng(0).standard_normal((plan.t.size, 2)) * d.measurement.std
    b = run_batch(plan, s.coefficients, np.asarray(s.simulation.x0)[None], noise[None], d,
                     contact_distance=s.coefficients.contact_distance)
    m = r.t.size
    return {"max_abs_state_difference": float(np.nanmax(np.abs(r.x - b.x[0, :m]))),
            "max_abs_estimate_difference": float(np.nanmax(np.abs(r.x_meas - b.x_hat[0, :m, :4])))}


def main(argv=None) -> dict:
    """Run the script with ``argv`` (default ``sys.argv[1:]``); the files it writes name it.

    Every Markdown, JSON and PNG file is written through :mod:`lti_microbots.reports.outputs`
    (atomically, with the provenance line of :mod:`lti_microbots.base.provenance` naming
    ``python analysis/observer_comparison.py ARGS``).
    """
    with command_recorded(script_command("analysis/observer_comparison.py", argv)):
        return _main(argv)


def _main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=["sim1", "sim2"])
    parser.add_argument("--seeds", type=int, default=50, help="noise seeds per case (>= 50 for "
                                                              "the report)")
    parser.add_argument("--duration", type=float, default=None,
                        help="shorten the horizon [s] (tests); the stats window is clipped")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--windows", type=int, default=21, help="sliding observability windows")
    parser.add_argument("--models", nargs="+", default=list(MEASUREMENT_MODELS),
                        choices=MEASUREMENT_MODELS, help="measurement models of the "
                                                            "Monte Carlo (default all)")
    parser.add_argument("--out", default="reports/observer")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()

    # observability
    obs_md = ["# Observability along the reference, per measurement model", "",
              "* **rank, cond**: the dual Silverman-Meadows matrix O(t) of the linearization "
              "(8) (exact jets, `ltv.observability_matrix_ltv`) at 501 samples; its "
              "condition number after Ruiz row/column equilibration does not depend on the "
              "units of states, outputs or time (a structural figure: it says whether O(t) is "
              "far from singular, not how much noise the estimate will carry).",
              "* **CRLB**: the Cramer-Rao bound, the smallest std of x(t0) that any unbiased "
              "estimator can reach from the samples of [t0, t0 + window] at the scenario's Ts "
              "with the measurement noise of the table (the discrete observability Gramian "
              "weighted by R^-1, `observer.sampled_information`). This is the figure in "
              "physical units: where it grows, the model degrades.",
              "* **Gramian**: the continuous observability Gramian of y = H x on [0, T] "
              "(`gramians.observability_gramian`, LSODA at rtol 1e-12, states in mm and mm/s); "
              "its eigenvalues are resolved only down to about 1e-12 of the largest (negative "
              "values below that are integration noise).", ""]
    obs_json = {}
    # the shown name is the scenario's own; file names use its file-safe stem (a path given
    # to --scenarios, spaces, slashes are fine)
    label = {arg: _setup(arg, args.duration)[0].name for arg in args.scenarios}
    stem = {arg: file_stem(label[arg]) for arg in args.scenarios}
    for arg in args.scenarios:
        s, plan = _setup(arg, args.duration)
        name, png = label[arg], f"observability_{stem[arg]}.png"
        models = [design_filter(s, plan, measure=m).measurement
                  for m in MEASUREMENT_MODELS]
        res = analyze_observability(plan.reference, models, sample_time=plan.sample_time,
                                       windows=args.windows)
        plot_observability(name, res, out / png)
        obs_md.append(observability_markdown(name, res, png))
        obs_json[name] = observability_dict(res)
        obs_json[name]["warnings"] = {
            m.name: observer_warnings(plan.reference, design_filter(s, plan,
                                                                           measure=m.name))
            for m in models}
        res0 = analyze_observability(plan.reference, models, sample_time=plan.sample_time,
                                        windows=1, estimate_vf=True, gramians=False)
        obs_json[name]["with_vf"] = {m: {"observable": e.profile.observable,
                                         "condition_median": float(np.median(
                                             e.profile.condition))}
                                     for m, e in res0.models.items()}
    write_text(out / "observability.md", "\n".join(obs_md))
    write_json(out / "observability.json", obs_json, indent=2)

    # Monte Carlo
    specs = _cases(args.scenarios, args.seeds, args.duration, args.models)
    if args.workers > 1:
        with ProcessPoolExecutor(max_workers=args.workers) as pool:
            results = list(pool.map(run_case, specs))
    else:
        results = [run_case(sp) for sp in specs]
    check = _engine_check(args.scenarios[0], args.duration)
    fig = _rule_figures(args.scenarios, args.duration, label)

    md = ["# Full-state vs observer-based feedback (lifting Assumption 1)", "",
          f"{args.seeds} noise seeds per case (seed k draws the noise of run k), run time "
          f"{{elapsed}} s on {args.workers} worker(s).", "",
          "**Filter**: `lti_microbots.observer.TwoRobotEKF` (filterpy `ExtendedKalmanFilter`), "
          "run here vectorised over the seeds (`observer.run_batch`, which reproduces the "
          "engine with the filterpy class: largest difference on the first scenario as "
          f"shipped, seed 0, positions: {check['max_abs_state_difference']:.2g} m in the "
          f"state, {check['max_abs_estimate_difference']:.2g} in the estimate).", "",
          "**One noise rule for every case** (never tuned per case): R = diag(std^2) with "
          f"the scenarios' measurement noise ({fig['noise']}; the velocities only for "
          "`full`); Q = piecewise-constant white acceleration on each robot, std "
          f"{ACCEL_FRACTION:.0%} of alpha_i u_max ({fig['accel']}), "
          "Q = Gamma diag(sigma_a^2) Gamma^T; prior mean x_r(0), std "
          f"{INITIAL_STD[0] * 1e3:g} mm and {INITIAL_STD[2]:g} m/s (vf: 0 and "
          f"{VF_STD * 1e3:g} mm/s, random walk {VF_WALK * 1e3:g} mm/s per sqrt(s)).", "",
          "**Settings**: *paper start*: the scenario as shipped (x0 off the reference by "
          f"{fig['offset']}); *local start*: x_r(0) + {LOCAL_FRACTION:g} (x0 - x_r(0)); "
          "*nominal* plant: the model exactly (what `lti-microbots simulate` runs); "
          "*matched* plant: the Q model's accelerations act on the true plant too (the "
          "filter's assumptions hold: the consistency check of the implementation).", "",
          "**Figures**: tracking std of x - x_r over the stats window (median over the "
          "completed runs); convergence time: first time after which both |p_i - p_ri| stay "
          f"below {CONVERGENCE_BOUND * 1e3:g} mm (inf: not within the horizon); saturation "
          "fraction: share of samples with the limit active (mean over runs); estimation "
          "RMSE of x_hat - x over the window (all runs); ANEES / ANIS: NEES / NIS averaged "
          "over the runs at each sample, against the two-sided chi-square 95 % bounds for "
          "that many runs; the share of window samples inside the bounds decides the "
          "verdict (>= 90 %: consistent; else conservative or optimistic, whichever side "
          "dominates).", ""]
    for arg in args.scenarios:
        name, fs = label[arg], stem[arg]
        order = ("state",) + MEASUREMENT_MODELS
        mine = sorted((c for c in results if c["scenario"] == arg),
                      key=lambda c: (order.index(c["model"]), c.get("estimate_vf", False),
                                     c.get("prior_scale", 0)))
        md += [f"## {name}", ""]
        for start, world, title in (("paper", "nominal", "paper start, nominal plant"),
                                    ("local", "nominal", "local start, nominal plant"),
                                    ("local", "matched", "local start, matched plant "
                                                         "(consistency check)")):
            sel = [c for c in mine if c["start"] == start and c["world"] == world]
            md += [f"### {name}: {title}", "", _comparison_table(sel), ""]
        sel = [c for c in mine if c["world"] == "vf"]
        md += [f"### {name}: blood velocity vf = {VF_TRUE * 1e3:g} mm/s unknown to the "
               "controller (local start)", "", _vf_table(sel), ""]
        md += _notes(arg, mine, name) + [""]
        _plot_consistency(name, mine, out / f"consistency_{fs}.png")
        _plot_tracking(name, mine, out / f"tracking_{fs}.png")
        md += [f"![consistency {name}](consistency_{fs}.png)", "",
               f"![tracking {name}](tracking_{fs}.png)", ""]
        for c in mine:
            if c["start"] == "paper" and c["model"] != "state":
                png = f"estimates_{fs}_{c['model']}.png"
                s0 = c["seed0"]
                plot_estimates(c["t"], s0["x"], s0["x_hat"], s0["sd"], out / png,
                                  title=f"{name}, EKF on '{c['model']}', paper start, seed 0",
                                  zoom=min(0.3, float(c["t"][-1])))
                md += [f"![estimates {name} {c['model']}]({png})", ""]
    elapsed = time.perf_counter() - t_start
    text = "\n".join(md).replace("{elapsed}", f"{elapsed:.0f}")
    write_text(out / "comparison.md", text + "\n")
    summary = {"seeds": args.seeds, "elapsed_s": elapsed, "engine_check": json_safe(check),
               "convergence_bound": CONVERGENCE_BOUND, "local_fraction": LOCAL_FRACTION,
               "cases": [_strip(c) for c in results]}
    write_json(out / "comparison.json", summary, indent=2)
    print(f"wrote {out} in {elapsed:.0f} s")
    return summary


if __name__ == "__main__":
    main()
