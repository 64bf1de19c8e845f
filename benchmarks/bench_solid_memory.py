"""What a factorization of the 3D solid costs as it grows: PARDISO's analysis of K, no update.

For each size: build the tetrahedral block of ``examples/localize_bracket.py`` (the analytical model
``block(nx, ny, nz)``, clamped at x = 0), assemble K, and run MKL PARDISO's analysis (phase 11,
Cholesky, mtype 2: what ``model.modes`` shift-inverts with) with nnz(L) reported (iparm 18).
Printed: free DOF, model build time, nnz(K), nnz(L), fill nnz(L) / nnz(upper K), the memory
PARDISO reports for factor and solve (iparm 16 + 17), and the process's peak RSS so far.
It tells, before a run, whether a size fits this machine (an update keeps the model, one
eigen-solution's factorization and the Nelson factorizations alive).

Run: ``PYTHONPATH=.:examples python benchmarks/bench_solid_memory.py 20280 54720 150000 [500000]``.
"""
import resource
import sys
import time

import numpy as np

import localize_bracket as lb
from skfem_update.linalg.factor import _new_pardiso_solver, upper_with_diagonal as _upper_with_diagonal


def analyse(ndofs: int) -> dict:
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
    out = dict(ndofs=model.ndofs, build=t1 - t0, analysis=time.perf_counter() - t1, nnz_K=K.nnz,
               nnz_L=abs(int(ip[17])), memory_gb=(int(ip[15]) + int(ip[16])) / 1024 ** 2,
               rss_gb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 ** 2)
    s.set_phase(-1)
    s._call_pardiso(U, b)
    return out


def main(argv=None):
    sizes = [int(a) for a in (argv if argv is not None else sys.argv[1:])] or [20280, 54720]
    print(f"{'DOF':>8s} {'build s':>8s} {'nnz(K)':>10s} {'nnz(L)':>10s} {'fill':>5s} {'factor GB':>9s} {'peak RSS GB':>11s}")
    for n in sizes:
        r = analyse(n)
        print(f"{r['ndofs']:8d} {r['build']:8.1f} {r['nnz_K']:10.3e} {r['nnz_L']:10.3e} "
              f"{r['nnz_L'] / (r['nnz_K'] / 2):5.1f} {r['memory_gb']:9.2f} {r['rss_gb']:11.2f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
