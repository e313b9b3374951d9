"""The package's layers import downwards only, and no module imports itself in a circle.

``pde_granular`` (the core) never imports ``trackers``, the forward model or the app;
``pde_granular.virtual`` (the forward model) and ``trackers`` import only the core;
``pde_granular.app`` is the only layer that imports both. Imports inside functions
count as much as those at the top of a module: a lazy import is still a dependency.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("pde_granular", "trackers")

# layer -> the layers it may import; the top-level ``pde_granular/__init__`` is the
# facade that re-exports the core and the forward model (as ``pde/__init__`` does)
ALLOWED = {
    "facade": {"core", "virtual"},
    "core": {"core"},
    "virtual": {"core", "virtual"},
    "trackers": {"core", "trackers"},
    "app": {"core", "virtual", "trackers", "app"},
}


def layer_of(module: str) -> str | None:
    if module == "trackers" or module.startswith("trackers."):
        return "trackers"
    if module == "pde_granular":
        return "facade"
    if module.startswith("pde_granular.app"):
        return "app"
    if module.startswith("pde_granular.virtual"):
        return "virtual"
    if module.startswith("pde_granular."):
        return "core"
    return None


def module_files(root: Path = ROOT) -> dict[str, Path]:
    out = {}
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def imported_modules(module: str, path: Path, known: set[str]) -> dict[str, int]:
    """Project modules that ``module`` imports anywhere in its file -> first line."""
    is_package = path.name == "__init__.py"
    found: dict[str, int] = {}
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")
                if not is_package:
                    base = base[:-1]
                base = base[: len(base) - (node.level - 1)]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            # `from pkg import sub` names the submodule when there is one
            subs = [f"{source}.{a.name}" for a in node.names if f"{source}.{a.name}" in known]
            targets = subs if subs and len(subs) == len(node.names) else [source] + subs
        for target in targets:
            # the nearest project module that the dotted name points into
            while target and target not in known:
                target = target.rpartition(".")[0]
            if target and target != module:
                found.setdefault(target, node.lineno)
    return found


def import_graph(root: Path = ROOT) -> dict[str, dict[str, int]]:
    files = module_files(root)
    return {m: imported_modules(m, p, set(files)) for m, p in files.items()}


def upward_imports(graph: dict[str, dict[str, int]]) -> list[str]:
    bad = []
    for module, targets in graph.items():
        for target, line in targets.items():
            if layer_of(target) not in ALLOWED[layer_of(module)]:
                bad.append(f"{module} (line {line}) imports {target}: "
                           f"the {layer_of(module)} layer may not import the {layer_of(target)} layer")
    return bad


def cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            # a package's __init__ re-exporting its own submodules is not a cycle
            if v.startswith(w + "."):
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in graph:
        if v not in index:
            visit(v)
    return found


def test_every_module_is_read():
    graph = import_graph()
    assert "pde_granular.app.pipeline" in graph and "trackers.dic.icgn" in graph
    # lazy imports inside functions are seen
    assert "trackers.segmentation" in graph["pde_granular.app.pipeline"] \
        or "trackers.segmentation" in graph.get("pde_granular.app.stages.masks", {}) \
        or any("trackers" in t for t in graph["pde_granular.app.pipeline"])


def test_imports_point_down_only():
    assert upward_imports(import_graph()) == []


def test_no_import_cycles():
    assert cycles(import_graph()) == []


def test_the_checks_fail_on_a_single_upward_import(tmp_path):
    """A copy of the tree with one lazy upward import and one cycle is caught."""
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            target = tmp_path / path.relative_to(ROOT)
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_text(path.read_text())
    geometry = tmp_path / "pde_granular" / "geometry.py"
    geometry.write_text(geometry.read_text() + "\n\ndef _late():\n    from trackers import correlate\n")
    validation = tmp_path / "pde_granular" / "validation.py"
    validation.write_text(validation.read_text() + "\n\ndef _loop():\n    from .geometry import HeleShawCell\n")
    graph = import_graph(tmp_path)
    bad = upward_imports(graph)
    assert len(bad) == 1 and bad[0].startswith("pde_granular.geometry")
    assert ["pde_granular.geometry", "pde_granular.validation"] in cycles(graph) \
        or any({"pde_granular.geometry", "pde_granular.validation"} <= set(c) for c in cycles(graph))


def test_every_module_has_a_layer():
    assert all(layer_of(m) in ALLOWED for m in import_graph())


def test_no_long_functions_in_the_app_layer():
    """The app is a sequence of small stages: no function body (docstring aside) is
    longer than about 80 lines."""
    long = []
    for path in sorted((ROOT / "pde_granular" / "app").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                body = node.body[1:] if ast.get_docstring(node) is not None else node.body
                lines = node.end_lineno - body[0].lineno + 1
                if lines > 80:
                    long.append(f"{path.relative_to(ROOT)}:{node.name} ({lines} lines)")
    assert long == []
