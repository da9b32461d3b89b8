"""The learned-disturbance chain: data -> training -> CasADi embedding -> learned model.

Training is cached under ``cache_dir/<hash>/`` where the hash covers everything
that determines the network (plant, controller, simulation, data and training
settings, torch version); a rerun that only changes the ROA part reuses it.
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from casroa._version import __version__
from casroa.atomic import UNREADABLE, write_text_atomic
from casroa.errors import CasroaError
from casroa.jsonable import dumps, jsonable, loads
from casroa.learning.dataset import DisturbanceDataset, collect_dataset, load_dataset
from casroa.nn.io import load_mlp, save_mlp
from casroa.nn.mlp import MLP
from casroa.nn.train import train_mlp
from casroa.systems.base import ControlSystem
from casroa.systems.learned import LearnedDisturbance

__all__ = ["LearnedDisturbanceModel", "learn_disturbance", "training_key"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True, eq=False)
class LearnedDisturbanceModel:
    """The learned model ``f + pi_hat``, its network, and how it was obtained."""

    model: ControlSystem
    mlp: MLP
    dataset: DisturbanceDataset
    training: dict  # TrainingResult.summary() plus per-epoch losses
    key: str
    cached: bool
    cache_path: Path | None

    def summary(self) -> dict:
        t = {k: v for k, v in self.training.items() if k not in ("train_loss", "val_loss")}
        lv = np.var(self.dataset.labels, axis=0)
        return {"cache_key": self.key, "reused_from_cache": self.cached, "dataset": self.dataset.provenance,
                "label_variance_all": lv.tolist(), "training": t, "architecture": self.mlp.architecture()}


def _function_hash(f) -> str:
    # CasADi's serialization holds every constant to the bit (its printed form rounds to 6 digits).
    return hashlib.sha256(f.serialize().encode()).hexdigest()


def training_key(spec, model: ControlSystem, base_variant) -> str:
    """Hash of everything that determines the dataset and the trained network: the data-collecting
    closed loop and the nominal model (the labels' reference) as serialized CasADi Functions, the
    converged set where the trajectories end, and every setting."""
    import torch

    payload = {
        "closed_loop": _function_hash(base_variant.closed_loop.function()),
        "model": _function_hash(model.function()),
        "plant": base_variant.closed_loop.system.name,
        "plant_parameters": dict(base_variant.closed_loop.system.parameters),
        "controller": base_variant.closed_loop.controller.describe(),
        "simulation": asdict(spec.simulation),
        # The trajectories end where they enter the converged set, so the data depend on all of it.
        "target": {"level": base_variant.converged_set.level, "P": base_variant.converged_set.V.P,
                   "centre": base_variant.converged_set.V.centre},
        "slice": list(spec.slice_states),
        "data": asdict(spec.learning.data),
        "training": asdict(spec.learning.training),
        "torch": torch.__version__,
        "torch_threads": 1,  # the network's bits depend on it (casroa.nn.train); networks cached before it was pinned are not reused
        "casroa": __version__,
    }
    text = json.dumps(jsonable(payload), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def learn_disturbance(spec, model: ControlSystem, base_variant, *, cache_dir: Path | None = None,
                      retrain: bool = False, jobs: int = 1, progress: Callable | None = None) -> LearnedDisturbanceModel:
    """Collect data under ``base_variant``'s controller, train (or reuse) the network, build ``f + pi_hat``."""
    key = training_key(spec, model, base_variant)
    folder = None if cache_dir is None else Path(cache_dir) / key
    cached = folder is not None and not retrain and (folder / "training.json").is_file()
    if cached:
        try:
            mlp = load_mlp(folder / "network")
            dataset = load_dataset(folder / "dataset.npz")
            training = loads((folder / "training.json").read_text())
            log.info("reusing the trained network from %s", folder)
        except (CasroaError, *UNREADABLE) as exc:  # a truncated cache entry is rebuilt, not fatal
            log.warning("discarding the cached network in %s, which cannot be read (%s); training again", folder, exc)
            for f in ("training.json", "network.json", "network.npz", "dataset.npz"):
                (folder / f).unlink(missing_ok=True)
            cached = False
    if not cached:
        dataset = None
        if folder is not None and not retrain and (folder / "dataset.npz").is_file():
            try:
                dataset = load_dataset(folder / "dataset.npz")  # an earlier run was stopped while training
            except UNREADABLE as exc:
                log.warning("discarding the cached dataset %s, which cannot be read (%s)", folder / "dataset.npz", exc)
        if dataset is None:
            sim = base_variant.simulator(spec.simulation, jobs=jobs)
            data_bar = None
            if progress is not None:
                data_bar = progress("data")
                data_bar.plan(None, "data")  # candidates are drawn until enough converge: no total
            dataset = collect_dataset(base_variant.closed_loop, model, sim, base_variant.slice, spec.learning.data,
                                      problem_name=spec.name, progress=None if data_bar is None else data_bar.advance)
            if folder is not None:
                dataset.save(folder / "dataset.npz")
        log.info("dataset: %d samples from %d trajectories", dataset.labels.shape[0],
                 dataset.provenance["n_trajectories"])
        hook = None
        if progress is not None:
            bar = progress("training")
            bar.plan(spec.learning.training.epochs, "training", unit="epochs")
            hook = lambda epoch, tl, vl: bar.advance(1, note=f"loss {tl:.3g} / val {vl:.3g}")  # noqa: E731
        result = train_mlp(dataset.features, dataset.labels, spec.learning.training, input_names=dataset.feature_names,
                           output_names=dataset.label_names, progress=hook)
        mlp = result.mlp
        training = jsonable({**result.summary(), "train_loss": result.train_loss, "val_loss": result.val_loss})
        if folder is not None:
            save_mlp(mlp, folder / "network")
            write_text_atomic(folder / "training.json", dumps(training, indent=2) + "\n")
    learned = model.add(LearnedDisturbance(mlp=mlp))
    return LearnedDisturbanceModel(model=learned, mlp=mlp, dataset=dataset, training=training, key=key,
                                   cached=cached, cache_path=folder)
