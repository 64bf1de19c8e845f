"""Every annotation in the package names something that exists. Under ``from __future__ import
annotations`` nothing evaluates them at run time, and ruff only sees undefined bare names: a wrong
attribute (``sp.sparse_matrix``) or a ``TYPE_CHECKING`` import of a class that moved would go
unnoticed. Here each module's ``TYPE_CHECKING`` block is executed in (a copy of) its namespace and
every argument and return annotation of every function is evaluated there."""
import ast
import importlib
from pathlib import Path

import pytest

pytest.importorskip("dask.distributed")          # named by the scheduler annotations
pytest.importorskip("tqdm")

PKG = Path(__file__).resolve().parents[1] / "skfem_update"


def _namespace(modname: str, tree: ast.Module) -> dict:
    """The module's globals plus what its ``if TYPE_CHECKING:`` blocks import."""
    mod = importlib.import_module(modname)
    ns = dict(vars(mod))
    for node in tree.body:
        if isinstance(node, ast.If) and getattr(node.test, "id", "") == "TYPE_CHECKING":
            exec(compile(ast.Module(body=node.body, type_ignores=[]), mod.__file__, "exec"), ns)
    return ns


def _annotations(tree: ast.Module):
    for fn in ast.walk(tree):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            a = fn.args
            args = a.posonlyargs + a.args + a.kwonlyargs + [v for v in (a.vararg, a.kwarg) if v is not None]
            for ann in [x.annotation for x in args] + [fn.returns]:
                if ann is not None:
                    yield fn, ast.unparse(ann)


def test_every_annotation_evaluates():
    failed, n = [], 0
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG.parent).with_suffix("")
        modname = ".".join(rel.parts).removesuffix(".__init__")
        tree = ast.parse(path.read_text())
        ns = _namespace(modname, tree)
        for fn, src in _annotations(tree):
            n += 1
            try:
                eval(src, ns)
            except (NameError, AttributeError, TypeError) as e:
                failed.append(f"{path.relative_to(PKG)}:{fn.lineno} {fn.name}: {src}: {e}")
    assert n > 1000, n                            # the walk found the package's annotations
    assert not failed, "\n".join(failed)


def test_check_sees_a_wrong_annotation():
    tree = ast.parse("def f(a: np.not_there) -> Missing: ...\n")
    ns = {"np": importlib.import_module("numpy")}
    errors = []
    for _, src in _annotations(tree):
        try:
            eval(src, ns)
        except (NameError, AttributeError) as e:
            errors.append(type(e).__name__)
    assert errors == ["AttributeError", "NameError"]
