"""Problem files: the shipped ones load; bad ones fail with the file and the key named."""

import shutil
from pathlib import Path

import numpy as np
import pytest

from casroa.cli import main
from casroa.errors import ModelError, ProblemFileError
from casroa.problems import build_problem, load_problem

ROOT = Path(__file__).resolve().parent.parent
DATA = Path(__file__).resolve().parent / "data"


@pytest.mark.slow
@pytest.mark.parametrize("name", ["planar_quadrotor_nominal", "planar_quadrotor_payload", "van_der_pol_reversed"])
def test_shipped_problems_build(name):
    p = build_problem(load_problem(ROOT / "problems" / f"{name}.toml"))
    assert p.equilibrium.stable
    # The converged set is proven, not sampled: another --seed gives the same one, to the bit.
    other = build_problem(load_problem(ROOT / "problems" / f"{name}.toml", seed=8))
    assert other.spec.estimator_settings["sampling"].seeds != p.spec.estimator_settings["sampling"].seeds
    assert other.converged_set.export() | {"proof_time_s": 0} == p.converged_set.export() | {"proof_time_s": 0}
    assert p.converged_set.details.proof_method == "interval" and p.converged_set.level > 0
    if name == "planar_quadrotor_payload":
        assert p.plant.terms == ("payload_drag",) and p.plant.parameters["payload_drag.dm"] == 0.1
        assert p.equilibrium.offset[2] < -20
    if name == "planar_quadrotor_nominal":
        assert np.allclose(p.equilibrium.x_star, 0, atol=1e-9)


def test_a_user_module_in_the_projects_own_style_loads(tmp_path):
    shutil.copy(DATA / "styled_model.py", tmp_path / "styled_model.py")
    path = edit(tmp_path, "user_model.toml", 'module = "linear_model.py"', 'module = "styled_model.py"')
    p = build_problem(load_problem(path))
    assert p.plant.name == "styled" and p.plant.parameters["a"] == 0.5


def test_user_module_model():
    p = build_problem(load_problem(DATA / "user_model.toml"))
    assert p.plant.name == "user_linear" and p.plant.parameters["a"] == 0.5
    assert p.lqr.K.shape == (1, 2)


def edit(tmp_path, src, old, new):
    text = (DATA / src).read_text() if (DATA / src).exists() else (ROOT / "problems" / src).read_text()
    assert old in text, old
    dst = tmp_path / src
    if src == "user_model.toml":
        shutil.copy(DATA / "linear_model.py", tmp_path / "linear_model.py")
    dst.write_text(text.replace(old, new, 1))
    return dst


BAD = [
    # (file, old text, new text, key named in the message, words expected)
    ("small_strip.toml", "n_rays = 32", "n_rays = 32\nn_rayz = 4", "estimators.rays.n_rayz", "unknown key"),
    ("small_strip.toml", "horizon = 20.0", 'horizon = "long"', "simulation.horizon", "a finite number"),
    ("small_strip.toml", 'states = ["x", "y"]', 'states = ["x", "w"]', "slice.states", "two of"),
    ("small_strip.toml", 'states = ["x", "y"]', 'states = ["x"]', "slice.states", "a list of 2 strings"),
    ("small_strip.toml", "n_rays = 32", "n_rays = 2", "estimators.rays.n_rays", "expected an integer >= 3, but got 2"),
    ("small_strip.toml", 'system = "cubic_strip"', 'system = "cubic_strap"', "model.system", "one of"),
    ("small_strip.toml", "[problem]", "[problm]\n[problem]", "problm", "unknown key"),
    ("small_strip.toml", "[slice]", '[target]\nmethod = "sampled"\n[slice]', "target.method", "one of"),
    ("small_strip.toml", "[slice]", "[target]\nsafety_factor = 10\n[slice]", "target.safety_factor", "unknown key"),
    ("planar_quadrotor_payload.toml", "[slice]", '[target]\nmethod = "sos"\n[slice]', "target.method",
     "operation 'fabs' is not polynomial"),
    ("small_strip.toml", "[slice]", "[target]\nmax_boxes = 0\n[slice]", "target.max_boxes",
     "expected a positive integer"),
    ("small_strip.toml", "n_rays = 32", "n_rays = 32\nverify_spacing = -1.0", "estimators.rays.verify_spacing",
     "expected in (0, max_radius] or absent"),
    ("planar_quadrotor_payload.toml", "Q = [1, 100, 10, 100, 10, 1000]", "Q = [1, 100, 10]", "controller.Q",
     "6 values"),
    ("planar_quadrotor_payload.toml", "R = [1e4, 1e4]", "R = [1e4, 1e4, 1]", "controller.R", "2 values"),
    ("planar_quadrotor_payload.toml", "Q = [1, 100, 10, 100, 10, 1000]", "Q = [1, 100, -10, 100, 10, 1000]",
     "controller.Q", "every entry >= 0 (Q positive semidefinite), but got [1.0, 100.0, -10.0"),
    ("planar_quadrotor_payload.toml", "R = [1e4, 1e4]", "R = [1e4, 0]", "controller.R", "every entry > 0"),
    ("planar_quadrotor_payload.toml", "Df = 0.3", "Df = -0.3", "disturbance",
     "payload_drag: the drag coefficients Df must be >= 0"),
    ("planar_quadrotor_payload.toml", "dm = 0.1", "dm = 0.1\nmass = 3", "disturbance.parameters",
     "parameters among"),
    ("planar_quadrotor_payload.toml", 'trig = "taylor3"', 'trig = "taylor9"', "model.parameters", "trig must be"),
    ("user_model.toml", 'module = "linear_model.py"', 'module = "missing_model.py"', "model.module",
     "an existing .py file"),
    ("user_model.toml", 'module = "linear_model.py"', 'module = "no_such_package.models"', "model.module",
     "an importable Python module"),
    ("user_model.toml", 'factory = "build"', 'factory = "not_a_system"', "model.factory",
     "returning a ControlSystem"),
    ("user_model.toml", 'factory = "build"', 'factory = "nope"', "model.factory", "a function defined in"),
    # Every bad input names its key (issue 10, section 1): one case each.
    ("user_model.toml", 'factory = "build"', 'factory = "broken"', "model.factory",
     "RuntimeError: the factory itself fails"),
    ("van_der_pol_reversed.toml", "mu = 1.0", "mu = nan", "model.parameters.mu", "finite numbers"),
    ("planar_quadrotor_payload.toml", "dm = 0.1", "dm = inf", "disturbance.parameters.dm", "finite numbers"),
    ("small_strip.toml", "seed = 3", "seed = -1", "problem.seed", "an integer >= 0"),
    ("user_model.toml", 'module = "linear_model.py"', 'module = "../../x"', "model.module",
     "a dotted importable module name"),
    ("user_model.toml", 'module = "linear_model.py"', 'module = ".hidden"', "model.module",
     "a dotted importable module name"),
    ("user_model.toml", "u_eq = [0]", "u_eq = [0]\nu_min = [1]\nu_max = [-1]", "controller.u_min",
     "bounds no larger than u_max"),
    ("user_model.toml", 'factory = "build"', 'factory = "wrong_shape"', "model.factory",
     "rhs must have shape (2, 1)"),
    ("user_model.toml", 'factory = "build"', 'factory = "stray_symbol"', "model.factory",
     "rhs depends on symbols ['k']"),
    # A problem file that names a module is code: no bare standard-library names, no imported factories.
    ("user_model.toml", 'module = "linear_model.py"\nfactory = "build"', 'module = "os"\nfactory = "system"',
     "model.module", "a dotted importable module name"),
    ("user_model.toml", 'module = "linear_model.py"\nfactory = "build"', 'module = "os.path"\nfactory = "join"',
     "model.factory", "a function defined in 'os.path'"),
    ("user_model.toml", 'factory = "build"', 'factory = "ControlSystem"', "model.factory",
     "a function defined in 'linear_model.py'"),
    ("small_strip.toml", "[estimators.rays]", '[estimators.robust]\nmodels = ["learned"]\n[estimators.rays]',
     "estimators.robust.models", "no [learning] table"),
    ("small_strip.toml", "[estimators.rays]", '[estimators.robust]\nmodels = ["plantt"]\n[estimators.rays]',
     "estimators.robust.models", "a non-empty list drawn from"),
    ("small_strip.toml", "[estimators.rays]", '[estimators.robust]\norder = 9\n[estimators.rays]',
     "estimators.robust.order", "expected an integer in 0..7"),
    ("small_strip.toml", "[estimators.rays]", '[estimators.robust]\ncontrollers = ["nope"]\n[estimators.rays]',
     "estimators.robust.controllers", "names from"),
    # Runs that would never end, or decide nothing (issue 22's sweep): refused naming the key.
    ("small_strip.toml", "dt = 0.01", "dt = 1e-300", "simulation.dt", "at least horizon / 1e+08"),
    ("small_strip.toml", "horizon = 20.0", "horizon = 1e300", "simulation.horizon", "at most 1e+08 steps"),
    ("small_strip.toml", "horizon = 20.0", "horizon = inf", "simulation.horizon", "a finite number"),
    ("small_strip.toml", "tolerance = 0.01", "tolerance = 1e-300", "estimators.rays.tolerance",
     "in [1e-12 max_radius, max_radius)"),
    ("small_strip.toml", "max_radius = 2.0", "max_radius = inf", "estimators.rays.max_radius",
     "a finite number"),
    ("small_strip.toml", "[estimators.rays]", "[estimators.volume]\ndomain = [[-1, 1], [-1, 1]]\n"
     "n_samples = 10000000000\n[estimators.rays]", "estimators.volume.n_samples", "an integer in [1, 1e+08]"),
    ("small_strip.toml", "n_seeds = 2", "n_seeds = 100000000",
     "estimators.sampling.n_seeds", "an integer in [1, 1000]"),
    ("small_strip.toml", "initial_cells = 4", "initial_cells = 100000", "estimators.grid.initial_cells",
     "an integer in [1, 4096]"),
    ("small_strip.toml", "horizon = 20.0", "horizon = 20.0\ndivergence_bound = 1e-300",
     "simulation.divergence_bound", "above the converged set's largest |state|"),
]


def assert_refused(path, key: str, words: str, out, capsys) -> None:
    """Building the problem file ``path`` raises a ProblemFileError naming ``key`` with ``words``, and
    ``casroa run`` on it exits 2 with the file, key and words, no traceback and no folder ``out``."""
    with pytest.raises(ProblemFileError) as info:
        build_problem(load_problem(path))
    assert f"key '{key}'" in str(info.value) and words in str(info.value)
    assert main(["run", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and f"key '{key}'" in err and words in err
    assert "Traceback" not in err
    assert not out.exists()  # nothing half-written


@pytest.mark.parametrize("src,old,new,key,words", BAD, ids=[b[3] + ":" + b[4] for b in BAD])
def test_bad_problem_file_exits_2_naming_file_and_key(tmp_path, capsys, src, old, new, key, words):
    assert_refused(edit(tmp_path, src, old, new), key, words, tmp_path / "out", capsys)


def test_unreadable_files(tmp_path, capsys):
    assert main(["run", str(tmp_path / "absent.toml")]) == 2
    assert "no such file" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("[problem\nname = 1")
    assert main(["run", str(bad)]) == 2
    assert "expected valid TOML" in capsys.readouterr().err


def test_seed_override_changes_sampling_seeds():
    a = load_problem(DATA / "small_strip.toml")
    b = load_problem(DATA / "small_strip.toml", seed=11)
    assert a.estimator_settings["sampling"].seeds == (3, 4) and b.estimator_settings["sampling"].seeds == (11, 12)


@pytest.mark.parametrize("name", ["planar_quadrotor_learned", "paper", "planar_quadrotor_sos"])
def test_chained_problems_load(name):
    spec = load_problem(ROOT / "problems" / f"{name}.toml")
    if name != "planar_quadrotor_sos":
        assert spec.learning is not None and spec.learning.data.n_trajectories == 50
        assert spec.learning.training.hidden == (30, 15) and spec.learning.training.epochs == 100
        assert {"nominal", "compensated", "redesigned"} <= set(spec.controllers)
    if name == "paper":
        assert spec.paper_table and spec.estimator_settings["sos"].model == "nominal" and spec.estimator_settings["sos"].controllers == ("nominal",)
        assert set(spec.estimators) == {"rays", "sampling", "grid", "sos", "interval", "robust"}
        assert spec.estimator_settings["robust"].models == ("plant", "learned") and "nominal" in spec.estimator_settings["robust"].controllers
    if name == "planar_quadrotor_sos":
        assert spec.estimators == ("sos",) and spec.estimator_settings["sos"].settings.lambda_degrees == (1, 3)


def test_sos_table_errors(tmp_path):
    path = edit(tmp_path, "small_strip.toml", "lambda_degrees = [2]", "lambda_degrees = [-1]")
    with pytest.raises(ProblemFileError, match="expected .auto. or a list of degrees"):
        load_problem(path)
    path = edit(tmp_path, "small_strip.toml", "lambda_degrees = [2]", 'lambda_degrees = [2]\nsolver = "MOSEK"')
    with pytest.raises(ProblemFileError, match="key 'estimators.sos.solver'"):
        load_problem(path)


@pytest.mark.parametrize("name", ["paper", "planar_quadrotor_learned"])
def test_seed_override_leaves_the_training_alone(name):
    """--seed re-draws the estimators' random points; the network (part of the model) keeps the file's seed."""
    a = load_problem(ROOT / "problems" / f"{name}.toml")
    b = load_problem(ROOT / "problems" / f"{name}.toml", seed=8)
    assert a.learning == b.learning and a.estimator_settings["sampling"].seeds != b.estimator_settings["sampling"].seeds


def test_sos_target_for_a_polynomial_loop():
    """method = "sos": the SOS level of the same V, at least the interval one (it is the largest
    for this V), proven by the exact check (its verdict in ``how``)."""
    from casroa.certificates.converged_set import (
        ConvergedSetSettings,
        prove_converged_set,
    )

    p = build_problem(load_problem(ROOT / "problems" / "van_der_pol_reversed.toml"))
    sos = prove_converged_set(p.closed_loop, p.equilibrium, settings=ConvergedSetSettings(method="sos"))
    assert sos.details.proof_method == "sos" and "exact L D L^T" in sos.details.how
    assert np.array_equal(sos.V.P, p.converged_set.V.P) and sos.proven
    assert p.converged_set.level <= sos.level < 2.31  # Drake's rho for this P is 2.3045 (higher lambda degree)


def run_cli_expecting_2(capsys, argv, *words):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    for w in words:
        assert w in err, (w, err)
    return err


def test_bad_command_line_values_name_the_option(tmp_path, capsys):
    strip = str(DATA / "small_strip.toml")
    run_cli_expecting_2(capsys, ["run", strip, "--seed", "-1", "--out", str(tmp_path / "a")],
                        "key '--seed'", "an integer >= 0")
    run_cli_expecting_2(capsys, ["run", strip, "--estimators", "", "--out", str(tmp_path / "b")],
                        "key '--estimators'", "a comma-separated list")
    run_cli_expecting_2(capsys, ["run", str(tmp_path), "--out", str(tmp_path / "c")], str(tmp_path),
                        "this is a directory")
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_an_output_folder_that_cannot_be_written_is_refused_before_any_work(tmp_path, capsys, monkeypatch):
    import casroa.problems as problems

    called = []
    monkeypatch.setattr("casroa.run.build_problem", lambda *a, **k: called.append(1))
    strip = str(DATA / "small_strip.toml")
    afile = tmp_path / "afile"
    afile.write_text("")
    run_cli_expecting_2(capsys, ["run", strip, "--out", str(afile)], "key '--out'", "it is a file")
    run_cli_expecting_2(capsys, ["run", strip, "--out", str(afile / "sub")], "key '--out'", "not a writable folder")
    assert called == [] and problems.build_problem is not None


def test_compiled_engine_on_an_operation_the_emitter_lacks_names_the_key(tmp_path, capsys):
    path = edit(tmp_path, "user_model.toml", 'factory = "build"', 'factory = "with_erfinv"')
    path.write_text(path.read_text().replace("horizon = 30.0", 'horizon = 30.0\nengine = "compiled"'))
    run_cli_expecting_2(capsys, ["run", str(path), "--out", str(tmp_path / "out")], str(path),
                        "key 'simulation.engine'", "erfinv")


def test_an_unknown_key_lists_every_key_of_its_table(tmp_path):
    path = edit(tmp_path, "small_strip.toml", "n_rays = 32", "n_rays = 32\nn_rayz = 4")
    with pytest.raises(ProblemFileError) as info:
        load_problem(path)
    for key in ("n_rays", "tolerance", "max_radius", "n_scan", "verify_spacing"):
        assert key in str(info.value)


def test_spec_literals_are_checked_at_construction():
    from casroa.errors import ModelError
    from casroa.estimators.sos import SosSpec
    from casroa.problems.spec import ControllerSpec

    with pytest.raises(ModelError, match="kind must be one of 'lqr', 'none', got 'pid'"):
        ControllerSpec(kind="pid")
    with pytest.raises(ModelError, match="design_model must be one of"):
        ControllerSpec(design_model="learnt")
    with pytest.raises(ModelError, match="model must be one of 'plant', 'nominal'"):
        SosSpec(model="oracle")


def test_the_library_refuses_infinite_horizons_and_radii_at_construction():
    """Not only the file reader: settings built in Python are checked too (they failed later with an
    OverflowError)."""
    from casroa.roa.rays import RaySettings
    from casroa.simulate.settings import SimulationSettings

    with pytest.raises(ModelError, match="horizon must be a finite number"):
        SimulationSettings(horizon=float("inf"))
    with pytest.raises(ModelError, match="max_radius must be a finite number"):
        RaySettings(max_radius=float("inf"))
    with pytest.raises(ModelError, match="max_steps must be a positive integer <= 1e"):
        SimulationSettings(max_steps=10**12)


def test_bisection_stops_at_float_resolution():
    from casroa.roa.rays import bisect

    lo, hi = np.array([1.0]), np.array([1.0 + 2.0**-52])
    calls = []
    bisect(lo, hi, lambda r, i: calls.append(r) or np.ones(r.size, bool), tolerance=0.0)  # would never end
    assert lo[0] < hi[0] and len(calls) <= 1
