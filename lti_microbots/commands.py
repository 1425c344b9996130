"""Implementations of the ``lti-microbots`` subcommands beyond ``params``.

Each takes the parsed ``argparse`` namespace and returns the exit status.
"""

from __future__ import annotations

import sys

from .errors import InputError
from .scenario import load_scenario

__all__ = [
    "plan", "controllability", "observability", "simulate", "montecarlo", "compare",
    "reproduce", "atlas",
]


def _two_robots(args, name: str) -> None:
    """InputError for a row of N > 2 robots: these commands are written for two."""
    n = load_scenario(args.scenario).n_robots
    if n > 2:
        raise InputError("n_robots", n, f"`{name}` is written for two robots; a row of N "
                         "robots has `params` and `plan` (its [maneuver], controllability "
                         "along it)")


def plan(args) -> int:
    """``lti-microbots plan SCENARIO [--json] [--out DIR] [--points N]``.

    For a row of N > 2 robots: the ``[maneuver]`` of :mod:`lti_microbots.maneuver`.

    Parameters
    ----------
    args : argparse.Namespace
        ``scenario``, ``points``, ``json``, ``out``.

    Returns
    -------
    int
        Exit status 0 (errors are raised).
    """
    scenario = load_scenario(args.scenario)
    if scenario.n_robots > 2:
        from .maneuver_report import plan_command as maneuver_plan

        return maneuver_plan(args)
    from .controllability_report import plan_dict, plan_text, write_plan_report
    from .controllability_study import plan_scenario
    from .outputs import emit_json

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
    from .controllability import identical_robots
    from .controllability_report import (
        controllability_report,
        controllability_text,
        identical_robots_dict,
        pointwise_text,
    )
    from .errors import ComputationError
    from .outputs import emit_json, output_path, prepare_out, write_json

    _two_robots(args, "controllability")
    scenario = load_scenario(args.scenario)
    points = getattr(args, "points", 501)
    failed = None
    if identical_robots(scenario.coefficients):  # an answer (C2 fails), exit 0
        d = identical_robots_dict(scenario, points)
    else:
        try:
            _, result, scaled, d = controllability_report(
                scenario, points=points, window=getattr(args, "window", None), out=args.out,
                stem=scenario.name)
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
                                              name=scenario.name))
    return 0


def simulate(args) -> int:
    """``lti-microbots simulate SCENARIO``."""
    _two_robots(args, "simulate")
    from .closed_loop_report import simulate_command

    return simulate_command(args)


def observability(args) -> int:
    """``lti-microbots observability SCENARIO``."""
    _two_robots(args, "observability")
    from .observer import observability_command

    return observability_command(args)


class _Progress:
    """A tqdm bar on a terminal (optional dependency); silent otherwise."""

    def __init__(self, total: int, enabled: bool):
        self.bar = None
        if enabled:
            try:
                from tqdm import tqdm
            except ImportError:
                return
            self.bar = tqdm(total=total, unit="run", file=sys.stderr, leave=False)

    def __call__(self, n: int):
        if self.bar is not None:
            self.bar.update(n)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def montecarlo(args) -> int:
    """``lti-microbots montecarlo SCENARIO --runs N --spread S [...]``.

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

    from .montecarlo import run_study
    from .montecarlo_report import study_text, write_study_files
    from .outputs import emit_json, prepare_out
    from .sensing import with_sensing

    _two_robots(args, "montecarlo")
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
    scenario = with_sensing(load_scenario(args.scenario),
                            period=getattr(args, "measure_period", None),
                            delay=getattr(args, "delay", None))
    out = prepare_out(args.out) if getattr(args, "out", None) else None
    bar = _Progress(runs, enabled=not args.json and sys.stderr.isatty())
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
            raise InputError("--out", args.out,
                             f"cannot write there ({exc.strerror or exc})") from None
    if args.json:
        emit_json(result.summary())
    else:
        sys.stdout.write(study_text(result))
    return 0


def reproduce(args) -> int:
    """``lti-microbots reproduce``."""
    from .closed_loop_report import reproduce_command

    return reproduce_command(args)


def compare(args) -> int:
    """``lti-microbots compare SCENARIO``."""
    _two_robots(args, "compare")
    from .comparison import compare_command

    return compare_command(args)


def atlas(args) -> int:
    """``lti-microbots atlas SCENARIO --vary KEY=LO:HI[:N]``."""
    from .atlas_plots import atlas_command

    return atlas_command(args)
