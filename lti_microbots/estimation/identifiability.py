"""Identifiability of the uncertain coefficients and vf along a reference.

The augmented system of :mod:`lti_microbots.estimation.augmented` (state and constant
parameters theta) linearized along the reference ``(x_r, u)`` at the nominal
parameters (theta = 0) and discretized at Ts gives ``z_k+1 = Phi_k z_k + w_k``,
``y_k = H z_k + v_k``. Two figures follow:

* **observability** at a point: the rank and singular values of the
  observability matrix ``[H; H A; ...; H A^(n-1)]`` of the frozen augmented
  pair (:func:`point_observability`); along the reference, the information
  the measurements carry about theta;
* **Fisher information / identification speed**: the covariance recursion
  of the Kalman filter along the reference from the adaptive prior. With the
  process noise ``Q = 0`` its parameter block is the Cramer-Rao bound (the
  inverse of prior information plus Fisher information); with the filter's
  ``Q`` it is what the filter itself reaches. The marginal Fisher
  information of the parameters over the horizon is
  ``inv(P_theta(T)) - inv(P_theta(0))`` (Q = 0; exact because the prior is
  block diagonal); its singular values, scaled by the prior std, say how
  many directions the maneuver resolves (a value above 1: the data say more
  than the prior).

A parameter is **identified** when its posterior std at the end of the
horizon (with the filter's Q) is at most :data:`RESOLVED_FRACTION` of its
prior std; its **time to 1 %** is the first time after which that std stays
at or below 0.01 (a 1 % relative error, log units) or, for vf, below
:data:`VF_TARGET`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "RESOLVED_FRACTION",
    "TARGET_STD",
    "VF_TARGET",
    "Identifiability",
    "point_observability",
    "reference_transitions",
    "covariance_along",
    "identifiability",
]

#: A parameter is identified when its final std is at most this fraction of its prior std.
RESOLVED_FRACTION = 0.5
#: Identification target of a coefficient: a std of 1 % (0.01 in log units).
TARGET_STD = 0.01
#: Identification target of vf [m/s]: 1 % of 5 mm/s.
VF_TARGET = 5e-5


@dataclass(frozen=True, eq=False)
class Identifiability:
    """What a maneuver identifies (see the module docstring).

    Attributes
    ----------
    names : tuple of str
        The uncertain parameters, in the order of the arrays.
    t : ndarray (N,)
        Sample times [s].
    prior_std : ndarray (m,)
        Prior std of theta (log units; mm/s for vf).
    std : ndarray (N, m)
        Posterior std along the reference with the filter's Q.
    crlb_std : ndarray (N, m)
        Cramer-Rao bound (Q = 0).
    fisher_singular_values : ndarray (m,)
        Singular values of ``D I D`` (I the marginal Fisher information of theta
        over the horizon, D the prior std), descending.
    fisher_rank : int
        Numerical rank of that matrix (singular values above 1e-9 of the largest).
    identifiable : ndarray of bool (m,)
        Whether each parameter is identifiable along the reference (its bound reaches the target).
    time_to_target : tuple of (float or None)
        Time [s] to a 1 % std (vf: :data:`VF_TARGET`), None if never.
    warnings : tuple of str
        One sentence per parameter the maneuver does not identify.
    """

    names: tuple
    t: np.ndarray
    prior_std: np.ndarray
    std: np.ndarray
    crlb_std: np.ndarray
    fisher_singular_values: np.ndarray
    fisher_rank: int
    identifiable: np.ndarray
    time_to_target: tuple
    warnings: tuple

    def summary(self) -> dict:
        """JSON-safe summary (per parameter: prior and final std, time to target)."""
        return {"parameters": [
            {"name": n, "prior_std": float(p), "final_std": float(s), "final_crlb": float(c),
             "identifiable": bool(i), "time_to_target": tt}
            for n, p, s, c, i, tt in zip(self.names, self.prior_std, self.std[-1],
                                         self.crlb_std[-1], self.identifiable,
                                         self.time_to_target, strict=True)],
            "fisher_singular_values": [float(v) for v in self.fisher_singular_values],
            "fisher_rank": int(self.fisher_rank), "units": "log deviation; vf in mm/s"}


def point_observability(design, x, u, *, tol: float = 1e-9):
    """Rank and singular values of the frozen augmented pair at a state and input.

    The observability matrix ``[H; H A; ...; H A^(n-1)]`` of ``A`` the Jacobian of
    the augmented dynamics at ``(x, theta = 0)``; columns scaled by the prior
    std (units) and rows by their norms before the SVD.

    Parameters
    ----------
    design : lti_microbots.estimation.augmented.AugmentedDesign
        The augmented model (its ``P_prior`` gives the column scales).
    x : array_like (4,)
        State ``[p1, p2, v1, v2]`` [m, m, m/s, m/s].
    u : float
        Field gradient [T/m].
    tol : float, optional
        Singular values above ``tol`` times the largest count in the rank
        (default 1e-9).

    Returns
    -------
    rank : int
        Numerical rank of the scaled observability matrix (full: ``design.n``).
    sv : ndarray
        Its singular values, descending (dimensionless).
    """
    from .augmented import augmented_rhs_jacobian

    z = np.concatenate([np.asarray(x, float), np.zeros(design.m)])[None]
    _, J = augmented_rhs_jacobian(z, np.array([float(u)]), design)
    A = J[0] * np.sqrt(np.diag(design.P_prior))[None, :] / np.sqrt(np.diag(design.P_prior))[:, None]
    H = design.H_aug * np.sqrt(np.diag(design.P_prior))[None, :]
    rows, blk = [], H
    for _ in range(design.n):
        rows.append(blk)
        blk = blk @ A
    obs = np.vstack(rows)
    norms = np.linalg.norm(obs, axis=1)
    obs = obs[norms > 0] / norms[norms > 0, None]
    sv = np.linalg.svd(obs, compute_uv=False)
    return int(np.sum(sv > tol * sv[0])), sv


def reference_transitions(design, x_ref, u_ref):
    """Transitions and process noise of the augmented model along the reference, theta = 0.

    Parameters
    ----------
    design : lti_microbots.estimation.augmented.AugmentedDesign
        The augmented model (``sample_time`` [s] is the period).
    x_ref : array_like (N, 4)
        Reference states on the grid [m, m, m/s, m/s].
    u_ref : array_like (N,)
        Reference (held) inputs on the grid [T/m].

    Returns
    -------
    Phi : ndarray (N-1, n, n)
        Transition matrices over each period.
    Q : ndarray (N-1, n, n)
        Discretized process-noise covariances [SI^2].
    """
    from .augmented import augmented_step

    x_ref = np.asarray(x_ref, float)
    z = np.hstack([x_ref[:-1], np.zeros((x_ref.shape[0] - 1, design.m))])
    _, Phi, Q = augmented_step(z, np.asarray(u_ref, float)[:-1], design)
    return Phi, Q


def covariance_along(design, Phi, Q):
    """Posterior covariances of the Kalman filter along given transitions.

    Starts from ``design.P_prior``; at every sample the measurement update with
    ``design.H_aug`` and ``design.Rm``, then the prediction ``Phi P Phi^T + Q``.

    Parameters
    ----------
    design : lti_microbots.estimation.augmented.AugmentedDesign
        Prior, measurement matrix and noise.
    Phi : array_like (N-1, n, n)
        Transition matrices (:func:`reference_transitions`).
    Q : array_like (N-1, n, n)
        Process-noise covariances [SI^2] (zeros: the Cramer-Rao bound).

    Returns
    -------
    ndarray (N, n, n)
        Posterior covariance after each sample's update [SI^2, theta units^2].
    """
    H = design.H_aug
    Rm = np.atleast_2d(design.Rm)
    n = design.n
    P = design.P_prior.copy()
    out = np.empty((Phi.shape[0] + 1, n, n))
    eye = np.eye(n)
    for k in range(Phi.shape[0] + 1):
        S = H @ P @ H.T + Rm
        K = P @ H.T @ np.linalg.inv(S)
        IKH = eye - K @ H
        P = IKH @ P @ IKH.T + K @ Rm @ K.T
        P = 0.5 * (P + P.T)
        out[k] = P
        if k < Phi.shape[0]:
            P = Phi[k] @ P @ Phi[k].T + Q[k]
    return out


def _time_to(t, sd, target):
    bad = np.flatnonzero(~(sd <= target))
    if bad.size == 0:
        return float(t[0])
    if bad[-1] == t.size - 1:
        return None
    return float(t[bad[-1] + 1])


def identifiability(design, t, x_ref, u_ref) -> Identifiability:
    """Identifiability of ``design.names`` along the reference sampled at ``t``.

    See the module docstring for the figures and the criteria.

    Parameters
    ----------
    design : lti_microbots.estimation.augmented.AugmentedDesign
        The augmented model and its prior.
    t : array_like (N,)
        Sample times [s].
    x_ref : array_like (N, 4)
        Reference states [m, m, m/s, m/s].
    u_ref : array_like (N,)
        Reference inputs [T/m].

    Returns
    -------
    Identifiability
        Posterior std and Cramer-Rao bound along the reference, Fisher
        singular values, verdicts per parameter and warnings.
    """
    from .augmented import VF_UNIT

    t = np.asarray(t, float)
    Phi, Q = reference_transitions(design, x_ref, u_ref)
    P = covariance_along(design, Phi, Q)
    P0 = covariance_along(design, Phi, np.zeros_like(Q))
    m = design.m
    sd = np.sqrt(np.maximum(np.einsum("kii->ki", P)[:, 4:], 0.0))
    crlb = np.sqrt(np.maximum(np.einsum("kii->ki", P0)[:, 4:], 0.0))
    prior_cov = design.P_prior[4:, 4:]
    prior = np.sqrt(np.diag(prior_cov))
    info = np.linalg.inv(P0[-1][4:, 4:]) - np.linalg.inv(prior_cov)
    info = 0.5 * (info + info.T)
    sv = np.linalg.svd(prior[:, None] * info * prior[None, :], compute_uv=False)
    rank = int(np.sum(sv > 1e-9 * sv[0])) if sv[0] > 0 else 0
    ident = sd[-1] <= RESOLVED_FRACTION * prior
    targets = [VF_TARGET / VF_UNIT if n == "vf" else 0.01 for n in design.names]
    tt = tuple(_time_to(t, sd[:, j], targets[j]) for j in range(m))
    warnings = []
    missing = [n for n, ok in zip(design.names, ident, strict=True) if not ok]
    if missing:
        warnings.append(
            "the augmented filter does not identify " + ", ".join(missing) + " along the "
            f"reference (final std above {RESOLVED_FRACTION:g} x the prior std): the maneuver "
            f"does not excite them (Fisher information rank {rank} of {m}); their estimates stay "
            "near the prior")
    return Identifiability(tuple(design.names), t, prior, sd, crlb, sv, rank, ident, tt,
                           tuple(warnings))
