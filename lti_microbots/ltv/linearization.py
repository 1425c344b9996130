"""The LTV linearization (8) of the two-robot plant along a reference.

Along a reference with gap f(t), the Jacobian of (6) depends on time only
through ``g(t) = 4 / f(t)^5``::

    A_x(t) = [[0, 0, 1, 0], [0, 0, 0, 1],
              [ e1 g, -e1 g, -a1, 0], [-e2 g, e2 g, 0, -a2]],   B_x = [0, 0, alpha1, alpha2]^T

so its exact derivatives are those of ``f^-5`` (a jet), which is all the
generic LTV algorithms need.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..model.parameters import Coefficients
from ..model.plant import STATE_NAMES, state_matrix
from ..numerics import jets

if TYPE_CHECKING:  # the LTV block (python-control) loads when linearize_reference builds one
    from .system import LTVSystem

__all__ = ["state_matrix_jet", "input_matrix_jet", "linearize_reference", "ltv_jet_function",
           "ReferenceMatrices"]


def state_matrix_jet(coefficients: Coefficients, f_jet: np.ndarray) -> np.ndarray:
    """Exact jet of A_x(t) of (8) from the jet of f: shape ``(K+1, N, 4, 4)``.

    Parameters
    ----------
    coefficients : Coefficients
        Coefficients of (6).
    f_jet : ndarray, shape (K+1, N)
        f and its first K derivatives at N times [m, m/s, ...].

    Returns
    -------
    numpy.ndarray, shape (K+1, N, 4, 4)
        Entry k is d^k A_x / dt^k (SI units: [1/s], [1/s^2] per derivative
        order [1/s^k] more).

    Examples
    --------
    (8) at a constant gap of 10 mm: ``g = 4 / f^5 = 4e10`` 1/m^5, so the
    coupling entries are ``+-e_i g`` [1/s^2] and the drag entries ``-a_i``; a
    constant gap has no time derivative:

    >>> import numpy as np
    >>> from lti_microbots.model.parameters import Coefficients
    >>> from lti_microbots.ltv.linearization import state_matrix_jet
    >>> c = Coefficients(a=(1.0, 2.0), alpha=(3.0, 4.0), e=(1e-8, 2e-8))
    >>> A = state_matrix_jet(c, np.array([[0.01], [0.0]]))
    >>> np.round(A[0, 0]).tolist()  # doctest: +NORMALIZE_WHITESPACE
    [[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0],
     [400.0, -400.0, -1.0, 0.0], [-800.0, 800.0, 0.0, -2.0]]
    >>> bool(np.all(A[1] == 0.0))
    True
    """
    f_jet = np.asarray(f_jet, float)
    return state_matrix(coefficients, 4.0 * jets.power(f_jet, -5.0), jet=True)


def input_matrix_jet(coefficients: Coefficients, k: int, n_times: int) -> np.ndarray:
    """Jet of the constant B_x = [0, 0, alpha1, alpha2]^T of (8).

    Parameters
    ----------
    coefficients : Coefficients
        Coefficients of (6); B_x holds alpha_i [m/s^2 per T/m].
    k : int
        Order of the jet (the derivatives are zero).
    n_times : int
        Number of sample times N.

    Returns
    -------
    numpy.ndarray, shape (k+1, N, 4, 1)
        B_x, then k zero derivatives.
    """
    b = np.array([[0.0], [0.0], [coefficients.alpha[0]], [coefficients.alpha[1]]])
    return jets.constant(np.broadcast_to(b, (n_times, 4, 1)), k)


def ltv_jet_function(coefficients: Coefficients, gap):
    """``jet(t, k) -> (A_jet, B_jet)`` of (8) for a gap TimeFunction.

    Parameters
    ----------
    coefficients : Coefficients
        Coefficients of (6).
    gap : TimeFunction
        The reference gap f(t) [m] (exact derivatives from sympy).

    Returns
    -------
    callable
        ``jet(t, k)`` for times ``t`` [s] (N of them) returning the jets of
        :func:`state_matrix_jet` ``(k+1, N, 4, 4)`` and
        :func:`input_matrix_jet` ``(k+1, N, 4, 1)``, as
        :class:`~lti_microbots.ltv.system.LTVSystem` takes them.
    """

    def jet(t, k):
        t = np.atleast_1d(np.asarray(t, float))
        return (state_matrix_jet(coefficients, gap.jet(t, k)),
                input_matrix_jet(coefficients, k, t.size))

    return jet


def linearize_reference(reference, *, name: str = "ltv") -> LTVSystem:
    """The LTV system (S_x) of (7)-(8) along ``reference``, as a python-control block.

    States/outputs are the deviations ``dp1 dp2 dv1 dv2`` from the reference,
    the input the deviation ``du`` of the field gradient from u_r [T/m].

    Parameters
    ----------
    reference : Reference
        A planned reference (:func:`lti_microbots.planning.trajectory.plan_reference`):
        its coefficients and gap f(t) fix A_x(t) and B_x.
    name : str, optional
        Block name.

    Returns
    -------
    LTVSystem
        ``A(t)`` of (8) (affine in ``4 / f(t)^5``), the constant ``B_x``, the
        exact jets of both, ``C = I``.
    """
    c = reference.coefficients
    A, b = _reference_matrices(reference)
    from .system import LTVSystem

    return LTVSystem(A, b, jet=ltv_jet_function(c, reference.gap), inputs=["du"],
                     outputs=[f"d{s}" for s in STATE_NAMES],
                     states=[f"d{s}" for s in STATE_NAMES], name=name)


def _reference_matrices(reference):
    """``A(t)`` (scalar or vectorised times) and the constant ``B_x`` of (8) along ``reference``."""
    c = reference.coefficients
    gap = reference.gap
    # A_x is affine in g = 4/f^5: A_x(t) = A_0 + g(t) E, exactly (the entries of A_0
    # and E do not overlap), which is what the ODE right-hand sides evaluate.
    A_0 = state_matrix(c, 0.0)
    E = state_matrix(c, 1.0) - A_0

    value_of = []  # gap's compiled f(t), fetched on the first scalar call

    def A(t):
        t = np.asarray(t, float)
        if t.ndim == 0:  # an ODE right-hand side: f(t) without the jet's bookkeeping
            if not value_of:
                value_of.append(gap._function(0))
            with np.errstate(all="ignore"):
                f = value_of[0](t)
            if not np.iscomplexobj(f):
                g = 4.0 * np.asarray(f, float) ** -5.0  # 0-d: the ufunc power, as below
                return A_0 + g[..., np.newaxis, np.newaxis] * E
        g = 4.0 * np.asarray(gap(t), float) ** -5.0  # as state_matrix_jet computes it
        return A_0 + g[..., np.newaxis, np.newaxis] * E

    return A, np.array([[0.0], [0.0], [c.alpha[0]], [c.alpha[1]]])


class ReferenceMatrices:
    """``A(t)``, ``B``, ``C = I`` of (8) along a reference, without a python-control block.

    What the Gramians (:mod:`lti_microbots.ltv.gramians`) read of an
    :class:`~lti_microbots.ltv.system.LTVSystem`, the same numbers as
    :func:`linearize_reference`'s block bit for bit; an analysis that needs no
    block (``lti-microbots controllability``) then does not import
    python-control (about 1 s of the command's start).

    Parameters
    ----------
    reference : Reference
        A planned Lemma 1 reference.
    """

    #: The Gramians take this as they take an LTVSystem.
    is_ltv_matrices = True
    nstates = 4
    _A_const = None

    def __init__(self, reference):
        self._A_fun, self._b = _reference_matrices(reference)

    def _A_at(self, t: float) -> np.ndarray:
        return np.asarray(self._A_fun(t), dtype=float)

    def A(self, t) -> np.ndarray:
        """``A(t)`` [1/s, 1/s^2]: ``(4, 4)`` for a scalar time, ``(K, 4, 4)`` for K times."""
        return np.asarray(self._A_fun(t), dtype=float)

    def B(self, t) -> np.ndarray:
        """``B_x`` [SI per T/m] at K times: ``(K, 4, 1)``."""
        return np.broadcast_to(self._b, (np.size(t), 4, 1)).copy()

    def C(self, t) -> np.ndarray:
        """``C = I`` at K times: ``(K, 4, 4)``."""
        return np.broadcast_to(np.eye(4), (np.size(t), 4, 4)).copy()
