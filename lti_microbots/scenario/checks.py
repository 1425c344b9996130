"""Validators of the raw scenario tables (one rule per key; messages ``key = value unit: rule``).

The schema of every table (``_SCHEMA``: allowed and required keys),
number checks, and one validator per table: ``[controller]``,
``[simulation]`` (two robots and rows), ``[maneuver]``, ``[reference]``.
:func:`lti_microbots.scenario.load.scenario_from_dict` calls them in order; the
names are private to the scenario package (nothing here is public API).
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import replace

import numpy as np

from ..base.errors import InputError
from ..base.limits import MAX_DRAG_TIME_CONSTANTS, MAX_MANEUVER_INTERVALS
from ..model.parameters import Coefficients, finite_number
from ..model.row import RowCoefficients
from .specs import (
    DEFAULT_MANEUVER_INTERVALS,
    DEFAULT_MANEUVER_MARGIN,
    REFERENCE_STARTS,
    ControllerSpec,
    ManeuverSpec,
    MissingTable,
    ReferenceSpec,
    SimulationSpec,
)

__all__: list[str] = []

_SCHEMA = {
    "": {"name": True, "description": False, "design": False, "normalized": False,
         "gap": False, "reference": False, "controller": False, "simulation": False,
         "truth": False, "maneuver": False, "sensing": False},
    "design": {"radius": True, "magnetic_ratio": True, "magnetization": True,
               "density": False, "wall_ratio": True, "viscosity": True},
    "normalized": {"a": True, "alpha": True, "e": False, "e_matrix": False},
    # two robots: e (required) and contact_distance; a row of N > 2: e_matrix (required)
    # and contact_distances (checked per N by scenario.load)
    "truth": {"a": True, "alpha": True, "e": False, "contact_distance": False,
              "e_matrix": False, "contact_distances": False},
    "gap": {"expr": True},
    "reference": {"x1": True, "v1": False, "start": False, "join_time": False,
                  "coast_time": False},
    "controller": {"gains": False, "u_max": False, "kind": False, "position_scale": False,
                   "velocity_scale": False, "input_scale": False, "integral": False,
                   "integral_scale": False, "adapt": False, "adapt_spread": False,
                   "adapt_vf_std": False, "adapt_schedule": False},
    "simulation": {"x0": True, "duration": True, "sample_time": True, "noise_std": False,
                   "seed": False, "stats_window": False, "vf": False},
    "maneuver": {"positions": True, "velocities": False, "gap_change": True, "duration": True,
                 "intervals": False, "margin": False, "settle": False},
}
#: Tables later stages add to the format; accepted and kept as raw dicts.
_EXTENSION_TABLES = ("observer",)


#: Units of the [design] keys, for messages re-raised from :mod:`.parameters`.
_DESIGN_UNITS = {"radius": "m", "density": "kg/m^3", "magnetization": "A/m",
                 "viscosity": "Pa.s", "a": "1/s", "alpha": "m/s^2 per T/m", "e": "m^5/s^2",
                 "contact_distance": "m", "e_matrix": "m^5/s^2", "contact_distances": "m"}


@contextmanager
def _keyed_under(table: str):
    """Re-raise an :class:`InputError` of the block under ``<table>.<key>``.

    An error whose key already starts with ``<table>.`` passes unchanged; any
    other (a key of :mod:`.parameters`, e.g. ``e[0]``) is raised again as
    ``<table>.<key>`` with the unit of that design key.
    """
    try:
        yield
    except InputError as exc:
        if exc.key.startswith(f"{table}."):
            raise
        raise InputError(f"{table}.{exc.key}", exc.value, exc.rule,
                         _DESIGN_UNITS.get(exc.key.split("[")[0], "")) from None


def _number(key, value, unit="") -> float:
    return finite_number(key, value, unit)


def _numbers(key, value, length, unit="") -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)):
        raise InputError(key, value, f"must be a list of {length} numbers", unit)
    if len(value) != length:
        raise InputError(key, list(value), f"must have {length} values, not {len(value)}", unit)
    return tuple(_number(f"{key}[{i}]", v, unit) for i, v in enumerate(value))


def _positive_all(key, values, unit=""):
    for i, v in enumerate(values):
        if not v > 0:
            raise InputError(f"{key}[{i}]", v, "must be > 0", unit)


def _check_keys(data: dict, table: str):
    allowed = _SCHEMA[table]
    if table == "controller":  # the keys the registered controller kinds bring
        from ..controllers.registry import option_specs

        allowed = {**allowed, **{k: False for k in option_specs()}}
    prefix = f"{table}." if table else ""
    for key in data:
        if key not in allowed and not (table == "" and key in _EXTENSION_TABLES):
            names = ", ".join(sorted([*allowed, *(_EXTENSION_TABLES if table == "" else ())]))
            shown = key if key.isidentifier() else repr(key)  # a key from the file: quote it
            raise InputError(f"{prefix}{shown}", data[key],
                             f"unknown key (allowed in [{table or 'top level'}]: {names})")
    for key, required in allowed.items():
        if required and key not in data:
            where = f"[{table}]" if table else "the top level"
            raise InputError(f"{prefix}{key}", "<missing>", f"is required in {where}")


def _table(data, key) -> dict:
    value = data[key]
    if not isinstance(value, dict):
        raise InputError(key, value, "must be a table")
    _check_keys(value, key)
    return value


def _check_controller(ctl: ControllerSpec) -> ControllerSpec:
    """Validate ``ctl``; return it normalized (tuples of floats).

    The kind must be registered (:mod:`lti_microbots.controllers.registry`);
    the keys it requires must be present, the keys other kinds bring are
    checked by their own rules.
    """
    from ..controllers.registry import get_kind, option_specs

    kind = get_kind(ctl.kind)
    for key in kind.required:
        if getattr(ctl, key, None) is None:
            raise InputError(f"controller.{key}", "<missing>",
                             f"is required with kind = '{kind.name}'")
    specs = option_specs()
    options = {}
    for key, value in dict(ctl.options).items():
        if key not in specs:
            raise InputError(f"controller.{key}", value, "is not a key of any controller kind")
        options[key] = specs[key].check(f"controller.{key}", value)
    gains = None
    if ctl.gains is not None:
        gains = _numbers("controller.gains", ctl.gains, 4)
        _positive_all("controller.gains", gains)
    u_max = None
    if ctl.u_max is not None:
        u_max = _number("controller.u_max", ctl.u_max, "T/m")
        if not u_max > 0:
            raise InputError("controller.u_max", u_max, "must be > 0", "T/m")
    scales = {}
    for key, unit in (("position_scale", "m"), ("velocity_scale", "m/s"),
                      ("input_scale", "T/m"), ("integral_scale", "m s")):
        v = getattr(ctl, key)
        if v is None:
            scales[key] = None
            continue
        v = _number(f"controller.{key}", v, unit)
        if not v > 0:
            raise InputError(f"controller.{key}", v, "must be > 0 (a weight is 1/scale^2)",
                             unit)
        scales[key] = v
    if not isinstance(ctl.integral, bool):
        raise InputError("controller.integral", ctl.integral, "must be true or false")
    adapt = ctl.adapt
    if adapt is not None:
        from ..estimation.augmented import check_parameters

        adapt = check_parameters(adapt)
    extra = {}
    for key, unit, hi in (("adapt_spread", "", 1.0), ("adapt_vf_std", "m/s", None)):
        v = getattr(ctl, key)
        if v is not None:
            v = _number(f"controller.{key}", v, unit)
            if not (v > 0 and (hi is None or v < hi)):
                raise InputError(f"controller.{key}", v,
                                 "must be > 0" + ("" if hi is None else f" and < {hi:g}"), unit)
        extra[key] = v
    if ctl.adapt_schedule is not None and not isinstance(ctl.adapt_schedule, bool):
        raise InputError("controller.adapt_schedule", ctl.adapt_schedule,
                         "must be true or false")
    return ControllerSpec(gains, u_max, ctl.kind, scales["position_scale"],
                          scales["velocity_scale"], scales["input_scale"], ctl.integral,
                          scales["integral_scale"], adapt, extra["adapt_spread"],
                          extra["adapt_vf_std"], ctl.adapt_schedule, options)


def _check_row_order(key: str, positions, contact) -> None:
    """Robots in order and not touching: ``p_i - p_{i+1} > contact[i]`` for every i."""
    for i in range(len(positions) - 1):
        gap = positions[i] - positions[i + 1]
        if not gap > contact[i]:
            rule = (f"must satisfy p{i + 1} - p{i + 2} > r{i + 1} + r{i + 2} = {contact[i]:.6g} m"
                    if contact[i] > 0 else f"must satisfy p{i + 1} > p{i + 2}")
            raise InputError(key, list(positions),
                             f"{rule} (robots in order p1 > p2 > ... > pN, not overlapping at "
                             f"t = 0; here p{i + 1} - p{i + 2} = {gap:.6g} m)")


def _check_simulation(sim: SimulationSpec, coefficients) -> SimulationSpec:
    """Validate ``sim``; return it normalized (tuples of floats, 2N noise values).

    ``coefficients`` is the two-robot :class:`Coefficients` or, for N > 2, the
    :class:`RowCoefficients`.
    """
    if isinstance(coefficients, RowCoefficients):
        return _check_row_simulation(sim, coefficients)
    x0 = _numbers("simulation.x0", sim.x0, 4)
    gap = x0[0] - x0[1]
    if not gap > coefficients.contact_distance:
        rule = ("must satisfy p1 - p2 > r1 + r2 = "
                f"{coefficients.contact_distance:.6g} m (robot 1 ahead, not touching)"
                if coefficients.contact_distance > 0 else "must satisfy p1 > p2 (robot 1 ahead)")
        raise InputError("simulation.x0", list(x0), rule)
    duration = _number("simulation.duration", sim.duration, "s")
    if not duration > 0:
        raise InputError("simulation.duration", duration, "must be > 0", "s")
    sample_time = _number("simulation.sample_time", sim.sample_time, "s")
    if not sample_time > 0:
        raise InputError("simulation.sample_time", sample_time, "must be > 0", "s")
    if sample_time > duration:
        raise InputError("simulation.sample_time", sample_time,
                         f"must be <= duration = {duration:.6g} s", "s")
    if isinstance(sim.noise_std, (list, tuple)):
        noise = _numbers("simulation.noise_std", sim.noise_std, 4)
    else:
        noise = (_number("simulation.noise_std", sim.noise_std),) * 4
    for i, v in enumerate(noise):
        if not v >= 0:
            key = f"simulation.noise_std[{i}]" if isinstance(sim.noise_std, (list, tuple)) \
                else "simulation.noise_std"
            raise InputError(key, v, "must be >= 0")
    seed = sim.seed
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError("simulation.seed", seed, "must be an integer >= 0")
    window = sim.stats_window
    if window is not None:
        window = _numbers("simulation.stats_window", window, 2, "s")
        lo, hi = window
        if not 0 <= lo <= hi <= duration:
            raise InputError("simulation.stats_window", list(window),
                             f"must satisfy 0 <= start <= end <= duration = {duration:.6g} s")
    vf = _number("simulation.vf", sim.vf, "m/s")
    return SimulationSpec(x0, duration, sample_time, noise, int(seed), window, vf)


def _check_row_simulation(sim: SimulationSpec, row: RowCoefficients) -> SimulationSpec:
    """:func:`_check_simulation` for N > 2 robots (x0 and noise_std of 2N values)."""
    n = row.n_states
    x0 = _numbers("simulation.x0", sim.x0, n)
    _check_row_order("simulation.x0", x0[: n // 2], row.contact_distances)
    four = _check_simulation(SimulationSpec(
        (1.0, 0.0, 0.0, 0.0), sim.duration, sim.sample_time,
        sim.noise_std if not isinstance(sim.noise_std, (list, tuple)) else 0.0,
        sim.seed, sim.stats_window, sim.vf), Coefficients((1.0, 1.0), (1.0, 1.0), (0.0, 0.0)))
    if isinstance(sim.noise_std, (list, tuple)):
        noise = _numbers("simulation.noise_std", sim.noise_std, n)
        for i, v in enumerate(noise):
            if not v >= 0:
                raise InputError(f"simulation.noise_std[{i}]", v, "must be >= 0")
    else:
        noise = (four.noise_std[0],) * n
    return replace(four, x0=x0, noise_std=noise)


#: A maneuver changes a gap by at most this many times the gap (the rule of
#: ``limits.POSITION_RANGE`` for two robots: positions within 1e3 f(0)).
_GAP_CHANGE_RANGE = 1e3


def _check_maneuver(m: dict, row: RowCoefficients) -> ManeuverSpec:
    """Validate a ``[maneuver]`` table against the row."""
    n = row.n_robots
    pos = _numbers("maneuver.positions", m["positions"], n, "m")
    _check_row_order("maneuver.positions", pos, row.contact_distances)
    vel = _numbers("maneuver.velocities", m["velocities"], n, "m/s") if "velocities" in m \
        else (0.0,) * n
    change = m["gap_change"]
    if isinstance(change, (list, tuple)):
        change = _numbers("maneuver.gap_change", change, n - 1, "m")
    else:
        change = (_number("maneuver.gap_change", change, "m"),) * (n - 1)
    margin = _number("maneuver.margin", m.get("margin", DEFAULT_MANEUVER_MARGIN), "m")
    if not margin >= 0:
        raise InputError("maneuver.margin", margin, "must be >= 0", "m")
    for i, dg in enumerate(change):
        gap0 = pos[i] - pos[i + 1]
        if not abs(dg) <= _GAP_CHANGE_RANGE * gap0:  # 1e308 overflowed in the planner
            raise InputError(f"maneuver.gap_change[{i}]", dg,
                             f"must satisfy |change| <= {_GAP_CHANGE_RANGE:g} x the gap "
                             f"p{i + 1} - p{i + 2} = {gap0:.6g} m", "m")
        target = gap0 + dg
        if not target > row.contact_distances[i] + margin:
            raise InputError(f"maneuver.gap_change[{i}]", dg,
                             f"must leave the final gap p{i + 1} - p{i + 2} = {target:.6g} m > "
                             f"contact + margin = {row.contact_distances[i] + margin:.6g} m", "m")
    duration = _number("maneuver.duration", m["duration"], "s")
    if not duration > 0:
        raise InputError("maneuver.duration", duration, "must be > 0", "s")
    spans = duration * max(row.a)
    if not spans <= MAX_DRAG_TIME_CONSTANTS:
        raise InputError("maneuver.duration", duration,
                         f"spans duration * max(a) = {spans:.3g} drag time constants; the work "
                         f"limit is {MAX_DRAG_TIME_CONSTANTS:g} (docs/limits.md)", "s")
    intervals = m.get("intervals", DEFAULT_MANEUVER_INTERVALS)
    if isinstance(intervals, bool) or not isinstance(intervals, int) \
            or not 1 <= intervals <= MAX_MANEUVER_INTERVALS:
        raise InputError("maneuver.intervals", intervals,
                         f"must be an integer in [1, {MAX_MANEUVER_INTERVALS}] (work limit of "
                         "the maneuver planner, docs/limits.md)")
    settle = m.get("settle", False)
    if not isinstance(settle, bool):
        raise InputError("maneuver.settle", settle, "must be true or false")
    return ManeuverSpec(pos, vel, change, duration, intervals, margin, settle)


def _two_robots_only(n: int, what: str) -> MissingTable:
    return MissingTable("n_robots", f"{what} exists for two robots only (Lemma 1, Proposition "
                        "1, the backstepping law); an N-robot row has params and the "
                        "[maneuver] of `lti-microbots plan`", value=n)


def _row_length(key: str, value) -> int:
    """N of a per-robot list: >= 2 (InputError otherwise)."""
    if not isinstance(value, (list, tuple)):
        raise InputError(key, value, "must be a list of N >= 2 numbers (one per robot)")
    if len(value) < 2:
        raise InputError(key, list(value), f"must have N >= 2 values (one per robot), not "
                                           f"{len(value)}")
    return len(value)


def _reference(r: dict, coefficients: Coefficients) -> ReferenceSpec:
    """Validate a ``[reference]`` table (two robots)."""
    x1 = _number("reference.x1", r["x1"], "m")
    v1 = _number("reference.v1", r["v1"], "m/s") if "v1" in r else None
    start = r.get("start")
    if start is not None and (not isinstance(start, str) or start not in REFERENCE_STARTS):
        raise InputError("reference.start", start, f"must be one of {', '.join(REFERENCE_STARTS)}")
    join_time = None
    if "join_time" in r:
        join_time = _number("reference.join_time", r["join_time"], "s")
        if not join_time > 0:
            raise InputError("reference.join_time", join_time, "must be > 0", "s")
    coast_time = None
    if "coast_time" in r:
        coast_time = _number("reference.coast_time", r["coast_time"], "s")
        if not coast_time >= 0:
            raise InputError("reference.coast_time", coast_time, "must be >= 0", "s")
    if v1 is None and not coefficients.same_sensitivity and start != "measured":
        raise InputError("reference.v1", "<missing>",
                         "is required when chi3 = alpha1 - alpha2 != 0 "
                         f"(here chi3 = {coefficients.chi3:.6g})")
    return ReferenceSpec(x1, v1, start, join_time, coast_time)


def _check_truth(tr: dict, coefficients, simulation) -> Coefficients | RowCoefficients:
    """Validate a ``[truth]`` table: the TRUE plant of a run (a Monte Carlo replay).

    ``coefficients`` is the model's two-robot :class:`Coefficients` or, for
    N > 2, its :class:`RowCoefficients`; ``simulation`` the checked
    ``[simulation]`` (or None). Two robots: ``a``, ``alpha``, ``e`` (2 values
    each) and ``contact_distance`` (default the model's). A row of N > 2:
    ``a``, ``alpha`` (N values), ``e_matrix`` (N x N, zero diagonal) and
    ``contact_distances`` (N-1 values, default the model's). ``simulation.x0``
    must not touch on the true plant.
    """
    row = isinstance(coefficients, RowCoefficients)
    n = coefficients.n_robots if row else 2
    two, many = ("e", "contact_distance"), ("e_matrix", "contact_distances")
    for key in (two if row else many):
        if key in tr:
            rule = (f"is for two robots; with N = {n} robots give e_matrix ({n} x {n}) and "
                    f"contact_distances ({n - 1} values)" if row else
                    "is for a row of N > 2 robots; two robots give e = [e1, e2] and "
                    "contact_distance")
            raise InputError(f"truth.{key}", tr[key], rule)
    needed = "e_matrix" if row else "e"
    if needed not in tr:
        raise InputError(f"truth.{needed}", "<missing>", "is required in [truth]")
    if not row:
        contact = (_number("truth.contact_distance", tr["contact_distance"], "m")
                   if "contact_distance" in tr else coefficients.contact_distance)
        with _keyed_under("truth"):
            truth = Coefficients(_numbers("truth.a", tr["a"], 2, "1/s"),
                                 _numbers("truth.alpha", tr["alpha"], 2, "m/s^2 per T/m"),
                                 _numbers("truth.e", tr["e"], 2, "m^5/s^2"), contact)
        if simulation is not None and not (simulation.x0[0] - simulation.x0[1]
                                           > truth.contact_distance):
            raise InputError("simulation.x0", list(simulation.x0),
                             f"must satisfy p1 - p2 > truth.contact_distance = "
                             f"{truth.contact_distance:.6g} m")
        return truth
    em = tr["e_matrix"]
    if not isinstance(em, (list, tuple)) or len(em) != n:
        raise InputError("truth.e_matrix", em, f"must be an {n} x {n} matrix (a list of {n} "
                         "lists)", "m^5/s^2")
    em = tuple(_numbers(f"truth.e_matrix[{i}]", r, n, "m^5/s^2") for i, r in enumerate(em))
    contact = (_numbers("truth.contact_distances", tr["contact_distances"], n - 1, "m")
               if "contact_distances" in tr else coefficients.contact_distances)
    with _keyed_under("truth"):
        truth = RowCoefficients(_numbers("truth.a", tr["a"], n, "1/s"),
                                _numbers("truth.alpha", tr["alpha"], n, "m/s^2 per T/m"),
                                em, contact)
    if simulation is not None:
        x0 = simulation.x0
        for i in range(n - 1):
            if not x0[i] - x0[i + 1] > truth.contact_distances[i]:
                raise InputError("simulation.x0", list(x0),
                                 f"must satisfy p{i + 1} - p{i + 2} > truth.contact_distances"
                                 f"[{i}] = {truth.contact_distances[i]:.6g} m")
    return truth
