"""The documentation site: it builds with warnings as errors, its examples run,
its equation map names real functions, and nothing points outside the repo."""

from __future__ import annotations

import importlib
import pkgutil
import re
import subprocess
import sys
from pathlib import Path

import pytest

import lti_microbots

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def _names(rst: str) -> list[str]:
    return re.findall(r":(?:func|class|meth|mod):`(lti_microbots[\w.]*)`", rst)


def _resolve(dotted: str):
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ModuleNotFoundError:
            continue
        for attr in parts[cut:]:
            obj = getattr(obj, attr)
        return obj
    raise ImportError(dotted)


def test_equation_map_names_import():
    names = _names((DOCS / "equations.rst").read_text())
    assert len(names) >= 25
    for name in names:
        assert callable(_resolve(name)), name


def test_guide_names_import():
    for name in _names((DOCS / "guide.rst").read_text()):
        _resolve(name)


LAYERS = ("base", "numerics", "model", "ltv", "planning", "estimation", "controllers",
          "scenario", "engine", "blocks", "studies", "reports", "cli")
#: Former homes named on purpose: the page that says how moved names still import.
FORMER_EXAMPLES = {"lti_microbots.kernel"}


def _markdown_names(text: str) -> set[str]:
    """Dotted package names in a Markdown page: ``lti_microbots.a.b`` and `` `layer.name` ``."""
    full = set(re.findall(r"lti_microbots(?:\.[A-Za-z_]\w*)+", text))
    layer = "|".join(LAYERS)
    short = re.findall(rf"`((?:{layer})(?:\.[A-Za-z_]\w*)+)[`(]", text)
    return full | {f"lti_microbots.{name}" for name in short}


@pytest.mark.parametrize("page", ["README.md", *sorted(p.name for p in DOCS.glob("*.md"))])
def test_markdown_pages_name_current_homes(page):
    # a name that moved still imports, with a DeprecationWarning (an error in this suite):
    # the pages a user reads must name where things live now
    path = ROOT / page if page == "README.md" else DOCS / page
    for name in sorted(_markdown_names(path.read_text()) - FORMER_EXAMPLES):
        parts = name.rstrip(".").split(".")
        module = None
        for k in range(1, len(parts) + 1):
            try:
                module = importlib.import_module(".".join(parts[:k]))
            except ModuleNotFoundError:
                break
        # a former module (lti_microbots.observer) imports too, but has no file
        assert getattr(module, "__file__", None), (page, name)
        _resolve(name.rstrip("."))


def test_api_reference_lists_every_module():
    api = (DOCS / "api.rst").read_text()
    listed = set(re.findall(r"\.\. automodule:: (lti_microbots[\w.]*)", api))
    modules = {m.name for m in pkgutil.walk_packages(lti_microbots.__path__, "lti_microbots.")
               if not m.name.rpartition(".")[2].startswith("_")}
    assert modules - listed == set(), "modules missing from docs/api.rst"
    assert listed - modules == set(), "docs/api.rst lists modules that do not exist"


def _tracked_text_files():
    out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True)
    if out.returncode != 0:
        pytest.skip("not a git checkout")
    for line in out.stdout.splitlines():
        path = ROOT / line
        if path.suffix in {".py", ".md", ".rst", ".toml", ".txt", ".cfg"} and path.is_file():
            yield path


_OUTSIDE = ("../" + "shared", "CONTRACT" + ".md")  # spelled in two parts so this file passes


def test_nothing_points_outside_the_repository():
    offenders = [str(p.relative_to(ROOT)) for p in _tracked_text_files()
                 if any(s in p.read_text(errors="replace") for s in _OUTSIDE)]
    assert offenders == []


@pytest.mark.parametrize("builder", ["html", "doctest"])
@pytest.mark.slow
def test_docs_build_without_warnings(tmp_path, builder):
    pytest.importorskip("sphinx")
    pytest.importorskip("numpydoc")
    pytest.importorskip("myst_parser")
    cmd = [sys.executable, "-W", "error::UserWarning:numpydoc.docscrape", "-m", "sphinx",
           "-W", "--keep-going", "-q", "-b", builder, str(DOCS), str(tmp_path / builder)]
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True,
                         env={"MPLBACKEND": "Agg", "PATH": "/usr/bin:/bin",
                              "PYTHONPATH": str(ROOT)})
    assert out.returncode == 0, out.stderr[-4000:] + out.stdout[-2000:]
