"""Implementations of the ``lti-microbots`` subcommands beyond ``params``.

Each takes the parsed ``argparse`` namespace, turns it into explicit
keyword arguments of the library (the engine computes, the reports render)
and returns the exit status. No other module of the package reads the
namespace (``tests/test_study_layers.py`` checks it).
"""

from __future__ import annotations

import sys
from pathlib import Path

from ..base.docstrings import Fragments
from ..base.errors import InputError, PathText
from ..scenario.load import load_scenario

__all__ = [
    "plan", "controllability", "observability", "simulate", "montecarlo", "compare",
    "reproduce", "atlas",
]

#: Docstring fragment of the handlers.
_DOCS = Fragments(status="""
    Returns
    -------
    int
        Exit status 0 (errors are raised).""")


def _two_robots(args, name: str) -> None:
    """InputError for a row of N > 2 robots: these commands are written for two."""
    n = load_scenario(args.scenario).n_robots
    if n > 2:
        raise InputError("n_robots", n, f"`{name}` is written for two robots; a row of N "
                         "robots has `params` and `plan` (its [maneuver], controllability "
                         "along it)")


def _with_start(scenario, args):
    """``scenario`` with ``--start`` and ``--join-time`` applied to ``[reference]``."""
    changes = {k: getattr(args, k, None) for k in ("start", "join_time")}
    changes = {k: v for k, v in changes.items() if v is not None}
    return scenario.with_reference(**changes) if changes and scenario.n_robots == 2 else scenario


@_DOCS
def plan(args) -> int:
    """``lti-microbots plan SCENARIO [--json] [--out DIR] [--points N] [--minimum-time]``.

    For a row of N > 2 robots: the ``[maneuver]`` of :mod:`lti_microbots.planning.maneuver`,
    with its reachability verdict (``--minimum-time``: and the shortest horizon).

    Parameters
    ----------
    args : argparse.Namespace
        ``scenario``, ``points``, ``json``, ``out``, ``minimum_time``.

    %(status)s
    """
    scenario = load_scenario(args.scenario)
    minimum_time = bool(getattr(args, "minimum_time", False))
    if scenario.n_robots > 2:
        return _plan_row(scenario, points=getattr(args, "points", 501), json=args.json,
                         out=args.out, minimum_time=minimum_time)
    if minimum_time:
        raise InputError("--minimum-time", True, "is for the [maneuver] of a row of N > 2 "
                         "robots (its reachability check)")
    from ..reports.outputs import emit_json
    from ..reports.plan import plan_dict, plan_text, write_plan_report
    from ..studies.controllability import plan_scenario

    points = getattr(args, "points", 501)
    reference = plan_scenario(scenario)
    u_max = scenario.controller.u_max
    if args.json:
        emit_json(plan_dict(reference, points, name=scenario.name, u_max=u_max))
    else:
        sys.stdout.write(plan_text(reference, points, name=scenario.name, u_max=u_max))
    if args.out:
        write_plan_report(scenario, reference, args.out, points, stem=scenario.name)
    return 0


def _plan_row(scenario, *, points: int, json: bool, out, minimum_time: bool = False) -> int:
    """``plan`` for a row of N > 2 robots (:func:`lti_microbots.reports.maneuver.maneuver_report`).

    Raises ComputationError (``partial`` the plan) when the maneuver is not met.
    """
    from ..base.errors import ComputationError
    from ..base.progress import progress_bar
    from ..reports.maneuver import maneuver_report, plan_text, tracking_text
    from ..reports.nonlinear import reachability_text
    from ..reports.outputs import emit_json

    with progress_bar(4, unit="step", desc=f"plan {scenario.name}") as bar:
        plan, mc, data = maneuver_report(scenario, points=points, out=out, progress=bar,
                                         minimum_time=minimum_time)
    if json:
        emit_json(data)
    else:
        text = plan_text(plan, mc) + tracking_text(data["tracking"])
        if "accessibility" in data:
            from ..reports.nonlinear import nonlinear_text

            sm = data["accessibility"]["silverman_meadows_full"]
            text += nonlinear_text(data["accessibility"], data["invariants"], linear=(
                f"full rank at {sum(sm)} of {len(sm)} mid-pieces; Gramian "
                + ("controllable" if mc.controllable else "controllability not shown")),
                linear_controllable=mc.controllable)
        sys.stdout.write(text + reachability_text(data["reachability"]))
    if not plan.success:
        raise ComputationError(f"maneuver not met: {plan.message}", partial=plan)
    return 0


def controllability(args) -> int:
    """``lti-microbots controllability SCENARIO [--json] [--out DIR] [--points N] [--window S]``.

    Identical robots get the pointwise answer (C2 fails, exit 0); a Gramian
    that cannot be computed keeps C1-C3 and det Gamma (printed, and the JSON
    file with ``--out``) and exits 1 with one line.

    Parameters
    ----------
    args : argparse.Namespace
        ``scenario``, ``points``, ``window`` [s], ``json``, ``out``.

    Returns
    -------
    int
        Exit status: 0, or 1 when the Gramian failed (errors are raised).
    """
    from ..base.errors import ComputationError
    from ..ltv.controllability import identical_robots
    from ..reports.controllability import controllability_report, controllability_text
    from ..reports.outputs import emit_json, output_path, prepare_out, write_json
    from ..reports.pointwise import identical_robots_dict, pointwise_text

    _two_robots(args, "controllability")
    scenario = load_scenario(args.scenario)
    points = getattr(args, "points", 501)
    failed = None
    if identical_robots(scenario.coefficients):  # an answer (C2 fails), exit 0
        d = identical_robots_dict(scenario, points)
    else:
        from ..base.progress import progress_bar

        try:
            with progress_bar(5 if args.out else 4, unit="step",
                              desc=f"controllability {scenario.name}") as bar:
                _, result, scaled, d = controllability_report(
                    scenario, points=points, window=getattr(args, "window", None),
                    out=args.out, stem=scenario.name, progress=bar)
        except ComputationError as exc:
            if not (isinstance(exc.partial, dict) and "conditions" in exc.partial):
                raise
            d, failed = exc.partial, str(exc)
    if "gramian_error" in d:  # no Gramian: the pointwise answer, JSON file with --out
        if args.json:
            emit_json(d)
        else:
            sys.stdout.write(pointwise_text(d))
        if args.out:
            write_json(output_path(prepare_out(args.out), scenario.name, "controllability",
                                   "json"), d)
        if failed is None:
            return 0
        sys.stderr.write(" ".join(f"lti-microbots: failed: {failed}".split()) + "\n")
        return 1
    if args.json:
        emit_json(d)
    else:
        sys.stdout.write(controllability_text(result, scaled=scaled, warnings=d["warnings"],
                                              name=scenario.name, nonlinear=d))
    return 0


def simulate(args) -> int:
    """``lti-microbots simulate SCENARIO [--json] [--out DIR] [--observer ekf --measure M]``.

    The flags override the scenario (``--sample-time``, ``--noise-std`` on
    all four states, ``--seed``, ``--measure-period``, ``--delay``) and
    choose the loop (:func:`lti_microbots.studies.closed_loop.run_closed_loop`).

    Parameters
    ----------
    args : argparse.Namespace
        ``scenario``, ``sample_time`` [s], ``noise_std`` (SI), ``seed``,
        ``observer``, ``measure``, ``measure_std`` [m], ``controller``, ``vf``
        [m/s], ``measure_period`` [s], ``delay``, ``json``, ``out``.

    Returns
    -------
    int
        By the verdict (:func:`lti_microbots.engine.verdicts.exit_code`): 0
        converged, 3 not converged or diverged, 1 contact or estimator
        diverged (one line on stderr when not converged).
    """
    from ..engine.verdicts import exit_code
    from ..estimation.sensing import with_sensing
    from ..reports.closed_loop import (
        run_stem,
        simulation_notes,
        simulation_text,
        write_simulation_files,
    )
    from ..reports.outputs import emit_json
    from ..studies.closed_loop import run_closed_loop

    scenario = _with_start(load_scenario(args.scenario), args)
    changes = {}
    if getattr(args, "sample_time", None) is not None:
        changes["sample_time"] = args.sample_time
    if getattr(args, "noise_std", None) is not None:
        changes["noise_std"] = (args.noise_std,) * (2 * scenario.n_robots)
    if getattr(args, "seed", None) is not None:
        changes["seed"] = args.seed
    if changes:
        scenario = scenario.with_simulation(**changes)
    if getattr(args, "integral", False):
        scenario = scenario.with_controller(integral=True)
    scenario = with_sensing(scenario, period=getattr(args, "measure_period", None),
                            delay=getattr(args, "delay", None))
    run = run_closed_loop(scenario, controller=getattr(args, "controller", None),
                          vf=getattr(args, "vf", None), observer=getattr(args, "observer", None),
                          measure=getattr(args, "measure", None),
                          measure_std=getattr(args, "measure_std", None))
    result = run.result
    notes = simulation_notes(run)
    if args.json:
        emit_json(result.summary())
    else:
        sys.stdout.write(simulation_text(scenario, result) + notes)
    if args.out:
        write_simulation_files(scenario, result, run.plan, Path(args.out), notes=notes)
        if run.ekf is not None:
            from ..reports.estimate import write_estimate_files

            write_estimate_files(scenario, result, run.ekf, Path(args.out),
                                 stem=run_stem(scenario, result))
    code = exit_code(run.verdict)
    if code == 1:  # exit 3 (not converged, diverged): the ConvergenceWarning says it on stderr
        sys.stderr.write(" ".join(f"lti-microbots: {run.verdict}: {result.message}"
                                  .split("\n")) + "\n")
    return code


@_DOCS
def observability(args) -> int:
    """``lti-microbots observability SCENARIO [--measure M] [--measure-std S] [...]``.

    Rank, equilibrated condition, Gramian and Cramer-Rao bounds along the
    reference for one measurement model (``--measure``) or all of them.

    Parameters
    ----------
    args : argparse.Namespace
        ``scenario``, ``measure``, ``measure_std`` [m], ``points``, ``window``
        [s], ``json``, ``out``.

    %(status)s

    Raises
    ------
    InputError
        A bad scenario, model, std or ``--out``.
    """
    from ..reports.observability import (
        observability_report,
        observability_text,
        write_observability_files,
    )
    from ..reports.outputs import emit_json

    _two_robots(args, "observability")
    scenario = load_scenario(args.scenario)
    result, obj = observability_report(
        scenario, measure=getattr(args, "measure", None),
        measure_std=getattr(args, "measure_std", None),
        points=getattr(args, "points", None) or 501, window=getattr(args, "window", None))
    if args.out:
        write_observability_files(scenario.name, result, obj, args.out)
    if args.json:
        emit_json(obj)
    else:
        sys.stdout.write(observability_text(scenario.name, result, obj))
    return 0


def montecarlo(args) -> int:
    """``lti-microbots montecarlo SCENARIO --runs N --spread S [...]``.

    Two robots or a row of N (tracked along its ``[maneuver]`` by a kind
    registered for N; another kind is refused naming ``--controller``).

    Parameters
    ----------
    args : argparse.Namespace
        ``scenario``, ``runs``, ``spread``, ``x0_spread``, ``seed``,
        ``workers``, ``controller``, ``measure``, ``measure_period`` [s],
        ``delay``, ``json``, ``out``.

    Returns
    -------
    int
        Exit status 0 (errors are raised: InputError, MonteCarloError).
    """
    import math

    from ..estimation.sensing import with_sensing
    from ..reports.montecarlo import study_text, write_study_files
    from ..reports.outputs import emit_json, prepare_out
    from ..studies.montecarlo.study import run_study

    runs = getattr(args, "runs", 100)
    spread = getattr(args, "spread", 0.05)
    x0_spread = getattr(args, "x0_spread", 0.0) or 0.0
    seed = getattr(args, "seed", 0) or 0
    workers = getattr(args, "workers", 1) or 1
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise InputError("runs", runs, "must be an integer >= 1")
    if not (isinstance(spread, (int, float)) and math.isfinite(spread) and 0 <= spread < 1):
        raise InputError("spread", spread, "must be in [0, 1)")
    if not (isinstance(x0_spread, (int, float)) and math.isfinite(x0_spread)
            and x0_spread >= 0):
        raise InputError("x0-spread", x0_spread, "must be a number >= 0")
    scenario = with_sensing(_with_start(load_scenario(args.scenario), args),
                            period=getattr(args, "measure_period", None),
                            delay=getattr(args, "delay", None))
    out = prepare_out(args.out) if getattr(args, "out", None) else None
    from ..base.progress import progress_bar

    bar = progress_bar(runs, unit="run", desc=f"montecarlo {scenario.name}")
    try:
        result = run_study(scenario, runs, float(spread), x0_spread=float(x0_spread),
                           seed=int(seed), workers=int(workers), progress=bar,
                           controller=getattr(args, "controller", None),
                           measure=getattr(args, "measure", None))
    finally:
        bar.close()
    if out is not None:
        try:
            write_study_files(result, out)
        except OSError as exc:
            raise InputError("--out", PathText(str(args.out)),
                             f"cannot write there ({exc.strerror or exc})") from None
    if args.json:
        emit_json(result.summary())
    else:
        sys.stdout.write(study_text(result))
    return 0


@_DOCS
def reproduce(args) -> int:
    """``lti-microbots reproduce [--out DIR] [--json]``: the paper's Figure 2 and Table II.

    Both paper scenarios, their sensitivity, initial-error and stability tables,
    written under ``--out`` (:func:`~lti_microbots.reports.closed_loop.write_reproduction`).

    Parameters
    ----------
    args : argparse.Namespace
        ``out`` (default ``reports``), ``json``.

    %(status)s
    """
    import time

    from ..base.progress import progress_bar
    from ..reports.closed_loop import reproduction_summary, reproduction_text, write_reproduction
    from ..reports.outputs import emit_json
    from ..studies.reproduction import run_reproduction

    start = time.perf_counter()
    with progress_bar(None, unit="step", desc="reproduce") as bar:
        run = run_reproduction(progress=bar)
    elapsed = time.perf_counter() - start
    paths = write_reproduction(run, Path(args.out), elapsed=elapsed)
    summary = reproduction_summary(run, elapsed)
    summary["files"] = [str(p) for p in paths]
    if args.json:
        emit_json(summary)
    else:
        sys.stdout.write(f"wrote {', '.join(str(p) for p in paths)} in {elapsed:.1f} s\n")
        sys.stdout.write(reproduction_text(run))
    return 0


@_DOCS
def compare(args) -> int:
    """``lti-microbots compare SCENARIO [--controller K] [--measure M] [--sample-time TS]``.

    Every (controller, measurement, Ts) cell with the scenario's noise and seed,
    and once without noise, side by side in one table
    (:mod:`lti_microbots.studies.comparison`).

    Parameters
    ----------
    args : argparse.Namespace
        ``scenario``, ``sample_time`` (list, [s]), ``controller`` (list),
        ``measure`` (list), ``json``, ``out``.

    %(status)s

    Raises
    ------
    InputError
        A bad scenario, ``--sample-time`` above the duration or a bad ``--out``.
    """
    from ..controllers.registry import get_kind
    from ..reports.comparison import compare_dict, compare_markdown, write_compare_files
    from ..reports.outputs import emit_json
    from ..studies.comparison import compare as compare_rows
    from ..studies.comparison import default_controllers

    scenario = _with_start(load_scenario(args.scenario), args)
    controllers = getattr(args, "controller", None)
    controllers = (tuple(dict.fromkeys(controllers)) if controllers
                   else default_controllers(scenario.n_robots))
    measures = tuple(dict.fromkeys(getattr(args, "measure", None) or ("full", "positions")))
    sample_times = getattr(args, "sample_time", None)
    if sample_times is not None:
        sample_times = sorted(set(sample_times))
        for ts in sample_times:
            if ts > scenario.simulation.duration:
                raise InputError("--sample-time", ts, "must be <= simulation.duration", "s")
    from ..base.progress import progress_bar

    n_ts = len(sample_times or {scenario.simulation.sample_time, 1e-2})
    total = n_ts * sum(len(measures) if get_kind(k).measures else 1 for k in controllers)
    with progress_bar(total, unit="row", desc=f"compare {scenario.name}") as bar:
        rows = compare_rows(scenario, controllers=controllers, measures=measures,
                            sample_times=sample_times, progress=bar)
    if getattr(args, "out", None):
        write_compare_files(scenario.name, rows, args.out)
    if args.json:
        emit_json(compare_dict(scenario.name, rows))
    else:
        sys.stdout.write(compare_markdown(scenario.name, rows))
    return 0


@_DOCS
def atlas(args) -> int:
    """``lti-microbots atlas SCENARIO --vary KEY=LO:HI[:N] [...] [--json] [--out DIR]``.

    The design atlas over a grid of scenario keys
    (:func:`~lti_microbots.studies.atlas.grid_runner.run_atlas`, on ``--workers``).

    Parameters
    ----------
    args : argparse.Namespace
        ``scenario``, ``vary`` (list of ``KEY=LO:HI[:N]``), ``workers``, ``json``, ``out``.

    %(status)s

    Raises
    ------
    InputError
        Bad axes (more than two without ``--json``), scenario or ``--out``.
    """
    from ..reports.atlas import atlas_text, write_atlas_files
    from ..reports.outputs import emit_json, prepare_out
    from ..studies.atlas.figures import AtlasSettings
    from ..studies.atlas.grid import parse_vary
    from ..studies.atlas.grid_runner import run_atlas

    axes = [parse_vary(v) for v in args.vary or []]
    if len(axes) > 2 and not args.json:
        raise InputError("--vary", len(axes), "more than two axes need --json (no heatmap)")
    if args.out:
        prepare_out(args.out)  # a bad --out is refused before the work
    result = run_atlas(args.scenario, axes, settings=AtlasSettings(), workers=args.workers)
    if args.out:
        write_atlas_files(result, args.out)
    if args.json:
        emit_json(result.to_dict())
    else:
        sys.stdout.write(atlas_text(result))
    return 0
