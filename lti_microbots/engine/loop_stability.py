"""Stability of the sampled-data loop linearized along its reference.

:func:`closed_loop_matrices` writes the loop of a :class:`~lti_microbots.engine.loop_plan.LoopPlan`
(plant discretization, feedback, integral action, the lqg filter) as one
matrix per period; :func:`sampled_loop_exponents` gives the Lyapunov
exponents of their product (:class:`LoopExponents`). A positive largest
exponent means the sampled loop is unstable at this controller period, even
where the continuous loop is stable.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..controllers.plan import KalmanPlan
from ..controllers.schedule import reference_model
from ..ltv.linearization import input_matrix_jet, state_matrix_jet
from ..numerics.expm import expm_batch
from .loop_plan import LoopPlan

__all__ = ["closed_loop_matrices", "LoopExponents", "sampled_loop_exponents",
           "estimator_loop_exponents"]


def closed_loop_matrices(plan: LoopPlan, Phi: np.ndarray, Gamma: np.ndarray) -> np.ndarray:
    """Per-period matrices of the loop of ``plan`` linearized along its reference.

    ``Phi`` (N, 4, 4), ``Gamma`` (N, 4, 1): the plant's discretization. The
    state is the error ``d = x - x_r`` (4), then the integral ``xi`` (1) with
    integral action, then for ``lqg`` the filter's prior error ``e = x_hat^- - x_r``
    (4): ``e+ = e + L H (d - e)``, ``u - u_r = K e+ + K_i xi``,
    ``d' = Phi d + Gamma (u - u_r)``, ``e' = Phi e+ + Gamma (u - u_r)``, ``xi' = xi
    + Ts c^T e+``. Without a filter ``e+ = d``.

    Parameters
    ----------
    plan : LoopPlan
        The loop (gains, integral action, Kalman gains for lqg).
    Phi : numpy.ndarray (N, 4, 4)
        The plant's transition over each period.
    Gamma : numpy.ndarray (N, 4, 1)
        Its response to the held input [per T/m].

    Returns
    -------
    numpy.ndarray (N, nx, nx)
        The loop's per-period matrices, nx = 4 (+1 with integral action,
        +4 for lqg).
    """
    N = Phi.shape[0]
    n = plan.x_ref.shape[1]
    K = plan.K[:N]
    integral = plan.K_int is not None
    lqg = isinstance(plan.estimator, (KalmanPlan, _FilterGains))  # adaptive: its tvlqr loop
    nx = n + int(integral) + (n if lqg else 0)
    M = np.zeros((N, nx, nx))
    eye = np.eye(n)
    if lqg:
        LH = plan.estimator.L[:N] @ plan.estimator.H
        post_d, post_e = LH, eye - LH  # e+ = post_d d + post_e e
    else:
        post_d, post_e = np.broadcast_to(eye, (N, n, n)), None
    G = Gamma.reshape(N, n, 1)
    GK = G @ K[:, None, :]  # (N, n, n)
    M[:, :n, :n] = Phi + GK @ post_d
    if integral:
        Ki = plan.K_int[:N]
        c = plan.int_row
        M[:, :n, n] = G[:, :, 0] * Ki[:, None]
        M[:, n, n] = 1.0
        M[:, n, :n] = plan.sample_time * (c @ post_d)
    if lqg:
        j = n + int(integral)
        M[:, :n, j:] = GK @ post_e
        M[:, j:, :n] = (Phi + GK) @ post_d
        M[:, j:, j:] = (Phi + GK) @ post_e
        if integral:
            M[:, j:, n] = G[:, :, 0] * Ki[:, None]
            M[:, n, j:] = plan.sample_time * (c @ post_e)
    return M


@dataclass(frozen=True)
class _FilterGains:
    """The gains an EKF used, ``L`` (M, n, p) and ``H`` (p, n), in the place of the lqg
    schedule (:func:`estimator_loop_exponents`)."""

    L: np.ndarray
    H: np.ndarray


@dataclass(frozen=True)
class LoopExponents:
    """Lyapunov exponents of the linearized sampled-data loop (:func:`sampled_loop_exponents`).

    Attributes
    ----------
    exponents : tuple of float
        Over the whole horizon, descending [1/s].
    sample_time : float
        Ts [s].
    t : tuple of float or None
        Window starts [s] (with ``window``).
    largest : tuple of float or None
        Largest exponent per window [1/s] (with ``window``).
    """

    exponents: tuple[float, ...]
    sample_time: float
    t: tuple[float, ...] | None = None
    largest: tuple[float, ...] | None = None

    @property
    def largest_exponent(self) -> float:
        """The largest exponent over the whole horizon [1/s] (> 0: unstable at this Ts)."""
        return self.exponents[0]


def sampled_loop_exponents(plan: LoopPlan, *, window: float | None = None,
                           exact: bool | None = None) -> LoopExponents:
    """Lyapunov exponents [1/s] of the linearized sampled-data loop along the reference.

    Per sample, the error of the loop linearized along the reference (no
    saturation, no noise) obeys ``z_{k+1} = M_k z_k`` (:func:`closed_loop_matrices`:
    ``M_k = Phi_k + Gamma_k K_k`` for full-state feedback without integral
    action). ``exact`` (default: True for ``tvlqr``/``lqg``, False for
    backstepping, the committed reports' choice) takes ``Phi_k, Gamma_k`` from
    the exact discretization of (8) over each period; otherwise A is frozen at
    t_k (``Phi_k = e^{A(t_k) Ts}``). The exponents are the growth rates of the
    product (QR re-orthonormalised every few samples). A positive largest
    exponent means the sampled loop is unstable at this controller period.

    Parameters
    ----------
    plan : LoopPlan
        The loop (reference, gains, Ts; the Kalman schedule for lqg).
    window : float, optional
        Window length [s] of the per-window largest exponent.
    exact : bool, optional
        Exact discretization of (8) over each period (default: when the plan
        carries the discretization it was designed on, ``plan.model``: tvlqr,
        lqg, adaptive; otherwise A frozen at each sample, as the continuous
        design of backstepping assumes).

    Returns
    -------
    LoopExponents
        The exponents (descending) over the whole horizon and, with
        ``window``, the window starts and the largest exponent per window.
    """
    ref = plan.reference
    c = ref.coefficients
    t = plan.t[:-1]
    exact = plan.model is not None if exact is None else exact
    if exact:  # the discretization the plan was designed on (tvlqr, lqg, adaptive)
        sampled = plan.model if plan.model is not None else reference_model(ref, plan.t)
        Phi, Gam = sampled.Phi, sampled.Gamma
    else:
        a = state_matrix_jet(c, ref.gap.jet(t, 0))[0]
        b = input_matrix_jet(c, 0, t.size)[0]
        aug = np.zeros((t.size, 5, 5))
        aug[:, :4, :4] = a * plan.sample_time
        aug[:, :4, 4:] = b * plan.sample_time
        ex = expm_batch(aug)
        Phi, Gam = ex[:, :4, :4], ex[:, :4, 4:]
    step = closed_loop_matrices(plan, Phi, Gam)
    m = None if window is None else max(1, int(round(window / plan.sample_time)))
    logs = _block_logs(step, _BLOCK if m is None else _block_dividing(m))
    span = t.size * plan.sample_time
    exponents = tuple(sorted((logs.sum(axis=0) / span).tolist(), reverse=True))
    if window is None:
        return LoopExponents(exponents, plan.sample_time)
    starts = np.arange(0, t.size - m + 1, m)
    return LoopExponents(exponents, plan.sample_time, tuple(t[starts].tolist()),
                         tuple(float(np.max(logs[s:s + m].sum(axis=0)) / (m * plan.sample_time))
                               for s in starts))


def estimator_loop_exponents(plan: LoopPlan, P_post, H, R, *,
                             exact: bool | None = None) -> LoopExponents:
    """Lyapunov exponents [1/s] of the loop that ran with an EKF: controller AND filter.

    The EKF's gain at each update is recovered from its recorded posterior
    covariance, ``L_k = P_k H^T R^-1`` (exact for the optimal gain, whatever
    the form of the covariance update), and put in the place of the lqg
    Kalman schedule of :func:`closed_loop_matrices`: the loop is linearized
    along the reference with the gains the filter actually used (its own
    linearization along the estimate). Only the four plant states enter; an
    estimated blood velocity (a fifth filter state) is left out. Over the
    samples the filter reached (all of them unless it diverged).

    Parameters
    ----------
    plan : LoopPlan
        The loop without its filter (backstepping or tvlqr gains).
    P_post : array_like (M, n, n)
        The EKF's posterior covariances at samples 0..M-1 (n = 4 or 5) [SI].
    H : array_like (p, n)
        Its measurement matrix.
    R : array_like (p, p)
        Its measurement noise covariance [SI].
    exact : bool, optional
        As in :func:`sampled_loop_exponents`.

    Returns
    -------
    LoopExponents
        The exponents of the 8 (+1 with integral action) -dimensional loop.
    """
    P = np.asarray(P_post, float)
    H = np.atleast_2d(np.asarray(H, float))
    m = min(P.shape[0], plan.t.size - 1)
    if m < 1:
        raise ValueError("no filter update recorded")
    L = P[:m] @ H.T @ np.linalg.inv(np.atleast_2d(R))  # (m, n, p)
    n = plan.x_ref.shape[1]
    est = _FilterGains(L[:, :n, :], H[:, :n])
    return sampled_loop_exponents(replace(plan, t=plan.t[: m + 1], estimator=est), exact=exact)


#: Samples multiplied together between two QR re-orthonormalisations (a product of a few
#: sampled-loop steps, each close to the identity, cannot overflow or lose the small
#: directions).
_BLOCK = 8


def _block_dividing(m: int) -> int:
    """The largest block of 8, 4, 2, 1 samples that tiles a window of ``m`` samples."""
    return next(b for b in (_BLOCK, 4, 2, 1) if m % b == 0)


def _block_logs(step: np.ndarray, block: int) -> np.ndarray:
    """log |diag R| of the QR iteration on products of ``block`` steps, at each block's start.

    ``logs[k0]`` (k0 a multiple of ``block``) holds the growth over samples
    ``k0 .. k0 + block - 1``; the other rows are zero, so sums over windows
    aligned with the blocks are the windows' growth. The products of each
    block are formed for all blocks at once; only the QR iteration is
    sequential.
    """
    n, dim = step.shape[0], step.shape[-1]
    logs = np.zeros((n, dim))
    full = n - n % block
    blocks = step[:full].reshape(full // block, block, dim, dim)
    prod = blocks[:, 0]
    for j in range(1, block):
        prod = blocks[:, j] @ prod
    tail = step[full:]
    q = np.eye(dim)
    tiny = np.finfo(float).tiny
    for b in range(prod.shape[0] + (1 if tail.shape[0] else 0)):
        if b < prod.shape[0]:
            m = prod[b] @ q
        else:  # the last samples, fewer than a block
            m = q
            for s in tail:
                m = s @ m
        q, r = np.linalg.qr(m)
        d = np.abs(np.diag(r))
        logs[b * block] = np.log(np.where(d > 0, d, tiny))
    return logs
