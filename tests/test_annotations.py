"""Every public function of the package carries type annotations on all its arguments and its return
(``__init__`` needs none on its return). Public: in the module's ``__all__`` (every name when a module
has none), not starting with ``_``, and the public methods of public classes; modules and packages
whose name starts with ``_`` are private as a whole."""
from pathlib import Path
import ast

PKG = Path(__file__).resolve().parents[1] / "skfem_update"

#: modules not annotated yet (being edited elsewhere); remove an entry once its module is annotated
PENDING: set = set()


def _public_all(tree: ast.Module) -> set | None:
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "__all__" for t in node.targets):
            return set(ast.literal_eval(node.value))
    return None


def _unannotated(fn: ast.FunctionDef) -> list:
    a = fn.args
    args = [x for x in a.posonlyargs + a.args + a.kwonlyargs if x.arg not in ("self", "cls")]
    args += [x for x in (a.vararg, a.kwarg) if x is not None]
    out = [x.arg for x in args if x.annotation is None]
    if fn.returns is None and fn.name != "__init__":
        out.append("return")
    return out


def _public_functions(tree: ast.Module):
    names = _public_all(tree)

    def public(n):
        return (not n.name.startswith("_")) if names is None else n.name in names

    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and public(node):
            yield node.name, node
        elif isinstance(node, ast.ClassDef) and public(node):
            for m in node.body:
                if isinstance(m, (ast.FunctionDef, ast.AsyncFunctionDef)) and \
                        (not m.name.startswith("_") or m.name in ("__init__", "__call__")):
                    yield f"{node.name}.{m.name}", m


def _modules():
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG).as_posix()
        if any(p.startswith("_") and p != "__init__.py" for p in rel.split("/")):
            continue
        yield rel, path


def test_public_functions_are_annotated():
    missing = []
    for rel, path in _modules():
        if rel in PENDING:
            continue
        for name, fn in _public_functions(ast.parse(path.read_text())):
            gaps = _unannotated(fn)
            if gaps:
                missing.append(f"{rel}:{fn.lineno} {name}: no annotation for {', '.join(gaps)}")
    assert not missing, "\n".join(missing)


def test_pending_modules_exist():
    """A stale entry of PENDING (a module renamed or removed) would exempt nothing and hide nothing:
    keep the list true."""
    names = {rel for rel, _ in _modules()}
    assert PENDING <= names, sorted(PENDING - names)


def test_check_sees_a_missing_annotation():
    tree = ast.parse("__all__ = ['f', 'C']\n"
                     "def f(a: int, b) -> int: ...\n"
                     "def g(x): ...\n"
                     "class C:\n"
                     "    def __init__(self, n: int): ...\n"
                     "    def run(self, k: int): ...\n"
                     "    def _private(self, z): ...\n")
    found = {name: _unannotated(fn) for name, fn in _public_functions(tree)}
    assert found == {"f": ["b"], "C.__init__": [], "C.run": ["return"]}
