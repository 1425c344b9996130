"""``plan`` for a row of N > 2 robots: the planned maneuver, its JSON, text and file.

See :mod:`lti_microbots.planning.maneuver` for the planning,
:mod:`lti_microbots.planning.maneuver_linearization` for the controllability check and
:mod:`lti_microbots.engine.simulation` for the tracking; ``docs/nrobots.md`` for the keys.
"""

from __future__ import annotations

import numpy as np

from ..base import limits
from ..base.errors import InputError
from ..model import row as rowmod
from ..planning.maneuver import ManeuverPlan, plan_maneuver
from ..planning.maneuver_linearization import SM_RESOLUTION, maneuver_controllability

__all__ = ["plan_dict", "plan_text", "maneuver_report", "tracking_summary", "tracking_text"]


def plan_dict(plan: ManeuverPlan, points: int = 501, controllability=None) -> dict:
    """JSON object of ``plan`` on an N-robot scenario (SI; unresolved values None).

    Parameters
    ----------
    plan : lti_microbots.planning.maneuver.ManeuverPlan
        The planned maneuver.
    points : int, optional
        Samples of the reference over [0, T] (default 501).
    controllability : ManeuverControllability, optional
        Added under ``controllability`` when given.

    Returns
    -------
    dict
        ``t`` [s], ``xr`` [m, m/s], ``ur`` [T/m], ``gaps`` [m], the input
        pieces, targets and misses, ``success``, ``message`` and ``warnings``.
    """
    from .markdown import json_safe

    t = np.linspace(0.0, plan.duration, int(points))
    x = plan.state(t) if plan._segments else np.full((t.size, plan.x0.size), np.nan)
    out = {"n_robots": plan.coefficients.n_robots, "t": t.tolist(), "xr": x.tolist(),
           "ur": plan.input(t).tolist(), "gaps": rowmod.gaps(x).tolist(),
           "u_pieces": plan.u.tolist(), "t_nodes": plan.t_nodes.tolist(),
           "target_gaps": plan.target_gaps.tolist(), "energy": plan.energy,
           "gap_miss": plan.gap_miss.tolist(), "velocity_miss": plan.velocity_miss.tolist(),
           "min_clearance": plan.min_clearance, "max_abs_u": float(np.max(np.abs(plan.u))),
           "success": plan.success, "message": plan.message, "iterations": plan.iterations,
           "warnings": [] if plan.success else [plan.message]}
    if controllability is not None:
        out["controllability"] = controllability.as_dict()
    return json_safe(out)


def plan_text(plan: ManeuverPlan, controllability=None) -> str:
    """Readable summary of a planned maneuver (mm where people read).

    Parameters
    ----------
    plan : lti_microbots.planning.maneuver.ManeuverPlan
        The planned maneuver.
    controllability : ManeuverControllability, optional
        Adds the Gramian and Silverman-Meadows lines.

    Returns
    -------
    str
        Lines ending with a newline.
    """
    n = plan.coefficients.n_robots
    lines = [f"maneuver of {n} robots over {plan.duration:.6g} s, {plan.u.size} input pieces: "
             f"{'met' if plan.success else 'NOT met'} ({plan.message})",
             "target gaps [mm]: " + ", ".join(f"{g * 1e3:.4g}" for g in plan.target_gaps),
             "gap miss at T [um]: " + ", ".join(f"{g * 1e6:.3g}" for g in plan.gap_miss),
             "relative velocities at T [mm/s]: "
             + ", ".join(f"{v * 1e3:.3g}" for v in plan.velocity_miss),
             f"min clearance above contact: {plan.min_clearance * 1e3:.4g} mm; "
             f"max |u| = {np.max(np.abs(plan.u)):.4g} T/m; energy {plan.energy:.4g} T^2/m^2 s"]
    if controllability is not None:
        mc = controllability
        ev = ", ".join(f"{v:.3g}" if r else "not resolved"
                       for v, r in zip(mc.eigenvalues, mc.resolved, strict=True))
        cond = (f"condition {mc.condition:.3g}" if mc.condition is not None
                else f"condition not resolved (at least {mc.condition_bound:.3g})")
        verdict = "controllable" if mc.controllable else "controllability not shown"
        lines += [f"Gramian over [0, T] (row coordinates): eigenvalues {ev}",
                  f"rank {mc.rank} of {2 * n} resolved: {verdict}; {cond}",
                  f"Silverman-Meadows sigma_min/sigma_max in [{mc.sm_ratio.min():.3g}, "
                  f"{mc.sm_ratio.max():.3g}] at {mc.sm_times.size} times "
                  f"(rounding error up to {mc.sm_error.max():.2g}; full rank where "
                  f"sigma_min > {SM_RESOLUTION:g} x error: "
                  f"{int(mc.sm_full_rank.sum())} of {mc.sm_times.size})"]
    return "\n".join(lines) + "\n"


def maneuver_report(scenario, *, points: int = 501, out=None, progress=None,
                    minimum_time: bool = False):
    """Plan the ``[maneuver]`` of a row of N > 2 robots, its JSON object and file.

    The ``[maneuver]`` table is checked first, then ``out`` (a bad directory
    is refused before the work), then the maneuver is planned with the
    scenario's ``u_max`` (none without a ``[controller]`` table) and, when it
    has segments, its controllability computed.

    Parameters
    ----------
    scenario : lti_microbots.scenario.load.Scenario
        A row scenario with a ``[maneuver]`` table.
    points : int, optional
        Samples of the reference over [0, T] in the JSON (default 501).
    out : str or Path, optional
        Directory for ``<scenario>_maneuver.json`` (default: no file).
    progress : callable, optional
        Called with the name of each step (:mod:`lti_microbots.base.progress`).
    minimum_time : bool
        Also bisect for the shortest horizon of the reachability check
        (:func:`lti_microbots.reports.nonlinear.maneuver_reachability`).

    Returns
    -------
    plan : lti_microbots.planning.maneuver.ManeuverPlan
        The planned maneuver, met or not (see ``plan.success``).
    controllability : lti_microbots.planning.maneuver_linearization.ManeuverControllability or None
        Its Gramian and Silverman-Meadows check (None when nothing was planned).
    data : dict
        :func:`plan_dict` of both (SI), with ``tracking``, ``reachability``
        (:func:`lti_microbots.reports.nonlinear.reachability_dict`) and, when
        something was planned, ``accessibility`` and ``invariants`` along the
        plan at the Silverman-Meadows times.

    Raises
    ------
    InputError
        No ``[maneuver]`` table, or a bad ``out``.
    """
    from .outputs import output_path, prepare_out, write_json

    if scenario.maneuver is None:
        raise InputError("[maneuver]", "<missing>", f"is required to plan a row of "
                         f"{scenario.n_robots} robots (there is no Lemma 1 for N > 2)")
    out = prepare_out(out) if out else None  # a bad --out is refused first
    from ..base.progress import report

    u_max = None if _missing(scenario.controller) else scenario.controller.u_max
    report(progress, "planning the maneuver")
    plan = plan_maneuver(scenario.row, scenario.maneuver, u_max=u_max, raise_on_failure=False,
                         max_evaluations=limits.MAX_MANEUVER_EVALUATIONS)  # read now (tests)
    report(progress, "controllability along it")
    mc = maneuver_controllability(plan) if plan._segments else None
    report(progress, "TV-LQR tracking from x0")
    data = plan_dict(plan, points, mc)
    data["tracking"] = tracking_summary(scenario, plan)
    from .nonlinear import (
        accessibility_dict,
        invariants_dict,
        maneuver_reachability,
        reachability_dict,
    )

    if mc is not None:  # Lie rank and invariants where Silverman-Meadows was evaluated
        t = mc.sm_times
        x = plan.state(t)
        data["accessibility"] = accessibility_dict(
            plan.coefficients, t, x, plan.input(t), sm_full=mc.sm_full_rank,
            states_note="along the planned maneuver (mid-pieces)")
        data["invariants"] = invariants_dict(plan.coefficients, t, x)
    report(progress, "reachability (CasADi + IPOPT)")
    # IPOPT on the CasADi transcription starts from the met plan's input (12 -> 8
    # iterations on row3, the same optimum to 2e-13); the verdict is its own replay's
    data["reachability"] = reachability_dict(*maneuver_reachability(
        scenario, minimum_time=minimum_time,
        initial_guess=np.asarray(plan.u, float) if plan.success else None))
    if out is not None:
        write_json(output_path(out, scenario.name, "maneuver", "json"), data, indent=1)
    return plan, mc, data


def tracking_summary(scenario, plan: ManeuverPlan) -> dict | None:
    """Track a met maneuver from ``[simulation] x0`` with the sampled TV-LQR, and judge it.

    The scenario's ``[controller]`` scales and ``[simulation]`` sample time and
    noise are used (:func:`lti_microbots.engine.simulation.track_maneuver`).

    Parameters
    ----------
    scenario : lti_microbots.scenario.load.Scenario
        The row scenario (``[simulation] x0`` [m, m/s] and ``sample_time`` [s]).
    plan : lti_microbots.planning.maneuver.ManeuverPlan
        The planned maneuver.

    Returns
    -------
    dict or None
        ``verdict`` (:mod:`lti_microbots.engine.verdicts`), ``final_position_error``
        [m], ``max_position_error`` [m], ``saturation_fraction``, ``sample_time``
        [s], ``message``; None without a ``[simulation]`` table or a met plan.
    """
    from ..engine.simulation import track_maneuver
    from ..engine.verdicts import verdict

    sim, ctl = scenario.simulation, scenario.controller
    if _missing(sim) or not plan.success or getattr(sim, "x0", None) is None:
        return None
    kw = {} if _missing(ctl) else {"position_scale": ctl.position_scale,
                                    "velocity_scale": ctl.velocity_scale}
    tr = track_maneuver(plan, np.asarray(sim.x0, float), sample_time=sim.sample_time,
                        noise_std=np.asarray(sim.noise_std, float), seed=sim.seed, **kw)
    err = tr.position_error
    v = verdict(completed=tr.completed, contact=not tr.completed and "contact" in tr.message,
                finite=bool(np.all(np.isfinite(tr.x))), final_error=float(err[-1]),
                initial_error=float(err[0]))
    return {"verdict": v, "final_position_error": float(err[-1]),
            "max_position_error": float(np.max(err)), "sample_time": float(sim.sample_time),
            "saturation_fraction": float(np.mean(tr.saturated)), "message": tr.message}


def tracking_text(tracking: dict | None) -> str:
    """One line: the TV-LQR tracking of the maneuver from x0 (:func:`tracking_summary`).

    Parameters
    ----------
    tracking : dict or None
        From :func:`tracking_summary` (None: the maneuver was not tracked).

    Returns
    -------
    str
        The line with a newline ("" for None).
    """
    if tracking is None:
        return ""
    return (f"TV-LQR tracking from [simulation] x0 at Ts = {tracking['sample_time'] * 1e3:.4g} "
            f"ms: {tracking['verdict']} (final max |p_i - p_ri| = "
            f"{tracking['final_position_error'] * 1e6:.3g} um, largest "
            f"{tracking['max_position_error'] * 1e6:.3g} um, saturated "
            f"{tracking['saturation_fraction']:.0%})\n")


def _missing(table) -> bool:
    from ..scenario.load import MissingTable

    return isinstance(table, MissingTable)
