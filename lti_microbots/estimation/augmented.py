"""The augmented model of the adaptive filter: state and constant parameters.

The augmented state is ``z = [p1, p2, v1, v2, theta]``, ``theta`` the
uncertain coefficients as **log deviations** from the nominal model and the
blood velocity in mm/s::

    a_i = a_i,nom exp(theta_a,i),  alpha_i = alpha_i,nom exp(theta_alpha,i),
    e_i = e_i,nom exp(theta_e,i),   vf = VF_UNIT theta_vf

The state obeys the model (6) with these coefficients; the parameters are
constant. This module holds the model only (names, design, right-hand side,
Jacobian and one period of the exponential-Euler prediction): the filters
and the adaptive controller are in :mod:`lti_microbots.controllers.adaptive`, the
identifiability study in :mod:`lti_microbots.estimation.identifiability`; both import
it (a core module with no dependence on either).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..base.errors import InputError

__all__ = [
    "PARAMETER_NAMES",
    "VF_UNIT",
    "THETA_BOUND",
    "VF_BOUND",
    "check_parameters",
    "AugmentedDesign",
    "coefficients_of",
    "augmented_rhs_jacobian",
    "augmented_step",
]

#: The parameters the filter can estimate, in the order of theta.
PARAMETER_NAMES = ("a1", "a2", "alpha1", "alpha2", "e1", "e2", "vf")
#: theta_vf is the blood velocity in this unit [m/s] (mm/s: well scaled next to log deviations).
VF_UNIT = 1e-3
#: |log deviation| above which an estimate has diverged (a factor e^2 ~ 7.4 off).
THETA_BOUND = 2.0
#: |vf| [m/s] above which the blood-velocity estimate has diverged.
VF_BOUND = 1.0

_SIGN = (-1.0, 1.0)  # robot 1 is pushed back by the dipole force, robot 2 forward


def check_parameters(names, key: str = "controller.adapt") -> tuple:
    """Validate a list of parameter names (a subset of :data:`PARAMETER_NAMES`).

    Parameters
    ----------
    names : sequence of str
        The names to estimate, e.g. ``["a1", "vf"]``.
    key : str, optional
        Name of the entry in error messages (default ``"controller.adapt"``).

    Returns
    -------
    tuple of str
        The names in the order of :data:`PARAMETER_NAMES` (the order of theta).

    Raises
    ------
    InputError
        ``names`` is not a list or tuple (a string, a number, a boolean, a
        table), holds a non-string, an unknown or repeated name, or is empty.

    Examples
    --------
    >>> from lti_microbots.estimation.augmented import check_parameters
    >>> check_parameters(["vf", "a1"])
    ('a1', 'vf')
    """
    if not isinstance(names, (list, tuple)) or not all(isinstance(n, str) for n in names):
        raise InputError(key, names, f"must be a list of names among {', '.join(PARAMETER_NAMES)}")
    names = list(names)
    bad = [n for n in names if n not in PARAMETER_NAMES]
    if bad or len(set(names)) != len(names) or not names:
        raise InputError(key, list(names), "must be a non-empty list of distinct names among "
                         f"{', '.join(PARAMETER_NAMES)}")
    return tuple(n for n in PARAMETER_NAMES if n in names)


@dataclass(frozen=True, eq=False)
class AugmentedDesign:
    """Everything the augmented filter needs (arrays only, picklable).

    Attributes
    ----------
    names : tuple of str
        The estimated parameters (order of theta), a subset of :data:`PARAMETER_NAMES`.
    a, alpha, e : ndarray (2,)
        Nominal coefficients [1/s, m/s^2 per T/m, m^5/s^2].
    H : ndarray (p, 4)
        Measurement matrix of the state.
    Rm : ndarray (p, p)
        Measurement noise covariance [SI^2].
    accel_std : ndarray (2,)
        Unmodelled acceleration std per robot [m/s^2].
    walk : ndarray (m,)
        Random-walk std of theta per sqrt(s).
    x_prior : ndarray (4,)
        Prior mean of the state [m, m, m/s, m/s].
    P_prior : ndarray (4 + m, 4 + m)
        Prior covariance of z.
    sample_time : float
        Ts [s].
    substeps : int
        Exponential-Euler steps per period.
    """

    names: tuple
    a: np.ndarray
    alpha: np.ndarray
    e: np.ndarray
    H: np.ndarray
    Rm: np.ndarray
    accel_std: np.ndarray
    walk: np.ndarray
    x_prior: np.ndarray
    P_prior: np.ndarray
    sample_time: float
    substeps: int = 1

    @property
    def m(self) -> int:
        """Number of estimated parameters."""
        return len(self.names)

    @property
    def n(self) -> int:
        """Augmented state dimension 4 + m."""
        return 4 + self.m

    @property
    def prior_mean(self) -> np.ndarray:
        """Prior mean of z (the parameters at nominal, vf = 0)."""
        return np.concatenate([self.x_prior, np.zeros(self.m)])

    @property
    def bounds(self) -> np.ndarray:
        """Divergence bounds of |theta| (m,): THETA_BOUND, or VF_BOUND in theta units."""
        return np.array([VF_BOUND / VF_UNIT if n == "vf" else THETA_BOUND for n in self.names])

    @property
    def H_aug(self) -> np.ndarray:
        """Measurement matrix of z (p, n)."""
        return np.hstack([self.H, np.zeros((self.H.shape[0], self.m))])


def coefficients_of(theta, design: AugmentedDesign):
    """The model coefficients of parameter estimates ``theta``.

    Parameters
    ----------
    theta : array_like (R, m) or (m,)
        Parameter estimates, one row per run, in the order of ``design.names``
        (log deviations; theta_vf in units of :data:`VF_UNIT`).
    design : AugmentedDesign
        Nominal coefficients and the estimated names.

    Returns
    -------
    a : ndarray (R, 2)
        Drag rates [1/s].
    alpha : ndarray (R, 2)
        Input gains [m/s^2 per T/m].
    e : ndarray (R, 2)
        Interaction coefficients [m^5/s^2].
    vf : ndarray (R,)
        Blood velocity [m/s] (0 when vf is not estimated).
    """
    theta = np.atleast_2d(np.asarray(theta, float))
    R = theta.shape[0]
    out = [np.tile(np.asarray(v, float), (R, 1)) for v in (design.a, design.alpha, design.e)]
    vf = np.zeros(R)
    for j, name in enumerate(design.names):
        if name == "vf":
            vf = VF_UNIT * theta[:, j]
            continue
        which = {"a": 0, "alpha": 1, "e": 2}[name[:-1]]
        i = int(name[-1]) - 1
        out[which][:, i] = out[which][:, i] * np.exp(theta[:, j])
    return out[0], out[1], out[2], vf


def augmented_rhs_jacobian(z, u, design: AugmentedDesign):
    """Right-hand side and Jacobian of the augmented dynamics.

    Rows 0-1: ``p_i' = v_i``; rows 2-3: the model (6) with ``vf``; the
    parameter rows are zero (constant parameters).

    Parameters
    ----------
    z : array_like (R, n)
        Augmented states ``[p1, p2, v1, v2, theta]`` [m, m, m/s, m/s, theta units].
    u : float or array_like (R,)
        Field gradient held over the period [T/m].
    design : AugmentedDesign
        Nominal coefficients and the estimated names.

    Returns
    -------
    f : ndarray (R, n)
        Time derivative of ``z`` [SI per s].
    J : ndarray (R, n, n)
        Its Jacobian with respect to ``z``.
    """
    z = np.asarray(z, float)
    R, n = z.shape
    u = np.broadcast_to(np.asarray(u, float), (R,))
    a, al, e, vf = coefficients_of(z[:, 4:], design)
    gap = z[:, 0] - z[:, 1]
    g = gap ** -4.0
    dg = -4.0 * gap ** -5.0
    f = np.zeros((R, n))
    J = np.zeros((R, n, n))
    f[:, 0], f[:, 1] = z[:, 2], z[:, 3]
    J[:, 0, 2] = J[:, 1, 3] = 1.0
    for i in range(2):
        row, v = 2 + i, z[:, 2 + i]
        s = _SIGN[i]
        f[:, row] = -a[:, i] * (v - vf) + s * e[:, i] * g + al[:, i] * u
        J[:, row, 0] = s * e[:, i] * dg
        J[:, row, 1] = -s * e[:, i] * dg
        J[:, row, row] = -a[:, i]
        for j, name in enumerate(design.names):
            col = 4 + j
            if name == "vf":
                J[:, row, col] = a[:, i] * VF_UNIT
            elif name == f"a{i + 1}":
                J[:, row, col] = -a[:, i] * (v - vf)
            elif name == f"alpha{i + 1}":
                J[:, row, col] = al[:, i] * u
            elif name == f"e{i + 1}":
                J[:, row, col] = s * e[:, i] * g
    return f, J


def augmented_step(z, u, design: AugmentedDesign):
    """One control period of the augmented model: the mean, its transition and the noise.

    ``design.substeps`` exponential-Euler steps, each from one exponential of
    ``[[J, G, f], [0, 0, 0]] h`` (module docstring); ``Phi`` is the product of
    the steps' transition matrices and ``Q`` the discretized process noise
    (accelerations through ``Gamma_w``, plus the parameters' random walk).

    Parameters
    ----------
    z : array_like (R, n)
        Augmented states at the start of the period [m, m, m/s, m/s, theta units].
    u : float or array_like (R,)
        Field gradient held over the period [T/m].
    design : AugmentedDesign
        The model; ``design.sample_time`` [s] is the period.

    Returns
    -------
    z_next : ndarray (R, n)
        Augmented states at the end of the period.
    Phi : ndarray (R, n, n)
        Transition matrices of the linearized model over the period.
    Q : ndarray (R, n, n)
        Discretized process-noise covariances [SI^2].
    """
    from .ekf import expm_small

    z = np.array(z, float)
    R, n = z.shape
    h = design.sample_time / design.substeps
    var = np.square(np.asarray(design.accel_std, float))
    Phi = np.broadcast_to(np.eye(n), (R, n, n)).copy()
    Q = np.zeros((R, n, n))
    for _ in range(design.substeps):
        f, J = augmented_rhs_jacobian(z, u, design)
        M = np.zeros((R, n + 3, n + 3))
        M[:, :n, :n] = J
        M[:, 2, n] = 1.0
        M[:, 3, n + 1] = 1.0
        M[:, :n, n + 2] = f
        M *= h
        M[~np.all(np.isfinite(M), axis=(1, 2))] = 0.0  # diverged runs: kept finite, flagged
        E = expm_small(M, per_matrix=True)  # each run as alone, bit for bit (replays)
        F, Gw, d = E[:, :n, :n], E[:, :n, n:n + 2], E[:, :n, n + 2]
        z = z + d
        Q = F @ Q @ np.swapaxes(F, -1, -2) + (Gw * var) @ np.swapaxes(Gw, -1, -2)
        Phi = F @ Phi
    idx = np.arange(4, n)
    Q[:, idx, idx] += np.square(design.walk) * design.sample_time
    return z, Phi, Q
