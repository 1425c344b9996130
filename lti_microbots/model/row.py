"""N magnetic microrobots in a row on the vessel axis under one shared input.

The paper's model (1)-(4) for N >= 2 robots, robot 1 ahead
(``p1 > p2 > ... > pN``). State ``x = [p1..pN, v1..vN]`` [m, m/s], inputs
the field gradient ``u`` [T/m] (shared by all robots) and the blood
velocity ``vf`` [m/s]::

    p_i' = v_i
    v_i' = -a_i (v_i - vf) + alpha_i u - sum_{j != i} sign(p_i - p_j) e_ij / (p_i - p_j)^4

``a_i`` [1/s] is the drag (1), ``alpha_i`` [m/s^2 per T/m] the magnetic
motive force (2) and ``e_ij`` [m^5/s^2] the dipole interaction (4) of robot
``j`` on robot ``i`` per unit mass (attractive: robot ``i`` is pulled
towards robot ``j``), between ALL pairs. Neighbours touch when
``p_i - p_{i+1} <= r_i + r_{i+1}``. For N = 2, ``e_matrix[0, 1] = e1``,
``e_matrix[1, 0] = e2`` and this is exactly (6) (tested against
:mod:`lti_microbots.model.plant`).

The linearization along any trajectory is the analytic Jacobian::

    A(t) = [[0, I], [K(t), -diag(a)]],   B = [0; alpha]
    K_ij = -4 e_ij / |p_i - p_j|^5 (i != j),   K_ii = sum_{j != i} 4 e_ij / |p_i - p_j|^5

and its exact time derivatives come from the jets of the positions
(:func:`state_matrix_jet`); along a solution of the ODE with the input held
those jets follow from the dynamics themselves (:func:`solution_jet`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..base.errors import InputError
from ..numerics import jets
from .parameters import Coefficients, RowDesign, _checked_items, derived_error

if TYPE_CHECKING:  # python-control loads when a block is built (keeps the CLI start light)
    import control

__all__ = [
    "RowCoefficients",
    "state_names",
    "dynamics",
    "jacobian_state",
    "input_matrix",
    "state_matrix_jet",
    "solution_jet",
    "gaps",
    "positions_from_gaps",
    "row_system",
]


def _vector(key: str, values, rule: str, length: int | None = None) -> tuple[float, ...]:
    if isinstance(values, (str, bytes)) or np.ndim(values) != 1:
        raise InputError(key, values, "must be a list of numbers")
    values = list(values)
    if length is not None and len(values) != length:
        raise InputError(key, values, f"must have {length} values, not {len(values)}")
    return _checked_items(key, values, rule)


@dataclass(frozen=True)
class RowCoefficients:
    """Coefficients of the N-robot row.

    Parameters
    ----------
    a : tuple of N floats
        Drag coefficients a_i [1/s], > 0.
    alpha : tuple of N floats
        Magnetic sensitivities alpha_i [m/s^2 per T/m], > 0.
    e_matrix : tuple of N tuples of N floats
        ``e_matrix[i][j]`` [m^5/s^2], >= 0: the dipole force of robot j on
        robot i per unit mass of robot i; zero diagonal.
    contact_distances : tuple of N-1 floats
        Gap ``p_i - p_{i+1}`` [m] at or below which neighbours touch
        (``r_i + r_{i+1}``; 0 for a normalized row), >= 0.
    """

    a: tuple[float, ...]
    alpha: tuple[float, ...]
    e_matrix: tuple[tuple[float, ...], ...]
    contact_distances: tuple[float, ...] | None = None

    def __post_init__(self):
        a = _vector("a", self.a, "pos")
        n = len(a)
        if n < 2:
            raise InputError("a", list(a), "must have N >= 2 values (one per robot)")
        alpha = _vector("alpha", self.alpha, "pos", n)
        e = self.e_matrix
        if isinstance(e, (str, bytes)) or np.ndim(e) != 2 or len(e) != n:
            raise InputError("e_matrix", e, f"must be an {n} x {n} matrix")
        rows = []
        for i, row in enumerate(e):
            row = _vector(f"e_matrix[{i}]", row, "nonneg", n)
            if row[i] != 0.0:
                raise InputError(f"e_matrix[{i}][{i}]", row[i], "must be 0 (no self-interaction)")
            rows.append(row)
        contact = (0.0,) * (n - 1) if self.contact_distances is None else \
            _vector("contact_distances", self.contact_distances, "nonneg", n - 1)
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "alpha", alpha)
        object.__setattr__(self, "e_matrix", tuple(rows))
        object.__setattr__(self, "contact_distances", contact)

    # -- constructors -----------------------------------------------------
    @classmethod
    def from_design(cls, design: RowDesign) -> RowCoefficients:
        """The coefficients derived from the physics of a :class:`RowDesign`.

        Raises
        ------
        InputError
            If a derived coefficient is not a finite positive double (key
            ``"derived a[0]"`` etc.).
        """
        a, alpha, e, contact = design.coefficient_arrays()
        try:
            return cls(tuple(a.tolist()), tuple(alpha.tolist()), tuple(map(tuple, e.tolist())),
                       tuple(contact.tolist()))
        except InputError as exc:
            raise derived_error(exc) from None

    @classmethod
    def from_coefficients(cls, c: Coefficients) -> RowCoefficients:
        """The two-robot :class:`Coefficients` as a row (N = 2)."""
        return cls(c.a, c.alpha, ((0.0, c.e[0]), (c.e[1], 0.0)), (c.contact_distance,))

    @classmethod
    def of(cls, coefficients) -> RowCoefficients:
        """The row of ``coefficients``: a :class:`RowCoefficients` as it is, a pair converted.

        Parameters
        ----------
        coefficients : RowCoefficients or Coefficients
            A row, or the two-robot coefficients (see :meth:`from_coefficients`).

        Returns
        -------
        RowCoefficients
            The row (N = 2 for a pair).

        Raises
        ------
        InputError
            If ``coefficients`` is neither type.
        """
        if isinstance(coefficients, RowCoefficients):
            return coefficients
        if isinstance(coefficients, Coefficients):
            return cls.from_coefficients(coefficients)
        raise InputError("coefficients", type(coefficients).__name__,
                         "must be RowCoefficients or Coefficients")

    def pair(self) -> Coefficients:
        """The two-robot :class:`Coefficients` (N = 2 only)."""
        if self.n_robots != 2:
            raise InputError("n_robots", self.n_robots, "must be 2 for two-robot Coefficients")
        return Coefficients(self.a, self.alpha, (self.e_matrix[0][1], self.e_matrix[1][0]),
                            self.contact_distances[0])

    # -- views --------------------------------------------------------------
    @property
    def n_robots(self) -> int:
        """Number of robots N."""
        return len(self.a)

    @property
    def n_states(self) -> int:
        """Number of states 2N."""
        return 2 * len(self.a)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(a (N,), alpha (N,), e_matrix (N, N))`` as float arrays."""
        return (np.array(self.a), np.array(self.alpha), np.array(self.e_matrix))

    def as_params(self) -> dict:
        """python-control ``params`` of :func:`row_system` (arrays a, alpha, e_matrix)."""
        a, alpha, e = self.arrays()
        return {"a": a, "alpha": alpha, "e_matrix": e}

    def replace(self, **changes) -> RowCoefficients:
        """Copy with some of a, alpha, e_matrix, contact_distances changed."""
        data = {"a": self.a, "alpha": self.alpha, "e_matrix": self.e_matrix,
                "contact_distances": self.contact_distances}
        data.update(changes)
        return RowCoefficients(**data)


def state_names(n_robots: int) -> list[str]:
    """``["p1", ..., "pN", "v1", ..., "vN"]``.

    Parameters
    ----------
    n_robots : int
        N >= 2.

    Returns
    -------
    list of str
        The 2N state names: positions [m] first, then velocities [m/s].

    Examples
    --------
    >>> from lti_microbots.model.row import state_names
    >>> state_names(3)
    ['p1', 'p2', 'p3', 'v1', 'v2', 'v3']
    """
    return [f"p{i + 1}" for i in range(n_robots)] + [f"v{i + 1}" for i in range(n_robots)]


def _arrays(coefficients):
    if isinstance(coefficients, (RowCoefficients, Coefficients)):
        return RowCoefficients.of(coefficients).arrays()
    try:
        return (np.asarray(coefficients["a"], float), np.asarray(coefficients["alpha"], float),
                np.asarray(coefficients["e_matrix"], float))
    except (KeyError, TypeError, IndexError):
        raise InputError("coefficients", type(coefficients).__name__,
                         "must be RowCoefficients, Coefficients or a mapping with "
                         "'a', 'alpha', 'e_matrix'") from None


def gaps(x) -> np.ndarray:
    """Neighbour gaps ``p_i - p_{i+1}`` [m] of row states.

    Parameters
    ----------
    x : array_like, shape (..., 2N)
        States ``[p1..pN, v1..vN]`` [m, m/s].

    Returns
    -------
    numpy.ndarray, shape (..., N-1)
        The gaps [m].
    """
    x = np.asarray(x, float)
    n = x.shape[-1] // 2
    return x[..., : n - 1] - x[..., 1:n]


def positions_from_gaps(g) -> np.ndarray:
    """Positions [m] of a row with neighbour gaps ``g``, robot 1 at 0 (the inverse of
    :func:`gaps` up to a common shift).

    Parameters
    ----------
    g : array_like, shape (N-1,)
        Gaps ``p_i - p_{i+1}`` [m].

    Returns
    -------
    numpy.ndarray, shape (N,)
        ``[0, -g_1, -g_1 - g_2, ...]`` [m].
    """
    return np.concatenate([[0.0], -np.cumsum(np.asarray(g, float))])


def _interaction(p: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Dipole accelerations ``-sum_j sign(p_i - p_j) e_ij / (p_i - p_j)^4``, shape (..., N)."""
    d = p[..., :, None] - p[..., None, :]  # d[i, j] = p_i - p_j
    n = p.shape[-1]
    off = ~np.eye(n, dtype=bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        term = np.where(off, np.sign(d) * e / np.where(off, d, 1.0) ** 4, 0.0)
    return -np.sum(term, axis=-1)


def symbolic_interaction(p, e, n: int, i: int):
    """Dipole acceleration of robot ``i`` of ``n`` as an expression: sympy or CasADi ``p``.

    ``sum_j -+ e_ij / d_ij^4`` over ``j != i`` with ``e_ij != 0`` (a symbolic
    ``e_ij`` always counts), ``d_ij`` the distance of the ordered row
    (``p_i - p_j`` for ``i < j``, ``p_j - p_i`` otherwise) and ``-`` for a robot
    ``j`` behind ``i``: the term of :func:`_interaction`, written with scalar
    operations so that it builds a symbolic expression. ``e[i, j]`` any
    indexable by pairs (a dict, an array), ``p`` by ``0..n-1``; starts from 0.
    """
    force = 0
    for j in range(n):
        if j != i and e[i, j] != 0.0:
            d = p[i] - p[j] if i < j else p[j] - p[i]
            force = force + (-1 if i < j else 1) * e[i, j] / d**4
    return force


def dynamics(t, x, u, coefficients, *, vf=0.0) -> np.ndarray:
    """Right-hand side of the row's model.

    Parameters
    ----------
    t : float
        Time [s] (unused: time invariant).
    x : array_like, shape (..., 2N)
        ``[p1..pN, v1..vN]`` [m, m/s].
    u : array_like, broadcastable to ``x[..., 0]``
        Field gradient [T/m].
    coefficients : RowCoefficients, Coefficients or mapping
        Coefficients (a mapping with arrays ``a``, ``alpha``, ``e_matrix``
        as from :meth:`RowCoefficients.as_params`).
    vf : array_like, optional
        Blood velocity [m/s].

    Returns
    -------
    numpy.ndarray, shape (..., 2N)
        ``dx/dt``.
    """
    x = np.asarray(x, float)
    a, alpha, e = _arrays(coefficients)
    n = a.size
    p, v = x[..., :n], x[..., n:]
    u = np.asarray(u, float)[..., None]
    vf = np.asarray(vf, float)[..., None]
    acc = -a * (v - vf) + alpha * u + _interaction(p, e)
    return np.concatenate(np.broadcast_arrays(v, acc), axis=-1)


def _stiffness(p: np.ndarray, e: np.ndarray) -> np.ndarray:
    """``K = d(acceleration)/dp`` (..., N, N) from positions (..., N)."""
    n = p.shape[-1]
    d = p[..., :, None] - p[..., None, :]
    off = ~np.eye(n, dtype=bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.where(off, 4.0 * e / np.abs(np.where(off, d, 1.0)) ** 5, 0.0)
    return _stiffness_from_weights(k)


def _stiffness_from_weights(k: np.ndarray) -> np.ndarray:
    """``K_ij = -k_ij`` (i != j), ``K_ii = sum_j k_ij``."""
    n = k.shape[-1]
    return -k + np.eye(n) * np.sum(k, axis=-1)[..., :, None]


def jacobian_state(x, coefficients) -> np.ndarray:
    """Jacobian ``d(dx/dt)/dx`` of the row model: the A(t) of its linearization.

    Parameters
    ----------
    x : array_like, shape (..., 2N)
        States ``[p1..pN, v1..vN]`` [m, m/s].
    coefficients : RowCoefficients, Coefficients or mapping
        The row's coefficients (a [1/s], alpha [m/s^2 per T/m], e_matrix
        [m^5/s^2]).

    Returns
    -------
    numpy.ndarray, shape (..., 2N, 2N)
        A (entries [1/s] and [1/s^2]).
    """
    x = np.asarray(x, float)
    a, _, e = _arrays(coefficients)
    n = a.size
    p = x[..., :n]
    jac = np.zeros(x.shape[:-1] + (2 * n, 2 * n))
    jac[..., :n, n:] = np.eye(n)
    jac[..., n:, n:] = -np.diag(a)
    jac[..., n:, :n] = _stiffness(p, e)
    return jac


def input_matrix(coefficients) -> np.ndarray:
    """``d(dx/dt)/d[u, vf]`` of the row model; column 0 is ``B = [0; alpha]``.

    Parameters
    ----------
    coefficients : RowCoefficients, Coefficients or mapping
        The row's coefficients.

    Returns
    -------
    numpy.ndarray, shape (2N, 2)
        Column 0: ``[0; alpha]`` [m/s^2 per T/m]; column 1: ``[0; a]`` [1/s].
    """
    a, alpha, _ = _arrays(coefficients)
    n = a.size
    out = np.zeros((2 * n, 2))
    out[n:, 0] = alpha
    out[n:, 1] = a
    return out


def state_matrix_jet(coefficients, p_jet) -> np.ndarray:
    """Exact jet of A(t) from the jet of the positions.

    Parameters
    ----------
    coefficients : RowCoefficients, Coefficients or mapping
        The row's coefficients.
    p_jet : array_like, shape (K+1, ..., N)
        Positions and their first K time derivatives [m, m/s, ...], robots
        in order (p1 > p2 > ... > pN).

    Returns
    -------
    numpy.ndarray, shape (K+1, ..., 2N, 2N)
        ``d^k A / dt^k``; the constant blocks (I, -diag(a)) are in order 0 only.
    """
    p_jet = np.asarray(p_jet, float)
    a, _, e = _arrays(coefficients)
    n = a.size
    weights = np.zeros(p_jet.shape[:-1] + (n, n))
    for i in range(n):
        for j in range(i + 1, n):  # |p_i - p_j| = p_i - p_j > 0 for i < j
            w = jets.power(p_jet[..., i] - p_jet[..., j], -5.0)
            weights[..., i, j] = 4.0 * e[i, j] * w
            weights[..., j, i] = 4.0 * e[j, i] * w
    out = np.zeros(p_jet.shape[:-1] + (2 * n, 2 * n))
    out[..., n:, :n] = _stiffness_from_weights(weights)
    out[0, ..., :n, n:] = np.eye(n)
    out[0, ..., n:, n:] = -np.diag(a)
    return out


def solution_jet(coefficients, x, u, k: int, *, vf=0.0) -> np.ndarray:
    """Taylor jet of the solution through ``x`` with ``u`` and ``vf`` held (constant).

    ``x^(m+1) = d^m f(x(t)) / dt^m`` is built order by order from the jets of
    the interaction terms (:func:`lti_microbots.numerics.jets.power`), so the jet is
    exact up to rounding wherever the input is constant (no finite differences).

    Parameters
    ----------
    coefficients : RowCoefficients, Coefficients or mapping
        The row's coefficients.
    x : array_like, shape (..., 2N)
        States [m, m/s].
    u, vf : float or array_like broadcastable to ``x[..., 0]``
        Held field gradient [T/m] and blood velocity [m/s].
    k : int
        Highest derivative order, >= 0.

    Returns
    -------
    numpy.ndarray, shape (k+1, ..., 2N)
    """
    x = np.asarray(x, float)
    a, alpha, e = _arrays(coefficients)
    n = a.size
    const = alpha * np.asarray(u, float)[..., None] + a * np.asarray(vf, float)[..., None]
    out = np.zeros((k + 1,) + x.shape)
    out[0] = x
    for m in range(k):
        cur = out[: m + 1]  # jet of order m of x
        p, v = cur[..., :n], cur[..., n:]
        acc = -a * v
        acc[0] = acc[0] + const
        for i in range(n):
            for j in range(n):
                if i == j or e[i, j] == 0.0:
                    continue
                lo, hi = min(i, j), max(i, j)
                w = jets.power(p[..., lo] - p[..., hi], -4.0)  # 1/|p_i - p_j|^4
                sign = -1.0 if i < j else 1.0  # robot i pulled towards robot j
                acc[..., i] = acc[..., i] + sign * e[i, j] * w
        out[m + 1, ..., :n] = v[m]
        out[m + 1, ..., n:] = acc[m]
    return out


def row_system(coefficients: RowCoefficients, *, name: str = "row") -> control.NonlinearIOSystem:
    """The N-robot row as a python-control block.

    Parameters
    ----------
    coefficients : RowCoefficients
        Nominal coefficients; they become the block's ``params`` (arrays
        ``a``, ``alpha``, ``e_matrix``), which ``input_output_response`` may
        override.
    name : str
        Block name (python-control's ``name``, used by ``interconnect``).

    Returns
    -------
    control.NonlinearIOSystem
        States and outputs ``p1..pN v1..vN``; inputs ``u`` [T/m] and ``vf`` [m/s].
    """
    names = state_names(coefficients.n_robots)

    def updfcn(t, x, u, params):
        return dynamics(t, x, u[0], params, vf=u[1])

    def outfcn(t, x, u, params):
        return np.asarray(x, float)

    import control

    return control.NonlinearIOSystem(updfcn, outfcn, inputs=["u", "vf"], outputs=names,
                                     states=names, params=coefficients.as_params(), name=name)
