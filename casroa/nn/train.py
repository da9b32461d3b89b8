"""Training an MLP regressor with PyTorch (CPU, float64, deterministic under a seed)."""

from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np

from casroa.errors import InvalidSetting, ModelError
from casroa.interrupts import check as check_interrupt
from casroa.nn.mlp import ACTIVATIONS, MLP
from casroa.nn.torch_bridge import mlp_from_torch

__all__ = ["TrainingSettings", "TrainingResult", "train_mlp"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class TrainingSettings:
    """Paper: 5 -> 30 -> 15 -> 2 tanh, 80/20 split, 100 epochs.

    ``split = "fixed"`` draws the validation set once (seeded);
    ``"per_epoch"`` re-draws it every epoch, as the paper describes (the
    normalisation is then fitted on all samples, since no sample stays unseen).

    Parameters
    ----------
    hidden : list
        Widths of the hidden layers (the paper's ``[30, 15]``).
    activation : str
        Of the hidden layers (``tanh``, the paper's).
    epochs : int
        Passes over the training set.
    batch_size : int
        Samples per gradient step.
    learning_rate : float
        Adam's step size.
    validation_fraction : float
        Share of the samples held out for validation (the paper's 0.2).
    split : {"fixed", "per_epoch"}
        The validation set drawn once (seeded), or re-drawn every epoch as the paper describes.
    seed : int
        Of the initial weights, the split and the batches (the problem file's own seed: ``--seed``
        does not retrain).
    """

    hidden: tuple[int, ...] = (30, 15)
    activation: str = "tanh"
    epochs: int = 100
    batch_size: int = 128
    learning_rate: float = 1e-3
    validation_fraction: float = 0.2
    split: str = "fixed"
    seed: int = 0

    def __post_init__(self):
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        if not self.hidden or min(self.hidden) < 1:
            raise InvalidSetting("hidden", "a non-empty list of positive widths", self.hidden)
        if self.activation not in ACTIVATIONS:
            raise InvalidSetting("activation", f"one of {list(ACTIVATIONS)}", self.activation)
        if not (isinstance(self.epochs, int) and self.epochs >= 1):
            raise InvalidSetting("epochs", "an integer >= 1", self.epochs)
        if not (isinstance(self.batch_size, int) and self.batch_size >= 1):
            raise InvalidSetting("batch_size", "an integer >= 1", self.batch_size)
        if not self.learning_rate > 0:
            raise InvalidSetting("learning_rate", "> 0", self.learning_rate)
        if not 0 < self.validation_fraction < 1:
            raise InvalidSetting("validation_fraction", "in (0, 1)", self.validation_fraction)
        if self.split not in ("fixed", "per_epoch"):
            raise InvalidSetting("split", "'fixed' or 'per_epoch'", self.split)


@dataclass(frozen=True, kw_only=True, eq=False)
class TrainingResult:
    """The trained network, per-epoch losses (MSE of normalised outputs) and the
    validation MSE in the labels' own units, beside the labels' variance."""

    mlp: MLP
    train_loss: np.ndarray
    val_loss: np.ndarray
    val_mse: np.ndarray
    label_variance: np.ndarray
    n_train: int
    n_val: int
    wall_time: float
    settings: TrainingSettings

    def summary(self) -> dict:
        return {
            "final_train_loss_normalised": float(self.train_loss[-1]),
            "final_val_loss_normalised": float(self.val_loss[-1]),
            "val_mse": self.val_mse.tolist(),
            "label_variance": self.label_variance.tolist(),
            "val_mse_over_variance": (self.val_mse / np.maximum(self.label_variance, 1e-300)).tolist(),
            "n_train": self.n_train,
            "n_val": self.n_val,
            "wall_time_s": self.wall_time,
            "settings": asdict(self.settings),
        }


def _std(a: np.ndarray) -> np.ndarray:
    s = a.std(axis=0)
    # A constant column (e.g. a label that is exactly zero) is left unscaled.
    return np.where(s > 1e-12 * np.maximum(np.abs(a).max(axis=0), 1.0), s, 1.0)


def train_mlp(X, Y, settings: TrainingSettings = TrainingSettings(), *, input_names=(), output_names=(),
              progress: Callable[[int, float, float], None] | None = None) -> TrainingResult:
    """Fit ``Y ~ mlp(X)`` by Adam on minibatches of the normalised data, on one torch thread (set for
    the call and restored after).  One, whatever the machine or ``--jobs``: the network's bits depend
    on torch's thread count (1 and 2 threads differ after one epoch of 20,000 samples, measured),
    and the 30- and 15-unit layers train no faster on two (the paper's network: 24.6 s on one
    thread, 25.5 s on two)."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _train(torch, X, Y, settings, input_names, output_names, progress)
    finally:
        torch.set_num_threads(previous)


def _train(torch, X, Y, settings, input_names, output_names, progress) -> TrainingResult:

    t0 = time.perf_counter()
    X = np.asarray(X, dtype=float)
    Y = np.asarray(Y, dtype=float)
    if X.ndim != 2 or Y.ndim != 2 or X.shape[0] != Y.shape[0]:
        raise ModelError(f"training data: expected X (N, n_in) and Y (N, n_out), got {X.shape} and {Y.shape}")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Y))):
        raise ModelError("training data contain non-finite values")
    s = settings
    n = X.shape[0]
    n_val = max(1, int(round(s.validation_fraction * n)))
    if n - n_val < 1:
        raise ModelError(f"need at least 2 samples to train, got {n}")
    rng = np.random.default_rng(s.seed)
    perm = rng.permutation(n)
    val_idx, train_idx = perm[:n_val], perm[n_val:]
    fit = train_idx if s.split == "fixed" else np.arange(n)
    in_mean, in_std = X[fit].mean(axis=0), _std(X[fit])
    out_mean, out_std = Y[fit].mean(axis=0), _std(Y[fit])
    Xn = torch.from_numpy((X - in_mean) / in_std)
    Yn = torch.from_numpy((Y - out_mean) / out_std)

    gen = torch.Generator().manual_seed(s.seed)
    act = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU, "sigmoid": torch.nn.Sigmoid,
           "softplus": torch.nn.Softplus}[s.activation]
    widths = (X.shape[1], *s.hidden, Y.shape[1])
    mods = []
    for i, (a, b) in enumerate(zip(widths[:-1], widths[1:])):
        lin = torch.nn.Linear(a, b, dtype=torch.float64)
        bound = 1 / math.sqrt(a)  # torch's default init, drawn from our generator
        with torch.no_grad():
            lin.weight.uniform_(-bound, bound, generator=gen)
            lin.bias.uniform_(-bound, bound, generator=gen)
        if i == len(widths) - 2:
            # The output layer starts at zero: the untrained network predicts the label mean,
            # and a label that is identically zero (nothing to learn) stays exactly zero.
            with torch.no_grad():
                lin.weight.zero_()
                lin.bias.zero_()
        mods.append(lin)
        if i < len(widths) - 2:
            mods.append(act())
    net = torch.nn.Sequential(*mods)
    # foreach: one call per step for all six tensors (measured: the same bits as the per-tensor
    # loop over 100 epochs of the paper's data, 9 % faster)
    opt = torch.optim.Adam(net.parameters(), lr=s.learning_rate, foreach=True)
    loss_fn = torch.nn.MSELoss()
    train_loss, val_loss = np.zeros(s.epochs), np.zeros(s.epochs)
    for epoch in range(s.epochs):
        check_interrupt()
        if s.split == "per_epoch":
            perm = rng.permutation(n)
            val_idx, train_idx = perm[:n_val], perm[n_val:]
        order = torch.from_numpy(train_idx[rng.permutation(train_idx.size)])
        net.train()
        total = 0.0
        for start in range(0, order.numel(), s.batch_size):
            batch = order[start:start + s.batch_size]
            opt.zero_grad()
            loss = loss_fn(net(Xn[batch]), Yn[batch])
            loss.backward()
            opt.step()
            total += float(loss.detach()) * batch.numel()
        train_loss[epoch] = total / order.numel()
        with torch.no_grad():
            val_loss[epoch] = float(loss_fn(net(Xn[val_idx]), Yn[val_idx]))
        if progress is not None:
            progress(epoch + 1, train_loss[epoch], val_loss[epoch])
        log.debug("epoch %d: train %.3g, val %.3g", epoch + 1, train_loss[epoch], val_loss[epoch])
    mlp = mlp_from_torch(net, in_mean=in_mean, in_std=in_std, out_mean=out_mean, out_std=out_std,
                         input_names=input_names, output_names=output_names,
                         meta={"training": asdict(s), "n_samples": n})
    err = mlp.forward(X[val_idx]) - Y[val_idx]
    return TrainingResult(mlp=mlp, train_loss=train_loss, val_loss=val_loss, val_mse=(err**2).mean(axis=0),
                          label_variance=Y[val_idx].var(axis=0), n_train=int(train_idx.size), n_val=int(n_val),
                          wall_time=time.perf_counter() - t0, settings=s)
