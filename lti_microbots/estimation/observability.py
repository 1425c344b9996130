"""Observability of the linearization (8) along the reference, per measurement model.

:func:`observability_profile`, :func:`analyze_observability`: the dual
Silverman-Meadows matrix ``O(t)`` (:func:`lti_microbots.ltv.system.observability_matrix_ltv`,
exact jets), its rank and a *scale-free* condition number (the condition
number after Ruiz row/column equilibration, which does not depend on the units
of states, outputs or time), and finite-horizon Gramians: the observability
Gramian over the whole horizon and, weighted by the measurement noise, the
Cramer-Rao bound on the state at the end of sliding windows (in m and m/s:
the best std any estimator could reach from that window's samples).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..ltv.gramians import GramianResult, observability_gramian
from ..ltv.linearization import linearize_reference, state_matrix_jet
from ..ltv.system import LTVSystem, observability_matrix_ltv
from ..model.parameters import Coefficients
from ..numerics import jets
from ..planning.trajectory import Reference, describe_times
from .ekf import expm_small
from .filter_design import FilterDesign
from .measurement import MODEL_DEFINITIONS, MeasurementModel, check_model_name

__all__ = ["observability_matrices", "equilibrated_condition", "ObservabilityProfile",
           "observability_profile", "unobservable_warning", "WEAK_FRACTION",
           "observer_warnings", "sampled_information", "EARLY_SAMPLES", "CramerRaoBounds",
           "crlb_bounds", "crlb_std", "ModelObservability", "ObservabilityAnalysis",
           "analyze_observability"]


def observability_matrices(coefficients: Coefficients, f_jet, H, *,
                           estimate_vf: bool = False) -> np.ndarray:
    """Dual Silverman-Meadows matrices ``O(t)`` of (8) with output ``H x``.

    Parameters
    ----------
    coefficients : Coefficients
        The plant model.
    f_jet : array_like (order + 1, N)
        Jet of the reference gap [m, m/s, ...] at N times, order >= n - 1.
    H : array_like (p, 4)
        Output matrix.
    estimate_vf : bool, optional
        The state is ``[p1, p2, v1, v2, vf]`` (vf constant), n = 5.

    Returns
    -------
    numpy.ndarray (N, n p, n)
        ``O(t)`` at the N times (mixed SI units per row).
    """
    f_jet = np.asarray(f_jet, float)
    A = state_matrix_jet(coefficients, f_jet)
    n = 5 if estimate_vf else 4
    if estimate_vf:
        A5 = np.zeros(A.shape[:-2] + (5, 5))
        A5[..., :4, :4] = A
        A5[0, :, 2, 4] = coefficients.a[0]
        A5[0, :, 3, 4] = coefficients.a[1]
        A = A5
    H = np.atleast_2d(np.asarray(H, float))
    Hn = np.zeros((H.shape[0], n))
    Hn[:, :4] = H
    C = jets.constant(np.broadcast_to(Hn, (f_jet.shape[1],) + Hn.shape), jets.order(f_jet))
    return observability_matrix_ltv(A, C)


def _ruiz(M, iterations: int = 30) -> np.ndarray:
    """Ruiz equilibration: rows and columns scaled until their max-norms are ~1 (batched)."""
    M = np.array(M, float)
    for _ in range(iterations):
        r = np.sqrt(np.max(np.abs(M), axis=-1, keepdims=True))
        c = np.sqrt(np.max(np.abs(M), axis=-2, keepdims=True))
        M = M / np.where(r > 0, r, 1.0) / np.where(c > 0, c, 1.0)
    return M


def equilibrated_condition(obs, tol: float = 1e-10):
    """Rank and scale-free condition number of matrices ``obs``.

    Rows and columns are first equilibrated (Ruiz), which removes the units
    of the outputs, of their time derivatives and of the states: the figure
    is invariant to any choice of units.

    Parameters
    ----------
    obs : array_like (..., m, n)
        The matrices.
    tol : float, optional
        Rank tolerance relative to the largest singular value.

    Returns
    -------
    rank : numpy.ndarray of int (...)
        Singular values above ``tol`` times the largest.
    condition : numpy.ndarray (...)
        Equilibrated condition number (``inf`` when rank-deficient).
    singular_values : numpy.ndarray (..., min(m, n))
        Of the equilibrated matrices.
    """
    s = np.linalg.svd(_ruiz(obs), compute_uv=False)
    rank = np.sum(s > tol * s[..., :1], axis=-1)
    with np.errstate(divide="ignore"):
        cond = np.where(rank == s.shape[-1], s[..., 0] / s[..., -1], np.inf)
    return rank, cond, s


@dataclass(frozen=True, eq=False)
class ObservabilityProfile:
    """Rank and conditioning of ``O(t)`` for one measurement model along a time grid.

    Made by :func:`observability_profile`, one per model of a sensing comparison.

    Attributes
    ----------
    model : str
        Measurement model name.
    t : numpy.ndarray (N,)
        Times [s].
    rank : numpy.ndarray of int (N,)
        Rank of ``O(t)``.
    condition : numpy.ndarray (N,)
        Equilibrated condition number (inf where rank-deficient).
    n : int
        State dimension (5 with vf).
    """

    model: str
    t: np.ndarray
    rank: np.ndarray
    condition: np.ndarray
    n: int

    @property
    def observable(self) -> bool:
        """Full rank at every sample."""
        return bool(np.all(self.rank == self.n))

    @property
    def deficient_times(self) -> str:
        """Where the rank drops (``describe_times`` wording, "never" when observable)."""
        return describe_times(self.t, self.rank < self.n)

    def worst(self) -> tuple[float, float]:
        """Largest condition number and the time it occurs.

        Returns
        -------
        condition : float
            The largest equilibrated condition number.
        time : float
            Where it occurs [s].
        """
        k = int(np.argmax(self.condition))
        return float(self.condition[k]), float(self.t[k])


def observability_profile(coefficients: Coefficients, gap, t, model, *,
                          estimate_vf: bool = False) -> ObservabilityProfile:
    """Rank and equilibrated condition of ``O(t)`` at the times ``t`` for ``model``.

    Parameters
    ----------
    coefficients : Coefficients
        The plant model.
    gap : TimeFunction
        The reference gap f(t) [m] (exact jets).
    t : array_like (N,)
        Times [s].
    model : MeasurementModel or str
        The measurement model or its name.
    estimate_vf : bool, optional
        Profile of the state augmented with vf.

    Returns
    -------
    ObservabilityProfile
        Rank and condition at the N times.

    Raises
    ------
    InputError
        Unknown model name.
    """
    t = np.atleast_1d(np.asarray(t, float))
    name = model if isinstance(model, str) else model.name
    H = MODEL_DEFINITIONS[check_model_name("model", name)][0]
    n = 5 if estimate_vf else 4
    obs = observability_matrices(coefficients, gap.jet(t, n - 1), H, estimate_vf=estimate_vf)
    rank, cond, _ = equilibrated_condition(obs)
    return ObservabilityProfile(name, t, rank, cond, n)


def unobservable_warning(reference: Reference, model, t, *,
                         estimate_vf: bool = False) -> str | None:
    """A warning naming the times where ``model`` makes (8) unobservable.

    Parameters
    ----------
    reference : Reference
        The planned reference.
    model : MeasurementModel or str
        The measurement model or its name.
    t : array_like (N,)
        Times checked [s].
    estimate_vf : bool, optional
        Check the state augmented with vf.

    Returns
    -------
    str or None
        The warning, or None when observable at every time.
    """
    prof = observability_profile(reference.coefficients, reference.gap, t, model,
                                 estimate_vf=estimate_vf)
    if prof.observable:
        return None
    what = "[p1, p2, v1, v2, vf]" if estimate_vf else "[p1, p2, v1, v2]"
    return (f"measurement model '{prof.model}' leaves the linearization along the reference "
            f"unobservable (rank of the observability matrix {int(prof.rank.min())} < "
            f"{prof.n} for {what}) at {prof.deficient_times}: the filter cannot correct an error "
            "in the unobservable direction, and a loop closed on it may diverge")


#: A position whose Cramer-Rao std over a window exceeds this fraction of the smallest
#: reference gap is reported as weakly observable.
WEAK_FRACTION = 0.1


def observer_warnings(reference: Reference, design: FilterDesign, *,
                      windows: int = 5) -> list[str]:
    """Warnings before running an EKF with ``design`` along ``reference``.

    * rank: where the linearization is unobservable (:func:`unobservable_warning`,
      times named; then nothing else is checked);
    * weak: where the Cramer-Rao std of a position from a ``duration / 10``
      window of samples exceeds ``WEAK_FRACTION`` of the smallest reference gap
      (observable on paper, but the data cannot place the robot).

    Parameters
    ----------
    reference : Reference
        The planned reference.
    design : FilterDesign
        The filter (its measurement model and Ts).
    windows : int, optional
        Number of windows checked for the weak case.

    Returns
    -------
    list of str
        The warnings (empty when none applies).
    """
    out = []
    t = np.linspace(0.0, reference.duration, 501)
    msg = unobservable_warning(reference, design.measurement, t, estimate_vf=design.estimate_vf)
    if msg:
        return [msg]
    ts = design.sample_time
    window = max(ts, np.floor(reference.duration / 10 / ts) * ts)
    last = max(0.0, reference.duration - window)
    starts = np.rint(np.linspace(0.0, last, windows) / ts) * ts
    std, _ = crlb_std(sampled_information(reference, design.measurement, ts, starts, window))
    gap = float(np.min(reference.gap.jet(t, 0)[0]))
    weak = np.any(std[:, :2] > WEAK_FRACTION * gap, axis=1)
    if weak.any():
        worst = np.max(std[:, :2], axis=0)
        out.append(
            f"measurement model '{design.measurement.name}' observes the robots only weakly: "
            f"from {window:.3g} s of samples the Cramer-Rao std of (p1, p2) reaches "
            f"({std_mm_text(worst[0])}, {std_mm_text(worst[1])}) mm, more than "
            f"{WEAK_FRACTION:g} x the smallest reference gap ({gap * 1e3:.3g} mm), "
            "for windows starting at "
            + ", ".join(f"{v:.3g}" for v in starts[weak]) + " s")
    return out


def std_mm_text(v) -> str:
    """A std [m] in mm to 3 digits; ``not resolved`` for None or NaN, ``inf`` when infinite."""
    if v is None or np.isnan(v):
        return "not resolved"
    return "inf" if not np.isfinite(v) else f"{v * 1e3:.3g}"


def _gramian_system(reference, H):
    base = linearize_reference(reference)
    return LTVSystem(base.A, np.zeros((4, 1)), C=H, inputs=1, states=4, name="observed")


def sampled_information(reference: Reference, model: MeasurementModel, sample_time: float,
                        starts, window: float, *, early: int | None = None):
    """Square-root Fisher information of ``x(t0)`` from the samples of ``[t0, t0 + window]``.

    The information is ``J(t0) = sum_k Phi_k^T H^T R^-1 H Phi_k`` over the
    samples ``t_k = t0 + k Ts`` of the window, ``Phi_k = F_{k-1} ... F_0`` with
    ``F_j = expm(A(t_j) Ts)`` of the linearization (8) along the reference:
    the discrete observability Gramian weighted by the noise, exact for sampled
    measurements of the linearized system with A frozen over each period. Its
    inverse bounds the covariance of any unbiased estimate of ``x(t0)``
    (Cramer-Rao). It is accumulated as an upper-triangular factor ``U`` with
    ``J = U^T U`` (a QR update per sample), which keeps the figures exact when
    ``J`` spans more decades than a double holds (sim1 has an unstable mode).

    Parameters
    ----------
    reference : Reference
        The planned reference (its coefficients and gap).
    model : MeasurementModel
        What is measured, with its noise std (the weight R^-1).
    sample_time : float
        Ts [s].
    starts : array_like (W,)
        Window starts t0 [s] (rounded to the sample grid).
    window : float
        Window length [s].
    early : int, optional
        Also return the factor of the first ``early`` samples only, whose
        bound is a valid upper bound of the whole window's (information only
        grows).

    Returns
    -------
    U : numpy.ndarray (W, 4, 4)
        Factor of the information of ``x(t0)`` (SI).
    U_early : numpy.ndarray (W, 4, 4)
        Only with ``early``: the factor of the first samples (then the
        function returns the pair ``(U, U_early)``).
    """
    c = reference.coefficients
    starts = np.atleast_1d(np.asarray(starts, float))
    steps = int(round(window / sample_time))
    k0 = np.rint(starts / sample_time).astype(int)
    grid = (np.arange(int(k0.max()) + steps + 1)) * sample_time
    A = state_matrix_jet(c, reference.gap.jet(grid, 0))[0]
    F = expm_small(A * sample_time)
    Hw = model.H / model.std[:, None]
    Phi = np.broadcast_to(np.eye(4), (starts.size, 4, 4)).copy()
    U = np.zeros((starts.size, 4, 4))
    U_early = None
    for j in range(steps + 1):
        U = np.linalg.qr(np.concatenate([U, Hw @ Phi], axis=-2), mode="r")
        Phi = F[k0 + j] @ Phi
        if early is not None and j + 1 == min(int(early), steps + 1):
            U_early = U.copy()
    return U if early is None else (U, U_early)


#: Samples whose information gives the upper bound of an unresolved Cramer-Rao std.
EARLY_SAMPLES = 20


@dataclass(frozen=True, eq=False)
class CramerRaoBounds:
    """Cramer-Rao std of each state with its resolution (:func:`crlb_bounds`).

    Attributes
    ----------
    std : numpy.ndarray (batch, n)
        The std [SI] where resolved, NaN where not.
    lower : numpy.ndarray (batch, n)
        Lower bound of the std [SI].
    upper : numpy.ndarray (batch, n)
        Upper bound [SI] (``inf`` when nothing bounds it: e.g. an exactly
        unobservable direction).
    resolved : numpy.ndarray of bool (batch, n)
        The bracket is within 10 %.
    """

    std: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    resolved: np.ndarray


def crlb_bounds(U, samples: int, U_early=None) -> CramerRaoBounds:
    """Cramer-Rao std of each state with its resolution, from the factor ``J = U^T U``.

    The factor is accumulated by ``samples`` QR updates of products of
    ``expm`` matrices: its column-scaled singular values carry an error of
    about ``delta = 4 n samples eps`` times the largest. Each std is bracketed
    by moving every singular value by ``+-delta`` (and, from above, by the
    bound of the first samples ``U_early`` when given, since information only
    grows with samples); it is *resolved* when the bracket is within 10 %.

    Parameters
    ----------
    U : array_like (batch, n, n)
        Factor of the information (:func:`sampled_information`).
    samples : int
        Number of samples accumulated in ``U``.
    U_early : array_like (batch, n, n), optional
        Factor of the first samples only.

    Returns
    -------
    CramerRaoBounds
        The std, its bracket and whether it is resolved.
    """
    U = np.asarray(U, float)
    n = U.shape[-1]
    delta = 4.0 * n * max(int(samples), 1) * np.finfo(float).eps

    def bracket(V_U):
        d = np.linalg.norm(V_U, axis=-2)
        d = np.where(d > 0, d, 1.0)
        _, sv, Vt = np.linalg.svd(V_U / d[..., None, :])
        V2 = np.swapaxes(Vt, -1, -2) ** 2
        top = sv[..., :1]
        lo_sv = np.maximum(sv - delta * top, 0.0)
        hi_sv = sv + delta * top
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_lo = np.where(lo_sv > 0, 1.0 / np.where(lo_sv > 0, lo_sv, 1.0) ** 2, np.inf)
            var_hi = np.einsum("...ij,...j->...i", V2, inv_lo)
            var_hi = np.where(np.isnan(var_hi), np.inf, var_hi)
        var_lo = np.einsum("...ij,...j->...i", V2, 1.0 / hi_sv**2)
        return np.sqrt(var_lo) / d, np.sqrt(var_hi) / d

    lower, upper = bracket(U)
    if U_early is not None:
        _, up_early = bracket(np.asarray(U_early, float))
        upper = np.minimum(upper, up_early)
    resolved = np.isfinite(upper) & (upper <= 1.1 * lower)
    std = np.where(resolved, 0.5 * (lower + upper), np.nan)
    return CramerRaoBounds(std, lower, upper, resolved)


def crlb_std(U, rel_tol: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """Cramer-Rao std ``sqrt(diag(J^-1))`` and the scaled condition number of ``J = U^T U``.

    The columns of ``U`` are scaled to unit norm first (``J`` to unit
    diagonal: the figure does not depend on the state units); singular values
    of the scaled factor below ``rel_tol`` times the largest count as zero,
    and the states touching that null space get an infinite std
    (unobservable from those samples). Batched over leading axes.

    Parameters
    ----------
    U : array_like (..., n, n)
        Factor of the information ``J = U^T U`` (:func:`sampled_information`).
    rel_tol : float, optional
        Relative tolerance on the scaled singular values.

    Returns
    -------
    std : numpy.ndarray (..., n)
        Cramer-Rao std of each state [SI] (inf: unobservable).
    condition : numpy.ndarray (...)
        Condition number of the scaled ``J`` (inf when singular).
    """
    U = np.asarray(U, float)
    d = np.linalg.norm(U, axis=-2)
    d = np.where(d > 0, d, 1.0)
    _, sv, Vt = np.linalg.svd(U / d[..., None, :])
    good = sv > rel_tol * sv[..., :1]
    inv = np.where(good, 1.0 / np.where(good, sv, 1.0), 0.0)
    V = np.swapaxes(Vt, -1, -2)
    var = np.einsum("...ij,...j->...i", V**2, inv**2)
    null = np.einsum("...ij,...j->...i", np.abs(V), ~good) > 1e-6
    std = np.where(null, np.inf, np.sqrt(var) / d)
    with np.errstate(divide="ignore"):
        cond = np.where(good.all(axis=-1), (sv[..., 0] / sv[..., -1]) ** 2, np.inf)
    return std, cond


@dataclass(frozen=True, eq=False)
class ModelObservability:
    """The observability figures of one measurement model (:func:`analyze_observability`).

    Attributes
    ----------
    profile : ObservabilityProfile
        Rank and equilibrated condition of ``O(t)`` on the time grid.
    std : numpy.ndarray (p,)
        The model's noise std [m or m/s] (the weight of the information).
    gramian : GramianResult or None
        Continuous observability Gramian of ``y = H x`` on [0, T] (states in
        mm and mm/s, :func:`lti_microbots.ltv.gramians.observability_gramian`);
        None without ``gramians``. Likewise for the fields below.
    crlb_x0 : numpy.ndarray (4,) or None
        Cramer-Rao std of x(0) from all samples of [0, T] [m, m, m/s, m/s]
        (NaN where not resolved).
    crlb_x0_bounds : CramerRaoBounds or None
        Its bracket.
    info_condition_x0 : float or None
        Scaled condition number of that information.
    sliding_crlb : numpy.ndarray (W, 4) or None
        Cramer-Rao std of x(t0) from the samples of each window
        ``[t0, t0 + window]`` [SI].
    sliding_crlb_bounds : CramerRaoBounds or None
        Its bracket.
    sliding_condition : numpy.ndarray (W,) or None
        Scaled condition number per window.
    warnings : tuple of str
        Unresolved Gramian eigenvalues or Cramer-Rao stds, in words.
    """

    profile: ObservabilityProfile
    std: np.ndarray
    gramian: GramianResult | None = None
    crlb_x0: np.ndarray | None = None
    crlb_x0_bounds: CramerRaoBounds | None = None
    info_condition_x0: float | None = None
    sliding_crlb: np.ndarray | None = None
    sliding_crlb_bounds: CramerRaoBounds | None = None
    sliding_condition: np.ndarray | None = None
    warnings: tuple[str, ...] = ()


@dataclass(frozen=True, eq=False)
class ObservabilityAnalysis:
    """Observability of (8) along a reference for several measurement models.

    Attributes
    ----------
    t : numpy.ndarray (N,)
        Time grid of the profiles [s].
    window : float
        Sliding-window length [s] (a whole number of periods).
    sample_time : float
        Ts [s], the measurement period.
    starts : numpy.ndarray (W,)
        Window starts t0 [s].
    estimate_vf : bool
        Profiles of the state augmented with vf.
    models : dict of str to ModelObservability
        The figures per model name, in the order given.
    """

    t: np.ndarray
    window: float
    sample_time: float
    starts: np.ndarray
    estimate_vf: bool
    models: dict[str, ModelObservability]


def analyze_observability(reference: Reference, models, *, sample_time: float,
                          points: int = 501, window: float | None = None, windows: int = 21,
                          estimate_vf: bool = False, gramians: bool = True,
                          rtol: float = 1e-12) -> ObservabilityAnalysis:
    """Observability of (8) along ``reference`` for each measurement model.

    Parameters
    ----------
    reference : Reference
        The planned reference.
    models : sequence of MeasurementModel
        With their noise std (which weights the information figures).
    sample_time : float
        Ts [s], the measurement period.
    points : int
        Samples of O(t) on [0, duration].
    window : float, optional
        Sliding-window length [s] (default duration / 10).
    windows : int
        Number of sliding windows (starts evenly spaced on [0, duration - window]).
    estimate_vf : bool
        Profiles of the state augmented with vf.
    gramians : bool
        Compute the Gramians and information figures (the slower part).
    rtol : float
        Tolerance of the continuous Gramian (LSODA).

    Returns
    -------
    ObservabilityAnalysis
        The grid, the windows and, per model, a :class:`ModelObservability`.

    Examples
    --------
    >>> from lti_microbots import load_scenario
    >>> from lti_microbots.estimation.filter_design import design_filter
    >>> from lti_microbots.estimation.observability import analyze_observability
    >>> from lti_microbots.engine.simulation import scenario_reference
    >>> s = load_scenario("sim1").with_simulation(duration=0.05, stats_window=(0.0, 0.05))
    >>> m = design_filter(s, measure="single").measurement
    >>> res = analyze_observability(scenario_reference(s), [m], sample_time=1e-3,
    ...                             points=11, gramians=False)
    >>> res.models["single"].profile.observable    # p1 alone observes (8)
    True
    """
    T = reference.duration
    t = np.linspace(0.0, T, int(points))
    window = T / 10 if window is None else float(window)
    steps = max(1, int(round(window / sample_time)))
    window = steps * sample_time
    last = max(0.0, T - window)
    starts = np.linspace(0.0, last, int(windows)) if windows > 1 and last > 0 else np.zeros(1)
    starts = np.rint(starts / sample_time) * sample_time
    out = {}
    for m in models:
        profile = observability_profile(reference.coefficients, reference.gap, t, m,
                                        estimate_vf=estimate_vf)
        std = np.asarray(m.std, float)
        if not gramians:
            out[m.name] = ModelObservability(profile, std)
            continue
        gram = observability_gramian(_gramian_system(reference, m.H), 0.0, T,
                                     ivp_method="LSODA", rtol=rtol, scaling=[1e-3] * 4)
        horizon = (int(np.floor(T / sample_time + 1e-9))) * sample_time
        n_all = int(round(horizon / sample_time)) + 1
        U0, U0e = sampled_information(reference, m, sample_time, [0.0], horizon,
                                      early=EARLY_SAMPLES)
        b0 = crlb_bounds(U0, n_all, U0e)
        _, cond0 = crlb_std(U0)
        b0 = CramerRaoBounds(b0.std[0], b0.lower[0], b0.upper[0], b0.resolved[0])
        Us, Use = sampled_information(reference, m, sample_time, starts, window,
                                      early=EARLY_SAMPLES)
        bs = crlb_bounds(Us, steps + 1, Use)
        _, cond = crlb_std(Us)
        warnings = (_resolution_warnings(m.name, gram)
                    + _crlb_warnings(m.name, b0, "of x(0) from all samples")
                    + _crlb_warnings(m.name, bs, "from a window"))
        out[m.name] = ModelObservability(profile, std, gram, b0.std, b0, float(cond0[0]),
                                         bs.std, bs, cond, tuple(warnings))
    return ObservabilityAnalysis(t, window, sample_time, starts, estimate_vf, out)


def _resolution_warnings(model: str, g) -> list[str]:
    if g.all_resolved:
        return []
    k = int(np.sum(~np.asarray(g.resolved)))
    return [f"measurement model '{model}': {k} of the {len(g.resolved)} eigenvalues of the "
            f"observability Gramian on [{g.t0:.4g}, {g.t1:.4g}] s are not resolved (smallest < "
            f"{g.eigenvalue_upper_bounds[0]:.3g}, states in mm and mm/s); condition number "
            f"{g.condition_text()}"]


def _crlb_warnings(model: str, bounds: CramerRaoBounds, what: str) -> list[str]:
    std = np.atleast_2d(bounds.std)
    if np.all(np.isfinite(std)):
        return []
    lo, hi = np.atleast_2d(bounds.lower), np.atleast_2d(bounds.upper)
    i, j = np.argwhere(~np.isfinite(std))[0]
    up = "no upper bound" if not np.isfinite(hi[i, j]) else f"at most {hi[i, j]:.3g}"
    return [f"measurement model '{model}': the Cramer-Rao std {what} is not resolved for "
            f"{int(np.sum(~np.isfinite(std)))} state entries (e.g. state {j + 1}: at least "
            f"{lo[i, j]:.3g}, {up}, SI)"]
