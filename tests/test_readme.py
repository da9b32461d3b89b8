"""The README's library example runs and says what the README says; every number the README
and the docs/ pages copy from results/ is the one in the results files; the README stays a
front door and every relative link of README.md and docs/*.md leads somewhere."""

import json
import re
from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parent.parent / "README.md"
ROOT = README.parent
DOCS = ROOT / "docs"

# Pages the code redesign writes (a reference generated from the code, the package layout). Links to
# them are checked once they exist; until then their absence is not an error.
def _text(page: str) -> str:
    return (ROOT / page).read_text()


def _section(page: str, start: str, end: str = "\n## ") -> str:
    """The text of `page` (README.md or docs/....md) after the first `start`, up to the next `end`."""
    text = _text(page)
    assert start in text, (page, start)
    return text.split(start, 1)[1].split(end, 1)[0]


def test_readme_python_example_runs(capsys, tmp_path, monkeypatch):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert len(blocks) == 1
    code = blocks[0]
    assert len([line for line in code.splitlines() if line.strip()]) <= 14
    monkeypatch.chdir(tmp_path)  # the example writes its folder in the working folder
    (tmp_path / "problems").symlink_to(ROOT / "problems")
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)
    report = namespace["report"]
    assert report.status == "complete" and report.out == Path("vdp")
    for name in ("summary.json", "table.md", "roa.png"):
        assert (tmp_path / "vdp" / name).is_file(), name
    rays = namespace["rays"]
    assert 13.7 < rays["area"] < 13.75
    printed = capsys.readouterr().out
    assert printed.startswith("complete ROA area 13.7") and "interval proven V <= " in printed
    assert [c.name for c in report.certificates["main"]] == ["converged_set", "interval"]


def test_the_library_page_example_runs(capsys):
    blocks = re.findall(r"```python\n(.*?)```", _text("docs/library.md"), flags=re.S)
    code = next(b for b in blocks if "estimate_rays" in b)
    namespace: dict = {}
    exec(compile(code, "docs/library.md", "exec"), namespace)
    assert np.isclose(namespace["eq"].offset[2], -21.936, atol=1e-3)
    assert 2.0e5 < namespace["rays"].area < 3.5e5
    assert "21.936" in capsys.readouterr().out


def test_readme_commands_match_ci():
    text = README.read_text()
    ci = (README.parent / ".ci" / "run").read_text()
    assert "pip install torch==2.13.0" in text and "pip install torch==2.13.0" in ci
    assert "pip install -c constraints.txt -e '.[test]'" in text and "pip install -c constraints.txt -e '.[test]'" in ci
    assert "python -m pytest -q" in text and "python -m pytest -q" in ci


def _rows(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.startswith("| ") and not line.startswith("|---")]


def test_readme_is_a_front_door():
    """The README is the front door (what, install, run, outputs, estimators, links); the rest is in docs/."""
    lines = README.read_text().splitlines()
    assert len(lines) <= 250, len(lines)


def _without_code(text: str) -> str:
    text = re.sub(r"^```.*?^```", "", text, flags=re.S | re.M)
    return re.sub(r"`[^`\n]*`", "", text)


def _anchors(text: str) -> set[str]:
    """GitHub's heading anchors: lower case, punctuation dropped, spaces to hyphens, repeats numbered."""
    seen: dict[str, int] = {}
    anchors = set()
    for line in re.sub(r"^```.*?^```", "", text, flags=re.S | re.M).splitlines():
        m = re.match(r"#{1,6} +(.*?) *#* *$", line)
        if not m:
            continue
        slug = re.sub(r"[^\w\- ]", "", m.group(1).lower()).replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        anchors.add(slug if n == 0 else f"{slug}-{n}")
    return anchors


def test_relative_links_lead_to_files_that_exist():
    pages = [README, *sorted(DOCS.glob("*.md"))]
    checked = 0
    for page in pages:
        for target in re.findall(r"\[[^\]]*\]\(([^)\s]+)\)", _without_code(page.read_text())):
            if re.match(r"[a-z][a-z0-9+.-]*:", target):  # https:, mailto:: not a file of this repository
                continue
            path, _, anchor = target.partition("#")
            dest = (page.parent / path).resolve() if path else page
            where = f"{page.relative_to(ROOT)} -> {target}"
            assert ROOT in dest.parents or dest == ROOT, where
            assert dest.exists(), where
            if anchor:
                assert dest.suffix == ".md", where
                assert anchor in _anchors(dest.read_text()), where
            checked += 1
    assert checked >= 20


def test_readme_links_every_docs_page():
    text = README.read_text()
    pages = {p.relative_to(ROOT).as_posix() for p in DOCS.glob("*.md")}
    for page in sorted(pages):
        assert f"]({page})" in text or f"]({page}#" in text, page


def test_readme_main_job_time_is_the_summary():
    summary = json.loads((ROOT / "results" / "paper" / "summary.json").read_text())
    quoted = f"({summary['machine']['run_wall_time_s']:.1f} s measured, `machine.run_wall_time_s` in `results/paper/summary.json`)"
    assert quoted in " ".join(README.read_text().split())
    assert quoted in " ".join(_text("docs/paper.md").split())


def test_readme_results_at_a_glance_are_the_results_files():
    section = _section("README.md", "## Results at a glance")
    paper = (ROOT / "results" / "paper" / "table.md").read_text()
    claims = [line for line in section.splitlines() if line.startswith(("- learned", "- Lyapunov"))]
    assert len(claims) == 3
    for line in claims:
        assert line in paper, line
    table = (ROOT / "results" / "benchmarks" / "table.md").read_text()
    rows = [r for r in _rows(section) if not r.startswith("| system")]
    assert len(rows) == 5
    for row in rows:
        assert row in table, row


def test_readme_result_tables_are_the_results_files():
    """Every table row docs/paper.md shows for a problem run is a row of that run's results/*/table.md,
    and the paper's claims are the ones the main command printed."""
    for name in ("planar_quadrotor_payload", "planar_quadrotor_nominal", "van_der_pol_reversed"):
        section = _section("docs/paper.md", f"**{name}**", "\n\n**")
        table = (ROOT / "results" / name / "table.md").read_text()
        rows = [r for r in _rows(section) if r.split("|")[1].strip() in ("rays", "sampling", "grid")]
        assert len(rows) == 3, name
        for row in rows:
            assert row in table, (name, row)
    paper = (ROOT / "results" / "paper" / "table.md").read_text()
    section = _section("docs/paper.md", "## The paper's Table I, reproduced")
    rows = [r for r in _rows(section) if not r.startswith("| technique")]
    claims = [line for line in section.splitlines() if line.startswith("- learned") or line.startswith("- Lyapunov")]
    assert len(rows) == 14 and len(claims) == 7
    for line in rows + claims:
        assert line in paper, line


def test_validated_shares_quoted_are_the_results_files():
    """The certified shares the README's estimator table and docs/concepts.md quote for `validated`
    are the ones its runs wrote, with their areas and wall times."""
    row = next(r for r in README.read_text().splitlines() if r.startswith("| `validated`"))
    concepts = " ".join(_text("docs/concepts.md").split())
    for name in ("van_der_pol_reversed", "planar_quadrotor_validated", "planar_quadrotor_payload_validated",
                 "planar_quadrotor_learned_model"):
        summary = json.loads((ROOT / "results" / name / "summary.json").read_text())
        est = summary["estimates"]
        share = f"{100 * est['validated']['area'] / est['rays']['area']:.1f} % of the rays area"
        assert share in row and share in (ROOT / "results" / name / "table.md").read_text(), (name, share)
        assert f"`results/{name}/`" in concepts, name
    est = json.loads((ROOT / "results" / "planar_quadrotor_validated" / "summary.json").read_text())
    wall = f"{est['machine']['run_wall_time_s']:.0f} s"
    assert f"in {wall})" in row and f"in {wall} on 2 cores" in concepts, wall
    area = f"{est['estimates']['validated']['area']:,.0f} m^2"
    assert area in concepts, area


def test_the_payload_plants_validated_numbers_are_the_results_files():
    """docs/concepts.md's paragraph on the payload plant (kinks) and the README's row quote its run."""
    concepts = " ".join(_text("docs/concepts.md").split())
    row = next(r for r in README.read_text().splitlines() if r.startswith("| `validated`"))
    summary = json.loads((ROOT / "results" / "planar_quadrotor_payload_validated" / "summary.json").read_text())
    est, v = summary["estimates"], summary["estimates"]["validated"]
    sizes = np.array(v["cells"]["rows"])[:, 2]
    counts = ", ".join(f"{int((sizes == s).sum())} of {s:g} m" for s in sorted(set(sizes), reverse=True))
    wall = f"in {summary['machine']['run_wall_time_s']:.0f} s"
    for quoted in (f"{v['area']:,.0f} m^2", wall + " on 2 cores", f"{v['n_certified']} cells ({counts})",
                   f"within {v['time_to_enter_max']:.1f} s of flow", f"is {est['robust']['area']:.3g} m^2 of the slice",
                   f"level {est['robust']['level']:.3g}",
                   f"{round(v['flow_steps'] / v['n_integrated'], -1):,.0f} set-steps per integrated cell"):
        assert quoted in concepts, quoted
    assert wall in row
    cost = {}
    for line in (ROOT / "results" / "validated_cost.md").read_text().splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) > 10 and cells[0] == "planar_quadrotor_payload_exact":
            cost[cells[2]] = cells
    assert cost["1"][6] == "64 of 64" and cost["2"][6] == "64 of 64"
    quoted = (f"costs {float(cost['2'][8]):,.0f} us there against {float(cost['1'][8]):,.0f} us for a first-order one "
              f"({cost['2'][11]}; the nominal loop's")
    assert quoted in concepts, quoted
    assert f"`D^3 f` has {cost['2'][3].split('; ')[1]} instructions" in concepts


def test_the_papers_validated_comparison_is_the_results_file():
    """docs/paper.md's table of the paper's four controllers, proven cell by cell, is the run's."""
    summary = json.loads((ROOT / "results" / "paper_validated" / "summary.json").read_text())
    section = _section("docs/paper.md", "## The paper's comparison, proven cell by cell (`validated`)")
    table = [r for r in _rows(section) if not r.startswith("| controller")]
    assert len(table) == len(summary["controllers"]) == 4
    for row, (name, e) in zip(table, summary["controllers"].items()):
        v, r, rb = e["estimates"]["validated"], e["estimates"]["rays"], e["estimates"]["robust"]
        assert row == (f"| {name} | {r['area']:,.0f} | {rb['area']:.3g} | {v['area']:,.1f} | "
                       f"{100 * v['area'] / r['area']:.2f} % | {v['n_certified']} | {v['time_to_enter_max']:.1f} | "
                       f"{v['wall_time_s']:.0f} |"), (row, name)
    assert f"{summary['machine']['run_wall_time_s']:.0f} s on 2 cores" in section


def test_the_learned_loops_validated_numbers_are_the_results_files():
    """docs/concepts.md's paragraph on the learned model's loop quotes its run and the cost table."""
    concepts = " ".join(_text("docs/concepts.md").split())
    est = json.loads((ROOT / "results" / "planar_quadrotor_learned_model" / "summary.json").read_text())["estimates"]
    v = est["validated"]
    for quoted in (f"{v['n_certified']} cells of {v['finest_cell']:g} m", f"{v['area']:,.0f} m^2",
                   f"within {v['time_to_enter_max']:.1f} s", f"{est['rays']['area']:,.0f} m^2 by rays",
                   f"{v['flow_steps']:,} set-steps, {v['time_integrating_s']:.0f} s integrating", f"is {est['robust']['area']:.3g} m^2 of the slice",
                   f"level {est['robust']['level']:.5g}"):
        assert quoted in concepts, quoted
    rows = {}
    for line in (ROOT / "results" / "validated_cost.md").read_text().splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) > 10 and cells[0].startswith("planar_quadrotor_"):
            rows[(cells[0], cells[2])] = cells
    learned, nominal = "planar_quadrotor_learned_model", "planar_quadrotor_nominal"
    for order in ("1", "2"):
        a, b = float(rows[(learned, order)][8]), float(rows[(nominal, order)][8])
        assert f"{a:,.0f} us against {b:,.0f} us" in concepts, (order, a, b)
    assert f"({float(rows[(learned, '2')][8]) / float(rows[(nominal, '2')][8]):.0f}x)" in concepts
    instructions = rows[(learned, "2")][3].split("; ")
    assert f"{instructions[0]} instructions in `f`" in concepts and f"{instructions[1]} in `D^3 f`" in concepts
    median, largest = rows[(learned, "2")][13].split(", ")
    assert f"up to {float(largest):.2g}x the sampled magnitude (median {median})" in concepts


def test_readme_converged_set_levels_are_the_results():
    section = _section("docs/concepts.md", "## The converged set")
    for row in _rows(section)[1:]:
        cells = [c.strip() for c in row.strip("|").split("|")]
        name, level = cells[0], float(cells[2])
        summary = json.loads((ROOT / "results" / name / "summary.json").read_text())
        proven = summary["settings"]["converged_set"]["level"]
        assert abs(level - proven) <= 5e-4 * proven, (name, level, proven)


def test_readme_rk4_artefact_numbers_are_the_results_file():
    para = _section("docs/concepts.md", '**Most "diverged" quadrotor points are an RK4 artefact.**', "\n\n")
    table = (ROOT / "results" / "rk4_artefact.md").read_text()
    rows = {r.split("|")[1].strip(): [c.strip() for c in r.split("|")[2:-1]] for r in _rows(table)[1:]}
    assert "28,264 points" in para and "the 28264 points" in table
    for label, value in (("RK4, dt = 0.005", "624"), ("RK4, dt = 0.0025", "418"), ("dopri5, rtol = atol = 1e-6", "0")):
        assert rows[label][1] == value and value in para
    assert all(r[-1] == "True" for r in rows.values())
    assert "716 diverged" in para and "716 diverged" in table


def test_readme_sos_solver_table_is_the_results_file():
    section = _text("docs/paper.md").split("Solvers on the degree-1 program", 1)[1].split("\n\n", 2)[1]
    table = (ROOT / "results" / "sos_solvers.md").read_text()
    rows = [r for r in _rows(section) if not r.startswith("| multiplier")]
    assert len(rows) == 6
    for row in rows:
        assert row in table, row


def test_readme_benchmark_tables_are_the_results_files():
    for name in ("results/benchmarks/table.md", "results/volume_speed.md"):
        section = _section("docs/benchmarks.md", f"<!-- {name} -->", f"<!-- end of {name} -->")
        rows = _rows(section)
        assert len(rows) >= 7, name
        results = (ROOT / name).read_text()
        for row in rows:
            assert row in results, (name, row)
    # The acceptance numbers the prose quotes are the table's.
    table = (ROOT / "results" / "benchmarks" / "table.md").read_text()
    assert "| reversed Van der Pol, mu = 1 | quadratic V level | Drake 1.51 | 2.3045 | 2.3033 | level |" in table
    assert "| two-machine power system | quadratic V level | LyZNet | 1.04 | 1.0405 | level |" in table
    prose = _section("docs/benchmarks.md", "Certified fractions: ahead", "\n- **")
    for row in ("| reversed Van der Pol, mu = 1 | certified fraction (neural V) | LyZNet | 94.78 % | 99.18 % | **casroa** |",
                "| reversed Van der Pol, mu = 3 | certified fraction (neural V) | LyZNet | 85.21 % | 98.22 % | **casroa** |",
                "| two-machine power system | certified fraction (neural V) | LyZNet | 82.34 % | 98.84 % | **casroa** |"):
        assert row in table, row
        assert row.split("|")[5].strip() in prose


def test_readme_lyapunov_rows_are_the_results_file():
    section = _section("docs/paper.md", "**planar_quadrotor_lyapunov**")
    table = (ROOT / "results" / "planar_quadrotor_lyapunov" / "table.md").read_text()
    rows = [r for r in _rows(section) if r.split("|")[1].strip() in ("rays", "sos", "lyapunov")]
    assert len(rows) == 3
    for row in rows:
        assert row in table, row
    assert "10,085.7" in rows[2] and "proven" in rows[2]


def test_readme_quadrotor3d_section_is_the_results_files():
    section = _section("docs/quadrotor3d.md", "## The 3-D quadrotor: the paper's future work")
    table = (ROOT / "results" / "quadrotor3d" / "table.md").read_text()
    every = [r for r in _rows(section) if r.startswith(("| x-y", "| x-z", "| phi-theta"))]
    assert len(every) == 12
    for row in every:
        assert row in table.split("## Every slice", 1)[1], row
    speed = (ROOT / "results" / "quadrotor3d_speed.md").read_text()
    rows = [r for r in _rows(section) if "RK4" in r or "compiled" in r]
    assert len(rows) == 6
    for row in rows:
        assert row in speed, row
    summary = json.loads((ROOT / "results" / "quadrotor3d" / "summary.json").read_text())
    assert summary["learning"]["reused_from_cache"] is False  # the time quoted includes the training
    assert f"took {summary['machine']['run_wall_time_s']:.0f} s on 2 cores" in section
    for quoted in re.findall(r"\d+\.\d+ % \[\d+\.\d+ %, \d+\.\d+ %\]", section):
        assert quoted in table, quoted
    jacobian = next(line for line in table.splitlines() if line.startswith("Learned model's linearisation"))
    assert jacobian in section
    no_dither = (ROOT / "results" / "quadrotor3d_no_dither" / "table.md").read_text()
    assert next(line for line in no_dither.splitlines() if line.startswith("Learned model's linearisation")) in section
