"""Which local scheduler should ``map_tasks(scheduler=None)`` use? Per-mode factorize-and-solve tasks.

Model: plane-stress unit square, ``ElementVector(ElementTriP1())`` on ``MeshTri.init_tensor``,
``plane_stress_forms(nu=0.3)`` with E = rho = 1, assembled with ``skfem.asm``, clamped on the left
edge (free DOF only). Task i (r = 6 modes): ``lu = splu(K - lam_i M)`` with lam_i = 0.9 * i-th of
six shifts spread over the low spectrum (indefinite Z, as in the expansion), then
``lu.solve(B)`` with B of shape (n, 38) (1 + 37 sensor right-hand sides). The task returns a
checksum so that every route is checked to compute the same thing.

Routes, all through :func:`skfem_update.parallel.map_tasks` with K, M, B in ``shared``:

* serial: ``scheduler=None`` (in-process loop);
* dask threads: ``scheduler="threads"`` (dask's thread pool, 2 threads here);
* dask processes: ``scheduler="processes"`` (fresh spawn pool per call: includes worker start-up);
* LocalCluster: ``LocalCluster(n_workers=2, threads_per_worker=1, processes=True)``, workers started
  before the clock (a warm cluster); the time includes scattering K, M, B to both workers;
* control, "serial in 1 worker": the serial loop run inside one warm cluster worker on data already
  there (tells a process-level effect from parallelism: compare it with "serial").

The routes are interleaved over the repeats (the machine is shared; load drifts hit all of them) and
the best time is kept; the load average is printed after each repeat.

``--blas-threads 1`` sets OPENBLAS/OMP/MKL_NUM_THREADS=1 before numpy loads (inherited by the
spawned pools); distributed's workers run with 1 BLAS thread whatever this is. It matters: SuperLU
calls BLAS on small supernodes, and OpenBLAS with 2 threads made ``splu`` 3-4x slower (CPU time)
on this machine.

Also a GIL probe: the time of one task alone vs two tasks in two plain Python threads.

    /work/venv/bin/python benchmarks/bench_parallel.py [--ndofs 20000 100000] [--repeat 2]
"""
from __future__ import annotations

import argparse
import os
import sys
import threading
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

if __name__ == "__main__" and "--blas-threads" in sys.argv:  # before numpy loads OpenBLAS / MKL
    _n = sys.argv[sys.argv.index("--blas-threads") + 1]
    for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[_v] = _n

import numpy as np  # noqa: E402

R_MODES = 6
N_RHS = 38


def build(ndofs: int):
    import skfem
    from skfem_update.model.forms import plane_stress_forms

    n = max(2, int(round(np.sqrt(ndofs / 2.0))))  # (n x n) nodes, 2 DOF each
    x = np.linspace(0.0, 1.0, n)
    mesh = skfem.MeshTri.init_tensor(x, x)
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTriP1()))
    k_form, m_form = plane_stress_forms(nu=0.3)
    p0 = basis.with_element(skfem.ElementTriP0())
    ones = p0.interpolate(np.ones(mesh.t.shape[1]))
    K = skfem.asm(k_form, basis, E=ones)
    M = skfem.asm(m_form, basis, rho=ones)
    fixed = basis.get_dofs(lambda X: np.isclose(X[0], 0.0)).all()
    free = np.setdiff1d(np.arange(basis.N), fixed)
    K = K[free][:, free].tocsc()
    M = M[free][:, free].tocsc()
    return K, M, mesh.t.shape[1]


def shifts(K, M):
    """Six shifts in the low spectrum: 0.9 x the first six eigenvalues' scale (cheap estimate)."""
    from scipy.sparse.linalg import eigsh

    lam = eigsh(K, k=R_MODES, M=M, sigma=0.0, which="LM", return_eigenvectors=False)
    return list(0.9 * np.sort(lam))


def factor_solve(lam, K=None, M=None, B=None):
    """The benchmark task: splu(K - lam M), then solve the (n, 38) right-hand side."""
    from scipy.sparse.linalg import splu

    lu = splu((K - lam * M).tocsc())
    X = lu.solve(B)
    return float(np.abs(X).sum())


def timed(fn, repeat):
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def gil_probe(K, M, B, lam):
    t1, _ = timed(lambda: factor_solve(lam, K, M, B), 1)
    threads = [threading.Thread(target=factor_solve, args=(lam, K, M, B)) for _ in range(2)]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    t2 = time.perf_counter() - t0
    return t1, t2


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--ndofs", type=int, nargs="+", default=[20000, 100000])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--blas-threads", type=int, default=None,
                    help="BLAS threads for this process and the spawned pools (distributed's workers "
                         "always use 1: its nanny sets OPENBLAS/OMP/MKL_NUM_THREADS=1)")
    args = ap.parse_args()

    from distributed import Client, LocalCluster

    from skfem_update.parallel import map_tasks

    print(f"BLAS threads: {os.environ.get('OPENBLAS_NUM_THREADS', 'library default')} "
          "(cluster workers: 1)")
    print(f"{os.cpu_count()} cores; r = {R_MODES} tasks of splu(K - lam_i M) + lu.solve(n x {N_RHS}); "
          f"best of {args.repeat}")
    rows = []
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster, Client(cluster) as client:
        for ndofs in args.ndofs:
            t0 = time.perf_counter()
            K, M, nel = build(ndofs)
            lams = shifts(K, M)
            B = np.random.default_rng(0).standard_normal((K.shape[0], N_RHS))
            print(f"\n{ndofs}: {K.shape[0]} free DOF, {nel} triangles, K.nnz={K.nnz}, "
                  f"setup {time.perf_counter() - t0:.1f}s")
            t1, t2 = gil_probe(K, M, B, lams[0])
            print(f"  GIL probe: 1 task {t1:.2f}s; 2 tasks in 2 Python threads {t2:.2f}s "
                  f"(speedup over serial {2 * t1 / t2:.2f}x; 2.0 = GIL released)")
            shared = {"K": K, "M": M, "B": B}
            routes = [("serial", None), ("dask threads", "threads"), ("dask processes", "processes"),
                      ("LocalCluster", client)]
            # control: the same serial loop inside one (warm) cluster worker process, data already there
            w0 = sorted(client.scheduler_info()["workers"])[0]
            on_w0 = {k: client.scatter([v], workers=[w0], hash=False)[0] for k, v in shared.items()}
            res = {name: np.inf for name, _ in routes + [("serial in 1 worker", None)]}
            cpu = {}
            ref = None
            for rep in range(args.repeat):  # routes interleaved, so that load drifts hit all of them
                for name, sched in routes:
                    c0 = time.process_time()
                    t, out = timed(lambda: map_tasks(factor_solve, lams, scheduler=sched, shared=shared), 1)
                    cpu[name] = time.process_time() - c0
                    ref = out if ref is None else ref
                    assert np.allclose(out, ref, rtol=1e-10), (name, out, ref)
                    res[name] = min(res[name], t)
                t, out = timed(lambda: client.submit(map_tasks, factor_solve, lams, None, on_w0, workers=[w0],
                                                     pure=False).result(), 1)
                assert np.allclose(out, ref, rtol=1e-10)
                res["serial in 1 worker"] = min(res["serial in 1 worker"], t)
                print(f"  repeat {rep}: load average {os.getloadavg()[0]:.1f}", flush=True)
            client.cancel(list(on_w0.values()))
            for name in res:
                extra = f"  main-process CPU {cpu[name]:.1f}s" if name in cpu else ""
                print(f"  {name:19s} {res[name]:8.2f}s  ({res['serial'] / res[name]:.2f}x serial){extra}")
            rows.append((K.shape[0], t1, t2, res))

    print("\nwall seconds, best of", args.repeat)
    print("free DOF | 1 task | 2 in 2 thr | serial | dask threads | dask processes | LocalCluster | serial in 1 worker")
    for n, t1, t2, r in rows:
        print(f"{n:8d} | {t1:6.2f} | {t2:10.2f} | {r['serial']:6.2f} | {r['dask threads']:12.2f} | "
              f"{r['dask processes']:14.2f} | {r['LocalCluster']:12.2f} | {r['serial in 1 worker']:18.2f}")


if __name__ == "__main__":
    main()
