"""Frozen problem specifications: what a problem file says, parsed and checked."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from casroa.errors import ModelError
from casroa.estimators import ESTIMATORS as _REGISTRY
from casroa.learning.dataset import DatasetSettings
from casroa.interval.certificate import IntervalCertificateSettings
from casroa.sos.lyapunov import LyapunovSettings
from casroa.sos.robust import RobustSosSettings
from casroa.nn.train import TrainingSettings
from casroa.roa.grid import GridSettings
from casroa.roa.rays import RaySettings
from casroa.roa.sampling import SamplingSettings
from casroa.roa.volume import VolumeSettings
from casroa.sos.certify import SosSettings
from casroa.simulate.settings import SimulationSettings
from casroa.simulate.target import TargetSettings

__all__ = ["BenchmarkSpec", "ComponentSpec", "ControllerSpec", "LearningSpec", "PEER_QUANTITIES", "PEER_STEPS", "PeerNumber",
           "ProblemSpec", "SliceSpec", "SosSpec", "ESTIMATORS"]

PEER_QUANTITIES = ("quadratic_level", "certified_fraction", "time_s")
PEER_STEPS = ("ground_truth", "verification", "training")  # what a time_s measures, beside which of ours

ESTIMATORS = tuple(_REGISTRY)  # names, in the order a run does them


def _literal(obj, name: str, choices: tuple[str, ...]) -> None:
    value = getattr(obj, name)
    if value not in choices:
        raise ModelError(f"{name} must be one of {', '.join(repr(c) for c in choices)}, got {value!r}")


@dataclass(frozen=True, kw_only=True)
class ComponentSpec:
    """A model or additive term: a built-in ``name``, or ``factory`` in ``module``
    (a ``.py`` file relative to the problem file, or an importable module), or, for a
    model, ``equations`` in ``states``, ``inputs`` and numeric ``parameters``."""

    name: str | None = None
    module: str | None = None
    factory: str | None = None
    parameters: Mapping[str, Any] = field(default_factory=dict)
    key: str = ""  # the table it came from, for error messages
    # A model written as equations (casroa.systems.equations): xdot_i = equations[i].
    equations: tuple[str, ...] | None = None
    states: tuple[str, ...] = ()
    inputs: tuple[str, ...] = ()
    units: tuple[str, ...] = ()
    title: str = ""  # the system's name when built from equations


@dataclass(frozen=True, kw_only=True)
class ControllerSpec:
    """``kind = "lqr"``: ``u = u_eq - K (x - x_des)`` with K from the CARE on
    ``design_model``'s linearisation at ``(x_des, u_eq)``; ``kind = "none"`` for
    autonomous systems."""

    kind: str = "lqr"
    Q: tuple[float, ...] | None = None
    R: tuple[float, ...] | None = None
    x_des: tuple[float, ...] | None = None
    u_eq: tuple[float, ...] | None = None  # None: trim
    trim_rows: tuple[str, ...] | None = None
    trim_guess: tuple[float, ...] | None = None
    design_model: str = "nominal"  # "nominal" (without the disturbance) or "plant"
    u_min: tuple[float, ...] | None = None
    u_max: tuple[float, ...] | None = None

    def __post_init__(self):
        _literal(self, "kind", ("lqr", "none"))
        _literal(self, "design_model", ("nominal", "plant"))


@dataclass(frozen=True, kw_only=True)
class LearningSpec:
    """Data from the nominal closed loop, a network trained on it, and the learned model."""

    data: DatasetSettings
    training: TrainingSettings


@dataclass(frozen=True, kw_only=True)
class SosSpec:
    """The SOS estimator: ``model = "plant"`` certifies the variant's own closed loop;
    ``"nominal"`` closes the variant's controller around the model without the
    disturbance (the paper's Lyapunov row).  ``controllers``: the variants to certify
    (empty: all)."""

    settings: SosSettings = field(default_factory=SosSettings)
    model: str = "plant"
    controllers: tuple[str, ...] = ()

    def __post_init__(self):
        _literal(self, "model", ("plant", "nominal"))


ROBUST_MODELS = ("plant", "learned", "nominal")


@dataclass(frozen=True, kw_only=True)
class RobustSpec:
    """The robust SOS estimator, one certificate per model in ``models``: ``"plant"`` certifies the
    variant's own closed loop (result ``robust``); ``"learned"`` closes its controller around the
    learned model (nominal model + network, the model the learned designs rest on; result
    ``robust_learned``); ``"nominal"`` around the model without the disturbance
    (``robust_nominal``).  ``controllers``: the variants to certify (empty: all)."""

    settings: RobustSosSettings = field(default_factory=RobustSosSettings)
    models: tuple[str, ...] = ("plant",)
    controllers: tuple[str, ...] = ()

    def __post_init__(self):
        bad = [m for m in self.models if m not in ROBUST_MODELS]
        if bad or not self.models:
            raise ModelError(f"models must be a non-empty list drawn from {list(ROBUST_MODELS)}, got {list(self.models)}")


@dataclass(frozen=True, kw_only=True)
class PeerNumber:
    """A published number of another tool on this benchmark, with where it comes from.

    ``quantity``: ``"quadratic_level"`` (the level certified for the quadratic ``V``),
    ``"certified_fraction"`` (of the simulated ROA, for the certificate ``V``: "quadratic",
    "neural", "SOS, degree 6", ...), or ``"time_s"`` of a ``step`` (``ground_truth``: the
    simulated ROA; ``verification``: proving the certificate; ``training``: finding a neural
    ``V``), described in ``what``."""

    tool: str
    quantity: str
    value: float
    V: str = ""
    step: str = ""
    what: str = ""
    source: str = ""

    def __post_init__(self):
        _literal(self, "quantity", PEER_QUANTITIES)
        if self.quantity == "time_s":
            _literal(self, "step", PEER_STEPS)


@dataclass(frozen=True, kw_only=True)
class BenchmarkSpec:
    """What ``casroa bench`` shows beside our numbers: the system's name and the peers' numbers."""

    system: str
    peers: tuple[PeerNumber, ...] = ()


@dataclass(frozen=True, kw_only=True)
class SliceSpec:
    """One more slice a run measures (``[[slice.also]]``): its two states and the simulation
    estimators' settings there (the file's, with what the entry overrides: an angle plane needs
    radii in rad, not m)."""

    states: tuple[str, str]
    rays: RaySettings
    sampling: SamplingSettings
    grid: GridSettings

    @property
    def label(self) -> str:
        return "-".join(self.states)


@dataclass(frozen=True, kw_only=True)
class ProblemSpec:
    path: Path
    name: str
    description: str
    seed: int
    model: ComponentSpec
    disturbance: ComponentSpec | None
    controller: ControllerSpec
    simulation: SimulationSettings
    target: TargetSettings
    slice_states: tuple[str, str]
    estimators: tuple[str, ...]
    rays: RaySettings
    sampling: SamplingSettings
    n_sampling_seeds: int
    grid: GridSettings
    plot_trajectories: int
    sos: SosSpec = field(default_factory=SosSpec)
    paper_table: bool = False  # append the paper's Table I beside ours to table.md
    learning: LearningSpec | None = None
    # Controller designs to compare, by recipe name (built-in or from custom_recipes).
    controllers: tuple[str, ...] = ("main",)
    custom_recipes: Mapping[str, ComponentSpec] = field(default_factory=dict)
    interval: IntervalCertificateSettings = field(default_factory=IntervalCertificateSettings)
    robust: RobustSpec = field(default_factory=RobustSpec)
    lyapunov: LyapunovSettings = field(default_factory=LyapunovSettings)
    volume: VolumeSettings = field(default_factory=VolumeSettings)
    # [certificate] P: the V of the sos and interval certificates (None: the LQR's S, else -I's P).
    certificate_P: tuple[tuple[float, ...], ...] | None = None
    benchmark: BenchmarkSpec | None = None
    # [[slice.also]]: the simulation estimators run again on each (certificates are measured on all).
    more_slices: tuple[SliceSpec, ...] = ()
