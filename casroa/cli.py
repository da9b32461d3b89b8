"""Command line: ``casroa run PROBLEM``, ``casroa bench [FOLDER]``, ``casroa codegen PROBLEM --out DIR``,
``casroa report DIR``, ``casroa list``, ``casroa --version``.

Thin by design: argv -> options -> one library call (:mod:`casroa.run`) -> progress bar, exit code.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
import time
from pathlib import Path

# Only light modules here: main() defers interrupts before the numerical libraries are imported
# (by the commands and the parser's registries), so a Ctrl-C during those imports lands too.
from casroa._version import __version__
from casroa.errors import CasroaError
from casroa.interrupts import check as check_interrupt
from casroa.interrupts import deferred_interrupts

log = logging.getLogger("casroa")

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130  # 128 + SIGINT, the shell's convention; SIGTERM gives 128 + 15


def _exit_code(exc: KeyboardInterrupt) -> int:
    """128 + the signal (the shell's convention): 130 for Ctrl-C, 143 for SIGTERM."""
    return 128 + getattr(exc, "signum", signal.SIGINT)


class ProgressBar:
    """A one-line text progress bar on stderr (only drawn on a terminal).

    A heartbeat thread redraws it every second while work is under way, so the elapsed time moves
    during a step that reports nothing for a while (one SDP solve, a compile); it can draw only when
    that step lets go of the GIL, as sleeping, numpy and the solvers' waits do.
    """

    HEARTBEAT_S = 1.0

    def __init__(self, stream=None):
        self.stream = sys.stderr if stream is None else stream
        self.enabled = self.stream.isatty()
        self.total = None
        self.done = 0
        self.label = ""
        self.context = ""  # who the work is for (the bench's problem, the controller): shown before the label
        self.note = ""
        self.unit = "trajectories"
        self.t0 = time.perf_counter()
        self.last_draw = 0.0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._beat = None

    def plan(self, total, label, unit: str = "trajectories"):
        with self._lock:
            self.total, self.label, self.done, self.t0, self.note = total, label, 0, time.perf_counter(), ""
            self.unit = unit
            self.last_draw = 0.0
            self._draw()
        if self.enabled and self._beat is None:
            self._beat = threading.Thread(target=self._heartbeat, name="casroa-progress", daemon=True)
            self._beat.start()

    def advance(self, n, note: str = ""):
        with self._lock:
            self.done += n
            self.note = note
            self._draw()

    def _heartbeat(self):
        while not self._stop.wait(self.HEARTBEAT_S):
            with self._lock:
                if self.label:
                    self.last_draw = 0.0
                    self._draw()

    def _draw(self):
        now = time.perf_counter()
        if not self.enabled or (now - self.last_draw < 0.2 and self.done != self.total):
            return  # a terminal redraw every chunk would be mostly noise
        self.last_draw = now
        el = now - self.t0
        label = self.context or self.label
        if self.total:
            frac = min(self.done / self.total, 1.0)
            bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
            text = f"\r{label:>9} [{bar}] {self.done}/~{self.total} {self.unit} {el:6.1f} s"
        else:
            text = f"\r{label:>9} {self.done} {self.unit} {el:6.1f} s"
        if self.note:
            text += f"  {self.note}"
        self.stream.write(text + "\x1b[K")  # clear what a longer line before left
        self.stream.flush()

    def close(self):
        with self._lock:
            if self.enabled and self.label:
                self.last_draw = 0.0
                self._draw()
                self.stream.write("\n")
                self.stream.flush()
            self.label = ""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.shutdown()

    def shutdown(self):
        """Close the bar and stop its heartbeat."""
        self.close()
        self._stop.set()
        if self._beat is not None:
            self._beat.join()
            self._beat = None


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
    from casroa.problems import load_problem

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


def _bar_factory(bar: ProgressBar):
    def progress(label):
        bar.close()
        bar.context = label
        return bar

    return progress


def _interrupted(exc, bar: ProgressBar) -> int:
    bar.close()
    print(exc.message, file=sys.stderr)
    return _exit_code(exc.__cause__ if isinstance(exc.__cause__, KeyboardInterrupt) else exc)


def _cmd_run(args) -> int:
    from casroa.problems import load_problem
    from casroa.run import RunInterrupted, run_problem

    path = resolve_problem(args.problem)
    spec = load_problem(path, seed=args.seed)
    names = None if args.estimators is None else [n.strip() for n in args.estimators.split(",") if n.strip()]
    out = Path(args.out) if args.out else Path("results") / spec.name
    with ProgressBar() as bar:  # its heartbeat stops with the command
        try:
            report = run_problem(spec, out, estimators=names, jobs=args.jobs, backend=args.backend,
                                 scheduler=args.scheduler, engine=args.engine, resume=args.resume, retrain=args.retrain,
                                 cache_dir=_cache_dir(args), progress=_bar_factory(bar))
        except RunInterrupted as exc:
            return _interrupted(exc, bar)
        bar.close()
        for name, w in report.warnings:
            print(f"casroa: warning ({spec.name}/{name}): {w}", file=sys.stderr)
        print(report.table)
        print(f"run time {report.summary['machine']['run_wall_time_s']:.1f} s")
        written = ", ".join(str(out / f) for f in ("summary.json", "table.md", "roa.png"))
        extra = f", {out / 'slices'}/*/" if spec.more_slices else ""
        learned = f", {out / 'loss.png'}, {out / 'network.npz'}" if report.problem.learning else ""
        print(f"wrote {written}{extra}{learned}")
        return 0


def _cmd_bench(args) -> int:
    """Run every problem of a folder (default: the shipped benchmarks) and write the benchmark table."""
    from casroa.run import RunInterrupted, run_benchmarks

    folder = Path(args.folder) if args.folder else next(
        (d / "benchmarks" for d in problem_dirs() if (d / "benchmarks").is_dir()), Path("problems/benchmarks"))
    out = Path(args.out) if args.out else Path("results") / "benchmarks"
    with ProgressBar() as bar:  # its heartbeat stops with the command

        def finished(k, n, name, seconds):
            bar.close()
            print(f"[{k}/{n}] {name}: {seconds:.1f} s", file=sys.stderr)

        try:
            bench = run_benchmarks(folder, out, jobs=args.jobs, cache_dir=args.cache_dir, progress=_bar_factory(bar),
                                   on_problem=finished)
        except RunInterrupted as exc:
            return _interrupted(exc, bar)
        print(bench.text)
        print(f"wrote {out / 'table.md'}, {out / 'table.json'} and one folder per problem "
              f"(suite {bench.total_wall_time_s:.0f} s)")
        return 0


def _cmd_codegen(args) -> int:
    """Write self-contained C of the problem's closed loops (and network) into --out."""
    from casroa.compiled.export import export_problem
    from casroa.problems import build_problem, load_problem

    path = resolve_problem(args.problem)
    spec = load_problem(path)
    problem = build_problem(spec, cache_dir=_cache_dir(args))
    for p in export_problem(problem, Path(args.out)):
        print(f"wrote {p}")
    return 0


def _cmd_report(args) -> int:
    """Rewrite table.md from a results folder's summary.json (no simulation)."""
    from casroa.run import rewrite_table

    folder = Path(args.results)
    print(rewrite_table(folder))
    print(f"wrote {folder / 'table.md'} (from {folder / 'summary.json'})")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from casroa.backends import BACKENDS
    from casroa.estimators import ESTIMATORS
    from casroa.simulate.settings import ENGINES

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


def main(argv=None) -> int:
    dask_logging = os.environ.get("DASK_LOGGING__DISTRIBUTED")
    # One OpenBLAS thread unless asked otherwise, set before numpy loads it: casroa's matrices are
    # small, and OpenBLAS threads spinning between calls halved the speed of two proofs run side by
    # side (the robust certificate of the payload plant: 103-108 s each, against 53-55 s).
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    try:
        with deferred_interrupts() as request:  # Ctrl-C and SIGTERM land between steps (casroa.interrupts)
            parser = build_parser()  # imports the registries: CasADi and the rest
            args = parser.parse_args(argv)
            logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
            verbose = getattr(args, "verbose", False)
            log.setLevel(logging.INFO if verbose else logging.WARNING)
            # dask.distributed logs every scheduler event at INFO and sets its loggers' level from its
            # config when first imported (here and in each worker process): quiet unless asked for.
            os.environ["DASK_LOGGING__DISTRIBUTED"] = dask_logging or ("info" if verbose else "warning")
            check_interrupt()
            code = args.func(args)
        # Checked once the handlers are restored, so no signal falls between this test and them.
        if code == 0 and request is not None and request.signum is not None:
            # The signal came after the last safe point: all is written, but it was not ignored.
            print("casroa: interrupted after the work had finished; everything is written", file=sys.stderr)
            return 128 + request.signum
        return code
    except CasroaError as exc:  # a ProblemFileError names the file and the key
        print(f"casroa: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:  # a folder that cannot be written, a full disk: the environment, not casroa
        where = f" {exc.filename}" if exc.filename else ""
        print(f"casroa: error: cannot write or read{where}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt as exc:  # outside a run (starting, loading, building, codegen): nothing to keep
        print("casroa: interrupted", file=sys.stderr)
        return _exit_code(exc)
    finally:
        if dask_logging is None:
            os.environ.pop("DASK_LOGGING__DISTRIBUTED", None)


def _flush() -> None:
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass


def _exit_on_late_signals() -> None:
    """Before :func:`main` has anything to keep, or after it has returned and everything is
    written: a signal then (the interpreter's start, or its shutdown: threads joined, worker pools
    closed, modules torn down, a second or more) ends the process at once with 128 + the signal,
    not by the default action (-15 for SIGTERM) and never ignored."""
    def now(signum, frame):
        _flush()
        os._exit(128 + signum)

    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, now)


def entry() -> None:
    """The ``casroa`` command: :func:`main`, then its exit code.  The handlers of
    :func:`_exit_on_late_signals` are set first, so that outside :func:`main`'s own (which restore
    them, not the default action) a signal still ends the process with 128 + the signal.  The
    process ends with ``os._exit`` once the output is flushed: the interpreter's finalization
    (which puts the default actions back while CasADi's and torch's libraries unload, a window in
    which SIGINT ended a run with -2, measured) has nothing left to do, everything being written
    and every worker ended by the run itself."""
    _exit_on_late_signals()
    code = main()
    _flush()
    os._exit(code)


if __name__ == "__main__":  # pragma: no cover
    entry()
