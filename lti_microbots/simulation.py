"""The sampled-data closed loop (CONTRACT.md section 2), for one run or a batch.

At ``t_k = k Ts`` the controller samples the state, adds Gaussian noise,
computes ``u_k = u_r(t_k) + K(t_k) (x_meas - x_r(t_k))`` with
``K = delta^T T_z`` (eq. 23), limits it by the time scaling of Section VI
(for a scalar input the clip ``u_a = u_k / max(1, |u_k| / u_max)``) and holds
``u_a`` on ``[t_k, t_{k+1})``. Between samples the nonlinear plant (6) is
integrated by an exponential Runge-Kutta method (ETDRK4, Cox and Matthews
2002): the linear part (velocity, drag) is propagated exactly by matrix
exponentials computed once, the dipole term and the held input by the
fourth-order scheme. Its local error is far below 1e-9 relative at the
default ``substeps`` (tests compare it with ``solve_ivp`` at rtol 1e-12).

Everything that depends only on time (reference, u_r, gain row K) is
precomputed on the sample grid (:class:`LoopPlan`); a run then costs a few
small array operations per sample, and a batch of runs (perturbed plants,
initial states, noise) shares the same precomputation.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
from scipy.integrate import solve_ivp

from .backstepping import gain_schedule
from .errors import ContactError, InputError
from .plant import coefficient_arrays, dynamics
from .scenario import Scenario
from .trajectory import Reference, plan_reference

__all__ = [
    "LoopPlan",
    "prepare_loop",
    "ETDStepper",
    "SimulationResult",
    "simulate_batch",
    "simulate",
    "tracking_statistics",
    "closed_loop_system",
    "measurement_noise",
    "sample_grid",
]


@dataclass(frozen=True)
class LoopPlan:
    """What the closed loop needs that depends only on time, on the sample grid.

    Attributes
    ----------
    reference : Reference
    t : ndarray (N+1,)
        Sample times t_k = k Ts [s].
    x_ref : ndarray (N+1, 4)
        Reference state at the samples.
    u_ref : ndarray (N+1,)
        u_r(t_k) [T/m].
    K : ndarray (N+1, 4)
        Feedback row delta^T T_z at the samples.
    sample_time : float
        Ts [s].
    u_max : float or None
        Actuator limit [T/m].
    """

    reference: Reference
    t: np.ndarray
    x_ref: np.ndarray
    u_ref: np.ndarray
    K: np.ndarray
    sample_time: float
    u_max: float | None
    gains: tuple = ()


def sample_grid(duration: float, sample_time: float) -> np.ndarray:
    """Sample times ``k Ts`` on [0, duration] (the last one at or just below duration)."""
    n = int(np.floor(duration / sample_time + 1e-9))
    return np.arange(n + 1) * sample_time


def prepare_loop(scenario: Scenario, *, reference: Reference | None = None,
                 sample_time: float | None = None) -> LoopPlan:
    """Plan the reference and precompute u_r and the gains on the sample grid."""
    sim, ctl = scenario.simulation, scenario.controller
    ts = sim.sample_time if sample_time is None else float(sample_time)
    if not (np.isfinite(ts) and 0 < ts <= sim.duration):
        raise InputError("simulation.sample_time", ts,
                         f"must be in (0, duration = {sim.duration:.6g}] s", "s")
    if reference is None:
        reference = plan_reference(scenario.coefficients, scenario.gap, scenario.reference.x1,
                                   scenario.reference.v1, sim.duration, u_max=ctl.u_max)
    t = sample_grid(sim.duration, ts)
    sched = gain_schedule(reference, ctl.gains, t)
    return LoopPlan(reference, t, sched.x_ref, sched.u_ref, sched.K, ts, ctl.u_max,
                    tuple(ctl.gains))


def _phi_functions(L: np.ndarray, h: float):
    """e^{hL}, phi_1, phi_2, phi_3 of h L for a batch of n x n matrices L (..., n, n)."""
    n = L.shape[-1]
    m = np.zeros(L.shape[:-2] + (4 * n, 4 * n))
    eye = np.eye(n)
    m[..., :n, :n] = h * L
    m[..., :n, n:2 * n] = eye
    m[..., n:2 * n, 2 * n:3 * n] = eye
    m[..., 2 * n:3 * n, 3 * n:] = eye
    ex = scipy.linalg.expm(m)
    return (ex[..., :n, :n], ex[..., :n, n:2 * n], ex[..., :n, 2 * n:3 * n],
            ex[..., :n, 3 * n:])


class ETDStepper:
    """ETDRK4 steps of (6) with input held, for a batch of plants.

    ``x' = L x + N(x, u)`` with ``L`` the drag part (exact) and
    ``N = [0, 0, -e1 g + alpha1 u + a1 vf, e2 g + alpha2 u + a2 vf]``,
    ``g = (p1 - p2)^-4``.

    Parameters
    ----------
    params : Coefficients or mapping
        A plant or a batch of plants (arrays of shape (R, 2)).
    h : float
        Step [s].
    """

    def __init__(self, params, h: float):
        a, alpha, e = coefficient_arrays(params)
        self.a, self.alpha, self.e = (np.atleast_2d(v) for v in (a, alpha, e))
        self.h = float(h)
        L = np.zeros(self.a.shape[:-1] + (4, 4))
        L[..., 0, 2] = 1.0
        L[..., 1, 3] = 1.0
        L[..., 2, 2] = -self.a[..., 0]
        L[..., 3, 3] = -self.a[..., 1]
        E, p1, p2, p3 = _phi_functions(L, self.h)
        E2, q1, _, _ = _phi_functions(L, self.h / 2)
        self.E, self.E2 = E, E2
        self.Q = self.h / 2 * q1
        self.F1 = self.h * (p1 - 3 * p2 + 4 * p3)
        self.F2 = self.h * 2 * (p2 - 2 * p3)
        self.F3 = self.h * (4 * p3 - p2)

    def nonlinear(self, x, u, vf=0.0):
        """N(x, u): shape (R, 4)."""
        g = (x[:, 0] - x[:, 1]) ** -4
        out = np.zeros_like(x)
        out[:, 2] = -self.e[:, 0] * g + self.alpha[:, 0] * u + self.a[:, 0] * vf
        out[:, 3] = self.e[:, 1] * g + self.alpha[:, 1] * u + self.a[:, 1] * vf
        return out

    @staticmethod
    def _mv(M, x):
        return np.einsum("rij,rj->ri", M, x) if M.shape[0] > 1 else x @ M[0].T

    def step(self, x, u, vf=0.0):
        """One ETDRK4 step of length h from states x (R, 4) with inputs u (R,)."""
        mv = self._mv
        nx = self.nonlinear(x, u, vf)
        e2x = mv(self.E2, x)
        a = e2x + mv(self.Q, nx)
        na = self.nonlinear(a, u, vf)
        b = e2x + mv(self.Q, na)
        nb = self.nonlinear(b, u, vf)
        c = mv(self.E2, a) + mv(self.Q, 2 * nb - nx)
        nc = self.nonlinear(c, u, vf)
        return (mv(self.E, x) + mv(self.F1, nx) + mv(self.F2, na + nb) + mv(self.F3, nc))


@dataclass(frozen=True)
class SimulationResult:
    """One sampled-data closed-loop run.

    Attributes
    ----------
    t : ndarray (M,)
        Sample times reached [s] (all of them when ``completed``).
    x : ndarray (M, 4)
        True state at the samples [m, m, m/s, m/s].
    x_ref : ndarray (M, 4)
        Reference state at the samples.
    x_meas : ndarray (M, 4)
        Measured (noisy) state the controller used.
    u_cmd : ndarray (M,)
        Controller output before the limit [T/m].
    u : ndarray (M,)
        Applied input u_a [T/m], held on [t_k, t_k + Ts).
    saturated : ndarray of bool (M,)
        Whether the limit was active at each sample.
    completed : bool
        False when the run stopped early (robots touching).
    message : str
        Why it stopped, with time and gap, or "completed".
    contact_time, contact_gap : float or None
        When and at which gap p1 - p2 [m] the robots touched.
    stats_window : tuple
        Window [s] of :attr:`tracking_std`.
    """

    t: np.ndarray
    x: np.ndarray
    x_ref: np.ndarray
    x_meas: np.ndarray
    u_cmd: np.ndarray
    u: np.ndarray
    saturated: np.ndarray
    completed: bool
    message: str
    stats_window: tuple
    contact_time: float | None = None
    contact_gap: float | None = None
    extra: dict = field(default_factory=dict, compare=False)

    @property
    def error(self) -> np.ndarray:
        """x - x_r at the samples."""
        return self.x - self.x_ref

    @property
    def tracking_std(self) -> np.ndarray:
        """Population std (ddof = 0) of x - x_r over the stats window samples (NaN if none)."""
        return tracking_statistics(self.t, self.error, self.stats_window)

    @property
    def saturation_fraction(self) -> float:
        """Share of samples at which the actuator limit was active."""
        return float(np.mean(self.saturated)) if self.saturated.size else 0.0

    def summary(self) -> dict:
        """The ``simulate --json`` object (CONTRACT.md section 3, plus extras)."""
        std = self.tracking_std
        out = {
            "t_end": float(self.t[-1]) if self.t.size else 0.0,
            "completed": bool(self.completed),
            "final_error": [float(v) for v in self.error[-1]] if self.t.size else [],
            "tracking_std": [None if not np.isfinite(v) else float(v) for v in std],
            "saturation_fraction": self.saturation_fraction,
            "max_abs_u": float(np.max(np.abs(self.u))) if self.u.size else 0.0,
            "samples": int(self.t.size),
            "stats_window": list(self.stats_window),
            "message": self.message,
        }
        if self.contact_time is not None:
            out["contact_time"] = self.contact_time
            out["contact_gap"] = self.contact_gap
        out.update(self.extra)
        return out


def tracking_statistics(t, error, window) -> np.ndarray:
    """Population std of ``error`` over samples with window[0] <= t <= window[1] (per column)."""
    t = np.asarray(t)
    lo, hi = window
    sel = (t >= lo - 1e-12) & (t <= hi + 1e-12)
    if not sel.any():
        return np.full(np.shape(error)[-1], np.nan)
    return np.std(np.asarray(error)[sel], axis=0, ddof=0)


def _limit(u, u_max):
    if u_max is None:
        return u, np.zeros(np.shape(u), bool)
    scale = np.maximum(1.0, np.abs(u) / u_max)
    return u / scale, scale > 1.0


def _locate_contact(params, x_start, u, t_start, h, contact):
    """Exact contact time in [t_start, t_start + h] by an event of solve_ivp."""

    def rhs(t, x):
        return dynamics(t, x, u, params)

    def event(t, x):
        return (x[0] - x[1]) - contact

    event.terminal = True
    sol = solve_ivp(rhs, (t_start, t_start + h), x_start, method="DOP853", rtol=1e-10,
                    atol=1e-14, events=event)
    if sol.t_events[0].size:
        return float(sol.t_events[0][0])
    return float(t_start + h)


def simulate_batch(plan: LoopPlan, params, x0, noise, *, contact_distance=0.0,
                   substeps: int = 2, vf=0.0, with_history: bool = True) -> dict:
    """Run R closed loops at once on ``plan``'s grid.

    Parameters
    ----------
    plan : LoopPlan
        Shared reference and gains (the controller's nominal model).
    params : Coefficients or mapping
        The true plants: one, or a batch with arrays of shape (R, 2).
    x0 : array_like (R, 4)
        Initial states.
    noise : array_like (R, N+1, 4)
        Measurement noise added at each sample (already scaled) [m, m, m/s, m/s].
    contact_distance : float or array (R,)
        Gap at or below which a run stops [m].
    substeps : int
        ETDRK4 steps per sample period.
    vf : float
        Blood velocity [m/s] seen by the true plants (the controller assumes 0).
    with_history : bool
        Keep per-sample arrays (else only what the statistics need).

    Returns
    -------
    dict
        ``x, x_meas, u_cmd, u, saturated`` arrays (R, N+1, ...), ``alive_until``
        (number of samples each run reached), ``contact_time``, ``contact_gap``.
    """
    x = np.array(np.atleast_2d(x0), float)
    R = x.shape[0]
    n = plan.t.size
    noise = np.asarray(noise, float)
    if noise.shape != (R, n, 4):
        raise ValueError(f"noise shape {noise.shape} must be {(R, n, 4)}")
    contact = np.broadcast_to(np.asarray(contact_distance, float), (R,))
    stepper = ETDStepper(params, plan.sample_time / substeps)
    xs = np.full((R, n, 4), np.nan)
    meas = np.full((R, n, 4), np.nan)
    ucmd = np.full((R, n), np.nan)
    ua = np.full((R, n), np.nan)
    sat = np.zeros((R, n), bool)
    alive = np.ones(R, bool)
    reached = np.full(R, n, int)
    t_contact = np.full(R, np.nan)
    g_contact = np.full(R, np.nan)
    for k in range(n):
        xs[:, k] = x
        m = x + noise[:, k]
        u = plan.u_ref[k] + (m - plan.x_ref[k]) @ plan.K[k]
        u_a, s = _limit(u, plan.u_max)
        meas[:, k], ucmd[:, k], ua[:, k], sat[:, k] = m, u, u_a, s
        if k == n - 1:
            break
        x_start = x
        for _ in range(substeps):
            x = stepper.step(x, u_a, vf)
        gap = x[:, 0] - x[:, 1]
        bad = alive & ~(np.isfinite(gap) & (gap > contact) & np.all(np.isfinite(x), axis=1))
        if bad.any():
            for r in np.flatnonzero(bad):
                p = _row_params(params, r)
                tc = _locate_contact(p, x_start[r], u_a[r], plan.t[k], plan.sample_time,
                                     contact[r])
                t_contact[r] = tc
                g_contact[r] = contact[r]
                reached[r] = k + 1
            alive &= ~bad
            x = np.where(alive[:, None], x, x_start)
            if not alive.any():
                break
        # dead runs keep their last state frozen (never used again)
    for r in range(R):
        if reached[r] < n:
            xs[r, reached[r]:] = np.nan
            meas[r, reached[r]:] = np.nan
            ucmd[r, reached[r]:] = np.nan
            ua[r, reached[r]:] = np.nan
    return {"x": xs, "x_meas": meas, "u_cmd": ucmd, "u": ua, "saturated": sat,
            "alive_until": reached, "contact_time": t_contact, "contact_gap": g_contact}


def _row_params(params, r):
    a, alpha, e = coefficient_arrays(params)
    a, alpha, e = (np.atleast_2d(v) for v in (a, alpha, e))

    def pick(v):
        return v[r] if v.shape[0] > 1 else v[0]

    return {"a": pick(a), "alpha": pick(alpha), "e": pick(e)}


def measurement_noise(std, n_samples: int, seed: int) -> np.ndarray:
    """Gaussian noise (n_samples, 4) with per-state ``std``, from ``default_rng(seed)``."""
    rng = np.random.default_rng(seed)
    return rng.standard_normal((n_samples, 4)) * np.asarray(std, float)


def simulate(scenario: Scenario, *, plan: LoopPlan | None = None, substeps: int = 2,
             noise_std=None, seed: int | None = None, raise_on_contact: bool = False
             ) -> SimulationResult:
    """The sampled-data closed loop of ``scenario`` (CONTRACT.md section 2).

    Parameters
    ----------
    scenario : Scenario
    plan : LoopPlan, optional
        Precomputed reference and gains (reuse across runs).
    substeps : int
        ETDRK4 steps per controller period.
    noise_std : float or 4 floats, optional
        Override the scenario's measurement noise std.
    seed : int, optional
        Override the scenario's seed.
    raise_on_contact : bool
        Raise :class:`ContactError` (with the partial result) instead of
        returning ``completed = False``.
    """
    sim = scenario.simulation
    plan = prepare_loop(scenario) if plan is None else plan
    std = sim.noise_std if noise_std is None else np.broadcast_to(noise_std, (4,))
    noise = measurement_noise(std, plan.t.size, sim.seed if seed is None else seed)
    out = simulate_batch(plan, scenario.coefficients, np.asarray(sim.x0)[None], noise[None],
                         contact_distance=scenario.coefficients.contact_distance,
                         substeps=substeps)
    m = int(out["alive_until"][0])
    window = sim.stats_window if sim.stats_window is not None else (0.0, sim.duration)
    completed = m == plan.t.size
    if completed:
        message = "completed"
        tc = gc = None
    else:
        tc, gc = float(out["contact_time"][0]), float(out["contact_gap"][0])
        message = (f"robots touch at t = {tc:.6g} s (gap p1 - p2 = {gc * 1e3:.4g} mm "
                   f"<= contact distance); {m} samples kept")
    res = SimulationResult(plan.t[:m], out["x"][0, :m], plan.x_ref[:m], out["x_meas"][0, :m],
                           out["u_cmd"][0, :m], out["u"][0, :m], out["saturated"][0, :m],
                           completed, message, tuple(window), tc, gc)
    if raise_on_contact and not completed:
        raise ContactError(message, tc, gc, partial=res)
    return res


def closed_loop_system(scenario: Scenario, reference: Reference | None = None, *,
                       name: str = "closed_loop"):
    """The continuous-time closed loop plant + controller + saturation, by ``interconnect``.

    Blocks are connected by signal name: plant outputs ``p1 p2 v1 v2`` feed
    the controller, its ``u_cmd`` goes through the saturation to the plant's
    ``u``. External input ``vf`` [m/s]; outputs the state and ``u``.
    """
    import control

    from .backstepping import controller_system, saturation_system
    from .plant import plant_system

    sim, ctl = scenario.simulation, scenario.controller
    if reference is None:
        reference = plan_reference(scenario.coefficients, scenario.gap, scenario.reference.x1,
                                   scenario.reference.v1, sim.duration, u_max=ctl.u_max)
    plant = plant_system(scenario.coefficients)
    ctrl = controller_system(reference, ctl.gains)
    sat = saturation_system(ctl.u_max)
    return control.interconnect(
        [plant, ctrl, sat], inputs=["vf"], outputs=["p1", "p2", "v1", "v2", "u"], name=name)
