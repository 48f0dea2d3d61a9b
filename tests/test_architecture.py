"""The layout rules of docs/ARCHITECTURE.md, checked on the source: which package may import
which, no import cycle between packages, small files, no loose modules in physflow/."""

import ast
import collections
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# installed name -> folder (pyproject's package-dir)
FOLDERS = {"physflow": "physflow", "physflow.kernels": "kernels", "physflow.tasks": "tasks", "physflow.robots": "robots"}
PACKAGES = ("kernels", "robots", "sim", "tasks", "flow", "plan", "viz", "run")
SHARED = {"physflow", "physflow.files"}  # the package root and the one small shared module
# package -> the packages it may import (besides itself and the shared modules)
ALLOWED = {
    "kernels": set(),
    "robots": set(),
    "sim": {"kernels"},
    "tasks": {"robots", "sim"},
    "flow": {"sim", "tasks"},  # tasks: only the embedded video renderer, see FLOW_TASKS
    "plan": {"robots", "sim"},
    "viz": {"sim", "flow"},
    "run": {"kernels", "robots", "sim", "tasks", "flow", "plan", "viz"},
    "cli": {"run", "robots", "viz"},
}
FLOW_TASKS = {"physflow.flow.task_video"}  # renders the imagined video in the task's scene
MAX_LINES = 420


def _module_name(path: Path) -> str:
    for name, folder in sorted(FOLDERS.items(), key=lambda kv: -len(kv[0])):
        try:
            rel = path.relative_to(ROOT / folder)
        except ValueError:
            continue
        parts = list(rel.with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        return ".".join([name] + parts)
    raise ValueError(path)


def _sources():
    for folder in FOLDERS.values():
        yield from sorted((ROOT / folder).rglob("*.py"))


def _imports(path: Path, name: str | None = None) -> set[str]:
    """Every physflow module ``path`` (module ``name``) imports, at module level or inside functions."""
    name, tree = name or _module_name(path), ast.parse(path.read_text())
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1] + ([base] if base else []))
            targets = [base] + [f"{base}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        else:
            continue
        found.update(t for t in targets if t.split(".")[0] == "physflow")
    return found


def _package(module: str) -> str:
    parts = module.split(".")
    if len(parts) > 1 and parts[1] in PACKAGES + ("cli",):
        return parts[1]
    return module


GRAPH = {_module_name(p): _imports(p) for p in _sources()}
KNOWN = set(GRAPH)


def _resolve(target: str) -> str | None:
    """The module ``target`` names (``from pkg import name`` may name a module or an attribute)."""
    while target and target not in KNOWN:
        target = target.rsplit(".", 1)[0] if "." in target else ""
    return target or None


def test_packages_import_only_what_they_may():
    bad = []
    for module, targets in GRAPH.items():
        src = _package(module)
        for target in filter(None, map(_resolve, targets)):
            dst = _package(target)
            if dst == src or target in SHARED:
                continue
            if src == "flow" and dst == "tasks" and module not in FLOW_TASKS:
                bad.append(f"{module} -> {target} (only {sorted(FLOW_TASKS)} may)")
            elif src not in ALLOWED or dst not in ALLOWED[src]:
                bad.append(f"{module} -> {target}")
    assert not bad, "imports across the layout's rules:\n" + "\n".join(sorted(bad))


def test_only_run_combines_flow_plan_and_tasks():
    uses = collections.defaultdict(set)
    for module, targets in GRAPH.items():
        for target in filter(None, map(_resolve, targets)):
            if _package(target) in ("flow", "plan", "tasks"):
                uses[_package(module)].add(_package(target))
    mixers = {p for p, used in uses.items() if len(used - {p}) > 1}
    assert mixers <= {"run"}, f"packages that import more than one of flow, plan, tasks: {sorted(mixers)}"


def test_no_import_cycle_between_packages():
    edges = collections.defaultdict(set)
    for module, targets in GRAPH.items():
        for target in filter(None, map(_resolve, targets)):
            a, b = _package(module), _package(target)
            if a != b and a in PACKAGES + ("cli",) and b in PACKAGES:
                edges[a].add(b)
    state: dict[str, int] = {}

    def visit(node, path):
        state[node] = 1
        for nxt in edges[node]:
            if state.get(nxt) == 1:
                pytest.fail("import cycle: " + " -> ".join(path + [node, nxt]))
            if nxt not in state:
                visit(nxt, path + [node])
        state[node] = 2

    for node in list(edges):
        if node not in state:
            visit(node, [])


def test_no_loose_modules_and_no_long_files():
    loose = sorted(p.name for p in (ROOT / "physflow").glob("*.py"))
    assert loose == ["__init__.py", "cli.py", "files.py"], loose
    long = [f"{p.relative_to(ROOT)}: {n}" for p in _sources() if (n := len(p.read_text().splitlines())) > MAX_LINES]
    assert not long, f"files over {MAX_LINES} lines: {long}"


def test_the_checker_sees_imports_of_every_form(tmp_path):
    """Absolute, relative and function-level imports are all seen (the rules would bite)."""
    src = tmp_path / "bad.py"
    src.write_text("from physflow.plan.types import Plan\nfrom ..flow import types\n"
                   "def f():\n    import physflow.run.config\n")
    found = _imports(src, "physflow.sim.bad")
    assert {"physflow.plan.types", "physflow.flow.types", "physflow.run.config"} <= found
    assert {_package(_resolve(t)) for t in found if _resolve(t)} == {"plan", "flow", "run"}
    assert not {"plan", "flow", "run"} & ALLOWED["sim"]
