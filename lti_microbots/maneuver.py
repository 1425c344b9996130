"""Maneuvers of N robots in a row: planning, controllability along them, TV-LQR tracking.

For N > 2 robots there is no Lemma 1; a maneuver is planned as an optimal
control problem, checked for controllability along its reference, and tracked
by a sampled-data TV-LQR. Each idea has its module; import from them:

* :mod:`lti_microbots.maneuver_plan`: the plan (direct single shooting, warm
  start, the exact reference and its verdict): ``ManeuverPlan``,
  ``plan_maneuver``, ``maneuver_from_input``, ``reference_segments``;
* :mod:`lti_microbots.maneuver_linearization`: the linearization along a
  maneuver and its controllability: ``maneuver_ltv``,
  ``ManeuverControllability``, ``maneuver_controllability``,
  ``RESOLVED_AGREEMENT``, ``row_coordinates``, ``row_scales``, ``state_scales``;
* :mod:`lti_microbots.maneuver_tracking`: the TV-LQR tracking loop on the
  nonlinear row: ``TrackingResult``, ``track_maneuver``.

Every one of those names stays importable from here.

Examples
--------
>>> from lti_microbots import maneuver, maneuver_linearization
>>> maneuver.row_coordinates is maneuver_linearization.row_coordinates
True
"""

from __future__ import annotations

from .maneuver_linearization import (  # noqa: F401  (re-exported)
    GRAMIAN_RTOLS,
    RESOLVED_AGREEMENT,
    SM_RESOLUTION,
    ManeuverControllability,
    maneuver_controllability,
    maneuver_ltv,
    row_coordinates,
    row_scales,
    state_scales,
)
from .maneuver_plan import (  # noqa: F401  (re-exported)
    ManeuverPlan,
    maneuver_from_input,
    plan_maneuver,
    reference_segments,
)
from .maneuver_tracking import TrackingResult, track_maneuver  # noqa: F401  (re-exported)

__all__: list[str] = []  # nothing is defined here: the API reference documents the new homes
