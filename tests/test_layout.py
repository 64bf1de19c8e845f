"""The package layout (docs/architecture.md, "Layers"): every import inside ``skfem_update`` -- at
module level or inside a function -- points to the same layer or below, and no modules import each
other in a circle, at module level or through function-level imports."""
from pathlib import Path
import ast

PKG = Path(__file__).resolve().parents[1] / "skfem_update"

#: layer of each module or subpackage (longest prefix wins), bottom = 1
LAYERS = {
    "errors": 0,
    "linalg.factor": 1, "linalg.threads": 1, "linalg.pattern": 1, "linalg.eigen": 1,
    "model": 2,
    "data": 3,
    "correlation": 4,
    "linalg": 5,
    "parameters": 6, "weights": 6, "objective": 6, "optimize": 6, "progress": 6,
    "problem": 7, "result": 7, "status": 7, "identifiability": 7,
    "methods": 8,
    "updating": 9,
    "discovery": 10,
    "gallery": 11, "reporting": 11, "parallel": 11,
    "cli": 12, "__init__": 12,
}
#: modules used by lower layers on purpose (they import nothing of the package at module level)
SERVICES = {"parallel"}


def _name(path: Path) -> str:
    rel = path.relative_to(PKG).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__" and len(parts) > 1:
        parts = parts[:-1]
    return ".".join(parts)


def _layer(mod: str) -> int:
    best = None
    for key, v in LAYERS.items():
        if mod == key or mod.startswith(key + "."):
            if best is None or len(key) > len(best[0]):
                best = (key, v)
    assert best is not None, f"module {mod} has no layer in tests/test_layout.py"
    return best[1]


def _imports(path: Path):
    """(target module, line, at module level) of every package import in ``path``."""
    mod = _name(path)
    pkg = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
    tree = ast.parse(path.read_text())
    top = {id(n) for n in tree.body}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level:
            base = pkg[:len(pkg) - (node.level - 1)] if node.level > 1 else pkg
            target = ".".join(base + ([node.module] if node.module else []))
            names = [a.name for a in node.names] if not node.module else [None]
            for nm in names:
                t = target if nm is None else (target + "." + nm if (PKG / "/".join((base + [nm]))).exists()
                                               or (PKG / "/".join(base + [nm + ".py"])).exists() else target)
                yield t.strip("."), node.lineno, id(node) in top
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("skfem_update"):
            yield node.module[len("skfem_update") + 1:], node.lineno, id(node) in top


def test_no_upward_import():
    bad = []
    for path in sorted(PKG.rglob("*.py")):
        mod = _name(path) if path.name != "__init__.py" or path.parent != PKG else "__init__"
        me = _layer(mod)
        for target, line, _ in _imports(path):
            if not target or target.split(".")[0] in SERVICES or mod == "__init__":
                continue
            if _layer(target) > me:
                bad.append(f"{path.relative_to(PKG)}:{line} imports {target} (layer {_layer(target)} > {me})")
    assert not bad, "\n".join(bad)


def _dynamic_imports(path: Path):
    """(target module, line) of every ``importlib.import_module("skfem_update...")`` /
    ``__import__("skfem_update...")`` with a literal name: an import the ast's Import nodes miss."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            arg = node.args[0].value
            if name in ("import_module", "__import__") and isinstance(arg, str) and arg.startswith("skfem_update"):
                yield arg[len("skfem_update") + 1:], node.lineno


def _typing_only(path: Path) -> set:
    """Lines of the imports under ``if TYPE_CHECKING:`` (annotations only, never executed)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            out |= {n.lineno for b in node.body for n in ast.walk(b) if isinstance(n, (ast.Import, ast.ImportFrom))}
    return out


def _graph(module_level_only: bool) -> dict:
    graph = {}
    for path in sorted(PKG.rglob("*.py")):
        mod = _name(path) if path.parent != PKG or path.name != "__init__.py" else "__init__"
        typing = set() if module_level_only else _typing_only(path)
        graph[mod] = {t for t, line, top in _imports(path)
                      if (top or not module_level_only) and t and t != mod and line not in typing}
        if not module_level_only:
            graph[mod] |= {t for t, _ in _dynamic_imports(path) if t and t != mod}
    return graph


def _cycles(graph: dict) -> list:
    seen, stack, cycles = set(), [], []

    def visit(m):
        if m in stack:
            cycles.append(stack[stack.index(m):] + [m])
            return
        if m in seen or m not in graph:
            return
        seen.add(m)
        stack.append(m)
        for t in graph[m]:
            if t.startswith(m + ".") or m.startswith(t + ".") and graph.get(t) is not None and m in graph[t]:
                continue        # a package and its own submodules
            visit(t)
        stack.pop()

    for m in graph:
        visit(m)
    return cycles


def test_no_module_level_cycle():
    cycles = _cycles(_graph(module_level_only=True))
    assert not cycles, cycles


def test_no_cycle_through_function_level_imports():
    """A function-level import (or ``importlib.import_module``) that closes a circle is a circle
    too: the two modules cannot be understood, tested or moved one without the other."""
    cycles = _cycles(_graph(module_level_only=False))
    assert not cycles, cycles
