"""No function or method of the package is longer than 100 code lines.

A function's length is counted from its first statement after the docstring
to its last line (blank and comment lines inside included): a function
over 100 code lines holds two ideas and is split along them. Nested
functions and methods are walked too.
"""

import ast
import pathlib

import lti_microbots

PACKAGE = pathlib.Path(lti_microbots.__file__).parent

#: The most code lines a function may have.
MAX_LINES = 100


def _code_lines(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    """Lines from the first statement after the docstring to the function's end."""
    body = node.body
    first = body[0]
    if (len(body) > 1 and isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant)
            and isinstance(first.value.value, str)):
        first = body[1]
    return node.end_lineno - first.lineno + 1


def _long_functions() -> list[str]:
    """``file:line name (count)`` for every function over ``MAX_LINES``."""
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                count = _code_lines(node)
                if count > MAX_LINES:
                    where = path.relative_to(PACKAGE.parent).as_posix()
                    found.append(f"{where}:{node.lineno} {node.name} ({count} code lines)")
    return found


def test_no_function_over_100_code_lines():
    long = _long_functions()
    assert not long, (f"{len(long)} function(s) over {MAX_LINES} code lines "
                      "(split along their ideas):\n" + "\n".join(long))
