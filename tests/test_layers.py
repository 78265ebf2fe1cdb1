"""The layers of docs/architecture.md against the imports of pdjax/ and inverse/: no module imports from a
layer above its own, no imports go round in a circle (imports inside functions included), and every
module is placed.  Read from the source with `ast`, so nothing is imported."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("pdjax", "inverse")


def modules(root: Path = ROOT) -> dict[str, Path]:
    """Dotted module name -> file, for every module of the packages (a package by its __init__)."""
    out = {}
    for pkg in PACKAGES:
        for f in sorted((root / pkg).rglob("*.py")):
            parts = f.relative_to(root).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    return out


def _typing_only(tree: ast.Module) -> set[int]:
    """ids of the import nodes under ``if TYPE_CHECKING:`` (annotations only, never executed)."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            out.update(id(n) for n in ast.walk(node) if isinstance(n, (ast.Import, ast.ImportFrom)))
    return out


def _targets(name: str, is_package: bool, node: ast.AST, known: set[str]) -> list[str]:
    """The package modules an import node loads: ``from pdjax import metrics`` is pdjax.metrics,
    ``from pdjax.scene import Scene`` pdjax.scene; relative imports resolved against ``name``."""
    if isinstance(node, ast.Import):
        found = [a.name for a in node.names]
    else:
        base = node.module or ""
        if node.level:
            here = name.split(".") if is_package else name.split(".")[:-1]
            here = here[:len(here) - (node.level - 1)]
            base = ".".join(here + ([base] if base else []))
        found = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
    return [t for t in found if t in known and t != name]


def imports(mods: dict[str, Path]) -> dict[str, set[str]]:
    """Module -> the package modules it imports, at its top or inside functions."""
    known, out = set(mods), {}
    for name, path in mods.items():
        tree = ast.parse(path.read_text())
        skip = _typing_only(tree)
        out[name] = {t for node in ast.walk(tree) if isinstance(node, (ast.Import, ast.ImportFrom))
                     and id(node) not in skip for t in _targets(name, path.name == "__init__.py", node, known)}
    return out


def read_layers(text: str) -> list[tuple[str, list[str]]]:
    """The numbered layer lines of architecture.md's "Layers" block: [(title, [module patterns])], bottom first."""
    section = text.split("## Layers", 1)[1]
    block = section.split("```", 2)[1]
    layers = []
    for line in block.strip().splitlines():
        m = re.fullmatch(r"(\d+) ([^:]+): (.+)", line.strip())
        assert m, f"docs/architecture.md: layer line {line!r} is not 'N title: modules'"
        assert int(m.group(1)) == len(layers) + 1, f"layer {m.group(1)} is out of order"
        layers.append((m.group(2), m.group(3).split()))
    return layers


def placement(mods, layers) -> dict[str, int]:
    """Module -> its layer's index: the layer naming it, else the one whose ``prefix.*`` is the longest match."""
    exact = {p: i for i, (_, pats) in enumerate(layers) for p in pats if not p.endswith(".*")}
    wild = [(p[:-2], i) for i, (_, pats) in enumerate(layers) for p in pats if p.endswith(".*")]
    out = {}
    for m in mods:
        if m in exact:
            out[m] = exact[m]
            continue
        match = [(len(pre), i) for pre, i in wild if m.startswith(pre + ".")]
        if match:
            out[m] = max(match)[1]
    return out


def upward(graph: dict[str, set[str]], layer: dict[str, int]) -> list[str]:
    """'a -> b' for each import of a module from a higher layer."""
    return sorted(f"{a} -> {b}" for a, bs in graph.items() for b in bs if layer[b] > layer[a])


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import circles: strongly connected sets of more than one module (Tarjan's algorithm)."""
    index, low, stack, on, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


@pytest.fixture(scope="module")
def project():
    mods = modules()
    layers = read_layers((ROOT / "docs" / "architecture.md").read_text())
    return mods, imports(mods), layers, placement(mods, layers)


def test_every_module_has_a_layer(project):
    mods, _, _, layer = project
    missing = sorted(set(mods) - set(layer))
    assert not missing, f"modules docs/architecture.md's layers do not place: {missing}"


def test_the_layers_name_no_module_that_is_gone(project):
    mods, _, layers, _ = project
    names = lambda p: any(m.startswith(p[:-2] + ".") for m in mods) if p.endswith(".*") else p in mods  # noqa: E731
    stale = [p for _, pats in layers for p in pats if not names(p)]
    assert not stale, f"docs/architecture.md's layers name modules that do not exist: {stale}"


def test_no_module_imports_from_a_layer_above(project):
    _, graph, _, layer = project
    assert upward(graph, layer) == []


def test_no_import_circle(project):
    _, graph, _, _ = project
    assert cycles(graph) == []


def test_the_checks_find_an_upward_import_and_a_circle(tmp_path):
    """The checkers on a made-up package: a low module importing a high one inside a function, and back."""
    pkg = tmp_path / "pdjax"
    pkg.mkdir()
    (tmp_path / "inverse").mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "low.py").write_text("def f():\n    from pdjax import high\n")
    (pkg / "high.py").write_text("from pdjax.low import f\nfrom typing import TYPE_CHECKING\n"
                                 "if TYPE_CHECKING:\n    from pdjax import other\n")
    (pkg / "other.py").write_text("from . import high\n")
    mods = modules(tmp_path)
    graph = imports(mods)
    assert graph["pdjax.high"] == {"pdjax.low"}  # the TYPE_CHECKING import is left out
    assert graph["pdjax.other"] == {"pdjax.high"}  # a relative import, resolved
    layers = read_layers("## Layers\n```\n1 base: pdjax pdjax.low\n2 top: pdjax.high pdjax.other\n```\n")
    layer = placement(mods, layers)
    assert upward(graph, layer) == ["pdjax.low -> pdjax.high"]
    assert cycles(graph) == [["pdjax.high", "pdjax.low"]]
