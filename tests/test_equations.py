"""Models written as equations: a whitelist parser into CasADi, errors that name the column."""

import math

import casadi as ca
import numpy as np
import pytest

from casroa.cli import main
from casroa.problems import build_problem, load_problem
from casroa.systems import van_der_pol_reversed
from casroa.systems.equations import (
    EquationError,
    parse_expression,
    system_from_equations,
)

POWER = """
[problem]
name = "power"
[model]
states = ["x1", "x2"]
equations = ["x2", "-0.5*x2 - (sin(x1 + delta) - sin(delta))"]
[model.parameters]
delta = 1.0471975511965976
[controller]
kind = "none"
[slice]
states = ["x1", "x2"]
"""


def test_every_allowed_function_and_operator_evaluates_like_numpy():
    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    text = ("sin(x) + cos(y) * tan(x) - exp(-x) / log(y) + sqrt(y) ** 3 + tanh(x) + abs(-x) "
            "+ atan2(y, x) + fmin(x, y) - fmax(x, 2) + -+pi")
    f = ca.Function("f", [x, y], [parse_expression(text, {"x": x, "y": y})])
    a, b = 0.7, 1.9
    want = (math.sin(a) + math.cos(b) * math.tan(a) - math.exp(-a) / math.log(b) + math.sqrt(b) ** 3 + math.tanh(a)
            + abs(-a) + math.atan2(b, a) + min(a, b) - max(a, 2) - math.pi)
    assert float(f(a, b)) == pytest.approx(want, rel=1e-14)


def test_the_reversed_van_der_pol_from_equations_is_the_built_in_model():
    sys = system_from_equations(name="vdp", states=["x1", "x2"], inputs=[], parameters={"mu": 1.0},
                                equations=["-x2", "x1 + mu*(x1**2 - 1)*x2"])
    ref = van_der_pol_reversed(mu=1.0)
    for p in np.random.default_rng(0).normal(size=(20, 2)):
        assert np.allclose(sys.evaluate(p), ref.evaluate(p), rtol=1e-15, atol=0)


@pytest.mark.parametrize("text, column, words", [
    ("x ^ 2", 3, "use \\*\\* for powers"),
    ("x + foo(x)", 5, "unknown function 'foo'"),
    ("x + z", 5, "unknown name 'z'"),
    ("__import__('os')", 1, "unknown function '__import__'"),
    ("x.real", 1, "Attribute is not allowed"),
    ("x + (y", 5, "not an expression"),
    ("sin(x, y)", 1, "sin takes 1 positional argument"),
    ("x if y else 1", 1, "IfExp is not allowed"),
    ("'a' * x", 1, "only numbers"),
    ("x < y", 1, "Compare is not allowed"),
    ("  x // y", 5, "use /"),
    ("  x + (y", 7, "not an expression"),
    ("sin + x", 1, "'sin' is a function"),
    ("", 1, "an expression is required"),
    ("1/0 + x", 2, "division by zero"),
    ("x / zero", 3, "division by zero"),
    ("10**400 * x", 3, "cannot be computed"),
    ("(-1)**0.5 + x", 5, "not a finite real number"),
    ("1e400 * x", 1, "not a finite real number"),
    ("sqrt(-1) + x", 1, "sqrt of these constants"),
])
def test_refused_expressions_name_the_column(text, column, words):
    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    with pytest.raises(EquationError, match=words) as err:
        parse_expression(text, {"x": x, "y": y, "zero": 0.0})
    assert err.value.column == column


def test_a_problem_file_of_equations_runs_and_its_errors_name_file_key_equation_and_column(tmp_path, capsys):
    path = tmp_path / "power.toml"
    path.write_text(POWER)
    p = build_problem(load_problem(path))
    assert p.plant.state_names == ("x1", "x2") and p.plant.parameters["delta"] == pytest.approx(math.pi / 3)
    assert np.allclose(p.equilibrium.x_star, 0, atol=1e-12) and p.converged_set.level > 0
    bad = POWER.replace("sin(delta))", "sin(delta)) + x3")
    path.write_text(bad)
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "model.equations[1]" in err and "+ x3" in err and "column 44" in err
    assert "unknown name 'x3'" in err and not (tmp_path / "out").exists()
    for old, new, key in [('equations = ["x2", ', 'equations = [', "model.equations"),
                          ("delta = 1.0471975511965976", 'delta = "a"', "model.parameters.delta"),
                          ('states = ["x1", "x2"]\nequations', 'states = ["x1", "x1"]\nequations', "model.states"),
                          ("[model]\n", '[model]\nsystem = "van_der_pol_reversed"\n', "model.system")]:
        path.write_text(POWER.replace(old, new, 1))
        assert main(["run", str(path)]) == 2
        assert f"key '{key}" in capsys.readouterr().err
