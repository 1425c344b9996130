"""The augmented EKF of the adaptive loop: joint estimation of the state and the coefficients.

An extended Kalman filter on the augmented state ``z = [p1, p2, v1, v2, theta]``
where ``theta`` holds the uncertain coefficients as **log deviations** from
the nominal model and the blood velocity in mm/s::

    a_i = a_i,nom exp(theta_a,i),  alpha_i = alpha_i,nom exp(theta_alpha,i),
    e_i = e_i,nom exp(theta_e,i),   vf = VF_UNIT theta_vf

so every coefficient stays positive, a value of 0.01 means "1 % off", and the
prior covariance comes straight from the Monte Carlo spread
(:func:`parameter_prior`). The parameters are constant (plus a small random
walk, :data:`PARAM_WALK`); the state obeys (6) with a piecewise-constant
unmodelled acceleration (process noise, :data:`ACCEL_FRACTION` of
``alpha_i u_lim``).

One period of the prediction is one matrix exponential per run::

    expm([[J, G, f], [0, 0, 0]] Ts) = [[Phi, Gamma_w, d], [0, I, *]]

``J`` the Jacobian of the augmented dynamics at ``z_k``, ``G`` the noise
input, ``f`` the right-hand side: ``Phi`` propagates the covariance,
``Gamma_w`` the process noise, and ``z_k+1 = z_k + d`` is the exponential
Euler step of the mean, exact for a model that is affine over the period
(everything except the 1/gap^4 force, which varies by a relative 1e-6 per
millisecond on sim1). :class:`AugmentedEKF` runs it vectorised over runs (the
kernel's estimator protocol); :class:`FilterpyAugmentedEKF` is the same filter
for one run on filterpy's ``ExtendedKalmanFilter``; a test checks they agree.

:mod:`lti_microbots.controllers.adaptive` (the controller reading the estimates,
and the ``adaptive`` kind) builds on this module; its names import from there too.
"""

from __future__ import annotations

import math

import numpy as np

from ..base.docstrings import Fragments
from ..estimation.augmented import (
    PARAMETER_NAMES,
    THETA_BOUND,
    VF_BOUND,
    VF_UNIT,
    AugmentedDesign,
    augmented_step,
)

__all__ = [
    "PARAM_WALK",
    "ACCEL_FRACTION",
    "COVARIANCE_BLOWUP",
    "parameter_prior",
    "AugmentedEKF",
    "FilterpyAugmentedEKF",
]

#: Docstring fragment of the two augmented filters (batched and filterpy's).
_DOCS = Fragments(design="""
    design : lti_microbots.estimation.augmented.AugmentedDesign
        The augmented model, prior and noise.""")

#: Random walk of each log coefficient [1/sqrt(s)] and of theta_vf [mm/s/sqrt(s)].
PARAM_WALK = 1e-4
#: Q rule of the augmented filter: unmodelled acceleration std = this x alpha_i u_lim
#: (a tenth of the lqg filter's rule: the coefficient errors are now modelled).
ACCEL_FRACTION = 1e-3
#: A variance beyond this multiple of its prior value: the covariance has diverged.
COVARIANCE_BLOWUP = 1e8


def parameter_prior(scenario, *, spread: float, names, vf_std: float) -> np.ndarray:
    """Prior covariance of theta from the Monte Carlo spread ``spread``.

    ``[design]`` scenarios: the study perturbs r_i, tau_i, beta_i and eta by
    independent log-normal factors of log-std ``s = sqrt(ln(1 + spread^2))``; the
    log coefficients are ``log c = J log(design)`` to first order, ``J`` by
    central differences of :meth:`lti_microbots.model.parameters.Design.coefficients`,
    so ``Cov(theta) = s^2 J J^T`` (correlated: a radius moves a_i and e_j).
    ``[normalized]`` scenarios: ``s^2 I``.

    Parameters
    ----------
    scenario : lti_microbots.scenario.load.Scenario
        The scenario (its ``design``, or None for a ``[normalized]`` one).
    spread : float
        Relative std of each physical parameter (dimensionless, e.g. 0.05).
    names : sequence of str
        Estimated parameters, a subset of :data:`PARAMETER_NAMES` in order.
    vf_std : float
        Prior std of the blood velocity vf [m/s].

    Returns
    -------
    ndarray (m, m)
        Prior covariance of theta (log units^2; (mm/s)^2 for vf).
    """
    from ..model.parameters import Design

    s2 = math.log1p(float(spread) ** 2)
    coef = [n for n in names if n != "vf"]
    idx = [PARAMETER_NAMES.index(n) for n in coef]
    design = scenario.design
    if design is None:
        J = np.eye(6)
    else:
        rob = design.robots
        base = {"radius": [r.radius for r in rob], "tau": [r.magnetic_ratio for r in rob],
                "beta": [r.wall_ratio for r in rob], "eta": design.viscosity}
        dens = [r.density for r in rob]

        def logc(v):
            c = Design.from_lists(v["radius"], v["tau"], v["beta"], dens, design.magnetization,
                                  v["eta"]).coefficients()
            return np.log(np.concatenate([c.a, c.alpha, c.e]))

        cols, h = [], 1e-6
        for key, i in [("radius", 0), ("radius", 1), ("tau", 0), ("tau", 1), ("beta", 0),
                       ("beta", 1), ("eta", None)]:
            lo, hi = {k: list(v) if isinstance(v, list) else v for k, v in base.items()}, \
                {k: list(v) if isinstance(v, list) else v for k, v in base.items()}
            if i is None:
                lo[key], hi[key] = base[key] * math.exp(-h), base[key] * math.exp(h)
            else:
                lo[key][i], hi[key][i] = base[key][i] * math.exp(-h), base[key][i] * math.exp(h)
            cols.append((logc(hi) - logc(lo)) / (2 * h))
        J = np.array(cols).T  # (6 log coefficients, 7 log design values)
    m = len(names)
    cov = np.zeros((m, m))
    Jc = J[idx]
    k = len(coef)
    cov[:k, :k] = s2 * Jc @ Jc.T
    if "vf" in names:
        cov[k, k] = (vf_std / VF_UNIT) ** 2
    return cov + np.eye(m) * 1e-12  # strictly positive definite


def _propagated(P, Phi, Q):
    """The predicted covariance ``Phi P Phi^T + Q``, symmetrized (one run or a batch)."""
    P = Phi @ P @ np.swapaxes(Phi, -1, -2) + Q
    return 0.5 * (P + np.swapaxes(P, -1, -2))


@_DOCS
class AugmentedEKF:
    """The augmented EKF for R runs at once (the kernel's estimator protocol).

    ``update(k, y)`` (Joseph form, as filterpy) returns the posterior means
    (R, n): the first four columns the state, the rest theta. A run whose
    covariance is not finite, or whose estimate left ``|theta| <= THETA_BOUND``
    (a coefficient off by more than e^2, or |vf| > VF_BOUND), is returned as
    NaN so the kernel stops it ("estimator diverged") and keeps its data;
    ``diverged`` names the reason per run.

    Parameters
    ----------
    %(design)s
    """

    def __init__(self, design: AugmentedDesign):
        self.design = design
        self.H = design.H_aug
        self.Rm = np.atleast_2d(design.Rm)
        self.z = self.P = None
        self.diverged: dict = {}

    def start(self, runs: int) -> None:
        """Every run from the prior."""
        d = self.design
        self.z = np.tile(d.prior_mean, (runs, 1))
        self.P = np.tile(d.P_prior, (runs, 1, 1))
        self.diverged = {}

    def reset(self, mask) -> None:
        """Put the runs in ``mask`` back on the prior."""
        self.z[mask] = self.design.prior_mean
        self.P[mask] = self.design.P_prior

    @property
    def theta(self) -> np.ndarray:
        """Current parameter estimates (R, m)."""
        return self.z[:, 4:]

    @property
    def theta_std(self) -> np.ndarray:
        """Posterior std of theta (R, m)."""
        d = np.einsum("rii->ri", self.P)[:, 4:]
        return np.sqrt(np.maximum(d, 0.0))

    def update(self, k: int, y) -> np.ndarray:
        """Measurement update with ``y`` (R, p) at sample ``k``."""
        H = self.H
        with np.errstate(all="ignore"):
            diag = np.einsum("rii->ri", self.P)
            ok_p = (np.all(np.isfinite(self.P), axis=(1, 2)) & np.all(np.isfinite(self.z), 1)
                    & np.all(diag < COVARIANCE_BLOWUP * np.diag(self.design.P_prior), axis=1))
            for r in np.flatnonzero(~ok_p):
                if int(r) not in self.diverged:
                    self.diverged[int(r)] = (f"covariance not finite (or beyond "
                                             f"{COVARIANCE_BLOWUP:g} x the prior) at sample {k}")
            if not ok_p.all():  # keep the batch's algebra finite; these runs are reported NaN
                self.reset(~ok_p)
            P = self.P
            PHT = P @ H.T
            S = H @ PHT + self.Rm
            K = PHT @ np.linalg.inv(S)
            innov = np.asarray(y, float) - self.z @ H.T
            self.z = self.z + np.einsum("rij,rj->ri", K, innov)
            I_KH = np.eye(self.design.n) - K @ H
            P = I_KH @ P @ np.swapaxes(I_KH, -1, -2) + K @ self.Rm @ np.swapaxes(K, -1, -2)
            self.P = 0.5 * (P + np.swapaxes(P, -1, -2))
            good = ok_p & (np.all(np.isfinite(self.P), axis=(1, 2)) & np.all(np.isfinite(self.z), 1)
                    & np.all(np.abs(self.z[:, 4:]) <= self.design.bounds, axis=1))
        out = self.z.copy()
        for r in np.flatnonzero(~good):
            if r not in self.diverged:
                self.diverged[int(r)] = self._reason(r, k)
        out[~good] = np.nan
        return out

    def _reason(self, r, k) -> str:
        if not np.all(np.isfinite(self.P[r])):
            return f"covariance not finite at sample {k}"
        bad = [n for n, v, b in zip(self.design.names, self.z[r, 4:], self.design.bounds,
                                    strict=True) if not abs(v) <= b]
        return (f"estimate of {', '.join(bad)} beyond its bound (a coefficient off by more than "
                f"a factor e^{THETA_BOUND:g}, or |vf| > {VF_BOUND:g} m/s) at sample {k}")

    def predict(self, k: int, u) -> None:
        """Propagate every run over period ``k`` with the held input ``u`` (R,)."""
        z, Phi, Q = augmented_step(self.z, u, self.design)
        self.z, self.P = z, _propagated(self.P, Phi, Q)


@_DOCS
class FilterpyAugmentedEKF:
    """The augmented EKF of one run on filterpy's ``ExtendedKalmanFilter``.

    ``update(k, t, y)`` / ``predict(k, u)`` (the one-run interface of
    :class:`lti_microbots.controllers.schedule.SingleRunEstimator`): the update is
    filterpy's, the prediction sets ``kf.F``, ``kf.Q`` and the mean from
    :func:`augmented_step`.

    Parameters
    ----------
    %(design)s
    """

    def __init__(self, design: AugmentedDesign):
        from filterpy.kalman import ExtendedKalmanFilter

        self.design = design
        self.kf = ExtendedKalmanFilter(dim_x=design.n, dim_z=design.H.shape[0])
        self.kf.x = design.prior_mean.copy()
        self.kf.P = design.P_prior.copy()
        self.kf.R = np.atleast_2d(design.Rm).copy()
        self._H = design.H_aug

    @property
    def theta(self) -> np.ndarray:
        """Parameter estimates (1, m)."""
        return self.kf.x[None, 4:]

    def update(self, k: int, t: float, y) -> np.ndarray:
        """Filterpy's EKF update with ``y`` (p,); returns the posterior mean (n,)."""
        self.kf.update(np.asarray(y, float).reshape(-1), lambda x: self._H,
                       lambda x: self._H @ x)
        return self.kf.x.copy()

    def predict(self, k: int, u: float) -> None:
        """Propagate over one period with the held input ``u`` [T/m]."""
        z, Phi, Q = augmented_step(self.kf.x[None], np.array([float(u)]), self.design)
        self.kf.F, self.kf.Q = Phi[0], Q[0]
        self.kf.x = z[0]
        self.kf.P = _propagated(self.kf.P, Phi[0], Q[0])
