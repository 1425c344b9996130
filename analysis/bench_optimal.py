"""Benchmark of the nonlinear optimal control of the row: CasADi + IPOPT beside python-control.

Writes ``reports/performance/optimal.json`` and prints its tables.
Run: ``python analysis/bench_optimal.py [--pieces M] [--repeat R] [--quick] [--out DIR]``.

A. The same small minimum-energy problem solved by
   :func:`lti_microbots.planning.optimal.solve_optimal` (multiple shooting, RK4,
   IPOPT) and by python-control's ``control.optimal.solve_ocp`` (single shooting
   of the row sampled per piece, SLSQP with finite differences;
   :mod:`lti_microbots.planning.optimal_pycontrol`): sim1 from its reference
   state to where a seeded input takes it in M pieces of 10 ms. Wall times
   (best of R), their ratio, and how far the two solutions are apart.
B. The sim2 join from Table I's x0 onto the paper's reference x_r(T), |u| <=
   0.2 T/m, gaps >= contact + 0.5 mm, 10 ms pieces, at T = 3, 2, 1.5, 1 s:
   status, iterations, solve time, max |u|, replay misses.
C. (not with ``--quick``) The shortest join times of sim1 and sim2 (bisection,
   5 ms resolution) and the row3/row4 maneuver verdicts
   (:func:`lti_microbots.planning.reachability.reachability`, shortest horizon
   bisected on [0.01 s, T] at 5 ms).

No timing is asserted anywhere; the numbers are this machine's, under its load.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from lti_microbots.planning import optimal as opt  # noqa: E402
from lti_microbots.planning.optimal_problem import (  # noqa: E402
    OptimalControlProblem,
    TerminalTarget,
    join_problem,
    maneuver_problem,
)
from lti_microbots.planning.optimal_pycontrol import solve_with_python_control  # noqa: E402
from lti_microbots.planning.reachability import reachability  # noqa: E402
from lti_microbots.reports.outputs import command_recorded, script_command, write_json  # noqa: E402
from lti_microbots.scenario.load import load_scenario  # noqa: E402
from lti_microbots.studies.controllability import plan_scenario  # noqa: E402


def small_problem(pieces: int, seed: int = 0) -> OptimalControlProblem:
    """sim1, M pieces of 10 ms, from x_r(0) to where u_r + a seeded wiggle takes it."""
    s = load_scenario("sim1")
    ref = plan_scenario(s)
    T = 0.01 * pieces
    x0 = ref.state(0.0)[0]
    mid = np.linspace(0.0, T, pieces, endpoint=False) + T / (2 * pieces)
    u = ref.input(mid) + np.random.default_rng(seed).uniform(-0.02, 0.02, pieces)
    p0 = OptimalControlProblem(s.coefficients, tuple(x0), TerminalTarget("state", tuple(x0)),
                               T, pieces, 0.2, 5e-4, substeps=60)
    return p0.replace(target=TerminalTarget("state", tuple(opt.replay(p0, u).x[-1])))


def _best(fn, repeat):
    best, out = None, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        dt = time.perf_counter() - t0
        best = dt if best is None else min(best, dt)
    return best, out


def side_by_side(pieces: int, repeat: int) -> dict:
    """Part A: CasADi against solve_ocp on the same problem."""
    p = small_problem(pieces)
    t_c, mine = _best(lambda: opt.solve_optimal(p), repeat)
    t_p, theirs = _best(lambda: solve_with_python_control(p), repeat)
    return {"pieces": pieces, "horizon_s": p.horizon, "casadi_s": t_c,
            "casadi_ipopt_s": mine.solve_time, "casadi_iterations": mine.iterations,
            "python_control_s": t_p, "ratio": t_p / t_c,
            "casadi_success": mine.success, "python_control_success": theirs.success,
            "max_abs_du": float(np.max(np.abs(mine.u - theirs.u))),
            "energy_rel_diff": abs(mine.energy - theirs.energy) / mine.energy,
            "energy": mine.energy}


def _row(T, res) -> dict:
    return {"T_s": T, "success": res.success, "status": res.status,
            "iterations": res.iterations, "solve_s": res.solve_time, "build_s": res.build_time,
            "max_abs_u": res.max_input_ratio * res.problem.u_max, "energy": res.energy,
            "replay_miss_m": res.replay_terminal_miss,
            "replay_velocity_miss_m_s": res.replay_velocity_miss,
            "replay_discrepancy_m": res.replay_discrepancy, "substeps": res.substeps}


def sim2_joins(horizons) -> list[dict]:
    """Part B."""
    s = load_scenario("sim2")
    ref = plan_scenario(s)
    out = []
    for T in horizons:
        p = join_problem(s.coefficients, s.simulation.x0, ref, T, u_max=0.2, margin=5e-4)
        out.append(_row(T, opt.solve_optimal(p)))
    return out


def shortest_joins() -> dict:
    """Part C, joins: bisection at 5 ms resolution."""
    out = {}
    for name, bracket in (("sim1", (0.05, 0.5)), ("sim2", (1.0, 1.5))):
        s = load_scenario(name)
        ref = plan_scenario(s)
        t0 = time.perf_counter()
        m = opt.minimum_time(lambda T, s=s, ref=ref: join_problem(
            s.coefficients, s.simulation.x0, ref, T, u_max=0.2, margin=5e-4), *bracket,
            tol=0.005)
        out[name] = {"minimum_time_s": m.minimum_time, "longest_failed_s": m.infeasible_time,
                     "bracket_s": list(bracket), "wall_s": time.perf_counter() - t0,
                     "history": [list(h) for h in m.history]}
    return out


def maneuvers() -> dict:
    """Part C, rows: the reachability verdict of each [maneuver] (10 ms pieces)."""
    out = {}
    for name in ("row3", "row4"):
        s = load_scenario(str(ROOT / "analysis" / "scenarios" / f"{name}.toml"))
        p = maneuver_problem(s.row, s.maneuver, u_max=s.controller.u_max)
        t0 = time.perf_counter()
        v = reachability(p, time_bracket=(0.01, p.horizon), time_tol=0.005)
        rec = {"verdict": v.verdict, "reason": v.reason, "minimum_time_s": v.minimum_time,
               "wall_s": time.perf_counter() - t0, "plan": _row(p.horizon, v.plan)}
        if v.closest is not None:
            rec["closest"] = _row(p.horizon, v.closest)
            rec["closest_gaps_m"] = (-np.diff(v.closest.replay_result.x[-1][:4])).tolist()
        out[name] = rec
    return out


def _table(result) -> str:
    a = result["side_by_side"]
    lines = [f"A. same problem, sim1, {a['pieces']} pieces of 10 ms (best of {result['repeat']})",
             "| solver | wall [s] | success |", "|---|---|---|",
             f"| CasADi + IPOPT | {a['casadi_s']:.4g} | {a['casadi_success']} |",
             f"| python-control solve_ocp | {a['python_control_s']:.4g} | "
             f"{a['python_control_success']} |",
             f"ratio solve_ocp / CasADi = {a['ratio']:.4g}; max |du| = {a['max_abs_du']:.3g} "
             f"T/m; energy relative difference {a['energy_rel_diff']:.3g}", "",
             "B. sim2 join onto x_r(T), |u| <= 0.2 T/m, gap >= contact + 0.5 mm",
             "| T [s] | status | iter | solve [s] | max abs u [T/m] | replay miss [m] |",
             "|---|---|---|---|---|---|"]
    for r in result["sim2_joins"]:
        lines.append(f"| {r['T_s']:g} | {r['status']} | {r['iterations']} | "
                     f"{r['solve_s']:.3g} | {r['max_abs_u']:.4g} | {r['replay_miss_m']:.3g} |")
    for name, r in result.get("shortest_joins", {}).items():
        lines.append(f"C. {name}: shortest join {r['minimum_time_s']} s "
                     f"(longest failed {r['longest_failed_s']} s)")
    for name, r in result.get("maneuvers", {}).items():
        lines.append(f"C. {name}: {r['verdict']}: {r['reason']}")
    return "\n".join(lines)


def main(argv=None):
    """Run the benchmark with ``argv`` (default ``sys.argv[1:]``); returns the JSON dict."""
    with command_recorded(script_command("analysis/bench_optimal.py", argv)):
        return _main(argv)


def _main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pieces", type=int, default=5, help="pieces of the side-by-side problem")
    ap.add_argument("--repeat", type=int, default=2,
                    help="best of this many runs (the first loads IPOPT's library)")
    ap.add_argument("--quick", action="store_true", help="parts A and B (T = 3 s) only")
    ap.add_argument("--out", default=str(ROOT / "reports" / "performance"))
    args = ap.parse_args(argv)
    result = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                          "load_average": list(os.getloadavg())},
              "repeat": args.repeat,
              "side_by_side": side_by_side(args.pieces, args.repeat),
              "sim2_joins": sim2_joins((3.0,) if args.quick else (3.0, 2.0, 1.5, 1.0))}
    if not args.quick:
        result["shortest_joins"] = shortest_joins()
        result["maneuvers"] = maneuvers()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "optimal.json", result, indent=2)
    print(_table(result))
    return result


if __name__ == "__main__":
    main()
