"""Shared docstring fragments (``lti_microbots.base.docstrings``) are filled in completely.

Every docstring of the package that names a fragment (``%(name)s``) in its
source must, once imported, hold that fragment's text and no placeholder:
``help()``, Sphinx and numpydoc read the filled text.
"""

import ast
import importlib
import pathlib

import pytest

import lti_microbots
from lti_microbots.base.docstrings import PLACEHOLDER, Fragments

PACKAGE = pathlib.Path(lti_microbots.__file__).parent


def _module_name(path: pathlib.Path) -> str:
    parts = ("lti_microbots",) + path.relative_to(PACKAGE).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _placeholder_docs():
    """(module, qualified name, placeholder names) of every docstring naming a fragment."""
    for path in sorted(PACKAGE.rglob("*.py")):
        if path == PACKAGE / "base" / "docstrings.py":
            continue  # the mechanism's own docstrings show placeholders as text
        tree = ast.parse(path.read_text())
        todo = [(node, node.name) for node in tree.body
                if isinstance(node, (ast.FunctionDef, ast.ClassDef))]
        while todo:
            node, qualname = todo.pop()
            doc = ast.get_docstring(node, clean=False) or ""
            names = tuple(PLACEHOLDER.findall(doc))
            if names:
                yield _module_name(path), qualname, names
            if isinstance(node, ast.ClassDef):
                todo += [(child, f"{qualname}.{child.name}") for child in node.body
                         if isinstance(child, (ast.FunctionDef, ast.ClassDef))]


PLACES = list(_placeholder_docs())


def test_fragments_are_used():
    assert len(PLACES) >= 60  # the docstrings filled from fragments today


@pytest.mark.parametrize(("module_name", "qualname", "names"), PLACES,
                         ids=[f"{m}.{q}" for m, q, _ in PLACES])
def test_filled_docstring_holds_its_fragments(module_name, qualname, names):
    module = importlib.import_module(module_name)
    obj = module
    for part in qualname.split("."):
        obj = getattr(obj, part)
    doc = obj.__doc__
    assert not PLACEHOLDER.search(doc), f"{qualname}: placeholder left: {doc}"
    tables = [v for v in vars(module).values() if isinstance(v, Fragments)]
    for name in names:
        texts = [table[name] for table in tables if name in table]
        assert texts, f"{module_name} has no fragment table holding {name!r}"
        # every line of the fragment stands in the filled docstring, in order
        lines = [line.strip() for line in doc.splitlines()]
        wanted = [line.strip() for line in texts[-1].splitlines()]
        starts = [k for k, line in enumerate(lines) if line == wanted[0]]
        assert any(lines[k:k + len(wanted)] == wanted for k in starts), (qualname, name)


def test_fill_indents_like_the_placeholder():
    table = Fragments(out="""
        out : str or Path
            Output directory.""", unit="[m]")
    doc = ("Write.\n\n    Parameters\n    ----------\n    %(out)s\n"
           "    x : float\n        Gap %(unit)s.")
    assert table.fill(doc) == ("Write.\n\n    Parameters\n    ----------\n    out : str or Path\n"
                               "        Output directory.\n    x : float\n        Gap [m].")


def test_fill_refuses_unknown_and_misplaced_fragments():
    table = Fragments(two="a\nb")
    with pytest.raises(KeyError, match="nope"):
        table.fill("%(nope)s")
    with pytest.raises(ValueError, match="several lines"):
        table.fill("text %(two)s")
    assert table.fill("100 % sure, %d") == "100 % sure, %d"


def test_bases_and_decorator():
    base = Fragments(a="A.", b="B.")
    table = Fragments(base, b="B2.")
    assert dict(table) == {"a": "A.", "b": "B2."}

    @table
    def f():
        """%(a)s %(b)s"""

    assert f.__doc__ == "A. B2."

    def g():
        pass

    assert table(g) is g and g.__doc__ is None
