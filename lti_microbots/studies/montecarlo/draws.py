"""The drawn inputs of a Monte Carlo study: true plants, initial states, noise seeds.

A pure function of the scenario, the spread and the study seed (no
simulation here): :func:`draw_runs` draws run ``i`` from ``(seed, i)`` only,
and :mod:`lti_microbots.studies.montecarlo.study` runs what it draws.

Distribution (relative spread ``S``)
------------------------------------
Each perturbed parameter is ``p = p_nom * m`` with an independent log-normal
factor ``m = exp(sigma z - sigma^2 / 2)``, ``z`` standard normal,
``sigma^2 = ln(1 + S^2)``: mean of ``m`` exactly 1, relative standard
deviation exactly ``S``, always positive.

* ``[design]`` scenarios: radius r_1, r_2, magnetic ratio tau_1, tau_2
  (clipped to 1 so it stays in (0, 1]), wall ratio beta_1, beta_2 and the
  viscosity eta (7 draws); a, alpha, e and the contact distance r_1 + r_2 are
  re-derived by :class:`lti_microbots.model.parameters.Design`. The magnetization
  stays at the scenario's value; the densities stay at the scenario's values
  when its ``[design]`` gives ``density``, and otherwise follow each drawn tau
  by the default rule ``tau*7500 + (1 - tau)*1500`` kg/m^3
  (:func:`lti_microbots.model.parameters.default_density`), as the scenario file
  would give them for that tau (:func:`density_follows_tau`).
* ``[normalized]`` scenarios: a_1, a_2, alpha_1, alpha_2, e_1, e_2 (6 draws).
* Initial state, with ``x0_spread = s > 0``: ``x0 = x0_nom * (1 + s z)``
  component-wise, z standard normal (a run drawn in contact is a failure).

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
from ...model.parameters import Design
from ...scenario.load import Scenario

__all__ = ["RunInputs", "draw_runs", "density_follows_tau", "check_study_args"]


@dataclass(frozen=True, eq=False)
class RunInputs:
    """The drawn inputs of every run of a study (arrays over runs).

    Attributes
    ----------
    noise_seed : ndarray of int (R,)
        Seed of each run's measurement noise (``measurement_noise(std, N+1, seed)``).
    x0 : ndarray (R, 4)
        Initial states [m, m, m/s, m/s].
    a, alpha, e : ndarray (R, 2)
        True plant coefficients of (6).
    contact_distance : ndarray (R,)
        Gap at which the robots touch [m] (r1 + r2, or 0 for a normalized scenario).
    design : dict of ndarray or None
        ``radius`` [m], ``magnetic_ratio``, ``wall_ratio``, ``density`` [kg/m^3]
        (R, 2) and ``viscosity`` [Pa.s] (R,) for a ``[design]`` scenario.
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
        The nominal scenario (its ``[design]`` or ``[normalized]`` model and x0).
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
        The true plants, initial states [m, m, m/s, m/s] and noise seeds of the runs.

    Raises
    ------
    InputError
        Bad settings (see :func:`check_study_args`).
    """
    check_study_args(runs, spread, x0_spread, seed)
    nominal_x0 = np.asarray(scenario.simulation.x0, float)
    design = scenario.design
    n_par = 7 if design is not None else 6
    z_par = np.empty((runs, n_par))
    z_x0 = np.empty((runs, 4))
    noise_seed = np.empty(runs, dtype=np.int64)
    for j in range(runs):
        par_ss, noise_ss = np.random.SeedSequence(int(seed), spawn_key=(start + j,)).spawn(2)
        rng = np.random.default_rng(par_ss)
        z_par[j] = rng.standard_normal(n_par)
        z_x0[j] = rng.standard_normal(4)  # always drawn: x0_spread never shifts the rest
        noise_seed[j] = int(noise_ss.generate_state(1, np.uint64)[0] >> np.uint64(1))
    m = _lognormal(z_par, float(spread))
    x0 = nominal_x0 * (1.0 + float(x0_spread) * z_x0)
    if design is None:
        c = scenario.coefficients
        a = np.asarray(c.a) * m[:, 0:2]
        alpha = np.asarray(c.alpha) * m[:, 2:4]
        e = np.asarray(c.e) * m[:, 4:6]
        return RunInputs(noise_seed, x0, a, alpha, e, np.zeros(runs))
    rob = design.robots
    radius = np.array([r.radius for r in rob]) * m[:, 0:2]
    tau = np.minimum(np.array([r.magnetic_ratio for r in rob]) * m[:, 2:4], 1.0)
    beta = np.array([r.wall_ratio for r in rob]) * m[:, 4:6]
    eta = design.viscosity * m[:, 6]
    # a [design] without density: the drawn tau re-derives it by the default rule
    density = None if density_follows_tau(scenario) else [r.density for r in rob]
    a, alpha, e, rho = (np.empty((runs, 2)) for _ in range(4))
    contact = np.empty(runs)
    for j in range(runs):  # the same path as a [design] table: replays are exact
        dj = Design.from_lists(radius[j].tolist(), tau[j].tolist(), beta[j].tolist(), density,
                               design.magnetization, float(eta[j]))
        c = dj.coefficients()
        a[j], alpha[j], e[j], contact[j] = c.a, c.alpha, c.e, c.contact_distance
        rho[j] = [r.density for r in dj.robots]
    return RunInputs(noise_seed, x0, a, alpha, e, contact,
                     {"radius": radius, "magnetic_ratio": tau, "wall_ratio": beta,
                      "viscosity": eta, "density": rho})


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

    if scenario.design is None:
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
    return all(r.density == default_density(r.magnetic_ratio) for r in scenario.design.robots)
