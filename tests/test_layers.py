"""The package's layers: one folder a layer, imports pointing down only, no cycle.

``LAYERS`` is the one layer map of the package (docs/architecture.md draws
it). A module belongs to the layer of its folder; it may import modules of
its own layer or of a lower one, never of a higher one, not even lazily
inside a function (every ``import`` statement in the file counts), and the
module import graph has no cycle.
"""

import ast
import pathlib

import pytest

import lti_microbots

PACKAGE = pathlib.Path(lti_microbots.__file__).parent

#: The layers, lowest first: a module imports its own layer's modules or lower ones.
LAYERS = ("base", "numerics", "model", "ltv", "planning", "estimation", "controllers",
          "scenario", "engine", "blocks", "studies", "reports", "cli")

#: Modules outside the layer folders: the curated namespace and ``python -m``.
TOP = {"lti_microbots", "lti_microbots.__main__"}


def module_name(path: pathlib.Path) -> str:
    parts = ("lti_microbots",) + path.relative_to(PACKAGE).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def layer_of(name: str) -> str | None:
    parts = name.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in LAYERS else None


def _resolve(here: str, is_package: bool, node: ast.ImportFrom) -> list[str]:
    if node.level:
        base = here.split(".") if is_package else here.split(".")[:-1]
        base = base[: len(base) - (node.level - 1)]
        target = ".".join(base + ([node.module] if node.module else []))
    else:
        target = node.module or ""
    found = [target] if target in MODULES else []
    for alias in node.names:  # ``from . import jets``: a module imported by name
        if f"{target}.{alias.name}" in MODULES:
            found.append(f"{target}.{alias.name}")
    if not found and target.startswith("lti_microbots"):  # a name of a module's package
        while target and target not in MODULES:
            target = target.rpartition(".")[0]
        found = [target] if target else []
    return found


def imports_of(name: str) -> set[str]:
    path = MODULES[name]
    tree = ast.parse(path.read_text())
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            found.update(_resolve(name, path.name == "__init__.py", node))
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("lti_microbots.") and a.name in MODULES:
                    found.add(a.name)
    return found - {name}


def test_every_module_lives_in_a_layer():
    stray = sorted(m for m in MODULES if m not in TOP and layer_of(m) is None)
    assert not stray, f"put these modules in a layer folder ({', '.join(LAYERS)}): {stray}"
    folders = {p.name for p in PACKAGE.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert folders == set(LAYERS), f"layer folders and LAYERS differ: {folders ^ set(LAYERS)}"


@pytest.mark.parametrize("name", sorted(m for m in MODULES if m not in TOP))
def test_no_upward_import(name):
    here = LAYERS.index(layer_of(name))
    upward = sorted(m for m in imports_of(name)
                    if layer_of(m) is not None and LAYERS.index(layer_of(m)) > here)
    assert not upward, (f"{name} ({layer_of(name)}) imports higher layers: "
                        + ", ".join(f"{m} ({layer_of(m)})" for m in upward))


def test_no_import_cycle():
    graph = {m: imports_of(m) for m in MODULES}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                cycle = stack[stack.index(n):] + [n]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if n not in state:
                visit(n)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_layer_test_sees_real_imports():
    # the parser must find known edges, or every test above passes vacuously
    assert "lti_microbots.model.parameters" in imports_of("lti_microbots.model.plant")
    assert "lti_microbots.numerics.jets" in imports_of("lti_microbots.model.row")  # from .. import
    assert "lti_microbots.base.errors" in imports_of("lti_microbots.scenario.load")
    assert len(MODULES) > 70


def test_an_upward_import_is_seen(tmp_path, monkeypatch):
    """A module of a low layer importing a high one is reported (the check can fail)."""
    fake = PACKAGE / "base" / "errors.py"
    node = ast.parse("from ..engine.kernel import run_loop").body[0]
    assert _resolve("lti_microbots.base.errors", False, node) == ["lti_microbots.engine.kernel"]
    assert fake.exists()
