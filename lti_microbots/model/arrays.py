"""Any description of one plant or of a batch of plants as coefficient arrays.

:func:`plant_arrays` turns two-robot
:class:`~lti_microbots.model.parameters.Coefficients`,
:class:`~lti_microbots.model.row.RowCoefficients`, python-control ``params``
``a1 .. e2``, or a mapping of arrays into the arrays ``a (P, N)``,
``alpha (P, N)`` and ``E (P, N, N)`` (``E[i, j]``: the dipole force of robot
``j`` on robot ``i`` per unit mass, zero diagonal) that the held-input
integrators (:mod:`~lti_microbots.model.held`, :mod:`~lti_microbots.model.contact`)
and the kernel's stepper (:mod:`~lti_microbots.model.stepping`) work on.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ..base.errors import InputError
from .parameters import Coefficients

__all__ = ["plant_arrays"]


def plant_arrays(params) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(a, alpha, E)`` of one plant or a batch: shapes (P, N), (P, N), (P, N, N).

    Parameters
    ----------
    params : Coefficients, RowCoefficients or mapping
        Two-robot :class:`~lti_microbots.model.parameters.Coefficients`, an
        N-robot :class:`~lti_microbots.model.row.RowCoefficients`, python-control
        plant params (``a1 a2 alpha1 alpha2 e1 e2``), or a mapping with arrays
        ``a`` and ``alpha`` of shape (N,) or (P, N) and either ``e_matrix``
        ((N, N) or (P, N, N)) or, for two robots, ``e`` ((2,) or (P, 2):
        ``e1`` the pull on robot 1, ``e2`` on robot 2).

    Returns
    -------
    a : numpy.ndarray (P, N)
        Drag coefficients a_i [1/s].
    alpha : numpy.ndarray (P, N)
        Magnetic sensitivities alpha_i [m/s^2 per T/m].
    E : numpy.ndarray (P, N, N)
        Interaction coefficients e_ij [m^5/s^2], zero diagonal.

    Raises
    ------
    InputError
        An unknown type, a mapping without the keys, or inconsistent shapes.
    """
    if isinstance(params, Coefficients):
        a, alpha, e = (np.asarray(params.a, float), np.asarray(params.alpha, float),
                       np.asarray(params.e, float))
        return a[None], alpha[None], _pair_matrix(e[None])
    if hasattr(params, "e_matrix") and hasattr(params, "arrays"):  # RowCoefficients
        a, alpha, e = params.arrays()
        return a[None], alpha[None], e[None]
    if not isinstance(params, Mapping):
        raise InputError("params", type(params).__name__,
                         "must be Coefficients, RowCoefficients or a mapping")
    if "a" not in params:
        try:
            a = np.array([[params["a1"], params["a2"]]], float)
            alpha = np.array([[params["alpha1"], params["alpha2"]]], float)
            e = np.array([[params["e1"], params["e2"]]], float)
        except KeyError as exc:
            raise InputError(f"params[{exc.args[0]!r}]", "<missing>",
                             "python-control plant params need a1 a2 alpha1 alpha2 e1 e2"
                             ) from None
        return a, alpha, _pair_matrix(e)
    a = np.atleast_2d(np.asarray(params["a"], float))
    alpha = np.atleast_2d(np.asarray(params["alpha"], float))
    if "e_matrix" in params:
        e = np.asarray(params["e_matrix"], float)
        e = e[None] if e.ndim == 2 else e
    else:
        e = _pair_matrix(np.atleast_2d(np.asarray(params["e"], float)))
    n = a.shape[-1]
    if alpha.shape[-1] != n or e.shape[-2:] != (n, n) or n < 2:
        raise InputError("params", f"a {a.shape}, alpha {alpha.shape}, e {e.shape}",
                         "must describe N >= 2 robots consistently")
    P = max(a.shape[0], alpha.shape[0], e.shape[0])
    return (np.broadcast_to(a, (P, n)), np.broadcast_to(alpha, (P, n)),
            np.broadcast_to(e, (P, n, n)))


def _pair_matrix(e: np.ndarray) -> np.ndarray:
    """Two-robot ``e (P, 2)`` as the matrix ``[[0, e1], [e2, 0]]`` (P, 2, 2)."""
    E = np.zeros(e.shape[:-1] + (2, 2))
    E[..., 0, 1] = e[..., 0]
    E[..., 1, 0] = e[..., 1]
    return E
