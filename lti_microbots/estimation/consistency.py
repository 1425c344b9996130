"""Consistency of a filter along a run: estimation errors, NEES and NIS against their bounds."""

from __future__ import annotations

import numpy as np

from .ekf import TwoRobotEKF, chi2_bounds, nees

__all__ = ["observer_summary", "consistency_verdict"]


def consistency_verdict(mean: float, bounds) -> str:
    """A filter's consistency from a NEES (or NIS) mean and its 95 % chi-square bounds.

    The mean of k NEES values of an n-state filter is chi-square(n k) / k
    when the filter is consistent; below the lower bound its covariance is
    larger than its errors (pessimistic: it trusts its measurements too
    little), above the upper bound smaller (optimistic: the errors are
    larger than the filter believes, the road to divergence).

    Parameters
    ----------
    mean : float
        The NEES (or NIS) mean (dimensionless).
    bounds : tuple of 2 floats
        Its 95 % bounds (:func:`lti_microbots.estimation.ekf.chi2_bounds`).

    Returns
    -------
    str
        ``"consistent"``, ``"pessimistic"``, ``"optimistic"`` or ``"unknown"``
        (a mean that is not finite).

    Examples
    --------
    >>> from lti_microbots.estimation.consistency import consistency_verdict
    >>> consistency_verdict(1.33, (3.88, 4.12))
    'pessimistic'
    >>> consistency_verdict(4.0, (3.88, 4.12)), consistency_verdict(9.0, (3.88, 4.12))
    ('consistent', 'optimistic')
    """
    mean = float(mean)
    lo, hi = (float(b) for b in bounds)
    if not np.isfinite(mean):
        return "unknown"
    if mean < lo:
        return "pessimistic"
    return "optimistic" if mean > hi else "consistent"


def observer_summary(result, ekf: TwoRobotEKF, window) -> dict:
    """JSON-safe estimation figures of one engine run with :class:`TwoRobotEKF`.

    ``estimation_rmse`` (4) over the samples in ``window`` (x_hat - x),
    ``estimation_rmse_all`` over the whole run, ``nees_mean`` / ``nis_mean``
    over the window with their single-run 95 % bounds (chi-square of the
    window's sample count).

    Parameters
    ----------
    result : SimulationResult
        The run (true states at the samples).
    ekf : TwoRobotEKF
        The filter that ran in it (with its recorded history).
    window : tuple of 2 floats
        Statistics window [s].

    Returns
    -------
    dict
        RMSE per state [m, m, m/s, m/s], NEES/NIS means, bounds and verdicts
        (:func:`consistency_verdict`), and with vf estimated its final
        estimate and std [m/s].
    """
    h = ekf.history()
    m = min(result.t.size, h["x"].shape[0])
    t = result.t[:m]
    err = h["x"][:m, :4] - result.x[:m]
    lo, hi = window
    sel = (t >= lo - 1e-12) & (t <= hi + 1e-12)
    truth = np.zeros((m, ekf.design.n))
    truth[:, :4] = result.x[:m]
    ne = nees(truth, h["x"][:m], h["P"][:m])
    out = {"estimation_rmse": [float(v) for v in np.sqrt(np.mean(err[sel] ** 2, axis=0))]
           if sel.any() else [None] * 4,
           "estimation_rmse_all": [float(v) for v in np.sqrt(np.mean(err**2, axis=0))]}
    if sel.any():
        n, p, k = ekf.design.n, ekf.design.measurement.p, int(sel.sum())
        out["nees_mean"] = float(np.mean(ne[sel]))
        out["nis_mean"] = float(np.mean(h["nis"][:m][sel]))
        out["nees_bounds_95"] = list(chi2_bounds(n, k))
        out["nis_bounds_95"] = list(chi2_bounds(p, k))
        out["nees_verdict"] = consistency_verdict(out["nees_mean"], out["nees_bounds_95"])
        out["nis_verdict"] = consistency_verdict(out["nis_mean"], out["nis_bounds_95"])
    if ekf.design.estimate_vf:
        out["vf_estimate_final"] = float(h["x"][m - 1, 4])
        out["vf_std_final"] = float(h["sd"][m - 1, 4])
    return out
