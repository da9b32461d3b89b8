"""What an estimator is to casroa: one :class:`Estimator` entry holds its settings class, how its
problem-file table is read and checked, how it runs, and how its row of a table is written.

A run calls ``estimator.run(context)`` with an :class:`EstimationContext`; it returns one result
(a simulation estimate with ``name``, ``area``, ``counts``, ``wall_time`` and ``summary()``, or a
:class:`~casroa.certificates.Certificate`) or a list of them (one per model certified).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

from casroa.certificates.certificate import Certificate, Certifies
from casroa.certificates.translate import move_certificate
from casroa.errors import ProblemFileError
from casroa.progress import ProgressHook

__all__ = ["EstimationContext", "Estimator", "FigureStyle", "check_controllers", "for_variant", "no_notes"]


@dataclass(frozen=True, kw_only=True, eq=False)
class EstimationContext:
    """Everything one estimator needs for one controller variant of a problem.

    ``certificates``: the certified sets found before it for this variant (the converged set
    first); ``stopping_simulator(sets)``: a simulator of the variant's closed loop that stops a
    trajectory in the first of ``sets`` (the converged set) or any other; ``checkpoint``: where a
    resumable estimator saves finished work (None: it keeps none); ``translation``: where the
    variant's closed loop is an exact translate of an earlier variant's
    (:mod:`casroa.certificates.translate`), and ``source_certificates`` that variant's certificates
    by name, which :meth:`moved` reuses."""

    problem: Any
    variant: Any
    settings: Any
    simulator: Any
    progress: ProgressHook | None = None
    certificates: tuple[Certificate, ...] = ()
    stopping_simulator: Callable | None = None
    checkpoint: Any = None
    translation: Any = None
    source_certificates: Mapping[str, Certificate] = field(default_factory=dict)

    def moved(self, name: str, *, n_check_points: int, seed: int) -> Certificate | None:
        """The earlier variant's certificate ``name`` of its plant loop, moved onto this variant's
        (the same proof), or None where there is none to move: then it is proven here."""
        source = self.source_certificates.get(name)
        if self.translation is None or source is None or source.certifies is not Certifies.PLANT or source.V is None:
            return None
        moved = move_certificate(source, self.translation, self.variant.closed_loop, self.variant.equilibrium.x_star,
                                 n_check_points=n_check_points, seed=seed)
        # A set lost in the move (this x* far from where the proof lands) is proven here instead.
        return None if source.certified and not moved.certified else moved


@dataclass(frozen=True, kw_only=True)
class FigureStyle:
    """How a certificate estimator's sets are drawn on ``roa.png``: ``title`` names the set in the
    legend; a set too small to see on the slice's panel is drawn on the panel below it, at the
    certificates' own scale (:mod:`casroa.plots.certificate_zoom`), ``short`` naming it there."""

    title: str
    colour: str
    linestyle: str
    width: float
    zorder: float
    alpha: float = 1.0
    short: str = ""  # its name on the certificates' panel (default: ``title``)


def no_notes(estimate: Mapping, summary: Mapping) -> list[str]:
    return []


def check_controllers(file_context, name: str) -> None:
    """The ``controllers`` key of ``[estimators.<name>]`` names only controllers the file compares."""
    unknown = [c for c in file_context.settings[name].controllers if c not in file_context.controllers]
    if unknown:
        raise ProblemFileError(file_context.path, f"estimators.{name}.controllers",
                               f"names from {list(file_context.controllers)}", unknown)


def for_variant(settings, variant) -> bool:
    """Whether an estimator limited to some ``controllers`` (empty: all) runs on ``variant``."""
    return not settings.controllers or variant.name in settings.controllers


@dataclass(frozen=True, kw_only=True)
class Estimator:
    """One estimator, whole.

    Parameters
    ----------
    name : str
        Its name in ``[estimators] run``, ``--estimators`` and ``summary.json``.
    settings : type
        The frozen settings dataclass read from ``[estimators.<name>]``.
    run : callable
        ``run(context) -> result or list of results``.
    proves : bool
        Its results are certificates (proofs or checked sets), not simulation estimates.
    cell : callable
        ``cell(estimate, scale) -> str``: the "bounds / spread" cell of its row in ``table.md``
        (``estimate`` is its ``summary.json`` entry; ``scale`` the table's largest simulated area).
    area_cell : callable
        ``area_cell(estimate, scale) -> str``: its cell in the table comparing controllers.
    notes : callable
        ``notes(estimate, summary) -> list of str``: lines below the table.
    read : callable or None
        ``read(reader, seed) -> settings`` for a table that is not read field by field; None: the
        settings' own fields, with the problem's seed where the class has a ``seed`` field.
    validate : callable or None
        ``validate(file_context)``: raises a ProblemFileError when the run cannot work (a required
        key that another table may give); ``file_context`` is an
        :class:`~casroa.estimators.FileContext` (the estimators to run, every one's settings, the
        controllers compared).
    by_default : callable
        ``by_default(settings) -> bool``: run when the file's ``[estimators] run`` is absent.
    per_slice : bool
        Re-run on each ``[[slice.also]]`` entry, whose tables may override its keys.
    checkpoints : bool
        It saves finished work to ``context.checkpoint`` (``--resume``).
    figure : FigureStyle or None
        How its certificates are drawn (estimators that prove).
    parts : callable or None
        ``parts(settings) -> list of settings``: its run as independent parts (the robust
        certificate: one per model) that read only the problem and the variant, so a run with
        ``--jobs`` > 1 proves them in worker processes beside the simulations; their results,
        concatenated in order, are the estimator's.  None: it needs the simulator or the
        certificates found before it, and runs in the run's own process.
    moves : callable or None
        ``moves(part settings) -> bool``: that part's results are certificates of the plant loop
        alone, which a variant whose loop is an exact translate of an earlier one's takes from it
        (:meth:`EstimationContext.moved`) instead of proving them again; such a part runs in the
        run's own process once the earlier variant's results are in.
    weight : callable or None
        ``weight(problem, variant, part settings) -> float``: how long a part takes beside the
        estimator's others (a relative size, for the order in which workers take them only).
    in_comparison : bool
        It has a column in the table comparing controllers (the SOS certificate has a section of its own).
    comparison_heading : str
        That column's heading, when it is not "<name> area".
    """

    name: str
    settings: type
    run: Callable
    proves: bool
    cell: Callable[[Mapping, float | None], str]
    area_cell: Callable[[Mapping, float | None], str]
    notes: Callable[[Mapping, Mapping], list[str]] = no_notes
    read: Callable | None = None
    validate: Callable | None = None
    by_default: Callable[[Any], bool] = field(default=lambda settings: True)
    per_slice: bool = False
    checkpoints: bool = False
    figure: FigureStyle | None = None
    parts: Callable[[Any], list] | None = None
    moves: Callable[[Any], bool] | None = None
    weight: Callable[[Any, Any, Any], float] | None = None
    in_comparison: bool = True
    comparison_heading: str = ""
