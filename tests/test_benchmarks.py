"""The field's benchmarks: the volume estimator, certified fractions, the interval certificate,
the automatic multiplier degree, and `casroa bench` with the peers' numbers."""

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import binomtest

from casroa.certificates.certificate import (
    Certificate,
    CertificateStatus,
    Certifies,
    QuadraticV,
)
from casroa.certificates.quadratic_sos.estimator import SosSettings, certify_roa
from casroa.cli import main
from casroa.control import close_loop, find_equilibrium
from casroa.control.controllers import NoInput
from casroa.problems import build_problem, load_problem
from casroa.report.bench import ABOVE_LIMIT, compare
from casroa.roa.rays import estimate_rays
from casroa.roa.volume import (
    VolumeSettings,
    binomial_interval,
    estimate_volume,
    volume_samples,
)
from casroa.run import estimate, run_estimators
from casroa.simulate.settings import Outcome
from casroa.systems import cubic_strip

ROOT = Path(__file__).resolve().parent.parent
BENCH = ROOT / "problems" / "benchmarks"


def small(name: str, tmp_path, n_samples: int = 4000, **replace) -> Path:
    """A shipped benchmark with fewer samples (and other keys replaced), in tmp_path."""
    text = (BENCH / f"{name}.toml").read_text()
    text = re.sub(r"n_samples = \d+", f"n_samples = {n_samples}", text)
    for old, new in replace.items():
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("k, n", [(0, 50), (50, 50), (17, 90), (39772, 90000)])
def test_the_interval_is_clopper_pearsons(k, n):
    lo, hi = binomial_interval(k, n)
    ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="exact")
    assert (lo, hi) == pytest.approx((ref.low, ref.high), abs=1e-12)


@pytest.mark.parametrize("sequence", ["random", "sobol", "halton"])
def test_samples_fill_the_domain_and_depend_only_on_the_seed(sequence):
    s = VolumeSettings(domain=((-2, 3), (-1, 1), (0, 10)), n_samples=5000, sequence=sequence, seed=3)
    X = volume_samples(s)
    assert X.shape == (5000, 3) and np.array_equal(X, volume_samples(s))
    assert (X.min(axis=0) >= [-2, -1, 0]).all() and (X.max(axis=0) <= [3, 1, 10]).all()
    assert np.allclose(X.mean(axis=0), [0.5, 0, 5], atol=0.1)
    assert not np.array_equal(X, volume_samples(dataclasses.replace(s, seed=4)))


def strip_loop():
    cl = close_loop(cubic_strip(), NoInput())
    return cl, find_equilibrium(cl, np.zeros(2))


def test_volume_of_a_known_roa_and_the_certificates_measured_against_it():
    """x' = -x + x^3, y' = -y: the ROA is exactly |x| < 1, half of the domain [-2, 2] x [-1, 1]."""
    from casroa.certificates.converged_set import prove_converged_set
    from casroa.engines import make_simulator
    from casroa.simulate import SimulationSettings

    cl, eq = strip_loop()
    target = prove_converged_set(cl, eq)
    sim = make_simulator(cl, target, SimulationSettings(dt=0.01, horizon=30.0, divergence_bound=10.0))
    sound = Certificate(name="disk", V=QuadraticV(centre=np.zeros(2), P=np.eye(2)), level=0.81,
                        status=CertificateStatus.PROVEN, state_names=("x", "y"))
    unsound = dataclasses.replace(sound, name="too_big", level=4.0)
    res = estimate_volume(sim, None, VolumeSettings(domain=((-2, 2), (-1, 1)), n_samples=20000),
                          certificates=(sound, unsound))
    s = res.summary()
    lo, hi = s["fraction_interval"]
    assert lo <= 0.5 <= hi and hi - lo < 0.02
    assert s["volume"] == pytest.approx(8 * s["fraction"]) and s["area"] == s["volume"]
    inside = np.abs(res.points[:, 0]) < 1
    assert np.array_equal(res.outcomes == Outcome.CONVERGED, inside)  # the samples on |x| = 1 have measure 0
    disk = s["certificates"]["disk"]
    in_disk = np.sum(res.points ** 2, axis=1) <= 0.81
    assert disk["samples_inside"] == in_disk.sum() and disk["samples_inside_not_converged"] == 0
    assert disk["certified_fraction"] == pytest.approx(in_disk.sum() / inside.sum())
    bad = s["certificates"]["too_big"]
    assert bad["samples_inside_not_converged"] > 0 and np.abs(bad["first_contradictions"][0][0]) >= 1
    # Whoever reads summary.json can re-evaluate V from its monomials and coefficients.
    V = bad["V"]
    x = res.points[:50] - np.array(V["shift"])
    vals = sum(c * np.prod(x ** np.array(e), axis=1) for e, c in zip(V["monomials"], V["coefficients"]))
    assert np.allclose(vals, unsound.V.values(res.points[:50]))


def test_volume_agrees_with_the_slice_estimators_on_a_two_state_system(tmp_path):
    """For a 2-state system the volume is the area of the only slice: against the rays' bounds."""
    p = build_problem(load_problem(small("van_der_pol_mu1", tmp_path, n_samples=30000)))
    v = p.main
    sim = v.simulator(p.spec.simulation)
    vol = estimate_volume(sim, v.slice, p.spec.estimator_settings["volume"]).summary()
    rays = estimate_rays(sim, v.slice, dataclasses.replace(p.spec.estimator_settings["rays"], n_rays=64)).summary()
    lo, hi = vol["volume_interval"]
    assert lo <= rays["area_upper"] and rays["area_lower"] <= hi
    assert abs(vol["area"] - rays["area"]) < 0.02 * rays["area"]


@pytest.mark.slow
def test_the_acceptance_levels_van_der_pol_by_sos_and_power_system_by_intervals(tmp_path):
    vdp = build_problem(load_problem(BENCH / "van_der_pol_mu1.toml"))
    (cert,) = estimate(vdp, "sos")
    sos = cert.details
    assert cert.proven and sos.verified and sos.rho >= 2.3022 and sos.rho <= sos.rho_upper  # Drake: 2.3045
    degrees = [lv.lambda_degree for lv in sos.levels]
    assert degrees[0] == 1 and len(degrees) >= 2  # degree 1 stops at 2.2583: the search went on
    assert sos.rho >= (1 - sos.settings.rho_gap) * sos.rho_upper
    # P of the Lyapunov equation A^T P + P A = -I at x*, as Drake and LyZNet use.
    J = vdp.main.equilibrium.jacobian
    S = cert.V.P
    assert np.allclose(J.T @ S + S @ J, -np.eye(2), atol=1e-12)
    power = build_problem(load_problem(BENCH / "power_system.toml"))
    (cert,) = estimate(power, "interval")
    assert np.array_equal(cert.V.P, [[2, 1], [1, 3]]) and cert.status == "proven"
    assert cert.level >= 1.040  # LyZNet's level, here proven for the sine itself
    assert cert.check.violations == 0 and cert.summary()["sampled_points"] == 100_000  # the cross-check ran
    (sos_p,) = estimate(power, "sos")
    assert cert.level <= sos_p.details.rho_upper and "Taylor" in sos_p.details.approximation
    assert sos_p.certified and not sos_p.proven  # a truncation is not a proof
    assert sos_p.certifies is Certifies.TRUNCATION and sos_p.caveats == ("a Taylor truncation",)


def test_the_automatic_degree_stops_at_its_budget_and_an_explicit_list_is_kept():
    from casroa.certificates.converged_set import lyapunov_matrix
    from casroa.systems import van_der_pol_reversed

    cl = close_loop(van_der_pol_reversed(), NoInput())
    eq = find_equilibrium(cl, np.zeros(2))
    P = lyapunov_matrix(eq.jacobian)
    one = certify_roa(cl, eq.x_star, P, SosSettings(time_budget_s=1e-6, n_starts=5))
    assert [lv.lambda_degree for lv in one.details.levels] == [1]  # the next degree would pass the budget
    assert one.details.summary()["time_limited"] is True  # ... and the record says a clock decided it
    listed = certify_roa(cl, eq.x_star, P, SosSettings(lambda_degrees=(3, 1), n_starts=5))
    assert [lv.lambda_degree for lv in listed.details.levels] == [3, 1]
    assert listed.details.summary()["time_limited"] is False


@pytest.mark.slow
def test_bench_runs_a_folder_and_puts_the_peers_beside_our_numbers(tmp_path, capsys):
    folder = tmp_path / "suite"
    folder.mkdir()
    small("van_der_pol_mu1", folder, n_samples=3000, **{"max_depth = 6": "max_depth = 4"})  # coarser cells: faster
    small("pendulum_linear", folder, n_samples=3000)
    out = tmp_path / "out"
    assert main(["bench", str(folder), "--out", str(out), "--jobs", "1"]) == 0
    table = (out / "table.md").read_text()
    data = json.loads((out / "table.json").read_text())
    assert [r["problem"] for r in data["rows"]] == ["pendulum_linear", "van_der_pol_mu1"]
    vdp = data["rows"][1]
    assert vdp["quadratic_level"] >= 2.3022 and vdp["certificates"]["interval"]["samples_inside_not_converged"] == 0
    drake = next(p for p in vdp["peers"] if p["tool"].startswith("Drake"))
    assert drake["value"] == 2.3045 and drake["ours"] == vdp["quadratic_level"] and drake["ahead"] == "level"
    neural = next(p for p in vdp["peers"] if p["V"] == "neural")
    # The best proven certificate is the polynomial V or the cells integrated into it (a quadratic covers
    # 47 %), and it is the one compared.
    best = vdp["best_certified"]
    assert best in ("lyapunov", "validated") and neural["ours"] == vdp["certificates"][best]["certified_fraction"]
    assert neural["ahead"] == "casroa"
    assert vdp["certificates"]["lyapunov"]["samples_inside_not_converged"] == 0
    assert vdp["certificates"]["validated"]["samples_inside_not_converged"] == 0
    assert vdp["certificates"]["validated"]["samples_inside"] > 0
    dreal = next(p for p in vdp["peers"] if p["step"] == "verification")
    assert dreal["ours_V"] == ("polynomial V, search and proof" if best == "lyapunov" else
                               "validated cells, with the sets they enter")
    assert "| reversed Van der Pol, mu = 1 | certified fraction (neural V) | LyZNet | 94.78 % |" in table
    assert (out / "van_der_pol_mu1" / "summary.json").is_file() and (out / "pendulum_linear" / "roa.png").is_file()
    (folder / "broken.toml").write_text("[problem]\nname = 3\n")
    assert main(["bench", str(folder), "--out", str(tmp_path / "out2")]) == 2
    assert "broken.toml" in capsys.readouterr().err and not (tmp_path / "out2").exists()
    assert main(["bench", str(tmp_path / "nowhere")]) == 2


def test_who_is_ahead():
    assert compare(2.3033, 2.3045) == "level" and compare(2.2, 2.3045) == "peer"
    assert compare(0.9, 0.8234) == "casroa" and compare(None, 1.0) == "no number of ours"
    assert compare(3.0, 973, larger_is_better=False) == "casroa"


@pytest.mark.parametrize("path", sorted(BENCH.glob("*.toml")), ids=lambda p: p.stem)
def test_every_benchmark_problem_loads_with_a_domain_and_builds(path):
    spec = load_problem(path)
    assert "volume" in spec.estimators and spec.estimator_settings["volume"].n_samples == 90000 and spec.benchmark is not None
    p = build_problem(spec)
    eq = p.equilibrium
    assert len(spec.estimator_settings["volume"].domain) == p.plant.nx and (eq.stable or eq.non_hyperbolic)
    assert p.main.converged_set.proven
    lo, hi = np.array(spec.estimator_settings["volume"].domain).T
    assert (lo < p.equilibrium.x_star).all() and (p.equilibrium.x_star < hi).all()


@pytest.mark.parametrize("old, new, key", [
    ("[certificate]\nP = [[2, 1], [1, 3]]", "[certificate]\nP = [[2, 1], [0, 3]]", "certificate.P"),
    ("[certificate]\nP = [[2, 1], [1, 3]]", "[certificate]\nP = [[2, 1, 0], [1, 3, 0], [0, 0, 1]]", "certificate.P"),
    ("domain = [[-2, 3], [-3, 1.5]]", "domain = [[-2, 3]]", "estimators.volume.domain"),
    ("domain = [[-2, 3], [-3, 1.5]]", "domain = [[3, -2], [-3, 1.5]]", "estimators.volume"),
    ("domain = [[-2, 3], [-3, 1.5]]", "", "estimators.volume.domain"),
    ('sequence = "random"', 'sequence = "lattice"', "estimators.volume"),
    ('quantity = "quadratic_level"', 'quantity = "level"', "benchmark.peers[0]"),
])
def test_bad_benchmark_keys_name_the_key(tmp_path, capsys, old, new, key):
    text = (BENCH / "power_system.toml").read_text().replace("n_samples = 90000", 'n_samples = 90000\nsequence = "random"')
    assert old in text
    path = tmp_path / "power.toml"
    path.write_text(text.replace(old, new, 1))
    assert main(["run", str(path), "--out", str(tmp_path / "o")]) == 2
    assert f"key '{key}" in capsys.readouterr().err


@pytest.mark.slow
def test_the_interval_certificate_runs_for_every_controller_the_sos_filter_names_only_sos(learned_problem):
    """[estimators.sos] controllers limits the SOS program; the interval certificate is every loop's,
    and the paper table shows a row per controller."""
    from casroa.report.paper import paper_table

    spec = load_problem(ROOT / "tests" / "data" / "small_learned.toml")
    sos = dataclasses.replace(spec.estimator_settings["sos"], controllers=(spec.controllers[0],))
    spec = dataclasses.replace(spec, estimator_settings={**spec.estimator_settings, "sos": sos})
    problem = build_problem(spec, cache_dir=learned_problem[1])  # the network trained for the session
    blocks = {v.name: {"estimates": {}} for v in problem.variants}
    done = []
    for v, r in run_estimators(problem, ["interval", "sos"]):
        done.append((v, r.name))
        blocks[v]["estimates"][r.name] = r.summary(problem.main.slice)
    live = [v.name for v in problem.variants if v.failure is None]
    assert [v for v, n in done if n == "interval"] == live
    assert [v for v, n in done if n == "sos"] == [spec.controllers[0]]
    table = paper_table({"controllers": {k: blocks[k] for k in live}, "settings": {}, "estimates": {}})
    assert table.count("| Lyapunov analysis (interval arithmetic, the plant itself) |") == len(live)


@pytest.mark.slow
def test_an_interval_proof_the_samples_contradict_certifies_nothing(monkeypatch):
    """A bug in the proof would show as sampled points of the set with Vdot >= 0: then no level."""
    import casroa.certificates.interval as ic

    p = build_problem(load_problem(BENCH / "van_der_pol_mu1.toml"))
    real = ic.prove_level

    def too_large(*args, **kwargs):
        return dataclasses.replace(real(*args, **kwargs), level=10.0)  # the true limit for this V is 2.3045

    monkeypatch.setattr(ic, "prove_level", too_large)
    (cert,) = estimate(p, "interval")
    assert cert.status == "contradicted" and cert.check.violations > 0 and cert.level == 0
    assert not cert.certified and not cert.proven


def test_drakes_star_runs_from_its_file_its_non_hyperbolic_equilibrium_proven_by_sos(tmp_path):
    """Drake issue 12876: the linearisation at 0 is zero. The converged set is the SOS proof of
    V = x^T x, below the true limit 0.05; the interval proof says why it cannot help; Drake's
    0.067 is marked as above the limit."""
    out = tmp_path / "out"
    path = small("drake_star", tmp_path, n_samples=4000)
    assert main(["run", str(path), "--out", str(out), "--estimators", "sos,interval"]) == 0
    s = json.loads((out / "summary.json").read_text())
    cs = s["settings"]["converged_set"]
    assert cs["proven"] and cs["proof_method"] == "sos" and 0.045 <= cs["level"] < 0.05
    assert "non-hyperbolic" in cs["how"] and cs["P_source"] == "the problem file ([certificate] P)"
    sos, interval = s["estimates"]["sos"], s["estimates"]["interval"]
    assert sos["proven"] and 0.045 <= sos["rho"] < 0.05 <= sos["rho_upper"] * (1 + 1e-6)
    assert interval["status"] == "no_level" and "does not decrease V" in interval["message"]
    rows = compare_rows(s)
    assert rows == [("Drake (CSDP)", ABOVE_LIMIT)]


def compare_rows(summary):
    from casroa.report.bench import bench_rows

    (row,) = bench_rows([(load_problem(BENCH / "drake_star.toml").benchmark, summary)])
    return [(p["tool"], p["ahead"]) for p in row["peers"]]


@pytest.mark.parametrize("equations, key, words", [
    (["x1 - x1**3", "-x2"], "controller", "not locally stable"),
    (["-sin(x1)**3", "-x2"], "controller", "needs a polynomial loop"),
])
def test_an_equilibrium_no_proof_can_handle_is_refused_naming_the_key(tmp_path, capsys, equations, key, words):
    path = tmp_path / "p.toml"
    path.write_text(f'[problem]\nname = "p"\n[model]\nstates = ["x1", "x2"]\nequations = {json.dumps(equations)}\n'
                    '[controller]\nkind = "none"\n[slice]\nstates = ["x1", "x2"]\n')
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--estimators", "sos"]) == 2
    err = capsys.readouterr().err
    assert f"key '{key}'" in err and words in err and "Traceback" not in err


def test_a_loop_whose_v_decreases_everywhere_gets_a_capped_proven_level():
    """x1' = -x1^3, x2' = -x2: V = |x|^2 decreases on every level, so the SOS program is unbounded;
    with max_level it is proven at the cap, and no point with Vdot >= 0 exists to bound it."""
    from casroa.certificates.converged_set import ConvergedSetSettings, prove_converged_set
    from casroa.interval.level import LevelProofSettings
    from casroa.systems.equations import system_from_equations

    cl = close_loop(system_from_equations(name="cubed", states=["x1", "x2"], inputs=[], equations=["-x1**3", "-x2"]),
                    NoInput())
    eq = find_equilibrium(cl, np.zeros(2))
    assert eq.non_hyperbolic and not eq.stable
    cs = prove_converged_set(cl, eq, settings=ConvergedSetSettings(proof=LevelProofSettings(max_level=50.0)))
    assert cs.proven and 49 <= cs.level <= 50 and "capped" in cs.method
    with pytest.raises(Exception, match="unbounded.*max_level"):
        certify_roa(cl, eq.x_star, np.eye(2), SosSettings(n_starts=5))
    capped = certify_roa(cl, eq.x_star, np.eye(2), SosSettings(n_starts=5, max_level=10.0))
    assert capped.proven and 9.9 <= capped.details.rho <= 10 and capped.details.rho_upper == np.inf
    with pytest.raises(Exception, match="max_level"):
        SosSettings(max_level=0.0)
