"""A run's output folder: one writer at a time, and no older summary left claiming to be current."""

from __future__ import annotations

import contextlib
import json
import os
import time
from pathlib import Path

from casroa.errors import CasroaError
from casroa.atomic import write_text_atomic

__all__ = ["OutputFolderBusy", "locked_output", "mark_superseded"]

LOCK_NAME = ".casroa.lock"


class OutputFolderBusy(CasroaError):
    """Another live casroa process holds the folder's lock."""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # it exists, owned by someone else
        return True
    return True


@contextlib.contextmanager
def locked_output(out: Path):
    """Hold ``out/.casroa.lock`` (created exclusively, holding the pid) for the duration of a run.

    A lock whose process is gone (a run killed with SIGKILL) is taken over.  A folder made here and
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
                pid = int(lock.read_text().strip() or 0)
            except (OSError, ValueError):
                pid = 0
            if pid and _alive(pid) and pid != os.getpid():
                raise OutputFolderBusy(f"another casroa run (pid {pid}) is writing to {out}; wait for it to finish "
                                       "or choose another --out") from None
            lock.unlink(missing_ok=True)  # stale: its process is gone
    else:  # pragma: no cover - two takeovers raced
        raise OutputFolderBusy(f"could not take the lock {lock}")
    try:
        os.write(fd, f"{os.getpid()}\n".encode())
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
        summary = json.loads(path.read_text())
    except (OSError, ValueError):
        return
    if not isinstance(summary, dict):
        return
    summary["status"] = (f"superseded: a run of '{problem_name}' started at "
                         f"{time.strftime('%Y-%m-%d %H:%M:%S')} and has not finished")
    write_text_atomic(path, json.dumps(summary, indent=2) + "\n")
