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
    "sampled_loop_exponents",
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
    ex = _expm_batch(m)
    return (ex[..., :n, :n], ex[..., :n, n:2 * n], ex[..., :n, 2 * n:3 * n],
            ex[..., :n, 3 * n:])


class ETDStepper:
    """ETDRK4 steps of (6) with the input held, for a batch of plants.

    ``x' = L x + N(x, u)`` with ``L`` the drag part (propagated exactly) and
    ``N = [0, 0, -e1 g + alpha1 u + a1 vf, e2 g + alpha2 u + a2 vf]``,
    ``g = (p1 - p2)^-4``. ``L`` is block diagonal (one ``[[0, 1], [0, -a_i]]``
    block per robot) and ``N`` only acts on the velocities, so each of the
    matrices of the scheme (``e^{hL}``, ``phi_k(hL)``, computed once by
    a vectorised matrix exponential of an augmented matrix) reduces to its
    position-from-velocity and velocity-from-velocity entries: a step is a
    handful of elementwise operations on arrays of shape (R, 2).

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
        mats = {"E": E, "E2": E2, "Q": self.h / 2 * q1,
                "F1": self.h * (p1 - 3 * p2 + 4 * p3), "F2": self.h * 2 * (p2 - 2 * p3),
                "F3": self.h * (4 * p3 - p2)}
        self.matrices = mats
        for name, m in mats.items():  # robot i: position i from velocity i, velocity i from itself
            setattr(self, name + "pv", np.stack([m[..., 0, 2], m[..., 1, 3]], -1))
            setattr(self, name + "vv", np.stack([m[..., 2, 2], m[..., 3, 3]], -1))

    def nonlinear(self, p, u, vf=0.0):
        """Velocity part of N at positions p (R, 2): shape (R, 2)."""
        g = (p[:, 0] - p[:, 1]) ** -4
        out = np.empty_like(p)
        out[:, 0] = -self.e[:, 0] * g + self.alpha[:, 0] * u + self.a[:, 0] * vf
        out[:, 1] = self.e[:, 1] * g + self.alpha[:, 1] * u + self.a[:, 1] * vf
        return out

    def step(self, x, u, vf=0.0):
        """One ETDRK4 step of length h from states x (R, 4) with held inputs u (R,)."""
        p, v = x[:, :2], x[:, 2:]
        nx = self.nonlinear(p, u, vf)
        e2p, e2v = p + self.E2pv * v, self.E2vv * v
        ap, av = e2p + self.Qpv * nx, e2v + self.Qvv * nx
        na = self.nonlinear(ap, u, vf)
        bp = e2p + self.Qpv * na
        nb = self.nonlinear(bp, u, vf)
        m = 2 * nb - nx
        cp = ap + self.E2pv * av + self.Qpv * m
        nc = self.nonlinear(cp, u, vf)
        nab = na + nb
        out = np.empty_like(x)
        out[:, :2] = (p + self.Epv * v + self.F1pv * nx + self.F2pv * nab + self.F3pv * nc)
        out[:, 2:] = (self.Evv * v + self.F1vv * nx + self.F2vv * nab + self.F3vv * nc)
        return out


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
    u_ref : ndarray (M,) or None
        Reference input u_r at the samples [T/m].
    y : ndarray (M, p) or None
        Measurements, with observer-based feedback (``x_meas`` then holds
        the estimates the controller used).
    extra : dict
        JSON-safe extras merged into :meth:`summary`.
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
    u_ref: np.ndarray | None = None
    y: np.ndarray | None = None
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
                   substeps: int = 4, vf=0.0, engine: str = "auto", estimator=None,
                   measurement=None) -> dict:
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
    engine : "auto", "vector" or "scalar"
        "vector" steps all runs together with numpy; "scalar" runs one plant
        in plain floats (far less overhead for a single run); "auto" takes
        "scalar" when R = 1. Both give the same numbers (to rounding).
    estimator : object, optional
        Observer-based feedback (single run only). At each sample the
        controller gets ``x_hat = estimator.update(k, t_k, y_k)`` instead of
        the measurement, then ``estimator.predict(k, u_a)`` is called with the
        held input. ``y_k = H x_k + noise_k``.
    measurement : array_like (p, 4), optional
        H; default the identity (full state). Without an estimator it must
        be the identity (the controller uses the measured state).

    Returns
    -------
    dict
        ``x, x_meas, u_cmd, u, saturated`` arrays (R, N+1, ...), ``alive_until``
        (number of samples each run reached), ``contact_time``, ``contact_gap``.
    """
    x = np.array(np.atleast_2d(x0), float)
    R = x.shape[0]
    n = plan.t.size
    H = np.eye(4) if measurement is None else np.atleast_2d(np.asarray(measurement, float))
    noise = np.asarray(noise, float)
    if noise.shape != (R, n, H.shape[0]):
        raise ValueError(f"noise shape {noise.shape} must be {(R, n, H.shape[0])}")
    contact = np.broadcast_to(np.asarray(contact_distance, float), (R,))
    stepper = ETDStepper(params, plan.sample_time / substeps)
    if engine not in ("auto", "vector", "scalar"):
        raise ValueError(f"engine = {engine!r}: must be 'auto', 'vector' or 'scalar'")
    if estimator is not None:
        if R != 1 or stepper.a.shape[0] != 1:
            raise ValueError("observer-based feedback runs a single plant (R = 1)")
        return _run_estimated(plan, stepper, x[0], noise[0], H, estimator, float(contact[0]),
                              substeps, vf, params)
    if not np.array_equal(H, np.eye(4)):
        raise ValueError("without an estimator the measurement must be the full state")
    if engine == "scalar" or (engine == "auto" and R == 1):
        if R != 1 or stepper.a.shape[0] != 1:
            raise ValueError("engine = 'scalar' runs a single plant (R = 1)")
        return _run_scalar(plan, stepper, x[0], noise[0], float(contact[0]), substeps, vf,
                           params)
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
        d, kk = m - plan.x_ref[k], plan.K[k]
        # explicit sum in a fixed order: the same arithmetic as the scalar path, whatever R
        u = plan.u_ref[k] + (d[:, 0] * kk[0] + d[:, 1] * kk[1] + d[:, 2] * kk[2]
                             + d[:, 3] * kk[3])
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


def _run_scalar(plan, st, x0, noise, contact, substeps, vf, params) -> dict:
    """One closed loop in plain Python floats (same arithmetic as the vector path)."""
    a1, a2 = st.a[0].tolist()
    al1, al2 = st.alpha[0].tolist()
    e1, e2 = st.e[0].tolist()
    (Epv1, Epv2), (Evv1, Evv2) = st.Epv[0].tolist(), st.Evv[0].tolist()
    (E2pv1, E2pv2), (E2vv1, E2vv2) = st.E2pv[0].tolist(), st.E2vv[0].tolist()
    (Qpv1, Qpv2), (Qvv1, Qvv2) = st.Qpv[0].tolist(), st.Qvv[0].tolist()
    (F1pv1, F1pv2), (F1vv1, F1vv2) = st.F1pv[0].tolist(), st.F1vv[0].tolist()
    (F2pv1, F2pv2), (F2vv1, F2vv2) = st.F2pv[0].tolist(), st.F2vv[0].tolist()
    (F3pv1, F3pv2), (F3vv1, F3vv2) = st.F3pv[0].tolist(), st.F3vv[0].tolist()
    vf = float(vf)
    u_max = plan.u_max
    uref, xref, gain, nz = (plan.u_ref.tolist(), plan.x_ref.tolist(), plan.K.tolist(),
                            noise.tolist())
    n = len(uref)
    xs, meas, ucmd, ua, sat = [], [], [], [], []
    p1, p2, v1, v2 = (float(v) for v in x0)
    reached, t_contact, g_contact = n, np.nan, np.nan
    for k in range(n):
        xs.append((p1, p2, v1, v2))
        w = nz[k]
        m1, m2, m3, m4 = p1 + w[0], p2 + w[1], v1 + w[2], v2 + w[3]
        r, kk = xref[k], gain[k]
        u = uref[k] + ((m1 - r[0]) * kk[0] + (m2 - r[1]) * kk[1] + (m3 - r[2]) * kk[2]
                       + (m4 - r[3]) * kk[3])
        if u_max is None:
            u_a, s = u, False
        else:
            scale = max(1.0, abs(u) / u_max)
            u_a, s = u / scale, scale > 1.0
        meas.append((m1, m2, m3, m4))
        ucmd.append(u)
        ua.append(u_a)
        sat.append(s)
        if k == n - 1:
            break
        start = (p1, p2, v1, v2)
        c1 = al1 * u_a + a1 * vf
        c2 = al2 * u_a + a2 * vf
        ok = True
        for _ in range(substeps):
            g = (p1 - p2) ** -4
            n1, n2 = -e1 * g + c1, e2 * g + c2
            e2p1, e2p2, e2v1, e2v2 = p1 + E2pv1 * v1, p2 + E2pv2 * v2, E2vv1 * v1, E2vv2 * v2
            ap1, ap2 = e2p1 + Qpv1 * n1, e2p2 + Qpv2 * n2
            av1, av2 = e2v1 + Qvv1 * n1, e2v2 + Qvv2 * n2
            g = (ap1 - ap2) ** -4
            na1, na2 = -e1 * g + c1, e2 * g + c2
            bp1, bp2 = e2p1 + Qpv1 * na1, e2p2 + Qpv2 * na2
            g = (bp1 - bp2) ** -4
            nb1, nb2 = -e1 * g + c1, e2 * g + c2
            q1, q2 = 2 * nb1 - n1, 2 * nb2 - n2
            cp1, cp2 = ap1 + E2pv1 * av1 + Qpv1 * q1, ap2 + E2pv2 * av2 + Qpv2 * q2
            gap = cp1 - cp2
            if not gap > 0:
                ok = False
                break
            g = gap ** -4
            nc1, nc2 = -e1 * g + c1, e2 * g + c2
            s1, s2 = na1 + nb1, na2 + nb2
            p1, p2, v1, v2 = (p1 + Epv1 * v1 + F1pv1 * n1 + F2pv1 * s1 + F3pv1 * nc1,
                              p2 + Epv2 * v2 + F1pv2 * n2 + F2pv2 * s2 + F3pv2 * nc2,
                              Evv1 * v1 + F1vv1 * n1 + F2vv1 * s1 + F3vv1 * nc1,
                              Evv2 * v2 + F1vv2 * n2 + F2vv2 * s2 + F3vv2 * nc2)
            if not (p1 - p2 > 0):
                ok = False
                break
        if not ok or not (p1 - p2 > contact) or not all(
                np.isfinite((p1, p2, v1, v2))):
            t_contact = _locate_contact(_row_params(params, 0), np.array(start), u_a,
                                        plan.t[k], plan.sample_time, contact)
            g_contact = contact
            reached = k + 1
            break
    full = np.full((n, 4), np.nan)
    out = {}
    for key, rows in (("x", xs), ("x_meas", meas)):
        arr = full.copy()
        arr[: len(rows)] = rows
        out[key] = arr[None]
    for key, vals, fill in (("u_cmd", ucmd, np.nan), ("u", ua, np.nan), ("saturated", sat, 0)):
        arr = np.full(n, fill, dtype=bool if key == "saturated" else float)
        arr[: len(vals)] = vals
        out[key] = arr[None]
    out["x"][0, reached:] = np.nan
    out["alive_until"] = np.array([reached])
    out["contact_time"] = np.array([t_contact])
    out["contact_gap"] = np.array([g_contact])
    return out


def _run_estimated(plan, st, x0, noise, H, estimator, contact, substeps, vf, params) -> dict:
    """One closed loop with observer-based feedback (numpy per step; clarity over speed)."""
    n = plan.t.size
    p = H.shape[0]
    xs = np.full((n, 4), np.nan)
    est = np.full((n, 4), np.nan)
    ys = np.full((n, p), np.nan)
    ucmd = np.full(n, np.nan)
    ua = np.full(n, np.nan)
    sat = np.zeros(n, bool)
    x = np.asarray(x0, float)[None]
    reached, t_contact, g_contact = n, np.nan, np.nan
    for k in range(n):
        xs[k] = x[0]
        y = H @ x[0] + noise[k]
        xh = np.asarray(estimator.update(k, plan.t[k], y), float)
        u = plan.u_ref[k] + (xh - plan.x_ref[k]) @ plan.K[k]
        u_a, s = _limit(np.array([u]), plan.u_max)
        ys[k], est[k], ucmd[k], ua[k], sat[k] = y, xh, u, u_a[0], s[0]
        if k == n - 1:
            break
        estimator.predict(k, float(u_a[0]))
        start = x[0].copy()
        for _ in range(substeps):
            x = st.step(x, u_a, vf)
        gap = x[0, 0] - x[0, 1]
        if not (np.isfinite(gap) and gap > contact and np.all(np.isfinite(x))):
            t_contact = _locate_contact(_row_params(params, 0), start, float(u_a[0]),
                                        plan.t[k], plan.sample_time, contact)
            g_contact = contact
            reached = k + 1
            break
    for arr in (xs, est, ys, ucmd, ua):
        arr[reached:] = np.nan
    return {"x": xs[None], "x_meas": est[None], "y": ys[None], "u_cmd": ucmd[None],
            "u": ua[None], "saturated": sat[None], "alive_until": np.array([reached]),
            "contact_time": np.array([t_contact]), "contact_gap": np.array([g_contact])}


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


def simulate(scenario: Scenario, *, plan: LoopPlan | None = None, substeps: int = 4,
             noise_std=None, seed: int | None = None, raise_on_contact: bool = False,
             estimator=None, measurement=None, measurement_std=None,
             vf: float = 0.0) -> SimulationResult:
    """The sampled-data closed loop of ``scenario`` (CONTRACT.md section 2).

    The controller (reference, u_r, gains) is designed on
    ``scenario.coefficients``; the plant integrated is
    ``scenario.plant_coefficients`` (the ``[truth]`` table when present).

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
    estimator : object, optional
        Observer-based feedback, see :func:`simulate_batch`; ``x_meas`` of
        the result then holds the estimates and ``y`` the measurements.
    measurement : array_like (p, 4), optional
        Measurement matrix H for the estimator (default identity).
    measurement_std : float or p floats, optional
        Measurement noise std of y [m or m/s] (default: ``noise_std`` of the
        scenario's first p states).
    vf : float
        Blood velocity [m/s] acting on the true plant (the controller's model
        assumes 0).
    """
    sim = scenario.simulation
    plan = prepare_loop(scenario) if plan is None else plan
    seed = sim.seed if seed is None else seed
    if measurement is None:
        std = sim.noise_std if noise_std is None else np.broadcast_to(noise_std, (4,))
        noise = measurement_noise(std, plan.t.size, seed)
    else:
        H = np.atleast_2d(np.asarray(measurement, float))
        std = (np.asarray(sim.noise_std)[: H.shape[0]] if measurement_std is None
               else np.broadcast_to(measurement_std, (H.shape[0],)))
        noise = np.random.default_rng(seed).standard_normal((plan.t.size, H.shape[0])) * std
    plant = scenario.plant_coefficients  # the true plant ([truth]) or the model
    out = simulate_batch(plan, plant, np.asarray(sim.x0)[None], noise[None],
                         contact_distance=plant.contact_distance,
                         substeps=substeps, estimator=estimator, measurement=measurement,
                         vf=vf)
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
                           completed, message, tuple(window), tc, gc, plan.u_ref[:m],
                           out["y"][0, :m] if "y" in out else None)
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


def _expm_batch(m: np.ndarray, order: int = 14) -> np.ndarray:
    """Matrix exponentials of a large batch of small matrices (..., n, n).

    Scaling and squaring with a Taylor polynomial, vectorised across the batch
    (scipy's expm loops over the batch in Python, which is slow for 10^4+
    matrices). With the scaled norm <= 1/2, order 14 truncates below 1e-16.
    """
    norm = np.max(np.sum(np.abs(m), axis=-1))  # largest inf-norm over the batch
    squarings = max(0, int(np.ceil(np.log2(max(norm, 1e-300) / 0.5)))) if norm > 0.5 else 0
    a = m / 2.0**squarings
    n = m.shape[-1]
    out = np.broadcast_to(np.eye(n), m.shape).copy()
    term = out.copy()
    for j in range(1, order + 1):
        term = term @ a / j
        out = out + term
    for _ in range(squarings):
        out = out @ out
    return out


def sampled_loop_exponents(plan: LoopPlan, *, window: float | None = None) -> dict:
    """Lyapunov exponents [1/s] of the linearized sampled-data loop along the reference.

    Per sample, the error ``dx_k = x_k - x_r(t_k)`` of the loop linearized
    along the reference (no saturation, no noise) obeys
    ``dx_{k+1} = (Phi_k + Gamma_k K_k) dx_k`` with ``Phi_k = e^{A(t_k) Ts}`` and
    ``Gamma_k = int_0^Ts e^{A(t_k) s} ds B`` (A frozen over the period). The
    exponents are the growth rates of that product (QR re-orthonormalised at
    every sample). A positive largest exponent means the sampled loop is
    unstable at this controller period even though the continuous design is
    stable: choose a smaller Ts.

    Returns
    -------
    dict
        ``exponents`` (4, descending) over the whole horizon and, with
        ``window`` [s], ``t`` and ``largest`` per window.
    """
    from .linearization import input_matrix_jet, state_matrix_jet

    ref = plan.reference
    c = ref.coefficients
    t = plan.t[:-1]
    a = state_matrix_jet(c, ref.gap.jet(t, 0))[0]
    b = input_matrix_jet(c, 0, t.size)[0]
    aug = np.zeros((t.size, 5, 5))
    aug[:, :4, :4] = a * plan.sample_time
    aug[:, :4, 4:] = b * plan.sample_time
    ex = _expm_batch(aug)
    step = ex[:, :4, :4] + ex[:, :4, 4:] @ plan.K[:-1, None, :]
    # QR re-orthonormalisation every `block` samples (products of a few steps cannot overflow)
    block = 8
    q = np.eye(4)
    logs = np.zeros((t.size, 4))
    for k0 in range(0, t.size, block):
        m = q
        for k in range(k0, min(k0 + block, t.size)):
            m = step[k] @ m
        q, r = np.linalg.qr(m)
        d = np.abs(np.diag(r))
        logs[k0] = np.log(np.where(d > 0, d, np.finfo(float).tiny))
    span = t.size * plan.sample_time
    out = {"exponents": sorted((logs.sum(axis=0) / span).tolist(), reverse=True),
           "sample_time": plan.sample_time}
    if window is not None:
        m = max(1, int(round(window / plan.sample_time)))
        starts = np.arange(0, t.size - m + 1, m)
        out["t"] = (t[starts]).tolist()
        out["largest"] = [float(np.max(logs[s:s + m].sum(axis=0)) / (m * plan.sample_time))
                          for s in starts]
    return out
