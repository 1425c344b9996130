"""Every public name of the flat modules of earlier releases still imports from its old path.

``tests/data/former_all.json`` holds the ``__all__`` of every module as it was
before the package was split into its layers (the facades ``observer`` and
``maneuver`` with the names they re-exported; key ``""`` the top level). Each
name must resolve from its old path to the very object of its new home; when
the old path is not the name's home any more, the access gives one
:class:`DeprecationWarning` that names the new home.
"""

from __future__ import annotations

import importlib
import json
import re
import warnings
from pathlib import Path

import pytest

DATA = Path(__file__).parent / "data" / "former_all.json"
FORMER_ALL: dict[str, list[str]] = json.loads(DATA.read_text())
CASES = [(old, name) for old, names in sorted(FORMER_ALL.items()) for name in names]


def _get(old: str, name: str):
    module = importlib.import_module(f"lti_microbots.{old}" if old else "lti_microbots")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        obj = getattr(module, name)
    return module, obj, [w for w in caught if issubclass(w.category, DeprecationWarning)]


def test_the_table_of_former_names_is_the_full_surface():
    assert len(CASES) > 600 and len(FORMER_ALL) > 75
    assert "run_loop" in FORMER_ALL["kernel"] and "design_filter" in FORMER_ALL["observer"]


@pytest.mark.parametrize("old, name", CASES)
def test_former_name_resolves_to_its_new_home(old, name):
    module, obj, deprecations = _get(old, name)
    if not deprecations:  # still a home: the old path is a package that exports the name
        assert hasattr(module, "__path__") or not old, (old, name)
        assert name in module.__all__, (old, name)
        return
    assert len(deprecations) == 1, [str(w.message) for w in deprecations]
    message = str(deprecations[0].message)
    home = re.search(r"from (lti_microbots[\w.]*)", message).group(1)
    assert getattr(importlib.import_module(home), name) is obj, (old, name, home)
    assert home != f"lti_microbots.{old}" and name in message


def test_a_former_module_refuses_a_name_it_never_had():
    module = importlib.import_module("lti_microbots.kernel")
    with pytest.raises(AttributeError, match="architecture"):
        module.no_such_name  # noqa: B018
    assert "run_loop" in dir(module)


def test_names_moved_in_earlier_releases_have_a_deprecation_path():
    """``gramians.minimum_energy_input`` moved to steering before the layers; it resolves."""
    from lti_microbots.ltv.steering import minimum_energy_input

    with pytest.warns(DeprecationWarning, match="lti_microbots.ltv.steering"):
        from lti_microbots.gramians import minimum_energy_input as old
    assert old is minimum_energy_input


def test_the_package_uses_no_former_path():
    """Library code imports new homes only (the test suite turns the warning into an error)."""
    import subprocess
    import sys

    code = ("import warnings, pkgutil, importlib, lti_microbots\n"
            "warnings.simplefilter('error', DeprecationWarning)\n"
            "for m in pkgutil.walk_packages(lti_microbots.__path__, 'lti_microbots.'):\n"
            "    if not m.name.endswith('__main__'): importlib.import_module(m.name)\n")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr[-2000:]
