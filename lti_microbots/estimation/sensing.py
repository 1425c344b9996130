"""Sensing as a real platform gives it: slow images, latency, per-robot noise, MRI artifacts.

The ``[sensing]`` table of a scenario (docs/sensing.md)::

    [sensing]
    preset = "mri"              # or "camera": the named defaults of PRESETS (optional)
    period = 0.05               # [s] between measurements, a multiple of sample_time
    delay = 1                   # whole measurement periods from the instant measured
                                # to the instant the controller gets it
    position_std = [5e-4, 5e-4] # [m] position noise std per robot (one number: both)
    artifact_size = 15e-3       # [m] diameter of the MRI artifact of the larger robot

Measurement schedule
--------------------
With control period ``Ts`` and measurement period ``Tp = m Ts`` (``m`` the
*stride*), a measurement is taken at every control step ``k`` with
``k % m == 0`` and reaches the controller ``d`` measurement periods later,
at step ``k + lag`` with ``lag = d m`` (:class:`Schedule`).

Delay compensation (the choice)
-------------------------------
:class:`SampledKalmanEstimator` keeps a *lagged* filter that lives at the
instant last measured, ``j = k - lag``, and a buffer of the ``lag`` inputs
applied since. When the measurement taken at ``j`` arrives (at step ``k``),
the lagged filter does its measurement update at ``j`` exactly as an
undelayed filter would, then the estimate is re-predicted forward through the
stored inputs ``u_j .. u_{k-1}`` by the nominal model (ETDRK4 steps of (6),
the input held): no filter is re-run, the covariance and gains are those of
the undelayed filter on the measurement grid (a delay does not change them),
and a step costs one prediction of the lagged filter and one of the current
estimate, plus ``lag`` predictions when an image arrives. Between images the
estimate is only predicted. Full-state feedback (backstepping, tvlqr) with a
schedule uses the same object with ``H = I`` and gain ``I`` at the
measurement steps (:func:`state_predictor`): the controller sees the delayed
measured state predicted forward through the model.

Gains on the measurement grid
-----------------------------
:func:`measurement_grid_gains` composes the per-control-period
discretization over each measurement period (``Phi`` products, the process
noise ``Q`` accumulated) and runs :func:`lti_microbots.ltv.lqr.kalman_schedule`
on the measurement grid; the gains are placed at the measurement steps
(zero elsewhere: no update).

MRI artifact (the ``centroid`` model with ``artifact_size``)
------------------------------------------------------------
Under MRI each robot's magnetic material spoils the image over a ball far
larger than the robot. Model: robot i's artifact is a ball of diameter
``D_i = artifact_size (mu_i / max_j mu_j)^(1/3)``, centred on the robot, with
``mu_i`` proportional to its magnetic moment ``tau_i r_i^3`` (the volume where
a dipole's field perturbation exceeds a fixed threshold grows with the moment,
its radius as the cube root); a ``[normalized]`` scenario has equal sizes. The
image shows one blob, the union of the two balls, and the measurement is the
centroid of that union (volume-weighted, exact closed form with the lens of
the overlap, :func:`artifact_centroid`) plus Gaussian noise of the mean of the
two position stds. With unequal artifacts the blob's centroid is not
``(p1 + p2)/2``: it is pulled toward the larger artifact by an amount that
depends on the gap. The filter knows this model: it linearizes the centroid
along the reference (``H_k``) for its gains and uses the exact centroid of its
estimate in the innovation.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..base.errors import ComputationError, InputError
from .sensing_table import (
    PRESETS,
    SENSING_KEYS,
    SensingSpec,
    check_delay,
    check_latency,
    check_period,
    sensing_spec,
)

__all__ = [
    "PRESETS",
    "SENSING_KEYS",
    "SensingSpec",
    "Schedule",
    "sensing_spec",
    "check_period",
    "check_delay",
    "check_latency",
    "with_sensing",
    "resolve_schedule",
    "artifact_diameters",
    "artifact_centroid",
    "centroid_jacobian",
    "measurement_grid_gains",
    "SampledKalmanEstimator",
    "state_predictor",
    "sensing_summary",
]

def with_sensing(scenario, *, period=None, delay=None, key_period="--measure-period",
                 key_delay="--delay"):
    """Copy of ``scenario`` with the measurement period and/or delay overridden.

    Checked against the scenario's control period; the keys named in errors
    are the command line's flags by default.

    Parameters
    ----------
    scenario : lti_microbots.scenario.load.Scenario
        The scenario (its ``simulation.sample_time`` [s] is the control period).
    period : float, optional
        Measurement period Tp [s], a whole multiple of the control period.
    delay : int or str, optional
        Latency in whole measurement periods (>= 0).
    key_period : str, optional
        Name of the period in error messages (default ``"--measure-period"``).
    key_delay : str, optional
        Name of the delay in error messages (default ``"--delay"``).

    Returns
    -------
    lti_microbots.scenario.load.Scenario
        ``scenario`` itself when nothing is overridden, else a copy with a new
        :class:`SensingSpec`.

    Raises
    ------
    InputError
        A period that is not a positive multiple of the control period, a
        delay that is not a non-negative integer, or either of them for a row
        of N > 2 robots (the ``[sensing]`` table is for two robots).
    """
    spec = getattr(scenario, "sensing", None) or SensingSpec()
    changes = {}
    sim = scenario.simulation
    n = getattr(scenario, "n_robots", 2)
    if n > 2 and (period is not None or delay is not None):  # as the [sensing] table
        key, value = (key_period, period) if period is not None else (key_delay, delay)
        raise InputError(key, value, f"applies to two robots only (here N = {n}): a row is "
                         "measured at every control period, without delay")
    if period is not None:
        check_period(period, sample_time=sim.sample_time, key=key_period,
                     duration=sim.duration)
        changes["period"] = float(period)
    if delay is not None:
        changes["delay"] = check_delay(delay, key_delay)
    if not changes:
        return scenario
    p = changes.get("period", spec.period)
    stride = 1 if p is None else check_period(p, sample_time=sim.sample_time, key=key_period)
    check_latency(changes.get("delay", spec.delay), stride=stride, sample_time=sim.sample_time,
                  duration=sim.duration, key=key_delay if "delay" in changes else "sensing.delay")
    return replace(scenario, sensing=replace(spec, **changes))


# ---------------------------------------------------------------------------
# the schedule the kernel runs


@dataclass(frozen=True)
class Schedule:
    """When measurements are taken and when they arrive, and what they measure (picklable).

    Attributes
    ----------
    stride : int
        Control steps per measurement period (m = Tp / Ts).
    delay : int
        Measurement periods of latency (d).
    coefficients : dict
        The nominal model (``a``, ``alpha``, ``e`` arrays) the estimate is predicted with.
    artifact : tuple of 2 floats or None
        Artifact diameters D_1, D_2 [m] of the ``centroid`` model (None: linear H).
    """

    stride: int = 1
    delay: int = 0
    coefficients: dict | None = None
    artifact: tuple | None = None

    @property
    def lag(self) -> int:
        """Control steps from the instant measured to its arrival (d m)."""
        return self.delay * self.stride

    @property
    def trivial(self) -> bool:
        """Every step measured, no latency, a linear measurement: today's loop."""
        return self.stride == 1 and self.delay == 0 and self.artifact is None

    def observe(self, x) -> np.ndarray | None:
        """The artifact centroid of true states ``x`` (R, 4) as (R, 1); None for a linear H."""
        if self.artifact is None:
            return None
        d1, d2 = self.artifact
        return artifact_centroid(x[:, 0], x[:, 1], d1=d1, d2=d2)[:, None]


def resolve_schedule(scenario, *, sample_time: float, measure: str | None) -> Schedule | None:
    """The :class:`Schedule` of ``scenario`` at control period ``sample_time``.

    ``artifact_size`` only acts on the ``centroid`` measurement model.

    Parameters
    ----------
    scenario : lti_microbots.scenario.load.Scenario
        The scenario (its ``sensing`` table, or None).
    sample_time : float
        Control period Ts [s].
    measure : str or None
        Measurement model name (``"full"``, ``"positions"``, ``"centroid"``, ...).

    Returns
    -------
    Schedule or None
        None when every step is measured without latency by a linear model
        (the loop without a schedule).

    Raises
    ------
    InputError
        The measurement period is not a whole multiple of ``sample_time``.
    """
    spec = getattr(scenario, "sensing", None)
    if spec is None:
        return None
    duration = scenario.simulation.duration
    stride = 1 if spec.period is None else check_period(spec.period, sample_time=sample_time,
                                                        duration=duration)
    check_latency(spec.delay, stride=stride, sample_time=sample_time, duration=duration)
    art = None
    if spec.artifact_size is not None and measure == "centroid":
        art = artifact_diameters(scenario, size=spec.artifact_size)
    c = scenario.coefficients
    sched = Schedule(stride, spec.delay, {"a": np.array(c.a), "alpha": np.array(c.alpha),
                                          "e": np.array(c.e)}, art)
    return None if sched.trivial else sched


# ---------------------------------------------------------------------------
# the MRI artifact


def artifact_diameters(scenario, *, size: float) -> tuple:
    """Artifact diameters: ``size (mu_i / max mu)^(1/3)``, ``mu_i ~ tau_i r_i^3``.

    Equal sizes without a ``[design]`` table (the moments are not known).

    Parameters
    ----------
    scenario : lti_microbots.scenario.load.Scenario
        The scenario (its ``design``, or None).
    size : float
        Artifact diameter [m] of the robot with the larger magnetic moment.

    Returns
    -------
    tuple of 2 floats
        Diameters D_1, D_2 [m].
    """
    d = scenario.design
    if d is None:
        return (float(size), float(size))
    mu = np.array([r.magnetic_ratio * r.radius**3 for r in d.robots])
    return tuple(float(v) for v in size * np.cbrt(mu / mu.max()))


def _cap(R, h):
    """Volume and centroid distance from the ball centre of a cap of height h of a ball R."""
    vol = np.pi * h * h * (3 * R - h) / 3.0
    with np.errstate(invalid="ignore", divide="ignore"):
        dist = np.where(h > 0, 3 * (2 * R - h) ** 2 / (4 * (3 * R - h)), R)
    return vol, dist


def artifact_centroid(p1, p2, *, d1: float, d2: float):
    """Centroid of the union of two balls of diameters d1, d2 centred at p1 > p2 on a line.

    Separate balls: ``(V1 p1 + V2 p2) / (V1 + V2)``; overlapping: the lens
    (two spherical caps cut by the radical plane) is removed once; one ball
    inside the other: the larger ball's centre.

    Parameters
    ----------
    p1, p2 : float or array_like
        Centres of robot 1 and robot 2 [m] (same shape; ``p1 > p2``).
    d1 : float
        Artifact diameter of robot 1 [m].
    d2 : float
        Artifact diameter of robot 2 [m].

    Returns
    -------
    float or ndarray
        Centroid [m], the shape of ``p1``.

    Examples
    --------
    Equal balls: the centroid is the midpoint, whatever the overlap.

    >>> from lti_microbots.estimation.sensing import artifact_centroid
    >>> float(artifact_centroid(3e-3, 1e-3, d1=5e-3, d2=5e-3))
    0.002
    """
    p1, p2 = np.asarray(p1, float), np.asarray(p2, float)
    R1, R2 = 0.5 * d1, 0.5 * d2
    V1, V2 = 4 / 3 * np.pi * R1**3, 4 / 3 * np.pi * R2**3
    g = p1 - p2
    sep = (V1 * p1 + V2 * p2) / (V1 + V2)
    with np.errstate(invalid="ignore", divide="ignore"):
        x0 = (g * g + R1 * R1 - R2 * R2) / (2 * g)  # radical plane, from p1 toward p2
        h1 = np.clip(R1 - x0, 0.0, 2 * R1)  # cap of ball 1 beyond the plane (toward p2)
        h2 = np.clip(R2 - (g - x0), 0.0, 2 * R2)  # cap of ball 2 beyond it (toward p1)
        vc1, dc1 = _cap(R1, h1)
        vc2, dc2 = _cap(R2, h2)
        lens = vc1 + vc2
        moment = V1 * p1 + V2 * p2 - (vc1 * (p1 - dc1) + vc2 * (p2 + dc2))
        over = moment / (V1 + V2 - lens)
    inside = g <= abs(R1 - R2)
    big = p1 if R1 >= R2 else p2
    out = np.where(g >= R1 + R2, sep, np.where(inside, big, over))
    return out if out.ndim else float(out)


def centroid_jacobian(x_ref, *, d1: float, d2: float, h: float = 1e-7) -> np.ndarray:
    """``d centroid / d x`` along ``x_ref`` by central differences.

    Parameters
    ----------
    x_ref : array_like (M, 4)
        States ``[p1, p2, v1, v2]`` [m, m, m/s, m/s].
    d1 : float
        Artifact diameter of robot 1 [m].
    d2 : float
        Artifact diameter of robot 2 [m].
    h : float, optional
        Position step of the differences [m] (default 1e-7).

    Returns
    -------
    ndarray (M, 1, 4)
        Measurement matrices ``H_k`` (dimensionless; the velocity columns are 0).
    """
    x_ref = np.atleast_2d(np.asarray(x_ref, float))
    J = np.zeros((x_ref.shape[0], 1, 4))
    for i in range(2):
        up, dn = x_ref[:, :2].copy(), x_ref[:, :2].copy()
        up[:, i] += h
        dn[:, i] -= h
        J[:, 0, i] = (artifact_centroid(up[:, 0], up[:, 1], d1=d1, d2=d2)
                      - artifact_centroid(dn[:, 0], dn[:, 1], d1=d1, d2=d2)) / (2 * h)
    return J


# ---------------------------------------------------------------------------
# gains on the measurement grid


def measurement_grid_gains(sampled, H, Rv, *, accel_std, initial_std, stride: int):
    """Time-varying Kalman gains with a measurement every ``stride`` control steps.

    The per-step discretization ``sampled`` (Phi_k, Gamma_w,k) is composed over
    each measurement period: ``Phi_c = Phi_{j+m-1} ... Phi_j`` and
    ``Q_c = sum_l Phi_(j+m-1 <- l+1) Q_l Phi_(...)'`` (the EKF's Q rule per
    control period), then :func:`lti_microbots.ltv.lqr.kalman_schedule` runs on
    the measurement grid ``t_0, t_m, t_2m ...``.

    Parameters
    ----------
    sampled : lti_microbots.ltv.lqr.SampledLTV
        Per-control-period discretization with ``Gamma_w``.
    H : array_like (p, 4) or (M+1, p, 4)
        Measurement matrix, or one per measurement.
    Rv : array_like (p, p)
        Measurement noise covariance [m^2, (m/s)^2].
    accel_std : array_like (2,)
        Unmodelled acceleration std per robot [m/s^2].
    initial_std : array_like (4,)
        Prior std of the state [m, m, m/s, m/s].
    stride : int
        Control steps per measurement period (m >= 1).

    Returns
    -------
    L : ndarray (N+1, 4, p)
        Gains at the control steps (zero where no measurement is taken).
    schedule : KalmanSchedule
        On the measurement grid.
    t_meas : ndarray (M+1,)
        Measurement times [s].
    """
    from ..ltv.lqr import kalman_schedule, process_noise_covariance

    Phi = np.asarray(sampled.Phi, float)
    N = Phi.shape[0]
    m = int(stride)
    M = N // m
    Q = process_noise_covariance(sampled.Gamma_w, accel_std=accel_std)
    Pc = np.broadcast_to(np.eye(4), (M, 4, 4)).copy()
    Qc = np.zeros((M, 4, 4))
    for step in range(m):
        idx = np.arange(M) * m + step
        Pc = Phi[idx] @ Pc
        Qc = Phi[idx] @ Qc @ np.swapaxes(Phi[idx], 1, 2) + Q[idx]
    Qc = 0.5 * (Qc + np.swapaxes(Qc, 1, 2))
    t_meas = np.asarray(sampled.t, float)[: M * m + 1: m]
    H = np.asarray(H, float)
    ks = kalman_schedule(Pc, H, Qc, np.atleast_2d(Rv), np.diag(np.square(initial_std)),
                         t=t_meas)
    p = ks.L.shape[-1]
    L = np.zeros((N + 1, 4, p))
    L[: M * m + 1: m] = ks.L
    return L, ks, t_meas


# ---------------------------------------------------------------------------
# the estimator


class SampledKalmanEstimator:
    """Kalman filter with images every ``stride`` steps, ``lag`` steps late (kernel protocol).

    Implements ``start``, ``receive(k, y, taken)`` (the kernel calls it at every
    control step with the measurement taken at step ``taken = k - lag`` or
    ``y = None``), ``predict(k, u)`` and ``reset(mask)``; see the module notes
    for the compensation. Deviations ``e = x - x_r`` are carried as in
    :class:`lti_microbots.controllers.schedule.KalmanEstimator`.

    Parameters
    ----------
    x_ref : array_like (N+1, 4)
        Reference states on the control grid [m, m, m/s, m/s].
    u_ref : array_like (N+1,)
        The held feedforward input [T/m].
    L : array_like (N+1, 4, p)
        Gains at the control steps (zero where no measurement is taken).
    H : array_like (p, 4)
        Linear measurement (ignored with ``schedule.artifact``).
    x_prior : array_like (4,)
        Prior mean of the state at t = 0 [m, m, m/s, m/s].
    schedule : Schedule
        When measurements are taken and arrive, and what they measure.
    stepper : ETDStepper, optional
        The nominal model's stepper (nonlinear prediction); without it the
        linear prediction by ``Phi``, ``Gamma``.
    substeps : int, optional
        ETDRK4 steps per control period of the nonlinear prediction (default 4).
    Phi : array_like (N, 4, 4), optional
        Transition matrices of the linear prediction (needed without ``stepper``).
    Gamma : array_like (N, 4), optional
        Input columns of the linear prediction [SI per T/m].

    Raises
    ------
    InputError
        Neither a stepper nor ``Phi`` and ``Gamma``.
    """

    def __init__(self, x_ref, u_ref, L, H, x_prior, schedule: Schedule, *, stepper=None,
                 substeps: int = 4, Phi=None, Gamma=None):
        self.x_ref = np.asarray(x_ref, float)
        self.u_ref = np.asarray(u_ref, float)
        self.L = np.asarray(L, float)
        self.H = np.atleast_2d(np.asarray(H, float))
        self.e0 = np.asarray(x_prior, float)[:4] - self.x_ref[0]
        self.schedule = schedule
        self.lag = schedule.lag
        self.Phi = None if Phi is None else np.asarray(Phi, float)
        self.Gamma = None if Gamma is None else np.asarray(Gamma, float).reshape(-1, 4)
        self._stepper = stepper
        self._advance = None if stepper is None else stepper.advance_function(substeps)
        if stepper is None and self.Phi is None:
            raise InputError("Phi", None,
                             "a SampledKalmanEstimator needs a stepper or Phi and Gamma")

    def _h(self, x):
        if self.schedule.artifact is not None:
            return self.schedule.observe(x)
        return x @ self.H.T

    def _step(self, e, k, u):
        """Prediction of deviations ``e`` (R, 4) over control period ``k`` with input ``u``."""
        u = np.asarray(u, float)
        if self._advance is None:
            return e @ self.Phi[k].T + (u - self.u_ref[k])[:, None] * self.Gamma[k]
        x = self.x_ref[k] + e
        new = self._advance(tuple(x.T), self._stepper.forcing(u))
        return np.stack(new, -1) - self.x_ref[k + 1]

    def start(self, runs: int) -> None:
        """All runs start from the prior; the lagged filter sits at step 0."""
        self.e_lag = np.tile(self.e0, (runs, 1))
        self.e_now = self.e_lag.copy()
        self.k_lag = 0
        self.buffer = []

    def reset(self, mask) -> None:
        """Put the runs in ``mask`` back on the prior (finite values for stopped runs)."""
        self.e_lag[mask] = self.e0
        self.e_now[mask] = self.e0

    def receive(self, k: int, y, taken) -> np.ndarray:
        """The estimate (R, 4) of x_k; ``y`` (R, p) was measured at step ``taken`` (or None)."""
        if y is not None:
            if taken != self.k_lag:
                raise ComputationError(f"measurement of step {taken} reached a filter at step "
                                       f"{self.k_lag}: the kernel's and the estimator's "
                                       "schedules differ")
            j = self.k_lag
            innov = np.asarray(y, float) - self._h(self.x_ref[j] + self.e_lag)
            self.e_lag = self.e_lag + innov @ self.L[j].T
            e = self.e_lag
            for i, u in enumerate(self.buffer):  # forward through the stored inputs
                e = self._step(e, j + i, u)
            self.e_now = e
        return self.x_ref[k] + self.e_now

    def predict(self, k: int, u) -> None:
        """Period ``k`` with the applied input ``u`` (R,): the current and the lagged filter."""
        u = np.array(u, float)
        self.buffer.append(u)
        if len(self.buffer) > self.lag:
            self.e_lag = self._step(self.e_lag, self.k_lag, self.buffer.pop(0))
            self.k_lag += 1
            if self.lag == 0:
                self.e_now = self.e_lag
                return
        self.e_now = self._step(self.e_now, k, u)


def state_predictor(plan, schedule: Schedule, *, substeps: int = 4,
                    x_prior=None) -> SampledKalmanEstimator:
    """Full-state feedback under a schedule: the measured state predicted to the current step.

    The gain is I at the measurement steps (the measured state is taken as
    is), then the estimate is predicted forward through the nominal model.
    Before the first measurement arrives the controller predicts from
    ``x_prior`` (default the reference's start x_r(0), as the lqg filter).

    Parameters
    ----------
    plan : lti_microbots.engine.simulation.LoopPlan
        The loop plan (reference, grid, feedforward).
    schedule : Schedule
        The measurement schedule.
    substeps : int, optional
        ETDRK4 steps per control period of the prediction (default 4).
    x_prior : array_like (4,), optional
        Prior state [m, m, m/s, m/s].

    Returns
    -------
    SampledKalmanEstimator
        The predictor, in the kernel's estimator protocol.
    """
    from ..model.stepping import ETDStepper

    n, w = plan.t.size, plan.x_ref.shape[1]
    L = np.zeros((n, w, w))
    L[:: schedule.stride] = np.eye(w)
    stepper = ETDStepper(schedule.coefficients, plan.sample_time / substeps)
    prior = plan.x_ref[0] if x_prior is None else np.asarray(x_prior, float)
    return SampledKalmanEstimator(plan.x_ref, plan.feedforward, L, np.eye(w), prior, schedule,
                                  stepper=stepper, substeps=substeps)


def sensing_summary(plan) -> dict:
    """JSON keys of a plan's sensing.

    Parameters
    ----------
    plan : lti_microbots.engine.simulation.LoopPlan
        The loop plan (its ``sensing`` schedule, or None).

    Returns
    -------
    dict
        ``measure_period`` [s], ``delay`` (measurement periods) and
        ``artifact_diameters`` [m] (a list of 2, or None).
    """
    sched = plan.sensing
    stride = 1 if sched is None else sched.stride
    return {"measure_period": plan.sample_time * stride,
            "delay": 0 if sched is None else sched.delay,
            "artifact_diameters": None if sched is None or sched.artifact is None
            else list(sched.artifact)}
