"""The library run: ``casroa.run_problem`` does what ``casroa run`` does, in one call."""

import json
from pathlib import Path

import numpy as np
import pytest

import casroa
from casroa import cli
from casroa.certificates import Certificate, CertificateStatus

ROOT = Path(__file__).resolve().parent.parent
VDP = ROOT / "problems" / "van_der_pol_reversed.toml"


def _numbers(summary: dict) -> dict:
    """The summary without what differs between two runs of the same problem (times, status text)."""
    out = json.loads(json.dumps(summary))
    out.pop("machine")
    for block in [out, *out.get("controllers", {}).values()]:
        for e in block.get("estimates", {}).values():
            e.pop("wall_time_s", None)
        if block.get("converged_set"):
            block["converged_set"].pop("proof_time_s", None)
    out["settings"]["converged_set"].pop("proof_time_s", None)
    return out


def test_run_problem_writes_the_three_files_the_cli_writes(tmp_path, capsys):
    report = casroa.run_problem(VDP, out=tmp_path / "lib", estimators=["rays", "grid", "interval"])
    assert cli.main(["run", str(VDP), "--out", str(tmp_path / "cli"), "--estimators", "rays,grid,interval"]) == 0
    for name in ("summary.json", "table.md", "roa.png"):
        assert (tmp_path / "lib" / name).is_file() and (tmp_path / "cli" / name).is_file(), name
    lib = json.loads((tmp_path / "lib" / "summary.json").read_text())
    assert _numbers(lib) == _numbers(json.loads((tmp_path / "cli" / "summary.json").read_text()))
    assert report.status == "complete" and _numbers(report.summary) == _numbers(lib)
    assert (tmp_path / "lib" / "table.md").read_text() == report.table
    assert (tmp_path / "cli" / "table.md").read_text() in capsys.readouterr().out  # the CLI prints its table
    assert not list((tmp_path / "lib").glob(".*"))  # no lock, no temporary file left


def test_run_problem_without_a_folder_writes_nothing_and_returns_certificates(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    report = casroa.run_problem(VDP, estimators=["rays", "interval"])
    assert list(tmp_path.iterdir()) == [] and report.out is None
    (converged, interval) = report.certificates["main"]
    assert isinstance(interval, Certificate) and interval.name == "interval"
    assert converged.name == "converged_set" and converged.status is CertificateStatus.PROVEN
    assert interval.proven and interval.level > converged.level
    area = report.summary["estimates"]["interval"]["area"]
    assert area == pytest.approx(interval.area(report.problem.main.slice), rel=1e-12)
    # The exported certificate re-evaluated from its JSON alone: the same set.
    V = json.loads(json.dumps(interval.export()))["V"]
    assert V["state_order"] == ["x1", "x2"]
    X = np.random.default_rng(0).uniform(-3, 3, size=(500, 2))
    d = X - np.array(V["shift"])
    vals = sum(c * np.prod(d ** np.array(m), axis=1) for m, c in zip(V["monomials"], V["coefficients"]))
    assert np.array_equal(vals <= interval.level, interval.contains(X))
    # The converged set is exported the same way, beside the fields that say how it was proven.
    block = json.loads(json.dumps(report.summary))["settings"]["converged_set"]
    exported = block["certificate"]
    assert exported["status"] == "proven" and exported["level"] == block["level"] == converged.level
    d = X - np.array(exported["V"]["shift"])
    vals = sum(c * np.prod(d ** np.array(m), axis=1) for m, c in zip(exported["V"]["monomials"],
                                                                    exported["V"]["coefficients"]))
    assert np.array_equal(vals <= exported["level"], converged.contains(X))


def test_bad_arguments_are_refused_before_any_work(tmp_path, capsys):
    with pytest.raises(casroa.ProblemFileError, match="--estimators"):
        casroa.run_problem(VDP, out=tmp_path / "o", estimators=["rays", "bogus"])
    with pytest.raises(casroa.ProblemFileError, match="--jobs"):
        casroa.run_problem(VDP, out=tmp_path / "o", jobs=0)
    # An estimator chosen on the command line meets the checks the file's own list meets.
    with pytest.raises(casroa.ProblemFileError) as info:
        casroa.run_problem(VDP, out=tmp_path / "o", estimators=["volume"])
    assert info.value.key == "estimators.volume.domain"
    assert cli.main(["run", str(VDP), "--out", str(tmp_path / "o"), "--estimators", "volume"]) == 2
    err = capsys.readouterr().err
    assert "van_der_pol_reversed.toml: key 'estimators.volume.domain'" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


def test_an_interrupt_saves_what_finished_and_raises_with_the_report(tmp_path, monkeypatch):
    import dataclasses

    from casroa.estimators import ESTIMATORS

    def interrupted(ctx):
        raise KeyboardInterrupt

    monkeypatch.setitem(ESTIMATORS, "grid", dataclasses.replace(ESTIMATORS["grid"], run=interrupted))
    with pytest.raises(casroa.RunInterrupted) as info:
        casroa.run_problem(VDP, out=tmp_path / "o", estimators=["rays", "grid"])
    assert isinstance(info.value, KeyboardInterrupt) and isinstance(info.value.__cause__, KeyboardInterrupt)
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["status"] == "interrupted: 1 of 2 estimates done" and set(summary["estimates"]) == {"rays"}
    assert info.value.report.status == summary["status"] and "saved in" in info.value.message


def _small_pendulum(tmp_path) -> Path:
    text = (ROOT / "problems" / "benchmarks" / "pendulum_linear.toml").read_text()
    path = tmp_path / "pendulum.toml"
    path.write_text(text.replace("n_samples = 90000", "n_samples = 4000")
                    .replace('run = ["sos", "interval", "robust", "volume"]', 'run = ["interval", "robust", "volume"]')
                    .replace("[estimators.sos]", "[estimators.robust]\nmax_level = 0.5\ntolerance = 1.0\nn_starts = 4\n"
                                                 "n_check_points = 2000\n\n[estimators.sos]"))
    return path


def _without_times(o):
    if isinstance(o, dict):
        return {k: _without_times(v) for k, v in o.items() if "time" not in k and k != "machine"}
    return [_without_times(v) for v in o] if isinstance(o, list) else o


def _counted_pools(monkeypatch) -> list:
    """From now on, each ForkedWorkers pool made is recorded as (tasks, workers)."""
    from casroa import backends

    pools = []
    made = backends.ForkedWorkers.__init__

    def counting(self, tasks, workers):
        pools.append((len(tasks), workers))
        made(self, tasks, workers)

    monkeypatch.setattr(backends.ForkedWorkers, "__init__", counting)
    return pools


def test_provers_run_in_worker_processes_with_jobs_and_give_the_same_files(tmp_path, monkeypatch):
    problem = _small_pendulum(tmp_path)
    one = casroa.run_problem(problem, tmp_path / "one", jobs=1)
    pools = _counted_pools(monkeypatch)
    two = casroa.run_problem(problem, tmp_path / "two", jobs=2)
    assert pools == [(2, 2)]  # interval and robust: proven beside the run, in two workers
    assert _without_times(two.summary) == _without_times(one.summary)
    assert list(two.summary["estimates"]) == list(one.summary["estimates"])  # the same order in the file
    assert [c.name for c in two.certificates[two.problem.main.name]] == \
        [c.name for c in one.certificates[one.problem.main.name]]
    # The volume estimator (after the provers, in the run) measured the workers' certificates.
    measured = two.summary["estimates"]["volume"]["certificates"]
    assert {"interval", "robust"} <= set(measured) and measured == one.summary["estimates"]["volume"]["certificates"]
    assert (tmp_path / "two" / "table.md").read_text().count("proven") >= 2


def test_a_worker_whose_proof_fails_is_proven_again_in_the_run_with_the_real_error(tmp_path, monkeypatch):
    from casroa import provers

    problem = _small_pendulum(tmp_path)
    real = provers._run_part
    failed = []  # filled in the run's process: the workers' task list was made (forked) with the patch in place
    monkeypatch.setattr(provers, "_run_part", lambda *a: ("failed", "RuntimeError: a worker lost")
                        if a[2] == "interval" else real(*a))
    monkeypatch.setattr(provers.log, "info", lambda msg, *args: failed.append(args[1]) if "worker's proof failed"
                        in msg else None)
    report = casroa.run_problem(problem, tmp_path / "out", jobs=2, estimators=["interval", "robust"])
    assert failed == ["interval"]
    assert report.summary["estimates"]["interval"]["status"] == "proven"  # proven again here, not lost
    assert report.summary["estimates"]["robust"]["status"] == "proven"


def test_a_run_that_fails_while_workers_prove_leaves_no_worker_behind(tmp_path, monkeypatch):
    import os

    from casroa import run as run_module

    def children() -> set:
        out = set()
        for task in Path(f"/proc/{os.getpid()}/task").glob("*"):
            out |= {int(c) for c in (task / "children").read_text().split()}
        return out

    if not Path("/proc/self/task").exists():
        pytest.skip("reads the process tree from /proc")
    before = children()
    real = run_module._SliceRun.save
    monkeypatch.setattr(run_module._SliceRun, "save", lambda self, status: real(self, status)
                        if not status.startswith("running: 1 ") else (_ for _ in ()).throw(OSError(28, "disk full")))
    with pytest.raises(OSError):
        casroa.run_problem(_small_pendulum(tmp_path), tmp_path / "out", jobs=2)
    assert children() - before == set()  # the workers went with the run, not at garbage collection


@pytest.mark.slow
def test_the_first_variants_proofs_start_before_the_training_and_change_nothing(tmp_path, monkeypatch,
                                                                                 learned_problem):
    """With --jobs 2 the nominal loop's proofs of the longest kind are forked while the network is
    trained (here: reused from the session's cache), the rest after the build; the files are those
    of a run with one job."""
    data = ROOT / "tests" / "data" / "small_learned.toml"
    cache = learned_problem[1]
    one = casroa.run_problem(data, tmp_path / "one", jobs=1, estimators=["interval"], cache_dir=cache)
    pools = _counted_pools(monkeypatch)
    two = casroa.run_problem(data, tmp_path / "two", jobs=2, estimators=["interval"], cache_dir=cache)
    # Before the training: the nominal interval proof, one worker (the run trains on the other
    # core); after the build: redesigned and oracle_redesigned (the compensated designs are the
    # nominal loop moved: casroa.certificates.translate), two workers.
    assert pools == [(1, 1), (2, 2)]
    assert _without_times(two.summary) == _without_times(one.summary)


@pytest.mark.slow
def test_on_dask_the_provers_run_on_the_cluster_from_the_network_sent_and_give_the_same_files(tmp_path,
                                                                                               learned_problem):
    from casroa.backends import DaskBackend

    data = ROOT / "tests" / "data" / "small_learned.toml"
    cache = learned_problem[1]
    one = casroa.run_problem(data, tmp_path / "one", jobs=1, estimators=["interval"], cache_dir=cache)
    with DaskBackend(workers=2) as dask:
        two = casroa.run_problem(data, tmp_path / "two", backend=dask, estimators=["interval"], cache_dir=cache)
        # Which workers built the problem, and whether from the network sent to them (not trained again).
        built = dask.client.run(lambda dask_worker: getattr(dask_worker, "casroa_problem", (None, None))[1]
                                and dask_worker.casroa_problem[1].learning.cached)
    assert any(built.values()) and all(b in (None, True) for b in built.values()), built
    assert _without_times(two.summary) == _without_times(one.summary)
    assert list(two.summary["estimates"]) == list(one.summary["estimates"])


def test_a_cluster_workers_build_must_be_the_runs_or_it_proves_nothing(tmp_path):
    import dataclasses

    from casroa.errors import CasroaError
    from casroa.provers import _fingerprint, _ProblemSource

    source = _ProblemSource.of(casroa.build_problem(casroa.load_problem(VDP)))
    assert source.network == {} and _fingerprint(source.build()) == source.fingerprint  # the same build, to the bit
    # The run's loop had mu = 1.1; a worker with other code builds the file's mu = 1 under the same names.
    other = tmp_path / "vdp.toml"
    other.write_text(VDP.read_text().replace("mu = 1.0", "mu = 1.1"))
    run = _fingerprint(casroa.build_problem(casroa.load_problem(other)))
    with pytest.raises(CasroaError, match="not the run's"):
        dataclasses.replace(source, fingerprint=run).build()
