"""The package's layers: core <- blocks <- engine <- reports <- CLI.

Each module of ``lti_microbots`` belongs to one layer; a module may import
modules of its own layer or of a lower one, never of a higher one, not even
lazily inside a function (every ``import`` statement in the file counts). The
imports of a layer must also have no cycle among modules. The map below is the
design (docs/architecture.md); a new module must be placed in it.
"""

import ast
import pathlib

import pytest

import lti_microbots

PACKAGE = pathlib.Path(lti_microbots.__file__).parent

LAYERS = {
    # mathematics, laws and parsing: no loop over time samples of a closed loop
    "core": """
        errors limits json_units jsonable provenance interrupts parameters paper
        expressions jets plant row trajectory joining ltv symbolic linearization
        controllability gramians steering lqr backstepping atlas_gramian atlas_figures
        maneuver_plan maneuver_linearization
        scenario scenario_specs scenario_checks atlas_grid sensing_table sensing
        measurement filter_design ekf observability augmented identifiability
        adaptive controllers stepping loop_plan loop_stability
    """,
    # python-control system factories
    "blocks": "blocks",
    # loops and studies
    "engine": """
        kernel simulation responses observer_batch montecarlo montecarlo_draws
        montecarlo_replay montecarlo_results comparison maneuver maneuver_tracking
        atlas atlas_pair atlas_row
        controllability_study reproduction
    """,
    # Markdown, PNG and JSON rendering of results
    "reports": """
        reports outputs closed_loop closed_loop_report controllability_report
        plan_report gramian_report pointwise_report maneuver_report atlas_plots
        comparison_report estimate_report montecarlo_report observability_report
        observer
    """,
    "cli": "cli commands __main__ __init__",
}
ORDER = list(LAYERS)
LAYER_OF = {m: layer for layer, names in LAYERS.items() for m in names.split()}


def modules():
    return sorted(p.stem for p in PACKAGE.glob("*.py"))


def imports_of(name: str) -> set[str]:
    tree = ast.parse((PACKAGE / f"{name}.py").read_text())
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level == 1:
                if node.module:
                    found.add(node.module.split(".")[0])
                else:
                    found.update(a.name for a in node.names)
            elif node.module and node.module.split(".")[0] == "lti_microbots":
                parts = node.module.split(".")
                found.update([parts[1]] if len(parts) > 1 else [a.name for a in node.names])
        elif isinstance(node, ast.Import):
            for a in node.names:
                parts = a.name.split(".")
                if parts[0] == "lti_microbots" and len(parts) > 1:
                    found.add(parts[1])
    return {m for m in found if (PACKAGE / f"{m}.py").exists()} - {name}


def test_every_module_has_a_layer():
    missing = [m for m in modules() if m not in LAYER_OF]
    assert not missing, f"place these modules in LAYERS: {missing}"
    stale = [m for m in LAYER_OF if not (PACKAGE / f"{m}.py").exists()]
    assert not stale, f"LAYERS names modules that do not exist: {stale}"


@pytest.mark.parametrize("name", modules())
def test_no_upward_import(name):
    if name not in LAYER_OF:
        pytest.skip("not placed (test_every_module_has_a_layer fails)")
    here = ORDER.index(LAYER_OF[name])
    upward = sorted(m for m in imports_of(name)
                    if m in LAYER_OF and ORDER.index(LAYER_OF[m]) > here)
    assert not upward, (f"{name} ({LAYER_OF[name]}) imports higher layers: "
                        + ", ".join(f"{m} ({LAYER_OF[m]})" for m in upward))


def test_no_import_cycle():
    graph = {m: imports_of(m) for m in modules()}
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


def test_layer_test_sees_a_real_import():
    # the parser must find known edges, or every test above passes vacuously
    assert "parameters" in imports_of("plant")
    assert "errors" in imports_of("scenario")
