"""The Examples sections of the docstrings run (doctest) and give what they say."""

import doctest
import importlib

import pytest

MODULES = ["estimation.augmented", "controllers.schedule", "estimation.sensing",
           "estimation.sensing_table", "scenario.load", "reports.outputs", "reports.markdown",
           "base.jsonable", "base.lazy", "base.docstrings", "studies.atlas.grid_runner",
           "studies.atlas.figures", "planning.maneuver_linearization"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(f"lti_microbots.{name}")
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0, f"{name} has no Examples"
    assert result.failed == 0
