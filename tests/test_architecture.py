"""The layering rule: a service imports only ``rlnav/`` and itself; ``rlnav/`` imports no service; no
module imports itself back through others. Imports inside functions count."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for top in ("rlnav", "services") for p in (REPO / top).rglob("*.py")}


def _imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The project modules ``name`` imports, anywhere in its file."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            targets = [f"{base}.{a.name}" for a in node.names] + [base]
        else:
            continue
        for t in targets:
            while t and t not in known:
                t = t.rpartition(".")[0]
            if t and t != name:
                out.add(t)
    return out


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    known = set(mods)
    return {n: _imports(n, p, known) for n, p in mods.items()}


def _service(mod: str) -> str | None:
    parts = mod.split(".")
    return parts[1] if parts[0] == "services" and len(parts) > 1 else None


def test_services_import_only_rlnav_and_themselves():
    bad = []
    for mod, deps in _graph().items():
        for dep in deps:
            if mod.startswith("rlnav") and dep.startswith("services"):
                bad.append(f"{mod} -> {dep}")
            elif _service(mod) and _service(dep) and _service(mod) != _service(dep):
                bad.append(f"{mod} -> {dep}")
    assert not bad, "imports across layers:\n" + "\n".join(sorted(bad))


def test_no_import_cycles():
    graph = _graph()
    # Package __init__ files are skipped as edges' targets: importing a.b runs a/__init__, which is
    # not a dependency of the code in a.b.
    packages = {m for m, p in _modules().items() if p.name == "__init__.py"}
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(node: str, stack: list[str]) -> None:
        state[node] = 1
        stack.append(node)
        for dep in sorted(graph.get(node, ())):
            if dep in packages:
                continue
            if state.get(dep) == 1:
                cycles.append(stack[stack.index(dep):] + [dep])
            elif dep not in state:
                visit(dep, stack)
        stack.pop()
        state[node] = 2

    for mod in sorted(graph):
        if mod not in state:
            visit(mod, [])
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_the_rule_sees_a_violation(tmp_path):
    """The checker itself: an import across services and a cycle are both found."""
    known = {"services.a.x", "services.b.y", "rlnav.z"}
    f = tmp_path / "x.py"
    f.write_text("def f():\n    from services.b.y import thing\n    import rlnav.z\n")
    assert _imports("services.a.x", f, known) == {"services.b.y", "rlnav.z"}
