"""Interrupts land between steps: the handler records, `check` raises; a real CLI run killed at
random moments always ends with 128 + signal and a summary that is not left 'running'."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from casroa.interrupts import Interrupted, check, deferred_interrupts, requested

ROOT = Path(__file__).resolve().parent.parent


def test_a_signal_is_recorded_and_raised_only_at_check():
    before = signal.getsignal(signal.SIGTERM)
    check()  # outside: nothing pending, nothing happens
    with deferred_interrupts():
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.01)  # the handler runs at the next bytecode: it only records
        assert requested() == signal.SIGTERM
        with pytest.raises(Interrupted) as info:
            check()
        assert info.value.signum == signal.SIGTERM and isinstance(info.value, KeyboardInterrupt)
    assert signal.getsignal(signal.SIGTERM) is before and requested() is None


def test_a_second_signal_of_the_same_kind_raises_at_once():
    with deferred_interrupts():
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.01)
        with pytest.raises(Interrupted) as info:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.5)
        assert info.value.signum == signal.SIGINT


def test_ipopt_no_longer_swallows_the_interrupt():
    """CasADi's IPOPT turned a Ctrl-C during the solve into a normal return ("NonIpopt_Exception_Thrown"); now
    the solve finishes and the request waits for the next check."""
    import threading

    import casadi as ca

    n = 400
    x = ca.SX.sym("x", n)
    f = ca.sum1(100 * (x[1:] - x[:-1] ** 2) ** 2 + (1 - x[:-1]) ** 2)  # Rosenbrock: many iterations
    solver = ca.nlpsol("s", "ipopt", {"x": x, "f": f},
                       {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": 3000})
    with deferred_interrupts():
        timer = threading.Timer(0.05, os.kill, (os.getpid(), signal.SIGINT))
        t0 = time.perf_counter()
        timer.start()
        solver(x0=np.full(n, -1.2))
        took = time.perf_counter() - t0
        timer.join()
        assert took > 0.05, "the solve ended before the signal: the test proves nothing"
        assert solver.stats()["success"]  # without the deferral: "NonIpopt_Exception_Thrown" at 0.05 s
        with pytest.raises(Interrupted):
            check()


@pytest.mark.slow
def test_thirty_random_kills_end_with_the_right_code_and_no_summary_left_running(tmp_path):
    text = (ROOT / "problems" / "benchmarks" / "van_der_pol_mu1.toml").read_text()
    problem = tmp_path / "vdp.toml"
    problem.write_text(text.replace("n_samples = 90000", "n_samples = 20000"))
    cmd = [sys.executable, "-m", "casroa.cli", "run", str(problem), "--estimators", "rays,sos,interval,volume"]
    # The kills land anywhere in a run: before 60 % of the time a whole run alone takes here (about
    # 4.5 s today; two side by side are slower, and one whose partner was killed runs alone), so a
    # faster casroa does not leave late kills after the end.
    t0 = time.monotonic()
    assert subprocess.run(cmd + ["--out", str(tmp_path / "whole")], stdout=subprocess.DEVNULL,
                          stderr=subprocess.DEVNULL, timeout=300).returncode == 0
    span = 0.6 * (time.monotonic() - t0)
    rng = np.random.default_rng(7)
    kills = [(float(rng.uniform(0.2, span)), (signal.SIGINT, signal.SIGTERM)[k % 2]) for k in range(30)]
    outcomes = []
    for pair in range(0, len(kills), 2):  # two at a time: the machine's two cores
        procs = []
        for k in (pair, pair + 1):
            out = tmp_path / f"run{k}"
            p = subprocess.Popen(cmd + ["--out", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                 text=True)
            procs.append((k, out, p, time.monotonic()))
        for k, out, p, t0 in sorted(procs, key=lambda e: kills[e[0]][0]):
            at, sig = kills[k]
            time.sleep(max(0.0, t0 + at - time.monotonic()))
            killed = p.poll() is None
            if killed:
                p.send_signal(sig)
            outcomes.append((k, out, p, sig, killed))
        for k, out, p, sig, killed in outcomes[-2:]:
            _, err = p.communicate(timeout=120)
            assert killed, f"run {k} ended before its kill at {kills[k][0]:.1f} s"
            assert p.returncode == 128 + sig, (k, kills[k], p.returncode, err[-2000:])
            assert "Traceback" not in err, (k, err[-2000:])
            assert not (out / ".casroa.lock").exists()
            if (out / "summary.json").exists():
                status = json.loads((out / "summary.json").read_text())["status"]
                assert not status.startswith("running"), (k, status)
    assert len(outcomes) == 30


def _children(pid: int) -> set[int]:
    out = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out |= {int(c) for c in (task / "children").read_text().split()}
        except OSError:
            pass
    return out


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="reads the process tree from /proc")
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_an_interrupt_while_workers_prove_ends_them_too(tmp_path, sig):
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "casroa.cli", "run", str(ROOT / "problems" / "benchmarks" / "pendulum_linear.toml"),
           "--jobs", "2", "--estimators", "sos,robust", "--out", str(out)]
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    workers: set[int] = set()
    while len(workers) < 2 and time.monotonic() - t0 < 60 and p.poll() is None:
        time.sleep(0.2)
        workers = _children(p.pid)
    assert len(workers) >= 2, "the provers' workers never started"
    time.sleep(1.0)
    p.send_signal(sig)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 128 + sig, err[-2000:]
    assert "Traceback" not in err, err[-2000:]
    time.sleep(0.5)
    alive = [w for w in workers if Path(f"/proc/{w}").exists() and "casroa" in Path(f"/proc/{w}/cmdline").read_text()]
    assert not alive, f"workers {alive} outlived the run"
    assert not (out / ".casroa.lock").exists()
    assert not json.loads((out / "summary.json").read_text())["status"].startswith("running")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_outside_the_run_ends_the_command_with_128_plus_it(sig):
    """Before main() has anything to keep or after it has written everything (the interpreter's
    start and shutdown), the command's handlers end it with 128 + the signal, not the default
    action (-2, -15) and not ignored."""
    code = ("import os, signal, time\n"
            "from casroa.cli import _exit_on_late_signals\n"
            "_exit_on_late_signals()\n"
            f"os.kill(os.getpid(), {int(sig)})\n"
            "time.sleep(30)\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 128 + sig, (p.returncode, p.stderr[-500:])
    # The command itself ends with main()'s code, through os._exit once its output is flushed.
    p = subprocess.run([sys.executable, "-m", "casroa.cli", "list"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and "van_der_pol_mu1" in p.stdout
