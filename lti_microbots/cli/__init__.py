"""The command line: argument parsing, exit status and one handler per command.

The names below load lazily (PEP 562): importing the package imports none of its
modules.
"""

from ..base.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "commands": (
        "plan", "controllability", "observability", "simulate", "montecarlo", "compare",
        "reproduce", "atlas",
    ),
    "entry": ("main", "build_parser"),
})
