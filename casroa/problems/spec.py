"""Frozen problem specifications: what a problem file says, parsed and checked."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from casroa.certificates.converged_set import ConvergedSetSettings
from casroa.errors import InvalidSetting
from casroa.learning.dataset import DatasetSettings
from casroa.nn.train import TrainingSettings
from casroa.simulate.settings import SimulationSettings

__all__ = ["BenchmarkSpec", "ComponentSpec", "ControllerSpec", "LearningSpec", "PEER_QUANTITIES", "PEER_STEPS",
           "PeerNumber", "PlotTable", "ProblemSpec", "ProblemTable", "SliceSpec"]

PEER_QUANTITIES = ("quadratic_level", "certified_fraction", "certified_box_fraction", "time_s")
PEER_STEPS = ("ground_truth", "verification", "training")  # what a time_s measures, beside which of ours


def _literal(obj, name: str, choices: tuple[str, ...]) -> None:
    value = getattr(obj, name)
    if value not in choices:
        raise InvalidSetting(name, f"one of {', '.join(repr(c) for c in choices)}", value)


def is_folder_name(name: str) -> bool:
    """True for a name that can only ever be one folder inside ``results/`` (no separator, no
    ``..``, not hidden, not empty)."""
    return isinstance(name, str) and re.fullmatch(r"[^\W][\w.-]*", name) is not None and len(name) <= 200


@dataclass(frozen=True, kw_only=True)
class ProblemTable:
    """The ``[problem]`` table.

    Parameters
    ----------
    name : str
        The problem's name; its results go to ``results/<name>/`` (default: the file's name without
        ``.toml``). A folder name, not a path: letters, digits, ``_``, ``-`` and ``.``, not starting
        with ``.`` (so no run writes outside ``results/`` or into it).
    description : str
        One line, shown by ``casroa list`` and at the top of ``table.md``.
    seed : int
        Base seed of every random draw (sampling, the certificates' sampled checks, the volume samples,
        training); ``--seed`` overrides it for the estimators, not for training.
    paper_table : bool
        Append the paper's Table I beside casroa's numbers to ``table.md``.
    """

    name: str | None = None
    description: str = ""
    seed: int = 0
    paper_table: bool = False

    def __post_init__(self):
        if self.name is not None and not is_folder_name(self.name):
            raise InvalidSetting("name", "a folder name (letters, digits, '_', '-', '.'; not starting with '.')",
                                 self.name)
        if self.seed < 0:
            raise InvalidSetting("seed", "an integer >= 0 (numpy's generators take no negative seed)", self.seed)


@dataclass(frozen=True, kw_only=True)
class PlotTable:
    """The ``[plot]`` table.

    Parameters
    ----------
    trajectories : int
        Trajectories drawn on ``roa.png`` from converged initial states (0: none).
    """

    trajectories: int = 6

    def __post_init__(self):
        if self.trajectories < 0:
            raise InvalidSetting("trajectories", "an integer >= 0", self.trajectories)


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
    """The ``[controller]`` table: ``kind = "lqr"``: ``u = u_eq - K (x - x_des)`` with K from the
    CARE on ``design_model``'s linearisation at ``(x_des, u_eq)``; ``kind = "none"`` for autonomous
    systems.

    Parameters
    ----------
    kind : {"lqr", "none"}
        An LQR, or no input (a system without inputs).
    Q : list
        The diagonal of the state weight (every entry >= 0), one per state.
    R : list
        The diagonal of the input weight (every entry > 0), one per input.
    x_des : list
        The set point, one per state (default: the origin); x* is the closed loop's equilibrium nearest it.
    u_eq : list or "trim"
        The input at the set point, or ``"trim"`` (the default): solved from ``trim_rows``.
    trim_rows : list
        State names whose rows of ``f(x_des, u) = 0`` fix the trim input (one per input).
    trim_guess : list
        Newton's initial guess of the trim input.
    design_model : {"nominal", "plant"}
        The model linearised for K: without the disturbance (the paper's), or the plant itself.
    u_min, u_max : list
        Saturation of each input (optional).
    """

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
class PeerNumber:
    """A published number of another tool on this benchmark, with where it comes from.

    ``quantity``: ``"quadratic_level"`` (the level certified for the quadratic ``V``),
    ``"certified_fraction"`` (of the simulated ROA, for the certificate ``V``: "quadratic",
    "neural", "SOS, degree 6", ...), ``"certified_box_fraction"`` (of the volume of the
    benchmark's box, the volume estimator's domain: what the 6-state quadrotor papers report),
    or ``"time_s"`` of a ``step`` (``ground_truth``: the
    simulated ROA; ``verification``: proving the certificate; ``training``: finding a neural
    ``V``), described in ``what``.

    Parameters
    ----------
    tool : str
        The peer tool (``Drake 1.51``, ``LyZNet``, ...).
    quantity : {"quadratic_level", "certified_fraction", "certified_box_fraction", "time_s"}
        What the number is.
    value : float
        The number (a fraction in [0, 1], or seconds).
    V : str
        The peer's certificate for a certified fraction: ``quadratic``, ``neural``, ``SOS, degree 6``, ...
    step : {"ground_truth", "verification", "training"}
        What a ``time_s`` measures, shown beside the matching time of ours.
    what : str
        The number in words.
    source : str
        Where it is published (or, for a number computed from a peer's released model, how).
    above_limit : bool
        The peer's level is above the system's true limit (a sublevel set that reaches an
        orbit, a second equilibrium or an escaping trajectory), so it is not a certificate:
        the report says so instead of comparing it as one.
    """

    tool: str
    quantity: str
    value: float
    V: str = ""
    step: str = ""
    what: str = ""
    source: str = ""
    above_limit: bool = False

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
    """One more slice a run measures (``[[slice.also]]``): its two states and the settings of the
    estimators that run on every slice there (the file's, with what the entry overrides: an angle
    plane needs radii in rad, not m)."""

    states: tuple[str, str]
    settings: Mapping[str, Any]

    @property
    def label(self) -> str:
        return "-".join(self.states)


@dataclass(frozen=True, kw_only=True)
class ProblemSpec:
    """What a problem file says, parsed and checked.  ``estimators``: the estimators to run, in run
    order; ``estimator_settings``: every estimator's settings by name (the file's tables, else the
    defaults), so ``--estimators`` can run any of them."""

    path: Path
    name: str
    description: str
    seed: int
    model: ComponentSpec
    disturbance: ComponentSpec | None
    controller: ControllerSpec
    simulation: SimulationSettings
    target: ConvergedSetSettings
    slice_states: tuple[str, str]
    estimators: tuple[str, ...]
    estimator_settings: Mapping[str, Any]
    plot_trajectories: int
    paper_table: bool = False  # append the paper's Table I beside ours to table.md
    learning: LearningSpec | None = None
    # Controller designs to compare, by recipe name (built-in or from custom_recipes).
    controllers: tuple[str, ...] = ("main",)
    custom_recipes: Mapping[str, ComponentSpec] = field(default_factory=dict)
    # [certificate] P: the V of the sos and interval certificates (None: the LQR's S, else -I's P).
    certificate_P: tuple[tuple[float, ...], ...] | None = None
    benchmark: BenchmarkSpec | None = None
    # [[slice.also]]: the simulation estimators run again on each (certificates are measured on all).
    more_slices: tuple[SliceSpec, ...] = ()
