"""The ``[sensing]`` table of a scenario: its keys, presets and validation.

A core module (parsing): :mod:`lti_microbots.scenario.load` validates the table
with :func:`sensing_spec` without importing the sensing machinery of
:mod:`lti_microbots.estimation.sensing` (schedules, estimators), which re-exports every
name here. The table (docs/sensing.md)::

    [sensing]
    preset = "mri"              # or "camera": the named defaults of PRESETS (optional)
    period = 0.05               # [s] between measurements, a multiple of sample_time
    delay = 1                   # whole measurement periods of latency
    position_std = [5e-4, 5e-4] # [m] position noise std per robot (one number: both)
    artifact_size = 15e-3       # [m] diameter of the MRI artifact of the larger robot
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..base.docstrings import Fragments
from ..base.errors import InputError

__all__ = [
    "PRESETS",
    "SENSING_KEYS",
    "PERIOD_RTOL",
    "SensingSpec",
    "sensing_spec",
    "check_period",
    "check_delay",
    "check_latency",
]

#: Docstring fragments of the delay checks.
_DOCS = Fragments(
    delay_key="""
        key : str, optional
            Name of the entry in error messages (default ``"sensing.delay"``).""",
    returns_delay="""
        Returns
        -------
        int
            The delay.""",
)

#: Keys of the ``[sensing]`` table.
SENSING_KEYS = ("preset", "period", "delay", "position_std", "artifact_size")

#: Named defaults (docs/sensing.md gives the figures they rest on). Keys given in the
#: table override the preset's.
PRESETS = {
    # an optical camera on a microscope: 100 frames/s, one frame of latency (exposure,
    # transfer, segmentation), centroid of a blob of tens of pixels of ~10 um: ~20 um
    "camera": {"period": 0.01, "delay": 1, "position_std": (20e-6, 20e-6),
               "artifact_size": None},
    # real-time MRI tracking: 20 images/s, one image of latency (reconstruction and
    # localization), sub-mm localization (0.5 mm) of an artifact 15 mm across
    "mri": {"period": 0.05, "delay": 1, "position_std": (5e-4, 5e-4),
            "artifact_size": 15e-3},
}

#: Relative tolerance of "a multiple of the control period".
PERIOD_RTOL = 1e-9


@dataclass(frozen=True)
class SensingSpec:
    """The validated ``[sensing]`` table (None: the default of each key).

    Attributes
    ----------
    preset : str or None
        ``"camera"`` or ``"mri"`` (its values fill the keys not given).
    period : float or None
        Measurement period Tp [s] (None: the control period).
    delay : int
        Measurement periods between the instant measured and its arrival.
    position_std : tuple of 2 floats or None
        Position noise std of robot 1 and robot 2 [m] (None: ``simulation.noise_std``).
    artifact_size : float or None
        Artifact diameter [m] of the robot with the larger magnetic moment
        (``centroid`` model; None: the plain mean ``(p1 + p2)/2``).
    """

    preset: str | None = None
    period: float | None = None
    delay: int = 0
    position_std: tuple | None = None
    artifact_size: float | None = None


def check_period(value, *, sample_time: float, key: str = "sensing.period",
                 duration: float | None = None) -> int:
    """The stride ``m = Tp / Ts`` (an integer >= 1) of a measurement period.

    Tolerance-aware: ``|Tp / Ts - round(Tp / Ts)| <= 1e-9 Tp / Ts``. With
    ``duration``, also ``Tp <= duration`` (a longer period measures once).

    Parameters
    ----------
    value : float
        Measurement period Tp [s].
    sample_time : float
        Control period Ts [s].
    key : str, optional
        Name of the entry in error messages (default ``"sensing.period"``).
    duration : float, optional
        The horizon [s] (default: not checked against it).

    Returns
    -------
    int
        The stride m.

    Raises
    ------
    InputError
        Not a finite number > 0, or not a whole multiple of the control period.

    Examples
    --------
    >>> from lti_microbots.estimation.sensing_table import check_period
    >>> check_period(0.003, sample_time=0.001)
    3
    """
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InputError(key, value, "must be a number (seconds between measurements)", "s")
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise InputError(key, value, "must be finite and > 0", "s")
    if duration is not None and not value <= duration:
        raise InputError(key, value, f"must be <= the horizon duration = {duration:.6g} s", "s")
    ratio = value / float(sample_time)
    # from 2^53 on (or nan), a float is no longer a whole number of periods
    m = round(ratio) if ratio < 2.0**53 else 0
    if m < 1 or abs(ratio - m) > PERIOD_RTOL * max(1.0, ratio):
        raise InputError(key, value, f"must be a whole multiple of the control period "
                                     f"sample_time = {sample_time:.6g} s (here {ratio:.6g} x)",
                         "s")
    return int(m)


@_DOCS
def check_delay(value, key: str = "sensing.delay") -> int:
    """A delay in whole measurement periods: an integer >= 0 (TOML integer, or a CLI string).

    Parameters
    ----------
    value : int or str
        The delay (measurement periods).
    %(delay_key)s

    %(returns_delay)s

    Raises
    ------
    InputError
        Not a non-negative integer.
    """
    if isinstance(value, str):
        try:
            value = int(value.strip())
        except ValueError:
            raise InputError(key, value, "must be a non-negative integer (measurement "
                                         "periods)") from None
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise InputError(key, value, "must be a non-negative integer (measurement periods)")
    return int(value)


@_DOCS
def check_latency(delay: int, *, stride: int, sample_time: float, duration: float,
                  key: str = "sensing.delay") -> int:
    """A delay that lets a measurement arrive within the horizon: ``d m Ts < duration``.

    Parameters
    ----------
    delay : int
        Latency d in measurement periods (already an integer >= 0).
    stride : int
        Control steps per measurement period m.
    sample_time : float
        Control period Ts [s].
    duration : float
        The horizon [s].
    %(delay_key)s

    %(returns_delay)s

    Raises
    ------
    InputError
        The first measurement would arrive at or after the end of the horizon.
    """
    latency = delay * stride * float(sample_time)
    if delay and not latency < duration:
        raise InputError(key, delay, f"the latency delay x period = {delay} x "
                         f"{stride * float(sample_time):.6g} s = {latency:.6g} s must be < the "
                         f"horizon duration = {duration:.6g} s (no measurement would arrive)")
    return int(delay)


def _check_table(table, name: str, keys) -> None:
    """Raise :class:`InputError` unless ``table`` is a dict with no key outside ``keys``.

    ``name`` is the table's name (``"sensing"``): the errors name ``sensing.<key>``.
    """
    if not isinstance(table, dict):
        raise InputError(name, table, "must be a table")
    for key in table:
        if key not in keys:
            shown = key if str(key).isidentifier() else repr(key)
            raise InputError(f"{name}.{shown}", table[key],
                             f"unknown key (allowed in [{name}]: {', '.join(keys)})")


def _std_pair(key, value):
    if isinstance(value, (list, tuple)):
        if len(value) != 2:
            raise InputError(key, list(value), "must be one number or a list of 2 (one per "
                                               "robot)", "m")
        vals = value
    else:
        vals = (value, value)
    out = []
    for i, v in enumerate(vals):
        k = f"{key}[{i}]" if isinstance(value, (list, tuple)) else key
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
                or not (math.isfinite(float(v)) and float(v) > 0):
            raise InputError(k, v, "must be a finite number > 0", "m")
        out.append(float(v))
    return tuple(out)


def sensing_spec(table, *, sample_time: float, duration: float | None = None) -> SensingSpec:
    """Validate a raw ``[sensing]`` table against the control period (and the horizon).

    Parameters
    ----------
    table : dict
        The raw table (untrusted).
    sample_time : float
        Control period Ts [s].
    duration : float, optional
        The horizon [s]: the period must not exceed it, and a measurement must
        arrive before it ends (default: not checked).

    Returns
    -------
    SensingSpec
        The validated table, a preset's values filling the keys not given.

    Raises
    ------
    InputError
        Unknown key or preset, a period that is not a multiple of the control
        period or exceeds the horizon, a delay that is not a non-negative
        integer or lets no measurement arrive within the horizon, a std or
        artifact size that is not > 0 (the key named: ``sensing.period``, ...).
    """
    _check_table(table, "sensing", SENSING_KEYS)
    preset = table.get("preset")
    base = {}
    if preset is not None:
        if not isinstance(preset, str) or preset not in PRESETS:
            raise InputError("sensing.preset", preset, f"must be one of {', '.join(PRESETS)}")
        base = dict(PRESETS[preset])
    vals = {**base, **{k: v for k, v in table.items() if k != "preset"}}
    period = vals.get("period")
    stride = 1
    if period is not None:
        stride = check_period(period, sample_time=sample_time, key="sensing.period",
                              duration=duration)
        period = float(period)
    delay = check_delay(vals.get("delay", 0), "sensing.delay")
    if duration is not None:
        check_latency(delay, stride=stride, sample_time=sample_time, duration=duration)
    std = vals.get("position_std")
    std = None if std is None else _std_pair("sensing.position_std", std)
    art = vals.get("artifact_size")
    if art is not None:
        if isinstance(art, bool) or not isinstance(art, (int, float)) \
                or not (math.isfinite(float(art)) and float(art) > 0):
            raise InputError("sensing.artifact_size", art, "must be a finite number > 0", "m")
        art = float(art)
    return SensingSpec(preset, period, delay, std, art)
