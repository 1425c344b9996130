"""Implementations of the ``lti-microbots`` subcommands beyond ``params``.

Each takes the parsed ``argparse`` namespace and returns the exit status.
"""

from __future__ import annotations

__all__ = [
    "plan", "controllability", "observability", "simulate", "montecarlo", "compare",
    "reproduce", "atlas",
]


def _two_robots(args, name: str) -> None:
    """InputError for a row of N > 2 robots: these commands are written for two."""
    from .errors import InputError
    from .scenario import load_scenario

    n = load_scenario(args.scenario).n_robots
    if n > 2:
        raise InputError("n_robots", n, f"`{name}` is written for two robots; a row of N "
                         "robots has `params` and `plan` (its [maneuver], controllability "
                         "along it)")


def plan(args) -> int:
    """``lti-microbots plan SCENARIO`` (for N > 2 robots: the [maneuver] of maneuver.py)."""
    from .scenario import load_scenario

    if load_scenario(args.scenario).n_robots > 2:
        from .maneuver_report import plan_command as maneuver_plan

        return maneuver_plan(args)
    from .controllability_report import plan_command

    return plan_command(args)


def controllability(args) -> int:
    """``lti-microbots controllability SCENARIO``."""
    _two_robots(args, "controllability")
    from .controllability_report import controllability_command

    return controllability_command(args)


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


def montecarlo(args) -> int:
    """``lti-microbots montecarlo SCENARIO``."""
    _two_robots(args, "montecarlo")
    from .montecarlo import montecarlo_command

    return montecarlo_command(args)


def reproduce(args) -> int:
    """``lti-microbots reproduce``."""
    from .closed_loop_report import reproduce_command

    return reproduce_command(args)


def compare(args) -> int:
    """``lti-microbots compare SCENARIO``."""
    _two_robots(args, "compare")
    from .comparison_report import compare_command

    return compare_command(args)


def atlas(args) -> int:
    """``lti-microbots atlas SCENARIO --vary KEY=LO:HI[:N]``."""
    from .atlas_plots import atlas_command

    return atlas_command(args)
