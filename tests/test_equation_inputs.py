"""Bad inputs to a model written as equations (issue 22's sweep): each one is refused with the
file, the key and the reason (exit 2), or works; never a traceback."""

import shutil

import casadi as ca
import numpy as np
import pytest

from casroa.cli import main
from casroa.control import NoInput, close_loop, find_equilibrium
from casroa.errors import NotLinearisable, ProblemFileError
from casroa.problems import build_problem, load_problem
from casroa.systems.equations import MAX_NESTING, EquationError, parse_expression, system_from_equations

VDP = ["-x2", "x1 + (x1**2 - 1)*x2"]


def problem(tmp_path, states, equations, extra=""):
    """A small problem file (no input, no controller) and its path."""
    quote = lambda names: ", ".join(f'"{n}"' for n in names)  # noqa: E731
    text = (f'[problem]\nname = "p"\n[model]\nstates = [{quote(states)}]\nequations = [{quote(equations)}]\n'
            f'{extra}[controller]\nkind = "none"\n[slice]\nstates = [{quote(states[:2])}]\n')
    path = tmp_path / "p.toml"
    path.write_text(text, encoding="utf-8")
    return path


def refused(tmp_path, capsys, path, key, words):
    """The CLI exits 2 with one line naming the file, the key and ``words``; the library raises
    the same ProblemFileError."""
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out), "--estimators", "rays"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and str(path) in err and f"key '{key}'" in err and words in err, err
    assert len(err.strip().splitlines()) == 1 and not out.exists()
    with pytest.raises(ProblemFileError) as info:
        build_problem(load_problem(path))
    assert info.value.key == key
    return err


# -- 1. names: non-ASCII identifiers work; names Python would read as others are refused ----------

def test_non_ascii_state_names_run(tmp_path, capsys):
    path = problem(tmp_path, ["θ", "ω"], ["-ω", "θ + 0.5*(θ**2 - 1)*ω"])
    p = build_problem(load_problem(path))
    assert p.plant.state_names == ("θ", "ω") and p.converged_set.level > 0
    assert np.allclose(p.plant.evaluate([0.3, -0.2]).ravel(), [0.2, 0.3 + 0.5 * (0.09 - 1) * -0.2], rtol=1e-15)
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--estimators", "rays"]) == 0


@pytest.mark.parametrize("text, column, words", [
    ("θθ ^ 2", 4, "use \\*\\* for powers"),         # ast counts UTF-8 bytes: 'θθ' is 4 of them
    ("ω + (θ", 5, "not an expression"),
    ("θ + ω + z", 9, "unknown name 'z'"),
    ("ω * θ + foo(ω)", 9, "unknown function 'foo'"),
    ("θ / (ω - ω) + ω ** ω // θ", 22, "use /"),
    ("(θ +\r\n ω ^ 2)", 10, "use \\*\\* for powers"),  # a bracket over two lines: counted in the whole text
])
def test_columns_count_characters_after_non_ascii_names(text, column, words):
    th, om = ca.SX.sym("th"), ca.SX.sym("om")
    with pytest.raises(EquationError, match=words) as err:
        parse_expression(text, {"θ": th, "ω": om})
    assert err.value.column == column


@pytest.mark.parametrize("states, inputs, key, words", [
    (["ｘ1", "x2"], [], "model.states", "Python reads 'ｘ1' as 'x1' in an equation"),
    (["x1", "x1"], [], "model.states", "'x1' appears twice"),
    (["sin", "x2"], [], "model.states", "'sin' is one of them"),
    (["x1", "x2"], ["x1"], "model.states", "'x1' is also an input"),
    (["x1", "lambda"], [], "model.states", "'lambda' is a keyword"),
    (["x1", "x2"], ["u", "u"], "model.inputs", "'u' appears twice"),
    (["x1", "x2"], ["ｕ"], "model.inputs", "NFKC"),
])
def test_names_that_cannot_be_used_name_their_own_key(tmp_path, capsys, states, inputs, key, words):
    eqs = ["-x2", "x1 + (x1**2 - 1)*x2"]
    extra = f"inputs = [{', '.join(repr(u) for u in inputs)}]\n".replace("'", '"') if inputs else ""
    refused(tmp_path, capsys, problem(tmp_path, states, eqs, extra), key, words)


def test_a_parameter_named_like_a_state_or_not_a_number_names_the_parameters():
    from casroa.errors import InvalidSetting
    from casroa.systems.equation_names import EquationNameError

    with pytest.raises(EquationNameError, match="'x1' is also a parameter") as err:
        system_from_equations(name="s", states=["x1", "x2"], inputs=[], equations=VDP, parameters={"x1": 1.0})
    assert err.value.field == "states"
    with pytest.raises(InvalidSetting) as err:
        system_from_equations(name="s", states=["x1", "x2"], inputs=[], equations=VDP, parameters={"k": 10**400})
    assert err.value.field == "parameters.k"


# -- 2. long and deeply nested expressions --------------------------------------------------------

def test_a_flat_sum_of_a_thousand_terms_just_works():
    x = ca.SX.sym("x")
    e = parse_expression(" + ".join(["x1"] * 1000), {"x1": x})
    assert float(ca.Function("f", [x], [e])(0.5)) == 500.0
    e = parse_expression(" * ".join(["x1"] * 40) + " / x1" * 39, {"x1": x})  # one chain of * and /
    assert float(ca.Function("f", [x], [e])(1.5)) == pytest.approx(1.5)


def test_a_thousand_term_equation_runs_from_a_file(tmp_path):
    path = problem(tmp_path, ["x1", "x2"], ["-x2" + " + 0.001*x1 - 0.001*x1" * 500, VDP[1]])
    assert build_problem(load_problem(path)).converged_set.level > 0


@pytest.mark.parametrize("text, words", [
    ("-" * 2000 + "x1", f"nested more than {MAX_NESTING} levels deep"),
    ("(((x1))) + " + "sin(" * 120 + "x1" + ")" * 120, f"nested more than {MAX_NESTING}"),
    ("x1" + "**x1" * 500, f"nested more than {MAX_NESTING}"),
    ("-" * 20000 + "x1", "too long or too deeply nested for Python's parser"),
    ("(" * 300 + "x1" + ")" * 300, "too many nested parentheses"),
])
def test_deep_nesting_is_refused_with_a_reason(tmp_path, capsys, text, words):
    err = refused(tmp_path, capsys, problem(tmp_path, ["x1", "x2"], [text, VDP[1]]), "model.equations[0]", words)
    assert len(err) < 600  # the equation is cut in the message, which stays one readable line


# -- 3. numbers that do not fit a float ----------------------------------------------------------

def test_a_400_digit_integer_is_refused_and_a_300_digit_one_is_a_float(tmp_path, capsys):
    x = ca.SX.sym("x")
    e = parse_expression("1" + "0" * 300 + " * 1e-300 * x", {"x": x})
    assert float(ca.Function("f", [x], [e])(2.0)) == pytest.approx(2.0)
    path = problem(tmp_path, ["x1", "x2"], ["-x2 + " + "1" * 400 + "*x1", VDP[1]])
    refused(tmp_path, capsys, path, "model.equations[0]", "the integer constant of 400 digits is too large")
    path = problem(tmp_path, ["x1", "x2"], ["-x2 + k*x1", VDP[1]], f"[model.parameters]\nk = {'1' * 400}\n")
    refused(tmp_path, capsys, path, "model.parameters.k", "a finite number")


# -- 4. a model that cannot be linearised at x* --------------------------------------------------

@pytest.mark.parametrize("eq0, words", [
    ("-x2 + x2/x1", "right-hand side is not finite at x = [0.0, 0.0]"),
    ("-x2 - sqrt(abs(x1))", "Jacobian at x* = [0.0, 0.0] is not finite (d(dx1/dt)/dx1 = nan)"),
])
def test_a_jacobian_that_is_not_finite_at_x_star_names_the_equations(tmp_path, capsys, eq0, words):
    err = refused(tmp_path, capsys, problem(tmp_path, ["x1", "x2"], [eq0, VDP[1]]), "model.equations", words)
    assert "cannot be linearised there" in err


def test_an_lqr_design_on_a_model_not_finite_at_x_des_names_the_equations(tmp_path, capsys):
    path = tmp_path / "p.toml"
    path.write_text('[problem]\nname = "p"\n[model]\nstates = ["x1", "x2"]\ninputs = ["u"]\n'
                    'equations = ["x2", "sqrt(abs(x1)) + u"]\n[controller]\nQ = [1, 1]\nR = [1]\nu_eq = [0]\n'
                    '[slice]\nstates = ["x1", "x2"]\n')
    refused(tmp_path, capsys, path, "model.equations", "df/dx at x = [0.0, 0.0], u = [0.0] is not finite")


def test_find_equilibrium_refuses_a_non_finite_linearisation():
    sys_ = system_from_equations(name="s", states=["x1", "x2"], inputs=[], equations=["-x1 - x1**(1/3)", "-x2"])
    with pytest.raises(NotLinearisable, match="Jacobian at x\\* = \\[0.0, 0.0\\] is not finite"):
        find_equilibrium(close_loop(sys_, NoInput()), [0.0, 0.0])


# -- 5. exponents -----------------------------------------------------------------------------------

def test_a_huge_exponent_names_the_equation(tmp_path, capsys):
    path = problem(tmp_path, ["x1", "x2"], ["-x2 + x1**10**10", VDP[1]])
    refused(tmp_path, capsys, path, "model.equations[0]", "the exponent 1e+10 is too large")
    x = ca.SX.sym("x")
    assert float(ca.Function("f", [x], [parse_expression("x**64 + x**-64 + 2**200", {"x": x})])(1.0)) > 1e60
    with pytest.raises(EquationError, match="exponent 65 is too large"):
        parse_expression("x**(60 + 5)", {"x": x})


# -- 6. sign and atan2 ------------------------------------------------------------------------------

def test_sign_is_refused_with_a_rewrite(tmp_path, capsys):
    path = problem(tmp_path, ["x1", "x2"], ["-sign(x1)*abs(x1)**0.5 - x1", "-x2"])
    refused(tmp_path, capsys, path, "model.equations[0]", "write sign(x)*abs(x)**p (p >= 1) as x*abs(x)**(p-1)")


def test_a_model_with_atan2_is_proven_and_exported(tmp_path, capsys):
    path = problem(tmp_path, ["x1", "x2"], ["-x1 + 0.5*atan2(x2, 1 + x1**2)", "-x2 + 0.3*atan2(x1, 2 + x2)"])
    p = build_problem(load_problem(path))
    assert p.converged_set.details.proof_method == "interval" and p.converged_set.level > 0.5
    if shutil.which("gcc"):
        assert main(["codegen", str(path), "--out", str(tmp_path / "c")]) == 0
        assert "atan2(" in (tmp_path / "c" / "casroa_p.c").read_text()


def test_x_star_on_the_cut_of_atan2_is_refused_with_the_reason(tmp_path, capsys):
    path = problem(tmp_path, ["x1", "x2"], ["-x1 + 0.1*atan2(x2, x1 - 1)", "-x2"])
    refused(tmp_path, capsys, path, "target.method", "x* lies on the cut of an atan2")
