"""The drawn inputs of a Monte Carlo study: true plants, initial states, noise seeds.

A pure function of the scenario, the spread and the study seed (no
simulation here): :func:`draw_runs` draws run ``i`` from ``(seed, i)`` only,
and :mod:`lti_microbots.studies.montecarlo.study` runs what it draws.

Distribution (relative spread ``S``)
------------------------------------
Each perturbed parameter is ``p = p_nom * m`` with an independent log-normal
factor ``m = exp(sigma z - sigma^2 / 2)``, ``z`` standard normal,
``sigma^2 = ln(1 + S^2)``: mean of ``m`` exactly 1, relative standard
deviation exactly ``S``, always positive. The same rule for two robots and
for a row of N robots (docs/nrobots.md); for N = 2 the draws below are the
two-robot ones, number for number.

* ``[design]`` scenarios of N robots: radius r_1..r_N, magnetic ratio
  tau_1..tau_N (clipped to 1 so it stays in (0, 1]), wall ratio
  beta_1..beta_N and the viscosity eta (3N + 1 draws, in that order: 7 for
  two robots); a_i, alpha_i, the interaction e (e_1, e_2 for two robots, the
  matrix e_ij of a row) and the contact distances r_i + r_{i+1} are
  re-derived by :class:`lti_microbots.model.parameters.Design` (two robots) or
  :class:`lti_microbots.model.parameters.RowDesign` and
  :meth:`lti_microbots.model.row.RowCoefficients.from_design` (a row), the
  path of a ``[design]`` table. The magnetization stays at the scenario's
  value; the densities stay at the scenario's values when its ``[design]``
  gives ``density``, and otherwise follow each drawn tau by the default rule
  ``tau*7500 + (1 - tau)*1500`` kg/m^3
  (:func:`lti_microbots.model.parameters.default_density`), as the scenario file
  would give them for that tau (:func:`density_follows_tau`).
* ``[normalized]`` scenarios: a_1..a_N, alpha_1..alpha_N and each
  off-diagonal e_ij in row-major order (e_12, e_13, ..., e_21, ...): 2N +
  N(N-1) draws; for two robots a_1, a_2, alpha_1, alpha_2, e_1, e_2 (6). The
  contact distances stay 0.
* Initial state (2N entries), with ``x0_spread = s > 0``: ``x0 = x0_nom *
  (1 + s z)`` component-wise, z standard normal (a run drawn in contact is a
  failure).

Seeds
-----
Run ``i`` of a study with seed ``K`` uses ``SeedSequence(K, spawn_key=(i,))``
(the i-th child of ``SeedSequence(K).spawn``), split in two: one stream
draws the parameters and the initial state, the other gives the run's
63-bit noise seed ``n_i``, and its noise is exactly
``simulation.measurement_noise(noise_std, N + 1, n_i)``, i.e. what
``simulation.simulate`` draws with ``seed = n_i``. Chunking, the executor
and the number of runs before or after never change a run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...base.errors import InputError
from ...model.parameters import Design, RowDesign
from ...model.row import RowCoefficients
from ...scenario.load import Scenario

__all__ = ["RunInputs", "draw_runs", "density_follows_tau", "physical_design",
           "check_study_args"]


@dataclass(frozen=True, eq=False)
class RunInputs:
    """The drawn inputs of every run of a study (arrays over runs).

    Attributes
    ----------
    noise_seed : ndarray of int (R,)
        Seed of each run's measurement noise (``measurement_noise(std, N+1, seed)``).
    x0 : ndarray (R, 2N)
        Initial states [p1..pN, v1..vN] [m, m/s].
    a, alpha : ndarray (R, N)
        True drag [1/s] and magnetic coefficients [m/s^2 per T/m] of (6).
    e : ndarray (R, 2) or (R, N, N)
        True interaction [m^5/s^2]: ``e1, e2`` of two robots, or the matrix
        ``e_ij`` of a row of N > 2 (zero diagonal).
    contact_distance : ndarray (R,) or (R, N-1)
        Gap at which neighbours touch [m] (r_i + r_{i+1}, or 0 for a
        normalized scenario): one per run for two robots, one per run and
        neighbour pair for a row.
    design : dict of ndarray or None
        ``radius`` [m], ``magnetic_ratio``, ``wall_ratio``, ``density`` [kg/m^3]
        (R, N) and ``viscosity`` [Pa.s] (R,) for a ``[design]`` scenario.
    """

    noise_seed: np.ndarray
    x0: np.ndarray
    a: np.ndarray
    alpha: np.ndarray
    e: np.ndarray
    contact_distance: np.ndarray
    design: dict | None = None

    def __len__(self) -> int:
        return int(self.noise_seed.size)

    @property
    def n_robots(self) -> int:
        """Number of robots N."""
        return int(self.a.shape[1])

    def plants(self, rows=slice(None)) -> dict:
        """The true plants of some runs, as ``simulate_batch`` takes them.

        Parameters
        ----------
        rows : slice or array of int
            The runs (rows of the arrays; default all).

        Returns
        -------
        dict
            ``a`` and ``alpha`` (R, N) and ``e`` (R, 2) of two robots, or
            ``e_matrix`` (R, N, N) of a row
            (:func:`lti_microbots.engine.simulation.simulate_batch`).
        """
        key = "e" if self.e.ndim == 2 else "e_matrix"
        return {"a": self.a[rows], "alpha": self.alpha[rows], key: self.e[rows]}

    def take(self, start: int, stop: int) -> RunInputs:
        """Runs ``start .. stop - 1``.

        Parameters
        ----------
        start : int
            First run (row) kept.
        stop : int
            One past the last run kept.

        Returns
        -------
        RunInputs
            The rows ``start:stop`` of every array.
        """
        sl = slice(start, stop)
        design = None if self.design is None else {k: v[sl] for k, v in self.design.items()}
        return RunInputs(self.noise_seed[sl], self.x0[sl], self.a[sl], self.alpha[sl],
                         self.e[sl], self.contact_distance[sl], design)


def _lognormal(z: np.ndarray, spread: float) -> np.ndarray:
    sigma = math.sqrt(math.log1p(spread * spread))
    return np.exp(sigma * z - 0.5 * sigma * sigma)


def check_study_args(runs, spread, x0_spread, seed) -> None:
    """Refuse bad study settings with :class:`~lti_microbots.base.errors.InputError`.

    Parameters
    ----------
    runs : int
        Number of runs, >= 1.
    spread : float
        Relative std S of the plant parameters [-], in [0, 1).
    x0_spread : float
        Relative std of the initial-state components [-], finite and >= 0.
    seed : int
        Study seed K, >= 0.

    Raises
    ------
    InputError
        Any setting outside its range (the message names the key).
    """
    if isinstance(runs, bool) or not isinstance(runs, (int, np.integer)) or runs < 1:
        raise InputError("runs", runs, "must be an integer >= 1")
    if isinstance(spread, bool) or not isinstance(spread, (int, float, np.floating)) \
            or not (math.isfinite(spread) and 0 <= spread < 1):
        raise InputError("spread", spread, "must be in [0, 1) (relative std of the "
                         "parameters; 0: nominal plant)")
    if isinstance(x0_spread, bool) or not isinstance(x0_spread, (int, float, np.floating)) \
            or not (math.isfinite(x0_spread) and x0_spread >= 0):
        raise InputError("x0_spread", x0_spread, "must be a finite number >= 0")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError("seed", seed, "must be an integer >= 0")


def draw_runs(scenario: Scenario, runs: int, spread: float, *, x0_spread: float = 0.0,
              seed: int = 0, start: int = 0) -> RunInputs:
    """Draw runs ``start .. start + runs - 1`` of a study (see the module notes).

    Run ``i`` depends only on ``(seed, i)``: ``draw_runs(..., runs=10)`` is
    ``draw_runs(..., runs=4)`` followed by ``draw_runs(..., runs=6, start=4)``.

    Parameters
    ----------
    scenario : Scenario
        The nominal scenario of two robots or a row of N (its ``[design]`` or
        ``[normalized]`` model and x0).
    runs : int
        Number of runs to draw, >= 1.
    spread : float
        Relative std S of the plant parameters [-], in [0, 1) (0: nominal plant).
    x0_spread : float
        Relative std of each initial-state component [-] (0: the scenario's x0).
    seed : int
        Study seed K, >= 0.
    start : int
        Index of the first run drawn.

    Returns
    -------
    RunInputs
        The true plants, initial states [p1..pN, v1..vN] [m, m/s] and noise seeds of
        the runs.

    Raises
    ------
    InputError
        Bad settings (see :func:`check_study_args`).
    """
    check_study_args(runs, spread, x0_spread, seed)
    nominal_x0 = np.asarray(scenario.simulation.x0, float)
    n = scenario.n_robots
    design = physical_design(scenario)
    n_par = 3 * n + 1 if design is not None else 2 * n + n * (n - 1)  # 7 and 6 for N = 2
    z_par = np.empty((runs, n_par))
    z_x0 = np.empty((runs, 2 * n))
    noise_seed = np.empty(runs, dtype=np.int64)
    for j in range(runs):
        par_ss, noise_ss = np.random.SeedSequence(int(seed), spawn_key=(start + j,)).spawn(2)
        rng = np.random.default_rng(par_ss)
        z_par[j] = rng.standard_normal(n_par)
        z_x0[j] = rng.standard_normal(2 * n)  # always drawn: x0_spread never shifts the rest
        noise_seed[j] = int(noise_ss.generate_state(1, np.uint64)[0] >> np.uint64(1))
    m = _lognormal(z_par, float(spread))
    x0 = nominal_x0 * (1.0 + float(x0_spread) * z_x0)
    if design is None and n == 2:
        c = scenario.coefficients
        a = np.asarray(c.a) * m[:, 0:2]
        alpha = np.asarray(c.alpha) * m[:, 2:4]
        e = np.asarray(c.e) * m[:, 4:6]
        return RunInputs(noise_seed, x0, a, alpha, e, np.zeros(runs))
    if design is None:  # a normalized row: a_i, alpha_i, then e_ij row-major off the diagonal
        a_nom, alpha_nom, e_nom = scenario.row.arrays()
        off = ~np.eye(n, dtype=bool)
        e = np.zeros((runs, n, n))
        e[:, off] = e_nom[off] * m[:, 2 * n:]
        return RunInputs(noise_seed, x0, a_nom * m[:, 0:n], alpha_nom * m[:, n:2 * n], e,
                         np.broadcast_to(np.asarray(scenario.row.contact_distances),
                                         (runs, n - 1)).copy())
    rob = design.robots
    radius = np.array([r.radius for r in rob]) * m[:, 0:n]
    tau = np.minimum(np.array([r.magnetic_ratio for r in rob]) * m[:, n:2 * n], 1.0)
    beta = np.array([r.wall_ratio for r in rob]) * m[:, 2 * n:3 * n]
    eta = design.viscosity * m[:, 3 * n]
    # a [design] without density: the drawn tau re-derives it by the default rule
    density = None if density_follows_tau(scenario) else [r.density for r in rob]
    a, alpha, rho = (np.empty((runs, n)) for _ in range(3))
    e = np.empty((runs, 2) if n == 2 else (runs, n, n))
    contact = np.empty(runs if n == 2 else (runs, n - 1))
    for j in range(runs):  # the same path as a [design] table: replays are exact
        args = (radius[j].tolist(), tau[j].tolist(), beta[j].tolist(), density,
                design.magnetization, float(eta[j]))
        if n == 2:
            dj = Design.from_lists(*args)
            c = dj.coefficients()
            a[j], alpha[j], e[j], contact[j] = c.a, c.alpha, c.e, c.contact_distance
        else:
            dj = RowDesign.from_lists(*args)
            c = RowCoefficients.from_design(dj)
            a[j], alpha[j], e[j], contact[j] = c.a, c.alpha, c.e_matrix, c.contact_distances
        rho[j] = [r.density for r in dj.robots]
    return RunInputs(noise_seed, x0, a, alpha, e, contact,
                     {"radius": radius, "magnetic_ratio": tau, "wall_ratio": beta,
                      "viscosity": eta, "density": rho})


def physical_design(scenario: Scenario) -> Design | RowDesign | None:
    """The scenario's physical robots (its ``[design]``), two robots or a row.

    Parameters
    ----------
    scenario : Scenario
        A loaded scenario.

    Returns
    -------
    Design, RowDesign or None
        The two-robot :class:`~lti_microbots.model.parameters.Design`, the
        :class:`~lti_microbots.model.parameters.RowDesign` of a row of N > 2,
        or None for a ``[normalized]`` scenario.
    """
    if scenario.n_robots > 2:
        return scenario.row_design
    return scenario.design


def density_follows_tau(scenario: Scenario) -> bool:
    """Whether the scenario's ``[design]`` omits ``density`` (it then follows tau).

    Parameters
    ----------
    scenario : Scenario
        A loaded scenario; its ``source`` (built-in name or file path) is read
        again to see whether the ``[design]`` table gives ``density``.

    Returns
    -------
    bool
        True when the ``[design]`` table has no ``density`` key and every robot's
        density [kg/m^3] equals :func:`lti_microbots.model.parameters.default_density`
        of its magnetic ratio; False for a ``[normalized]`` scenario, an explicit
        density, or a source that cannot be read again (densities kept fixed).
    """
    import tomllib
    from importlib import resources

    from ...model.parameters import default_density
    from ...scenario.load import BUILTIN_SCENARIOS, MAX_SCENARIO_BYTES

    design = physical_design(scenario)
    if design is None:
        return False
    src = str(scenario.source)
    try:
        if src in BUILTIN_SCENARIOS:
            text = resources.files("lti_microbots").joinpath(f"scenarios/{src}.toml").read_text()
        elif src and Path(src).is_file() and Path(src).stat().st_size <= MAX_SCENARIO_BYTES:
            text = Path(src).read_text(encoding="utf-8")
        else:
            return False
        table = tomllib.loads(text).get("design")
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return False
    if not isinstance(table, dict) or "density" in table:
        return False
    return all(r.density == default_density(r.magnetic_ratio) for r in design.robots)
