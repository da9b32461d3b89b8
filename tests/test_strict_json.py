"""Every JSON file casroa writes is strict JSON: a number that is not finite is a string, never a bare
NaN, which jq, JavaScript and strict parsers refuse."""

import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest

from casroa import cli
from casroa.jsonable import dumps, loads

ROOT = Path(__file__).resolve().parent.parent
DATA = Path(__file__).resolve().parent / "data"


def strict(text: str):
    def refuse(token):
        raise ValueError(f"not strict JSON: {token}")

    return json.loads(text, parse_constant=refuse)


def committed_json() -> list[Path]:
    files = subprocess.run(["git", "ls-files", "results"], cwd=ROOT, capture_output=True, text=True).stdout.split()
    return [ROOT / f for f in files if f.endswith(".json")]


def test_every_committed_summary_is_strict_json():
    files = committed_json()
    assert sum(f.name == "summary.json" for f in files) >= 20
    for f in files:
        strict(f.read_text())


def test_non_finite_numbers_round_trip_as_strings():
    data = {"area": math.nan, "rho_upper": math.inf, "low": -math.inf, "x": np.array([1.0, np.nan]), "name": "NaN-free"}
    text = dumps(data)
    assert strict(text) == {"area": "NaN", "rho_upper": "Infinity", "low": "-Infinity", "x": [1.0, "NaN"],
                            "name": "NaN-free"}
    back = loads(text)
    assert math.isnan(back["area"]) and back["rho_upper"] == math.inf and back["low"] == -math.inf
    assert back["x"][0] == 1.0 and math.isnan(back["x"][1]) and back["name"] == "NaN-free"
    assert math.isnan(loads('{"a": NaN}')["a"])  # an older file with a bare NaN still reads


@pytest.mark.slow  # 12-15 s: the fast tier's two longest
def test_a_run_with_a_certificate_that_has_no_area_writes_strict_json(tmp_path, capsys):
    out = tmp_path / "o"  # the SOS program refuses drag (not polynomial): its area is not a number
    assert cli.main(["run", str(ROOT / "problems" / "planar_quadrotor_payload.toml"), "--out", str(out),
                     "--estimators", "rays,sos"]) == 0
    text = (out / "summary.json").read_text()
    assert strict(text)["estimates"]["sos"]["area"] == "NaN"
    assert math.isnan(loads(text)["estimates"]["sos"]["area"])
    table = (out / "table.md").read_text()
    assert cli.main(["report", str(out)]) == 0 and (out / "table.md").read_text() == table
    strict((out / "summary.json").read_text())


@pytest.mark.parametrize("name", ["summary.json"])
def test_report_rewrites_an_older_summary_as_strict_json(tmp_path, name):
    out = tmp_path / "o"
    assert cli.main(["run", str(DATA / "small_strip.toml"), "--out", str(out), "--estimators", "rays"]) == 0
    older = (out / name).read_text().replace('"NaN"', "NaN")
    summary = json.loads(older)
    summary["estimates"]["rays"]["extra"] = math.nan  # as an older casroa wrote it
    (out / name).write_text(json.dumps(summary))
    assert cli.main(["report", str(out)]) == 0
    assert strict((out / name).read_text())["estimates"]["rays"]["extra"] == "NaN"


def _cells(text):
    return [c.strip() for line in text.splitlines() if line.startswith("|") and not line.startswith("|---")
            for c in line.strip().strip("|").split("|")]


@pytest.mark.parametrize("folder", ["paper", "planar_quadrotor_payload_exact", "benchmarks"])
def test_tables_have_short_cells_and_every_note_they_cite(tmp_path, folder):
    """A cell holds a number, a status word and a note's number; the paragraph is the note, below."""
    import re
    import shutil

    from casroa.run import rewrite_table

    copy = tmp_path / folder
    shutil.copytree(ROOT / "results" / folder, copy)
    text = rewrite_table(copy)
    long = [c for c in _cells(text) if len(c) > 72 and not c.startswith(("system", "controller"))]
    assert not long, long
    for table_and_notes in re.split(r"\n## ", text):
        cited = {int(n) for n in re.findall(r"\[(\d+)\](?!\()", "\n".join(
            line for line in table_and_notes.splitlines() if line.startswith("|")))}
        notes = {int(n) for n in re.findall(r"^\[(\d+)\] ", table_and_notes, flags=re.M)}
        assert cited <= notes, (cited - notes, folder)


def test_the_papers_table_does_not_change_with_the_machines_speed(tmp_path):
    """Notes hold no time, so the same proofs on two controllers share a note on any machine."""
    from casroa.report.paper import paper_table

    summary = loads((ROOT / "results" / "paper" / "summary.json").read_text())
    before = paper_table(summary)
    for k, block in enumerate(summary["controllers"].values()):
        for e in block["estimates"].values():
            e["wall_time_s"] += 1.0 + k  # each controller slower by a different amount
    assert paper_table(summary) == before
