"""Linear time-varying analysis (transitional package of the ``nonlinear`` branch).

A package ``lti_microbots/ltv/`` shadows the module ``lti_microbots/ltv.py``
beside it, so until the layout move replaces this file, the package runs that
module's code in its own namespace: ``lti_microbots.ltv`` keeps its whole API
(same objects, same ``__module__``) and ``lti_microbots.ltv.lie`` is the Lie
accessibility of the row (:mod:`lti_microbots.ltv.lie`).
"""

from pathlib import Path as _Path

__package__ = "lti_microbots"  # the flat module's relative imports resolve in the package
_FLAT = _Path(__file__).resolve().parent.parent / "ltv.py"
exec(compile(_FLAT.read_text(), str(_FLAT), "exec"))  # noqa: S102
__package__ = "lti_microbots.ltv"
del _Path, _FLAT
