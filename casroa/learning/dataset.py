"""Training data for the learned disturbance: stable closed-loop trajectories.

Initial states are drawn uniformly in a box of the slice (seeded); the first
``n_trajectories`` that converge under the nominal controller are recorded with
the same RK4 integrator the estimators use, sampled every ``sample_period``
seconds until they enter the converged set.  Features are the paper's
``(bvx, bvy, theta, u1, u2)``; labels are the measured acceleration on
``vx, vy`` (the true plant's) minus the nominal model's, plus optional
Gaussian noise.
"""

from __future__ import annotations

import io
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import casadi as ca
import numpy as np

from casroa.control.controllers import ClosedLoop
from casroa.errors import ModelError
from casroa.atomic import write_atomic
from casroa.roa.geometry import validated_box
from casroa.roa.slice import Slice2D
from casroa.simulate.batch import BatchSimulator
from casroa.simulate.settings import Outcome
from casroa.simulate.trajectory import simulate_trajectory
from casroa.systems.base import ControlSystem
from casroa.systems.learned import BODY_FEATURES, LABEL_ROWS, body_velocity_features

__all__ = ["DatasetSettings", "DisturbanceDataset", "collect_dataset", "load_dataset"]


@dataclass(frozen=True, kw_only=True)
class DatasetSettings:
    n_trajectories: int = 50
    sample_period: float = 0.1
    box: tuple[tuple[float, float], tuple[float, float]] = ((-250.0, 250.0), (-250.0, 250.0))
    label_noise_std: float = 0.0
    seed: int = 0

    def __post_init__(self):
        object.__setattr__(self, "box", validated_box(self.box))
        if not (isinstance(self.n_trajectories, int) and self.n_trajectories >= 1):
            raise ModelError(f"n_trajectories must be an integer >= 1, got {self.n_trajectories!r}")
        if not self.sample_period > 0:
            raise ModelError(f"sample_period must be > 0, got {self.sample_period!r}")
        if not self.label_noise_std >= 0:
            raise ModelError(f"label_noise_std must be >= 0, got {self.label_noise_std!r}")


@dataclass(frozen=True, kw_only=True, eq=False)
class DisturbanceDataset:
    features: np.ndarray
    labels: np.ndarray
    trajectory: np.ndarray
    initial_states: np.ndarray
    feature_names: tuple[str, ...] = BODY_FEATURES
    label_names: tuple[str, ...] = LABEL_ROWS
    provenance: dict = field(default_factory=dict)

    def save(self, path) -> Path:
        buf = io.BytesIO()
        np.savez(buf, features=self.features, labels=self.labels, trajectory=self.trajectory,
                 initial_states=self.initial_states,
                 meta=np.array(json.dumps({"feature_names": list(self.feature_names),
                                           "label_names": list(self.label_names), "provenance": self.provenance})))
        return write_atomic(path, lambda tmp: Path(tmp).write_bytes(buf.getvalue()))


def load_dataset(path) -> DisturbanceDataset:
    with np.load(path, allow_pickle=False) as d:
        meta = json.loads(str(d["meta"]))
        return DisturbanceDataset(features=d["features"], labels=d["labels"], trajectory=d["trajectory"],
                                  initial_states=d["initial_states"], feature_names=tuple(meta["feature_names"]),
                                  label_names=tuple(meta["label_names"]), provenance=meta["provenance"])


def collect_dataset(closed_loop: ClosedLoop, model: ControlSystem, simulator: BatchSimulator, slice_: Slice2D,
                    settings: DatasetSettings, *, problem_name: str = "",
                    progress: Callable[[int], None] | None = None) -> DisturbanceDataset:
    """Record ``settings.n_trajectories`` converging trajectories of ``closed_loop`` (see module doc);
    ``progress(n)`` is told as candidate trajectories finish."""
    s = settings
    plant = closed_loop.system
    rng = np.random.default_rng(s.seed)
    lo, hi = np.array(s.box).T
    starts, drawn = [], 0
    for _ in range(50):
        cand = slice_.lift(rng.uniform(lo, hi, size=(2 * s.n_trajectories, 2)))
        drawn += cand.shape[0]
        ok = simulator.run(cand, progress=progress).outcome == Outcome.CONVERGED
        starts.extend(cand[ok])
        if len(starts) >= s.n_trajectories:
            break
    if len(starts) < s.n_trajectories:
        raise ModelError(f"only {len(starts)} of {drawn} initial states in {s.box} converged; "
                         f"cannot collect {s.n_trajectories} stable trajectories")
    starts = np.array(starts[:s.n_trajectories])
    sim = simulator.settings
    every = max(1, int(round(s.sample_period / sim.dt)))
    feat_fn = ca.Function("features", [model.x, model.u], [body_velocity_features(model)])
    rows = [model.state_index(r) for r in LABEL_ROWS]
    # The same symbols serve both systems (plant = model + term), so one Function gives the label.
    if plant.x is not model.x:
        raise ModelError("the plant must be the model plus additive terms (built with model.add)")
    label_fn = ca.Function("labels", [model.x, model.u], [(plant.rhs - model.rhs)[rows]])
    k_fn = closed_loop.input_function()
    F, L, T = [], [], []
    for i, x0 in enumerate(starts):
        _, X = simulate_trajectory(closed_loop, x0, sim, simulator.target)
        X = X[::every]
        U = np.asarray(k_fn.map(X.shape[0])(X.T))
        F.append(np.asarray(feat_fn.map(X.shape[0])(X.T, U)).T)
        L.append(np.asarray(label_fn.map(X.shape[0])(X.T, U)).T)
        T.append(np.full(X.shape[0], i))
    labels = np.vstack(L)
    if s.label_noise_std > 0:
        labels = labels + rng.normal(scale=s.label_noise_std, size=labels.shape)
    prov = {"problem": problem_name, "settings": asdict(s), "n_trajectories": int(len(starts)),
            "n_candidates_drawn": int(drawn), "n_samples": int(labels.shape[0]), "plant": plant.name,
            "model": model.name, "dt": sim.dt}
    return DisturbanceDataset(features=np.vstack(F), labels=labels, trajectory=np.concatenate(T),
                              initial_states=starts, provenance=prov)
