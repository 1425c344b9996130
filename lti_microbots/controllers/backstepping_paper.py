"""The two-robot closed forms printed in the paper, (14), (19) and (22), as independent checks.

:func:`paper_q` (the q_ij of (14)), :func:`paper_tz_inverse` (T_z^{-1} of (19))
and :func:`paper_delta` (the delta_i of (22)) evaluate the paper's formulas in
``f`` and its derivatives (sympy expressions, lambdified once per set of
coefficients), to compare with the generic route of
:mod:`lti_microbots.controllers.strict_feedback` (Lemma 2, then Proposition 2's
recursion). The names import from :mod:`lti_microbots.controllers.backstepping` too.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import sympy as sp

from ..model.parameters import DOCS, Coefficients

__all__ = ["paper_q", "paper_tz_inverse", "paper_delta"]


_F = sp.symbols("f0:8", real=True)  # f, f', f'', ...


def _total_derivative(expr):
    return sum(sp.diff(expr, _F[k]) * _F[k + 1] for k in range(len(_F) - 1))


@lru_cache(maxsize=32)
def _paper_q_exprs(chi, a, e):
    c1, c2, c3, c4 = (sp.Float(v, 17) for v in chi)
    a1, a2 = (sp.Float(v, 17) for v in a)
    e1, e2 = (sp.Float(v, 17) for v in e)
    f, fd, fdd = _F[0], _F[1], _F[2]
    den = 5 * c2 * c3 * f**4 * fd + 4 * c1 * c3**2 - c2 * c4 * f**5
    q11 = 5 * (8 * c1 * c3**2 * fd + 6 * c2 * c3 * f**4 * fd**2 - c2 * c3 * f**5 * fdd
               - c2 * c4 * f**5 * fd) / (f * den)
    common = 4 * c3 * fd**2 + c3 * f * fdd - c4 * f * fd
    q21 = -20 * c1 * c3 * common / (f**2 * den)
    q31 = -20 * c1 * c4 * common / (f**2 * den)
    q41 = -20 * c1 * (c4**2 * f**5 * fdd - 4 * (a1 - a2) * c1 * c3 * fd
                      + f**5 * fd * ((a1 + a2) * c4**2 + a1 * a2 * c3 * c4)
                      + (4 * c4**2 - 5 * (a1 - a2) * c2) * f**4 * fd**2) / (f**6 * den)
    q42 = 4 * (a1 * e2 + a2 * e1) / f**5
    q43 = -a1 * a2 + 4 * (e1 + e2) / f**5
    q44 = -(a1 + a2) + 0 * f
    return (q11, q21, q31, q41, q42, q43, q44)


def _lambdify(exprs):
    return sp.lambdify(_F, list(exprs), modules="numpy")


def _eval(exprs, f_jet):
    f_jet = np.asarray(f_jet, float)
    args = [f_jet[k] if k < f_jet.shape[0] else np.zeros_like(f_jet[0]) for k in range(len(_F))]
    return np.stack([np.broadcast_to(v, f_jet[0].shape) for v in _lambdify(exprs)(*args)],
                    axis=-1)

def paper_q(coefficients: Coefficients, f_jet) -> np.ndarray:
    """q11, q21, q31, q41, q42, q43, q44 of (14) as printed.

    Parameters
    ----------
    coefficients : Coefficients
        Coefficients of (6).
    f_jet : array_like, shape (>=3, N)
        f [m] and its first two derivatives [m/s, m/s^2] at N times.

    Returns
    -------
    numpy.ndarray, shape (N, 7)
        The q_ij of (14) (SI units).
    """
    c = coefficients
    return _eval(_paper_q_exprs(c.chi, c.a, c.e), f_jet)


@DOCS
def paper_tz_inverse(coefficients: Coefficients, f_jet) -> np.ndarray:
    """T_z^{-1}(t) of (19) as printed.

    Parameters
    ----------
    %(gap_jet)s

    Returns
    -------
    numpy.ndarray, shape (N, 4, 4)
        T_z^{-1} (SI units); its determinant is det Gamma of (13).
    """
    c = coefficients
    f, fd = np.asarray(f_jet[0], float), np.asarray(f_jet[1], float)
    a1, a2 = c.a
    al1, al2 = c.alpha
    g = -4 * c.chi1 / f**5
    h = -20 * c.chi1 * fd / f**6
    out = np.zeros(f.shape + (4, 4))
    out[..., 0, :] = np.stack([g, np.full_like(f, al1 * a2), np.full_like(f, al1),
                               np.zeros_like(f)], -1)
    out[..., 1, :] = np.stack([g, np.full_like(f, al2 * a1), np.full_like(f, al2),
                               np.zeros_like(f)], -1)
    out[..., 2, :] = np.stack([h, g, np.full_like(f, al1 * a2), np.full_like(f, al1)], -1)
    out[..., 3, :] = np.stack([h, g, np.full_like(f, al2 * a1), np.full_like(f, al2)], -1)
    return out


@lru_cache(maxsize=32)
def _paper_delta_exprs(chi, a, e, gains):
    q11, q21, q31, q41, q42, q43, q44 = _paper_q_exprs(chi, a, e)
    d = _total_derivative
    k1, k2, k3, k4 = (sp.Float(v, 17) for v in gains)
    s1 = k1 + k2 + k3 + k4
    s2 = k1 * k2 + k1 * k3 + k1 * k4 + k2 * k3 + k2 * k4 + k3 * k4
    s3 = k1 * k2 * k3 + k1 * k2 * k4 + k1 * k3 * k4 + k2 * k3 * k4
    p4 = k1 * k2 * k3 * k4
    q11d, q11dd, q11ddd = d(q11), d(d(q11)), d(d(d(q11)))
    q21d, q21dd = d(q21), d(d(q21))
    q31d = d(q31)
    delta4 = -(s1 + q11 + q44)
    delta3 = -(s1 * q11 + s2 + q11**2 + q21 + 3 * q11d + q43 + 3)
    delta2 = -(s1 * (1 + q11**2 + 2 * q11d + q21) + s2 * q11 + q11**3 + 3 * q11 + 3 * q11dd
               + 2 * q21d + 2 * q11 * q21 + 5 * q11 * q11d + k1 + k4 + q31 + q42 + s3)
    delta1 = -(s1 * (q11**3 + q21d + q11 + q11dd + 3 * q11 * q11d + 2 * q11 * q21 + q31)
               + s2 * (q11**2 + q21 + q11d)
               + (q11**3 + 3 * q11 + 3 * q21d + 2 * q31 + 4 * q11dd + 6 * q11 * q11d
                  + 3 * q11 * q21 + k1 + k4 + s3) * q11
               + q21**2 + 3 * q21 + q11ddd + 3 * q11d**2 + 3 * q11d + q21dd + q31d
               + 4 * q21 * q11d + q41 + 1 + k1 * k2 + k1 * k4 + k3 * k4 + p4)
    return (delta1, delta2, delta3, delta4)


def paper_delta(coefficients: Coefficients, gains, f_jet) -> np.ndarray:
    """delta_1..delta_4 of (22) as printed (our reading of the extraction).

    The extraction garbles parts of (22); this is what we could read, kept
    only to compare with the derived gains of :func:`strict_feedback_gains`.

    Parameters
    ----------
    coefficients : Coefficients
        Coefficients of (6).
    gains : sequence of 4 floats
        k_1..k_4 > 0 [1/s].
    f_jet : array_like, shape (>=6, N)
        f [m] and its derivatives up to order 5 at N times.

    Returns
    -------
    numpy.ndarray, shape (N, 4)
        delta_i(t) of (22): ``u - u_r = sum_i delta_i (z_i - z_ri)``.

    Examples
    --------
    The backstepping law (22) from the generic route (Lemma 2's form (21),
    then the recursion of Proposition 2) agrees with the printed closed form,
    and the Lyapunov identity ``V' = -sum k_i zbar_i^2`` of Proposition 2 holds:

    >>> import numpy as np
    >>> from lti_microbots.model.parameters import Coefficients
    >>> from lti_microbots.numerics.expressions import TimeFunction
    >>> from lti_microbots.ltv.linearization import input_matrix_jet, state_matrix_jet
    >>> from lti_microbots.controllers.backstepping import (lyapunov_rate, paper_delta,
    ...                                         strict_feedback_gains, triangular_form)
    >>> c = Coefficients(a=(1.0, 2.0), alpha=(4.0, 3.0), e=(1e-8, 2e-8))
    >>> fj = TimeFunction.from_text("1e-2*(1 + 0.1*t)").jet(np.array([0.0, 0.5]), 6)
    >>> form = triangular_form(state_matrix_jet(c, fj), input_matrix_jet(c, 7, 2))
    >>> gains = (1.0, 2.0, 3.0, 4.0)
    >>> delta, _ = strict_feedback_gains(form.az_jet, gains)
    >>> bool(np.allclose(delta, paper_delta(c, gains, fj), rtol=1e-9))
    True
    >>> y = [[1.0, -1.0, 0.0, 2.0], [0.0, 1.0, 2.0, 3.0]]    # errors z - z_r at the 2 times
    >>> vdot, bound = lyapunov_rate(form.az_jet, gains, y)
    >>> bool(np.allclose(vdot, bound, rtol=1e-9)), bool(np.all(bound < 0))
    (True, True)
    """
    c = coefficients
    return _eval(_paper_delta_exprs(c.chi, c.a, c.e, tuple(float(k) for k in gains)), f_jet)
