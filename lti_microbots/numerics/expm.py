"""Matrix exponentials of batches of small matrices, and the phi functions of ETD schemes.

scipy's :func:`scipy.linalg.expm` takes one matrix (or loops over a stack in
Python); the loops of the toolbox need ``e^{hA}`` for thousands of small
matrices at once (one per plant of a batch, per period of a grid, per
candidate design). :func:`expm_batch` is the one batched version of the
package: scaling and squaring with a Taylor polynomial, vectorised over the
batch, each matrix scaled by its own norm (so a run's numbers do not depend
on the batch it is in). :func:`phi_functions` gives ``e^{hL}`` and
``phi_1..3(hL)`` of exponential time differencing from one exponential of an
augmented matrix.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["expm_batch", "phi_functions"]


def expm_batch(m, order: int = 14) -> np.ndarray:
    """Matrix exponentials of a batch of small matrices ``(..., n, n)``.

    Scaling and squaring with a degree-``order`` Taylor polynomial: each
    matrix is divided by ``2^s`` until its infinity norm is at most 1/2
    (``s`` chosen per matrix), where order 14 truncates below 1e-16
    relative, then squared ``s`` times. Tested against
    :func:`scipy.linalg.expm` to 1e-13 relative on random and stiff matrices.

    Parameters
    ----------
    m : array_like, shape (..., n, n)
        The matrices (dimensionless, e.g. ``h A`` with ``h`` a time step [s]).
    order : int, optional
        Degree of the Taylor polynomial (default 14).

    Returns
    -------
    numpy.ndarray, shape (..., n, n)
        ``expm(m)`` matrix by matrix.

    Examples
    --------
    >>> import numpy as np
    >>> from lti_microbots.numerics.expm import expm_batch
    >>> rot = np.array([[[0.0, -np.pi], [np.pi, 0.0]], [[0.0, 0.0], [0.0, 1.0]]])
    >>> np.round(expm_batch(rot), 12).tolist()   # a half turn, and diag(1, e)
    [[[-1.0, -0.0], [0.0, -1.0]], [[1.0, 0.0], [0.0, 2.718281828459]]]
    """
    m = np.asarray(m, float)
    n = m.shape[-1]
    if m.ndim < 2 or m.shape[-2] != n:
        from ..base.errors import InputError

        raise InputError("m", m.shape, "must have shape (..., n, n)")
    norm = np.max(np.sum(np.abs(m), axis=-1), axis=-1)  # inf-norm of each matrix
    with np.errstate(divide="ignore"):
        s = np.where(norm > 0.5, np.ceil(np.log2(np.maximum(norm, 1e-300) / 0.5)), 0.0)
    s = s.astype(int)
    a = m / (2.0 ** s)[..., None, None]
    out = np.broadcast_to(np.eye(n), m.shape).copy()
    term = out.copy()
    for j in range(1, order + 1):
        term = term @ a / j
        out = out + term
    for k in range(int(s.max()) if s.size else 0):
        square = s > k  # only the matrices that were scaled this many times
        out = np.where(square[..., None, None], out @ out, out)
    return out


def quarter_norm_squarings(M) -> int:
    """Squarings ``s`` of scaling and squaring to 1-norm <= 1/4, one ``s`` for the whole batch.

    ``s`` is the smallest integer >= 0 with ``||M / 2^s||_1 <= 1/4`` for the
    largest column-sum norm of the batch ``M`` (..., n, n) (0 for an empty
    batch): the scaling of the degree-12 Taylor exponentials of
    :func:`lti_microbots.estimation.ekf.expm_small` and
    :func:`lti_microbots.studies.atlas.gramian.expm_batch_ps`. Raises
    :class:`~lti_microbots.base.errors.ComputationError` for non-finite entries.
    """
    norm = float(np.max(np.sum(np.abs(M), axis=-2))) if M.size else 0.0
    if not math.isfinite(norm):
        from ..base.errors import ComputationError

        raise ComputationError(f"matrix exponential of a non-finite matrix (1-norm {norm})")
    return max(0, math.ceil(math.log2(norm / 0.25))) if norm > 0.25 else 0


def phi_functions(L, h: float):
    """``e^{hL}`` and ``phi_1, phi_2, phi_3`` of ``hL`` for a batch of matrices ``L``.

    ``phi_k(z) = sum_j z^j / (j + k)!`` (Cox and Matthews 2002), all four read
    off one exponential of the block matrix ``[[hL, I, 0, 0], [0, 0, I, 0],
    [0, 0, 0, I], [0, 0, 0, 0]]`` (Sidje 1998).

    Parameters
    ----------
    L : array_like, shape (..., n, n)
        The linear part of ``x' = L x + N(x)`` [1/s].
    h : float
        The step [s].

    Returns
    -------
    tuple of 4 numpy.ndarray, each (..., n, n)
        ``e^{hL}``, ``phi_1(hL)``, ``phi_2(hL)``, ``phi_3(hL)``.
    """
    L = np.asarray(L, float)
    n = L.shape[-1]
    m = np.zeros(L.shape[:-2] + (4 * n, 4 * n))
    eye = np.eye(n)
    m[..., :n, :n] = h * L
    m[..., :n, n:2 * n] = eye
    m[..., n:2 * n, 2 * n:3 * n] = eye
    m[..., 2 * n:3 * n, 3 * n:] = eye
    ex = expm_batch(m)
    return (ex[..., :n, :n], ex[..., :n, n:2 * n], ex[..., :n, 2 * n:3 * n],
            ex[..., :n, 3 * n:])
