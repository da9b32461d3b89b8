"""The CLI's bar is never silent for long: provers report their steps, a heartbeat moves the clock
during a step that reports nothing, and `casroa bench` names the problem running."""

import io
import re
import sys
import time
from pathlib import Path

import pytest

from casroa import cli
from casroa.progress import reporting, step

ROOT = Path(__file__).resolve().parent.parent


class Terminal(io.StringIO):
    """A stand-in for a terminal that records when each piece of text was written."""

    def __init__(self):
        super().__init__()
        self.writes = []

    def isatty(self):
        return True

    def write(self, text):
        self.writes.append((time.monotonic(), text))
        return super().write(text)


def test_a_step_reports_only_where_a_hook_is_current():
    seen = []

    class Hook:
        def plan(self, total, label, unit="trajectories"):
            pass

        def advance(self, n, note=""):
            seen.append((n, note))

    step("nobody listens")
    with reporting(Hook()):
        step("lambda degree 1")
    step("nobody again")
    assert seen == [(1, "lambda degree 1")]


def test_no_prover_is_silent_for_more_than_five_seconds(tmp_path, monkeypatch):
    """A multiplier degree made slow (5.5 s in one solve): the heartbeat redraws meanwhile, and the
    prover's own steps are named on the bar."""
    import casroa.certificates.quadratic_sos.estimator as sos_estimator

    real = sos_estimator.solve_program
    slept = []

    def slow(*args, **kwargs):
        if not slept:
            slept.append(time.monotonic())
            time.sleep(5.5)
        return real(*args, **kwargs)

    monkeypatch.setattr(sos_estimator, "solve_program", slow)
    term = Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    problem = ROOT / "problems" / "benchmarks" / "van_der_pol_mu1.toml"
    assert cli.main(["run", str(problem), "--out", str(tmp_path / "out"), "--estimators", "sos,interval"]) == 0
    times = [t for t, _ in term.writes]
    assert max(b - a for a, b in zip(times, times[1:])) < 5.0
    during = [text for t, text in term.writes if slept[0] + 1 < t < slept[0] + 5]
    assert len(during) >= 3 and all("sos" in text for text in during if text.startswith("\r"))
    text = term.getvalue()
    assert "lambda degree 1" in text and re.search(r"interval \d+ steps", text)
    assert "converged set" in text  # the proof while the problem is built is shown too


@pytest.mark.slow
def test_bench_names_the_problem_running(tmp_path, monkeypatch):
    folder = tmp_path / "suite"
    folder.mkdir()
    text = (ROOT / "problems" / "benchmarks" / "van_der_pol_mu1.toml").read_text()
    text = text.replace('"lyapunov", "validated", ', "")  # the two longest estimators: the bar is the same for all
    (folder / "vdp.toml").write_text(text.replace("n_samples = 90000", "n_samples = 3000"))
    term = Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    assert cli.main(["bench", str(folder), "--out", str(tmp_path / "out"), "--jobs", "1"]) == 0
    assert "[1/1] van_der_pol_mu1: sos" in term.getvalue() and "[1/1] van_der_pol_mu1: volume" in term.getvalue()
