"""The network: torch <-> CasADi equality, Jacobians, files, training determinism."""

import json

import casadi as ca
import numpy as np
import pytest
import torch

from casroa.errors import ModelError
from casroa.nn import (
    TrainingSettings,
    load_mlp,
    mlp_expression,
    mlp_from_torch,
    mlp_to_torch,
    save_mlp,
    train_mlp,
)


def make_net(seed=0):
    torch.manual_seed(seed)
    return torch.nn.Sequential(
        torch.nn.Linear(5, 30), torch.nn.Tanh(), torch.nn.Linear(30, 15), torch.nn.ReLU(),
        torch.nn.Linear(15, 12), torch.nn.Sigmoid(), torch.nn.Linear(12, 8), torch.nn.Softplus(beta=2.0, threshold=3.0),
        torch.nn.Linear(8, 2)).double()


NORM = dict(in_mean=np.array([0.1, -0.2, 0.0, 2.4, 2.4]), in_std=np.array([2.0, 3.0, 0.5, 1.0, 1.5]),
            out_mean=np.array([0.3, -1.5]), out_std=np.array([3.0, 6.0]))


def torch_forward(net, X):
    Xn = (torch.as_tensor(X) - torch.as_tensor(NORM["in_mean"])) / torch.as_tensor(NORM["in_std"])
    return net(Xn) * torch.as_tensor(NORM["out_std"]) + torch.as_tensor(NORM["out_mean"])


def test_casadi_embedding_equals_torch_and_its_jacobian():
    net = make_net()
    mlp = mlp_from_torch(net, **NORM)
    x = ca.SX.sym("x", 5)
    y = mlp_expression(mlp, x)
    f = ca.Function("f", [x], [y, ca.jacobian(y, x)])
    X = np.random.default_rng(0).normal(size=(200, 5)) * 3
    with torch.no_grad():
        Yt = torch_forward(net, X).numpy()
    for i in range(X.shape[0]):
        yc, Jc = f(X[i])
        assert np.max(np.abs(np.asarray(yc).ravel() - Yt[i])) <= 1e-12
        Jt = torch.autograd.functional.jacobian(lambda v: torch_forward(net, v[None, :])[0],
                                                torch.as_tensor(X[i])).numpy()
        assert np.max(np.abs(np.asarray(Jc) - Jt)) <= 1e-12 * max(1.0, np.abs(Jt).max())
    assert np.max(np.abs(mlp.forward(X) - Yt)) <= 1e-12
    # And back to torch.
    with torch.no_grad():
        back = mlp_to_torch(mlp)(torch.as_tensor((X - NORM["in_mean"]) / NORM["in_std"])).numpy()
    assert np.allclose(back * NORM["out_std"] + NORM["out_mean"], Yt, atol=1e-13)


@pytest.mark.parametrize("layer", [torch.nn.Dropout(0.1), torch.nn.LeakyReLU(), torch.nn.BatchNorm1d(4)])
def test_unsupported_layers_are_refused_by_name(layer):
    net = torch.nn.Sequential(torch.nn.Linear(3, 4), layer, torch.nn.Linear(4, 1))
    with pytest.raises(ModelError, match=rf"layer 1 \({type(layer).__name__}\) is not supported"):
        mlp_from_torch(net)
    with pytest.raises(ModelError, match="expected a torch nn.Sequential"):
        mlp_from_torch(torch.nn.Linear(3, 1))


def test_save_load_round_trip_and_checks(tmp_path):
    mlp = mlp_from_torch(make_net(), **NORM, input_names=list("abcde"), output_names=["p", "q"])
    save_mlp(mlp, tmp_path / "net")
    back = load_mlp(tmp_path / "net")
    X = np.random.default_rng(1).normal(size=(20, 5))
    assert np.array_equal(back.forward(X), mlp.forward(X))
    assert back.input_names == tuple("abcde") and back.architecture() == mlp.architecture()
    # No pickle anywhere: the arrays load with allow_pickle=False.
    np.load(tmp_path / "net.npz", allow_pickle=False)

    arrays = dict(np.load(tmp_path / "net.npz"))
    arrays["layer2_weight"] = arrays["layer2_weight"][:, :-1]
    np.savez(tmp_path / "bad.npz", **arrays)
    (tmp_path / "bad.json").write_text((tmp_path / "net.json").read_text())
    with pytest.raises(ModelError, match=r"layer 2 weight has shape \(15, 29\)"):
        load_mlp(tmp_path / "bad")
    arrays = dict(np.load(tmp_path / "net.npz"))
    arrays["layer0_bias"][3] = np.nan
    np.savez(tmp_path / "nan.npz", **arrays)
    (tmp_path / "nan.json").write_text((tmp_path / "net.json").read_text())
    with pytest.raises(ModelError, match="layer 0: weights or biases are not finite"):
        load_mlp(tmp_path / "nan")
    meta = json.loads((tmp_path / "net.json").read_text())
    meta["format"] = "pickle"
    (tmp_path / "fmt.json").write_text(json.dumps(meta))
    (tmp_path / "fmt.npz").write_bytes((tmp_path / "net.npz").read_bytes())
    with pytest.raises(ModelError, match="expected format 'casroa-mlp-1'"):
        load_mlp(tmp_path / "fmt")


def test_training_is_deterministic_and_learns():
    rng = np.random.default_rng(0)
    X = rng.uniform(-2, 2, size=(3000, 2))
    Y = np.column_stack([np.sin(X[:, 0]) * X[:, 1], 5 + 10 * X[:, 0] ** 2])
    s = TrainingSettings(hidden=(16, 8), epochs=40, batch_size=64, learning_rate=3e-3, seed=4)
    a, b = train_mlp(X, Y, s), train_mlp(X, Y, s)
    assert np.array_equal(a.train_loss, b.train_loss)
    assert np.array_equal(a.mlp.layers[0].weight, b.mlp.layers[0].weight)
    c = train_mlp(X, Y, TrainingSettings(hidden=(16, 8), epochs=2, seed=5))
    assert not np.array_equal(c.mlp.layers[0].weight, a.mlp.layers[0].weight)
    assert a.train_loss[-1] < 0.05 * a.train_loss[0]
    assert np.all(a.val_mse < 0.02 * a.label_variance)
    assert a.n_train + a.n_val == 3000 and a.n_val == 600
    per_epoch = train_mlp(X, Y, TrainingSettings(hidden=(16, 8), epochs=3, split="per_epoch", seed=4))
    assert per_epoch.val_loss.shape == (3,)


def test_training_settings_are_checked():
    with pytest.raises(ModelError, match="split must be 'fixed' or 'per_epoch'"):
        TrainingSettings(split="random")
    with pytest.raises(ModelError, match="activation must be one of"):
        TrainingSettings(activation="gelu")


def test_training_runs_on_one_thread_whatever_torch_is_set_to_and_gives_the_same_bits():
    # 20,000 samples: enough that one epoch on two threads differs from one thread in the last bits.
    rng = np.random.default_rng(0)
    X = rng.uniform(-2, 2, size=(20_000, 5))
    Y = np.column_stack([np.sin(X[:, 0]) * X[:, 1], X[:, 2] * np.abs(X[:, 3]) + X[:, 4]])
    s = TrainingSettings(epochs=1, seed=0)
    before = torch.get_num_threads()
    nets = []
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            seen = []
            r = train_mlp(X, Y, s, progress=lambda epoch, tl, vl: seen.append(torch.get_num_threads()))
            assert seen == [1] and torch.get_num_threads() == threads  # set for the call, restored after
            nets.append(np.concatenate([np.ravel(getattr(layer, k)) for layer in r.mlp.layers
                                        if layer.kind == "linear" for k in ("weight", "bias")]))
    finally:
        torch.set_num_threads(before)
    assert np.array_equal(nets[0], nets[1])


def test_adams_foreach_step_gives_the_per_tensor_loops_bits(monkeypatch):
    """train_mlp takes Adam's foreach step (faster); cached networks trained with the per-tensor
    loop are reused, which is sound only while both give the same bits: checked here."""
    rng = np.random.default_rng(1)
    X = rng.uniform(-2, 2, size=(20_000, 5))
    Y = np.column_stack([np.tanh(X[:, 0]) * X[:, 1], X[:, 2] ** 2 - X[:, 4]])
    s = TrainingSettings(epochs=2, seed=3)
    nets = []
    adam = torch.optim.Adam
    for foreach in (True, False):
        monkeypatch.setattr(torch.optim, "Adam", lambda params, lr, foreach=None, _f=foreach: adam(params, lr=lr,
                                                                                                   foreach=_f))
        r = train_mlp(X, Y, s)
        nets.append(np.concatenate([np.ravel(getattr(layer, k)) for layer in r.mlp.layers
                                    if layer.kind == "linear" for k in ("weight", "bias")]))
    assert np.array_equal(nets[0], nets[1])


def test_progress_bar_shows_epochs_and_the_loss():
    import io

    from casroa.cli import ProgressBar

    class Tty(io.StringIO):
        def isatty(self):
            return True

    stream = Tty()
    bar = ProgressBar(stream)
    bar.plan(100, "training", unit="epochs")
    bar.advance(100, note="loss 0.012 / val 0.015")
    bar.close()
    text = stream.getvalue()
    assert "100/~100 epochs" in text and "loss 0.012 / val 0.015" in text and "trajectories" not in text
