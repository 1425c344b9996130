"""The result of one closed-loop run, for two or N robots, and the figures read off it.

:class:`SimulationResult` is the one result type of the engine: ``simulate``
and N-robot tracking return it, ``summary()`` gives the ``simulate --json``
object, ``to_time_response()`` a :class:`control.TimeResponseData`. It is
immutable (frozen, its arrays read-only, its extras a read-only mapping;
:meth:`SimulationResult.with_extra` makes a copy with more summary fields).

The figures are written once: the statistics window and the std, bias and
RMS over it (:mod:`lti_microbots.engine.statistics`), the verdict and the
convergence rule (:mod:`lti_microbots.engine.verdicts`), the settling time
(:func:`convergence_time`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from types import MappingProxyType

import numpy as np

from ..controllers.plan import frozen_array
from .statistics import DOCS, error_statistics
from .verdicts import CONVERGED_BOUND, summary_keys

__all__ = [
    "SimulationResult",
    "RAN_TO_THE_END",
    "tracking_statistics",
    "converged",
    "convergence_time",
    "final_position_error",
]

#: The message of a run that reached its horizon (no contact, finite state); its verdict
#: says whether it converged (:mod:`lti_microbots.engine.verdicts`).
RAN_TO_THE_END = "ran to the end: no contact, finite state"


@DOCS
def tracking_statistics(t, error, window) -> np.ndarray:
    """Population std of ``error`` over samples with window[0] <= t <= window[1] (per column).

    Parameters
    ----------
    %(samples)s

    Returns
    -------
    numpy.ndarray (k,)
        The std (ddof = 0) per column, in the units of ``error``; NaN when no
        sample falls in the window (:func:`~lti_microbots.engine.statistics.error_statistics`).
    """
    return error_statistics(t, error, window, "std")


@dataclass(frozen=True)
class SimulationResult:
    """One sampled-data closed-loop run (two or N robots).

    Attributes
    ----------
    t : ndarray (M,)
        Sample times reached [s] (all of them when ``completed``).
    x : ndarray (M, 2N)
        True state at the samples [m, m/s]: positions first, then velocities.
    x_ref : ndarray (M, 2N)
        Reference state at the samples.
    x_meas : ndarray (M, 2N)
        Measured (noisy) state the controller used, or the estimate with an estimator.
    u_cmd : ndarray (M,)
        Controller output before the limit [T/m].
    u : ndarray (M,)
        Applied input u_a [T/m], held on [t_k, t_k + Ts).
    saturated : ndarray of bool (M,)
        Whether the limit was active at each sample.
    completed : bool
        False when the run stopped early (robots touching, estimate diverged).
    message : str
        Why it stopped, with time and gap, or :data:`RAN_TO_THE_END` (the verdict
        is :attr:`verdict`).
    stats_window : tuple
        Window [s] of :attr:`tracking_std`.
    contact_time, contact_gap : float or None
        When and at which gap [m] the robots touched.
    u_ref : ndarray (M,) or None
        Reference input u_r at the samples [T/m].
    y : ndarray (M, p) or None
        Measurements, with observer-based feedback.
    extra : mapping
        JSON-safe extras merged into :meth:`summary` (read-only; see :meth:`with_extra`).
    """

    t: np.ndarray
    x: np.ndarray
    x_ref: np.ndarray
    x_meas: np.ndarray
    u_cmd: np.ndarray
    u: np.ndarray
    saturated: np.ndarray
    completed: bool
    message: str
    stats_window: tuple
    contact_time: float | None = None
    contact_gap: float | None = None
    u_ref: np.ndarray | None = None
    y: np.ndarray | None = None
    extra: MappingProxyType = field(default_factory=dict, compare=False)

    def __post_init__(self):
        for name in ("t", "x", "x_ref", "x_meas", "u_cmd", "u", "saturated", "u_ref", "y"):
            object.__setattr__(self, name, frozen_array(getattr(self, name), None))
        object.__setattr__(self, "extra", MappingProxyType(dict(self.extra)))
        object.__setattr__(self, "stats_window", tuple(self.stats_window))

    def __reduce__(self):  # the read-only extras travel as a plain dict
        return (type(self), tuple(dict(self.extra) if f.name == "extra" else getattr(self, f.name)
                                  for f in fields(self)))

    def with_extra(self, **extra) -> SimulationResult:
        """A copy whose :attr:`extra` holds ``extra`` as well (later keys win).

        Parameters
        ----------
        **extra
            JSON-safe summary fields.

        Returns
        -------
        SimulationResult
            The copy.
        """
        return replace(self, extra={**self.extra, **extra})

    @property
    def n_robots(self) -> int:
        """Number of robots N."""
        return self.x.shape[1] // 2

    @property
    def error(self) -> np.ndarray:
        """x - x_r at the samples (M, 2N)."""
        return self.x - self.x_ref

    @property
    def position_error(self) -> np.ndarray:
        """``max_i |p_i - p_ri|`` per sample [m] (M,)."""
        return np.max(np.abs(self.error[:, :self.n_robots]), axis=1)

    @property
    def final_position_error(self) -> float:
        """``max_i |p_i - p_ri|`` at the last sample [m] (NaN without samples)."""
        return final_position_error(self)

    @property
    def tracking_std(self) -> np.ndarray:
        """Population std (ddof = 0) of x - x_r over the stats window samples (NaN if none)."""
        return tracking_statistics(self.t, self.error, self.stats_window)

    @property
    def tracking_bias(self) -> np.ndarray:
        """Mean of x - x_r over the stats window samples (NaN if none): what the std hides."""
        return error_statistics(self.t, self.error, self.stats_window, "mean")

    @property
    def tracking_rms(self) -> np.ndarray:
        """RMS of x - x_r over the stats window samples (NaN if none): sqrt(bias^2 + std^2)."""
        return error_statistics(self.t, self.error, self.stats_window, "rms")

    @property
    def verdict(self) -> str:
        """``converged``, ``not converged``, ``diverged``, ``estimator diverged``, ``contact``."""
        return summary_keys(self)["verdict"]  # the rules of lti_microbots.engine.verdicts

    @property
    def saturation_fraction(self) -> float:
        """Share of samples at which the actuator limit was active."""
        return float(np.mean(self.saturated)) if self.saturated.size else 0.0

    def to_time_response(self, *, reference: bool = True, title: str | None = None):
        """This run as a :class:`control.TimeResponseData` (signals ``p1 .. vN``,
        reference ``p1_ref ...``, input ``u``); see
        :func:`lti_microbots.engine.responses.result_response`.

        Parameters
        ----------
        reference : bool, optional
            Also output the reference state. Default True.
        title : str, optional
            Title of the response.

        Returns
        -------
        control.TimeResponseData
        """
        from .responses import result_response

        return result_response(self, reference=reference, title=title)

    def summary(self) -> dict:
        """The ``simulate --json`` object (docs/contract.md section 3, plus extras)."""
        std = self.tracking_std
        out = {
            **summary_keys(self),  # verdict, converged, final_position_error, bias, RMS
            "t_end": float(self.t[-1]) if self.t.size else 0.0,
            "completed": bool(self.completed),
            "n_robots": self.n_robots,
            "final_error": [float(v) for v in self.error[-1]] if self.t.size else [],
            "tracking_std": [None if not np.isfinite(v) else float(v) for v in std],
            "saturation_fraction": self.saturation_fraction,
            "max_abs_u": float(np.max(np.abs(self.u))) if self.u.size else 0.0,
            "samples": int(self.t.size),
            "stats_window": list(self.stats_window),
            "message": self.message,
        }
        if self.contact_time is not None:
            out["contact_time"] = self.contact_time
            out["contact_gap"] = self.contact_gap
        out.update(self.extra)
        return out


def final_position_error(result: SimulationResult) -> float:
    """max_i |p_i - p_ri| at the last sample [m] (NaN without samples).

    Parameters
    ----------
    result : SimulationResult
        The run (its last row of ``error``, positions only).

    Returns
    -------
    float
        The final position error [m].
    """
    if not result.t.size:
        return float("nan")
    n = result.x.shape[1] // 2
    return float(np.max(np.abs(result.error[-1, :n])))


def converged(result: SimulationResult, bound: float = CONVERGED_BOUND) -> bool:
    """The run completed and its final position errors are within ``bound``.

    Parameters
    ----------
    result : SimulationResult
        The run.
    bound : float, optional
        Position error bound [m] (default :data:`CONVERGED_BOUND`).

    Returns
    -------
    bool
        The verdict of :data:`CONVERGED_RULE`.
    """
    return bool(result.completed and final_position_error(result) <= bound)


def convergence_time(result: SimulationResult, bound: float = 1e-5):
    """First sample time after which max_i |p_i - p_ri| < ``bound`` [m] holds to the end [s].

    Parameters
    ----------
    result : SimulationResult
        The run.
    bound : float, optional
        Position error bound [m].

    Returns
    -------
    float or None
        The time [s]; None when it never settles, and for a run that stopped
        early (NaN errors count as not settled).
    """
    if not getattr(result, "completed", True) or not np.size(result.t):
        return None
    n = np.shape(result.error)[1] // 2
    err = np.max(np.abs(result.error[:, :n]), axis=1)
    bad = np.flatnonzero(~(err < bound))
    if bad.size == 0:
        return float(result.t[0])
    if bad[-1] == result.t.size - 1:
        return None
    return float(result.t[bad[-1] + 1])


#: The former name of the N-robot tracking result (one result type now).
TrackingResult = SimulationResult
