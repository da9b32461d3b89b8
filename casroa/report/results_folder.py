"""A run's results folder: one writer at a time, no older summary left claiming to be current, and
every file written whole (to a temporary name, then renamed)."""

from __future__ import annotations

import contextlib
import os
import time
from pathlib import Path

from casroa.atomic import write_text_atomic
from casroa.errors import CasroaError, ProblemFileError
from casroa.jsonable import dumps, loads

__all__ = ["OutputFolderBusy", "ResultsFolder", "locked_output", "mark_superseded"]

LOCK_NAME = ".casroa.lock"


class OutputFolderBusy(CasroaError):
    """Another live casroa process holds the folder's lock."""


def _start_time(pid: int) -> str:
    """The process's start time in clock ticks since boot (Linux ``/proc``; "" elsewhere): with
    the pid it names one process, where a pid alone may have been reused since."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return ""
    return stat.rsplit(")", 1)[-1].split()[19]  # field 22; the name before ")" may hold spaces


def _alive(pid: int, start: str = "") -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # it exists, owned by someone else
        pass
    now = _start_time(pid) if start else ""
    return not now or now == start


@contextlib.contextmanager
def locked_output(out: Path):
    """Hold ``out/.casroa.lock`` (created exclusively, holding the pid and the process's start time)
    for the duration of a run.

    A lock whose process is gone (a run killed with SIGKILL), or whose pid now names a process
    started later (the pid was reused), is taken over.  A folder made here and
    left empty (the run failed before writing anything) is removed again."""
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    lock = out / LOCK_NAME
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            break
        except FileExistsError:
            try:
                words = lock.read_text().split()
                pid, start = int(words[0]), (words[1] if len(words) > 1 else "")
            except (OSError, ValueError, IndexError):
                pid, start = 0, ""
            if pid and _alive(pid, start) and pid != os.getpid():
                raise OutputFolderBusy(f"another casroa run (pid {pid}) is writing to {out}; wait for it to finish "
                                       "or choose another --out") from None
            lock.unlink(missing_ok=True)  # stale: its process is gone
    else:  # pragma: no cover - two takeovers raced
        raise OutputFolderBusy(f"could not take the lock {lock}")
    try:
        os.write(fd, f"{os.getpid()} {_start_time(os.getpid())}\n".encode())
        os.close(fd)
        yield
    finally:
        lock.unlink(missing_ok=True)
        if created and not any(out.iterdir()):
            out.rmdir()


def mark_superseded(out: Path, problem_name: str) -> None:
    """Every existing ``summary.json`` in ``out`` and its ``slices/*/`` is marked as replaced by the
    run now starting, so neither an interrupted new run nor one with other slices leaves an older,
    'complete' summary standing as if it were its own."""
    for path in [out / "summary.json", *sorted(out.glob("slices/*/summary.json"))]:
        _mark(path, problem_name)


def _mark(path: Path, problem_name: str) -> None:
    try:
        summary = loads(path.read_text())
    except (OSError, ValueError):
        return
    if not isinstance(summary, dict):
        return
    summary["status"] = (f"superseded: a run of '{problem_name}' started at "
                         f"{time.strftime('%Y-%m-%d %H:%M:%S')} and has not finished")
    write_text_atomic(path, dumps(summary, indent=2) + "\n")


class ResultsFolder:
    """Where one run writes: ``summary.json``, ``table.md``, ``roa.png``, the network and its loss,
    ``checkpoints/`` of resumable estimators, and ``slices/<a>-<b>/`` for more slices."""

    def __init__(self, path):
        self.path = Path(path)

    def check_writable(self, problem_path) -> None:
        """Refuse a folder that cannot be written before any work is done (creating nothing)."""
        import tempfile

        out = self.path
        if out.exists() and not out.is_dir():
            raise ProblemFileError(problem_path, "--out", "a folder (or a path where one can be made)", str(out),
                                   detail="it is a file")
        if out.is_dir():
            try:
                with tempfile.NamedTemporaryFile(dir=out, prefix=".casroa-write-test-"):
                    pass
            except OSError as exc:
                raise ProblemFileError(problem_path, "--out", "a writable folder", str(out),
                                       detail=f"{type(exc).__name__}: {exc.strerror or exc}") from None
            return
        parent = out.absolute().parent
        while not parent.exists():
            parent = parent.parent
        if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
            raise ProblemFileError(problem_path, "--out", "a path where a folder can be made", str(out),
                                   detail=f"{parent} is not a writable folder")

    def check_owner(self, problem_path, problem_name: str) -> None:
        """Refuse a folder that holds another problem's results: a folder is only ever replaced by a
        run of the same problem (a summary that cannot be read is no one's, and is replaced)."""
        try:
            owner = loads((self.path / "summary.json").read_text())["problem"]["name"]
        except (OSError, ValueError, KeyError, TypeError):
            return
        if owner != problem_name:
            raise ProblemFileError(problem_path, "--out", f"a folder for the results of '{problem_name}'",
                                   str(self.path), detail=f"it holds the results of '{owner}'; choose another "
                                   "--out, or remove that folder first")

    def lock(self):
        """Hold the folder's lock for the duration of a run (see :func:`locked_output`)."""
        return locked_output(self.path)

    def mark_superseded(self, problem_name: str) -> None:
        mark_superseded(self.path, problem_name)

    def sub(self, relative: str) -> "ResultsFolder":
        return ResultsFolder(self.path / relative)

    @property
    def figure(self) -> Path:
        return self.path / "roa.png"

    @property
    def checkpoints(self) -> Path:
        return self.path / "checkpoints"

    def write_summary(self, summary) -> None:
        from casroa.report.summary import to_json

        write_text_atomic(self.path / "summary.json", to_json(summary))

    def write_table(self, text: str) -> None:
        write_text_atomic(self.path / "table.md", text)

    def write_network(self, learning) -> None:
        """The trained network (``network.npz`` + ``network.json``) and its loss curves (``loss.png``)."""
        from casroa.nn.io import save_mlp
        from casroa.plots.roa import plot_loss

        save_mlp(learning.mlp, self.path / "network")
        plot_loss(learning.training, self.path / "loss.png")

