"""cellmig's modules import only downward (docs/architecture.md, "Layers"): every import,
those inside functions included, goes to a lower layer or to a module of the same layer
that does not import back, and no set of modules imports itself round."""
from __future__ import annotations

import ast
import os

from conftest import ROOT

PKG = os.path.join(ROOT, "cellmig")

# lowest first; a module belongs to the first prefix that names it
LAYERS = [
    ("core", ["cellmig", "cellmig.core"]),
    ("physics", ["cellmig.registries", "cellmig.physics", "cellmig.materials", "cellmig.domains"]),
    ("accuracy", ["cellmig.accuracy"]),
    ("config", ["cellmig.config"]),
    ("post-processing", ["cellmig.post"]),
    ("model", ["cellmig.model"]),
    ("fit", ["cellmig.fit"]),
    ("application", ["cellmig.app"]),
    ("command line", ["cellmig.cli", "cellmig.__main__"]),
]


def modules(pkg=PKG) -> dict[str, str]:
    out = {}
    for d, _, files in os.walk(pkg):
        for f in files:
            if f.endswith(".py"):
                path = os.path.join(d, f)
                name = os.path.relpath(path, os.path.dirname(pkg))[:-3].replace(os.sep, ".")
                out[name.removesuffix(".__init__")] = path
    return out


def imports(mods: dict[str, str]) -> dict[str, set[str]]:
    """module -> the cellmig modules it imports anywhere in its text (`from a import b` counts
    as importing a.b where a.b is a module, else a)."""
    graph = {}
    for name, path in mods.items():
        package = name if path.endswith("__init__.py") else name.rpartition(".")[0]
        targets = set()
        for node in ast.walk(ast.parse(open(path).read(), path)):
            if isinstance(node, ast.Import):
                wanted = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parts = package.split(".")
                    base = ".".join(parts[: len(parts) - node.level + 1] + ([base] if base else []))
                wanted = [base] + [f"{base}.{a.name}" for a in node.names]
            else:
                continue
            for t in wanted:
                while t and t not in mods:
                    t = t.rpartition(".")[0]
                if t and t != name:
                    targets.add(t)
        graph[name] = targets
    return graph


def layer(name: str) -> int:
    best = None
    for rank, (_, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            if name == p or name.startswith(p + "."):
                if best is None or len(p) > best[1]:
                    best = (rank, len(p))
    assert best is not None, f"{name} is in no layer: add it to LAYERS and docs/architecture.md"
    return best[0]


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter[0]; counter[0] += 1; stack.append(root); on.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter[0]; counter[0] += 1; stack.append(w); on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop(); on.discard(w); comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
    return out


def test_every_import_goes_down():
    graph = imports(modules())
    upward = sorted(f"{a} ({LAYERS[layer(a)][0]}) imports {b} ({LAYERS[layer(b)][0]})"
                    for a, targets in graph.items() for b in targets if layer(b) > layer(a))
    assert not upward, "upward imports:\n" + "\n".join(upward)


def test_no_import_cycle():
    found = cycles(imports(modules()))
    assert not found, "import cycles:\n" + "\n".join(" <-> ".join(c) for c in found)


def string_imports(mods: dict[str, str]) -> list[str]:
    """Imports the walk above cannot follow: importlib.import_module / __import__ of a literal
    cellmig module name (a user's or a plugin's module, named at run time, is not one)."""
    found = []
    for name, path in mods.items():
        for node in ast.walk(ast.parse(open(path).read(), path)):
            if isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
                f = node.func
                called = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
                arg = node.args[0].value
                if called in ("import_module", "__import__") and isinstance(arg, str) and arg.startswith("cellmig"):
                    found.append(f"{name}:{node.lineno} imports {arg!r} by name")
    return found


def test_no_module_is_imported_by_a_name_in_a_string():
    found = string_imports(modules())
    assert not found, "\n".join(found)


def test_the_layers_are_the_ones_docs_architecture_md_draws():
    """The table of docs/architecture.md, "Layers", names the same folders in the same order."""
    text = open(os.path.join(ROOT, "docs", "architecture.md")).read()
    table = text.split("## Layers", 1)[1].split("\n## ", 1)[0]
    rows = [line.split("|")[2] for line in table.splitlines() if line.startswith("| ") and "`cellmig" in line]
    documented = [sorted(p.strip("`/ ").replace("/", ".").removesuffix(".py") for p in row.split(","))
                  for row in rows]
    drawn = [sorted(p for p in prefixes if p != "cellmig") for _, prefixes in LAYERS]
    assert documented == drawn


def test_the_checks_see_a_cycle_and_an_upward_import(tmp_path):
    """The walk counts imports inside functions and relative ones."""
    pkg = tmp_path / "cellmig"
    (pkg / "core").mkdir(parents=True)
    (pkg / "app").mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "core" / "__init__.py").write_text("")
    (pkg / "app" / "__init__.py").write_text("")
    (pkg / "core" / "a.py").write_text("def f():\n    from cellmig.app import b\n")
    (pkg / "app" / "b.py").write_text("from ..core import a\n")
    (pkg / "app" / "c.py").write_text("import importlib\nimportlib.import_module('cellmig.core.a')\n")
    assert string_imports(modules(str(pkg))) == ["cellmig.app.c:2 imports 'cellmig.core.a' by name"]
    (pkg / "app" / "c.py").unlink()
    graph = imports(modules(str(pkg)))
    assert graph["cellmig.core.a"] == {"cellmig.app", "cellmig.app.b"}
    assert "cellmig.core.a" in graph["cellmig.app.b"]
    assert cycles(graph) == [["cellmig.app.b", "cellmig.core.a"]]
    assert layer("cellmig.app.b") > layer("cellmig.core.a")
