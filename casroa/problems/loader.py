"""Problem files (TOML): read once, validated, turned into a :class:`ProblemSpec`.

Every error is a :class:`~casroa.errors.ProblemFileError` naming the file, the
key, what was expected and what was given.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

import numpy as np

from casroa.certificates.converged_set import ConvergedSetSettings
from casroa.control.recipes import BUILTIN_RECIPES
from casroa.errors import ProblemFileError
from casroa.estimators import ESTIMATORS, FileContext, read_settings
from casroa.learning.dataset import DatasetSettings
from casroa.nn.train import TrainingSettings
from casroa.problems.spec import (
    BenchmarkSpec,
    ComponentSpec,
    ControllerSpec,
    LearningSpec,
    PeerNumber,
    PlotTable,
    ProblemSpec,
    ProblemTable,
    SliceSpec,
    is_folder_name,
)
from casroa.simulate.settings import SimulationSettings
from casroa.toml_tables import TableReader, settings_from_table

__all__ = ["check_estimators", "load_problem"]


def _equations(reader: TableReader, title: str) -> ComponentSpec:
    from casroa.problems.registry import build_equations

    for other in ("system", "module", "factory"):
        if reader.has(other):
            raise reader.fail(other, "no built-in or module beside 'equations'", reader.raw(other),
                              detail="give either equations or a system")
    states = reader.strings("states")
    if not states:
        raise reader.fail("states", "a non-empty list of state names (one per equation)",
                          detail="the key is missing" if states is None else "")
    equations = reader.strings("equations")
    if equations is None or len(equations) != len(states):
        raise reader.fail("equations", f"a list of {len(states)} strings, one per state {states}", equations)
    inputs = reader.strings("inputs", [])
    units = reader.strings("units", [], length=None)
    if units and len(units) != len(states):
        raise reader.fail("units", f"a list of {len(states)} strings, one unit per state", units)
    params = reader.subtable("parameters")
    values = params.accept_all() if params else {}
    reader.finish()
    comp = ComponentSpec(equations=tuple(equations), states=tuple(states), inputs=tuple(inputs), units=tuple(units),
                         parameters=values, key=reader.prefix, title=title)
    build_equations(reader.path, comp)  # parse now: a bad equation is an error of the file, found at once
    return comp


def _component(reader: TableReader, builtin_key: str, title: str = "") -> ComponentSpec:
    if builtin_key == "system" and reader.has("equations"):
        return _equations(reader, title)
    name = reader.string(builtin_key)
    module = reader.string("module")
    factory = reader.string("factory")
    if (name is None) == (module is None):
        alternatives = " or 'equations'" if builtin_key == "system" else ""
        raise reader.fail(builtin_key, f"either '{builtin_key}' (a built-in) or 'module' + 'factory'{alternatives}",
                          detail="give exactly one")
    if module is not None and factory is None:
        raise reader.fail("factory", "the name of a function in the module", detail="the key is missing")
    params = reader.subtable("parameters")
    values = params.accept_all() if params else {}  # the factory checks its own parameters
    reader.finish()
    return ComponentSpec(name=name, module=module, factory=factory, parameters=values, key=reader.prefix)


def _tuple(v):
    return None if v is None else tuple(v)


def _controller(reader: TableReader) -> ControllerSpec:
    kind = reader.string("kind", "lqr", choices=("lqr", "none"))
    if kind == "none":  # x_des: where to look for the equilibrium studied (default the origin)
        x_des = reader.numbers("x_des")
        reader.finish()
        return ControllerSpec(kind="none", x_des=_tuple(x_des))
    u_eq_raw = reader.raw("u_eq", "trim")
    if u_eq_raw == "trim":
        u_eq = None
    else:
        u_eq = reader.numbers("u_eq")
    if not reader.has("Q"):
        raise reader.fail("Q", "a list of the diagonal of Q", detail="the key is missing")
    if not reader.has("R"):
        raise reader.fail("R", "a list of the diagonal of R", detail="the key is missing")
    spec = ControllerSpec(
        kind=kind,
        Q=_tuple(reader.numbers("Q")),
        R=_tuple(reader.numbers("R")),
        x_des=_tuple(reader.numbers("x_des")),
        u_eq=_tuple(u_eq),
        trim_rows=_tuple(reader.strings("trim_rows")),
        trim_guess=_tuple(reader.numbers("trim_guess")),
        design_model=reader.string("design_model", "nominal", choices=("nominal", "plant")),
        u_min=_tuple(reader.numbers("u_min")),
        u_max=_tuple(reader.numbers("u_max")),
    )
    if any(q < 0 for q in spec.Q):  # the design's error would name neither the key nor the value
        raise reader.fail("Q", "a diagonal of Q with every entry >= 0 (Q positive semidefinite)", list(spec.Q))
    if any(r <= 0 for r in spec.R):
        raise reader.fail("R", "a diagonal of R with every entry > 0 (R positive definite)", list(spec.R))
    if spec.u_min is not None and spec.u_max is not None:
        if len(spec.u_min) != len(spec.u_max) or any(a > b for a, b in zip(spec.u_min, spec.u_max)):
            raise reader.fail("u_min", f"bounds no larger than u_max = {list(spec.u_max)}, one per input",
                              list(spec.u_min))
    reader.finish()
    return spec


def _check_run(path, run: tuple[str, ...], settings, controllers, learning: bool) -> None:
    """Every estimator's own check of the file, for the estimators ``run`` asks for."""
    context = FileContext(path=path, run=run, settings=settings, controllers=controllers, learning=learning)
    for E in ESTIMATORS.values():
        if E.validate is not None:
            E.validate(context)


def check_estimators(spec: ProblemSpec, names) -> None:
    """The checks :func:`load_problem` makes of the file's ``[estimators] run``, for other ``names``
    (``--estimators``): a volume estimator without a domain is refused before any work."""
    _check_run(spec.path, tuple(names), spec.estimator_settings, spec.controllers, spec.learning is not None)


def load_problem(path, *, seed: int | None = None) -> ProblemSpec:
    """Read and validate a problem file; ``seed`` overrides ``problem.seed`` for the estimators'
    random draws (sampling, the SOS estimator's checks), not for the training of a learned model."""
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"load_problem takes the path of a problem file (str or os.PathLike), not "
                        f"{type(path).__name__} {path!r}")
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except UnicodeDecodeError as exc:  # TOML is UTF-8; tomllib lets the decoder's error through
        raise ProblemFileError(path, "", "a UTF-8 text file (TOML)",
                               detail=f"byte {exc.start} is not UTF-8: {exc.reason}") from None
    except FileNotFoundError:
        raise ProblemFileError(path, "", "an existing problem file", detail="no such file") from None
    except IsADirectoryError:
        raise ProblemFileError(path, "", "a problem file (.toml)", detail="this is a directory") from None
    except OSError as exc:
        raise ProblemFileError(path, "", "a readable problem file", detail=f"{type(exc).__name__}: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ProblemFileError(path, "", "valid TOML", detail=str(exc)) from None
    top = TableReader(path, "", data, None)

    problem = settings_from_table(ProblemTable, top.subtable("problem", required=True))
    name = problem.name if problem.name is not None else path.stem
    if not is_folder_name(name):  # the file's own name stands in for [problem] name
        raise ProblemFileError(path, "problem.name", "a folder name (letters, digits, '_', '-', '.') where the "
                               "file's name does not make one", name, detail="set [problem] name")
    description, file_seed, paper = problem.description, problem.seed, problem.paper_table
    if seed is not None and (not isinstance(seed, int) or seed < 0):
        raise ProblemFileError(path, "--seed", "an integer >= 0 (numpy's generators take no negative seed)", seed)

    model = _component(top.subtable("model", required=True), "system", title=name)
    dist_reader = top.subtable("disturbance")
    disturbance = _component(dist_reader, "term") if dist_reader else None
    controller = _controller(top.subtable("controller", required=True))

    sim_reader = top.subtable("simulation") or TableReader(path, "simulation", {})
    simulation = settings_from_table(SimulationSettings, sim_reader)

    target = settings_from_table(ConvergedSetSettings, top.subtable("target") or TableReader(path, "target", {}))

    slice_reader = top.subtable("slice", required=True)
    states = slice_reader.strings("states", length=2)
    if states is None:
        raise slice_reader.fail("states", "a list of 2 state names", detail="the key is missing")
    also = slice_reader.raw("also", [])
    if not isinstance(also, list):
        raise slice_reader.fail("also", "an array of tables [[slice.also]]", also)
    slice_reader.finish()

    base_seed = file_seed if seed is None else seed
    est = top.subtable("estimators") or TableReader(path, "estimators", {})
    run = est.strings("run")
    bad = [e for e in run or () if e not in ESTIMATORS]
    if bad or run == []:
        raise est.fail("run", f"a non-empty list drawn from {list(ESTIMATORS)}", run)
    settings = {n: read_settings(E, est.subtable(n) or TableReader(path, f"estimators.{n}", {}), base_seed)
                for n, E in ESTIMATORS.items()}
    est.finish()
    if run is None:  # the estimators that run by default (not robust or lyapunov: minutes in 6 states)
        run = [n for n, E in ESTIMATORS.items() if E.by_default(settings[n])]
    more_slices = _more_slices(path, also, tuple(states), data.get("estimators", {}), base_seed)
    certificate_P = _certificate_matrix(top.subtable("certificate"))
    benchmark = _benchmark(top.subtable("benchmark"), name)

    # The network is part of the model being estimated: it is trained with the file's own seed, so
    # --seed re-draws only the random parts of the estimators (sampling, the SOS checks).
    learning = _learning(top.subtable("learning"), file_seed)
    controllers, custom = _compare(top.subtable("compare"), learning is not None)
    _check_run(path, tuple(run), settings, controllers, learning is not None)

    n_traj = settings_from_table(PlotTable, top.subtable("plot") or TableReader(path, "plot", {})).trajectories
    top.finish()
    return ProblemSpec(
        path=path, name=name, description=description, seed=base_seed, model=model, disturbance=disturbance,
        controller=controller, simulation=simulation, target=target, slice_states=tuple(states),
        estimators=tuple(n for n in ESTIMATORS if n in run), estimator_settings=settings, plot_trajectories=n_traj,
        paper_table=paper, learning=learning, controllers=controllers, custom_recipes=custom,
        certificate_P=certificate_P, benchmark=benchmark, more_slices=more_slices,
    )


def _more_slices(path: Path, entries: list, first: tuple[str, str], estimators: dict, seed: int) -> tuple[SliceSpec, ...]:
    """``[[slice.also]]``: each entry's tables of the estimators that run on every slice override the
    file's estimator tables key by key (read as the same settings, so an error names the entry's key)."""
    out, seen = [], {first}
    for i, entry in enumerate(entries):
        reader = TableReader(path, f"slice.also[{i}]", entry)
        states = reader.strings("states", length=2)
        if states is None:
            raise reader.fail("states", "a list of 2 state names", detail="the key is missing")
        if tuple(states) in seen:
            raise reader.fail("states", "a slice not measured already", states)
        seen.add(tuple(states))
        settings = {}
        for name, E in ESTIMATORS.items():
            if not E.per_slice:
                continue
            own = reader.subtable(name)
            base = dict(estimators.get(name, {})) if isinstance(estimators.get(name, {}), dict) else {}
            merged = {**base, **(own.accept_all() if own else {})}
            settings[name] = read_settings(E, TableReader(path, reader.key(name), merged), seed)
        reader.finish()
        out.append(SliceSpec(states=tuple(states), settings=settings))
    return tuple(out)


def _certificate_matrix(reader: TableReader | None):
    if reader is None:
        return None
    P = reader.raw("P")
    reader.finish()
    n = len(P) if isinstance(P, list) else 0
    ok = n > 0 and all(isinstance(r, list) and len(r) == n and all(isinstance(v, (int, float)) and
                                                                    not isinstance(v, bool) for v in r) for r in P)
    if ok:
        M = np.array(P, dtype=float)
        ok = bool(np.isfinite(M).all() and np.allclose(M, M.T) and np.linalg.eigvalsh(M).min() > 0)
    if not ok:
        raise reader.fail("P", "a symmetric positive definite matrix, as a list of rows", P)
    return tuple(tuple(float(v) for v in r) for r in P)


def _benchmark(reader: TableReader | None, name: str) -> BenchmarkSpec | None:
    if reader is None:
        return None
    system = reader.string("system", name)
    raw = reader.raw("peers", [])
    if not isinstance(raw, list):
        raise reader.fail("peers", "an array of tables [[benchmark.peers]]", raw)
    peers = []
    for i, entry in enumerate(raw):
        sub = TableReader(reader.path, f"benchmark.peers[{i}]", entry)
        peers.append(settings_from_table(PeerNumber, sub))
    reader.finish()
    return BenchmarkSpec(system=system, peers=tuple(peers))


def _learning(reader: TableReader | None, seed: int) -> LearningSpec | None:
    if reader is None:
        return None
    data = settings_from_table(DatasetSettings, reader.subtable("data") or TableReader(reader.path, "learning.data", {}),
                               fixed={"seed": seed})
    training = settings_from_table(TrainingSettings,
                                   reader.subtable("training") or TableReader(reader.path, "learning.training", {}),
                                   fixed={"seed": seed})
    reader.finish()
    return LearningSpec(data=data, training=training)


def _compare(reader: TableReader | None, learned: bool):
    if reader is None:
        return ("main",), {}
    custom = {}
    raw = reader.raw("custom", [])
    if not isinstance(raw, list):
        raise reader.fail("custom", "an array of tables [[compare.custom]]", raw)
    for i, entry in enumerate(raw):
        sub = TableReader(reader.path, f"compare.custom[{i}]", entry)
        name = sub.string("name", required=True)
        if name in BUILTIN_RECIPES or name == "main":
            raise sub.fail("name", f"a name other than the built-ins {sorted(BUILTIN_RECIPES)}", name)
        sub.allowed = {"name"}
        comp = _component(sub, "recipe")
        custom[name] = comp
    names = reader.strings("controllers", ["main"])
    known = set(BUILTIN_RECIPES) | set(custom) | {"main"}
    bad = [n for n in names if n not in known]
    if bad or not names or len(set(names)) != len(names):
        raise reader.fail("controllers", f"distinct names from {sorted(known)}", names)
    needs_learning = [n for n in names if n in ("compensated", "redesigned")]
    if needs_learning and not learned:
        raise reader.fail("controllers", "a [learning] table for the learned controllers", needs_learning)
    reader.finish()
    return tuple(names), custom
