"""Silverman-Meadows controllability and observability matrices of LTV pairs, from jets.

Split from :mod:`lti_microbots.ltv.system` (which re-exports both names) so
that the pointwise conditions of Proposition 1, checked whenever a reference
is planned, do not import python-control (the LTV block subclasses its
``NonlinearIOSystem``).
"""

from __future__ import annotations

import numpy as np

from ..base.docstrings import Fragments
from ..base.errors import InputError
from ..numerics import jets

__all__ = ["silverman_meadows", "observability_matrix_ltv"]

_DOCS = Fragments(jet_errors="""
    Raises
    ------
    InputError
        If the shapes do not fit or the jets have order ``< n - 1``.""")


def _checked_jets(A_jet, other_jet, name):
    """``(A_jet, other_jet, n)``: the jets as float arrays, their shapes and orders checked.

    ``other_jet`` is the input jet (``name == "B_jet"``, shape ``(K+1, ..., n, m)``)
    or the output jet (``"C_jet"``, shape ``(K+1, ..., p, n)``). Raises
    :class:`InputError` if the shapes do not fit or a jet has order ``< n - 1``.
    """
    A_jet = np.asarray(A_jet, dtype=float)
    other_jet = np.asarray(other_jet, dtype=float)
    if A_jet.ndim < 3 or A_jet.shape[-1] != A_jet.shape[-2]:
        raise InputError("A_jet", A_jet.shape, "must have shape (K+1, ..., n, n)")
    n = A_jet.shape[-1]
    axis, shape = (-2, f"(K+1, ..., {n}, m)") if name == "B_jet" else (-1, f"(K+1, ..., p, {n})")
    if other_jet.ndim < 3 or other_jet.shape[axis] != n:
        raise InputError(name, other_jet.shape, f"must have shape {shape}")
    need = n - 1
    for label, jet in (("A_jet", A_jet), (name, other_jet)):
        if jets.order(jet) < need:
            raise InputError(
                f"order({label})", jets.order(jet), f"must be >= n - 1 = {need} for n = {n} states"
            )
    return A_jet, other_jet, n


@_DOCS
def silverman_meadows(A_jet, B_jet) -> np.ndarray:
    """Silverman-Meadows controllability matrix of an LTV pair, exactly.

    ``Gamma(t) = [Gamma_0, ..., Gamma_{n-1}]`` with ``Gamma_0 = B`` and
    ``Gamma_{i+1} = A Gamma_i - d Gamma_i / dt``. Each ``Gamma_i`` is carried
    as a jet, so its time derivative is the jet shifted by one order
    (:func:`lti_microbots.numerics.jets.derivative`); no finite differences.
    For constant ``(A, B)`` this is ``control.ctrb(A, B)``, i.e.
    ``Gamma_i = A^i B``. If ``Gamma(t)`` has rank ``n`` at some ``t`` of an
    interval (analytic data), the pair is controllable on that interval.

    Parameters
    ----------
    A_jet : array_like, shape (K+1, ..., n, n)
        Jet of ``A(t)``: ``A_jet[k]`` is ``d^k A / dt^k`` [1/s^(k+1)].
    B_jet : array_like, shape (K+1, ..., n, m)
        Jet of ``B(t)``. The batch axes ``...`` (e.g. ``N`` sample times)
        broadcast against those of ``A_jet``.

    Returns
    -------
    numpy.ndarray, shape (..., n, n*m)
        ``Gamma(t)``, block ``i`` (columns ``i*m:(i+1)*m``) is ``Gamma_i``.

    %(jet_errors)s
    """
    A_jet, B_jet, n = _checked_jets(A_jet, B_jet, "B_jet")
    need = n - 1
    A_jet = jets.truncate(A_jet, need)
    gamma = jets.truncate(B_jet, need)
    blocks = [gamma[0]]
    for _ in range(need):
        k = jets.order(gamma) - 1
        gamma = jets.truncate(jets.matmul(A_jet, gamma), k) - jets.derivative(gamma)
        blocks.append(gamma[0])
    shape = np.broadcast_shapes(*(b.shape[:-2] for b in blocks))
    blocks = [np.broadcast_to(b, shape + b.shape[-2:]) for b in blocks]
    return np.concatenate(blocks, axis=-1)


@_DOCS
def observability_matrix_ltv(A_jet, C_jet) -> np.ndarray:
    """Time-varying observability matrix of an LTV pair, exactly (dual of Silverman-Meadows).

    ``O(t) = [O_0; ...; O_{n-1}]`` (rows stacked) with ``O_0 = C`` and
    ``O_{i+1} = O_i A + d O_i / dt``, so that ``O_i x = d^i y / dt^i`` for
    the unforced system. For constant ``(A, C)`` this is
    ``control.obsv(A, C)``.

    Parameters
    ----------
    A_jet : array_like, shape (K+1, ..., n, n)
        Jet of ``A(t)``.
    C_jet : array_like, shape (K+1, ..., p, n)
        Jet of ``C(t)``; batch axes broadcast against those of ``A_jet``.

    Returns
    -------
    numpy.ndarray, shape (..., n*p, n)
        ``O(t)``, block ``i`` (rows ``i*p:(i+1)*p``) is ``O_i``.

    %(jet_errors)s
    """
    A_jet, C_jet, n = _checked_jets(A_jet, C_jet, "C_jet")
    # duality: with Gamma the Silverman-Meadows matrix of (-A^T, C^T),
    # O_i = (-1)^i Gamma_i^T (O_{i+1}^T = A^T O_i^T + d O_i^T/dt)
    p = C_jet.shape[-2]
    gamma = silverman_meadows(-np.swapaxes(A_jet, -1, -2), np.swapaxes(C_jet, -1, -2))
    blocks = [(-1) ** i * np.swapaxes(gamma[..., i * p:(i + 1) * p], -1, -2) for i in range(n)]
    return np.concatenate(blocks, axis=-2)
