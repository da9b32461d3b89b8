import json
import signal
from pathlib import Path

import numpy as np
import pytest

import casroa
from casroa import cli

DATA = Path(__file__).resolve().parent / "data"
ROOT = Path(__file__).resolve().parent.parent


def test_run_small_problem_writes_results(tmp_path, capsys):
    out = tmp_path / "res"
    assert cli.main(["run", str(DATA / "small_strip.toml"), "--out", str(out), "--jobs", "2"]) == 0
    printed = capsys.readouterr().out
    assert "| rays |" in printed and "| grid |" in printed and "| sampling |" in printed
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "complete"
    assert summary["problem"]["name"] == "small_strip"
    for key in ("settings", "equilibrium", "lqr", "estimates"):
        assert key in summary
    assert summary["equilibrium"]["x_star"] == [0.0, 0.0]
    target = summary["settings"]["converged_set"]
    assert target["proof_method"] == "interval" and target["level"] > 0 and target["proof_time_s"] > 0
    assert "contraction" in target["how"] and target["P_source"].startswith("J^T P + P J = -I")
    assert summary["warnings"] == []
    assert 0 < summary["machine"]["run_wall_time_s"] < 120
    est = summary["estimates"]
    assert set(est) == {"rays", "sampling", "grid"}
    # The strip |x| < 1 inside the disk of radius 2: 2 (sqrt(3) + 4 asin(1/2)) = 7.653.
    assert est["rays"]["area"] == pytest.approx(7.653, rel=0.03)
    assert est["grid"]["area_lower"] <= 7.653 <= est["grid"]["area_upper"]
    for e in est.values():
        assert e["wall_time_s"] > 0 and sum(e["counts"].values()) == e["n_simulated"]
        assert 0 < e["steps_per_trajectory"]["mean"] <= e["steps_per_trajectory"]["max"] <= 2000  # 20 s / 0.01
    assert "integrator steps per trajectory (rk4, auto engine)" in (out / "table.md").read_text()
    assert (out / "table.md").read_text().startswith("# small_strip")
    assert (out / "roa.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.glob("*.tmp"))


def test_same_problem_same_numbers(tmp_path):
    for d in ("a", "b"):
        assert cli.main(["run", str(DATA / "small_strip.toml"), "--out", str(tmp_path / d),
                         "--estimators", "sampling,rays"]) == 0
    a, b = (json.loads((tmp_path / d / "summary.json").read_text())["estimates"] for d in "ab")
    for name in ("sampling", "rays"):
        assert a[name]["area"] == b[name]["area"] and a[name]["counts"] == b[name]["counts"]
    assert cli.main(["run", str(DATA / "small_strip.toml"), "--out", str(tmp_path / "c"),
                     "--estimators", "sampling", "--seed", "99"]) == 0
    c = json.loads((tmp_path / "c" / "summary.json").read_text())["estimates"]
    assert c["sampling"]["areas_by_seed"].keys() == {"99", "100"}
    # Only sampling depends on the seed: rays with --seed 99 are those of the file's seed, to the bit.
    assert cli.main(["run", str(DATA / "small_strip.toml"), "--out", str(tmp_path / "d"),
                     "--estimators", "rays", "--seed", "99"]) == 0
    d = json.loads((tmp_path / "d" / "summary.json").read_text())["estimates"]
    assert d["rays"] == {**a["rays"], "wall_time_s": d["rays"]["wall_time_s"]}


def test_interrupt_keeps_finished_estimators(tmp_path, monkeypatch, capsys):
    import dataclasses

    from casroa.estimators import ESTIMATORS
    real = ESTIMATORS["grid"]

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setitem(ESTIMATORS, "grid", dataclasses.replace(real, run=interrupted))
    out = tmp_path / "res"
    code = cli.main(["run", str(DATA / "small_strip.toml"), "--out", str(out), "--estimators", "rays,grid"])
    assert code == 130
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"].startswith("interrupted: 1 of 2")
    assert set(summary["estimates"]) == {"rays"}
    assert "finished estimate(s) are saved" in capsys.readouterr().err
    # The figure is written after every estimator, not only at the end.
    assert (out / "roa.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (out / ".casroa.lock").exists()


def test_sigterm_is_handled_like_ctrl_c(tmp_path):
    """A real process: SIGTERM after the first estimator keeps it, says so, and exits 128 + 15."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "res"
    # CasADi's VM makes the Van der Pol grid slow enough (tens of seconds) to be interrupted reliably.
    proc = subprocess.Popen([sys.executable, "-m", "casroa.cli", "run",
                             str(ROOT / "problems" / "van_der_pol_reversed.toml"),
                             "--out", str(out), "--estimators", "sampling,grid", "--engine", "casadi"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            if json.loads((out / "summary.json").read_text())["status"].startswith("running: 1 of 2"):
                break
        except (OSError, ValueError):
            pass
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before it could be interrupted"
    os.kill(proc.pid, signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"].startswith("interrupted: 1 of 2") and set(summary["estimates"]) == {"sampling"}
    assert "Traceback" not in err and not (out / ".casroa.lock").exists()


def test_an_older_summary_is_marked_when_a_new_run_starts(tmp_path, monkeypatch, capsys):
    """Marked once the run has been built (all it can refuse is checked); a run refused or
    interrupted before that leaves the older results as they were."""
    out = tmp_path / "res"
    out.mkdir()
    older = json.dumps({"problem": {"name": "small_strip"}, "status": "complete"})
    (out / "summary.json").write_text(older)

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr("casroa.run.build_problem", interrupted)
    assert cli.main(["run", str(DATA / "small_strip.toml"), "--out", str(out)]) == 130
    assert (out / "summary.json").read_text() == older
    monkeypatch.undo()
    monkeypatch.setattr("casroa.run._run_all", interrupted)
    assert cli.main(["run", str(DATA / "small_strip.toml"), "--out", str(out)]) == 130
    status = json.loads((out / "summary.json").read_text())["status"]
    assert status.startswith("superseded: a run of 'small_strip' started at") and "not finished" in status


def test_a_folder_is_only_replaced_by_a_run_of_the_same_problem(tmp_path, capsys):
    out = tmp_path / "res"
    out.mkdir()
    older = json.dumps({"problem": {"name": "other"}, "status": "complete"})
    (out / "summary.json").write_text(older)
    assert cli.main(["run", str(DATA / "small_strip.toml"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "key '--out'" in err and "holds the results of 'other'" in err
    assert (out / "summary.json").read_text() == older and not (out / ".casroa.lock").exists()
    # Refused before it takes the folder: a --scheduler without dask leaves a complete run complete.
    assert cli.main(["run", str(DATA / "small_strip.toml"), "--out", str(tmp_path / "a"), "--estimators", "rays"]) == 0
    before = (tmp_path / "a" / "summary.json").read_text()
    assert cli.main(["run", str(DATA / "small_strip.toml"), "--out", str(tmp_path / "a"), "--backend", "pool",
                     "--scheduler", "tcp://127.0.0.1:1"]) == 2
    assert (tmp_path / "a" / "summary.json").read_text() == before


@pytest.mark.parametrize("name", ["../x", "", "/abs", ".hidden", "a/b"])
def test_a_problem_name_that_is_a_path_is_refused(tmp_path, capsys, name):
    text = (DATA / "small_strip.toml").read_text().replace('name = "small_strip"', f"name = {json.dumps(name)}")
    path = tmp_path / "p.toml"
    path.write_text(text)
    assert cli.main(["run", str(path), "--estimators", "rays"]) == 2
    err = capsys.readouterr().err
    assert "key 'problem.name'" in err and "a folder name" in err and not (tmp_path / "x").exists()


def test_bench_refuses_two_files_of_one_name(tmp_path, capsys):
    folder = tmp_path / "suite"
    folder.mkdir()
    for f in ("a.toml", "b.toml"):
        (folder / f).write_text((DATA / "small_strip.toml").read_text())
    assert cli.main(["bench", str(folder), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "key 'problem.name'" in err and "a.toml has it too" in err and not (tmp_path / "out").exists()


def test_two_runs_into_one_folder_the_second_refuses(tmp_path, capsys):
    import subprocess

    out = tmp_path / "res"
    out.mkdir()
    holder = subprocess.Popen(["sleep", "30"])  # a live process standing for the first run
    try:
        (out / ".casroa.lock").write_text(f"{holder.pid}\n")
        assert cli.main(["run", str(DATA / "small_strip.toml"), "--out", str(out), "--estimators", "rays"]) == 2
        err = capsys.readouterr().err
        assert f"another casroa run (pid {holder.pid}) is writing to {out}" in err
        assert not (out / "summary.json").exists()
    finally:
        holder.kill()
        holder.wait()
    # The holder is gone: its lock is stale and is taken over.
    assert cli.main(["run", str(DATA / "small_strip.toml"), "--out", str(out), "--estimators", "rays"]) == 0
    assert not (out / ".casroa.lock").exists()
    # A live pid that started after the lock was written (the pid was reused) holds nothing.
    other = subprocess.Popen(["sleep", "30"])
    try:
        (out / ".casroa.lock").write_text(f"{other.pid} 1\n")  # live, but not started at tick 1
        assert cli.main(["run", str(DATA / "small_strip.toml"), "--out", str(out), "--estimators", "rays"]) == 0
    finally:
        other.kill()
        other.wait()


def test_bad_cli_arguments(tmp_path, capsys):
    assert cli.main(["run", str(DATA / "small_strip.toml"), "--estimators", "rays,magic"]) == 2
    err = capsys.readouterr().err
    assert "--estimators" in err and "magic" in err


def test_list_and_version(capsys, monkeypatch):
    monkeypatch.chdir(Path(__file__).resolve().parent.parent)
    assert cli.main(["list"]) == 0
    out = capsys.readouterr().out
    for name in ("planar_quadrotor_nominal", "planar_quadrotor_payload", "van_der_pol_reversed",
                 "benchmarks/power_system"):
        assert name in out
    assert cli.main(["run", "benchmarks/power_system", "--estimators", "nope"]) == 2  # listed names resolve
    assert "power_system.toml" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        cli.main(["--version"])
    assert info.value.code == 0
    assert casroa.__version__ in capsys.readouterr().out


def test_atomic_write_keeps_old_file_on_failure(tmp_path):
    from casroa.atomic import write_atomic, write_text_atomic
    target = tmp_path / "summary.json"
    write_text_atomic(target, "old")

    def broken(tmp):
        Path(tmp).write_text("half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        write_atomic(target, broken)
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["summary.json"]


def test_sos_estimator_in_a_run(tmp_path):
    out = tmp_path / "res"
    assert cli.main(["run", str(DATA / "small_strip.toml"), "--out", str(out), "--estimators", "rays,sos"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    sos = summary["estimates"]["sos"]
    # No LQR here: V = x^T P x with J^T P + P J = -I, J = -I, so P = I/2 and rho* = V(1, 0) = 1/2.
    assert sos["verified"] and sos["rho"] == pytest.approx(0.5, abs=1e-3)
    assert sos["rho_upper"] == pytest.approx(0.5, abs=1e-6)
    assert sos["level"] == pytest.approx(sos["rho"], rel=2e-6) and sos["level"] < sos["rho"]  # the margin, once
    assert sos["area"] == pytest.approx(np.pi * sos["level"] / 0.5, rel=1e-9)
    assert "| sos |" in (out / "table.md").read_text() and "lambda degree" in (out / "table.md").read_text()
    # A certificate simulates nothing: its count cells are "-", not zeros.
    sos_row = next(line for line in (out / "table.md").read_text().splitlines() if line.startswith("| sos |"))
    assert sos_row.count(" - |") >= 5 and " 0 |" not in sos_row


def test_results_are_readable_by_others(tmp_path):
    from casroa.atomic import write_text_atomic
    path = write_text_atomic(tmp_path / "table.md", "x")
    assert path.stat().st_mode & 0o044 == 0o044


def test_report_rewrites_the_table_from_the_summary(tmp_path, capsys):
    out = tmp_path / "res"
    assert cli.main(["run", str(DATA / "small_strip.toml"), "--out", str(out), "--estimators", "rays"]) == 0
    first = (out / "table.md").read_text()
    (out / "table.md").write_text("stale")
    assert cli.main(["report", str(out)]) == 0
    assert (out / "table.md").read_text() == first
    assert f"wrote {out / 'table.md'}" in capsys.readouterr().out
    assert cli.main(["report", str(tmp_path / "nothing")]) == 2
    assert "summary.json" in capsys.readouterr().err


def test_grid_interrupted_then_resumed(tmp_path, monkeypatch, caplog):
    import dataclasses

    from casroa.estimators import ESTIMATORS
    from casroa.roa import grid

    real = ESTIMATORS["grid"]

    def small_tiles_then_stop(ctx):
        calls = {"n": 0}
        sim = ctx.simulator
        real_run = sim.run

        def run(X0, **k):
            calls["n"] += 1
            if calls["n"] == 3:
                raise KeyboardInterrupt
            return real_run(X0, **k)

        monkeypatch.setattr(sim, "run", run)
        return grid.estimate_grid(sim, ctx.variant.slice, ctx.settings, checkpoint=ctx.checkpoint, tile_size=8,
                                  progress=ctx.progress)

    monkeypatch.setitem(ESTIMATORS, "grid", dataclasses.replace(real, run=small_tiles_then_stop))
    out = tmp_path / "res"
    args = ["run", str(DATA / "small_strip.toml"), "--out", str(out), "--estimators", "grid"]
    assert cli.main(args) == 130
    ck = out / "checkpoints" / "main-grid.npz"
    assert ck.is_file()
    with np.load(ck) as data:
        assert len(data["codes"]) == 16  # two finished tiles of 8
    monkeypatch.setitem(ESTIMATORS, "grid", real)
    with caplog.at_level("INFO", logger="casroa.roa.checkpoint"):
        assert cli.main(args + ["--resume"]) == 0
    assert "16 points already classified" in caplog.text  # the checkpoint was used, not ignored
    assert not ck.exists() and not ck.parent.exists()  # removed once the grid completed
    resumed = json.loads((out / "summary.json").read_text())["estimates"]["grid"]
    assert cli.main(["run", str(DATA / "small_strip.toml"), "--out", str(tmp_path / "fresh"),
                     "--estimators", "grid"]) == 0
    fresh = json.loads((tmp_path / "fresh" / "summary.json").read_text())["estimates"]["grid"]
    assert resumed["area"] == fresh["area"] and resumed["counts"] == fresh["counts"]


@pytest.mark.slow
def test_backends_from_the_command_line(tmp_path, capsys):
    base = ["run", str(DATA / "small_strip.toml"), "--estimators", "rays"]
    areas = {}
    for extra in (["--jobs", "1"], ["--jobs", "2", "--backend", "pool"], ["--jobs", "2", "--backend", "dask"],
                  ["--engine", "casadi"]):
        out = tmp_path / "-".join(extra)
        assert cli.main(base + ["--out", str(out)] + extra) == 0
        summary = json.loads((out / "summary.json").read_text())
        areas[" ".join(extra)] = summary["estimates"]["rays"]["area"]
    assert summary["settings"]["simulation"]["engine"] == "casadi"
    assert len(set(areas.values())) == 1, areas
    capsys.readouterr()
    assert cli.main(base + ["--out", str(tmp_path / "x"), "--backend", "pool", "--scheduler", "tcp://h:1"]) == 2
    assert "--scheduler" in capsys.readouterr().err


def test_bad_engine_in_a_problem_file_names_the_key(tmp_path, capsys):
    text = (DATA / "small_strip.toml").read_text().replace("horizon = 20.0", 'horizon = 20.0\nengine = "gpu"')
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert cli.main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "simulation.engine" in err and "gpu" in err and "auto, compiled, casadi" in err
    assert not (tmp_path / "out").exists()


def test_rays_and_grid_disagreeing_is_said_on_the_command_line(tmp_path, capsys):
    out = tmp_path / "res"
    assert cli.main(["run", str(DATA / "pendulum_saturated.toml"), "--out", str(out), "--jobs", "2"]) == 0
    err = capsys.readouterr().err
    assert "casroa: warning" in err and "disagree beyond their bounds" in err and "not star-shaped" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["warnings"] and "not star-shaped" in summary["warnings"][0]
    assert "**Warning**: rays [" in (out / "table.md").read_text()
    assert summary["estimates"]["rays"]["rays_with_multiple_crossings"] > 0


def test_grid_checkpoints_are_keyed_by_content_not_by_printed_constants():
    """CasADi prints constants to 6 digits: 1.2345678912345*x and 1.2345678912399*x print alike."""
    import dataclasses

    import casadi as ca

    from casroa.problems import build_problem, load_problem
    from casroa.run import grid_fingerprint

    problem = build_problem(load_problem(DATA / "small_strip.toml"))
    v = problem.main
    x = v.closed_loop.x

    def with_term(c):
        loop = dataclasses.replace(v.closed_loop, rhs=v.closed_loop.rhs + ca.vertcat(c * x[0], 0))
        return dataclasses.replace(v, closed_loop=loop)

    assert str(with_term(1.2345678912345).closed_loop.rhs) == str(with_term(1.2345678912399).closed_loop.rhs)
    assert grid_fingerprint(problem, with_term(1.2345678912345)) != grid_fingerprint(problem,
                                                                                   with_term(1.2345678912399))
    # A rebuild of the same problem (a new proof, another proof time) gives the same fingerprint.
    again = build_problem(load_problem(DATA / "small_strip.toml"))
    assert grid_fingerprint(problem, v) == grid_fingerprint(again, again.main)


@pytest.mark.slow
def test_the_dask_backend_is_quiet_unless_verbose(tmp_path):
    """A real process, since distributed reads its logging config once, when first imported."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "DASK_LOGGING__DISTRIBUTED"}
    run = subprocess.run([sys.executable, "-m", "casroa.cli", "run", str(DATA / "small_strip.toml"), "--estimators",
                          "rays", "--backend", "dask", "--jobs", "2", "--out", str(tmp_path / "res")],
                         capture_output=True, text=True, env=env, timeout=300)
    assert run.returncode == 0, run.stderr
    # Quiet: none of distributed's INFO chatter (a WARNING, e.g. an event loop slowed by a loaded
    # machine, may still come through, as it should).
    info = [line for line in run.stderr.splitlines() if "distributed" in line and "INFO" in line]
    assert info == [] and "Scheduler at" not in run.stderr and "dashboard at" not in run.stderr, run.stderr


def test_the_papers_orderings_are_worded_by_what_the_numbers_allow():
    from casroa.report.paper import ordering_verdict

    rays = {"area": 10.0, "area_lower": 9.0, "area_upper": 11.0}
    assert ordering_verdict(rays, dict(rays)).startswith("equal")
    assert ordering_verdict(rays, {**rays, "area": 10.0 * (1 + 1e-12)}).startswith("equal")
    assert ordering_verdict(rays, {"area": 10.5, "area_lower": 10.0, "area_upper": 12.0}).startswith(
        "not distinguishable (the bounds overlap)")
    assert ordering_verdict(rays, {"area": 13.0, "area_lower": 12.0, "area_upper": 14.0}) == "holds"
    assert ordering_verdict(rays, {"area": 7.0, "area_lower": 6.0, "area_upper": 8.0}) == "does not hold"
    samp = {"area": 100.0, "area_std": 5.0}
    assert ordering_verdict(samp, {"area": 103.0, "area_std": 4.0}).startswith("not distinguishable")
    assert ordering_verdict(samp, {"area": 120.0, "area_std": 4.0}) == "holds"
    assert ordering_verdict(samp, {"area": 80.0, "area_std": 4.0}) == "does not hold"


def test_areas_carry_the_slice_states_units(tmp_path):
    from casroa.report.summary import area_unit

    assert area_unit(["m", "m"]) == "m^2" and area_unit(["rad", "rad/s"]) == "rad rad/s" and area_unit(["", ""]) == ""
    out = tmp_path / "res"
    assert cli.main(["run", str(ROOT / "problems" / "planar_quadrotor_nominal.toml"), "--out", str(out),
                     "--estimators", "grid"]) == 0
    table = (out / "table.md").read_text()
    assert "| estimator | area (m^2) |" in table and "finest cell 1.562 m," in table
    assert json.loads((out / "summary.json").read_text())["settings"]["slice"]["units"] == ["m", "m"]


def test_one_number_format_per_table():
    from casroa.report import markdown_table

    summary = json.loads((ROOT / "results" / "planar_quadrotor_payload" / "summary.json").read_text())
    table = markdown_table(summary)
    assert "| sampling | 166,499 | ± 4,820 (sd over 5 seeds; min 158,844, max 172,068) |" in table
    small = json.loads((ROOT / "results" / "van_der_pol_reversed" / "summary.json").read_text())
    assert "± 0.7867 (sd over 5 seeds; min 10.6006, max 12.3385)" in markdown_table(small)


@pytest.mark.slow
def test_the_robust_certificate_in_a_run_is_drawn_tabled_and_measured(tmp_path):
    """The saturated pendulum (fmin/fmax around the LQR torque): the robust SOS level is proven for the
    loop itself, shown in the table and on the figure, and counted by the volume estimator."""
    src = (ROOT / "problems" / "benchmarks" / "pendulum_saturated_lqr.toml").read_text()
    src = src.replace('run = ["grid", "sos", "interval", "robust", "volume"]', 'run = ["robust", "volume"]')
    src = src.replace("n_samples = 90000", "n_samples = 3000")
    assert 'run = ["robust", "volume"]' in src and "n_samples = 3000" in src
    path = tmp_path / "pendulum.toml"
    path.write_text(src)
    out = tmp_path / "res"
    assert cli.main(["run", str(path), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    rob = summary["estimates"]["robust"]
    assert rob["status"] == "proven" and rob["certifies"] == "plant" and rob["sampled_violations"] == 0
    assert rob["proof"]["shells"] and max(s["regions"] for s in rob["proof"]["shells"]) == 3  # u saturates both ways
    assert rob["level"] <= rob["rho_upper"]
    cert = summary["estimates"]["volume"]["certificates"]["robust"]
    assert cert["proven"] and cert["samples_inside"] > 0 and cert["samples_inside_not_converged"] == 0
    table = (out / "table.md").read_text()
    assert "| robust |" in table and "SOS robust to the proven Taylor-model remainder" in table
    assert (out / "roa.png").stat().st_size > 0


def test_an_interrupt_wrapped_by_casadi_is_still_an_interrupt():
    from casroa.cli import _exit_code
    from casroa.interrupts import Interrupted
    from casroa.run import interrupt_inside as _interrupt_inside

    try:
        try:
            raise Interrupted(signal.SIGTERM)
        except Interrupted:
            raise SystemError("<function DM.__array__> returned a result with an exception set")
    except SystemError as exc:
        inner = _interrupt_inside(exc)
    assert isinstance(inner, Interrupted) and _exit_code(inner) == 143
    assert _interrupt_inside(SystemError("a real one")) is None


def test_a_full_disk_ends_the_run_with_what_finished_kept_and_the_reason(tmp_path, monkeypatch, capsys):
    import errno

    out = tmp_path / "res"
    calls = []

    def full(*args, **kwargs):
        calls.append(1)
        if len(calls) >= 2:  # the first figure is written, then the disk is full (at the final figure)
            raise OSError(errno.ENOSPC, "No space left on device", str(out / "roa.png"))

    monkeypatch.setattr("casroa.plots.roa.plot_roa", full)
    assert cli.main(["run", str(DATA / "small_strip.toml"), "--out", str(out), "--estimators", "rays,sampling"]) == 2
    err = capsys.readouterr().err
    assert "No space left on device" in err and "Traceback" not in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"].startswith("failed: 2 of 2 estimates done, then OSError: No space left on device")
    assert set(summary["estimates"]) == {"rays", "sampling"} and not (out / ".casroa.lock").exists()


def test_report_refuses_a_summary_of_the_wrong_shape(tmp_path, capsys):
    (tmp_path / "summary.json").write_text('{"problem": 3}')
    assert cli.main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "a summary.json written by casroa run" in err and "Traceback" not in err


def test_a_problem_file_that_is_not_utf8_is_refused_and_listed_as_invalid(tmp_path, capsys, monkeypatch):
    (tmp_path / "problems").mkdir()
    (tmp_path / "problems" / "bad.toml").write_bytes(b'[problem]\nname = "caf\xe9"\n')
    assert cli.main(["run", str(tmp_path / "problems" / "bad.toml")]) == 2
    assert "expected a UTF-8 text file" in capsys.readouterr().err
    monkeypatch.chdir(tmp_path)
    assert cli.main(["list"]) == 0
    assert "bad " in capsys.readouterr().out


def test_sigterm_outside_a_run_exits_143_without_a_traceback(monkeypatch, capsys):
    from casroa.interrupts import Interrupted

    def terminated(*args, **kwargs):
        raise Interrupted(signal.SIGTERM)

    monkeypatch.setattr("casroa.problems.build_problem", terminated)
    assert cli.main(["codegen", str(DATA / "small_strip.toml"), "--out", "unused"]) == 143
    assert "interrupted" in capsys.readouterr().err
