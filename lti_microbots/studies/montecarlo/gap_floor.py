"""The gap floor of a Monte Carlo study: which drawn plants can hold the commanded gap.

:func:`gap_floor` is the ceiling of the study's gap rule ("holds the commanded
gap within 1 mm RMS over the stats window") that the plants themselves set:
a draw counts as holdable when the force balance at the commanded gap
(:func:`lti_microbots.controllers.gap_target.held_gap`) needs |u| <= u_max at
every sample of the window. A necessary condition, not a guarantee that a
transient stays within u_max.
"""

from __future__ import annotations

import numpy as np

from ...base.errors import InputError
from ...controllers.gap_target import held_gap
from ...engine.statistics import stats_mask

__all__ = ["gap_floor"]


def gap_floor(inputs, t, x_ref, window, u_max, *, vf: float = 0.0) -> dict:
    """Per draw: can the drawn plant hold the commanded gap over the stats window?

    The commanded gap is the reference's ``p_r1 - p_r2`` at the window's samples;
    a draw is **holdable** when the held input of :func:`held_gap` stays within
    ``|u| <= u_max`` at every one of them (the force balance: no input within
    the bound holds that gap in steady state otherwise).

    Parameters
    ----------
    inputs : lti_microbots.studies.montecarlo.draws.RunInputs
        The drawn plants (two robots: ``a``, ``alpha``, ``e`` of shape (R, 2)).
    t : array_like (M,)
        Sample times [s].
    x_ref : array_like (M, 4)
        The reference (its gap is the commanded one) [m, m/s].
    window : tuple of 2 floats
        The stats window [s].
    u_max : float or None
        Actuator limit [T/m] (None: every draw is holdable).
    vf : float, optional
        Blood velocity [m/s].

    Returns
    -------
    dict
        ``holdable`` (R,) bool, ``u`` (R,) the largest |held input| over the window
        [T/m] (signed), ``w`` (R,) the common velocity at the window's last sample
        [m/s], ``share`` the holdable share.

    Raises
    ------
    InputError
        A row of more than two robots (N equations, two unknowns: no steady hold
        in general).
    """
    if np.asarray(inputs.e).ndim != 2:
        raise InputError("inputs", "row", "the gap floor is derived for two robots")
    x_ref = np.asarray(x_ref, float)
    sel = stats_mask(t, window)
    gaps = x_ref[sel, 0] - x_ref[sel, 1]  # (K,)
    u, w = held_gap(inputs.a[:, None, :], inputs.alpha[:, None, :], inputs.e[:, None, :],
                    gaps[None, :], vf)
    k = np.argmax(np.abs(u), axis=1)
    u_worst = u[np.arange(u.shape[0]), k]
    ok = np.isfinite(u_worst) & (True if u_max is None else np.abs(u_worst) <= u_max)
    ok = np.asarray(ok, bool) & np.all(np.isfinite(u), axis=1)
    return {"holdable": ok, "u": u_worst, "w": w[:, -1], "share": float(np.mean(ok))}
