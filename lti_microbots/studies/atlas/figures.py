"""What the design atlas reports of one design, whatever the number of robots.

The two evaluators (:mod:`lti_microbots.studies.atlas.pair` for two robots,
:mod:`lti_microbots.studies.atlas.row` for rows of N >= 3) share the tolerances of
their figures (:class:`AtlasSettings`), the units of the Gramian (the state in
mm and mm/s, :data:`MM_SCALING`), the standard gap change (:data:`GAP_CHANGE`)
and the one rule that decides which eigenvalues of a Gramian are resolved
(:func:`gramian_figure`, :func:`resolved_eigenvalues`). Pure mathematics: no
scenario, no grid.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ...base.docstrings import Fragments
from ...base.errors import ComputationError, InputError

__all__ = [
    "GAP_CHANGE",
    "MM_SCALING",
    "AtlasSettings",
    "GramianFigure",
    "resolved_eigenvalues",
    "gramian_figure",
]

#: The standard gap change [m]: +1 mm on p1 - p2, split evenly (p1 +0.5 mm, p2 -0.5 mm).
GAP_CHANGE = 1e-3
#: Gramian state scales [m, m, m/s, m/s]: the state in mm and mm/s.
MM_SCALING = (1e-3, 1e-3, 1e-3, 1e-3)
#: Docstring fragments of the gap-change energies (pair and row).
DOCS = Fragments(energies="""
    Returns
    -------
    dict
        ``energy_gap_change`` and ``energy_gap_free`` [(T/m)^2 s], each None
        when not resolved.""")


# ---------------------------------------------------------------------------
# settings


@dataclass(frozen=True)
class AtlasSettings:
    """How each design is evaluated.

    Attributes
    ----------
    points : int
        Samples of det Gamma and the conditions on [0, T] (as ``controllability``).
    input_points : int
        Samples of u_r on [0, T] for its peak.
    gramian_rtol : float
        Target of the Gramian's step-halving error, relative to ``||W||``
        (:func:`~lti_microbots.studies.atlas.gramian.magnus_reachability_gramian`).
    plan_rtol : float
        Relative tolerance of the reference ODE (15) (``plan`` uses 1e-13; the
        atlas needs only the peak of u_r, tested equal to ``plan``'s).
    row_gramian_rtol : float
        ``gramian_rtol`` for rows of N >= 3 robots: their Gramian's condition
        along the probe is 1e9-1e11 (reports/design/nrobots.md), beyond what
        1e-8 resolves.
    """

    points: int = 501
    input_points: int = 2001
    gramian_rtol: float = 1e-8
    plan_rtol: float = 1e-6
    row_gramian_rtol: float = 1e-12


# ---------------------------------------------------------------------------
# figures of one design


@dataclass(frozen=True)
class GramianFigure:
    """What the atlas reports of a Gramian.

    Attributes
    ----------
    eigenvalues : ndarray
        All eigenvalues, ascending (scaled state: mm^2 / ((T/m)^2 s) per pair).
    resolved : ndarray of bool
        Which of them the computation resolves.
    condition_limit : float
        Largest condition number the computation resolves (``lambda_max / (10 floor)``).
    floor : float
        Bound on the error of every eigenvalue (same units).
    steps : int
        Steps of the finest grid.
    W : ndarray
        The Gramian (scaled state).
    criterion : str
        The rule that decided ``resolved``.
    """

    eigenvalues: np.ndarray
    resolved: np.ndarray
    condition_limit: float
    W: np.ndarray
    criterion: str
    floor: float = 0.0
    steps: int = 0

    @property
    def min_resolved(self) -> float | None:
        """Smallest resolved eigenvalue (None if none is)."""
        ev = self.eigenvalues[self.resolved]
        return float(ev[0]) if ev.size else None

    @property
    def min_eigenvalue(self) -> float | None:
        """The smallest eigenvalue when resolved, else None."""
        return float(self.eigenvalues[0]) if self.resolved[0] else None

    @property
    def condition(self) -> float | None:
        """lambda_max / lambda_min when lambda_min is resolved, else None."""
        lo = self.min_eigenvalue
        return None if lo is None else float(self.eigenvalues[-1] / lo)

    def atlas_keys(self) -> dict:
        """The ``gramian_*`` keys of an atlas point (two robots or a row).

        Returns
        -------
        dict
            ``gramian_eigenvalues`` (None where not resolved),
            ``gramian_min_resolved``, ``gramian_min_eigenvalue``,
            ``gramian_condition``, ``gramian_condition_limit`` (scaled state:
            mm^2 / ((T/m)^2 s); the condition numbers dimensionless) and
            ``gramian_steps``.
        """
        return {"gramian_eigenvalues": [float(v) if ok else None
                                        for v, ok in zip(self.eigenvalues, self.resolved,
                                                         strict=True)],
                "gramian_min_resolved": self.min_resolved,
                "gramian_min_eigenvalue": self.min_eigenvalue,
                "gramian_condition": self.condition,
                "gramian_condition_limit": self.condition_limit,
                "gramian_steps": self.steps}

    def energy(self, d) -> float | None:
        """Minimum input energy ``d^T W^-1 d`` to reach the deviation ``d``, if resolved.

        Parameters
        ----------
        d : array_like (n,)
            The final deviation in the Gramian's scaled state (mm, mm/s).

        Returns
        -------
        float or None
            The energy [(T/m)^2 s]; None unless every eigenvalue is resolved.
        """
        if not self.resolved.all():
            return None
        vals, vecs = np.linalg.eigh(self.W)
        return float(np.sum((vecs.T @ np.asarray(d, float)) ** 2 / vals))


def resolved_eigenvalues(eigenvalues, *, floor: float) -> np.ndarray:
    """Mask of the eigenvalues ``lambda >= 10 floor`` (and finite).

    ``floor`` bounds the error of every eigenvalue (Weyl: ``|d lambda| <=
    ||dW||_2``), so a resolved eigenvalue is known to 10 % or better; one below
    is not reported.

    Parameters
    ----------
    eigenvalues : array_like (n,)
        Gramian eigenvalues [units of the Gramian, here mm^2 (T/m)^-2 s^-1 ...].
    floor : float
        Error bound of every eigenvalue, same units.

    Returns
    -------
    ndarray of bool (n,)
        True where the eigenvalue is resolved.

    Examples
    --------
    >>> from lti_microbots.studies.atlas.figures import resolved_eigenvalues
    >>> resolved_eigenvalues([1e-3, 1.0, float("nan")], floor=1e-2).tolist()
    [False, True, False]
    """
    ev = np.asarray(eigenvalues, float)
    if not (np.isfinite(floor) and floor >= 0):
        return np.zeros(ev.shape, bool)
    return np.isfinite(ev) & (ev >= 10.0 * floor) & (ev > 0)


def _criterion(settings: AtlasSettings, rtol: float | None = None) -> str:
    rtol = settings.gramian_rtol if rtol is None else rtol
    return ("resolved: lambda >= 10 x the error floor, floor = the 2-norm difference of the "
            "last two grids (Magnus steps, or their Richardson values, doubled until "
            f"<= {rtol:.0e} ||W||) + 100 n eps ||W||")


def gramian_figure(A_of, B, *, horizon: float, settings: AtlasSettings,
                   rtol: float | None = None) -> GramianFigure:
    """The whole-horizon reachability Gramian of (8) in mm, mm/s and what of it is resolved.

    The one function that decides "resolved" (:mod:`lti_microbots.studies.atlas.gramian`,
    step-halving error, Weyl bound): swap it for another Gramian with a stated
    error floor and every atlas figure follows.

    Parameters
    ----------
    A_of : callable
        ``A_of(t) -> (K, n, n)``, the state matrix of (8) at K times [s] (n = 4 for
        two robots; any n = 2N with the states p1..pN, v1..vN).
    B : ndarray, shape (n, 1)
        Input matrix.
    horizon : float
        T [s]: the Gramian is W_r(0, T).
    settings : AtlasSettings
        Tolerances and horizons of the figures.
    rtol : float, optional
        Step-doubling target instead of ``settings.gramian_rtol``.

    Returns
    -------
    GramianFigure
        Eigenvalues in mm and mm/s units, their error floor and the resolved mask.
    """
    from .gramian import magnus_reachability_gramian

    rtol = settings.gramian_rtol if rtol is None else rtol
    B = np.atleast_2d(np.asarray(B, float))
    g = magnus_reachability_gramian(A_of, B, 0.0, horizon,
                                    scaling=np.full(B.shape[0], MM_SCALING[0]),
                                    rtol=rtol)
    mask = resolved_eigenvalues(g.eigenvalues, floor=g.floor)
    top = float(g.eigenvalues[-1])
    limit = top / (10.0 * g.floor) if g.floor > 0 else math.inf
    return GramianFigure(np.asarray(g.eigenvalues), mask, limit, np.asarray(g.W),
                         _criterion(settings, rtol), float(g.floor), int(g.steps))

def _reason(stage: str, exc: Exception) -> str:
    return f"{stage}: {exc}".replace("\n", " ")


_ERRORS = (InputError, ComputationError, FloatingPointError, ValueError, ZeroDivisionError,
           OverflowError, np.linalg.LinAlgError)



def _contact_reason(out: dict) -> None:
    """Robots that touch give the figures their ``reason`` (if no stage failed): the warning."""
    if out["contact"] and out["reason"] is None:  # the robots would touch: no usable plan
        out["reason"] = "planning: " + next(w for w in out["warnings"]
                                            if w.startswith("contact"))


def _stage_timer(timing: dict):
    """``lap(stage)``: store the seconds since the previous lap (or creation) under ``stage``."""
    clock = [time.perf_counter()]

    def lap(stage):
        now = time.perf_counter()
        timing[stage] = now - clock[0]
        clock[0] = now

    return lap

