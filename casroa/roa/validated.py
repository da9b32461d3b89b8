"""Proven cells of a slice: a quadtree whose cells of initial states are integrated rigorously
(:mod:`casroa.interval.flow`) into a proven certificate of the same closed loop.

The slice around x* is cut into ``initial_cells`` squares per side, as the grid's.  Each cell (a
2-D box of initial states, every other state at the slice's centre) is first screened by plain
simulation of its corners and centre: a cell none of whose five points converges is left as
*not converging* (simulated, not proven); one whose points disagree is split (it straddles the
boundary), down to ``max_depth``.  A cell whose five points converge (every cell, with
``screen = false``) is integrated rigorously as a Lohner set (:mod:`casroa.interval.flow`) until
the set lies inside a proven certificate (the converged set, or any proven quadratic or
polynomial certificate of this loop found before): then every initial state of the cell provably
converges, and the cell is *certified*.  A set that grows too fast, whose remainder outgrows its
linear part, or that needs too small a step, is split in four and its children tried afresh; one
that reaches the horizon is *undecided*.  Nothing is proven outside: that needs a set proven to
leave the ROA, which casroa does not build.  Where the slice is the whole state (2 states), the
certified cells are also a full-state certificate (:attr:`ValidatedResult.certificate`).

Every certified cell is then sampled (``check_points`` random points per cell, the problem's
seed) and simulated: a point that fails to converge there would contradict a proof, and is
reported (``check_failures``), never hidden.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass, fields
from functools import cached_property

import numpy as np

from casroa.backends import ForkedBackend, ForkedWorkers, InProcess, ThreadPool
from casroa.certificates.cell_union import CellUnionV, lattice_box
from casroa.errors import InvalidSetting
from casroa.interrupts import check as check_interrupt
from casroa.interval.arithmetic import round_down, round_up
from casroa.interval.flow import ExpressionTarget, FlowSettings, LohnerSets, QuadraticTarget, ValidatedFlow, balancing_scale
from casroa.progress import ProgressHook
from casroa.roa.slice import Slice2D
from casroa.simulate.settings import Outcome, count_outcomes

__all__ = ["CELL_STATES", "ValidatedSettings", "ValidatedResult", "certify_cells"]

log = logging.getLogger(__name__)

# A leaf cell's state, as stored in ``cells[:, 3]``.
CERTIFIED, UNDECIDED, BOUNDARY, NOT_CONVERGING, CLIPPED = 1, 0, 2, -1, -2
CELL_STATES = {CERTIFIED: "certified", UNDECIDED: "undecided", BOUNDARY: "boundary (simulated points disagree)",
               NOT_CONVERGING: "not converging (simulated)", CLIPPED: "beyond clip_radius"}


@dataclass(frozen=True, kw_only=True)
class ValidatedSettings:
    """The quadtree and the integration (``[estimators.validated]``).

    Parameters
    ----------
    half_width : float
        Half the side of the square, around x*, in the slice's units (as the grid's).
    initial_cells : int
        Cells per side before any split (at most 1024).
    max_depth : int
        Times a cell is split in four at most (the finest cell is ``2 half_width / (initial_cells
        2^(max_depth))``).
    clip_radius : float
        Cells reaching past this distance from x* are split, and dropped at the finest depth
        (absent: no clip).
    step : float
        The integrator's first and largest step (s).
    min_step : float
        A cell needing a smaller step is given up (split).
    max_growth : float
        A cell whose set outgrows this multiple of its start is given up (split).
    max_remainder : float
        A cell whose remainder outgrows this multiple of the largest piece allowed is given up (split).
    split_growth : float
        A set whose linear part outgrows this multiple of its start is cut in two in flight.
    max_pieces : int
        A cell cut into more pieces in flight is given up (split).
    max_steps : int
        Steps a cell's pieces may try together (a work budget, not a time limit).
    order : int
        Taylor order of a step where the loop is smooth (1 to 8).
    horizon : float or None
        Integration time per cell; None: the problem's simulation horizon.
    linear_algebra_margin : float
        Relative margin for the floating-point linear algebra (:mod:`casroa.interval.flow`).
    set_order : int
        1: first-order Lohner sets; 2: second-order ones, which carry the flow's curvature over the
        cell (:mod:`casroa.interval.second_order`; across a kink, a step linear in the cell that keeps
        it): larger cells far out, at more work per step.
    curvature_order : int
        With ``set_order = 2``: the Taylor order of the step's second-derivative enclosure (at most
        ``order``).
    flatten_below : float
        With ``set_order = 2``: a set shrunk below this fraction of its start continues as a
        first-order one (0: never).
    balance : bool
        Integrate in coordinates scaled by powers of two that balance the loop's Jacobian at x*
        (:func:`casroa.interval.flow.balancing_scale`): a stiff loop's step can then be longer where
        the loop is nearly linear over a cell (false: the states as they are).
    screen : bool
        Simulate each cell's corners and centre first, and integrate only cells where all five
        converge (false: every cell is integrated, and split where its integration fails).
    check_points : int
        Random points simulated in every certified cell, as a cross-check of the proof.
    batch : int
        Cells integrated at once.
    seed : int
        For the check points (the problem's seed).
    controllers : list of str
        Only these controllers (empty: all).
    """

    half_width: float = 400.0
    initial_cells: int = 16
    max_depth: int = 6
    clip_radius: float | None = None
    # The integrator's keys, with its defaults (flow() hands them on by name).
    step: float = FlowSettings.step
    min_step: float = FlowSettings.min_step
    max_growth: float = FlowSettings.max_growth
    max_remainder: float = FlowSettings.max_remainder
    split_growth: float = FlowSettings.split_growth
    max_pieces: int = FlowSettings.max_pieces
    max_steps: int = FlowSettings.max_steps
    order: int = FlowSettings.order
    horizon: float | None = None
    linear_algebra_margin: float = FlowSettings.linear_algebra_margin
    set_order: int = FlowSettings.set_order
    curvature_order: int = FlowSettings.curvature_order
    flatten_below: float = FlowSettings.flatten_below
    balance: bool = False
    screen: bool = True
    check_points: int = 16
    batch: int = 4096
    seed: int = 0
    controllers: tuple[str, ...] = ()

    def __post_init__(self):
        if not (self.half_width > 0 and math.isfinite(self.half_width)):
            raise InvalidSetting("half_width", "a positive finite number", self.half_width)
        if not (isinstance(self.initial_cells, int) and 1 <= self.initial_cells <= 1024):
            raise InvalidSetting("initial_cells", "an integer in [1, 1024]", self.initial_cells)
        if not (isinstance(self.max_depth, int) and 0 <= self.max_depth <= 16):
            raise InvalidSetting("max_depth", "an integer in [0, 16]", self.max_depth)
        if self.clip_radius is not None and not self.clip_radius > 0:
            raise InvalidSetting("clip_radius", "> 0 or absent", self.clip_radius)
        if self.horizon is not None and not (self.horizon > 0 and math.isfinite(self.horizon)):
            raise InvalidSetting("horizon", "a positive finite number or absent", self.horizon)
        for name in ("check_points", "batch"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= (0 if name == "check_points" else 1)):
                raise InvalidSetting(name, "a non-negative integer" if name == "check_points" else "a positive integer",
                                     v)
        self.flow(1.0)  # its own checks, with the key's name

    def flow(self, horizon: float) -> FlowSettings:
        """The integrator's settings: its keys of this table, the horizon defaulting to ``horizon``."""
        shared = {f.name: getattr(self, f.name) for f in fields(FlowSettings) if f.name != "horizon"}
        return FlowSettings(**shared, horizon=self.horizon or horizon)


@dataclass(frozen=True, kw_only=True, eq=False)
class ValidatedResult:
    """Leaf cells as rows ``(i, j, size, state, target, time)`` of ``lattice``: corner and size in
    lattice units (the box ``origin + h [(i, j), (i, j) + size]`` in the slice's states), ``state``
    one of :data:`CELL_STATES`, ``target`` the index in ``targets`` a certified cell entered, else
    -1, ``time`` when it entered or how far its integration got; and the record of the work."""

    settings: ValidatedSettings
    slice: Slice2D
    origin: np.ndarray
    h: float
    lattice: np.ndarray
    targets: tuple[str, ...]
    flow: FlowSettings
    outcomes: np.ndarray  # of every simulated point (screening and check)
    check_failures: int
    check_points: int
    splits: int
    integrated: int
    flow_steps: int
    why: dict
    time_integrating: float
    time_simulating: float
    wall_time: float
    time_limited: bool = False  # a set the cells could enter was found under a time limit

    name = "validated"

    @cached_property
    def cells(self) -> np.ndarray:
        """The leaves as rows ``(x_lo, y_lo, size, state, target, time)`` in slice coordinates."""
        return _slice_cells(self.origin, self.h, self.lattice)

    def _area(self, state: int) -> float:
        rows = self.cells[:, 3] == state
        return float((self.cells[rows, 2] ** 2).sum())

    @property
    def area(self) -> float:
        """The certified area: an inner bound of the ROA's slice that is a proof."""
        return self._area(CERTIFIED)

    @property
    def counts(self) -> dict[str, int]:
        return count_outcomes(self.outcomes)

    @property
    def certificate(self):
        """The certified cells as a full-state certificate (a union of boxes), measured by the
        volume estimator, where the slice spans every state; None otherwise (slice cells have no
        volume in more states) or where nothing is certified."""
        from casroa.certificates.certificate import Certificate, CertificateStatus, Certifies

        L = self.lattice
        rows = L[:, 3] == CERTIFIED
        if self.slice.centre.size != 2 or not rows.any():
            return None
        V = CellUnionV(centre=self.slice.centre, indices=self.slice.indices, origin=self.origin, h=self.h,
                       corners=L[rows, :2].astype(np.int64), sizes=L[rows, 2].astype(np.int64))
        status, level = CertificateStatus.PROVEN, 1.0
        if self.check_failures:
            status, level = CertificateStatus.CONTRADICTED, 0.0
        return Certificate(name=self.name, V=V, level=level, status=status, certifies=Certifies.PLANT,
                           method="validated integration of every cell into " + ", ".join(self.targets),
                           message="" if level else f"{self.check_failures} simulated points did not converge",
                           wall_time=self.wall_time,
                           state_names=tuple(n for _, n in sorted(zip(self.slice.indices, self.slice.state_names))))

    def summary(self) -> dict:
        c = self.cells
        return {
            "area": self.area,
            "area_certified": self.area,
            "area_undecided": self._area(UNDECIDED),
            "area_boundary": self._area(BOUNDARY),
            "area_not_converging": self._area(NOT_CONVERGING),
            "time_limited": self.time_limited,
            "proven_outside": None,
            "proven_outside_why": "not attempted: no set proven to leave the ROA is built",
            "n_cells": int(c.shape[0]),
            "n_certified": int((c[:, 3] == CERTIFIED).sum()),
            "n_integrated": self.integrated,
            "splits": self.splits,
            "finest_cell": 2 * self.settings.half_width / (self.settings.initial_cells * 2 ** self.settings.max_depth),
            "targets": list(self.targets),
            "entered": {name: int(((c[:, 3] == CERTIFIED) & (c[:, 4] == k)).sum())
                        for k, name in enumerate(self.targets)},
            "time_to_enter_max": float(c[c[:, 3] == CERTIFIED, 5].max()) if (c[:, 3] == CERTIFIED).any() else None,
            "integration_time": self.flow.horizon,
            "stopped": self.why,
            "flow_steps": self.flow_steps,
            "check_points": self.check_points,
            "check_failures": self.check_failures,
            "counts": self.counts,
            "n_simulated": int(self.outcomes.size),
            "time_integrating_s": self.time_integrating,
            "time_simulating_s": self.time_simulating,
            "cells_per_s": self.integrated / self.time_integrating if self.time_integrating > 0 else None,
            "wall_time_s": self.wall_time,
            # The certified cells (the others are counted above): corners, the target entered (an
            # index in "targets"), and when.
            "cells": {"columns": ["x_lo", "y_lo", "size", "target", "time"],
                      "rows": c[c[:, 3] == CERTIFIED][:, [0, 1, 2, 4, 5]].tolist()},
            "n_cells_by_state": {name: int((c[:, 3] == code).sum()) for code, name in CELL_STATES.items()},
            "settings": {**asdict(self.settings), "controllers": list(self.settings.controllers)},
        }


def _targets(certificates, x) -> list:
    """The proven certificates of the plant loop, as targets of the flow: quadratic ones tested
    exactly, others (a polynomial V) by the interval mean-value bound of their ``V``."""
    from casroa.certificates.certificate import Certifies, PolynomialV, QuadraticV

    out = []
    for cert in certificates:
        if not (cert.proven and cert.certifies is Certifies.PLANT):
            continue
        if isinstance(cert.V, QuadraticV):
            out.append(QuadraticTarget(name=cert.name, centre=np.asarray(cert.V.centre, dtype=float),
                                       P=np.asarray(cert.V.P, dtype=float), level=cert.level))
        elif isinstance(cert.V, PolynomialV):
            out.append(_polynomial_target(cert, x))
    return out


def _polynomial_target(cert, x) -> ExpressionTarget:
    """A polynomial ``V = p((x - centre) / scale)`` proven with rational coefficients: evaluated with
    float ones, inside the box its proof holds the set in, where the coefficients' rounding moves
    ``V`` by at most ``sum_a |c_a - fl(c_a)| box^a`` (exact, rounded up)."""
    from fractions import Fraction

    V = cert.V
    box = [Fraction(float(b)) for b in V.box]
    slack = Fraction(0)
    for e, c in V.p.terms.items():
        term = abs(Fraction(c) - Fraction(float(c)))
        for b, k in zip(box, e):
            term *= b ** k
        slack += term
    within = None
    if slack:  # the bound on |w|^a holds in the proof's box: the set's box must lie in it
        half = round_down(np.asarray(V.box, dtype=float) * np.asarray(V.scale, dtype=float))
        within = (round_up(V.centre - half), round_down(V.centre + half))
    return ExpressionTarget(cert.name, V.expression(x), x, cert.level, within=within,
                            slack=float(slack) * (1 + 1e-12))


def certify_cells(closed_loop, slice_: Slice2D, converged_set, certificates, simulator, settings: ValidatedSettings,
                  *, horizon: float, jacobian: np.ndarray, progress: ProgressHook | None = None) -> ValidatedResult:
    """The quadtree of the module docstring.  ``converged_set`` gives the flow's norm;
    ``certificates`` (the converged set among them) the targets; ``simulator`` screens and checks;
    ``jacobian``, the loop's at x* (its equilibrium's), is what ``balance`` balances."""
    t0 = time.perf_counter()
    s = settings
    scale = balancing_scale(jacobian) if s.balance else None
    flow = ValidatedFlow(closed_loop.rhs, closed_loop.x, converged_set.V.P, s.flow(horizon), scale=scale)
    targets = _targets(certificates, closed_loop.x)
    i, j = slice_.indices
    unit = 2 ** (s.max_depth + 1)  # fine lattice units per initial cell (centres of the finest cells on it)
    h = 2 * s.half_width / (s.initial_cells * unit)
    origin = slice_.centre2 - s.half_width
    known: dict[tuple[int, int], int] = {}  # lattice point -> outcome
    outcomes: list[int] = []
    if progress is not None:
        progress.plan(None, "validated", unit="cells")
    times = {"integrating": 0.0, "simulating": 0.0}

    def simulate(points: list[tuple[int, int]]) -> None:
        new = sorted(set(points) - set(known))
        if not new:
            return
        t = time.perf_counter()
        P = origin + np.array(new, dtype=float) * h
        res = simulator.run(slice_.lift(P))
        known.update(zip(new, res.outcome.tolist()))
        outcomes.extend(res.outcome.tolist())
        times["simulating"] += time.perf_counter() - t

    def clip_state(cell) -> int | None:
        if s.clip_radius is None:
            return None
        a, b, sz = cell
        lo = origin + np.array([a, b]) * h - slice_.centre2
        hi = lo + sz * h
        far = np.sqrt((np.maximum(np.abs(lo), np.abs(hi)) ** 2).sum())
        near = np.sqrt((np.where(lo * hi <= 0, 0.0, np.minimum(np.abs(lo), np.abs(hi))) ** 2).sum())
        return CLIPPED if near > s.clip_radius else (BOUNDARY if far > s.clip_radius else None)

    g = np.arange(s.initial_cells) * unit
    cells = [(int(a), int(b), unit) for a in g for b in g]
    leaves: list[tuple] = []
    splits = integrated = flow_steps = 0
    why_counts: dict[str, int] = {}
    five = ((0, 0), (1, 0), (0, 1), (1, 1), (0.5, 0.5))  # corners and centre, in cell sides
    while cells:
        check_interrupt()
        if s.screen:
            simulate([(a + int(da * sz), b + int(db * sz)) for a, b, sz in cells for da, db in five])
        to_split, to_integrate = [], []
        for cell in cells:
            a, b, sz = cell
            state = clip_state(cell)
            conv = 5 if not s.screen else sum(known[(a + int(da * sz), b + int(db * sz))] == Outcome.CONVERGED
                                              for da, db in five)
            if state == CLIPPED:
                leaves.append((*cell, CLIPPED, -1, 0.0))
            elif state == BOUNDARY or 0 < conv < 5:
                if sz > 2:
                    to_split.append(cell)
                else:
                    leaves.append((*cell, BOUNDARY, -1, 0.0))
            elif conv == 0:
                leaves.append((*cell, NOT_CONVERGING, -1, 0.0))
            else:
                to_integrate.append(cell)
        # Cells are independent: batches go to the simulator's backend (Dask) or to processes forked
        # here, and are taken back in order, so the files do not depend on it.  Not to threads: the
        # step's numpy calls are too short to let go of the GIL for long (256 cells of the planar
        # quadrotor, 2 cores: 74 s on one thread, 100-106 s on two; second-order sets, 85.5 s in this
        # process, 52.0 s in two forked ones, batches of 64 cells).
        backend = simulator.backend
        if isinstance(backend, ThreadPool):
            backend = ForkedBackend(backend.workers) if backend.workers > 1 and ForkedWorkers.available() \
                else InProcess()
        workers = backend.workers
        size = min(s.batch, max(16, -(-len(to_integrate) // (2 * workers))))
        parts = [to_integrate[k:k + size] for k in range(0, len(to_integrate), size)]
        t = time.perf_counter()
        results: dict[int, object] = {}
        note = None
        if progress is not None and isinstance(backend, InProcess):  # a hook cannot travel to a worker
            depth = int(math.log2(unit // to_integrate[0][2])) if to_integrate else 0
            last = [time.monotonic()]

            def note(n_live: int) -> None:
                if time.monotonic() - last[0] > 1.0:  # the integration's own steps, named on the bar
                    last[0] = time.monotonic()
                    progress.advance(0, f"depth {depth}: {n_live} pieces integrating")
        for k, out in backend.imap(_integrate_cells, (flow, targets, origin, h, slice_, note),
                                             [np.array(p_, dtype=float) for p_ in parts]):
            results[k] = out
            if progress is not None:
                progress.advance(len(parts[k]), f"depth {int(math.log2(unit // parts[k][0][2]))}")
        times["integrating"] += time.perf_counter() - t
        for k, part in enumerate(parts):
            out = results[k]
            integrated += len(part)
            flow_steps += int(out.steps.sum())
            for cell, entered, when, why in zip(part, out.entered, out.time, out.why):
                why_counts[why] = why_counts.get(why, 0) + 1
                if entered >= 0:
                    leaves.append((*cell, CERTIFIED, int(entered), float(when)))
                elif why in ("growth", "remainder", "enclosure", "pieces", "steps") and cell[2] > 2:
                    to_split.append(cell)
                else:
                    leaves.append((*cell, UNDECIDED, -1, float(when)))
        splits += len(to_split)
        cells = [(a + da, b + db, sz // 2) for a, b, sz in to_split for da in (0, sz // 2) for db in (0, sz // 2)]
    L = np.array(leaves, dtype=float).reshape(-1, 6)
    failures, n_check = _check(_slice_cells(origin, h, L), slice_, simulator, s, times)
    outcomes_all = np.concatenate([np.array(outcomes, dtype=np.int8), failures[1]])
    if failures[0]:
        log.error("validated: %d of %d simulated points in certified cells did not converge: a proof is wrong",
                  failures[0], n_check)
    return ValidatedResult(settings=s, slice=slice_, origin=origin, h=h, lattice=L,
                           targets=tuple(t.name for t in targets), flow=flow.settings, outcomes=outcomes_all,
                           check_failures=failures[0], check_points=n_check, splits=splits, integrated=integrated, flow_steps=flow_steps, why=why_counts,
                           time_integrating=times["integrating"], time_simulating=times["simulating"],
                           wall_time=time.perf_counter() - t0,
                           time_limited=any(c.time_limited for c in certificates if c.proven))


def _slice_cells(origin, h: float, L: np.ndarray) -> np.ndarray:
    """Lattice rows ``(i, j, size, ...)`` as ``(x_lo, y_lo, size, ...)`` in slice coordinates."""
    lo, side = lattice_box(origin, h, L[:, :2], L[:, 2])
    return np.column_stack([lo, side, L[:, 3:]])


def _integrate_cells(payload, cells: np.ndarray):
    """Integrate lattice cells ``(i, j, size)`` (rows) from their boxes (module-level, so a backend
    can ship it)."""
    flow, targets, origin, h, slice_, on_step = payload
    i, j = slice_.indices
    lo2, side = lattice_box(origin, h, cells[:, :2], cells[:, 2])
    centre2 = lo2 + 0.5 * side
    C = slice_.lift(centre2)
    # The set holds the cell as its corners are written (lo2, lo2 + side), every rounding covered.
    half = np.zeros_like(C)
    half[:, [i, j]] = 0.5 * side * (1 + 1e-12) + 4 * np.finfo(float).eps * (np.abs(centre2) + np.abs(lo2) + side)
    # Room for the remainder folded into generators when a set is cut: 2 n columns for first-order
    # sets; n for second-order ones, whose quadratic part grows with the square of their count.
    extra = C.shape[1] if flow.second_order else 2 * C.shape[1]
    return flow.integrate(LohnerSets.boxes(C, half, (i, j), generators=2 + extra), targets, on_step=on_step)


def _check(cells: np.ndarray, slice_: Slice2D, simulator, s: ValidatedSettings, times) -> tuple[tuple, int]:
    """Simulate ``check_points`` random points of every certified cell: ``((failures, outcomes), n)``."""
    cert = cells[cells[:, 3] == CERTIFIED]
    if not s.check_points or not cert.shape[0]:
        return (0, np.zeros(0, dtype=np.int8)), 0
    t = time.perf_counter()
    rng = np.random.default_rng(s.seed)
    u = rng.random((cert.shape[0], s.check_points, 2))
    pts = (cert[:, None, :2] + u * cert[:, None, 2:3]).reshape(-1, 2)
    res = simulator.run(slice_.lift(pts))
    times["simulating"] += time.perf_counter() - t
    return (int((res.outcome != Outcome.CONVERGED).sum()), res.outcome.astype(np.int8)), int(pts.shape[0])
