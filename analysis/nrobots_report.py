"""N robots under one input: maneuvers, the N-robot analogue of Proposition 1, conditioning vs N.

Run from the repository root::

    python analysis/nrobots_report.py            # full report into reports/design/
    python analysis/nrobots_report.py --quick --out /tmp/x   # reduced size (tests)

Writes ``nrobots.md``, ``nrobots.json`` and, without ``--quick``, one PNG per
maneuver scenario (analysis/scenarios/row3.toml, row4.toml, row4-reach.toml).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from lti_microbots.engine.simulation import track_maneuver  # noqa: E402
from lti_microbots.model import row  # noqa: E402
from lti_microbots.model.parameters import RowDesign  # noqa: E402
from lti_microbots.planning.maneuver import maneuver_from_input, plan_maneuver  # noqa: E402
from lti_microbots.planning.maneuver_linearization import maneuver_controllability  # noqa: E402
from lti_microbots.reports.markdown import markdown_table  # noqa: E402
from lti_microbots.reports.outputs import (  # noqa: E402
    command_recorded,
    save_figure,
    script_command,
    write_json,
    write_text,
)
from lti_microbots.scenario.load import load_scenario  # noqa: E402

#: The common test input of the design comparison: pieces [T/m] over the horizon.
PROBE_INPUT = (0.02, -0.01, 0.016, -0.02, 0.01)
PROBE_GAP = 20e-3  # [m] initial neighbour gaps of the design comparison
BASE = {"radius": 0.36e-3, "magnetic_ratio": 0.8, "wall_ratio": 0.5}
#: The maneuver scenarios of the report (analysis/scenarios/NAME.toml).
MANEUVERS = ("row3", "row4", "row4-reach")


def _design(n, **spread):
    """N robots: BASE values, with the keys in ``spread`` varied linearly over (lo, hi)."""
    cols = {}
    for key, base in BASE.items():
        lo, hi = spread.get(key, (base, base))
        cols[key] = list(np.linspace(lo, hi, n))
    return RowDesign.from_lists(cols["radius"], cols["magnetic_ratio"], cols["wall_ratio"])


def _probe(c, horizon):
    n = c.n_robots
    x0 = np.concatenate([-PROBE_GAP * np.arange(n), np.zeros(n)])
    plan = maneuver_from_input(c, x0, duration=horizon, u=PROBE_INPUT)
    return maneuver_controllability(plan)


def _row(label, c, mc, extra=""):
    ev = mc.eigenvalues
    smallest = ev[mc.resolved][0] if mc.rank else float("nan")
    cond = (f"{mc.condition:.3g}" if mc.condition is not None
            else f"not resolved (>= {mc.condition_bound:.3g})")
    return {"label": label, "a": list(c.a), "alpha": list(c.alpha), "rank": mc.rank,
            "n_states": 2 * c.n_robots, "controllable": mc.controllable,
            "smallest_resolved": float(smallest), "largest": float(ev[-1]),
            "condition": mc.condition, "condition_bound": mc.condition_bound,
            "sm_full_rank": int(mc.sm_full_rank.sum()), "sm_points": int(mc.sm_times.size),
            "sm_ratio_max": float(mc.sm_ratio.max()), "cond_text": cond, "note": extra}


def proposition_table(horizon, quick=False):
    """Which differences make three robots controllable (one common input, 20 mm gaps)."""
    n = 3
    cases = [
        ("identical robots", _design(n), ""),
        ("radius differs (0.30-0.42 mm)", _design(n, radius=(0.30e-3, 0.42e-3)),
         "a_i and e_ij differ, alpha_i equal"),
        ("magnetic ratio differs (0.6-0.97)", _design(n, magnetic_ratio=(0.6, 0.97)),
         "alpha_i, a_i, e_ij differ"),
        ("wall ratio differs (0.4-0.6)", _design(n, wall_ratio=(0.4, 0.6)),
         "only the drag a_i differs"),
    ]
    pair = RowDesign.from_lists([0.36e-3, 0.36e-3, 0.42e-3], [0.8, 0.8, 0.97], [0.5] * 3)
    cases.append(("robots 1 and 2 identical, 3 differs", pair, "one identical pair"))
    if quick:
        cases = cases[:1]
    rows = []
    for label, design, note in cases:
        c = row.RowCoefficients.from_design(design)
        rows.append(_row(label, c, _probe(c, horizon), note))
    c = row.RowCoefficients.from_design(_design(n, radius=(0.30e-3, 0.42e-3),
                                                magnetic_ratio=(0.6, 0.97)))
    rows.append(_row("all differ", c, _probe(c, horizon), "radius and magnetic ratio"))
    free = c.replace(e_matrix=((0.0,) * n,) * n)
    rows.append(_row("all differ, no interaction (e = 0)", free, _probe(free, horizon),
                     "rank N + 1 expected"))
    return rows


def conditioning_vs_n(ns, horizon):
    """The same family (radius 0.30-0.42 mm, magnetic ratio 0.6-0.97) for N robots."""
    rows = []
    for n in ns:
        c = row.RowCoefficients.from_design(_design(n, radius=(0.30e-3, 0.42e-3),
                                                    magnetic_ratio=(0.6, 0.97)))
        rows.append(_row(f"N = {n}", c, _probe(c, horizon)))
    return rows


def interaction_free_requirement(path, durations=(2.0, 3.0), pieces=200):
    """Smallest peak |u| [T/m] that meets a scenario's gap change WITHOUT the interaction.

    With ``e = 0`` the row is linear (``p_i'' = -a_i p_i' + alpha_i u``), so the
    ZOH discretization on ``pieces`` equal pieces is exact and a linear program
    (minimize t subject to |u_k| <= t and the terminal gap equations) gives the
    exact minimum peak input of a piecewise-constant plan. Compared with the
    plan's bound (``headroom * u_max``) it tells how much of the gap change the
    dipole interaction must supply. Returns one dict per duration [s].
    """
    from scipy.linalg import expm
    from scipy.optimize import linprog

    s = load_scenario(path)
    c = s.row
    n = c.n_robots
    a, alpha = np.asarray(c.a, float), np.asarray(c.alpha, float)
    A = np.block([[np.zeros((n, n)), np.eye(n)], [np.zeros((n, n)), -np.diag(a)]])
    B = np.concatenate([np.zeros(n), alpha])
    x0 = s.maneuver.x0
    out = []
    for T in durations:
        h = T / pieces
        aug = np.zeros((2 * n + 1, 2 * n + 1))
        aug[: 2 * n, : 2 * n], aug[: 2 * n, -1] = A, B
        E = expm(aug * h)
        Ad, Bd = E[: 2 * n, : 2 * n], E[: 2 * n, -1]
        powers = [np.eye(2 * n)]
        for _ in range(pieces):
            powers.append(Ad @ powers[-1])
        G = np.stack([powers[pieces - 1 - k] @ Bd for k in range(pieces)], axis=1)
        Gg = G[: n - 1] - G[1:n]
        need = np.asarray(s.maneuver.gap_change, float) * np.ones(n - 1) - row.gaps(
            powers[pieces] @ x0) + row.gaps(x0)
        cost = np.r_[np.zeros(pieces), 1.0]
        eye = np.eye(pieces)
        res = linprog(cost, A_ub=np.vstack([np.c_[eye, -np.ones(pieces)],
                                            np.c_[-eye, -np.ones(pieces)]]),
                      b_ub=np.zeros(2 * pieces), A_eq=np.c_[Gg, np.zeros(n - 1)], b_eq=need,
                      bounds=[(None, None)] * pieces + [(0, None)], method="highs")
        out.append({"scenario": s.name, "n_robots": n, "duration": T, "pieces": pieces,
                    "min_peak_u": float(res.x[-1]) if res.success else None,
                    "status": str(res.message), "u_max": s.controller.u_max,
                    "u": res.x[:-1].tolist() if res.success else None})
    return out


def interaction_direction_bound(path, *, u_bound=None, points=4001, angles=3601):
    """Which gap changes the interaction can supply along the input's own line.

    Exact identity (any N, vf = 0): ``q_i = p_i + v_i / a_i`` obeys ``q_i' = k_i u +
    F_i(p) / a_i`` with ``k_i = alpha_i / a_i``, so the q-gaps ``Q`` move as ``Q' = b u +
    h(g)``, ``b_i = k_i - k_{i+1}`` [m/s per T/m], ``h`` the interaction's gap rates, and
    ``g(T) = Q(T) - D (v(T) / a)``. For a direction ``lambda`` with ``lambda . b = 0`` the
    input drops out: ``lambda . (g(T) - g(0)) = int lambda . h dt - lambda . D v(T)/a``
    (robots at rest at 0). Along the line the input alone moves the gaps on,
    ``g = g(0) - b W`` (W = int u, every W without contact), this searches the
    ``lambda`` (unit, ``lambda . b = 0``) with ``lambda . h <= 0`` everywhere on it that
    maximizes ``lambda . target - level``, ``level = u_bound int_0^1s |sum_i mu_i k_i
    e^{-a_i t}| dt`` (``mu = D^T lambda``) the most the final input level can add through
    ``v(T)``. A positive margin says the target asks for more along ``lambda`` than
    the interaction can give on that line: a reading of why local plans stall, not a
    proof (trajectories leave the line; off it ``lambda . h`` can be positive, measured
    as ``off_line``: its largest value 0.25 mm and 0.5 mm off the line).

    Parameters
    ----------
    path : str or Path
        Scenario file with a ``[maneuver]`` table (N = 3 or 4).
    u_bound : float, optional
        Input bound [T/m] of the level term (default ``0.9 u_max``, the plan's bound).
    points : int
        Samples of the line ``g(0) - b W``, W in [-0.5, 0.5] T/m s.
    angles : int
        Directions tried in the plane ``lambda . b = 0`` (N = 4).

    Returns
    -------
    dict
        ``scenario``, ``n_robots``, ``b`` [m/s per T/m], ``u_bound`` [T/m],
        ``target`` (gap changes [m]) and, when such a direction exists,
        ``lambda`` (unit), ``lambda_target`` [m], ``level`` [m], ``margin`` [m]
        (``lambda_target - level``; > 0: the target asks more than the line gives)
        and ``off_line`` (largest ``lambda . h`` [m/s] at 0.25 and 0.5 mm off the
        line); ``lambda`` is None otherwise.
    """
    from scipy.integrate import quad

    s = load_scenario(path)
    c = s.row
    n = c.n_robots
    a, alpha, e = (np.asarray(v, float) for v in c.arrays())
    k = alpha / a
    D = np.eye(n - 1, n) - np.eye(n - 1, n, 1)
    b = D @ k
    contact = np.asarray(c.contact_distances, float)
    x0 = s.maneuver.x0
    g0 = row.gaps(x0)
    target = np.asarray(s.maneuver.gap_change, float) * np.ones(n - 1)
    ub = (0.9 * s.controller.u_max) if u_bound is None else float(u_bound)

    def h(g):
        p = np.concatenate([np.zeros(g.shape[:-1] + (1,)), -np.cumsum(g, axis=-1)], axis=-1)
        d = p[..., :, None] - p[..., None, :] + np.eye(n)
        return (-np.sum(np.sign(d) * e / np.abs(d) ** 4, axis=-1) / a) @ D.T

    # the line g0 - b W inside the no-contact set (W up to 0.5 T/m s past either end)
    W = np.linspace(-0.5, 0.5, points)
    G = g0[None, :] - np.outer(W, b)
    G = G[np.all(G > contact + s.maneuver.margin, axis=1)]
    H = h(G)
    perp = np.linalg.svd(b[None, :])[2][1:]  # orthonormal basis of b-perp (N-2 vectors)
    if perp.shape[0] not in (1, 2):
        raise ValueError(f"the direction test searches N = 3 or 4 robots, not {n}")

    def level(lam):
        mu = D.T @ lam
        return ub * quad(lambda t: abs(float(np.sum(mu * k * np.exp(-a * t)))), 0.0, 1.0,
                         limit=500, points=[1e-3, 1e-2])[0]

    best = None
    if perp.shape[0] == 1:
        cands = [perp[0], -perp[0]]
    else:
        th = np.linspace(0.0, 2 * np.pi, angles)
        cands = list(np.cos(th)[:, None] * perp[0] + np.sin(th)[:, None] * perp[1])
    for lam in cands:
        if np.max(H @ lam) <= 0:
            m = float(lam @ target) - level(lam)
            if best is None or m > best[0]:
                best = (m, lam)
    out = {"scenario": s.name, "n_robots": n, "b": b.tolist(), "u_bound": ub,
           "target": target.tolist(), "lambda": None}
    if best is None:
        return out
    m, lam = best
    rng = np.random.default_rng(0)
    off = {}
    if perp.shape[0] >= 2:
        for r in (0.25e-3, 0.5e-3):
            ang = rng.uniform(0.0, 2 * np.pi, 200)
            dl = (np.cos(ang)[:, None] * perp[0] + np.sin(ang)[:, None] * perp[1]) * r
            pts = (G[::4, None, :] + dl[None, :, :]).reshape(-1, n - 1)
            pts = pts[np.all(pts > contact + s.maneuver.margin, axis=1)]
            off[f"{r * 1e3:g} mm"] = float(np.max(h(pts) @ lam))
    out.update({"lambda": lam.tolist(), "lambda_target": float(lam @ target),
                "level": level(lam), "margin": m, "off_line": off})
    return out


def maneuver_case(path, out_dir, plot):
    """Plan, check and track the [maneuver] of a scenario file."""
    s = load_scenario(path)
    t0 = time.perf_counter()
    # no work limit: row4-reach needs more than the CLI's MAX_MANEUVER_EVALUATIONS
    plan = plan_maneuver(s.row, s.maneuver, u_max=s.controller.u_max,
                            raise_on_failure=False, max_evaluations=None)
    t_plan = time.perf_counter() - t0
    mc = maneuver_controllability(plan)
    sim = s.simulation
    run = track_maneuver(plan, sim.x0, sample_time=sim.sample_time,
                            position_scale=s.controller.position_scale,
                            velocity_scale=s.controller.velocity_scale)
    res = {"scenario": s.name, "n_robots": s.n_robots, "plan_success": plan.success,
           "gap_change": (np.asarray(s.maneuver.gap_change, float)
                          * np.ones(s.n_robots - 1)).tolist(),
           "duration": plan.duration, "u_pieces": plan.u.tolist(),
           "plan_message": plan.message, "plan_seconds": t_plan, "energy": plan.energy,
           "max_abs_u": float(np.max(np.abs(plan.u))), "gap_miss": plan.gap_miss.tolist(),
           "velocity_miss": plan.velocity_miss.tolist(), "min_clearance": plan.min_clearance,
           "controllability": mc.as_dict(), "tracking_completed": run.completed,
           "tracking_initial_error": float(run.position_error[0]),
           "tracking_peak_error": float(np.max(run.position_error)),
           "tracking_final_error": run.final_position_error,
           "tracking_saturation": float(np.mean(run.saturated)),
           "sample_time": sim.sample_time}
    if plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        t = np.linspace(0, plan.duration, 401)
        g = row.gaps(plan.state(t))
        fig, ax = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
        for i in range(g.shape[1]):
            ax[0].plot(t, g[:, i] * 1e3, label=f"gap p{i + 1} - p{i + 2}")
        ax[0].set_ylabel("gap [mm]")
        ax[0].legend()
        ax[1].step(plan.t_nodes[:-1], plan.u, where="post", label="u_r (planned)")
        ax[1].plot(run.t, run.u, lw=0.8, label="u (TV-LQR)")
        ax[1].set_ylabel("u [T/m]")
        ax[1].legend()
        ax[2].semilogy(run.t, np.maximum(run.position_error, 1e-12) * 1e6,
                       label="max_i |p_i - p_ri|")
        ax[2].axhline(10, color="k", ls="--", lw=0.8, label="10 um")
        ax[2].set_ylabel("tracking error [um]")
        ax[2].set_xlabel("t [s]")
        ax[2].legend()
        change = ", ".join(f"{v * 1e3:+.3g}" for v in res["gap_change"])
        fig.suptitle(f"{s.name}: {s.n_robots} robots, gaps {change} mm in {plan.duration:g} s")
        fig.tight_layout()
        save_figure(fig, out_dir / f"nrobots_{s.name}.png", dpi=110)
        plt.close(fig)
    return res


def _md_rows(rows):
    return [[r["label"], f"{r['rank']} / {r['n_states']}",
             "yes" if r["controllable"] else "no", f"{r['smallest_resolved']:.3g}",
             f"{r['largest']:.3g}", r["cond_text"], f"{r['sm_full_rank']} / {r['sm_points']}",
             r["note"]] for r in rows]


HEAD = ["design", "Gramian rank (resolved)", "controllable", "smallest resolved eig",
        "largest eig", "condition", "S-M full rank", "note"]


def main(argv=None):
    """Run the script with ``argv`` (default ``sys.argv[1:]``); the files it writes name it.

    Every Markdown, JSON and PNG file is written through :mod:`lti_microbots.reports.outputs`
    (atomically, with the provenance line of :mod:`lti_microbots.base.provenance` naming
    ``python analysis/nrobots_report.py ARGS``).
    """
    with command_recorded(script_command("analysis/nrobots_report.py", argv)):
        return _main(argv)


def _main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="reduced size (no maneuvers, N <= 3)")
    p.add_argument("--out", default=str(ROOT / "reports" / "design"), help="output directory")
    p.add_argument("--from-json", metavar="PATH", help="rewrite nrobots.md from a saved "
                   "nrobots.json (no computation)")
    p.add_argument("--diagnose", action="store_true", help="print, for row3 and row4, the "
                   "smallest peak |u| that meets the gap change without the interaction "
                   "(exact linear program; no files written)")
    args = p.parse_args(argv)
    if args.diagnose:
        rows = [r for name in ("row3", "row4") for r in interaction_free_requirement(
            ROOT / "analysis" / "scenarios" / f"{name}.toml")]
        print(json.dumps([{k: v for k, v in r.items() if k != "u"} for r in rows], indent=1))
        return rows
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.from_json:
        results = json.loads(Path(args.from_json).read_text())
        write_markdown(results, out)
        return results
    horizon = 0.5 if args.quick else 1.0
    results = {"probe": {"input": PROBE_INPUT, "gap": PROBE_GAP, "horizon": horizon}}
    results["proposition"] = proposition_table(horizon, args.quick)
    results["conditioning"] = conditioning_vs_n((2,) if args.quick else (2, 3, 4, 5), horizon)
    results["maneuvers"] = [] if args.quick else [
        maneuver_case(ROOT / "analysis" / "scenarios" / f"{name}.toml", out, True)
        for name in MANEUVERS]
    results["interaction_free"] = [] if args.quick else [
        {k: v for k, v in r.items() if k != "u"} for name in ("row3", "row4")
        for r in interaction_free_requirement(ROOT / "analysis" / "scenarios" / f"{name}.toml")]
    results["direction_bound"] = [] if args.quick else [
        interaction_direction_bound(ROOT / "analysis" / "scenarios" / f"{name}.toml")
        for name in MANEUVERS]
    write_json(out / "nrobots.json", results, indent=1)
    write_markdown(results, out)
    return results


def write_markdown(results, out):
    """``nrobots.md`` from the results."""
    horizon = results["probe"]["horizon"]
    text = ["# N robots under one input: measured figures", "",
            "Gramians are reachability "
            "Gramians of the linearization in row coordinates (mean position / 0.1 m, gaps / "
            "1 mm, mean velocity / 0.1 m/s, gap rates / 10 mm/s; input in T/m); an "
            "eigenvalue is resolved when runs at rtol 1e-11 and 1e-9 agree to 1 %. "
            "Silverman-Meadows (S-M) is evaluated inside each input piece; full rank where "
            "sigma_min exceeds 10 x its measured rounding error.", "",
            f"## Which differences make three robots controllable\n\nAlong the row's response "
            f"to the input pieces {list(results['probe']['input'])} T/m over {horizon} s from "
            f"rest, gaps {results['probe']['gap'] * 1e3:.0f} mm.\n",
            markdown_table(HEAD, _md_rows(results["proposition"])),
            "## Conditioning against N\n\nRadius 0.30-0.42 mm and magnetic ratio 0.6-0.97 "
            "spread over the row, same probe.\n",
            markdown_table(HEAD, _md_rows(results["conditioning"]))]
    if results["maneuvers"]:
        mrows = [[m["scenario"], str(m["n_robots"]),
                  ", ".join(f"{v * 1e3:+.3g}" for v in m.get("gap_change", [])) or "?",
                  f"{m.get('duration', 2.0):g}",
                  "met" if m["plan_success"] else "NOT met",
                  f"{m['max_abs_u']:.3g}", f"{max(abs(v) for v in m['gap_miss']) * 1e6:.2g}",
                  ", ".join(f"{v * 1e3:.3g}" for v in m["velocity_miss"]),
                  f"{m['min_clearance'] * 1e3:.3g}",
                  f"{m['controllability']['rank']} / {2 * m['n_robots']}",
                  (f"{m['controllability']['condition']:.3g}"
                   if m["controllability"]["condition"] is not None else "not resolved"),
                  f"{m['tracking_peak_error'] * 1e6:.3g}",
                  f"{m['tracking_final_error'] * 1e6:.3g}"] for m in results["maneuvers"]]
        text += ["## Maneuvers, |u| <= 0.2 T/m (plan within 0.9 u_max)\n",
                 "Met means: the optimizer converged, the exact reference misses every "
                 "target gap by at most 1 um and no robots touch on a dense grid.\n",
                 "Tracking: sampled-data TV-LQR on the nonlinear row, noise free, from "
                 "`[simulation] x0` (positions on the reference, velocities v_i = alpha_i "
                 "1e-3: the state an extra input impulse of 1e-3 T/m s leaves).\n",
                 markdown_table(["scenario", "N", "gap changes [mm]", "T [s]", "plan",
                                 "max |u| [T/m]", "gap miss [um]",
                                 "relative velocities at T [mm/s]", "min clearance [mm]",
                                 "Gramian rank", "condition", "peak tracking error [um]",
                                 "final tracking error [um]"], mrows)]
    text += findings(results)
    write_text(out / "nrobots.md", "\n".join(text) + "\n")


def _get(rows, label):
    return next((r for r in rows if r["label"] == label), None)


def findings(results) -> list[str]:
    """The closing analysis, every figure taken from ``results``."""
    prop, cond = results["proposition"], results["conditioning"]
    ident = _get(prop, "identical robots")
    free = _get(prop, "all differ, no interaction (e = 0)")
    out = ["## What makes N robots controllable under one input", "",
           "Structure (exact, any N). With `w_i = (v_i + a_i p_i) / alpha_i` the model reads "
           "`p_i' = alpha_i w_i - a_i p_i`, `w_i' = u + F_i(p) / alpha_i` (F_i the dipole "
           "acceleration): the one input moves every w_i alike, and only the interaction "
           "changes their N - 1 differences.", ""]
    if free is not None:
        out.append(f"* C1 (interaction) is necessary: with e = 0 the differences `w_i - w_j` are "
                   f"invariant, so the reachable set has dimension N + 1 at most. Measured: "
                   f"Gramian rank {free['rank']} of {free['n_states']}, Silverman-Meadows full "
                   f"rank at {free['sm_full_rank']} of {free['sm_points']} times.")
    if ident is not None:
        out.append(f"* C2 (difference) is necessary: identical robots have an autonomous "
                   f"relative motion (u cancels from every difference), only the common mode "
                   f"moves. Measured: rank {ident['rank']} of {ident['n_states']}, "
                   f"Silverman-Meadows full rank at {ident['sm_full_rank']} of "
                   f"{ident['sm_points']} times.")
    others = [r for r in prop if r not in (ident, free)]
    if others:
        ok = [r["label"] for r in others if r["sm_full_rank"] == r["sm_points"]]
        bad = [r["label"] for r in others if r["sm_full_rank"] < r["sm_points"]]
        line = ("* With a difference between the robots, Silverman-Meadows has full (resolved) "
                "rank at every sample for: " + ("; ".join(ok) if ok else "none"))
        if bad:
            line += "; not at every sample for: " + "; ".join(bad)
        line += (". Full rank at one instant of an analytic stretch is sufficient for "
                 "controllability there, so each of these differences alone makes the row "
                 "controllable along the probe, as a1 != a2 or alpha1 != alpha2 does for two "
                 "robots (C2).")
        pair = _get(prop, "robots 1 and 2 identical, 3 differs")
        if pair is not None and pair["sm_full_rank"] == pair["sm_points"]:
            line += (" An identical pair is made controllable by a third, different robot "
                     "(the pair feels it at different distances): in this probe the N-robot "
                     "C2 is 'not all robots identical', not 'all pairs different'.")
        out.append(line + " C3 (a trajectory that is not critical) has no closed form for "
                   "N > 2; it is checked along each trajectory by these tests.")
        weak = [f"{r['label']}: {r['cond_text']}" for r in others]
        out.append("* The Gramian also prices the energy; its condition number: " +
                   "; ".join(weak) + ".")
    if cond:
        parts = [f"N = {r['label'].split('= ')[1]}: rank {r['rank']}/{r['n_states']}, "
                 f"smallest resolved eigenvalue {r['smallest_resolved']:.3g} of largest "
                 f"{r['largest']:.3g}, condition {r['cond_text']}, S-M "
                 f"{r['sm_full_rank']}/{r['sm_points']}" for r in cond]
        line = "* Conditioning against N (same family, same probe): " + "; ".join(parts) + "."
        full = [r for r in cond if r["controllable"]]
        ratios = [r["condition"] for r in full]
        if len(full) >= 2 and all(b > a for a, b in zip(ratios, ratios[1:], strict=False)):
            line += (" The condition number grows with N (" + ", ".join(
                f"{v:.2g}" for v in ratios) + "): each added robot adds a direction reached "
                "only through the interaction, with a much smaller Gramian eigenvalue.")
        unresolved = [r["label"] for r in cond if not r["controllable"]]
        if unresolved:
            line += (" Not resolved (rank below 2N at the stated resolution, reported as "
                     "such, not as a number): " + ", ".join(unresolved) + ".")
        out.append(line)
    for m in results.get("maneuvers", []):
        c = m["controllability"]
        cond_text = (f"{c['condition']:.3g}" if c["condition"] is not None
                     else "not resolved")
        change = ", ".join(f"{v * 1e3:+.3g}" for v in m.get("gap_change", []))
        out.append(f"* `{m['scenario']}` ({m['n_robots']} robots, gaps {change} mm in "
                   f"{m.get('duration', 2.0):g} s): plan "
                   f"{'met' if m['plan_success'] else 'NOT met'} ({m['plan_message']}; "
                   f"largest gap miss {max(abs(v) for v in m['gap_miss']) * 1e6:.3g} um, "
                   f"max |u| {m['max_abs_u']:.3g} T/m, min clearance "
                   f"{m['min_clearance'] * 1e3:.3g} mm), "
                   f"Gramian rank {c['rank']}/{2 * m['n_robots']} along it, condition "
                   f"{cond_text}; TV-LQR from x0 (velocity error alpha_i 1e-3, position error "
                   f"peaking at {m['tracking_peak_error'] * 1e6:.3g} um): final "
                   f"{m['tracking_final_error'] * 1e6:.3g} um (Ts = {m['sample_time']:g} s, "
                   f"noise free, {'below' if m['tracking_final_error'] < 10e-6 else 'above'} "
                   f"10 um).")
    free_rows = results.get("interaction_free", [])
    if free_rows:
        parts = [f"{r['scenario']} in {r['duration']:g} s: {r['min_peak_u']:.3g} T/m"
                 for r in free_rows if r["min_peak_u"] is not None]
        out.append("* Without the interaction (e = 0, the row is then linear; exact linear "
                   "program on 200 pieces, `--diagnose`) the smallest peak |u| that makes "
                   "the scenario's gap changes is: " + "; ".join(parts) + ", against "
                   "the plan's bound 0.9 u_max. One input alone reaches about two gap "
                   "directions (the integral of u and the final input level); the rest of "
                   "the change must come from the dipole interaction.")
    for d in results.get("direction_bound", []):
        if d.get("lambda") is None:
            out.append(f"* Direction test, `{d['scenario']}`: no direction lambda (lambda . b "
                       "= 0) in which the interaction only lowers lambda . g along the "
                       "input's line: nothing in this test stands against the target.")
            continue
        lam = ", ".join(f"{v:.3g}" for v in d["lambda"])
        verdict = ("asks more than the interaction gives there" if d["margin"] > 0
                   else "is within it")
        off = "; ".join(f"{k} off the line up to {v * 1e3:.3g} mm/s"
                        for k, v in d["off_line"].items())
        out.append(f"* Direction test, `{d['scenario']}`: along the line the input moves "
                   f"the gaps on (b = k_i - k_(i+1), k_i = alpha_i / a_i) the interaction "
                   f"only lowers lambda . g for lambda = ({lam}) (lambda . b = 0, where u "
                   f"drops out exactly); the target needs lambda . dg = "
                   f"{d['lambda_target'] * 1e3:.3g} mm, the final input level (|u| <= "
                   f"{d['u_bound']:.3g} T/m, through v(T)) adds at most "
                   f"{d['level'] * 1e3:.3g} mm: the target {verdict} (margin "
                   f"{d['margin'] * 1e3:.3g} mm). A reading, not a proof: lambda . h is "
                   + (f"positive off the line ({off})." if off else "checked on the line "
                      "only."))
    if any(d.get("lambda") is not None and d["margin"] > 0
           for d in results.get("direction_bound", [])):
        out.append("* So the four-robot target 'every gap +2 mm' is not met (the local "
                   "planner stalls at the best miss above, also at T = 3 and 5 s and with "
                   "the full u_max) and not shown infeasible; the direction test says why "
                   "it is out of the interaction's easy reach. `row4-reach` (same row, same "
                   "start, same bounds and criterion) asks gap changes on the reachable side "
                   "of that direction (next to the best terminal gaps the planner reaches "
                   "for row4): it is the four-robot maneuver that is planned, shown "
                   "controllable and tracked (docs/nrobots.md).")
    out.append("")
    return out


if __name__ == "__main__":
    main()
