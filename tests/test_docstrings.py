"""Every public function and class documents its parameters (numpydoc), and the
key functions' Examples run.

Adapted from python-control's ``control/tests/docstrings_test.py``: for every
module of lti_microbots, every function and class in ``__all__`` that the
module defines (re-exports are checked where they are defined) must have a
docstring whose numpydoc ``Parameters`` section names exactly the
signature's parameters (none missing, none stale), and functions that return
something must have a ``Returns`` (or ``Yields``) section. Dataclasses
document their fields under ``Parameters`` or ``Attributes``.

Unlike python-control, which only warns, a missing or stale name fails here,
and names are matched as numpydoc parses them (``x1_0, v1_0 : float``
documents both), not by a regular expression on the raw text, and every entry
must give a type and a description.
"""

from __future__ import annotations

import ast
import dataclasses
import doctest
import importlib
import inspect
import pkgutil
import textwrap
import warnings

import pytest
from numpydoc.docscrape import ClassDoc, FunctionDoc

import lti_microbots

#: Modules still being documented on other branches of this session; the lead
#: empties this set at merge. Every module not listed here is checked in full.
PENDING: set[str] = set()

#: Modules whose docstring Examples (doctests citing the paper's equations) are run.
DOCTESTED = ["model.plant", "ltv.linearization", "ltv.controllability", "planning.trajectory",
             "controllers.backstepping_paper", "numerics.jets", "numerics.expressions",
             "numerics.formula_parser",
             "model.parameters", "base.errors", "base.limits", "model.row", "ltv.system"]

#: Every module and package of lti_microbots, as dotted paths below it ("model.plant").
MODULES = sorted(m.name.removeprefix("lti_microbots.")
                 for m in pkgutil.walk_packages(lti_microbots.__path__, "lti_microbots.")
                 if not m.name.rpartition(".")[2].startswith("_"))


def _public(module):
    """(name, object) for the functions and classes in ``__all__`` defined in ``module``."""
    for name in getattr(module, "__all__", []):
        obj = getattr(module, name)
        if getattr(obj, "__module__", None) != module.__name__:
            continue  # a re-export: checked where it is defined
        if inspect.isfunction(obj) or inspect.isclass(obj):
            yield name, obj


def _documented(section) -> list[str]:
    """Names in a numpydoc section (``a, b : float`` names a and b; ``**kw`` -> kw)."""
    names = []
    for p in section:
        names.extend(n.strip().lstrip("*") for n in p.name.split(",") if n.strip())
    return names


def _returns_value(func) -> bool:
    """True when ``func`` returns something: a non-None annotation, else a ``return x``."""
    ann = inspect.signature(func).return_annotation
    if ann is not inspect.Signature.empty:
        return ann not in (None, "None")
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(func)))
    except (OSError, TypeError, SyntaxError):
        return False
    body = tree.body[0]

    def walk(node):  # returns of this function only, not of nested functions
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda,
                                  ast.ClassDef)):
                continue
            if isinstance(child, ast.Return) and child.value is not None:
                return True
            if walk(child):
                return True
        return False

    return walk(body)


def _instance_names(cls) -> set[str]:
    """Names the class's own methods assign as ``self.name = ...`` (instance attributes)."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError, SyntaxError):
        return set()
    return {node.attr for node in ast.walk(tree)
            if isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store)
            and isinstance(node.value, ast.Name) and node.value.id == "self"}


def _signature_names(func, drop_first: bool = False) -> list[str]:
    params = list(inspect.signature(func).parameters.values())
    if drop_first:
        params = params[1:]
    return [p.name for p in params]


def _problems(name: str, obj) -> list[str]:
    """What is wrong with the docstring of ``obj`` (empty when it is complete)."""
    if not inspect.getdoc(obj):
        return [f"{name}: no docstring"]
    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpydoc warns on unknown or malformed sections
        try:
            doc = (ClassDoc(obj, config={"show_class_members": False})  # no auto lists
                   if inspect.isclass(obj) else FunctionDoc(obj))
        except Exception as exc:  # noqa: BLE001 - any parse problem is a failure
            return [f"{name}: numpydoc cannot parse the docstring ({exc})"]
    if inspect.isclass(obj):
        listed = _documented(doc["Parameters"]) + _documented(doc["Attributes"])
        if dataclasses.is_dataclass(obj):
            wanted = [f.name for f in dataclasses.fields(obj)]
        elif "__init__" in vars(obj) or any("__init__" in vars(b) for b in obj.__mro__[1:-1]
                                           if b.__module__.startswith("lti_microbots")):
            wanted = _signature_names(obj.__init__, drop_first=True)
        else:
            wanted = []
        missing = [n for n in wanted if n not in listed]
        # a stale name is documented but neither a parameter nor an attribute of the class
        stale = [n for n in _documented(doc["Parameters"]) if n not in wanted]
        stale += [n for n in _documented(doc["Attributes"])
                  if n not in wanted and not hasattr(obj, n) and n not in _instance_names(obj)]
    else:
        listed = _documented(doc["Parameters"])
        wanted = _signature_names(obj)
        missing = [n for n in wanted if n not in listed]
        stale = [n for n in listed if n not in wanted]
        if _returns_value(obj) and not (doc["Returns"] or doc["Yields"]):
            out.append(f"{name}: no Returns section")
    out += [f"{name}: parameter {n!r} not documented" for n in missing]
    out += [f"{name}: documents {n!r}, which is not in the signature" for n in stale]
    for section in ("Parameters", "Attributes"):
        for p in doc[section]:  # every entry says what it is: a type and a description
            if not p.type.strip() and not p.name.startswith("*"):
                out.append(f"{name}: {section} entry {p.name!r} has no type")
            if not "".join(p.desc).strip():
                out.append(f"{name}: {section} entry {p.name!r} has no description")
        names = _documented(doc[section]) if section in doc else []
        if len(set(names)) != len(names):
            out.append(f"{name}: a name is documented twice under {section}")
    return out


@pytest.mark.parametrize("module_name", MODULES)
def test_docstrings(module_name):
    if module_name in PENDING:
        pytest.skip(f"{module_name}: being documented on another branch (PENDING)")
    module = importlib.import_module(f"lti_microbots.{module_name}")
    assert inspect.getdoc(module), f"{module_name}: no module docstring"
    problems = [p for name, obj in _public(module) for p in _problems(name, obj)]
    assert problems == [], "\n".join(problems)


def test_pending_names_real_modules():
    assert PENDING <= set(MODULES), sorted(PENDING - set(MODULES))


def test_checker_catches_missing_stale_and_returns():
    # the checker itself: each defect below must be reported
    def f(a, b):
        """Sum.

        Parameters
        ----------
        a : float
        c : float
            Stale.
        """
        return a + b

    got = _problems("f", f)
    assert "f: Parameters entry 'a' has no description" in got
    assert "f: parameter 'b' not documented" in got
    assert "f: documents 'c', which is not in the signature" in got
    assert "f: no Returns section" in got

    @dataclasses.dataclass
    class D:
        """A record.

        Attributes
        ----------
        x : float
            Documented.
        """

        x: float
        y: float

    assert _problems("D", D) == ["D: parameter 'y' not documented"]


@pytest.mark.parametrize("module_name", DOCTESTED)
def test_examples_run(module_name):
    module = importlib.import_module(f"lti_microbots.{module_name}")
    flags = doctest.NORMALIZE_WHITESPACE | doctest.ELLIPSIS
    result = doctest.testmod(module, optionflags=flags, report=True, verbose=False)
    assert result.attempted > 0, f"{module_name}: no doctest examples"
    assert result.failed == 0, f"{module_name}: {result.failed} example(s) failed"


@pytest.mark.parametrize("qualname, equation", [
    ("model.plant.dynamics", "(6)"),
    ("ltv.linearization.state_matrix_jet", "(8)"),
    ("ltv.controllability.det_gamma_closed_form", "(13)"),
    ("planning.trajectory.plan_reference", "Lemma 1"),
    ("controllers.backstepping.paper_delta", "(22)"),
])
def test_key_functions_have_examples_citing_their_equation(qualname, equation):
    module_name, _, name = qualname.rpartition(".")
    obj = getattr(importlib.import_module(f"lti_microbots.{module_name}"), name)
    doc = FunctionDoc(obj)
    examples = "\n".join(doc["Examples"])
    assert ">>>" in examples, f"{qualname}: no Examples"
    assert equation in inspect.getdoc(obj), f"{qualname} does not cite {equation}"
