"""`casroa codegen`: the exported C compiles alone with gcc and reproduces casroa's results."""

import shutil
import subprocess
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from casroa import cli
from casroa.compiled.export import c_identifier, export_problem
from casroa.problems import build_problem, load_problem
from casroa.simulate import CasadiBatchSimulator

ROOT = Path(__file__).resolve().parent.parent
DATA = Path(__file__).resolve().parent / "data"
pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")

DRIVER = r"""
#include <stdio.h>
#include "casroa_{name}.h"
/* stdin: rows "x_1 .. x_n"; stdout: outcome, steps, final state, rhs(x0), rk4_step(x0){net} */
int main(void) {{
    double x[{P}_NX], x0[{P}_NX], f[{P}_NX], xs[{P}_NX];
    for (;;) {{
        for (int i = 0; i < {P}_NX; i++) if (scanf("%lf", &x[i]) != 1) return 0;
        for (int i = 0; i < {P}_NX; i++) x0[i] = x[i];
        long steps;
        int code = {p}_integrate(x, {P}_MAX_STEPS, &steps);
        {p}_rhs(x0, f);
        {p}_rk4_step(x0, {P}_DT, xs);
        printf("%d %ld", code, steps);
        for (int i = 0; i < {P}_NX; i++) printf(" %.17g", x[i]);
        for (int i = 0; i < {P}_NX; i++) printf(" %.17g", f[i]);
        for (int i = 0; i < {P}_NX; i++) printf(" %.17g", xs[i]);
{net_call}
        printf("\n");
    }}
}}
"""


def _compile_and_run(tmp_path, problem, prefix, X0, net_call=""):
    out = tmp_path / "c"
    paths = export_problem(problem, out)
    assert {p.name for p in paths} == {f"casroa_{problem.spec.name}.h", f"casroa_{problem.spec.name}.c", "README.md"}
    src = out / "casroa_{}.c".format(problem.spec.name)
    assert "#include <math.h>" in src.read_text() and "casadi" not in src.read_text().split("\n", 1)[1].lower()
    (out / "main.c").write_text(DRIVER.format(name=problem.spec.name, P=prefix.upper(), p=prefix, net="",
                                              net_call=net_call))
    exe = out / "demo"
    subprocess.run(["gcc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "main.c", src.name,
                    "-lm", "-o", str(exe)], cwd=out, check=True, capture_output=True, text=True)
    text = "\n".join(" ".join(repr(float(v)) for v in row) for row in X0)
    run = subprocess.run([str(exe)], input=text, capture_output=True, text=True, check=True, cwd=out)
    return np.array([[float(v) for v in line.split()] for line in run.stdout.strip().splitlines()])


def test_exported_payload_closed_loop_matches_python(tmp_path):
    problem = build_problem(load_problem(ROOT / "problems" / "planar_quadrotor_payload.toml"))
    v = problem.main
    rng = np.random.default_rng(7)
    X0 = np.tile(v.equilibrium.x_star, (12, 1))
    X0[:, [0, 2]] += rng.uniform(-300, 300, (12, 2))
    X0[:, 1] += rng.normal(size=12)
    got = _compile_and_run(tmp_path, problem, c_identifier(problem.spec.name), X0)
    nx = v.closed_loop.nx
    ref = CasadiBatchSimulator(v.closed_loop, v.converged_set, problem.spec.simulation).run(X0)
    assert np.array_equal(got[:, 0].astype(int), ref.outcome)
    assert len(set(ref.outcome.tolist())) >= 2
    np.testing.assert_array_equal(got[:, 1].astype(int), ref.steps)
    np.testing.assert_allclose(got[:, 2:2 + nx], ref.final, rtol=1e-9, atol=1e-9)
    f = v.closed_loop.function()
    F = np.asarray(f.map(len(X0))(X0.T)).T
    np.testing.assert_allclose(got[:, 2 + nx:2 + 2 * nx], F, rtol=1e-12, atol=1e-12)
    from casroa.simulate.rk4 import rk4_step
    x = ca.SX.sym("x", nx)
    step = ca.Function("s", [x], [rk4_step(f, x, problem.spec.simulation.dt)])
    np.testing.assert_allclose(got[:, 2 + 2 * nx:], np.asarray(step.map(len(X0))(X0.T)).T, rtol=1e-12, atol=1e-12)


@pytest.mark.slow
def test_exported_learned_problem_has_the_network_and_every_variant(tmp_path, learned_problem):
    problem, _ = learned_problem
    name = problem.spec.name
    rng = np.random.default_rng(3)
    U = rng.normal(size=(5, 5))
    call = (r'        double in[5] = {x0[0], x0[1], x0[2], x0[3], x0[4]}, o[2];' '\n'
            f'        {name}_network(in, o);' '\n'
            r'        printf(" %.17g %.17g", o[0], o[1]);')
    X0 = np.column_stack([U, np.zeros(5)])
    prefix = c_identifier(f"{name}_redesigned")
    got = _compile_and_run(tmp_path, problem, prefix, X0, net_call=call)
    np.testing.assert_allclose(got[:, -2:], problem.learning.mlp.forward(U), rtol=1e-12, atol=1e-12)
    v = {x.name: x for x in problem.variants}["redesigned"]
    F = np.asarray(v.closed_loop.function().map(5)(X0.T)).T
    np.testing.assert_allclose(got[:, 8:14], F, rtol=1e-12, atol=1e-12)
    header = (tmp_path / "c" / f"casroa_{name}.h").read_text()
    for variant in problem.variants:
        assert f"{c_identifier(name + '_' + variant.name)}_integrate" in header


def test_codegen_command(tmp_path, capsys):
    assert cli.main(["codegen", str(DATA / "small_strip.toml"), "--out", str(tmp_path / "gen")]) == 0
    assert "casroa_small_strip.c" in capsys.readouterr().out
    readme = (tmp_path / "gen" / "README.md").read_text()
    assert "small_strip_integrate" in readme
    assert cli.main(["codegen", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "x")]) == 2


def test_the_generated_readme_example_compiles_verbatim_and_runs(tmp_path):
    """The README's example, copied as a user would: it starts at x* plus an offset (absolute
    states), builds with -std=c99 and gives casroa's own outcome and step count."""
    import re

    from casroa.engines import make_simulator
    from casroa.simulate import SimulationSettings

    problem = build_problem(load_problem(ROOT / "problems" / "planar_quadrotor_payload.toml"))
    out = tmp_path / "c"
    export_problem(problem, out)
    readme = (out / "README.md").read_text()
    (example,) = re.findall(r"```c\n(.*?)```", readme, flags=re.S)
    build = re.search(r"Build: `(gcc [^`]*)`", readme).group(1).split()
    (out / "example.c").write_text(example)
    subprocess.run(build + ["-Wall", "-Wextra", "-Werror", "-pedantic", "-o", "example"], cwd=out, check=True,
                   capture_output=True, text=True)
    printed = subprocess.run([str(out / "example")], capture_output=True, text=True, check=True).stdout
    header = (out / "casroa_planar_quadrotor_payload.h").read_text()
    for name in ("X_STAR", "X_DES", "TARGET_P", "TARGET_LEVEL", "DIVERGENCE_BOUND", "STATE_NAMES"):
        assert f"PLANAR_QUADROTOR_PAYLOAD_{name}" in header
    assert "#define CASROA_CONVERGED 1" in header
    x0 = problem.equilibrium.x_star + np.array([10.0, 0, 5.0, 0, 0, 0])
    ref = make_simulator(problem.closed_loop, problem.converged_set,
                         SimulationSettings(engine="casadi", fast_math=False)).run(x0[None, :])
    assert printed.startswith(f"converged after {ref.steps[0]} steps; final x = ")
    assert ref.outcome[0] == 1


@pytest.mark.slow
def test_exported_12_state_quadrotor_loop_matches_python(tmp_path):
    """`casroa codegen` on the 3-D quadrotor (exact trigonometry, drag): the C loop classifies and
    integrates as casroa's simulator does."""
    problem = build_problem(load_problem(DATA / "small_quadrotor3d.toml"))
    v = problem.main
    rng = np.random.default_rng(3)
    X0 = np.tile(v.equilibrium.x_star, (8, 1))
    X0[:, :3] += rng.uniform(-250, 250, (8, 3))
    X0[:, 6:9] += rng.uniform(-0.6, 0.6, (8, 3))
    got = _compile_and_run(tmp_path, problem, c_identifier(problem.spec.name), X0)
    nx = v.closed_loop.nx
    assert nx == 12
    ref = CasadiBatchSimulator(v.closed_loop, v.converged_set, problem.spec.simulation).run(X0)
    assert np.array_equal(got[:, 0].astype(int), ref.outcome) and len(set(ref.outcome.tolist())) >= 2
    np.testing.assert_array_equal(got[:, 1].astype(int), ref.steps)
    np.testing.assert_allclose(got[:, 2:2 + nx], ref.final, rtol=1e-8, atol=1e-8)
