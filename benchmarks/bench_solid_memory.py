"""Peak memory of the 3D solid: model build, synthetic data and the default ``su.update`` call, by size.

For each size, in a fresh process (so that one size's peak does not hide the next): the tetrahedral
block of ``examples/localize_bracket.py`` (its mesh, forms and clamp at x = 0, E = rho = 1), then

1. **build**: ``from_forms`` + ``K()`` + ``M()``;
2. **data**: the truth ``model.with_parameters(E=...)`` with a soft ball patch (E -40 % in 1.5 % of the
   elements, seed 0, as ``build_case``), its 6 lowest modes at 42 top-face sensors, the truth deleted;
3. **update**: ``su.update(model, data, ["E"])``, the default call (``method="auto"``; the ``fast``
   extra, pypardiso, installed).

Per phase: wall time and the peak resident set (``VmHWM`` of ``/proc/self/status``, reset before each
phase by writing 5 to ``/proc/self/clear_refs``). After the build, what the model holds: the
scikit-fem basis (its basis functions at every quadrature point, the user's object, which the model
keeps so that forms can be re-evaluated), the element matrices of K and M (one array each), the DOF
table, the sparsity pattern with its slot maps, and the assembled K and M. After the update: method,
status, share of sum |dE| inside the patch grown by one ring, and seconds.

``--analysis`` instead runs the earlier check: MKL PARDISO's analysis of K (Cholesky, mtype 2, what
``model.modes`` shift-inverts with): nnz(L), fill and the memory PARDISO reports for factor and solve.

``--light`` builds with ``from_forms(..., keep_basis=False)`` (the model holds a ``BasisSpec``, not the
basis functions; K and M are evaluated inside ``from_forms``); the "model" column says which. Each
phase's figures are also written to stderr as it ends (a run stopped early still shows them).

Run: ``PYTHONPATH=.:examples python benchmarks/bench_solid_memory.py 20000 100000 [500000] [--light] [--analysis]``.
"""
import argparse
import gc
import json
import os
import subprocess
import sys
import time

import localize_bracket as lb
import numpy as np

import skfem_update as su

GB = 1024.0 ** 3


def _status_kb(key: str) -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(key + ":"):
                return float(line.split()[1])
    return float("nan")


def _reset_peak():
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:                       # not Linux, or not allowed: peaks are then cumulative
        pass


def _peak_gb() -> float:
    return _status_kb("VmHWM") / 1024 ** 2


def _nbytes(x) -> int:
    if isinstance(x, np.ndarray):
        extra = sum(_nbytes(getattr(x, a, None)) for a in getattr(x, "_extra_attrs", ()))
        return int(x.nbytes) + extra
    if isinstance(x, (list, tuple)):
        return sum(_nbytes(y) for y in x)
    return 0


def block(ndofs: int, keep_basis: bool = True):
    """``localize_bracket.block`` at about ``ndofs`` free DOF, with ``from_forms(keep_basis=...)``."""
    import skfem

    nx, ny, nz = lb.grid_for(ndofs)
    lx, ly, lz = lb.SIZE
    mesh = skfem.MeshTet.init_tensor(np.linspace(0, lx, nx + 1), np.linspace(0, ly, ny + 1),
                                     np.linspace(0, lz, nz + 1))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTetP1()))
    k, m = lb.solid_forms(nu=0.3)
    fixed = basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all()
    return su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 1.0, "rho": 1.0},
                                         fixed_dofs=fixed, keep_basis=keep_basis)


def held(model) -> dict:
    """GB held by the model, by item."""
    g = model.groups[0]
    b = g.basis
    P = model._cache.get("pattern")
    K, M = model._cache.get("K"), model._cache.get("M")
    return {
        "basis functions": (_nbytes(getattr(b, "basis", None)) + _nbytes(getattr(b, "dx", None))) / GB,
        "element matrices K": _nbytes(g._cache.get("K")) / GB,
        "element matrices M": _nbytes(g._cache.get("M")) / GB,
        "element DOF + DOF table + points": (g.dofs.nbytes + model.dof_table.nbytes + model.points.nbytes) / GB,
        "pattern + slot maps": (P.nbytes if P is not None else 0) / GB,
        "K, M data": sum(X.data.nbytes for X in (K, M) if X is not None) / GB,
    }


def _say(phase, t, peak):
    print(f"  [{phase}] {t:.1f} s, peak RSS {peak:.2f} GB", file=sys.stderr, flush=True)


def one(ndofs: int, keep_basis: bool = True) -> dict:
    out = {"keep_basis": keep_basis}
    _reset_peak()
    t0 = time.perf_counter()
    model = block(ndofs, keep_basis)
    model.K(), model.M()
    out["build"] = (time.perf_counter() - t0, _peak_gb())
    _say("build", *out["build"])
    out["ndofs"], out["nelements"], out["nnz"] = model.ndofs, model.nelements, model.K().nnz
    out["held"] = held(model)
    gc.collect()
    _reset_peak()
    t0 = time.perf_counter()
    rng = np.random.default_rng(0)
    patch = lb.ball_patch(model, max(1, round(0.015 * model.nelements)), rng)
    E = model.parameters["E"].copy()
    E[patch] *= 0.6
    truth = model.with_parameters(E=E)
    data = su.ModalData.from_model(truth, modes=range(6), dofs=lb.sensor_grid(model, 42))
    del truth
    gc.collect()
    out["data"] = (time.perf_counter() - t0, _peak_gb())
    _say("data", *out["data"])
    _reset_peak()
    t0 = time.perf_counter()
    res = su.update(model, data, ["E"])
    out["update"] = (time.perf_counter() - t0, _peak_gb())
    _say("update", *out["update"])
    out["method"], out["status"] = res.method, res.status
    out["share"] = float(lb.patch_share(model, res.changes["E"], patch))
    return out


def analyse(ndofs: int) -> dict:
    from skfem_update.linalg.factor import _new_pardiso_solver, upper_with_diagonal as _upper_with_diagonal

    t0 = time.perf_counter()
    model = lb.block(*lb.grid_for(ndofs))
    K = model.K().tocsc()
    t1 = time.perf_counter()
    U = _upper_with_diagonal(K)
    s = _new_pardiso_solver(2)
    s.set_iparm(18, -1)                      # report nnz(L) after the analysis
    s.set_phase(11)
    b = np.zeros(K.shape[0])
    s._call_pardiso(U, b)
    ip = s.iparm                             # 0-based: [15] permanent, [16] factor + solve (KB), [17] nnz(L)
    out = {"ndofs": model.ndofs, "build": t1 - t0, "nnz_K": K.nnz, "nnz_L": abs(int(ip[17])),
           "memory_gb": (int(ip[15]) + int(ip[16])) / 1024 ** 2, "rss_gb": _peak_gb()}
    s.set_phase(-1)
    s._call_pardiso(U, b)
    return out


def _print_analysis(sizes):
    print(f"{'DOF':>8s} {'build s':>8s} {'nnz(K)':>10s} {'nnz(L)':>10s} {'fill':>5s} {'factor GB':>9s} "
          f"{'peak RSS GB':>11s}")
    for n in sizes:
        r = analyse(n)
        print(f"{r['ndofs']:8d} {r['build']:8.1f} {r['nnz_K']:10.3e} {r['nnz_L']:10.3e} "
              f"{r['nnz_L'] / (r['nnz_K'] / 2):5.1f} {r['memory_gb']:9.2f} {r['rss_gb']:11.2f}", flush=True)


def _print_run(r):
    ph = " ".join(f"{k} {r[k][0]:7.1f} s / {r[k][1]:5.2f} GB" for k in ("build", "data", "update"))
    print(f"{r['ndofs']:8d} {r['nelements']:9d} {'light' if not r['keep_basis'] else 'basis':>5s} {ph}   "
          f"{r['method']:>8s} {r['status']:>12s} "
          f"share {100 * r['share']:5.1f} %", flush=True)
    print("         held by the model after the build [GB]: "
          + ", ".join(f"{k} {v:.3f}" for k, v in r["held"].items()), flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sizes", nargs="*", type=int, default=[20000])
    ap.add_argument("--analysis", action="store_true", help="PARDISO analysis of K only (no update)")
    ap.add_argument("--light", action="store_true",
                    help="build with from_forms(keep_basis=False): the model does not hold the basis functions")
    ap.add_argument("--one", type=int, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.one is not None:
        print(json.dumps(one(a.one, keep_basis=not a.light)))
        return 0
    if a.analysis:
        _print_analysis(a.sizes)
        return 0
    print(f"{'DOF':>8s} {'elements':>9s} model per phase: wall / peak RSS (VmHWM, reset per phase)"
          f"{'':40s} method status, share of |dE| in patch + 1 ring")
    for n in a.sizes:
        load = os.getloadavg()[0]
        cmd = [sys.executable, __file__, "--one", str(n)] + (["--light"] if a.light else [])
        p = subprocess.run(cmd, stdout=subprocess.PIPE, text=True, check=False, env=os.environ.copy())
        if p.returncode != 0:
            print(f"{n:8d} failed (exit {p.returncode}; the phases it finished are above)", flush=True)
            continue
        _print_run(json.loads(p.stdout.strip().splitlines()[-1]))
        print(f"         load before {load:.1f}, after {os.getloadavg()[0]:.1f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
