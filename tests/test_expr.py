"""The safe expression parser: what it accepts (checked numerically) and what it rejects."""

from __future__ import annotations

import math

import casadi as ca
import pytest

from mpfc.errors import ConfigurationError
from mpfc.files import expressions as expr

X = {"x1": ca.SX.sym("x1"), "x2": ca.SX.sym("x2")}


def _value(text: str, x1: float = 0.7, x2: float = -1.3) -> float:
    e = expr.parse(text, X)
    return float(ca.Function("f", [X["x1"], X["x2"]], [e])(x1, x2))


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("1", 1.0),
        ("2.5e-1", 0.25),
        ("x1 + x2", 0.7 - 1.3),
        ("x1 - x2 * 2", 0.7 + 2.6),
        ("x1 / 2 ** 2", 0.7 / 4),
        ("-x1 + +x2", -0.7 - 1.3),
        ("(x1 + 1) ** 0.5", math.sqrt(1.7)),
        ("sin(x1) * cos(x2) + tan(x1)", math.sin(0.7) * math.cos(-1.3) + math.tan(0.7)),
        ("atan(x1) + atan2(x2, x1)", math.atan(0.7) + math.atan2(-1.3, 0.7)),
        ("exp(x1) + log(x1) + sqrt(x1)", math.exp(0.7) + math.log(0.7) + math.sqrt(0.7)),
        ("fabs(x2) + abs(x2) + tanh(x2)", 2.6 + math.tanh(-1.3)),
        ("fmin(x1, x2) + fmax(x1, x2)", 0.7 - 1.3),
        ("asin(0.5) + acos(0.5) + sinh(x1) + cosh(x1)", math.pi / 2 + math.sinh(0.7) + math.cosh(0.7)),
        ("hypot(3, 4)", 5.0),
        ("2*pi + e", 2 * math.pi + math.e),
    ],
)
def test_accepted_expressions_evaluate_like_math(text, expected):
    assert _value(text) == pytest.approx(expected, rel=1e-12, abs=1e-12)


def test_numbers_and_vectors():
    assert float(ca.evalf(expr.parse(3, {}))) == 3.0
    v = expr.parse_vector(["x1", "2*x2", "1"], X, name="model.output")
    assert v.shape == (3, 1)
    with pytest.raises(ConfigurationError, match=r"model.output: expected 2 expressions, got 3"):
        expr.parse_vector(["x1", "x2", "1"], X, name="model.output", size=2)
    with pytest.raises(ConfigurationError, match=r"model.output: expected a non-empty list"):
        expr.parse_vector("x1", X, name="model.output")
    with pytest.raises(ConfigurationError, match=r"model.output\[1\]: .*unknown name 'y'"):
        expr.parse_vector(["x1", "y"], X, name="model.output")


def test_result_is_differentiable_casadi():
    e = expr.parse("x1**2 * sin(x2)", X)
    d = ca.Function("d", [X["x1"], X["x2"]], [ca.jacobian(e, X["x1"])])
    assert float(d(0.7, -1.3)) == pytest.approx(2 * 0.7 * math.sin(-1.3))


@pytest.mark.parametrize(
    ("text", "construct"),
    [
        ("__import__('os')", "call of '__import__'"),
        ("__import__('os').system('true')", "attribute access"),
        ("x1.__class__", "attribute access"),
        ("x1.__class__.__bases__[0].__subclasses__()", "attribute access"),
        ("(lambda: 1)()", "lambda"),
        ("lambda x: x", "lambda"),
        ("[a for a in (1, 2)]", "comprehension"),
        ("sum(a for a in (1, 2))", "call of 'sum'"),
        ("{a: 1 for a in 'ab'}", "comprehension"),
        ("x1[0]", "subscript"),
        ("eval('1')", "call of 'eval'"),
        ("exec('x = 1')", "call of 'exec'"),
        ("open('/etc/passwd')", "call of 'open'"),
        ("sin(x=1)", "keyword arguments"),
        ("sin(*x1)", "starred argument"),
        ("x1 if x2 else 1", "conditional expression"),
        ("x1 < x2", "comparison"),
        ("x1 and x2", "boolean operator"),
        ("x1 // 2", "FloorDiv"),
        ("x1 % 2", "Mod"),
        ("x1 @ x2", "MatMult"),
        ("~x1", "unary operator Invert"),
        ("not x1", "unary operator Not"),
        ("'text'", "constant 'text'"),
        ("True", "constant True"),
        ("1j", "constant 1j"),
        ("f'{x1}'", "f-string"),
        ("(y := 1)", "assignment expression"),
        ("(1, 2)", "tuple"),
        ("[1, 2]", "list"),
        ("sin", "without a call"),
        ("y", "unknown name 'y'"),
        ("sin(1, 2)", "sin takes 1 argument"),
    ],
)
def test_rejected_constructs_name_the_expression_and_construct(text, construct):
    with pytest.raises(ConfigurationError) as info:
        expr.parse(text, X, name="model.dynamics[0]")
    msg = str(info.value)
    assert msg.startswith("model.dynamics[0]: ")
    assert repr(text.strip()) in msg or text.strip() in msg
    assert construct in msg


def test_nothing_is_executed(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigurationError):
        expr.parse("__import__('pathlib').Path('pwned').touch()", X)
    assert not (tmp_path / "pwned").exists()


@pytest.mark.parametrize(
    ("value", "match"),
    [
        ("", "empty"),
        ("   ", "empty"),
        ("x1 +", "not valid syntax"),
        ("x1 = 1", "not valid syntax"),
        ("import os", "not valid syntax"),
        ("x" * (expr.MAX_LENGTH + 1), "longer than"),
        (None, "expected an expression string or a number"),
        (True, "expected an expression string or a number"),
        ([1], "expected an expression string or a number"),
    ],
)
def test_bad_text(value, match):
    with pytest.raises(ConfigurationError, match=match):
        expr.parse(value, X, name="key")


@pytest.mark.parametrize(
    "text", ["(" * 400 + "x1" + ")" * 400, "-" * (expr.MAX_LENGTH - 2) + "x1", "+".join(["x1"] * 3000)]
)
def test_deep_nesting_is_an_error_not_a_crash(text):
    with pytest.raises(ConfigurationError, match=r"key: expected .*\((nested too deeply|not valid syntax)"):
        expr.parse(text, X, name="key")


def test_moderate_nesting_is_fine():
    e = expr.parse("-" * 200 + "x1 + " + "+".join(["x1"] * 100), X)
    assert float(ca.Function("f", [X["x1"]], [e])(2.0)) == pytest.approx(202.0)


def test_variables_must_be_identifiers():
    with pytest.raises(ConfigurationError, match="identifiers"):
        expr.parse("1", {"not valid": ca.SX.sym("a")})
