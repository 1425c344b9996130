"""The Examples sections of the docstrings run (doctest) and give what they say."""

import doctest
import importlib

import pytest

MODULES = ["augmented", "controllers", "sensing", "sensing_table", "scenario", "outputs",
           "reports", "jsonable", "maneuver", "atlas", "atlas_figures",
           "maneuver_linearization"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(f"lti_microbots.{name}")
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0, f"{name} has no Examples"
    assert result.failed == 0
