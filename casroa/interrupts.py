"""Interrupts that land where it is safe: Ctrl-C and SIGTERM only record a request, and the long
loops (simulation pieces, proof shells and boxes, SOS degrees and starts, training epochs, the
estimators of a run, the problems of a bench) call :func:`check` between their steps, which
raises :class:`Interrupted` there, in plain Python.

Why not raise from the handler, as Python does by default: the handler then runs at an arbitrary
bytecode, also inside CasADi's SWIG callbacks, where the exception was swallowed (the run ended
with exit 0) or aborted the process (exit -6); and IPOPT, through CasADi, turns it into a
"user requested stop" and returns normally, so a run went on to "complete".

A second signal of the same kind, while a request is pending, raises at once (the escape hatch
when a step runs too long).  The one piece of process-wide state is the handler's record, because
a signal is process-wide: it exists only inside :func:`deferred_interrupts`, and without it
:func:`check` does nothing and Python's own Ctrl-C applies (the library, used from a notebook).
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager

__all__ = ["Interrupted", "check", "deferred_interrupts", "requested"]


class Interrupted(KeyboardInterrupt):
    """An interrupt taken at a safe point: ``signum`` is the signal (SIGINT 2, SIGTERM 15); the
    shell's exit code is ``128 + signum``."""

    def __init__(self, signum: int = signal.SIGINT):
        super().__init__(f"interrupted by signal {int(signum)}")
        self.signum = int(signum)


class _Request:
    """The handler's record: the first signal received, if any."""

    def __init__(self):
        self.signum: int | None = None

    def handle(self, signum, frame):
        if self.signum == signum:  # the second one: do not wait for a safe point
            raise Interrupted(signum)
        self.signum = signum if self.signum is None else self.signum


_active: list[_Request] = []  # the record of the innermost deferred_interrupts, if any


def requested() -> int | None:
    """The signal received and not yet acted on, or None."""
    return _active[-1].signum if _active else None


def check() -> None:
    """Raise :class:`Interrupted` if a signal was received: call it between steps of long work."""
    if _active and _active[-1].signum is not None:
        raise Interrupted(_active[-1].signum)


@contextmanager
def deferred_interrupts(signals=(signal.SIGINT, signal.SIGTERM)):
    """Within it, the ``signals`` only set the request that :func:`check` acts on (main thread
    only; elsewhere it changes nothing)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    request = _Request()
    previous = {s: signal.signal(s, request.handle) for s in signals}
    _active.append(request)
    try:
        yield request
    finally:
        _active.remove(request)
        for s, handler in previous.items():
            signal.signal(s, handler)
