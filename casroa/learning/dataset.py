"""Training data for the learned disturbance: stable closed-loop trajectories.

Initial states are drawn uniformly in a box of the slice (seeded); the first
``n_trajectories`` that converge under the nominal controller are recorded with
the same RK4 integrator the estimators use, sampled every ``sample_period``
seconds until they enter the converged set.  Features are the paper's
(:func:`casroa.systems.learned.feature_map`: ``(bvx, bvy, theta, u1, u2)`` in the
plane); labels are the measured acceleration on the velocity rows (the true
plant's) minus the nominal model's, plus optional Gaussian noise.

``input_dither_std``: a probing signal (system identification's persistent
excitation).  Under the controller alone the thrusts are a function of the
state, so the data cannot tell which rotor's thrust the disturbance follows,
and the network's Jacobians (the re-designed controller's model) are guesses.
With it, each rotor's thrust gets an independent Gaussian offset (N), held over
each sample period, for as many samples as the undithered trajectory has;
features and labels use the thrust applied.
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
from casroa.errors import InvalidSetting, ModelError
from casroa.atomic import write_atomic
from casroa.roa.geometry import validated_box
from casroa.roa.slice import Slice2D
from casroa.simulate.batch import BatchSimulator
from casroa.simulate.settings import Outcome
from casroa.simulate.trajectory import simulate_trajectory
from casroa.systems.base import ControlSystem
from casroa.systems.learned import BODY_FEATURES, LABEL_ROWS, feature_map

__all__ = ["DatasetSettings", "DisturbanceDataset", "collect_dataset", "load_dataset"]


@dataclass(frozen=True, kw_only=True)
class DatasetSettings:
    """The ``[learning.data]`` table: stable closed-loop trajectories of the disturbed plant under
    the nominal controller (see the module docstring).

    Parameters
    ----------
    n_trajectories : int
        Converging trajectories recorded (the paper's 50).
    sample_period : float
        Time between two recorded samples of a trajectory (s).
    box : list
        ``[[low, high], [low, high]]``: initial states drawn in the slice plane through x*.
    label_noise_std : float
        Standard deviation of noise added to the labels (a measured acceleration is noisy).
    seed : int
        Of the draws (the problem file's own seed).
    domain : list
        Initial states drawn in this box of the whole state space (one ``[low, high]`` per state)
        instead of ``box``: what a model with more states than the slice shows needs (yaw, climb).
    input_dither_std : float
        Standard deviation of a probing thrust dither added to the recorded inputs (closed-loop
        data alone make each input a function of the state).
    """

    n_trajectories: int = 50
    sample_period: float = 0.1
    box: tuple[tuple[float, float], tuple[float, float]] = ((-250.0, 250.0), (-250.0, 250.0))
    label_noise_std: float = 0.0
    seed: int = 0
    domain: tuple[tuple[float, float], ...] | None = None
    input_dither_std: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "box", validated_box(self.box))
        if self.domain is not None:
            dom = tuple(tuple(float(v) for v in b) for b in self.domain)
            if not dom or any(len(b) != 2 or not b[0] < b[1] for b in dom):
                raise InvalidSetting("domain", "one [low, high] with low < high per state", self.domain)
            object.__setattr__(self, "domain", dom)
        if not (isinstance(self.n_trajectories, int) and self.n_trajectories >= 1):
            raise InvalidSetting("n_trajectories", "an integer >= 1", self.n_trajectories)
        if not self.sample_period > 0:
            raise InvalidSetting("sample_period", "> 0", self.sample_period)
        if not self.input_dither_std >= 0:
            raise InvalidSetting("input_dither_std", ">= 0", self.input_dither_std)
        if not self.label_noise_std >= 0:
            raise InvalidSetting("label_noise_std", ">= 0", self.label_noise_std)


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
    if s.domain is not None and len(s.domain) != plant.nx:
        raise ModelError(f"domain needs one [low, high] per state {list(plant.state_names)}, got {len(s.domain)}")
    lo, hi = np.array(s.box if s.domain is None else s.domain).T
    starts, drawn = [], 0
    for _ in range(50):
        cand = rng.uniform(lo, hi, size=(2 * s.n_trajectories, lo.size))
        cand = cand if s.domain is not None else slice_.lift(cand)
        drawn += cand.shape[0]
        ok = simulator.run(cand, progress=progress).outcome == Outcome.CONVERGED
        starts.extend(cand[ok])
        if len(starts) >= s.n_trajectories:
            break
    if len(starts) < s.n_trajectories:
        where = s.box if s.domain is None else "the domain"
        raise ModelError(f"only {len(starts)} of {drawn} initial states in {where} converged; "
                         f"cannot collect {s.n_trajectories} stable trajectories")
    starts = np.array(starts[:s.n_trajectories])
    sim = simulator.settings
    every = max(1, int(round(s.sample_period / sim.dt)))
    fmap = feature_map(model)
    feat_fn = ca.Function("features", [model.x, model.u], [fmap.build(model)])
    rows = [model.state_index(r) for r in fmap.label_rows]
    # The same symbols serve both systems (plant = model + term), so one Function gives the label.
    if plant.x is not model.x:
        raise ModelError("the plant must be the model plus additive terms (built with model.add)")
    label_fn = ca.Function("labels", [model.x, model.u], [(plant.rhs - model.rhs)[rows]])
    k_fn = closed_loop.input_function()
    period = _dithered_period(closed_loop, sim.dt, every) if s.input_dither_std > 0 else None
    F, L, T, cut = [], [], [], 0
    for i, x0 in enumerate(starts):
        _, X = simulate_trajectory(closed_loop, x0, sim, simulator.stopping)
        X = X[::every]
        if period is None:
            U = np.asarray(k_fn.map(X.shape[0])(X.T))
        else:
            wanted = X.shape[0]
            X, U = _dithered_run(period, k_fn, x0, wanted, s.input_dither_std, sim.divergence_bound, rng)
            cut += int(X.shape[0] < wanted)
        F.append(np.asarray(feat_fn.map(X.shape[0])(X.T, U)).T)
        L.append(np.asarray(label_fn.map(X.shape[0])(X.T, U)).T)
        T.append(np.full(X.shape[0], i))
    labels = np.vstack(L)
    if s.label_noise_std > 0:
        labels = labels + rng.normal(scale=s.label_noise_std, size=labels.shape)
    prov = {"problem": problem_name, "settings": asdict(s), "n_trajectories": int(len(starts)),
            "n_candidates_drawn": int(drawn), "n_samples": int(labels.shape[0]), "plant": plant.name,
            "model": model.name, "dt": sim.dt}
    if period is not None:
        prov["dithered_trajectories_left_the_bound"] = int(cut)
    return DisturbanceDataset(features=np.vstack(F), labels=labels, trajectory=np.concatenate(T),
                              initial_states=starts, feature_names=fmap.names, label_names=fmap.label_rows,
                              provenance=prov)


def _dithered_period(closed_loop: ClosedLoop, dt: float, every: int) -> ca.Function:
    """``x(t + every dt)`` from ``x(t)`` under ``u = k(x) + d``, ``d`` held: ``every`` RK4 steps."""
    from casroa.simulate.rk4 import rk4_step

    plant = closed_loop.system
    f, k = plant.function(), closed_loop.input_function()
    x, d = ca.SX.sym("x", plant.nx), ca.SX.sym("d", plant.nu)
    z = x
    for _ in range(every):
        z = rk4_step(lambda y: f(y, k(y) + d), z, dt)
    return ca.Function("dithered_period", [x, d], [z])


def _dithered_run(period: ca.Function, k_fn: ca.Function, x0, n: int, std: float, bound: float, rng):
    """``n`` samples of one dithered trajectory (fewer if it leaves ``|x| <= bound``): states and
    the thrusts applied over the period that starts at each."""
    X, U = [np.asarray(x0, dtype=float)], []
    for j in range(n):
        d = rng.normal(scale=std, size=k_fn.size1_out(0))
        U.append(np.asarray(k_fn(X[-1])).ravel() + d)
        if j + 1 < n:
            nxt = np.asarray(period(X[-1], d)).ravel()
            if not (np.isfinite(nxt).all() and np.abs(nxt).max() <= bound):
                break
            X.append(nxt)
    return np.array(X), np.array(U[:len(X)]).T  # U as the controller map gives it: (nu, n)
