"""The record of a nonlinear optimal control problem of the row (6), checked on construction.

:class:`OptimalControlProblem` mirrors the arguments of python-control's
``control.optimal.solve_ocp`` for this plant: the row's coefficients, the
initial state, the horizon (fixed, or free between bounds), a piecewise-constant
input on equal pieces bounded by ``|u| <= u_max``, every neighbour gap kept
``>= contact + margin``, a terminal target and an objective. It is solved by
:func:`lti_microbots.planning.optimal.solve_optimal`.

Targets (:class:`TerminalTarget`): a full state ``x(T) = x_T`` (``kind =
"state"``), or the neighbour gaps only (``kind = "gaps"``: velocities and the
row's position free, the ``[maneuver]`` of an N-robot scenario); each as an
equality, or, with ``weights``, as a weighted terminal cost. Objectives:
``"energy"`` (``int u^2 dt`` [T^2/m^2 s]), ``"time"`` (the final time T [s],
free between ``time_bounds``) and ``"terminal"`` (the weighted terminal
cost alone, which needs weights).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..base.errors import InputError
from ..model.row import RowCoefficients, gaps

__all__ = [
    "OBJECTIVES",
    "TARGET_KINDS",
    "TerminalTarget",
    "OptimalControlProblem",
    "join_problem",
    "maneuver_problem",
]

#: Objectives :func:`~lti_microbots.planning.optimal.solve_optimal` knows.
OBJECTIVES = ("energy", "time", "terminal")
#: Kinds of terminal target.
TARGET_KINDS = ("state", "gaps")


def _number(key, value, unit=""):
    if isinstance(value, bool):
        raise InputError(key, value, "must be a number")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(key, value, "must be a number") from None
    if not math.isfinite(v):
        raise InputError(key, v, "must be finite", unit)
    return v


def _vector(key, values, length):
    arr = np.asarray(values, dtype=float) if not isinstance(values, str) else None
    if arr is None or arr.ndim != 1 or arr.size != length:
        raise InputError(key, values, f"must be a list of {length} numbers")
    if not np.all(np.isfinite(arr)):
        raise InputError(key, arr.tolist(), "must be finite")
    return tuple(arr.tolist())


@dataclass(frozen=True)
class TerminalTarget:
    """What the row must reach at T.

    Parameters
    ----------
    kind : str
        ``"state"``: ``values`` is the state ``[p; v]`` (2N) [m, m/s];
        ``"gaps"``: ``values`` are the N-1 neighbour gaps [m].
    values : tuple of float
        The target.
    weights : tuple of float or None
        None: equality ``x(T) = values``. Otherwise a weighted terminal cost
        ``sum_i weights_i (y_i(T) - values_i)^2`` with y and weights in mm and
        mm/s units (``weights`` [1/mm^2], as many as ``values``, >= 0).
    """

    kind: str
    values: tuple[float, ...]
    weights: tuple[float, ...] | None = None

    def __post_init__(self):
        if self.kind not in TARGET_KINDS:
            raise InputError("target.kind", self.kind, f"must be one of {list(TARGET_KINDS)}")
        vals = _vector("target.values", self.values, len(np.atleast_1d(self.values)))
        object.__setattr__(self, "values", vals)
        if self.weights is not None:
            w = _vector("target.weights", self.weights, len(vals))
            if min(w) < 0 or max(w) <= 0:
                raise InputError("target.weights", list(w), "must be >= 0, not all 0")
            object.__setattr__(self, "weights", w)

    @property
    def equality(self) -> bool:
        """True when the target is a terminal equality (no weights)."""
        return self.weights is None


@dataclass(frozen=True)
class OptimalControlProblem:
    """A direct optimal control problem of the row, validated.

    Parameters
    ----------
    coefficients : RowCoefficients
        The row (a ``Coefficients`` pair is converted).
    x0 : tuple of float
        Initial state ``[p1..pN, v1..vN]`` [m, m/s] (2N values).
    target : TerminalTarget
        The terminal target.
    horizon : float or None
        Final time T [s], > 0; None with ``objective = "time"`` (free).
    pieces : int
        Number M >= 1 of equal pieces of the piecewise-constant input.
    u_max : float
        Input bound [T/m], > 0.
    margin : float
        Clearance [m] kept above every contact distance, >= 0.
    objective : str
        One of :data:`OBJECTIVES`.
    time_bounds : tuple of 2 floats or None
        ``(T_min, T_max)`` [s] of a free final time (``objective = "time"``).
    vf : float
        Constant blood velocity [m/s].
    substeps : int or None
        RK4 steps inside each piece (None: enough for ``a_max h / substeps <=
        0.5``, see :func:`default_substeps`).
    """

    coefficients: RowCoefficients
    x0: tuple[float, ...]
    target: TerminalTarget
    horizon: float | None
    pieces: int
    u_max: float
    margin: float = 0.0
    objective: str = "energy"
    time_bounds: tuple[float, float] | None = None
    vf: float = 0.0
    substeps: int | None = None

    def __post_init__(self):
        c = RowCoefficients.of(self.coefficients)
        object.__setattr__(self, "coefficients", c)
        n = c.n_robots
        object.__setattr__(self, "x0", _vector("x0", self.x0, 2 * n))
        if self.objective not in OBJECTIVES:
            raise InputError("objective", self.objective, f"must be one of {list(OBJECTIVES)}")
        if not isinstance(self.target, TerminalTarget):
            raise InputError("target", type(self.target).__name__, "must be a TerminalTarget")
        want = 2 * n if self.target.kind == "state" else n - 1
        if len(self.target.values) != want:
            raise InputError("target.values", list(self.target.values),
                             f"must have {want} values for kind {self.target.kind!r}")
        if self.objective == "terminal" and self.target.equality:
            raise InputError("objective", "terminal", "needs target.weights (a terminal cost)")
        self._check_time()
        p = self.pieces
        if isinstance(p, bool) or not isinstance(p, (int, np.integer)) or p < 1:
            raise InputError("pieces", p, "must be an integer >= 1")
        object.__setattr__(self, "pieces", int(p))
        u_max = _number("u_max", self.u_max, "T/m")
        if not u_max > 0:
            raise InputError("u_max", u_max, "must be > 0", "T/m")
        object.__setattr__(self, "u_max", u_max)
        margin = _number("margin", self.margin, "m")
        if margin < 0:
            raise InputError("margin", margin, "must be >= 0", "m")
        object.__setattr__(self, "margin", margin)
        object.__setattr__(self, "vf", _number("vf", self.vf, "m/s"))
        s = self.substeps
        if s is not None and (isinstance(s, bool) or not isinstance(s, (int, np.integer))
                              or s < 1):
            raise InputError("substeps", s, "must be an integer >= 1")
        floor = np.asarray(c.contact_distances) + margin
        g0 = gaps(np.asarray(self.x0))
        if np.any(g0 <= floor):
            i = int(np.argmax(g0 <= floor))
            raise InputError(f"x0 gap[{i}]", float(g0[i]), f"must be > contact + margin = "
                             f"{floor[i]:.6g} m", "m")

    def _check_time(self):
        if self.objective == "time":
            if self.time_bounds is None:
                raise InputError("time_bounds", None, "is required by objective 'time'")
            lo, hi = (_number(f"time_bounds[{i}]", v, "s") for i, v in
                      enumerate(_vector("time_bounds", self.time_bounds, 2)))
            if not 0 < lo < hi:
                raise InputError("time_bounds", [lo, hi], "must satisfy 0 < T_min < T_max")
            object.__setattr__(self, "time_bounds", (lo, hi))
            if self.horizon is not None:
                h = _number("horizon", self.horizon, "s")
                if not lo <= h <= hi:
                    raise InputError("horizon", h, "must lie in time_bounds (initial guess)", "s")
                object.__setattr__(self, "horizon", h)
            return
        if self.time_bounds is not None:
            raise InputError("time_bounds", self.time_bounds, "is only for objective 'time'")
        h = _number("horizon", self.horizon, "s")
        if not h > 0:
            raise InputError("horizon", h, "must be > 0", "s")
        object.__setattr__(self, "horizon", h)

    @property
    def n_robots(self) -> int:
        """Number of robots N."""
        return self.coefficients.n_robots

    @property
    def free_time(self) -> bool:
        """True when the final time is a decision variable."""
        return self.objective == "time"

    def guess_horizon(self) -> float:
        """The horizon [s], or the middle of ``time_bounds`` for a free time without one."""
        if self.horizon is not None:
            return float(self.horizon)
        lo, hi = self.time_bounds
        return 0.5 * (lo + hi)

    def replace(self, **changes) -> OptimalControlProblem:
        """Copy with some fields changed (validated again)."""
        data = {f: getattr(self, f) for f in self.__dataclass_fields__}
        data.update(changes)
        return OptimalControlProblem(**data)


def join_problem(coefficients, x0, reference, horizon: float, *, u_max: float,
                 margin: float = 0.0, piece: float = 0.01, objective: str = "energy",
                 time_bounds=None, vf: float = 0.0) -> OptimalControlProblem:
    """The join of ``reference`` at T: ``x(T) = x_r(T)`` from ``x0``.

    Parameters
    ----------
    coefficients : Coefficients or RowCoefficients
        The plant.
    x0 : array_like, shape (2N,)
        Initial state [m, m/s].
    reference : object with ``state(t)``
        A reference (e.g. :func:`lti_microbots.studies.controllability.plan_scenario`);
        ``reference.state(T)`` is the target.
    horizon : float
        Join time T [s], > 0.
    u_max : float
        Input bound [T/m].
    margin : float
        Clearance above contact [m].
    piece : float
        Wanted duration of one input piece [s]; ``pieces = max(1, round(T / piece))``.
    objective : str
        ``"energy"`` (default) or another of :data:`OBJECTIVES`.
    time_bounds : tuple of 2 floats, optional
        For ``objective = "time"``: the target is then ``x_r(horizon)`` still.
    vf : float
        Blood velocity [m/s].

    Returns
    -------
    OptimalControlProblem
    """
    T = _number("horizon", horizon, "s")
    if not T > 0:
        raise InputError("horizon", T, "must be > 0", "s")
    piece = _number("piece", piece, "s")
    if not piece > 0:
        raise InputError("piece", piece, "must be > 0", "s")
    xt = np.asarray(reference.state(T), float).reshape(-1)
    return OptimalControlProblem(coefficients, tuple(np.asarray(x0, float)),
                                 TerminalTarget("state", tuple(xt)), T,
                                 max(1, round(T / piece)), u_max, margin, objective,
                                 time_bounds, vf)


def maneuver_problem(coefficients: RowCoefficients, spec, *, u_max: float,
                     horizon: float | None = None, piece: float = 0.01,
                     objective: str = "energy", time_bounds=None) -> OptimalControlProblem:
    """The ``[maneuver]`` of a row scenario: gaps(T) = gaps(0) + gap_change, velocities free.

    Parameters
    ----------
    coefficients : RowCoefficients
        The row.
    spec : ManeuverSpec
        The scenario's maneuver (start, gap change, duration, margin).
    u_max : float
        Input bound [T/m].
    horizon : float, optional
        T [s] (default ``spec.duration``).
    piece : float
        Wanted piece duration [s] (the pieces are ``round(T / piece)``).
    objective : str
        ``"energy"`` (default) or another of :data:`OBJECTIVES`.
    time_bounds : tuple of 2 floats, optional
        For ``objective = "time"``.

    Returns
    -------
    OptimalControlProblem
    """
    T = float(spec.duration if horizon is None else horizon)
    x0 = np.asarray(spec.x0, float)
    target = gaps(x0) + np.asarray(spec.gap_change, float)
    return OptimalControlProblem(coefficients, tuple(x0), TerminalTarget("gaps", tuple(target)),
                                 T, max(1, round(T / piece)), u_max, spec.margin, objective,
                                 time_bounds)
