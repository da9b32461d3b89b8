"""The package's layers, read from the source: no import circle, no import against the declared order
(``casroa/_layers.py``), nothing importing the package root; and the architecture page draws the
same order."""

import ast
import importlib.util
from pathlib import Path

import pytest

from casroa._layers import LAYERS

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "casroa"


def module_name(path: Path, package: Path) -> str:
    parts = list(path.relative_to(package.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(package: Path) -> dict[str, set[str]]:
    """Every module of ``package`` -> the package's modules it imports anywhere in its body (lazy
    imports inside functions included: a circle they hide is still a circle)."""
    modules = {module_name(p, package): p for p in package.rglob("*.py")}
    top = package.name
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        edges = set()
        pkg = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                edges |= {a.name for a in node.names if a.name.split(".")[0] == top}
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:  # relative: from the module's own package
                    base = ".".join(pkg.split(".")[:len(pkg.split(".")) - node.level + 1] + ([base] if base else []))
                if base.split(".")[0] != top:
                    continue
                for a in node.names:  # "from casroa.x import y" names the module casroa.x.y when there is one
                    edges.add(f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base)
        graph[name] = {e for e in edges if e != name}
    return graph


def room(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle of ``graph`` (a list of modules, the first repeated at the end), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str):
        state[m] = 1
        stack.append(m)
        for n in sorted(graph.get(m, ())):
            if state.get(n) == 1:
                return stack[stack.index(n):] + [n]
            if n not in state:
                found = visit(n)
                if found:
                    return found
        state[m] = 2
        stack.pop()
        return None

    for m in sorted(graph):
        if m not in state:
            found = visit(m)
            if found:
                return found
    return None


def violations(graph: dict[str, set[str]], layers=LAYERS) -> list[str]:
    layer_of = {r: k for k, rooms in enumerate(layers) for r in rooms}
    out = []
    for m, edges in sorted(graph.items()):
        a = room(m)
        for n in sorted(edges):
            b = room(n)
            if not b:
                out.append(f"{m} imports the package root")
            elif a and a != b and (a not in layer_of or b not in layer_of or layer_of[b] >= layer_of[a]):
                out.append(f"{m} ({a}, layer {layer_of.get(a)}) imports {n} ({b}, layer {layer_of.get(b)})")
    return out


def test_casroa_has_no_import_circle_and_no_import_against_the_layers():
    graph = import_graph(PACKAGE)
    assert cycle(graph) is None, " -> ".join(cycle(graph))
    assert violations(graph) == []
    rooms = {room(m) for m in graph if room(m)}
    declared = {r for layer in LAYERS for r in layer}
    assert rooms == declared, (rooms - declared, declared - rooms)  # every room has its place, and no more


@pytest.fixture
def planted(tmp_path):
    """A copy of a tiny package in the same shape, to plant faults in."""
    pkg = tmp_path / "casroa"
    (pkg / "low").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "low" / "__init__.py").write_text("")
    (pkg / "low" / "a.py").write_text("from casroa.low import b\n")
    (pkg / "low" / "b.py").write_text("X = 1\n")
    (pkg / "high.py").write_text("from casroa.low.b import X\n")
    return pkg


def test_the_layer_test_fails_on_a_planted_cycle_and_an_upward_import(planted):
    layers = (("low",), ("high",))
    graph = import_graph(planted)
    assert cycle(graph) is None and violations(graph, layers) == []
    # A circle hidden in a function, as lazy imports hide them.
    (planted / "low" / "b.py").write_text("def f():\n    from casroa.low.a import g\n")
    found = cycle(import_graph(planted))
    assert found is not None and found[0] == found[-1] and set(found) == {"casroa.low.a", "casroa.low.b"}
    (planted / "low" / "b.py").write_text("from casroa.high import X\n")  # upward
    assert violations(import_graph(planted), layers) == [
        "casroa.low.b (low, layer 0) imports casroa.high (high, layer 1)"]
    (planted / "low" / "b.py").write_text("import casroa\n")  # the package root
    assert violations(import_graph(planted), layers) == ["casroa.low.b imports the package root"]


def test_importing_the_errors_loads_no_numerical_library():
    import subprocess
    import sys

    code = ("import sys, casroa.errors, casroa.jsonable; "
            "print(sorted(m for m in ('casadi', 'cvxpy', 'torch', 'matplotlib') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_the_architecture_page_draws_the_declared_order():
    text = (ROOT / "docs" / "architecture.md").read_text()
    positions = [text.find(f"`{r}`") for layer in LAYERS for r in layer if r != "_layers"]
    assert all(p >= 0 for p in positions)
    firsts = [text.find(f"`{layer[0]}`") for layer in LAYERS]
    assert firsts == sorted(firsts)  # the layers in their order, lowest first
    assert importlib.util.find_spec("casroa._layers") is not None
