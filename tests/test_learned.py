"""The learned-disturbance chain: data, training cache, learned model and controllers."""

import json
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from casroa import cli
from casroa.errors import ProblemFileError
from casroa.learning import load_dataset
from casroa.problems import build_problem, load_problem
from casroa.systems import planar_quadrotor
from casroa.systems.learned import body_velocity_features

DATA = Path(__file__).resolve().parent / "data"
M, G = 0.486, 9.81


def edited(tmp_path, replacements, name="small_learned.toml"):
    text = (DATA / name).read_text()
    for old, new in replacements:
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.fixture
def learned(learned_problem):
    return learned_problem


@pytest.mark.slow
def test_variants_and_their_designs(learned):
    problem, _ = learned
    v = {x.name: x for x in problem.variants}
    assert list(v) == ["nominal", "compensated", "redesigned", "oracle_compensated", "oracle_redesigned"]
    # Compensated keeps the nominal gains; re-designed does not.
    assert np.array_equal(v["compensated"].lqr.K, v["nominal"].lqr.K)
    assert not np.allclose(v["redesigned"].lqr.K, v["nominal"].lqr.K, atol=1e-6)
    # The learned hover thrust carries (most of) the payload: m_T g / 2 per rotor.
    assert v["oracle_compensated"].u_eq == pytest.approx([(M + 0.1) * G / 2] * 2, rel=1e-10)
    assert v["compensated"].u_eq == pytest.approx([(M + 0.1) * G / 2] * 2, rel=2e-2)
    # So x* moves from 21.9 m below the target to (nearly) the target.
    assert v["nominal"].equilibrium.offset[2] < -21
    assert abs(v["oracle_compensated"].equilibrium.offset[2]) < 1e-9
    assert abs(v["compensated"].equilibrium.offset[2]) < abs(v["nominal"].equilibrium.offset[2]) / 5
    # The re-designed B is the learned model's exact Jacobian at (x_des, u_eq), eq. 16.
    f = ca.Function("f", [problem.learned_model.x, problem.learned_model.u],
                    [ca.jacobian(problem.learned_model.rhs, problem.learned_model.u)])
    assert np.allclose(v["redesigned"].lqr.B, np.asarray(f(np.zeros(6), v["redesigned"].u_eq)), atol=1e-14)
    assert problem.learning.training["val_mse"][1] < problem.learning.training["label_variance"][1]
    # The designs that keep the nominal K are the nominal loop moved (the plant ignores x and y):
    # their proofs of the plant loop are the nominal's (casroa.certificates.translate).
    assert {n: t.source for n, t in problem.translations.items()} == {"compensated": "nominal",
                                                                     "oracle_compensated": "nominal"}
    shift = [float(d) for d in problem.translations["compensated"].shift]
    assert shift[2] == pytest.approx(v["compensated"].equilibrium.x_star[2] - v["nominal"].equilibrium.x_star[2],
                                     abs=1e-9)


@pytest.mark.slow
def test_a_truncated_cached_network_is_trained_again_with_a_warning(learned, tmp_path, caplog):
    import logging
    import shutil

    problem, cache = learned
    copy = tmp_path / "cache"
    shutil.copytree(cache, copy)
    npz = copy / problem.learning.key / "network.npz"
    npz.write_bytes(npz.read_bytes()[:50])
    with caplog.at_level(logging.WARNING):
        again = build_problem(load_problem(DATA / "small_learned.toml"), cache_dir=copy)
    assert again.learning.cached is False and "discarding the cached network" in caplog.text
    assert build_problem(load_problem(DATA / "small_learned.toml"), cache_dir=copy).learning.cached is True


@pytest.mark.slow
def test_training_is_cached_and_retrain_forces_it(learned):
    problem, cache = learned
    assert problem.learning.cached is False
    folder = cache / problem.learning.key
    assert (folder / "network.npz").is_file() and (folder / "dataset.npz").is_file()
    again = build_problem(load_problem(DATA / "small_learned.toml"), cache_dir=cache)
    assert again.learning.cached is True and again.learning.key == problem.learning.key
    X = np.random.default_rng(0).normal(size=(10, 5))
    assert np.array_equal(again.learning.mlp.forward(X), problem.learning.mlp.forward(X))
    forced = build_problem(load_problem(DATA / "small_learned.toml"), cache_dir=cache, retrain=True)
    assert forced.learning.cached is False
    ds = load_dataset(folder / "dataset.npz")
    assert ds.provenance["n_trajectories"] == 6 and ds.provenance["problem"] == "small_learned"
    assert ds.features.shape[1] == 5 and ds.labels.shape == (ds.features.shape[0], 2)


@pytest.mark.slow
def test_changing_the_data_changes_the_key(tmp_path, learned):
    problem, cache = learned
    path = edited(tmp_path, [("label_noise_std = 0.0", "label_noise_std = 0.05")])
    noisy = build_problem(load_problem(path), cache_dir=cache)
    assert noisy.learning.key != problem.learning.key and noisy.learning.cached is False
    clean, dirty = problem.learning.dataset, noisy.learning.dataset
    assert np.array_equal(clean.features, dirty.features)
    assert 0.03 < np.std(dirty.labels - clean.labels) < 0.07


@pytest.mark.slow
def test_the_training_key_sees_constants_the_printed_model_hides(learned):
    """A nominal model that differs by a term its name and parameters do not show: another key."""
    import dataclasses

    from casroa.learning.pipeline import training_key

    problem, _ = learned
    base = {v.name: v for v in problem.variants}["nominal"]
    model = problem.model
    bumped = dataclasses.replace(model, rhs=model.rhs + ca.vertcat(*([1e-12 * model.x[0]] + [0] * 5)))
    assert training_key(problem.spec, model, base) == problem.learning.key
    assert training_key(problem.spec, bumped, base) != problem.learning.key


@pytest.mark.slow
def test_no_disturbance_means_nothing_learned(tmp_path):
    path = edited(tmp_path, [("dm = 0.1", "dm = 0.0"), ("Dr = [0.2, 0.4]", "Dr = [0.0, 0.0]"), ("Df = 0.3", "Df = 0.0")])
    problem = build_problem(load_problem(path))
    v = {x.name: x for x in problem.variants}
    assert np.all(problem.learning.dataset.labels == 0)
    pi_hat = problem.learning.mlp.forward(problem.learning.dataset.features)
    assert np.max(np.abs(pi_hat)) < 1e-3
    assert np.max(np.abs(v["redesigned"].lqr.K - v["nominal"].lqr.K)) < 1e-3
    assert v["compensated"].u_eq == pytest.approx([M * G / 2] * 2, rel=1e-4)
    assert v["redesigned"].u_eq == pytest.approx([M * G / 2] * 2, rel=1e-4)


def test_features_are_body_frame_velocity():
    model = planar_quadrotor(trig="exact")
    f = ca.Function("feat", [model.x, model.u], [body_velocity_features(model)])
    th = 0.3
    x = np.array([0, 2.0, 0, -1.0, th, 0])
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    expected = np.concatenate([R.T @ [2.0, -1.0], [th, 1.5, 2.5]])
    assert np.allclose(np.asarray(f(x, [1.5, 2.5])).ravel(), expected, atol=1e-15)


def test_learned_controllers_need_a_learning_table(tmp_path):
    text = (DATA / "small_learned.toml").read_text()
    start = text.index("[learning.data]")
    end = text.index("[compare]")
    path = tmp_path / "no_learning.toml"
    path.write_text(text[:start] + text[end:])
    with pytest.raises(ProblemFileError, match=r"key 'compare.controllers'.*a \[learning\] table"):
        load_problem(path)
    path2 = edited(tmp_path, [('controllers = ["nominal"', 'controllers = ["nominal", "magic"')])
    with pytest.raises(ProblemFileError, match="key 'compare.controllers': expected distinct names"):
        load_problem(path2)


@pytest.mark.slow
def test_cli_writes_the_comparison(tmp_path, capsys, learned):
    """The run writes the comparison; its network is the one the session trained (the cache says so)."""
    _, cache = learned
    out = tmp_path / "out"
    code = cli.main(["run", str(DATA / "small_learned.toml"), "--out", str(out), "--jobs", "2",
                     "--cache-dir", str(cache)])
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["controllers"]) == {"nominal", "compensated", "redesigned", "oracle_compensated",
                                           "oracle_redesigned"}
    for block in summary["controllers"].values():
        assert block["estimates"]["rays"]["area"] > 0
        assert {"A", "B", "K"} <= set(block["lqr"])
        assert len(block["equilibrium"]["offset"]) == 6
    assert summary["learning"]["training"]["val_mse"]
    table = (out / "table.md").read_text()
    assert "| compensated | nominal | learned |" in table and "| redesigned | learned | learned |" in table
    for f in ("roa.png", "loss.png", "network.npz", "network.json"):
        assert (out / f).is_file(), f
    assert "reused from cache" in table and summary["learning"]["reused_from_cache"] is True


@pytest.mark.slow
def test_custom_recipes_and_unstable_designs_are_reported(tmp_path, learned):
    import shutil
    shutil.copy(DATA / "recipes.py", tmp_path / "recipes.py")
    path = edited(tmp_path, [
        ('controllers = ["nominal", "compensated", "redesigned", "oracle_compensated", "oracle_redesigned"]',
         'controllers = ["nominal", "half", "bad"]\n'
         '[[compare.custom]]\nname = "half"\nmodule = "recipes.py"\nfactory = "half_gain"\n'
         '[[compare.custom]]\nname = "bad"\nmodule = "recipes.py"\nfactory = "positive_feedback"\n'),
    ])
    cache = str(learned[1])  # the recipes do not change the network's key: the session's is reused
    out = tmp_path / "out"
    assert cli.main(["run", str(path), "--out", str(out), "--cache-dir", cache]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["learning"]["reused_from_cache"] is True
    c = summary["controllers"]
    assert np.allclose(np.array(c["half"]["controller"]["K"]), 0.5 * np.array(c["nominal"]["controller"]["K"]))
    assert c["half"]["estimates"]["rays"]["area"] > 0
    assert c["bad"]["failure"] and "not locally stable" in c["bad"]["failure"]
    assert c["bad"]["estimates"] == {}
    assert "| bad | - | - | no stable x* near x_des |" in (out / "table.md").read_text()

    # A failed design listed first: the top level of the summary is the first design that has a ROA.
    text = path.read_text().replace('controllers = ["nominal", "half", "bad"]', 'controllers = ["bad", "half"]')
    path.write_text(text)
    out2 = tmp_path / "out2"
    assert cli.main(["run", str(path), "--out", str(out2), "--cache-dir", cache]) == 0
    s2 = json.loads((out2 / "summary.json").read_text())
    assert s2["controllers"]["bad"]["failure"] and s2["estimates"]["rays"]["area"] > 0
    assert s2["settings"]["controller"]["K"] == s2["controllers"]["half"]["controller"]["K"]
    path.write_text(text.replace('controllers = ["bad", "half"]', 'controllers = ["bad"]'))
    assert cli.main(["run", str(path), "--out", str(tmp_path / "out3"), "--cache-dir", cache]) == 2


@pytest.mark.slow
def test_training_data_come_from_the_nominal_controller_whatever_the_order(tmp_path, learned):
    problem, cache = learned
    path = edited(tmp_path, [
        ('controllers = ["nominal", "compensated", "redesigned", "oracle_compensated", "oracle_redesigned"]',
         'controllers = ["oracle_redesigned", "redesigned"]')])
    other = build_problem(load_problem(path), cache_dir=cache)
    assert [v.name for v in other.variants] == ["oracle_redesigned", "redesigned"]
    assert other.learning.key == problem.learning.key and other.learning.cached


@pytest.mark.slow
def test_data_collection_and_training_report_progress(tmp_path):
    """A fresh user sees the trajectories of the data collection and the epochs with their loss."""
    seen: dict = {}

    class Recorder:
        def __init__(self, label):
            self.label = label

        def plan(self, total, label, unit="trajectories"):
            seen.setdefault(label, {"total": total, "unit": unit, "done": 0, "notes": []})

        def advance(self, n, note=""):
            seen[self.label]["done"] += n
            if note:
                seen[self.label]["notes"].append(note)

    build_problem(load_problem(DATA / "small_learned.toml"), cache_dir=tmp_path / "cache", jobs=2,
                  progress=Recorder)
    assert seen["data"]["done"] > 0 and seen["data"]["unit"] == "trajectories"
    epochs = load_problem(DATA / "small_learned.toml").learning.training.epochs
    assert seen["training"]["total"] == seen["training"]["done"] == epochs and seen["training"]["unit"] == "epochs"
    assert seen["training"]["notes"][-1].startswith("loss ")
