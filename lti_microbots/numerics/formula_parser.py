"""Safe parsing and exact differentiation of time formulas ``f(t)``.

The reference gap ``[gap].expr`` of a scenario file is a formula typed by
whoever wrote the file, so it is *untrusted input*. It is parsed with
:func:`ast.parse` and the syntax tree is walked with an explicit whitelist;
the sympy expression is built node by node. The raw text is never given to
``eval``, ``exec``, ``compile``, ``sympy.sympify`` or ``parse_expr``, so a
scenario file cannot run code.

Allowed are: int and float literals (``1``, ``2.5``, ``1e-3``), the time
``t``, the named constants passed by the caller, ``pi``, the operators
``+ - * / **`` (binary) and ``+ -`` (unary), parentheses, and calls of
:data:`ALLOWED_FUNCTIONS` by bare name with exactly one positional argument.
Everything else is refused with :class:`~lti_microbots.base.errors.InputError`.

Resource abuse is guarded against too: the text length, the number of
syntax-tree nodes and the nesting depth are limited; a numeric exponent must
satisfy ``|p| <= 100``; every number-valued subexpression is folded to one
double-precision float (refused if it overflows or is not real), so sympy
never does exact arithmetic on huge integers nor evaluates a function at a
huge argument; and the size of the symbolic derivatives is bounded before
they are computed.

:class:`lti_microbots.numerics.expressions.TimeFunction` wraps a parsed
expression and evaluates it and its exact derivatives on numpy arrays; every
name here is also importable from :mod:`lti_microbots.numerics.expressions`.
"""

from __future__ import annotations

import ast
import math
import warnings
from collections.abc import Callable, Mapping

import numpy as np
import sympy

from lti_microbots.base.errors import InputError

__all__ = [
    "ALLOWED_FUNCTIONS",
    "CONSTANT_NAMES",
    "MAX_DEPTH",
    "MAX_EXPONENT",
    "MAX_NODES",
    "MAX_TEXT_LENGTH",
    "T",
    "parse_expression",
]

#: The time symbol every parsed expression is written in.
T = sympy.Symbol("t", real=True)

#: Names of the scenario constants a gap formula may use (values given by the caller).
CONSTANT_NAMES = ("a1", "a2", "alpha1", "alpha2", "e1", "e2", "chi1", "chi2", "chi3", "chi4")

# name -> (sympy function for symbolic arguments, numpy function for folding numbers)
_FUNCTIONS: dict[str, tuple[Callable, Callable]] = {
    "exp": (sympy.exp, np.exp),
    "log": (sympy.log, np.log),
    "sqrt": (sympy.sqrt, np.sqrt),
    "sin": (sympy.sin, np.sin),
    "cos": (sympy.cos, np.cos),
    "tan": (sympy.tan, np.tan),
    "tanh": (sympy.tanh, np.tanh),
    "sinh": (sympy.sinh, np.sinh),
    "cosh": (sympy.cosh, np.cosh),
    "atan": (sympy.atan, np.arctan),
}

#: Functions a formula may call, by bare name, with one positional argument.
ALLOWED_FUNCTIONS = tuple(_FUNCTIONS)

#: Longest accepted formula text [characters].
MAX_TEXT_LENGTH = 1000
#: Most syntax-tree nodes (as counted by :func:`ast.walk`) in a formula.
MAX_NODES = 500
#: Deepest nesting of expression nodes in a formula.
MAX_DEPTH = 100
#: Largest accepted absolute value of a numeric exponent ``p`` in ``x**p``.
MAX_EXPONENT = 100

_RESERVED = frozenset({"t", "pi", *ALLOWED_FUNCTIONS})
_BIG_INT_BITS = 1024  # exact integers sympy may form (e.g. exponents of t)
_BAD_ATOMS = (sympy.zoo, sympy.oo, sympy.S.NegativeInfinity, sympy.nan)

_BINOP_SYMBOLS = {
    ast.Add: "+",
    ast.Sub: "-",
    ast.Mult: "*",
    ast.Div: "/",
    ast.Pow: "**",
    ast.FloorDiv: "//",
    ast.Mod: "%",
    ast.MatMult: "@",
    ast.BitOr: "|",
    ast.BitAnd: "&",
    ast.BitXor: "^",
    ast.LShift: "<<",
    ast.RShift: ">>",
}

_REFUSED_NODES: dict[type, str] = {
    ast.Attribute: "attribute access is not allowed",
    ast.Subscript: "subscripts (indexing) are not allowed",
    ast.Slice: "slices are not allowed",
    ast.Lambda: "lambda expressions are not allowed",
    ast.ListComp: "comprehensions are not allowed",
    ast.SetComp: "comprehensions are not allowed",
    ast.DictComp: "comprehensions are not allowed",
    ast.GeneratorExp: "comprehensions are not allowed",
    ast.Starred: "starred expressions are not allowed",
    ast.Compare: "comparisons are not allowed",
    ast.BoolOp: "boolean operators (and, or) are not allowed",
    ast.IfExp: "conditional expressions (if/else) are not allowed",
    ast.NamedExpr: "assignment expressions (:=) are not allowed",
    ast.JoinedStr: "f-strings are not allowed",
    ast.FormattedValue: "f-strings are not allowed",
    ast.List: "lists are not allowed",
    ast.Tuple: "tuples are not allowed (a comma outside a call?)",
    ast.Set: "sets are not allowed",
    ast.Dict: "dicts are not allowed",
    ast.Await: "await is not allowed",
    ast.Yield: "yield is not allowed",
    ast.YieldFrom: "yield is not allowed",
}


def _allowed_names(constants: Mapping[str, float]) -> str:
    return ", ".join(["t", "pi", *constants])


def _checked_constants(constants: Mapping[str, float] | None, key: str) -> dict[str, sympy.Float]:
    """Validate the caller's constants; return them as sympy Floats."""
    out: dict[str, sympy.Float] = {}
    for name, value in (constants or {}).items():
        if not isinstance(name, str) or not name.isidentifier():
            raise InputError(key, name, "constant names must be identifiers")
        if name in _RESERVED:
            raise InputError(key, name, f"constant name {name!r} is reserved")
        try:
            number = float(value)
        except (TypeError, ValueError, OverflowError):
            number = math.nan
        if isinstance(value, bool) or not math.isfinite(number):
            raise InputError(key, value, f"constant {name!r} must be a finite number")
        out[name] = sympy.Float(number)
    return out


class _Builder:
    """Walk a whitelisted ``ast`` tree and build the sympy expression."""

    def __init__(self, source: str, names: dict[str, sympy.Expr], key: str, shown: str):
        self.text = source  # what node positions refer to
        self.names = names
        self.key = key
        self.shown = shown  # the value quoted in errors: the text as given

    # -- errors ---------------------------------------------------------
    def refuse(self, rule: str, node: ast.AST | None = None):
        if node is not None:
            segment = None
            try:
                segment = ast.get_source_segment(self.text, node)
            except Exception:  # positions missing or odd: the rule alone will do
                segment = None
            if segment and segment != self.text:
                if len(segment) > 40:
                    segment = segment[:37] + "..."
                rule = f"{rule}: {segment!r}"
        raise InputError(self.key, self.shown, rule)

    # -- number hygiene -------------------------------------------------
    def number(self, value: float, node: ast.AST, what: str) -> sympy.Float:
        """A folded constant: must be a finite real double."""
        if not math.isfinite(value):
            self.refuse(f"{what} is not a finite real number ({value})", node)
        return sympy.Float(value)

    def checked(self, expr: sympy.Expr, node: ast.AST) -> sympy.Expr:
        """Fold a number-valued result to a Float; police the atoms of the rest."""
        if not expr.free_symbols:
            try:
                value = float(expr)
            except (TypeError, ValueError, OverflowError, ArithmeticError):
                value = math.nan
            return self.number(value, node, "this constant subexpression")
        if expr.has(*_BAD_ATOMS):
            self.refuse("the expression is not finite (division by zero?)", node)
        if expr.has(sympy.I):
            self.refuse("the expression is not real-valued", node)
        for atom in expr.atoms(sympy.Number):
            if isinstance(atom, sympy.Float):
                if not math.isfinite(float(atom)):
                    shown = str(sympy.Float(atom, 6))  # (format() of a huge Float fails)
                    shown = f" ({shown})" if len(shown) <= 24 else ""
                    self.refuse(f"a coefficient overflows double precision{shown}", node)
            elif isinstance(atom, sympy.Rational):
                if max(abs(atom.p).bit_length(), atom.q.bit_length()) > _BIG_INT_BITS:
                    self.refuse("an exact number in the expression is too large", node)
        return expr

    # -- the walk -------------------------------------------------------
    def build(self, node: ast.AST, depth: int = 0) -> sympy.Expr:
        if depth > MAX_DEPTH:
            self.refuse(f"the formula is nested too deeply (more than {MAX_DEPTH} levels)")
        if isinstance(node, ast.Expression):
            return self.build(node.body, depth + 1)
        if isinstance(node, ast.Constant):
            return self.constant(node)
        if isinstance(node, ast.Name):
            return self.name(node)
        if isinstance(node, ast.UnaryOp):
            return self.unary(node, depth)
        if isinstance(node, ast.BinOp):
            return self.binary(node, depth)
        if isinstance(node, ast.Call):
            return self.call(node, depth)
        rule = _REFUSED_NODES.get(type(node), f"{type(node).__name__} is not allowed")
        self.refuse(rule, node)
        raise AssertionError("unreachable")  # pragma: no cover

    def constant(self, node: ast.Constant) -> sympy.Expr:
        value = node.value
        if isinstance(value, bool):
            self.refuse("booleans are not allowed", node)
        if isinstance(value, complex):
            self.refuse("complex numbers are not allowed", node)
        if isinstance(value, str | bytes):
            self.refuse("strings are not allowed", node)
        if not isinstance(value, int | float):
            self.refuse(f"{value!r} is not allowed", node)
        try:
            number = float(value)
        except OverflowError:
            number = math.inf
        if math.isinf(number):
            self.refuse("this number is too large (overflows double precision)", node)
        return self.number(number, node, "this number")

    def name(self, node: ast.Name) -> sympy.Expr:
        name = node.id
        if name == "t":
            return T
        if name == "pi":
            return sympy.pi
        if name in self.names:
            return self.names[name]
        allowed = _allowed_names(self.names)
        if name in _FUNCTIONS:
            self.refuse(f"function {name!r} must be called with one argument, e.g. {name}(t)")
        if name in CONSTANT_NAMES:
            self.refuse(f"constant {name!r} has no value here (allowed: {allowed})")
        self.refuse(f"name {name!r} is not allowed (allowed: {allowed})")
        raise AssertionError("unreachable")  # pragma: no cover

    def unary(self, node: ast.UnaryOp, depth: int) -> sympy.Expr:
        if isinstance(node.op, ast.UAdd):
            return self.build(node.operand, depth + 1)
        if isinstance(node.op, ast.USub):
            operand = self.build(node.operand, depth + 1)
            if not operand.free_symbols:
                return self.number(-float(operand), node, "this constant subexpression")
            return self.checked(-operand, node)
        if isinstance(node.op, ast.Not):
            self.refuse("boolean operator 'not' is not allowed", node)
        self.refuse("bitwise operator '~' is not allowed", node)
        raise AssertionError("unreachable")  # pragma: no cover

    def literal_exponent(self, node: ast.AST) -> int | None:
        """Integer literal exponent (``2``, ``-3``, ``+1``) kept exact, else None."""
        sign = 1
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.UAdd | ast.USub):
            sign = -1 if isinstance(node.op, ast.USub) else 1
            node = node.operand
        if (
            isinstance(node, ast.Constant)
            and isinstance(node.value, int)
            and not isinstance(node.value, bool)
        ):
            return sign * node.value
        return None

    def binary(self, node: ast.BinOp, depth: int) -> sympy.Expr:
        op = type(node.op)
        if op not in (ast.Add, ast.Sub, ast.Mult, ast.Div, ast.Pow):
            symbol = _BINOP_SYMBOLS.get(op, op.__name__)
            kind = (
                "bitwise operator"
                if op in (ast.BitOr, ast.BitAnd, ast.BitXor, ast.LShift, ast.RShift)
                else "operator"
            )
            self.refuse(f"{kind} '{symbol}' is not allowed (use + - * / **)", node)
        left = self.build(node.left, depth + 1)
        if op is ast.Pow:
            exact = self.literal_exponent(node.right)
            if exact is not None:
                if abs(exact) > MAX_EXPONENT:
                    self.refuse(f"exponent {exact} is too large (|p| <= {MAX_EXPONENT})", node)
                right = sympy.Integer(exact)
            else:
                right = self.build(node.right, depth + 1)
            if right.is_Number and abs(float(right)) > MAX_EXPONENT:
                self.refuse(
                    f"exponent {float(right):.6g} is too large (|p| <= {MAX_EXPONENT})", node
                )
        else:
            right = self.build(node.right, depth + 1)
        numeric = not left.free_symbols and not right.free_symbols
        if op is ast.Div and not right.free_symbols and float(right) == 0.0:
            self.refuse("division by zero", node)
        if numeric:
            a, b = np.float64(float(left)), np.float64(float(right))
            with np.errstate(all="ignore"):
                value = {
                    ast.Add: np.add,
                    ast.Sub: np.subtract,
                    ast.Mult: np.multiply,
                    ast.Div: np.divide,
                    ast.Pow: np.power,
                }[op](a, b)
            return self.number(float(value), node, "this constant subexpression")
        try:
            if op is ast.Add:
                result = left + right
            elif op is ast.Sub:
                result = left - right
            elif op is ast.Mult:
                result = left * right
            elif op is ast.Div:
                result = left / right
            else:
                result = left**right
        except Exception as exc:  # sympy failing on odd input: still a clean refusal
            self.refuse(f"cannot be built ({type(exc).__name__})", node)
        return self.checked(result, node)

    def call(self, node: ast.Call, depth: int) -> sympy.Expr:
        func = node.func
        functions = ", ".join(ALLOWED_FUNCTIONS)
        if isinstance(func, ast.Attribute):
            self.refuse("attribute access is not allowed", func)
        if not isinstance(func, ast.Name):
            self.refuse(f"only these functions may be called, by name: {functions}", node)
        name = func.id
        if name not in _FUNCTIONS:
            self.refuse(f"function {name!r} is not allowed (allowed functions: {functions})", node)
        if node.keywords:
            self.refuse(f"keyword arguments are not allowed in {name}()", node)
        if any(isinstance(arg, ast.Starred) for arg in node.args):
            self.refuse("starred arguments are not allowed", node)
        if len(node.args) != 1:
            self.refuse(
                f"function {name!r} takes exactly one argument ({len(node.args)} given)", node
            )
        arg = self.build(node.args[0], depth + 1)
        symbolic, numeric = _FUNCTIONS[name]
        if not arg.free_symbols:
            with np.errstate(all="ignore"):
                value = float(numeric(np.float64(float(arg))))
            return self.number(value, node, f"{name}({float(arg):.6g})")
        try:
            result = symbolic(arg)
        except Exception as exc:  # pragma: no cover - defensive, as in binary()
            self.refuse(f"cannot be built ({type(exc).__name__})", node)
        return self.checked(result, node)


def parse_expression(
    text: str, constants: Mapping[str, float] | None = None, *, key: str = "gap.expr"
) -> sympy.Expr:
    """Parse an untrusted formula in ``t`` into a sympy expression.

    Parameters
    ----------
    text : str
        The formula, e.g. ``"1e-3*(12 - exp(0.01*chi4/chi3*t))"``. Line
        breaks count as white space; leading and trailing white space is
        ignored.
    constants : mapping of str to float, optional
        Named constants the formula may use, substituted as sympy Floats;
        values must be finite. Besides these, only ``t`` and ``pi`` are
        allowed names.
    key : str, optional
        Key named in error messages (default ``"gap.expr"``).

    Returns
    -------
    sympy.Expr
        Expression whose only free symbol (if any) is :data:`T`. Every
        number-valued subexpression is folded to a double-precision Float;
        integer literal exponents are kept exact.

    Raises
    ------
    InputError
        For anything outside the whitelist (``#`` included), a syntax error, a formula that is
        too long, too large or too deeply nested, an exponent with
        ``|p| > 100``, and constants that are not finite real numbers
        (``log(0)``, ``sqrt(-1)``, ``1/0``, overflow).

    Examples
    --------
    >>> from lti_microbots.numerics.formula_parser import parse_expression
    >>> parse_expression("1e-3*(12 - exp(0.01*chi4/chi3*t))", {"chi3": 2.0, "chi4": -1.0})
    0.012 - 0.001*exp(-0.005*t)
    """
    if not isinstance(text, str):
        raise InputError(key, text, "must be a string (a formula in t)")
    if len(text) > MAX_TEXT_LENGTH:
        raise InputError(
            key, text, f"formula is too long ({len(text)} > {MAX_TEXT_LENGTH} characters)"
        )
    names = _checked_constants(constants, key)
    # line breaks (a TOML multi-line string) are white space, as inside parentheses
    source = text.replace("\r", " ").replace("\n", " ").strip()
    if not source:
        raise InputError(key, text, "formula is empty")
    if "#" in source:  # Python's tokenizer would drop the rest as a comment
        raise InputError(key, text, f"'#' at column {source.index('#') + 1} is not part of a "
                         "formula (inside the string it would cut the formula short; a TOML "
                         "comment goes after the closing quote)")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            tree = ast.parse(source, mode="eval")
    except SyntaxError as exc:
        where = f" at column {exc.offset}" if exc.offset else ""
        raise InputError(key, text, f"invalid syntax{where} ({exc.msg})") from None
    except (ValueError, RecursionError, MemoryError) as exc:
        raise InputError(key, text, f"cannot be parsed ({type(exc).__name__})") from None
    count = sum(1 for _ in ast.walk(tree))
    if count > MAX_NODES:
        raise InputError(key, text, f"formula is too large ({count} > {MAX_NODES} syntax nodes)")
    try:
        expr = _Builder(source, names, key, text).build(tree)
    except RecursionError:  # pragma: no cover - MAX_DEPTH keeps far below the limit
        raise InputError(key, text, "formula is nested too deeply") from None
    if not expr.free_symbols <= {T}:  # pragma: no cover - guaranteed by construction
        raise InputError(key, text, "unexpected symbols in the expression")
    return expr

