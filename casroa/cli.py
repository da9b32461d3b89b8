"""Command line: ``casroa run PROBLEM``, ``casroa bench [FOLDER]``, ``casroa codegen PROBLEM --out DIR``,
``casroa report DIR``, ``casroa list``, ``casroa --version``.

Thin by design: argv -> problem spec -> library calls -> files.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import platform
import signal
import sys
import time
from pathlib import Path

from casroa._version import __version__
from casroa.errors import CasroaError, ProblemFileError
from casroa.problems import build_problem, load_problem
from casroa.backends import BACKENDS, make_backend
from casroa.problems.spec import ESTIMATORS
from casroa.simulate.settings import ENGINES

log = logging.getLogger("casroa")

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130  # 128 + SIGINT, the shell's convention; SIGTERM gives 128 + 15


class Terminated(KeyboardInterrupt):
    """SIGTERM, handled as Ctrl-C is: finished estimates are kept."""

    signum = 15


def _exit_code(exc: KeyboardInterrupt) -> int:
    return 128 + exc.signum if isinstance(exc, Terminated) else EXIT_INTERRUPTED


def _interrupt_inside(exc: BaseException) -> KeyboardInterrupt | None:
    """The Ctrl-C or SIGTERM that ``exc`` wraps, if any: raised while CasADi's SWIG layer was calling
    back into Python (``DM.__array__``), the interrupt surfaces as a SystemError "returned a result
    with an exception set", with the interrupt as its context."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return None


class ProgressBar:
    """A one-line text progress bar on stderr (only drawn on a terminal)."""

    def __init__(self, stream=sys.stderr):
        self.stream = stream
        self.enabled = stream.isatty()
        self.total = None
        self.done = 0
        self.label = ""
        self.note = ""
        self.unit = "trajectories"
        self.t0 = time.perf_counter()
        self.last_draw = 0.0

    def plan(self, total, label, unit: str = "trajectories"):
        self.total, self.label, self.done, self.t0, self.note = total, label, 0, time.perf_counter(), ""
        self.unit = unit
        self.last_draw = 0.0
        self._draw()

    def advance(self, n, note: str = ""):
        self.done += n
        self.note = note
        self._draw()

    def _draw(self):
        now = time.perf_counter()
        if not self.enabled or (now - self.last_draw < 0.2 and self.done != self.total):
            return  # a terminal redraw every chunk would be mostly noise
        self.last_draw = now
        el = now - self.t0
        if self.total:
            frac = min(self.done / self.total, 1.0)
            bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
            text = f"\r{self.label:>9} [{bar}] {self.done}/~{self.total} {self.unit} {el:6.1f} s"
        else:
            text = f"\r{self.label:>9} {self.done} {self.unit} {el:6.1f} s"
        if self.note:
            text += f"  {self.note}"
        self.stream.write(text)
        self.stream.flush()

    def close(self):
        if self.enabled and self.label:
            self.last_draw = 0.0
            self._draw()
            self.stream.write("\n")
            self.stream.flush()
        self.label = ""


def problem_dirs() -> list[Path]:
    """Where shipped problems are looked for: ./problems, then the source tree's."""
    here = Path(__file__).resolve().parent.parent / "problems"
    return [d for d in dict.fromkeys([Path.cwd() / "problems", here]) if d.is_dir()]


def resolve_problem(arg: str) -> Path:
    p = Path(arg)
    if p.suffix == ".toml" or p.exists():
        return p
    for d in problem_dirs():
        if (d / f"{arg}.toml").is_file():
            return d / f"{arg}.toml"
    return p


def _cmd_list(args) -> int:
    found = False
    for d in problem_dirs():
        for f in sorted(d.glob("*.toml")) + sorted(d.glob("benchmarks/*.toml")):
            try:
                desc = load_problem(f).description
            except CasroaError as exc:
                desc = f"(invalid: {exc})"
            name = f.relative_to(d).with_suffix("").as_posix()  # benchmarks/<name> runs as it is listed
            print(f"{name:38s} {desc}")
            found = True
    if not found:
        print("no problems found (looked in ./problems)", file=sys.stderr)
    return 0


def _cache_dir(args) -> Path:
    from casroa.cache_dirs import network_cache_dir

    return Path(args.cache_dir) if args.cache_dir else network_cache_dir()


def _check_writable(problem: Path, out: Path) -> None:
    """Refuse an output folder that cannot be written before any work is done (creating nothing)."""
    import os
    import tempfile

    if out.exists() and not out.is_dir():
        raise ProblemFileError(problem, "--out", "a folder (or a path where one can be made)", str(out),
                               detail="it is a file")
    if out.is_dir():
        try:
            with tempfile.NamedTemporaryFile(dir=out, prefix=".casroa-write-test-"):
                pass
        except OSError as exc:
            raise ProblemFileError(problem, "--out", "a writable folder", str(out),
                                   detail=f"{type(exc).__name__}: {exc.strerror or exc}") from None
        return
    parent = out.absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise ProblemFileError(problem, "--out", "a path where a folder can be made", str(out),
                               detail=f"{parent} is not a writable folder")


def _cmd_run(args) -> int:
    from casroa.report.output_folder import locked_output, mark_superseded

    args.started = time.perf_counter()  # the run's wall time, problem building and training included
    path = resolve_problem(args.problem)
    spec = load_problem(path, seed=args.seed)
    names = spec.estimators
    if args.estimators is not None:
        names = tuple(n.strip() for n in args.estimators.split(",") if n.strip())
        bad = [n for n in names if n not in ESTIMATORS]
        if bad or not names:
            raise ProblemFileError(path, "--estimators", f"a comma-separated list drawn from {list(ESTIMATORS)}",
                                   args.estimators)
    if args.jobs < 1:
        raise ProblemFileError(path, "--jobs", "an integer >= 1", args.jobs)
    if args.engine:
        spec = dataclasses.replace(spec, simulation=dataclasses.replace(spec.simulation, engine=args.engine))
    out = Path(args.out) if args.out else Path("results") / spec.name
    _check_writable(path, out)
    with locked_output(out):
        mark_superseded(out, spec.name)
        return _build_and_run(args, path, spec, names, out)


def _build_and_run(args, path, spec, names, out) -> int:
    from casroa.plots.roa import plot_loss

    bar = ProgressBar()

    def progress(label):
        bar.close()
        return bar

    try:
        problem = build_problem(spec, cache_dir=_cache_dir(args), retrain=args.retrain, jobs=args.jobs,
                                progress=progress)
    except KeyboardInterrupt as exc:
        bar.close()
        print("interrupted while building the problem; no results written", file=sys.stderr)
        return _exit_code(exc)
    bar.close()
    for v in problem.variants:
        if v.equilibrium is not None:  # a design that failed has none
            log.info("%s: x* = %s (offset %s)", v.name, v.equilibrium.x_star, v.equilibrium.offset)
    if problem.learning is not None:
        from casroa.nn.io import save_mlp

        save_mlp(problem.learning.mlp, out / "network")
        plot_loss(problem.learning.training, out / "loss.png")

    kind = args.backend or ("dask" if args.scheduler else "pool" if args.jobs > 1 else "inprocess")
    if args.scheduler and kind != "dask":
        raise ProblemFileError(path, "--scheduler", "to be used with --backend dask", args.scheduler)
    with make_backend(kind, jobs=args.jobs, scheduler=args.scheduler) as backend:
        return _run_estimates(args, spec, problem, names, out, bar, progress, backend)


def _run_estimates(args, spec, problem, names, out, bar, progress, backend) -> int:
    """Run and save the estimates, slice by slice; the caller owns the backend."""
    from casroa.report import markdown_table

    rc, summary, results = _estimate_slice(args, spec, problem, names, out, bar, progress, backend)
    if rc is None and spec.more_slices:
        rc, summary = _estimate_more_slices(args, problem, names, out, bar, progress, backend, summary, results)
    if rc is not None:
        return rc
    for name, block in (summary.get("controllers") or {problem.main.name: summary}).items():
        for w in block.get("warnings", []):
            print(f"casroa: warning ({spec.name}/{name}): {w}", file=sys.stderr)
    if getattr(args, "quiet", False):  # casroa bench prints its own line per problem
        return 0
    print(markdown_table(summary) if not spec.more_slices else (out / "table.md").read_text())
    print(f"run time {summary['machine']['run_wall_time_s']:.1f} s")
    written = ", ".join(str(out / f) for f in ("summary.json", "table.md", "roa.png"))
    extra = f", {out / 'slices'}/*/" if spec.more_slices else ""
    print(f"wrote {written}{extra}" + (f", {out / 'loss.png'}, {out / 'network.npz'}" if problem.learning else ""))
    return 0


def _estimate_more_slices(args, problem, names, out, bar, progress, backend, summary, results):
    """The simulation estimators again on each ``[[slice.also]]`` (into ``out/slices/<a>-<b>/``), the
    certificates' cuts by every slice, and the first slice's summary and table extended with both."""
    from casroa.problems.build import on_slice
    from casroa.report import markdown_table, to_json, write_text_atomic
    from casroa.report.slices import SIMULATED, certificate_slice_areas, slices_section

    spec = problem.spec
    simulated = [n for n in names if n in SIMULATED]
    slices, areas = [summary], []

    def cuts(p) -> dict:
        return {v.name: certificate_slice_areas(results[v.name], v.slice.indices)
                for v in p.variants if v.failure is None}

    areas.append(cuts(problem))
    folders = ["."] + [f"slices/{e.label}" for e in spec.more_slices]
    rc = None
    for i, extra in enumerate(spec.more_slices):
        sub = on_slice(problem, i)
        rc, sub_summary, _ = _estimate_slice(args, sub.spec, sub, simulated, out / "slices" / extra.label, bar,
                                             progress, backend)
        slices.append(sub_summary)
        areas.append(cuts(sub))
        if rc is not None:
            done = ", ".join(f"'{f}'" for f in folders[:i + 1])
            print(f"the {i + 1} slice(s) before it are complete in {out} ({done})", file=sys.stderr)
            break
    status = summary["status"] if rc is None else f"interrupted on slice {len(slices)} of {len(folders)}"
    summary = {**summary, "status": status, "slices": [
        {"states": s["settings"]["slice"]["states"], "folder": folder, "status": s["status"], "certificate_areas": a}
        for s, a, folder in zip(slices, areas, folders)]}
    summary["machine"]["run_wall_time_s"] = time.perf_counter() - args.started
    write_text_atomic(out / "summary.json", to_json(summary))
    write_text_atomic(out / "table.md", markdown_table(summary) + "\n" + slices_section(slices, areas))
    return rc, summary


def _estimate_slice(args, spec, problem, names, out, bar, progress, backend):
    """One slice's estimates, saved as each finishes: ``(None, summary, results)`` when done,
    ``(exit code, summary, results)`` when interrupted (what finished is saved)."""
    from casroa.plots.roa import plot_comparison, plot_roa
    from casroa.report import markdown_table, problem_summary, to_json, write_text_atomic
    from casroa.roa.figure_trajectories import figure_trajectories
    from casroa.runner import run_estimators

    out.mkdir(parents=True, exist_ok=True)
    results: dict[str, list] = {v.name: [] for v in problem.variants}
    estimates: dict[str, dict] = {v.name: {} for v in problem.variants}
    total = len(names) * len(problem.variants)  # a robust certificate per model counts as one more when it comes
    done = 0

    def save(status: str) -> dict:
        summary = problem_summary(problem, estimates=estimates, jobs=args.jobs, status=status,
                                  backend=backend.describe(), run_wall_time_s=time.perf_counter() - args.started)
        write_text_atomic(out / "summary.json", to_json(summary))
        write_text_atomic(out / "table.md", markdown_table(summary))
        return summary

    last_plot = [0.0]

    def plot(trajectories: bool) -> None:
        # The figure follows the estimates as they finish, redrawn at most every 5 s (a comparison
        # of four controllers takes about a second to draw); trajectories, simulated again for
        # it, only on the final one.
        if not trajectories and time.perf_counter() - last_plot[0] < 5.0:
            return
        last_plot[0] = time.perf_counter()
        shown = {v.name: figure_trajectories(v, results[v.name], spec.simulation, spec.plot_trajectories)
                 for v in problem.variants if v.failure is None} if trajectories else {}
        if len(problem.variants) == 1:
            plot_roa(problem.main, results[problem.main.name], out / "roa.png",
                     trajectories=shown.get(problem.main.name, ()), title_prefix=spec.name)
        else:
            plot_comparison(problem, results, out / "roa.png", trajectories=shown)

    summary = save(f"running: 0 of {total} estimates done")
    try:
        for variant_name, result in run_estimators(problem, names, jobs=args.jobs, backend=backend,
                                                   progress=progress, checkpoint_dir=out / "checkpoints",
                                                   resume=args.resume):
            bar.close()
            results[variant_name].append(result)
            estimates[variant_name][result.name] = result.summary()
            done += 1
            total = max(total, done)
            summary = save(f"running: {done} of {total} estimates done")
            plot(trajectories=False)
        plot(trajectories=True)
        summary = save("complete")
    except (KeyboardInterrupt, SystemError) as caught:
        exc = _interrupt_inside(caught)
        if exc is None:
            raise
        bar.close()
        summary = save(f"interrupted: {done} of {total} estimates done")
        print(f"interrupted; the {done} finished estimate(s) are saved in {out}", file=sys.stderr)
        return _exit_code(exc), summary, results
    return None, summary, results


def _cmd_bench(args) -> int:
    """Run every problem of a folder (default: the shipped benchmarks) and write the benchmark table."""
    from casroa.report import to_json, write_text_atomic
    from casroa.report.bench import bench_rows, bench_table

    folder = Path(args.folder) if args.folder else next(
        (d / "benchmarks" for d in problem_dirs() if (d / "benchmarks").is_dir()), Path("problems/benchmarks"))
    files = sorted(folder.glob("*.toml")) if folder.is_dir() else []
    if not files:
        raise ProblemFileError(folder, "", "a folder of problem files (*.toml)",
                               detail="no such folder" if not folder.is_dir() else "it holds no .toml file")
    if args.jobs < 1:
        raise ProblemFileError(folder, "--jobs", "an integer >= 1", args.jobs)
    specs = [load_problem(f) for f in files]  # every file is checked before any is run
    out = Path(args.out) if args.out else Path("results") / "benchmarks"
    for spec in specs:
        _check_writable(spec.path, out / spec.name)
    t0 = time.perf_counter()
    entries, status = [], "complete"
    for k, spec in enumerate(specs, 1):
        # The run command's own parser: every option of `casroa run` keeps its default here.
        run_args = build_parser().parse_args(
            ["run", str(spec.path), "--out", str(out / spec.name), "--jobs", str(args.jobs)]
            + (["--cache-dir", args.cache_dir] if args.cache_dir else []) + (["-v"] if args.verbose else []))
        run_args.quiet = True
        t1 = time.perf_counter()
        try:
            code = _cmd_run(run_args)
        except KeyboardInterrupt as exc:  # between two problems' estimates
            code = _exit_code(exc)
        if code != 0:
            status = f"interrupted during {spec.name}: {len(entries)} of {len(specs)} problems"
            print(f"casroa bench: interrupted during {spec.name}; the table below has the {len(entries)} problems "
                  "that finished", file=sys.stderr)
            break
        entries.append((spec.benchmark, json.loads((out / spec.name / "summary.json").read_text())))
        print(f"[{k}/{len(specs)}] {spec.name}: {time.perf_counter() - t1:.1f} s", file=sys.stderr)
    rows = bench_rows(entries)
    total = time.perf_counter() - t0
    shown = os.path.relpath(folder)  # no path of this machine in the table
    shown = shown if not shown.startswith("..") else folder.name
    machine = f"Python {platform.python_version()}, {os.cpu_count()} cores, --jobs {args.jobs}"
    text = bench_table(rows, total_s=total, machine=machine, folder=shown, status=status)
    write_text_atomic(out / "table.json", to_json({"rows": rows, "total_wall_time_s": total, "machine": machine,
                                                    "folder": shown, "status": status}))
    write_text_atomic(out / "table.md", text)
    if status != "complete":
        return code
    print(text)
    print(f"wrote {out / 'table.md'}, {out / 'table.json'} and one folder per problem (suite {total:.0f} s)")
    return 0


def _cmd_codegen(args) -> int:
    """Write self-contained C of the problem's closed loops (and network) into --out."""
    from casroa.compiled.export import export_problem

    path = resolve_problem(args.problem)
    spec = load_problem(path)
    problem = build_problem(spec, cache_dir=_cache_dir(args))
    for p in export_problem(problem, Path(args.out)):
        print(f"wrote {p}")
    return 0


def _cmd_report(args) -> int:
    """Rewrite table.md from a results folder's summary.json (no simulation)."""
    from casroa.report import markdown_table, write_text_atomic

    folder = Path(args.results)
    try:
        summary = json.loads((folder / "summary.json").read_text())
    except (OSError, ValueError) as exc:
        raise ProblemFileError(folder / "summary.json", "", "a summary.json written by casroa run",
                               detail=str(exc)) from None
    text = markdown_table(summary)
    if summary.get("slices"):
        from casroa.report.slices import slices_from_folder, slices_section

        try:
            text += "\n" + slices_section(*slices_from_folder(summary, folder))
        except (OSError, ValueError, KeyError) as exc:
            raise ProblemFileError(folder / "summary.json", "slices", "the slices' summaries beside it",
                                   detail=str(exc)) from None
    write_text_atomic(folder / "table.md", text)
    print(text)
    print(f"wrote {folder / 'table.md'} (from {folder / 'summary.json'})")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="casroa", description="Regions of attraction of controlled systems.")
    parser.add_argument("--version", action="version", version=f"casroa {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run a problem file and write its results")
    run.add_argument("problem", help="a problem file, or the name of a shipped problem (see `casroa list`)")
    run.add_argument("--out", help="output folder (default results/<problem name>)")
    run.add_argument("--estimators", help=f"comma-separated subset of {','.join(ESTIMATORS)} (default: the file's)")
    run.add_argument("--seed", type=int,
                     help="base seed of the random draws: sampling and the SOS checks (overrides problem.seed; "
                          "the converged set, rays and grid do not depend on it, nor does training)")
    run.add_argument("--jobs", type=int, default=1,
                     help="workers for the batch simulation: threads, or Dask LocalCluster processes (default 1)")
    run.add_argument("--backend", choices=BACKENDS,
                     help="where batches run (default: pool with --jobs > 1, dask with --scheduler, else inprocess)")
    run.add_argument("--scheduler", metavar="ADDRESS",
                     help="a running Dask scheduler, e.g. tcp://host:8786 (default with --backend dask: a "
                          "LocalCluster of --jobs processes)")
    run.add_argument("--engine", choices=ENGINES, help="override [simulation] engine: auto, compiled or casadi")
    run.add_argument("--resume", action="store_true",
                     help="continue an interrupted grid estimate from its checkpoint in OUT/checkpoints")
    run.add_argument("--retrain", action="store_true", help="retrain the learned model even if it is cached")
    run.add_argument("--cache-dir", default=None,
                     help="where trained networks are cached, by a hash of their inputs (default "
                          "$CASROA_NETWORK_CACHE or ~/.cache/casroa/networks)")
    run.add_argument("-v", "--verbose", action="store_true", help="log what is being done")
    run.set_defaults(func=_cmd_run)
    gen = sub.add_parser("codegen", help="write the problem's closed loops as self-contained C (libm only)")
    gen.add_argument("problem", help="a problem file, or the name of a shipped problem")
    gen.add_argument("--out", required=True, help="folder for the .c, .h and README.md")
    gen.add_argument("--cache-dir", default=None,
                     help="where trained networks are cached (default ~/.cache/casroa/networks)")
    gen.add_argument("-v", "--verbose", action="store_true", help="log what is being done")
    gen.set_defaults(func=_cmd_codegen)
    ben = sub.add_parser("bench", help="run every benchmark problem and write the table beside the peers' numbers")
    ben.add_argument("folder", nargs="?", help="a folder of problem files (default: the shipped problems/benchmarks)")
    ben.add_argument("--out", help="output folder (default results/benchmarks)")
    ben.add_argument("--jobs", type=int, default=2, help="worker threads for the simulations (default 2)")
    ben.add_argument("--cache-dir", default=None, help="where trained networks are cached")
    ben.add_argument("-v", "--verbose", action="store_true", help="log what is being done")
    ben.set_defaults(func=_cmd_bench)
    rep = sub.add_parser("report", help="rewrite a results folder's table.md from its summary.json")
    rep.add_argument("results", help="a folder written by casroa run")
    rep.set_defaults(func=_cmd_report)
    lst = sub.add_parser("list", help="list the shipped problems")
    lst.set_defaults(func=_cmd_list)
    return parser


def _terminate(signum, frame):
    raise Terminated()


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    verbose = getattr(args, "verbose", False)
    log.setLevel(logging.INFO if verbose else logging.WARNING)
    # dask.distributed logs every scheduler event at INFO and sets its loggers' level from its config
    # when first imported (here and in each worker process): quiet unless asked for.
    dask_logging = os.environ.get("DASK_LOGGING__DISTRIBUTED")
    os.environ["DASK_LOGGING__DISTRIBUTED"] = dask_logging or ("info" if verbose else "warning")
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        return args.func(args)
    except ProblemFileError as exc:
        print(f"casroa: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except CasroaError as exc:
        print(f"casroa: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    finally:
        signal.signal(signal.SIGTERM, previous)
        if dask_logging is None:
            os.environ.pop("DASK_LOGGING__DISTRIBUTED", None)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
