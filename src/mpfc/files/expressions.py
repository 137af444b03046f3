"""A safe parser of arithmetic expressions into CasADi (for problem files).

An expression such as ``"u1*cos(x3)"`` is parsed with :func:`ast.parse` (``mode="eval"``)
and the syntax tree is *walked*, never evaluated: only the constructs below are accepted,
everything else is rejected with a :class:`~mpfc.ConfigurationError` that names the
expression and the offending construct. No ``eval``/``exec`` is ever called, so an
expression cannot run code, import modules or reach attributes.

Accepted
    numbers (int, float; not bool, complex, strings), names of the declared variables and
    parameters, the constants ``pi``, ``e`` and ``inf``, the operators ``+ - * / **`` and unary
    ``-``/``+``, and calls (positional arguments only) of the functions in
    :data:`FUNCTIONS`.

Rejected (among others)
    attribute access (``x1.__class__``), subscripts, lambdas, comprehensions, calls of
    anything else (``__import__('os')``), keyword arguments, ``*args``, comparisons,
    boolean operators, conditional expressions, strings, f-strings, walrus, ``//``, ``%``,
    ``@`` and bit operators.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import casadi as ca

from mpfc.errors import ConfigurationError

__all__ = ["FUNCTIONS", "CONSTANTS", "parse", "parse_vector", "MAX_LENGTH"]

MAX_LENGTH = 10_000
#: Deepest expression tree parse() takes (operators within operators), so that its verdict does not
#: depend on the interpreter's recursion limit.
MAX_DEPTH = 500


def _depth(node: ast.AST) -> int:
    """The depth of an expression tree, without recursion."""
    deepest, stack = 0, [(node, 1)]
    while stack:
        n, d = stack.pop()
        deepest = max(deepest, d)
        stack.extend((c, d + 1) for c in ast.iter_child_nodes(n))
    return deepest
"""Longest accepted expression text (characters)."""

FUNCTIONS: Mapping[str, tuple[Callable[..., Any], int]] = {
    "sin": (ca.sin, 1),
    "cos": (ca.cos, 1),
    "tan": (ca.tan, 1),
    "asin": (ca.asin, 1),
    "acos": (ca.acos, 1),
    "atan": (ca.atan, 1),
    "atan2": (ca.atan2, 2),
    "sinh": (ca.sinh, 1),
    "cosh": (ca.cosh, 1),
    "tanh": (ca.tanh, 1),
    "exp": (ca.exp, 1),
    "log": (ca.log, 1),
    "sqrt": (ca.sqrt, 1),
    "fabs": (ca.fabs, 1),
    "abs": (ca.fabs, 1),
    "fmin": (ca.fmin, 2),
    "fmax": (ca.fmax, 2),
    "hypot": (lambda a, b: ca.sqrt(a * a + b * b), 2),
}
"""The callable functions: name -> (CasADi function, number of arguments)."""

CONSTANTS: Mapping[str, float] = {"pi": math.pi, "e": math.e, "inf": math.inf}
"""Named constants available in every expression."""

_BINOPS: Mapping[type, Callable[[Any, Any], Any]] = {
    ast.Add: lambda a, b: a + b,
    ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b,
    ast.Pow: lambda a, b: a**b,
}

_CONSTRUCT_NAMES: Mapping[type, str] = {
    ast.Attribute: "attribute access",
    ast.Subscript: "subscript",
    ast.Lambda: "lambda",
    ast.ListComp: "comprehension",
    ast.SetComp: "comprehension",
    ast.DictComp: "comprehension",
    ast.GeneratorExp: "comprehension (generator expression)",
    ast.Compare: "comparison",
    ast.BoolOp: "boolean operator",
    ast.IfExp: "conditional expression",
    ast.NamedExpr: "assignment expression (:=)",
    ast.JoinedStr: "f-string",
    ast.Starred: "starred argument",
    ast.List: "list",
    ast.Tuple: "tuple",
    ast.Dict: "dict",
    ast.Set: "set",
    ast.Await: "await",
    ast.Yield: "yield",
    ast.YieldFrom: "yield",
    ast.Slice: "slice",
}


def _construct(node: ast.AST) -> str:
    return _CONSTRUCT_NAMES.get(type(node), type(node).__name__)


def _short(text: str, limit: int = 120) -> str:
    """``repr(text)``, cut in the middle when longer than ``limit`` (messages stay one readable line)."""
    r = repr(text)
    return r if len(r) <= limit else f"{r[: limit // 2]}...{r[-limit // 2:]} ({len(text)} characters)"


class _Walker:
    def __init__(self, text: str, name: str, variables: Mapping[str, Any]) -> None:
        self.text = text
        self.name = name
        self.variables = variables

    def fail(self, what: str, node: ast.AST | None = None) -> ConfigurationError:
        where = ""
        if node is not None and hasattr(node, "col_offset"):
            seg = ast.get_source_segment(self.text, node)
            if seg is not None and seg != self.text:
                where = f" in {seg!r}"
        return ConfigurationError(f"{self.name}: expected an allowed expression, got {_short(self.text)} (not allowed: {what}{where})")

    def visit(self, node: ast.AST) -> Any:
        if isinstance(node, ast.Constant):
            value = node.value
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise self.fail(f"constant {value!r} (only int and float numbers are allowed)", node)
            return ca.SX(float(value))
        if isinstance(node, ast.Name):
            if node.id in self.variables:
                return self.variables[node.id]
            if node.id in CONSTANTS:
                return ca.SX(CONSTANTS[node.id])
            if node.id in FUNCTIONS:
                raise self.fail(f"function {node.id!r} used without a call", node)
            known = sorted(set(self.variables) | set(CONSTANTS))
            raise self.fail(f"unknown name {node.id!r} (known names: {', '.join(known)})", node)
        if isinstance(node, ast.BinOp):
            op = _BINOPS.get(type(node.op))
            if op is None:
                raise self.fail(f"operator {type(node.op).__name__} (allowed: + - * / **)", node)
            return op(self.visit(node.left), self.visit(node.right))
        if isinstance(node, ast.UnaryOp):
            if isinstance(node.op, ast.USub):
                return -self.visit(node.operand)
            if isinstance(node.op, ast.UAdd):
                return self.visit(node.operand)
            raise self.fail(f"unary operator {type(node.op).__name__} (allowed: - +)", node)
        if isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name):
                raise self.fail(f"{_construct(node.func)} (only the listed functions may be called, by name)", node.func)
            fname = node.func.id
            if fname not in FUNCTIONS:
                raise self.fail(
                    f"call of {fname!r} (allowed functions: {', '.join(sorted(FUNCTIONS))})", node
                )
            if node.keywords:
                raise self.fail(f"keyword arguments in the call of {fname!r}", node)
            if any(isinstance(a, ast.Starred) for a in node.args):
                raise self.fail(f"starred argument in the call of {fname!r}", node)
            fn, arity = FUNCTIONS[fname]
            if len(node.args) != arity:
                raise self.fail(f"{fname} takes {arity} argument(s), got {len(node.args)}", node)
            return fn(*(self.visit(a) for a in node.args))
        raise self.fail(_construct(node), node)


def parse(text: Any, variables: Mapping[str, Any], *, name: str = "expression") -> ca.SX:
    """Parse one scalar expression into a CasADi expression.

    Parameters
    ----------
    text
        The expression, e.g. ``"u1*cos(x3)"``; a plain number is accepted too.
    variables
        Names usable in the expression mapped to CasADi scalars (symbols or numbers).
    name
        What the expression is (a config key such as ``"model.dynamics[0]"``), used in
        error messages.

    Returns
    -------
    casadi.SX
        A 1x1 expression.

    Raises
    ------
    ConfigurationError
        If ``text`` is not a string or number, is not valid syntax, or uses any construct
        outside the whitelist (the message names the construct).
    """
    if isinstance(text, bool) or not isinstance(text, (str, int, float)):
        raise ConfigurationError(f"{name}: expected an expression string or a number, got {text!r}")
    if not isinstance(text, str):
        return ca.SX(float(text))
    for key in variables:
        if not isinstance(key, str) or not key.isidentifier():
            raise ConfigurationError(f"{name}: variable names must be identifiers, got {key!r}")
    if len(text) > MAX_LENGTH:
        raise ConfigurationError(f"{name}: expected an expression of at most {MAX_LENGTH} characters, got one longer than that ({len(text)})")
    if not text.strip():
        raise ConfigurationError(f"{name}: expected an expression, got an empty string")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise ConfigurationError(f"{name}: expected a valid expression, got {_short(text)} (not valid syntax: {exc.msg})") from exc
    except (RecursionError, MemoryError) as exc:
        raise ConfigurationError(
            f"{name}: expected an expression of moderate depth, got {_short(text)} (nested too deeply to be parsed: {type(exc).__name__})"
        ) from exc
    except ValueError as exc:  # e.g. null bytes
        raise ConfigurationError(f"{name}: expected a parsable expression, got {_short(text)} ({exc})") from exc
    if _depth(tree.body) > MAX_DEPTH:  # checked here, not by Python's recursion limit (which other code may change)
        raise ConfigurationError(
            f"{name}: expected an expression of moderate depth, got {_short(text)} (nested too deeply: more than "
            f"{MAX_DEPTH} levels)")
    walker = _Walker(text.strip(), name, variables)
    try:
        out = walker.visit(tree.body)
    except RecursionError as exc:
        raise ConfigurationError(f"{name}: expected an expression of moderate depth, got {_short(text)} (nested too deeply)") from exc
    out = ca.SX(out)
    if out.shape != (1, 1):  # pragma: no cover - every construct above is scalar
        raise ConfigurationError(f"{name}: expression {text!r} is not a scalar (shape {out.shape})")
    return out


def parse_vector(
    texts: Any,
    variables: Mapping[str, Any],
    *,
    name: str = "expression",
    size: int | None = None,
) -> ca.SX:
    """Parse a list of scalar expressions into a CasADi column vector.

    ``name`` is the key of the list; entry ``i`` is reported as ``name[i]``. With ``size``
    the list must have exactly that many entries.
    """
    if isinstance(texts, (str, bytes)) or not isinstance(texts, Sequence) or len(texts) == 0:
        raise ConfigurationError(f"{name}: expected a non-empty list of expression strings, got {texts!r}")
    if size is not None and len(texts) != size:
        raise ConfigurationError(f"{name}: expected {size} expressions, got {len(texts)}")
    return ca.vertcat(*(parse(t, variables, name=f"{name}[{i}]") for i, t in enumerate(texts)))
