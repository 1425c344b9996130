"""Triangular form (Lemma 2) and backstepping gains (Proposition 2), for any order n.

For a single-input LTV system ``x' = A(t) x + b(t) u`` of any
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

The two-robot controller built on these is :mod:`lti_microbots.controllers.backstepping`
(where these names import from too).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..base.errors import ComputationError, InputError
from ..numerics import jets

__all__ = [
    "charpoly_jet",
    "TriangularForm",
    "triangular_form",
    "strict_feedback_gains",
    "lyapunov_rate",
]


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
