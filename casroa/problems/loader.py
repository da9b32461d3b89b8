"""Problem files (TOML): read once, validated, turned into a :class:`ProblemSpec`.

Every error is a :class:`~casroa.errors.ProblemFileError` naming the file, the
key, what was expected and what was given.
"""

from __future__ import annotations

import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

import numpy as np

from casroa.control.recipes import BUILTIN_RECIPES
from casroa.errors import ProblemFileError
from casroa.interval.certificate import IntervalCertificateSettings
from casroa.interval.level import LevelProofSettings
from casroa.learning.dataset import DatasetSettings
from casroa.nn.train import TrainingSettings
from casroa.problems.spec import (
    ESTIMATORS, BenchmarkSpec, ComponentSpec, ControllerSpec, LearningSpec, PeerNumber, ProblemSpec, ROBUST_MODELS,
    RobustSpec, SliceSpec, SosSpec,
)
from casroa.problems.toml_fields import TableReader, settings_from_table
from casroa.roa.grid import GridSettings
from casroa.roa.rays import RaySettings
from casroa.roa.sampling import SamplingSettings
from casroa.roa.volume import VolumeSettings
from casroa.simulate.settings import SimulationSettings
from casroa.simulate.target import TARGET_METHODS, TargetSettings
from casroa.sos.certify import SosSettings
from casroa.sos.lyapunov import LyapunovSettings
from casroa.sos.robust import RobustSosSettings

__all__ = ["load_problem"]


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


def load_problem(path, *, seed: int | None = None) -> ProblemSpec:
    """Read and validate a problem file; ``seed`` overrides ``problem.seed`` for the estimators'
    random draws (sampling, the SOS estimator's checks), not for the training of a learned model."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise ProblemFileError(path, "", "an existing problem file", detail="no such file") from None
    except IsADirectoryError:
        raise ProblemFileError(path, "", "a problem file (.toml)", detail="this is a directory") from None
    except OSError as exc:
        raise ProblemFileError(path, "", "a readable problem file", detail=f"{type(exc).__name__}: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ProblemFileError(path, "", "valid TOML", detail=str(exc)) from None
    top = TableReader(path, "", data, None)

    problem = top.subtable("problem", required=True)
    name = problem.string("name", path.stem)
    description = problem.string("description", "")
    file_seed = problem.number("seed", 0, integer=True)
    if file_seed < 0:
        raise problem.fail("seed", "an integer >= 0 (numpy's generators take no negative seed)", file_seed)
    if seed is not None and (not isinstance(seed, int) or seed < 0):
        raise ProblemFileError(path, "--seed", "an integer >= 0 (numpy's generators take no negative seed)", seed)
    paper = problem.raw("paper_table", False)
    if not isinstance(paper, bool):
        raise problem.fail("paper_table", "true or false", paper)
    problem.finish()

    model = _component(top.subtable("model", required=True), "system", title=name)
    dist_reader = top.subtable("disturbance")
    disturbance = _component(dist_reader, "term") if dist_reader else None
    controller = _controller(top.subtable("controller", required=True))

    sim_reader = top.subtable("simulation") or TableReader(path, "simulation", {})
    simulation = settings_from_table(SimulationSettings, sim_reader)

    target_reader = top.subtable("target") or TableReader(path, "target", {})
    target_method = target_reader.string("method", "interval", choices=TARGET_METHODS)
    target = TargetSettings(method=target_method, proof=settings_from_table(LevelProofSettings, target_reader))

    slice_reader = top.subtable("slice", required=True)
    states = slice_reader.strings("states", length=2)
    if states is None:
        raise slice_reader.fail("states", "a list of 2 state names", detail="the key is missing")
    also = slice_reader.raw("also", [])
    if not isinstance(also, list):
        raise slice_reader.fail("also", "an array of tables [[slice.also]]", also)
    slice_reader.finish()

    est = top.subtable("estimators") or TableReader(path, "estimators", {})
    run = est.strings("run")
    bad = [e for e in run or () if e not in ESTIMATORS]
    if bad or run == []:
        raise est.fail("run", f"a non-empty list drawn from {list(ESTIMATORS)}", run)
    rays = settings_from_table(RaySettings, est.subtable("rays") or TableReader(path, "estimators.rays", {}))
    samp_reader = est.subtable("sampling") or TableReader(path, "estimators.sampling", {})
    n_seeds = samp_reader.number("n_seeds", 5, integer=True)
    if n_seeds < 1:
        raise samp_reader.fail("n_seeds", "an integer >= 1", n_seeds)
    base_seed = file_seed if seed is None else seed
    sampling = settings_from_table(SamplingSettings, samp_reader,
                                   fixed={"seeds": tuple(range(base_seed, base_seed + n_seeds))})
    grid = settings_from_table(GridSettings, est.subtable("grid") or TableReader(path, "estimators.grid", {}))
    more_slices = _more_slices(path, also, tuple(states), data.get("estimators", {}), sampling.seeds)
    sos_reader = est.subtable("sos") or TableReader(path, "estimators.sos", {})
    sos_model = sos_reader.string("model", "plant", choices=("plant", "nominal"))
    sos_controllers = tuple(sos_reader.strings("controllers", []))
    sos_bool = sos_reader.raw("use_symmetry", True)
    if not isinstance(sos_bool, bool):
        raise sos_reader.fail("use_symmetry", "true or false", sos_bool)
    sos_fixed = {"seed": base_seed, "use_symmetry": sos_bool}
    if sos_reader.raw("lambda_degrees") == "auto":
        sos_fixed["lambda_degrees"] = ()
    sos_settings = settings_from_table(SosSettings, sos_reader, fixed=sos_fixed)
    sos = SosSpec(settings=sos_settings, model=sos_model, controllers=sos_controllers)
    interval = settings_from_table(IntervalCertificateSettings,
                                   est.subtable("interval") or TableReader(path, "estimators.interval", {}),
                                   fixed={"seed": base_seed})
    robust_reader = est.subtable("robust") or TableReader(path, "estimators.robust", {})
    robust_models = tuple(robust_reader.strings("models", ["plant"]))
    if not robust_models or any(m not in ROBUST_MODELS for m in robust_models):
        raise robust_reader.fail("models", f"a non-empty list drawn from {list(ROBUST_MODELS)}", list(robust_models))
    robust_controllers = tuple(robust_reader.strings("controllers", []))
    robust = RobustSpec(settings=settings_from_table(RobustSosSettings, robust_reader, fixed={"seed": base_seed}),
                        models=robust_models, controllers=robust_controllers)
    lyapunov = settings_from_table(LyapunovSettings,
                                   est.subtable("lyapunov") or TableReader(path, "estimators.lyapunov", {}),
                                   fixed={"seed": base_seed})
    volume = settings_from_table(VolumeSettings, est.subtable("volume") or TableReader(path, "estimators.volume", {}),
                                 fixed={"seed": base_seed})
    if run is None:  # every estimator but robust and lyapunov (minutes in 6 states: asked for by name); volume
        # given a domain
        run = [e for e in ESTIMATORS if e not in ("robust", "lyapunov") and (e != "volume" or volume.domain is not None)]
    if "volume" in run and volume.domain is None:
        raise ProblemFileError(path, "estimators.volume.domain", "one [low, high] per state (the box sampled)",
                               detail="the key is missing")
    if "lyapunov" in run and lyapunov.domain is None and volume.domain is None:
        raise ProblemFileError(path, "estimators.lyapunov.domain", "one [low, high] per state (where the search "
                               "simulates), or an [estimators.volume] domain", detail="the key is missing")
    est.finish()
    certificate_P = _certificate_matrix(top.subtable("certificate"))
    benchmark = _benchmark(top.subtable("benchmark"), name)

    # The network is part of the model being estimated: it is trained with the file's own seed, so
    # --seed re-draws only the random parts of the estimators (sampling, the SOS checks).
    learning = _learning(top.subtable("learning"), file_seed)
    controllers, custom = _compare(top.subtable("compare"), learning is not None)
    for key, wanted in (("sos", sos.controllers), ("robust", robust.controllers)):
        unknown = [c for c in wanted if c not in controllers]
        if unknown:
            raise ProblemFileError(path, f"estimators.{key}.controllers", f"names from {list(controllers)}", unknown)
    if "learned" in robust.models and learning is None:
        raise ProblemFileError(path, "estimators.robust.models", "'plant' or 'nominal' (no [learning] table: there "
                               "is no learned model)", list(robust.models))

    plot = top.subtable("plot") or TableReader(path, "plot", {})
    n_traj = plot.number("trajectories", 6, integer=True)
    plot.finish()
    top.finish()
    return ProblemSpec(
        path=path, name=name, description=description, seed=base_seed, model=model, disturbance=disturbance,
        controller=controller, simulation=simulation, target=target, slice_states=tuple(states),
        estimators=tuple(run), rays=rays, sampling=sampling, n_sampling_seeds=n_seeds, grid=grid,
        plot_trajectories=n_traj, sos=sos, paper_table=paper, learning=learning, controllers=controllers, custom_recipes=custom,
        interval=interval, robust=robust, lyapunov=lyapunov, volume=volume, certificate_P=certificate_P, benchmark=benchmark,
        more_slices=more_slices,
    )


def _more_slices(path: Path, entries: list, first: tuple[str, str], estimators: dict, seeds) -> tuple[SliceSpec, ...]:
    """``[[slice.also]]``: each entry's rays/sampling/grid tables override the file's estimator tables
    key by key (read as the same settings, so an error names the entry's key)."""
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
        for name, cls in (("rays", RaySettings), ("sampling", SamplingSettings), ("grid", GridSettings)):
            own = reader.subtable(name)
            base = dict(estimators.get(name, {})) if isinstance(estimators.get(name, {}), dict) else {}
            base.pop("n_seeds", None)
            merged = {**base, **(own.accept_all() if own else {})}
            fixed = {"seeds": seeds} if name == "sampling" else None
            settings[name] = settings_from_table(cls, TableReader(path, reader.key(name), merged), fixed=fixed)
        reader.finish()
        out.append(SliceSpec(states=tuple(states), **settings))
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
