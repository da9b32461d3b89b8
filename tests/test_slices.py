"""Several slices in one run ([[slice.also]]): the simulation estimators on each, the
certificates cut by each, one table; and the SOS size guard on the 12-state problem."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from casroa import cli
from casroa.certificates.certificate import QuadraticV
from casroa.errors import ProblemFileError
from casroa.problems import build_problem, load_problem

DATA = Path(__file__).resolve().parent / "data"
STATES = ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r")


def edited(tmp_path, old, new, name="small_quadrotor3d.toml"):
    text = (DATA / name).read_text()
    assert old in text, old
    path = tmp_path / name
    path.write_text(text.replace(old, new))
    return path


@pytest.fixture(scope="module")
def three_slices(tmp_path_factory):
    out = tmp_path_factory.mktemp("q3") / "res"
    assert cli.main(["run", str(DATA / "small_quadrotor3d.toml"), "--out", str(out), "--jobs", "2"]) == 0
    return out, json.loads((out / "summary.json").read_text())


@pytest.mark.slow
def test_each_slice_has_its_own_estimates_and_figure(three_slices):
    out, summary = three_slices
    assert summary["status"] == "complete"
    assert [s["states"] for s in summary["slices"]] == [["x", "y"], ["x", "z"], ["phi", "theta"]]
    assert [s["folder"] for s in summary["slices"]] == [".", "slices/x-z", "slices/phi-theta"]
    for entry in summary["slices"][1:]:
        sub = json.loads((out / entry["folder"] / "summary.json").read_text())
        assert sub["status"] == "complete" and sub["settings"]["slice"]["states"] == entry["states"]
        assert set(sub["estimates"]) == {"rays", "grid"}  # certificates are proven once, on the first slice
        assert (out / entry["folder"] / "roa.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    angles = json.loads((out / "slices/phi-theta/summary.json").read_text())
    assert angles["estimates"]["rays"]["settings"]["max_radius"] == 3.0  # the entry's override
    assert angles["settings"]["area_units"] == "rad^2"
    assert angles["estimates"]["grid"]["settings"]["initial_cells"] == 4  # the file's, not overridden
    table = (out / "table.md").read_text()
    assert "## Every slice" in table
    for label in ("| x-y (m^2) |", "| x-z (m^2) |", "| phi-theta (rad^2) |"):
        assert label in table


@pytest.mark.slow
def test_the_certificate_is_cut_by_every_slice_from_its_one_proof(three_slices):
    _, summary = three_slices
    sos = summary["estimates"]["sos"]
    assert sos["verified"] and sos["truncated"]
    V = QuadraticV(centre=np.zeros(len(STATES)), P=np.array(summary["lqr"]["S"]))  # V of the nominal loop: the LQR's S
    assert sos["level"] == pytest.approx(sos["rho"], rel=2e-6) and sos["level"] < sos["rho"]  # the margin, once
    for entry in summary["slices"]:
        idx = tuple(STATES.index(n) for n in entry["states"])
        area = entry["certificate_areas"]["main"]["sos"]
        assert area == pytest.approx(V.slice_area(sos["level"], idx), rel=1e-12)
    assert summary["slices"][0]["certificate_areas"]["main"]["sos"] == pytest.approx(sos["area"], rel=1e-12)


@pytest.mark.slow
def test_the_sos_program_too_large_for_the_machine_is_refused_with_its_size(three_slices):
    _, summary = three_slices
    sos = summary["estimates"]["sos"]
    assert [lv["lambda_degree"] for lv in sos["levels"]] == [0]
    assert "lambda degree 1 not tried: SDP too large" in sos["message"]
    assert "12 variables" in sos["message"] and "GiB" in sos["message"]


@pytest.mark.slow
def test_an_interrupt_on_a_later_slice_keeps_the_slices_done(tmp_path, monkeypatch, capsys):
    from casroa.estimators import ESTIMATORS

    real = ESTIMATORS["rays"]
    calls = []

    def second_interrupted(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real.run(*args, **kwargs)

    monkeypatch.setitem(ESTIMATORS, "rays", dataclasses.replace(real, run=second_interrupted))
    out = tmp_path / "res"
    assert cli.main(["run", str(DATA / "small_quadrotor3d.toml"), "--out", str(out), "--estimators", "rays"]) == 130
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted on slice 2 of 3"
    assert set(summary["estimates"]) == {"rays"}
    assert [s["status"] for s in summary["slices"]] == ["complete", "interrupted: 0 of 1 estimates done"]
    assert not (out / "slices" / "phi-theta").exists()
    assert f"the 1 slice(s) before it are complete in {out} ('.')" in capsys.readouterr().err


def test_a_new_run_marks_every_older_slice_summary_superseded(tmp_path):
    """A run with other slices (or one interrupted before them) must not leave an older run's
    slice folders standing as 'complete'."""
    from casroa.report.results_folder import mark_superseded

    for folder in (tmp_path, tmp_path / "slices" / "x-z", tmp_path / "slices" / "phi-theta"):
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "summary.json").write_text(json.dumps({"problem": "older", "status": "complete"}))
    mark_superseded(tmp_path, "newer")
    for path in tmp_path.rglob("summary.json"):
        status = json.loads(path.read_text())["status"]
        assert status.startswith("superseded: a run of 'newer' started at"), (path, status)


@pytest.mark.parametrize("old, new, key", [
    ('rays = { max_radius = 3.0, tolerance = 0.05 }', 'rays = { max_radius = 3.0, tolerence = 0.05 }',
     "slice.also[1].rays.tolerence"),
    ('rays = { max_radius = 3.0, tolerance = 0.05 }', 'rays = { max_radius = -3.0, tolerance = 0.05 }',
     "slice.also[1].rays.max_radius"),
    ('states = ["phi", "theta"]', 'states = ["x", "y"]', "slice.also[1].states"),
    ('states = ["phi", "theta"]', 'states = ["phi"]', "slice.also[1].states"),
    ('states = ["phi", "theta"]\nrays', 'state = ["phi", "theta"]\nrays', "slice.also[1].states"),
])
def test_bad_slice_entries_name_the_key(tmp_path, old, new, key):
    with pytest.raises(ProblemFileError) as info:
        load_problem(edited(tmp_path, old, new))
    assert info.value.key == key


def test_a_slice_of_states_the_model_lacks_is_refused_before_any_work(tmp_path):
    spec = load_problem(edited(tmp_path, 'states = ["phi", "theta"]', 'states = ["phi", "omega"]'))
    with pytest.raises(ProblemFileError) as info:
        build_problem(spec)
    assert info.value.key == "slice.also[1].states" and "omega" in str(info.value)


@pytest.mark.slow
def test_report_rewrites_the_table_with_every_slice(three_slices, tmp_path, capsys):
    import shutil

    out, _ = three_slices
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    before = (copy / "table.md").read_text()
    (copy / "table.md").unlink()
    assert cli.main(["report", str(copy)]) == 0
    assert (copy / "table.md").read_text() == before
