"""A saved network as a term of the plant (``term = "network"``): a model with a learned part,
built, linearised and refused like any other."""

import dataclasses
import json
import shutil
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from casroa.errors import ProblemFileError
from casroa.nn.io import load_mlp, save_mlp
from casroa.nn.mlp import MLP, Layer
from casroa.problems import build_problem, load_problem
from casroa.systems.learned import body_velocity_features
from tests.test_problem_files import assert_refused

ROOT = Path(__file__).resolve().parent.parent
FILE = "planar_quadrotor_learned_model.toml"


def placed(tmp_path, old=None, new=None, network=True):
    """The shipped problem and its network in a folder of their own (the path is relative to the file)."""
    text = (ROOT / "problems" / FILE).read_text()
    if old is not None:
        assert old in text, old
        text = text.replace(old, new)
    if network:
        (tmp_path / "networks").mkdir()
        for suffix in (".json", ".npz"):
            shutil.copy(ROOT / "problems" / "networks" / f"paper{suffix}", tmp_path / "networks" / f"paper{suffix}")
    path = tmp_path / FILE
    path.write_text(text)
    return path


def test_the_network_is_added_to_the_model_and_the_design_is_the_papers_redesign(tmp_path):
    p = build_problem(load_problem(placed(tmp_path)))
    assert p.plant.terms == ("network",)
    mlp = load_mlp(ROOT / "problems" / "networks" / "paper")
    # The plant's vector field is the model's plus the network's prediction on the velocity rows.
    feats = ca.Function("z", [p.model.x, p.model.u], [body_velocity_features(p.model)])
    fp = ca.Function("fp", [p.plant.x, p.plant.u], [p.plant.rhs])
    fm = ca.Function("fm", [p.model.x, p.model.u], [p.model.rhs])
    rng = np.random.default_rng(0)
    for _ in range(5):
        x, u = rng.normal(size=6), 2.4 + rng.normal(size=2)
        pred = mlp.forward(np.asarray(feats(x, u)).reshape(1, -1))[0]
        gap = np.asarray(fp(x, u)).ravel() - np.asarray(fm(x, u)).ravel()
        assert gap[[1, 3]] == pytest.approx(pred, rel=1e-12, abs=1e-12)
        assert np.all(gap[[0, 2, 4, 5]] == 0)
    # design_model = "plant" on the learned model is the paper's re-design: the same K as the main
    # job's "redesigned" controller (results/paper/, whose network problems/networks/ holds).
    for suffix in (".json", ".npz"):  # the copy is the main job's network (re-copy it when that changes)
        assert (ROOT / "problems" / "networks" / f"paper{suffix}").read_bytes() == \
            (ROOT / "results" / "paper" / f"network{suffix}").read_bytes(), \
            "re-copy results/paper/network.* to problems/networks/paper.*"
    paper = json.loads((ROOT / "results" / "paper" / "summary.json").read_text())
    assert np.array_equal(p.variants[0].lqr.K, np.array(paper["controllers"]["redesigned"]["lqr"]["K"]))


@pytest.mark.parametrize("old,new,key,words", [
    ('file = "networks/paper"', 'file = "networks/absent"', "disturbance.parameters.file", "no absent.json, absent.npz"),
    ('file = "networks/paper"', "file = 3", "disturbance.parameters.file", "a path relative to the problem file"),
])
def test_a_file_that_names_no_network_is_refused_naming_the_key(tmp_path, capsys, old, new, key, words):
    assert_refused(placed(tmp_path, old, new), key, words, tmp_path / "out", capsys)


def test_a_network_that_does_not_fit_the_model_is_refused(tmp_path):
    path = placed(tmp_path)
    rng = np.random.default_rng(1)
    wrong = MLP(layers=(Layer(kind="linear", weight=rng.normal(size=(2, 4)), bias=np.zeros(2)),),
                in_mean=np.zeros(4), in_std=np.ones(4), out_mean=np.zeros(2), out_std=np.ones(2))
    save_mlp(wrong, tmp_path / "networks" / "paper")  # four inputs; the planar features are five
    with pytest.raises(ProblemFileError) as info:
        build_problem(load_problem(path))
    assert "key 'disturbance'" in str(info.value) and "4 inputs" in str(info.value)


@pytest.mark.slow  # two builds of the learned model (the fast tier keeps one)
@pytest.mark.parametrize("name", ["networks/paper.v2", "networks/paper.v2.json"])
def test_a_dotted_stem_names_its_own_files(tmp_path, name):
    # "paper.v2" is the stem of paper.v2.json, not of paper.json: a different network beside it is not taken.
    path = placed(tmp_path, 'file = "networks/paper"', f'file = "{name}"')
    mlp = load_mlp(tmp_path / "networks" / "paper")
    save_mlp(mlp, tmp_path / "networks" / "paper.v2")
    assert (tmp_path / "networks" / "paper.v2.json").is_file() and (tmp_path / "networks" / "paper.v2.npz").is_file()
    rng = np.random.default_rng(2)
    other = MLP(layers=(Layer(kind="linear", weight=rng.normal(size=(2, 5)), bias=np.zeros(2)),),
                in_mean=np.zeros(5), in_std=np.ones(5), out_mean=np.zeros(2), out_std=np.ones(2))
    save_mlp(other, tmp_path / "networks" / "paper")  # what a with_suffix stem would have read instead
    p = build_problem(load_problem(path))
    assert p.variants[0].closed_loop.function().n_instructions() > 1000  # the 30-15 network, not the linear one


def test_a_network_trained_on_other_features_is_refused(tmp_path):
    path = placed(tmp_path)
    mlp = load_mlp(tmp_path / "networks" / "paper")
    save_mlp(dataclasses.replace(mlp, input_names=("bvy", "bvx", "theta", "u1", "u2")), tmp_path / "networks" / "paper")
    with pytest.raises(ProblemFileError) as info:
        build_problem(load_problem(path))
    assert "key 'disturbance'" in str(info.value) and "trained on inputs" in str(info.value)
