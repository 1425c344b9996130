"""Measurement models ``y = H x + w`` of the two-robot plant.

A medical imager gives positions at best, and susceptibility artifacts may
leave a single piece of position information for both robots. The models
(:data:`MEASUREMENT_MODELS`), ``w`` white Gaussian with std ``sigma`` per
output:

* ``full``: ``[p1, p2, v1, v2]`` (the paper's Assumption 1; stds in m and m/s);
* ``positions``: ``[p1, p2]``;
* ``single``: ``p1`` only;
* ``centroid``: ``(p1 + p2) / 2``, the artifact case (one number for both robots).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..base.docstrings import Fragments
from ..base.errors import InputError

__all__ = ["MEASUREMENT_MODELS", "MODEL_DEFINITIONS", "MeasurementModel", "measurement_model",
           "check_model_name", "positive_number", "positive_numbers", "nonnegative_number"]

#: Docstring fragments of the number checks.
_DOCS = Fragments(
    entry="""
        key : str
            Name of the entry, for the error message.
        value : object
            The value given.""",
    returns_value="""
        Returns
        -------
        float
            The value.""",
)


#: ``name -> (H, labels, units)`` of each measurement model: ``H`` (p, 4) maps
#: ``[p1, p2, v1, v2]`` to the p outputs, named ``labels`` in ``units``.
MODEL_DEFINITIONS = {
    "full": (np.eye(4), ("p1", "p2", "v1", "v2"), ("m", "m", "m/s", "m/s")),
    "positions": (np.eye(4)[:2], ("p1", "p2"), ("m", "m")),
    "single": (np.eye(4)[:1], ("p1",), ("m",)),
    "centroid": (np.array([[0.5, 0.5, 0.0, 0.0]]), ("(p1+p2)/2",), ("m",)),
}
#: Names of the measurement models.
MEASUREMENT_MODELS = tuple(MODEL_DEFINITIONS)


@dataclass(frozen=True, eq=False)
class MeasurementModel:
    """``y = H x + w`` with ``w ~ N(0, diag(std^2))``.

    Attributes
    ----------
    name : str
        One of :data:`MEASUREMENT_MODELS`.
    H : numpy.ndarray
        Output matrix (p, 4) on ``[p1, p2, v1, v2]``.
    std : numpy.ndarray
        Noise std per output (p,) [m, or m/s for the velocities of ``full``].
    labels : tuple of str
        Output names (``p1``, ``(p1+p2)/2``, ...).
    units : tuple of str
        Output units (``m`` or ``m/s``).
    """

    name: str
    H: np.ndarray
    std: np.ndarray
    labels: tuple[str, ...]
    units: tuple[str, ...]

    @property
    def p(self) -> int:
        """Number of outputs."""
        return self.H.shape[0]

    @property
    def R(self) -> np.ndarray:
        """Measurement noise covariance ``diag(std^2)``."""
        return np.diag(self.std**2)

    def matrix(self, n: int = 4) -> np.ndarray:
        """H padded with zero columns to ``n`` states (the augmented ``vf`` is not measured)."""
        out = np.zeros((self.p, n))
        out[:, :4] = self.H
        return out


def check_model_name(key: str, name) -> str:
    """``name`` if it is one of :data:`MEASUREMENT_MODELS`.

    Parameters
    ----------
    key : str
        Name of the entry, for the error message (``"--measure"``, ``"observer.model"``).
    name : object
        The model name given.

    Returns
    -------
    str
        ``name``.

    Raises
    ------
    InputError
        Not a known model name.
    """
    if not isinstance(name, str) or name not in MODEL_DEFINITIONS:
        raise InputError(key, name, f"must be one of {', '.join(MEASUREMENT_MODELS)}")
    return name


def _number(key, value, unit, *, zero: bool) -> float:
    """A finite float > 0 (``zero``: >= 0), else the :class:`InputError` naming ``key``."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InputError(key, value, "must be a number", unit)
    value = float(value)
    if not (math.isfinite(value) and (value >= 0 if zero else value > 0)):
        raise InputError(key, value, f"must be finite and {'>=' if zero else '>'} 0", unit)
    return value


@_DOCS
def positive_number(key: str, value, unit: str = "") -> float:
    """``value`` as a float if it is a finite number > 0.

    Parameters
    ----------
    %(entry)s
    unit : str, optional
        Unit printed in the error message.

    %(returns_value)s

    Raises
    ------
    InputError
        Not a number (booleans included), not finite, or <= 0.
    """
    return _number(key, value, unit, zero=False)


def positive_numbers(key: str, value, length: int, unit: str = "") -> tuple[float, ...]:
    """A number (broadcast to ``length``) or a list of ``length`` numbers, all finite and > 0.

    Parameters
    ----------
    key : str
        Name of the entry; list items are reported as ``key[i]``.
    value : float or sequence of float
        The value given.
    length : int
        Number of values wanted.
    unit : str, optional
        Unit printed in the error message.

    Returns
    -------
    tuple of float
        ``length`` values.

    Raises
    ------
    InputError
        A list of the wrong length, or an item that :func:`positive_number` refuses.
    """
    if isinstance(value, (list, tuple, np.ndarray)):
        value = list(value)
        if len(value) != length:
            raise InputError(key, value, f"must be one number or a list of {length}, "
                                         f"not {len(value)}", unit)
        return tuple(positive_number(f"{key}[{i}]", v, unit) for i, v in enumerate(value))
    return (positive_number(key, value, unit),) * length


@_DOCS
def nonnegative_number(key: str, value, unit: str = "m/s^2") -> float:
    """``value`` as a float if it is a finite number >= 0.

    Parameters
    ----------
    %(entry)s
    unit : str, optional
        Unit printed in the error message (default m/s^2, the acceleration stds).

    %(returns_value)s

    Raises
    ------
    InputError
        Not a number, not finite, or < 0.
    """
    return _number(key, value, unit, zero=True)


def measurement_model(name: str, std, *, key: str = "measure",
                      std_key: str | None = None) -> MeasurementModel:
    """Build a measurement model by name with noise ``std`` (a number or one per output).

    Parameters
    ----------
    name : str
        One of :data:`MEASUREMENT_MODELS`.
    std : float or sequence of float
        Noise std of the outputs [m, or m/s for velocities]: one number for
        all, or one per output.
    key : str, optional
        Name of the model entry in error messages (default ``measure``).
    std_key : str, optional
        Name of the std entry in error messages (default ``key + "_std"``).

    Returns
    -------
    MeasurementModel
        The model with ``H`` copied from :data:`MODEL_DEFINITIONS`.

    Raises
    ------
    InputError
        Unknown name, or a std that is not a finite number > 0.

    Examples
    --------
    >>> from lti_microbots.estimation.measurement import measurement_model
    >>> m = measurement_model("positions", 1e-5)
    >>> m.p, m.labels, m.std.tolist(), m.H.shape
    (2, ('p1', 'p2'), [1e-05, 1e-05], (2, 4))
    """
    name = check_model_name(key, name)
    H, labels, units = MODEL_DEFINITIONS[name]
    std = positive_numbers(std_key or f"{key}_std", std, H.shape[0], "SI")
    return MeasurementModel(name, H.copy(), np.array(std), labels, units)
