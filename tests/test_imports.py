"""The shape of the package, read from its source (ast; nothing is imported):

- no import cycle between jaxsoft modules, counting imports inside functions (a lazy
  import only hides a cycle until the function runs) and the package ``__init__`` that
  importing a submodule runs first;
- the library never imports the command line (``jaxsoft.cli``) or the planner (``app``);
- every module belongs to one layer of :data:`LAYERS` and imports only from its own layer
  or lower ones. The README's architecture section shows the same layers, in this order.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "jaxsoft"

# Bottom to top: (layer name, module prefixes). A module may import modules of its own
# layer and of the layers below it. The README's architecture section mirrors this list.
LAYERS = [
    ("foundation", ["jaxsoft.errors", "jaxsoft.files", "jaxsoft.reading", "jaxsoft.validate", "jaxsoft.sizes", "jaxsoft.progress", "jaxsoft.compile_cache", "jaxsoft.linalg",
                    "jaxsoft.geometry", "jaxsoft.geometry_np", "jaxsoft.plotting", "jaxsoft.shipped"]),
    ("robots and kinematics", ["jaxsoft.robot", "jaxsoft.kinematics", "jaxsoft.metrics"]),
    ("ik, joint paths, tracking, collision", ["jaxsoft.ik", "jaxsoft.joint_paths", "jaxsoft.tracking", "jaxsoft.collision"]),
    ("workspace tables", ["jaxsoft.tables"]),
    ("placement", ["jaxsoft.placement"]),
    ("verification", ["jaxsoft.verify"]),
    ("calibration, control, simulation", ["jaxsoft.calibration", "jaxsoft.control", "jaxsoft.sim"]),
    ("coordination, hardware bridge", ["jaxsoft.coordinated", "jaxsoft.bridge"]),
    ("studies", ["jaxsoft.studies"]),
    ("command line", ["jaxsoft.cli"]),
]
ROOT_MODULE = "jaxsoft"  # the lazy public API table: imports nothing at import time
FRONT_ENDS = ("jaxsoft.cli", "app")  # the library never imports these


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py")) if "__pycache__" not in p.parts}


def _is_package(name: str, modules: dict) -> bool:
    return name in modules and modules[name].name == "__init__.py"


def _imports(name: str, path: Path, modules: dict) -> set[str]:
    """Modules (jaxsoft.* or app.*) that ``name`` imports anywhere in its body."""
    package = name if _is_package(name, modules) else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            # ``from pkg import sub`` imports the submodule when there is one.
            subs = {f"{mod}.{a.name}" for a in node.names if f"{mod}.{a.name}" in modules}
            out |= subs or {mod}
            if subs and len(subs) < len(node.names):
                out.add(mod)
    return {m for m in out if m.split(".")[0] in ("jaxsoft", "app")}


def _graph() -> dict[str, set[str]]:
    """Module -> jaxsoft modules it imports, plus the package ``__init__``s that importing
    them runs (those outside the importer's own package; the root's lazy table excluded)."""
    modules = _modules()
    graph = {}
    for name, path in modules.items():
        deps = set()
        for m in _imports(name, path, modules):
            deps.add(m)
            parts = m.split(".")
            for i in range(2, len(parts)):
                parent = ".".join(parts[:i])
                if not (name == parent or name.startswith(parent + ".")):
                    deps.add(parent)
        graph[name] = {d for d in deps if d != name and d != ROOT_MODULE}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan), each as one
    cycle through its members."""
    index, low, stack, on, comps = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in graph:
                continue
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
                comps.append(_cycle_in(graph, set(comp)))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return comps


def _cycle_in(graph, comp: set) -> list[str]:
    """One shortest cycle through the component's first module: [start, ..., start]."""
    start = min(comp)
    prev, frontier = {start: None}, [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v] & comp):
                if w == start:
                    path = [v]
                    while prev[path[-1]] is not None:
                        path.append(prev[path[-1]])
                    return path[::-1] + [start]
                if w not in prev:
                    prev[w] = v
                    nxt.append(w)
        frontier = nxt
    return sorted(comp)  # not reached: a component's members lie on a cycle


def _layer_of(name: str) -> int | None:
    best = None
    for i, (_, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            if name == p or name.startswith(p + "."):
                if best is None or len(p) > best[1]:
                    best = (i, len(p))
    return None if best is None else best[0]


def test_no_import_cycle():
    cycles = _cycles(_graph())
    assert not cycles, "import cycles between jaxsoft modules:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_library_never_imports_the_front_ends():
    bad = [f"{m} imports {d}" for m, deps in _graph().items() if not m.startswith("jaxsoft.cli")
           for d in sorted(deps) if any(d == f or d.startswith(f + ".") for f in FRONT_ENDS)]
    assert not bad, "library modules import the command line or the planner:\n" + "\n".join(bad)


def test_every_module_has_a_layer():
    missing = sorted(m for m in _modules() if m != ROOT_MODULE and _layer_of(m) is None)
    assert not missing, (f"modules in no layer of tests/test_imports.py LAYERS: {missing}; add them there and to "
                         f"the README's architecture section")


def test_imports_follow_the_layers():
    bad = []
    for m, deps in sorted(_graph().items()):
        lm = _layer_of(m)
        for d in sorted(deps):
            ld = _layer_of(d)
            if lm is not None and ld is not None and ld > lm:
                bad.append(f"{m} ({LAYERS[lm][0]}) imports {d} ({LAYERS[ld][0]})")
    assert not bad, "imports against the layering (a lower layer imports a higher one):\n" + "\n".join(bad)


@pytest.mark.parametrize("source, expect", [
    ("from jaxsoft.placement import ik_check", {"jaxsoft.placement.ik_check"}),
    ("from jaxsoft.placement.ik_check import check_ik", {"jaxsoft.placement.ik_check"}),
    ("import jaxsoft.verify.run as r", {"jaxsoft.verify.run"}),
    ("def f():\n    from .objective import pose_values", {"jaxsoft.placement.objective"}),
    ("from . import ga, task", {"jaxsoft.placement.ga", "jaxsoft.placement.task"}),
    ("import numpy, app.jobs", {"app.jobs"}),
])
def test_import_parser(tmp_path, source, expect):
    # The parser the checks above rely on: absolute, relative and function-level imports.
    path = tmp_path / "m.py"
    path.write_text(source)
    assert _imports("jaxsoft.placement.m", path, _modules()) == expect


def test_cycle_finder():
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(g) == [["a", "b", "c", "a"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def _readme_layers() -> list[tuple[str, list[str]]]:
    """(layer, modules) rows of the README's architecture table, bottom to top."""
    text = (ROOT / "README.md").read_text()
    section = text.split("\n## Architecture", 1)[1].split("\n## ", 1)[0]
    rows = []
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 3 and "`" in cells[1] and not cells[0].startswith(("layer", "extension")) \
                and not set(cells[0]) <= set("-"):
            rows.append((cells[0], [m.strip().strip("`") for m in cells[1].split(",")]))
    return rows


def test_readme_architecture_matches_layers():
    rows = _readme_layers()
    expected = [(name, [p.removeprefix("jaxsoft.") for p in prefixes]) for name, prefixes in LAYERS]
    assert [r[0] for r in rows] == [e[0] for e in expected], "README architecture layers differ from LAYERS"
    for (name, mods), (_, want) in zip(rows, expected):
        assert mods == want, f"README architecture row {name!r} lists {mods}, LAYERS has {want}"
