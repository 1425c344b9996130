"""Numerical building blocks: exact jets (Taylor derivatives), the safe gap-formula parser,
batched matrix exponentials.

The names below load lazily (PEP 562): importing the package imports none of its
modules.
"""

from ..base.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "expm": ("expm_batch", "phi_functions"),
    "expressions": (
        "ALLOWED_FUNCTIONS", "CONSTANT_NAMES", "MAX_DEPTH", "MAX_DERIVATIVE_NODES", "MAX_EXPONENT",
        "MAX_NODES", "MAX_TEXT_LENGTH", "T", "TimeFunction", "parse_expression",
    ),
    "jets": ("order", "constant", "derivative", "truncate", "mul", "matmul", "inv", "power"),
})
