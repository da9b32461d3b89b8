"""The problem-file reference documents every key: every field of every table's settings class has a
description, every key the shipped problem files use is in it, and docs/problem-files.md is the page
the code generates."""

import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from casroa.problems.reference import (
    TABLES,
    documented_keys,
    problem_file_reference,
    table_keys,
)

ROOT = Path(__file__).resolve().parent.parent
FILES = sorted((ROOT / "problems").rglob("*.toml")) + sorted((ROOT / "tests" / "data").glob("*.toml"))
# Tables whose contents are passed on whole (a factory's keyword arguments, a model's parameters).
FREE = {"model.parameters", "disturbance.parameters", "compare.custom.parameters"}
# Arrays of tables: where each entry's keys are documented; a nested table of an entry is that estimator's.
ENTRIES = {"slice.also": "slice", "compare.custom": None, "benchmark.peers": "benchmark.peers"}


def used_keys(data: dict, table: str = "") -> list[tuple[str, str]]:
    """``(table, key)`` of every key of a problem file's TOML."""
    out = []
    for key, value in data.items():
        path = f"{table}.{key}" if table else key
        if path in FREE or (table == "" and key == "learning"):
            out += used_keys(value, path) if key == "learning" else []
            continue
        if isinstance(value, dict) and (table == "" or path in dict(documented_keys())):
            out += used_keys(value, path)
        elif path in ENTRIES and isinstance(value, list):
            out.append((table, key))
            for entry in value:
                for k, v in entry.items():
                    if isinstance(v, dict) and path == "slice.also":
                        out += used_keys(v, f"estimators.{k}")
                    elif ENTRIES[path] is not None and k != "states":
                        out.append((ENTRIES[path], k))
        else:
            out.append((table, key))
    return out


def test_every_field_of_every_table_is_described():
    for table, what, cls in TABLES:
        assert what, table
        if cls is not None:
            undocumented = [key for key, _, _, doc in table_keys(cls) if not doc]
            assert undocumented == [], (table, undocumented)


def test_every_key_the_problem_files_use_is_in_the_reference():
    documented = documented_keys()
    assert len(FILES) > 15
    for path in FILES:
        data = tomllib.loads(path.read_text())
        for table, key in used_keys(data):
            if table in ("", "learning"):  # tables themselves
                continue
            assert key in documented.get(table, set()), (path.name, table, key)


def test_the_reference_page_is_the_generated_one():
    page = (ROOT / "docs" / "problem-files.md").read_text()
    assert page == problem_file_reference(), "regenerate: python -m casroa.problems.reference > docs/problem-files.md"
