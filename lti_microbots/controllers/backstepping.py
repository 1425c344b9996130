"""Triangular form (Lemma 2) and backstepping gains (Proposition 2), generically.

Generic part, for a single-input LTV system ``x' = A(t) x + b(t) u`` of any
order n, with exact derivatives carried as jets (:mod:`lti_microbots.numerics.jets`):

* :func:`triangular_form`: the time-varying change of coordinates
  ``z = T(t) x`` that puts the system in the strict-feedback form (21)::

      z_i' = q_i1 z_1 + z_{i+1}                 (i < n)
      z_n' = q_n1 z_1 + ... + q_nn z_n + u

  The columns ``c_k`` of ``T^{-1}`` follow from ``c_n = b`` and
  ``c_{k-1} = A c_k - c_k' - q_nk c_n``; the first column of ``A_z`` is
  ``T (A c_1 - c_1')``. The last row ``q_n2..q_nn`` is free; by default the
  negated coefficients of the frozen-time characteristic polynomial of A(t)
  (the paper's choice in (14): ``q44 = -(a1 + a2)``, ``q43 = -a1 a2 + 4(e1+e2)/f^5``,
  ``q42 = 4(a1 e2 + a2 e1)/f^5``), which reproduces (19).
* :func:`strict_feedback_gains`: backstepping on such a chain with gains
  k_1..k_n. With ``zbar = L(t) y`` (``y = z - z_r``, L unit lower triangular),
  requiring ``zbar' = (S - diag k) zbar`` (S: +1 above, -1 below the diagonal)
  gives ``L_1 = e_1``, ``L_{i+1} = L_i' + L_i A_z + k_i L_i + L_{i-1}`` and the
  feedback row ``delta = -k_n L_n - L_{n-1} - L_n' - L_n A_z``, so that
  ``V = |zbar|^2 / 2`` has ``V' = -sum k_i zbar_i^2`` (the proof of
  Proposition 2, steps 1 to 4, for any n).

Two-robot part: the closed forms printed in the paper, (14), (19) and (22),
as independent checks of the generic route (:func:`paper_q`,
:func:`paper_tz_inverse`, :func:`paper_delta`), and the gains along a
reference (:class:`GainSchedule`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import sympy as sp

from ..base.errors import ComputationError, InputError
from ..model.parameters import Coefficients
from ..numerics import jets

__all__ = [
    "charpoly_jet",
    "TriangularForm",
    "triangular_form",
    "strict_feedback_gains",
    "lyapunov_rate",
    "GainSchedule",
    "gain_schedule",
    "plan_backstepping",
    "paper_q",
    "paper_tz_inverse",
    "paper_delta",
    "GainTable",
    "controller_system",
    "saturation_system",
]


# ---------------------------------------------------------------------------
# generic


def charpoly_jet(a_jet: np.ndarray) -> np.ndarray:
    """Jets of the coefficients p_0..p_{n-1} of det(sI - A(t)) = s^n + ... + p_0.

    Faddeev-LeVerrier with jet products.

    Parameters
    ----------
    a_jet : array_like, shape (K+1, N, n, n)
        Jet of A(t) at N times.

    Returns
    -------
    numpy.ndarray, shape (K+1, N, n)
        Entry ``[k, :, j]`` is the k-th time derivative of p_j (units of
        [1/s^(n-j)] per [s^k]).
    """
    a_jet = np.asarray(a_jet, float)
    n = a_jet.shape[-1]
    eye = np.eye(n)
    coef = np.zeros(a_jet.shape[:-1])  # (K+1, N, n): p_0..p_{n-1}
    am = np.zeros_like(a_jet)  # A M_{k-1}, with M_0 = 0
    c_prev = np.zeros(a_jet.shape[:-2])
    c_prev[0] = 1.0  # c_n = 1
    for k in range(1, n + 1):
        m = am + c_prev[..., None, None] * eye  # M_k = A M_{k-1} + c_{n-k+1} I (reused)
        am = jets.matmul(a_jet, m)
        c_k = -np.trace(am, axis1=-2, axis2=-1) / k
        coef[..., n - k] = c_k
        c_prev = c_k
    return coef


@dataclass(frozen=True)
class TriangularForm:
    """Result of :func:`triangular_form` at N times.

    Attributes
    ----------
    T, T_inv : ndarray, shape (N, n, n)
        ``z = T x`` and its inverse.
    T_inv_jet : ndarray, shape (K'+1, N, n, n)
        Jet of T^{-1} (its columns c_1..c_n).
    az_jet : ndarray, shape (K''+1, N, n, n)
        Jet of A_z in the strict-feedback form (21).
    """

    T: np.ndarray
    T_inv: np.ndarray
    T_inv_jet: np.ndarray
    az_jet: np.ndarray

    @property
    def q(self) -> np.ndarray:
        """First column q_11..q_n1 of A_z, shape (N, n)."""
        return self.az_jet[0, :, :, 0]


def triangular_form(a_jet: np.ndarray, b_jet: np.ndarray, last_row="charpoly",
                    *, cond_max: float = 1e14) -> TriangularForm:
    """Transform ``x' = A x + b u`` into the strict-feedback form (21).

    Parameters
    ----------
    a_jet : ndarray, shape (K+1, N, n, n)
        Jet of A(t); K >= 2n - 2 gives a jet of A_z of order >= n - 1, what
        :func:`strict_feedback_gains` needs.
    b_jet : ndarray, shape (K_b+1, N, n) or (K_b+1, N, n, 1)
        Jet of b(t). For a constant b pass order K+1 (zeros), which keeps one
        more order of A_z.
    last_row : "charpoly", "zero" or ndarray
        q_n2..q_nn: the negated frozen characteristic polynomial
        coefficients (the paper's choice), zeros, or a jet of shape
        (K+1, N, n-1).
    cond_max : float
        T^{-1} with a larger condition number is treated as singular.

    Returns
    -------
    TriangularForm
        T, T^{-1}, the jet of T^{-1} and the jet of A_z at the N times.

    Raises
    ------
    ComputationError
        If T^{-1} is singular at some time (the Silverman-Meadows matrix
        loses rank there).
    """
    a_jet = np.asarray(a_jet, float)
    b_jet = np.asarray(b_jet, float)
    if b_jet.ndim == a_jet.ndim:
        b_jet = b_jet[..., 0]
    n = a_jet.shape[-1]
    if isinstance(last_row, str):
        if last_row == "charpoly":
            p = charpoly_jet(a_jet)
            qn = -p[..., 1:]  # q_n,k = -p_{k-1}, k = 2..n
        elif last_row == "zero":
            qn = np.zeros(a_jet.shape[:-2] + (n - 1,))
        else:
            raise InputError("last_row", last_row, "must be 'charpoly', 'zero' or a jet")
    else:
        qn = np.asarray(last_row, float)
    cols = [None] * n
    cols[n - 1] = b_jet
    for k in range(n - 1, 0, -1):  # build c_{k} (0-based index k-1) from c_{k+1}
        ck = cols[k]
        acol = jets.matmul(a_jet, ck[..., None])[..., 0]
        kk = min(jets.order(acol), jets.order(ck) - 1, jets.order(qn))
        qb = jets.mul(qn[..., k - 1, None], b_jet)
        kk = min(kk, jets.order(qb))
        cols[k - 1] = acol[: kk + 1] - jets.derivative(ck)[: kk + 1] - qb[: kk + 1]
    k_t = min(jets.order(c) for c in cols)
    t_inv_jet = np.stack([c[: k_t + 1] for c in cols], axis=-1)
    finite = np.isfinite(t_inv_jet[0]).all(axis=(-2, -1))
    if not finite.all():  # np.linalg.cond would fail ("SVD did not converge")
        i = int(np.argmax(~finite))
        raise ComputationError(
            f"triangular transform not finite at sample {i}: T^-1 overflows double precision "
            "(coefficients or gap derivatives too large)")
    conds = np.linalg.cond(t_inv_jet[0])
    if not np.all(np.isfinite(conds) & (conds < cond_max)):
        i = int(np.argmax(~(np.isfinite(conds) & (conds < cond_max))))
        raise ComputationError(
            f"triangular transform singular at sample {i} (cond T^-1 = {conds[i]:.3g}): "
            "the system is not controllable there (det Gamma = 0)")
    t_jet = jets.inv(t_inv_jet)
    c1 = cols[0]
    r = jets.matmul(a_jet, c1[..., None])[..., 0]
    kq = min(jets.order(r), jets.order(c1) - 1)
    r = r[: kq + 1] - jets.derivative(c1)[: kq + 1]
    qcol = jets.matmul(t_jet[: kq + 1], r[..., None])[..., 0]
    az = np.zeros((kq + 1,) + a_jet.shape[1:])
    az[..., :, 0] = qcol
    for i in range(n - 1):
        az[0, :, i, i + 1] = 1.0
    az[..., n - 1, 1:] = qn[: kq + 1]
    return TriangularForm(t_jet[0], t_inv_jet[0], t_inv_jet, az)


def strict_feedback_gains(az_jet: np.ndarray, gains) -> tuple[np.ndarray, np.ndarray]:
    """Backstepping feedback row for a strict-feedback LTV chain.

    Parameters
    ----------
    az_jet : ndarray, shape (K+1, N, n, n)
        Jet of A_z (lower Hessenberg with unit superdiagonal), K >= n - 1.
    gains : sequence of n floats
        k_1..k_n > 0.

    Returns
    -------
    delta : ndarray, shape (N, n)
        ``u - u_r = delta . (z - z_r)`` (the delta_i of (22)).
    L : ndarray, shape (N, n, n)
        ``zbar = L (z - z_r)``, the backstepping error coordinates.
    """
    az_jet = np.asarray(az_jet, float)
    n = az_jet.shape[-1]
    gains = np.asarray(gains, float)
    if gains.shape != (n,):
        raise InputError("gains", gains.tolist(), f"must be {n} gains, one per state")
    if jets.order(az_jet) < n - 1:
        raise InputError("order(az_jet)", jets.order(az_jet), f"must be >= n - 1 = {n - 1}")
    rows = _l_rows(az_jet, gains)
    ln, lm = rows[n], rows[n - 1]
    lna = jets.matmul(ln[..., None, :], az_jet)[..., 0, :]
    delta = -gains[n - 1] * ln[0] - lm[0] - jets.derivative(ln)[0] - lna[0]
    L = np.stack([r[0] for r in rows[1:]], axis=-2)
    return delta, L


def lyapunov_rate(az_jet, gains, y) -> tuple[np.ndarray, np.ndarray]:
    """dV/dt and -sum k_i zbar_i^2 along the closed-loop error system at errors ``y``.

    Both sides of the identity of Proposition 2, so a test can compare them.

    Parameters
    ----------
    az_jet : array_like, shape (K+1, N, n, n)
        Jet of A_z of the strict-feedback form (21), K >= n - 1.
    gains : sequence of n floats
        k_1..k_n > 0 [1/s].
    y : array_like, shape (N, n)
        Error ``z - z_r`` at each of the N times.

    Returns
    -------
    vdot : numpy.ndarray, shape (N,)
        dV/dt of ``V = |zbar|^2 / 2`` under ``u - u_r = delta . y``.
    bound : numpy.ndarray, shape (N,)
        ``-sum_i k_i zbar_i^2``, equal to ``vdot``.
    """
    az_jet = np.asarray(az_jet, float)
    n = az_jet.shape[-1]
    delta, L = strict_feedback_gains(az_jet, gains)
    # L' from the same recursion one order lower: differentiate via jets of L
    ljet = _l_jet(az_jet, gains)
    y = np.asarray(y, float)
    v = np.einsum("ni,ni->n", delta, y)
    ydot = np.einsum("nij,nj->ni", az_jet[0], y)
    ydot[:, n - 1] += v
    zbar = np.einsum("nij,nj->ni", L, y)
    zbar_dot = np.einsum("nij,nj->ni", ljet[1], y) + np.einsum("nij,nj->ni", L, ydot)
    vdot = np.einsum("ni,ni->n", zbar, zbar_dot)
    return vdot, -np.einsum("i,ni->n", np.asarray(gains, float), zbar**2)


def _l_rows(az_jet, gains) -> list:
    """Jets of the rows L_0 = 0, L_1 = e_1, ..., L_n of the backstepping recursion."""
    n = az_jet.shape[-1]
    k = jets.order(az_jet)
    shape = az_jet.shape[1:-1]
    rows = [jets.constant(np.zeros(shape), k + 1),
            jets.constant(np.broadcast_to(np.eye(n)[0], shape), k + 1)]
    for i in range(1, n):  # L_{i+1} = L_i' + L_i A_z + k_i L_i + L_{i-1}
        li, lprev = rows[i], rows[i - 1]
        la = jets.matmul(li[..., None, :], az_jet)[..., 0, :]
        kk = min(jets.order(la), jets.order(li) - 1)
        rows.append(jets.derivative(li)[: kk + 1] + la[: kk + 1]
                    + gains[i - 1] * li[: kk + 1] + lprev[: kk + 1])
    return rows


def _l_jet(az_jet, gains):
    rows = _l_rows(az_jet, np.asarray(gains, float))[1:]
    kmin = min(jets.order(r) for r in rows)
    return np.stack([r[: kmin + 1] for r in rows], axis=-2)


# ---------------------------------------------------------------------------
# two robots


@dataclass(frozen=True)
class GainSchedule:
    """Backstepping feedback along a reference, on a time grid.

    ``u(t) = u_r(t) + K(t) (x - x_r(t))`` with ``K = delta^T T_z`` (eq. 23).

    Attributes
    ----------
    t : ndarray (N,)
        Times [s].
    x_ref : ndarray (N, 4)
        Reference state [m, m, m/s, m/s].
    u_ref : ndarray (N,)
        Reference input u_r [T/m].
    delta : ndarray (N, 4)
        delta_i(t) of (22).
    T_z : ndarray (N, 4, 4)
        Transformation (19) inverted.
    K : ndarray (N, 4)
        Feedback row in x coordinates [T/m per m, T/m per m/s].
    q : ndarray (N, 4)
        q_11..q_41 of (14).
    """

    t: np.ndarray
    x_ref: np.ndarray
    u_ref: np.ndarray
    delta: np.ndarray
    T_z: np.ndarray
    K: np.ndarray
    q: np.ndarray


def gain_schedule(reference, gains, t) -> GainSchedule:
    """Compute the backstepping feedback of Proposition 2 along ``reference`` at times ``t``.

    The law (23): ``u = u_r(t) + K(t) (x - x_r(t))`` with ``K = delta^T T_z``,
    delta from :func:`strict_feedback_gains` on the form (21) of
    :func:`triangular_form`.

    Parameters
    ----------
    reference : Reference
        A planned reference (its gap needs exact derivatives up to order 6).
    gains : sequence of 4 floats
        k_1..k_4 > 0 [1/s].
    t : array_like, shape (N,)
        Times [s].

    Returns
    -------
    GainSchedule
        u_r, x_r, delta, T_z, K and q along ``t``.

    Raises
    ------
    ComputationError
        If T_z is singular at some time (det Gamma = 0 there: C3 fails).
    """
    from ..ltv.linearization import input_matrix_jet, state_matrix_jet

    t = np.atleast_1d(np.asarray(t, float))
    c = reference.coefficients
    a_jet = state_matrix_jet(c, reference.gap.jet(t, 6))
    b_jet = input_matrix_jet(c, 7, t.size)
    form = triangular_form(a_jet, b_jet)
    delta, _ = strict_feedback_gains(form.az_jet, gains)
    K = np.einsum("ni,nij->nj", delta, form.T)
    return GainSchedule(t, reference.state(t), reference.input(t), delta, form.T, K, form.q)


# --- closed forms printed in the paper (independent checks) ----------------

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


def plan_backstepping(request):
    """The ``backstepping`` kind's loop plan: the gain schedule (23) along the reference.

    Parameters
    ----------
    request : lti_microbots.controllers.registry.PlanRequest
        Scenario (its ``[controller] gains``), the Lemma 1 reference, grid and
        sample time.

    Returns
    -------
    lti_microbots.controllers.plan.LoopPlan
        u_r, x_r and ``K = delta^T T_z`` on the grid.
    """
    from ..estimation.sensing import resolve_schedule
    from .plan import LoopPlan

    ctl = request.scenario.controller
    sched = gain_schedule(request.reference, ctl.gains, request.t)
    return LoopPlan(request.reference, request.t, sched.x_ref, sched.u_ref, sched.K,
                    request.sample_time, ctl.u_max, tuple(ctl.gains), "backstepping",
                    sensing=resolve_schedule(request.scenario, sample_time=request.sample_time,
                                             measure="full"))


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


def paper_tz_inverse(coefficients: Coefficients, f_jet) -> np.ndarray:
    """T_z^{-1}(t) of (19) as printed.

    Parameters
    ----------
    coefficients : Coefficients
        Coefficients of (6).
    f_jet : array_like, shape (>=2, N)
        f [m] and f' [m/s] at N times.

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


# --- python-control blocks -------------------------------------------------


class GainTable:
    """u_r, x_r and the feedback row K of (23) along a reference, for evaluation one time at a time.

    ``gain_schedule`` is exact but costs about a millisecond per call at a
    single time (jets, a 4 x 4 inverse, the reference's dense output); an
    ODE solver calls a continuous controller block tens of thousands of
    times. This table samples ``gain_schedule`` once on ``[0, duration]``,
    at the Chebyshev-Lobatto points of each piece of a partition, and
    evaluates the Chebyshev interpolant of the piece (a dot product of
    ``degree + 1`` coefficients, a few microseconds). A piece whose
    interpolant disagrees with ``gain_schedule`` at the midpoints between
    its nodes by more than ``rtol`` of a quantity's largest magnitude on
    the horizon is halved (fast transients get short pieces); outside the
    horizon, or where halving does not converge, the exact route is used.

    Parameters
    ----------
    reference : Reference
        The planned reference (its ``duration`` [s] is the table's span).
    gains : sequence of 4 floats
        k_1..k_4 > 0 [1/s].
    degree : int, optional
        Polynomial degree per piece (default 12).
    rtol : float, optional
        Accepted interpolation error, relative to each quantity's largest
        magnitude on the horizon (default 1e-11: the exact route itself
        carries rounding noise of about 2e-12 of that scale in K).

    Attributes
    ----------
    edges : numpy.ndarray
        The partition [s] (pieces without a polynomial are evaluated exactly).
    error : float
        The largest relative error found at the check points of the accepted pieces.
    """

    def __init__(self, reference, gains, *, degree: int = 12, rtol: float = 1e-11):
        import bisect

        self._bisect = bisect.bisect_right
        self.reference, self.gains = reference, tuple(float(k) for k in gains)
        self.duration = float(reference.duration)
        self.degree = int(degree)
        self._nodes = np.cos(np.pi * np.arange(degree + 1) / degree)[::-1]  # Lobatto, [-1, 1]
        self._to_coef = np.linalg.inv(np.polynomial.chebyshev.chebvander(self._nodes, degree))
        self._checks = np.cos(np.pi * (np.arange(degree) + 0.5) / degree)[::-1]
        self._at_checks = np.polynomial.chebyshev.chebvander(self._checks, degree)
        pieces = max(1, int(np.ceil(self.duration / 0.05)))
        pending = [(k * self.duration / pieces, (k + 1) * self.duration / pieces)
                   for k in range(pieces)]
        scale, done, self.error = None, {}, 0.0
        for _ in range(16):  # 16 halvings: pieces down to 0.05 s / 65536
            if not pending:
                break
            coef, err, scale = self._fit(pending, scale)
            ok = err <= rtol
            self.error = max([self.error] + err[ok].tolist())
            done.update((p, c) for p, c, good in zip(pending, coef, ok, strict=True) if good)
            pending = [half for (a, b), good in zip(pending, ok, strict=True) if not good
                       for half in ((a, 0.5 * (a + b)), (0.5 * (a + b), b))]
        for piece in pending:  # not resolved: exact there
            done[piece] = None
        order = sorted(done)
        self.edges = np.array([a for a, _ in order] + [order[-1][1]])
        self._left = [a for a, _ in order]
        self._width = [b - a for a, b in order]
        self._coef = [done[p] for p in order]

    def _exact(self, t) -> np.ndarray:
        sched = gain_schedule(self.reference, self.gains, np.asarray(t, float))
        return np.column_stack([sched.u_ref, sched.x_ref, sched.K])  # (N, 9)

    def _fit(self, pieces, scale):
        """Coefficients (P, degree + 1, 9) of the pieces, their errors (P,) and the scale (9,)."""
        a = np.array([p[0] for p in pieces])[:, None]
        w = np.array([p[1] - p[0] for p in pieces])[:, None]
        t_nodes = a + (self._nodes[None, :] + 1.0) * (w / 2)
        t_nodes[:, 0], t_nodes[:, -1] = a[:, 0], a[:, 0] + w[:, 0]
        n, m = self._nodes.size, self._checks.size
        both = self._exact(np.concatenate([t_nodes.ravel(),
                                           (a + (self._checks[None, :] + 1.0) * (w / 2)).ravel()]))
        values = both[: len(pieces) * n].reshape(len(pieces), n, 9)
        want = both[len(pieces) * n:].reshape(len(pieces), m, 9)
        if scale is None:
            scale = np.max(np.abs(values), axis=(0, 1))
            scale = np.where(scale > 0, scale, 1.0)
        coef = self._to_coef @ values
        err = np.max(np.abs(self._at_checks @ coef - want) / scale, axis=(1, 2))
        return coef, np.where(np.isfinite(err), err, np.inf), scale

    def __call__(self, t: float) -> np.ndarray:
        """``[u_r, x_r (4), K (4)]`` at time ``t`` [s] (T/m, m, m, m/s, m/s, T/m per unit)."""
        t = float(t)
        if not 0.0 <= t <= self.duration:
            return self._exact(np.array([t]))[0]
        j = min(self._bisect(self._left, t) - 1, len(self._left) - 1)
        coef = self._coef[j]
        if coef is None:
            return self._exact(np.array([t]))[0]
        x = 2.0 * (t - self._left[j]) / self._width[j] - 1.0
        x2, b0, b1 = 2.0 * x, 1.0, x
        cheb = [b0, b1]
        for _ in range(self.degree - 1):
            b0, b1 = b1, x2 * b1 - b0
            cheb.append(b1)
        return np.array(cheb) @ coef


def controller_system(reference, gains, *, name: str = "controller",
                      inputs=("p1", "p2", "v1", "v2"), output: str = "u_cmd"):
    """The control law (23), ``u = u_r(t) + sum_i delta_i(t) (z_i - z_ri)``, as a block.

    A static python-control block: inputs the measured state (named
    ``p1 p2 v1 v2`` by default), output the commanded gradient ``u_cmd``
    [T/m]. u_r, x_r and the gain row are sampled once on the reference's
    horizon and interpolated (:class:`GainTable`, checked against the exact
    route to 1e-12 of each quantity's scale), so a call costs a few
    microseconds; outside the horizon the gains are evaluated exactly.

    Parameters
    ----------
    reference : Reference
        The planned reference the controller tracks.
    gains : sequence of 4 floats
        k_1..k_4 > 0 [1/s].
    name : str, optional
        Block name.
    inputs : sequence of 4 str, optional
        Names of the measured-state inputs [m, m, m/s, m/s].
    output : str, optional
        Name of the output, the commanded gradient [T/m].

    Returns
    -------
    control.NonlinearIOSystem
        A static block (no states).
    """
    import control

    table = GainTable(reference, gains)

    def outfcn(t, x, u, params):
        u0, x1, x2, x3, x4, k1, k2, k3, k4 = table(t).tolist()  # plain floats from here
        p1, p2, v1, v2 = u.tolist() if isinstance(u, np.ndarray) else (float(v) for v in u)
        return np.array([u0 + (k1 * (p1 - x1) + k2 * (p2 - x2) + k3 * (v1 - x3)
                               + k4 * (v2 - x4))])

    return control.NonlinearIOSystem(None, outfcn, inputs=list(inputs), outputs=[output],
                                     name=name)


def saturation_system(u_max: float | None, *, name: str = "saturation",
                      input: str = "u_cmd", output: str = "u"):
    """The actuator limit of Section VI as a static block.

    For a scalar input the time scaling ``u_a = u / max(1, |u| / u_max)`` is
    the clip to ``[-u_max, u_max]``; ``u_max = None`` gives a pass-through.

    Parameters
    ----------
    u_max : float or None
        Actuator limit [T/m], > 0; None for no limit.
    name : str, optional
        Block name.
    input : str, optional
        Name of the input, the commanded gradient [T/m].
    output : str, optional
        Name of the output, the applied gradient [T/m].

    Returns
    -------
    control.NonlinearIOSystem
        A static block (no states).
    """
    import control

    def outfcn(t, x, u, params):
        u = float(u[0])  # one input: plain floats (called per solver step)
        if u_max is None:
            return np.array([u])
        return np.array([u / max(1.0, abs(u) / u_max)])

    return control.NonlinearIOSystem(None, outfcn, inputs=[input], outputs=[output], name=name)
