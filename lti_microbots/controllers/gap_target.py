"""Holding the commanded gap rather than the nominal positions (issue 19, item 6).

Two robots and one input: with the gap held at ``f`` (``p1 - p2 = f``,
``v1 = v2 = w``, no acceleration) the force balance of (6) is two equations,
*linear* in the held input ``u`` and the common velocity ``w``::

    a1 (w - vf) - alpha1 u = -e1 / f^4
    a2 (w - vf) - alpha2 u = +e2 / f^4

so every plant with ``a1 alpha2 != a2 alpha1`` holds every gap, at its own
velocity and input (:func:`held_gap`). What it cannot do is hold the gap *and*
the nominal reference's velocity: that is two conditions more than one input
gives, which is why holding the nominal positions forces a gap offset
(:func:`lti_microbots.controllers.adaptive.replan_offset`).

* :func:`gap_floor`: per draw, whether the drawn plant can hold the commanded
  gap over the stats window at all with ``|u| <= u_max`` (the balance above at
  each sample's f; f is constant to 1e-16 on sim1's window, so the quasi-steady
  balance is the exact one there).
* :func:`replan_gap`: the adaptive loop's re-plan for ``[controller]
  adapt_target = "gap"``: from the estimate, the input change and the common
  velocity change that keep the reference's accelerations and its gap, the
  pair's re-planned reference being ``x_r + [c, c, dv, dv]`` with ``c`` the
  pair's own common-mode position (:func:`gap_command`, docs/adaptive.md).
"""

from __future__ import annotations

import numpy as np

from ..base.errors import InputError

__all__ = ["GAP_TARGETS", "MAX_VELOCITY_SHIFT", "SETTLE_STD", "SETTLE_VF_STD", "SETTLE_RAMP",
           "held_gap", "gap_floor", "replan_gap",
           "check_target", "gap_command"]

#: The values of ``[controller] adapt_target``.
GAP_TARGETS = ("positions", "gap")


def check_target(value) -> str:
    """``[controller] adapt_target``: ``"positions"`` (default) or ``"gap"``.

    Parameters
    ----------
    value : str or None
        The key's value (None: absent).

    Returns
    -------
    str
        The target, ``"positions"`` when absent.

    Raises
    ------
    InputError
        Any other value, naming the key.
    """
    if value is None:
        return "positions"
    if not isinstance(value, str) or value not in GAP_TARGETS:
        raise InputError("controller.adapt_target", value,
                         f"must be one of {', '.join(GAP_TARGETS)}")
    return value


def held_gap(a, alpha, e, gap, vf=0.0):
    """The held input and common velocity that hold ``gap`` steadily (two robots).

    Parameters
    ----------
    a, alpha, e : array_like (..., 2)
        Coefficients per plant [1/s, m/s^2 per T/m, m^5/s^2].
    gap : array_like
        The held gap p1 - p2 [m] (broadcasts against the plants).
    vf : array_like, optional
        Blood velocity [m/s].

    Returns
    -------
    u : ndarray
        The held input [T/m].
    w : ndarray
        The common velocity v1 = v2 [m/s] (NaN: a1 alpha2 = a2 alpha1).
    """
    a, al, e = (np.asarray(v, float) for v in (a, alpha, e))
    g = np.asarray(gap, float) ** -4.0
    b1, b2 = -e[..., 0] * g, e[..., 1] * g
    # [[a1, -al1], [a2, -al2]] [w - vf, u] = [b1, b2]
    det = -a[..., 0] * al[..., 1] + a[..., 1] * al[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        dw = (-al[..., 1] * b1 + al[..., 0] * b2) / det
        u = (a[..., 0] * b2 - a[..., 1] * b1) / det
    return u, dw + np.asarray(vf, float)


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
    from ..engine.statistics import stats_mask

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


def replan_gap(theta, design, x_ref, u0):
    """Input change and common velocity change that hold the reference's gap under estimates.

    Solves ``F_i(theta; f, v_ri + dv, u0 + du) = F_i(0; f, v_ri, u0)``, i = 1, 2
    (F_i the model acceleration of robot i at the reference's gap, the estimated
    vf), linear in ``(du, dv)``; exactly zero at theta = 0.

    Parameters
    ----------
    theta : array_like (R, m)
        Parameter estimates per run (log deviations; theta_vf in mm/s).
    design : lti_microbots.estimation.augmented.AugmentedDesign
        The nominal model and the estimated names.
    x_ref : array_like (4,)
        Reference state ``[p1, p2, v1, v2]`` [m, m, m/s, m/s].
    u0 : float
        Reference feedforward input [T/m].

    Returns
    -------
    du : ndarray (R,)
        Input change [T/m].
    dv : ndarray (R,)
        Common velocity change [m/s].
    """
    from ..estimation.augmented import _SIGN, coefficients_of

    a, al, e, vf = coefficients_of(theta, design)
    f = x_ref[0] - x_ref[1]
    v = np.asarray(x_ref[2:4], float)
    g = f ** -4.0
    r = [(-design.a[i] * v[i] + _SIGN[i] * design.e[i] * g + design.alpha[i] * u0)
         - (-a[:, i] * (v[i] - vf) + _SIGN[i] * e[:, i] * g + al[:, i] * u0)
         for i in range(2)]
    # [[al1, -a1], [al2, -a2]] [du, dv] = r
    det = -al[:, 0] * a[:, 1] + a[:, 0] * al[:, 1]
    du = (-a[:, 1] * r[0] + a[:, 0] * r[1]) / det
    dv = (al[:, 0] * r[1] - al[:, 1] * r[0]) / det
    return du, dv


#: The re-planned common velocity change is used only while |dv| <= this [m/s]
#: (an early estimate far off; at 5 % spread on sim1 the true |dv| is at most 0.03 m/s).
MAX_VELOCITY_SHIFT = 0.5
#: The estimate has settled when every estimated coefficient's posterior std is below this
#: (log units) and vf's below SETTLE_VF_STD [mm/s] ...
SETTLE_STD = 0.01
SETTLE_VF_STD = 0.05
#: ... from then the target moves from the position target to the gap target over this [s].
SETTLE_RAMP = 0.5


def gap_command(ctrl, k: int, x, theta):
    """``u_cmd`` of an adaptive controller with ``adapt_target = "gap"`` (arrays (R,)).

    Until a run's estimate has settled (every coefficient's posterior std below
    :data:`SETTLE_STD`, vf's below :data:`SETTLE_VF_STD`) the law is the position
    target's (``x_r + [delta/2, -delta/2, 0, 0]``, :func:`replan_offset`); from
    then, over :data:`SETTLE_RAMP`, the target moves with a weight ``w`` from 0
    to 1 (linear in time) onto the **re-planned reference**: the commanded gap,
    the velocity ``v_r + dv`` and the input ``u_ff + du`` at which the estimated
    plant holds it (:func:`replan_gap`), and the common-mode position the pair
    has (``c`` the estimated mean position error: the common mode is not
    commanded, so it is not fed back)::

        u = u_ff + (1 - w) du_p + w du + K (x_hat - x*),
        x* = x_r + [(1 - w) delta/2 + w c, -(1 - w) delta/2 + w c, w dv, w dv]

    with the controller's gains (and re-design rule) as in the position target.
    (Integrating ``dv`` into a commanded common-mode position instead, a
    variant measured first, kept the tvlqr's common-mode position feedback: its
    swings of 10-40 mm saturated the input and 3 of 50 draws at 5 % touched.)

    Parameters
    ----------
    ctrl : lti_microbots.controllers.adaptive.AdaptiveController
        The controller (its state ``common`` = w c [m], ``dv`` = w dv [m/s],
        ``delta`` [m] and ``settled_at`` [s], per run).
    k : int
        Sample index.
    x : sequence of 4 ndarray (R,)
        The estimate lanes.
    theta : ndarray (R, m)
        Finite parameter estimates.

    Returns
    -------
    ndarray (R,)
        The commanded input [T/m].
    """
    from .adaptive import MAX_OFFSET, replan_offset

    xr = ctrl.x_ref[k]
    R = theta.shape[0]
    if not hasattr(ctrl, "settled_at") or ctrl.settled_at.shape != (R,):
        ctrl.settled_at = np.full(R, np.inf)
    zero = np.zeros(R)
    if ctrl.replan:
        with np.errstate(all="ignore"):
            du_p, delta = replan_offset(theta, ctrl.design, xr, float(ctrl.u_ff[k]))
            du_g, dv = replan_gap(theta, ctrl.design, xr, float(ctrl.u_ff[k]))
        bad = ~(np.isfinite(du_p) & np.isfinite(delta)
                & (np.abs(delta) <= MAX_OFFSET * (xr[0] - xr[1])))
        du_p, delta = np.where(bad, 0.0, du_p), np.where(bad, 0.0, delta)
        bad = ~(np.isfinite(du_g) & np.isfinite(dv) & (np.abs(dv) <= MAX_VELOCITY_SHIFT))
        du_g, dv = np.where(bad, 0.0, du_g), np.where(bad, 0.0, dv)
        sd = ctrl.est.theta_std
        limit = np.array([SETTLE_VF_STD if n == "vf" else SETTLE_STD
                          for n in ctrl.design.names])
        now = np.all(sd < limit, axis=1) & ~bad & ~np.isfinite(ctrl.settled_at)
        ctrl.settled_at = np.where(now, k * ctrl.ts, ctrl.settled_at)
        with np.errstate(invalid="ignore"):
            w = np.clip((k * ctrl.ts - ctrl.settled_at) / SETTLE_RAMP, 0.0, 1.0)
        w = np.where(np.isfinite(ctrl.settled_at), w, 0.0)
    else:
        du_p = delta = du_g = dv = w = zero
    ctrl.dv = w * dv
    ctrl.delta = (1.0 - w) * delta
    du = (1.0 - w) * du_p + w * du_g
    ctrl._redesign()
    K = ctrl.K0[k]
    if ctrl.dK is not None:
        K = K + ctrl.design_theta @ ctrl.dK[:, k, :]
    else:
        K = np.broadcast_to(K, (R, 4))
    # the common mode is not commanded: the target follows the pair's (estimated) one
    ctrl.common = w * 0.5 * ((x[0] - xr[0]) + (x[1] - xr[1]))
    c = ctrl.common
    d0 = x[0] - (xr[0] + 0.5 * ctrl.delta + c)
    d1 = x[1] - (xr[1] - 0.5 * ctrl.delta + c)
    d2, d3 = x[2] - (xr[2] + ctrl.dv), x[3] - (xr[3] + ctrl.dv)
    u = ctrl.u_ff[k] + du + (d0 * K[:, 0] + d1 * K[:, 1] + d2 * K[:, 2] + d3 * K[:, 3])
    if ctrl.K_int is not None:
        r = ctrl.int_row
        ctrl._last = d0 * r[0] + d1 * r[1] + d2 * r[2] + d3 * r[3]
        u = u + ctrl.K_int[k] * ctrl.xi
    return u
