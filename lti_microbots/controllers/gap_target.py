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

* :func:`lti_microbots.studies.montecarlo.gap_floor.gap_floor` (the study's
  layer, which uses :func:`held_gap`): per draw, whether the drawn plant can hold the commanded
  gap over the stats window at all with ``|u| <= u_max`` (the balance above at
  each sample's f; f is constant to 1e-16 on sim1's window, so the quasi-steady
  balance is the exact one there).
* :func:`replan_gap`: the adaptive loop's re-plan for ``[controller]
  adapt_target = "gap"``: from the estimate, the input change and the common
  velocity change that keep the reference's accelerations and its gap, the
  pair's re-planned reference being ``x_r + [c + l/2, c - l/2, dv, dv]`` with
  ``c`` the pair's own common-mode position (the adaptive controller's command
  in this mode, :mod:`lti_microbots.controllers.adaptive`; docs/adaptive.md) and
  ``l`` the lift below.
* :func:`smallest_held_gap`: the smallest gap a plant holds with a given input;
  the gap target is lifted to it (at ``HOLD_SHARE`` of u_max) where the
  commanded gap is smaller: a pair whose input moves both robots almost alike
  (``a1 alpha2`` close to ``a2 alpha1``) is brought onto the gap it can hold.
"""

from __future__ import annotations

import numpy as np

from ..base.docstrings import Fragments
from ..base.errors import InputError

__all__ = ["GAP_TARGETS", "MAX_VELOCITY_SHIFT", "SETTLE_NAMES", "SETTLE_STD", "SETTLE_RAMP",
           "HOLD_SHARE", "held_gap", "smallest_held_gap", "replan_gap", "check_target"]

#: Docstring fragments of the re-plans at the estimate (here and in the adaptive controller).
DOCS = Fragments(replan_inputs="""
    theta : array_like (R, m)
        Parameter estimates per run (log deviations; theta_vf in mm/s).
    design : lti_microbots.estimation.augmented.AugmentedDesign
        The nominal model and the estimated names.
    x_ref : array_like (4,)
        Reference state ``[p1, p2, v1, v2]`` [m, m, m/s, m/s].
    u0 : float
        Reference feedforward input [T/m].""")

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


def smallest_held_gap(a, alpha, e, u_bound):
    """The smallest gap a plant holds steadily with ``|u| <= u_bound`` [m].

    The held input of :func:`held_gap` is
    ``u = -(a2 e1 + a1 e2) / ((a1 alpha2 - a2 alpha1) f^4)``: it scales as ``f^-4``
    and vf does not enter it, so the gap at which ``|u| = u_bound`` is
    ``(|u(1 m)| / u_bound)^(1/4)``; every larger gap needs less.

    Parameters
    ----------
    a, alpha, e : array_like (..., 2)
        Coefficients per plant [1/s, m/s^2 per T/m, m^5/s^2].
    u_bound : float or array_like
        The input allowed for holding [T/m] (> 0).

    Returns
    -------
    ndarray
        The smallest holdable gap [m] (inf where ``a1 alpha2 = a2 alpha1``: none is held).
    """
    u1, _ = held_gap(a, alpha, e, 1.0)
    return (np.abs(u1) / np.asarray(u_bound, float)) ** 0.25


@DOCS
def replan_gap(theta, design, x_ref, u0, lift=0.0):
    """Input change and common velocity change that hold the reference's gap under estimates.

    Solves ``F_i(theta; f + lift, v_ri + dv, u0 + du) = F_i(0; f, v_ri, u0)``,
    i = 1, 2 (F_i the model acceleration of robot i, the estimated vf): the
    estimated plant at the gap ``f + lift`` gets the reference's accelerations.
    Linear in ``(du, dv)``; exactly zero at theta = 0 and lift = 0.

    Parameters
    ----------
    %(replan_inputs)s
    lift : float or ndarray (R,), optional
        The held gap's excess over the reference's gap ``f`` [m] (default 0;
        see :func:`smallest_held_gap`).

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
    g, gh = f ** -4.0, (f + np.asarray(lift, float)) ** -4.0
    r = [(-design.a[i] * v[i] + _SIGN[i] * design.e[i] * g + design.alpha[i] * u0)
         - (-a[:, i] * (v[i] - vf) + _SIGN[i] * e[:, i] * gh + al[:, i] * u0)
         for i in range(2)]
    # [[al1, -a1], [al2, -a2]] [du, dv] = r
    det = -al[:, 0] * a[:, 1] + a[:, 0] * al[:, 1]
    du = (-a[:, 1] * r[0] + a[:, 0] * r[1]) / det
    dv = (al[:, 0] * r[1] - al[:, 1] * r[0]) / det
    return du, dv


#: The re-planned common velocity change is used only while |dv| <= this [m/s]
#: (an early estimate far off; at 5 % spread on sim1 the true |dv| is at most 0.03 m/s).
MAX_VELOCITY_SHIFT = 0.5
#: The estimate has settled when the posterior std of every estimated coefficient of these
#: names (the drag and input gains, which decide how the input moves the gap; on sim1 they
#: reach it in about 15 ms, the interactions e_i and vf in about 0.4 s) is below
#: SETTLE_STD (log units) ...
SETTLE_NAMES = ("a1", "a2", "alpha1", "alpha2")
SETTLE_STD = 0.01
#: ... from then the target moves from the reference to the gap target over this [s].
SETTLE_RAMP = 0.1
#: The gap target is at least the smallest gap the estimated plant holds with |u| <= this
#: share of u_max (smallest_held_gap; the rest of u_max is the feedback's room).
HOLD_SHARE = 0.75

#: Names that left this module: name -> (value, what replaces it).
_FORMER = {"SETTLE_VF_STD": (0.05, "SETTLE_NAMES (vf no longer gates the settling)")}


def __getattr__(name):
    if name in _FORMER:
        import warnings

        value, instead = _FORMER[name]
        warnings.warn(f"lti_microbots.controllers.gap_target.{name} is no longer used: "
                      f"see {instead}", DeprecationWarning, stacklevel=2)
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
