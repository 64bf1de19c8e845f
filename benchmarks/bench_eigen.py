"""One eigen-solution at a nearby point: ARPACK on a new factorization against the block solver of
:mod:`skfem_update.linalg.eigen` (preconditioned by the previous point's factorization, and by a new one).

The plate of ``examples/localize_plate.py`` (``plate:ndofs``) or the tet block of
``examples/localize_bracket.py`` (``solid:ndofs``) at about ``ndofs`` free DOF; point 0: uniform E, its
16 lowest modes by ARPACK (the start block); point 1: ``--change random`` (E x (1 + a N(0, 1)) per
element) or ``disk`` (E x (1 - a) in a disk / ball of 1.5 % of the elements), a = ``--amount``. Printed:
the factorization time, ARPACK's time and solves for 12 modes, and for each block run its time,
iterations, right-hand sides, time in solves and the largest relative eigenvalue difference to
ARPACK.

Run: ``PYTHONPATH=.:examples python benchmarks/bench_eigen.py plate:100000 solid:50000 --change disk --amount 0.4``.
"""
import argparse
import os
import time

import numpy as np

from skfem_update.linalg import eigen as eg
from skfem_update.linalg.pattern import combine
from skfem_update.linalg.threads import single_thread_blas
from skfem_update.model import parametric as pm


def case(spec: str):
    """(model, patch function) of ``plate:n`` / ``solid:n`` (a bare number is a plate)."""
    kind, _, n = spec.rpartition(":")
    if kind in ("", "plate"):
        import localize_plate as ex

        return ex.plate(*ex.grid_for(int(float(n)))), ex.disk_patch
    if kind == "solid":
        import localize_bracket as ex

        return ex.block(*ex.grid_for(int(float(n)))), ex.ball_patch
    raise ValueError(f"case must be plate:n or solid:n, got {spec!r}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cases", nargs="*", default=["plate:20000"])
    ap.add_argument("--change", choices=["random", "disk"], default="disk")
    ap.add_argument("--amount", type=float, default=0.4)
    a = ap.parse_args()
    for c in a.cases:
        run(c, a.change, a.amount)


def run(spec: str, change: str, amount: float):
    k = 12
    m, patch_of = case(spec)
    K0, M0 = m.K(), m.M()
    s = -1e-6 * float(np.mean(K0.diagonal())) / float(np.mean(M0.diagonal()))
    F0 = pm._pencil_factor(combine(K0, M0, 1.0, -s), s)
    _, V0 = pm._arpack(K0, M0, k + eg.guard(k), s, F0)
    rng = np.random.default_rng(0)
    E = m.parameters["E"].copy()
    if change == "random":
        E *= 1 + amount * rng.standard_normal(E.size)
    else:
        E[patch_of(m, max(1, round(0.015 * m.nelements)), rng)] *= 1 - amount
    m2 = m.with_parameters(E=E)
    K, M = m2.K(), m2.M()
    print(f"{spec}: {m.ndofs} DOF, change {change} {amount}, load {os.getloadavg()[0]:.1f}")
    t = time.perf_counter()
    F = pm._pencil_factor(combine(K, M, 1.0, -s), s)
    tf = time.perf_counter() - t
    t = time.perf_counter()
    lam, _ = pm._arpack(K, M, k, s, F)
    print(f"  factorization {tf:.2f} s; ARPACK {k} modes {time.perf_counter() - t:.2f} s, {F.n_solves} solves")
    lam = np.sort(lam)
    for name, T in (("block, previous point's factorization", F0), ("block, new factorization", F)):
        spent = [0.0]

        def pre(R, T=T, spent=spent):
            t0 = time.perf_counter()
            x = T.solve(R)
            spent[0] += time.perf_counter() - t0
            return x
        t = time.perf_counter()
        with single_thread_blas():
            lb, _, it, nrhs = eg.block_davidson(K, M, k, V0, pre, s, 30)
        print(f"  {name}: {time.perf_counter() - t:.2f} s, {it} iterations, {nrhs} right-hand sides, solves "
              f"{spent[0]:.2f} s, max relative eigenvalue difference {np.max(np.abs(lb[:k] - lam) / lam):.1e}")
    print(f"  load after {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
