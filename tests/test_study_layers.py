"""The study, report and command modules (issue 12 item 4).

No module but the command line's (commands, cli) handles an argparse
namespace; no library module calls ``matplotlib.use``;
every public name is reachable where the modules' callers look for it.
"""

from __future__ import annotations

import ast
import re
import tomllib
from dataclasses import replace
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "lti_microbots"

def _modules(*layers: str) -> list[str]:
    """Module paths (relative to the package, with slashes) of the given layer folders."""
    return sorted(p.relative_to(PACKAGE).with_suffix("").as_posix()
                  for layer in layers for p in (PACKAGE / layer).rglob("*.py"))


ENGINE = tuple(_modules("engine", "studies"))
REPORTS = tuple(_modules("reports"))
CLI = tuple(_modules("cli"))


# The layer order itself is checked for every module by tests/test_layers.py.


#: Every module of the package (subpackages included) but the command line's.
LIBRARY = sorted(m for m in (p.relative_to(PACKAGE).with_suffix("").as_posix()
                             for p in PACKAGE.rglob("*.py")) if m not in CLI)

#: ``args.`` (not ``kwargs.``) or ``getattr(args`` anywhere in the text.
_NAMESPACE_TEXT = re.compile(r"(?<![\w.])args\s*\.|getattr\(\s*args\b")


def _namespace_uses(path: Path) -> list[int]:
    """Lines of ``path`` that read an ``args`` namespace (AST and text)."""
    text = path.read_text()
    tree = ast.parse(text)
    lines = {n.lineno for n in ast.walk(tree)
             if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name)
             and n.value.id == "args"}
    lines |= {n.lineno for n in ast.walk(tree) if isinstance(n, ast.Call)
              and isinstance(n.func, ast.Name) and n.func.id == "getattr" and n.args
              and isinstance(n.args[0], ast.Name) and n.args[0].id == "args"}
    lines |= {n.lineno for n in ast.walk(tree)
              if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
              for a in n.args.posonlyargs + n.args.args + n.args.kwonlyargs
              if a.arg == "args"}
    lines |= {i for i, line in enumerate(text.splitlines(), 1) if _NAMESPACE_TEXT.search(line)}
    return sorted(lines)


def test_only_the_command_line_reads_an_argparse_namespace():
    """No module but commands.py and cli.py contains ``args.`` or ``getattr(args``."""
    assert len(LIBRARY) > 60 and "reports/atlas" in LIBRARY and "cli/commands" not in LIBRARY
    found = {m: lines for m in LIBRARY
             if (lines := _namespace_uses(PACKAGE / f"{m}.py"))}
    assert found == {}, f"modules reading an argparse namespace (module: lines): {found}"


def test_the_namespace_check_sees_the_handlers(tmp_path):
    """The check is not vacuous: it finds the handlers' reads, and not ``kwargs.``."""
    assert _namespace_uses(PACKAGE / "cli" / "commands.py")
    for line in ("x = args.out", "y = getattr(args, 'out', None)", "def f(args): pass"):
        (tmp_path / "m.py").write_text(line + "\n")
        assert _namespace_uses(tmp_path / "m.py") == [1], line
    (tmp_path / "m.py").write_text("kwargs = {}\nkwargs.setdefault('a', 1)\n")
    assert _namespace_uses(tmp_path / "m.py") == []


@pytest.mark.parametrize("name", ENGINE + REPORTS + CLI)
def test_no_matplotlib_use_and_no_pyplot(name):
    tree = ast.parse((PACKAGE / f"{name}.py").read_text())
    calls = [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Call)
             and isinstance(n.func, ast.Attribute) and n.func.attr == "use"
             and isinstance(n.func.value, ast.Name) and n.func.value.id == "matplotlib"]
    pyplot = [n.lineno for n in ast.walk(tree)
              if (isinstance(n, ast.Import) and any("pyplot" in a.name for a in n.names))
              or (isinstance(n, ast.ImportFrom) and "pyplot" in (n.module or "")
                  + "".join(a.name for a in n.names))]
    assert calls == [] and pyplot == [], (calls, pyplot)


@pytest.mark.parametrize("name", ENGINE + REPORTS)
def test_modules_stay_small(name):
    assert len((PACKAGE / f"{name}.py").read_text().splitlines()) <= 700


def test_names_moved_out_of_montecarlo_still_import_from_it():
    from lti_microbots.studies.montecarlo import draws as montecarlo_draws
    from lti_microbots.studies.montecarlo import replay as montecarlo_replay
    from lti_microbots.studies.montecarlo import results as montecarlo_results
    from lti_microbots.studies.montecarlo import study as mc

    assert mc.draw_runs is montecarlo_draws.draw_runs
    assert mc.replay_run is montecarlo_replay.replay_run
    assert mc.StudyResult is montecarlo_results.StudyResult
    assert mc._execute is mc.execute_chunks  # the design atlas's import


def test_names_moved_out_of_controllability_report_still_import_from_it():
    from lti_microbots.reports import controllability as cr
    from lti_microbots.reports import gramian as gramian_report
    from lti_microbots.reports import plan as plan_report
    from lti_microbots.studies import controllability as controllability_study

    assert cr.plan_scenario is controllability_study.plan_scenario
    assert cr.plan_dict is plan_report.plan_dict
    assert cr.gramian_json is gramian_report.gramian_json
    assert cr.cross_check_agreement is gramian_report.cross_check_agreement


@pytest.mark.parametrize("text", ['plain', 'quote " and \\ backslash', "tab\tnew\nline\r",
                                  "nul\x00 esc\x1b del\x7f", "unicode é ∑ 😀", ""])
def test_replay_names_round_trip_through_the_toml_writer(text):
    """The replay files are written by scenario.write (tomli_w): any name survives."""
    from lti_microbots.scenario.load import scenario_from_text
    from lti_microbots.scenario.write import scenario_toml

    base = scenario_from_text((Path(__file__).parents[1] / "lti_microbots" / "scenarios"
                               / "sim1.toml").read_text())
    named = replace(base, name=text)
    assert tomllib.loads(scenario_toml(named))["name"] == text
