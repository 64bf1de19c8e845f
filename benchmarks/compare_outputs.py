"""Key numbers of the paper's examples and of small updates of every method, stored and compared.

Runs the four paper examples (Sec. V.A-D through ``examples/paper_v*.py``) and small updates of each
method (sbebe, greedy, modal, modal-greedy, regions on a ~2,000-DOF plate, discover on the 2D
cantilever and the truss) and writes, per case, the adjusted parameters, the frequency errors and
MACs, the status, the iteration / evaluation counts and the residual history (the result's
``summary()`` without timings, plus the raw parameter vector) to a JSON file. With ``--against``
it prints, per quantity, the largest relative difference to another such file: the check that a
refactoring left the numbers unchanged.

Run: ``python benchmarks/compare_outputs.py --out after.json --against benchmarks/compare_outputs.before.json``
(``--cases va_greedy,vb`` runs a subset; ``uptime`` is printed: the seconds depend on the load).
"""
import argparse
import importlib.util
import json
import os
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import skfem_update as su
from skfem_update.model.skeletal import mass_group, spring_group

ROOT = Path(__file__).resolve().parents[1]          # the examples of this checkout
SKIP = ("seconds", "time", "timing")          # wall-clock entries differ run to run


def _load(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "examples" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def _clean(v):
    """JSON-able copy of a summary value without timing entries."""
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items() if not any(s in str(k) for s in SKIP)}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, np.ndarray):
        return _clean(v.tolist())
    if isinstance(v, (np.floating, float)):
        return float(v)
    if isinstance(v, (np.integer, int, bool, np.bool_)):
        return v.item() if hasattr(v, "item") else v
    return v if v is None or isinstance(v, str) else str(v)


def _update_numbers(res):
    out = _clean(res.summary())
    out["x"] = _clean(np.asarray(res.x))
    return out


# ------------------------------------------------------------------ the cases
def va_greedy():
    return _update_numbers(_load("paper_va").run("greedy"))


def va_sbebe_zoom():
    return _update_numbers(_load("paper_va").run("sbebe", zoom=True, max_iter=100))


def va_sbebe_nozoom():
    return _update_numbers(_load("paper_va").run("sbebe", zoom=False, max_iter=100))


def va_modal_greedy_noisy():
    return _update_numbers(_load("paper_va").run("modal-greedy", noise=0.01, frequency_noise=0.001,
                                                 weights="std"))


def vb():
    return _update_numbers(_load("paper_vb").run())


def vc_minus1():
    vc = _load("paper_vc")
    return _update_numbers(vc.run(vc.CASES["minus1"]))


def vc_minus70():
    vc = _load("paper_vc")
    return _update_numbers(vc.run(vc.CASES["minus70"]))


def vc_minus70_sbebe():
    vc = _load("paper_vc")
    return _update_numbers(vc.run(vc.CASES["minus70"], method="sbebe", zoom=True))


def vd():
    return _update_numbers(_load("paper_vd").run())


def vd_sbebe():
    return _update_numbers(_load("paper_vd").run(method="sbebe", zoom=False, max_iter=30))


def modal_truss():
    """A few global-ish parameters (three member groups' A) fitted to the modal properties."""
    va = _load("paper_va")
    truth, analytical = va.models()
    data = va.data_for(truth, noise=0.01, frequency_noise=0.001, seed=3)
    res = su.update(analytical, data, parameters=["E"], mass=False, method="modal",
                    elements={"E": [20, 23, 30, 45, 47]}, weights="std", max_iter=20)
    return _update_numbers(res)


def modal_bounded():
    """The modal fit with tight bounds that the truth lies outside (active bounds in the LM step)."""
    va = _load("paper_va")
    truth, analytical = va.models()
    res = su.update(analytical, va.data_for(truth), parameters=["E"], mass=False, method="modal",
                    elements={"E": [23, 45, 10]}, bounds=(-0.2, 0.5), max_iter=20)
    return _update_numbers(res)


def greedy_bounded():
    """Greedy SB-EBE with bounds the truth lies outside (active bounds in the Eq. 25 step)."""
    res = _load("paper_va").run("greedy", bounds=(-0.2, 0.5))
    return _update_numbers(res)


def _plate(seed, **kw):
    lp = _load("localize_plate")
    case = lp.build_case(2000, patch_elements=60, seed=seed, **kw)
    return _update_numbers(lp.run(case))


def regions_plate_s1():
    return _plate(1)


def regions_plate_s2_edge():
    return _plate(2, where="edge")


def regions_plate_noisy():
    return _plate(3, noise=0.01)


def _cant_data(analytical, truth):
    sensors = su.place_sensors(analytical, 8, modes=range(5), candidates=[(i, "uy") for i in range(1, 21)])
    return su.ModalData.from_model(truth, modes=range(5), dofs=sensors)


def _root_spring(model, k):
    j = model.full_dof(0, "rz")
    return model.with_released([(0, "rz")]).with_group(spring_group("root", [j], k=k, param="k_root"))


def discover_spring():
    cant = su.paper_cantilever2d()
    return _clean(su.discover(cant, _cant_data(cant, _root_spring(cant, 5.0e4)), units=("lbf", "in")).summary())


def discover_two_effects():
    cant = su.paper_cantilever2d()
    truth = _root_spring(cant, 5.0e4).with_group(
        mass_group("pm", [[cant.full_dof(14, "ux"), cant.full_dof(14, "uy")]], 0.005, param="m_pm"))
    return _clean(su.discover(cant, _cant_data(cant, truth)).summary())


def discover_truss_loss():
    truss = su.paper_truss()
    E = truss.parameters["E"].copy()
    E[30] *= 0.6
    sensors = su.place_sensors(truss, 8, modes=range(3, 9))
    data = su.ModalData.from_model(truss.with_parameters(E=E), modes=range(3, 9), dofs=sensors,
                                   noise=0.01, frequency_noise=0.002, seed=5)
    return _clean(su.discover(truss, data).summary())


CASES = [va_greedy, va_sbebe_zoom, va_sbebe_nozoom, va_modal_greedy_noisy, vb, vc_minus1, vc_minus70, vc_minus70_sbebe,
         vd, vd_sbebe,
         modal_truss, modal_bounded, greedy_bounded, regions_plate_s1, regions_plate_s2_edge,
         regions_plate_noisy, discover_spring, discover_two_effects, discover_truss_loss]


# ------------------------------------------------------------------ the comparison
def _flatten(v, key=""):
    """(path, leaf) pairs of a nested summary."""
    if isinstance(v, dict):
        for k, x in v.items():
            yield from _flatten(x, f"{key}.{k}" if key else k)
    elif isinstance(v, list):
        for i, x in enumerate(v):
            yield from _flatten(x, f"{key}[{i}]")
    else:
        yield key, v


def _quantity(path):
    """The quantity a leaf belongs to: its path without list indices."""
    out, depth = [], 0
    for ch in path:
        depth += ch == "["
        if depth == 0:
            out.append(ch)
        depth -= ch == "]"
    return "".join(out)


def _rel(a, b):
    if isinstance(a, bool) or isinstance(b, bool) or not all(isinstance(v, (int, float)) for v in (a, b)):
        return 0.0 if a == b else np.inf
    if a == b or (np.isnan(a) and np.isnan(b)):
        return 0.0
    scale = max(abs(a), abs(b), 1e-12)
    return abs(a - b) / scale


def compare(before, after):
    """{case: {quantity: max relative difference}} and the leaves present in one file only."""
    table, missing = {}, []
    for case in sorted(set(before) | set(after)):
        if case not in before or case not in after:
            missing.append(case)
            continue
        fb, fa = dict(_flatten(before[case])), dict(_flatten(after[case]))
        rows = table.setdefault(case, {})
        for path in sorted(set(fb) | set(fa)):
            q = _quantity(path)
            d = _rel(fb[path], fa[path]) if path in fb and path in fa else np.inf
            rows[q] = max(rows.get(q, 0.0), d)
    return table, missing


def print_table(table, missing, show=1e-8):
    print(f"{'case':24s} {'quantity':46s} max rel. diff")
    worst = 0.0
    for case, rows in table.items():
        big = {q: d for q, d in rows.items() if d > show}
        m = max(rows.values(), default=0.0)
        worst = max(worst, m)
        if not big:
            print(f"{case:24s} {'(all ' + str(len(rows)) + ' quantities)':46s} {m:.2e}")
        for q, d in sorted(big.items(), key=lambda t: -t[1]):
            print(f"{case:24s} {q[:46]:46s} {d:.2e}")
    for case in missing:
        print(f"{case:24s} (in one file only)")
    print(f"largest relative difference: {worst:.2e}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None, help="JSON to write (default: no file)")
    ap.add_argument("--against", default=None, help="JSON of an earlier run to compare with")
    ap.add_argument("--cases", default=None, help="comma-separated subset of the case names")
    ap.add_argument("--show", type=float, default=1e-8, help="print quantities differing more than this")
    args = ap.parse_args(argv)
    print("package:", su.__file__)
    print("uptime:", subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())
    wanted = None if args.cases is None else set(args.cases.split(","))
    out, t_all = {}, time.perf_counter()
    for fn in CASES:
        if wanted is not None and fn.__name__ not in wanted:
            continue
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            out[fn.__name__] = fn()
        print(f"{fn.__name__:24s} {time.perf_counter() - t0:6.1f} s", flush=True)
    print(f"all cases: {time.perf_counter() - t_all:.1f} s")
    if args.out:
        Path(args.out).write_text(json.dumps(out, indent=1, sort_keys=True))
    if args.against:
        before = json.loads(Path(args.against).read_text())
        if wanted is not None:
            before = {k: v for k, v in before.items() if k in wanted}
        print_table(*compare(before, out), show=args.show)
    print("uptime:", subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())


if __name__ == "__main__":
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    main()
