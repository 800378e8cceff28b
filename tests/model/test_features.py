"""Feature expressions: the whitelisting parser, compiled evaluation, shared subexpressions."""

from __future__ import annotations

import numpy as np
import pytest

from lazyrl.model.expressions import feature_inputs, parse_expression
from lazyrl.model.features import FeatureProgram, compile_feature

VARS = ("x", "v", "a", "theta")


@pytest.fixture
def values() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    return {name: rng.uniform(-2, 2, 7) for name in VARS}


@pytest.mark.parametrize(
    ("expr", "reference"),
    [
        ("x", lambda d: d["x"]),
        ("v*a", lambda d: d["v"] * d["a"]),
        ("sin(theta)", lambda d: np.sin(d["theta"])),
        ("x**2", lambda d: d["x"] ** 2),
        ("-x + 2.5", lambda d: 2.5 - d["x"]),
        ("+x / (1 + v**2)", lambda d: d["x"] / (1 + d["v"] ** 2)),
        ("cos(theta)**2 * tan(x/4)", lambda d: np.cos(d["theta"]) ** 2 * np.tan(d["x"] / 4)),
        ("exp(-x**2) + log(1 + v**2) + sqrt(abs(a))",
         lambda d: np.exp(-d["x"] ** 2) + np.log1p(d["v"] ** 2) + np.sqrt(np.abs(d["a"]))),
        ("tanh(x)", lambda d: np.tanh(d["x"])),
        ("min(x, v)", lambda d: np.minimum(d["x"], d["v"])),
        ("max(x, v, a)", lambda d: np.maximum(np.maximum(d["x"], d["v"]), d["a"])),
        ("clip(x, -1, 0.5)", lambda d: np.clip(d["x"], -1, 0.5)),
        ("x > 0", lambda d: (d["x"] > 0).astype(float)),
        ("-(x <= v)", lambda d: -(d["x"] <= d["v"]).astype(float)),
        ("(x >= 0) * (v != a) + (x == x)",
         lambda d: (d["x"] >= 0) * (d["v"] != d["a"]) + 1.0),
        ("-1 < x < 1", lambda d: ((d["x"] > -1) & (d["x"] < 1)).astype(float)),
        ("pi * x", lambda d: np.pi * d["x"]),
        ("max(0, 1 - x/(2 + 2*abs(v)))",
         lambda d: np.maximum(0, 1 - d["x"] / (2 + 2 * np.abs(d["v"])))),
    ],
)
def test_expressions_match_numpy(expr, reference, values):
    got = compile_feature(expr, VARS)(values)
    np.testing.assert_allclose(got, reference(values), rtol=1e-14, atol=1e-14)
    assert got.dtype == np.float64 and got.shape == (7,)


@pytest.mark.parametrize(
    ("expr", "offending"),
    [
        ("y", "'y'"),
        ("x + speed", "'speed'"),
        ("__import__('os').system('echo hi')", "__import__"),
        ("x.real", "x.real"),
        ("x[0]", "x[0]"),
        ("x if v else a", "x if v else a"),
        ("lambda: x", "lambda"),
        ("[x, v]", "[x, v]"),
        ("x and v", "x and v"),
        ("not x", "not x"),
        ("x // 2", "x // 2"),
        ("x % 2", "x % 2"),
        ("x @ v", "x @ v"),
        ("~x", "~x"),
        ("'text'", "'text'"),
        ("True", "True"),
        ("1j * x", "1j"),
        ("np.sin(x)", "np.sin"),
        ("sin", "'sin'"),
        ("sin(x, v)", "sin()"),
        ("clip(x, 1)", "clip()"),
        ("max(x)", "max()"),
        ("sin(x=v)", "sin(x=v)"),
        ("sin(*x)", "sin(*x)"),
        ("eval('1')", "eval"),
        ("x in v", "x in v"),
        ("x is v", "x is v"),
        ("(x := 1)", "x := 1"),
        ("x = 1", "not a valid expression"),
        ("x +", "not a valid expression"),
        ("f'{x}'", "JoinedStr"),
    ],
)
def test_bad_expressions_raise_naming_expression_and_part(expr, offending):
    with pytest.raises(ValueError) as info:
        compile_feature(expr, VARS)
    message = str(info.value)
    assert repr(expr)[:40].rstrip("'") in message or expr in message
    assert offending in message


@pytest.mark.parametrize("constant", ["9" * 400, "-" + "1" * 320, "1e999", "2e308"])
def test_constants_beyond_float64_name_the_expression(constant):
    """A 400-digit integer raised OverflowError while compiling; 1e999 parsed as inf."""
    expr = f"x * {constant} + v"
    for build in (lambda: compile_feature(expr, VARS), lambda: parse_expression(expr, VARS),
                  lambda: FeatureProgram(VARS).add(expr)):
        with pytest.raises(ValueError) as info:
            build()
        message = str(info.value)
        assert message.startswith(f"feature {repr(expr)[:20]}"), message  # names it
        assert "is not a finite float64 number" in message
        assert constant.lstrip("-")[:20] in message
    # the largest finite constants still compile, and evaluate
    f = compile_feature("x * 1.7e308 + 1" + "0" * 300, VARS)
    assert np.isfinite(f({"x": np.array([0.5])})).all()


def test_overlong_expression_is_refused():
    with pytest.raises(ValueError, match="longer than"):
        parse_expression("x" + "+x" * 1500, VARS)


def test_deep_nesting_is_a_value_error():
    with pytest.raises(ValueError):
        parse_expression("-" * 1900 + "x", VARS)


def test_callables_take_variables_by_parameter_name(values):
    f = compile_feature(lambda x, v: x * np.cos(v), VARS)
    np.testing.assert_allclose(f(values), values["x"] * np.cos(values["v"]))
    assert feature_inputs(lambda a, x: a + x, VARS) == ("a", "x")
    with pytest.raises(ValueError, match="unknown name 'speed'"):
        compile_feature(lambda x, speed: x, VARS)
    with pytest.raises(ValueError, match=r"\*args"):
        compile_feature(lambda *args: args[0], VARS)
    with pytest.raises(TypeError, match="string or a callable"):
        compile_feature(3.0, VARS)  # type: ignore[arg-type]


def test_feature_inputs_in_first_use_order():
    assert feature_inputs("v*a + sin(x) + v", VARS) == ("v", "a", "x")
    assert feature_inputs("2*pi", VARS) == ()


def test_missing_variable_at_evaluation_names_it(values):
    f = compile_feature("x*v", VARS)
    with pytest.raises(ValueError, match="'v'"):
        f({"x": values["x"]})


def test_constant_feature_broadcasts_against_used_variables(values):
    assert compile_feature("2*pi", VARS)({}) == pytest.approx(2 * np.pi)
    np.testing.assert_allclose(compile_feature("x*0 + 3", VARS)(values), np.full(7, 3.0))


def test_program_shares_common_subexpressions(values):
    prog = FeatureProgram(VARS)
    d = "(1.3333333333333333 - 0.09*cos(theta)**2)"
    s1 = prog.add(f"sin(theta)/{d}")
    n_first = len(prog.instructions)
    s2 = prog.add(f"sin(theta)*cos(theta)/{d}")
    # the second feature reuses sin, cos, cos**2 and d: only the product and the division are new
    assert len(prog.instructions) - n_first == 2
    assert prog.add(f"sin(theta)/{d}") == s1
    slots = prog.new_values()
    for i, name in enumerate(VARS):
        slots[i] = values[name]
    prog.run(slots, prog.dependencies([s1, s2]))
    th = values["theta"]
    dd = 1.3333333333333333 - 0.09 * np.cos(th) ** 2
    np.testing.assert_allclose(slots[s1], np.sin(th) / dd, rtol=1e-15)
    np.testing.assert_allclose(slots[s2], np.sin(th) * np.cos(th) / dd, rtol=1e-15)


def test_program_rejects_bad_variable_names():
    with pytest.raises(ValueError, match="reserved"):
        FeatureProgram(("x", "sin"))
    with pytest.raises(ValueError, match="identifiers"):
        FeatureProgram(("x", "2y"))
    with pytest.raises(ValueError, match="unique"):
        FeatureProgram(("x", "x"))
