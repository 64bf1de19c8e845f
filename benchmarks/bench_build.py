"""Model build against scikit-fem's own assembly: ``from_forms`` + ``K()`` + ``M()`` / ``asm(K) + asm(M)``.

For each size: the tetrahedral block of ``examples/localize_bracket.py`` (``MeshTet.init_tensor``,
6 tets per hexahedral cell, ``ElementVector(ElementTetP1())``, isotropic elasticity with per-element
``w.E`` and ``w.rho``, nu = 0.3, clamped at x = 0), one basis shared by both routes. In one process,
side by side on the same basis and forms:

* **asm**: ``skfem.asm(stiffness, basis, E=..., rho=...)`` + ``skfem.asm(mass, ...)``, twice: with the
  fields as P0 interpolations (what a scikit-fem user writes; scikit-fem's ``DiscreteField`` copies
  every intermediate result) and as plain (nelements, nqp) arrays (the kernel input the build uses:
  the strict comparison);
* **build**: ``ParametricModel.from_forms(basis, stiffness, mass, parameters={"E": E, "rho": rho},
  fixed_dofs=...)`` followed by the first ``model.K()`` and ``model.M()``: probing the forms, the
  geometry check, the DOF labels, one evaluation of each form on the whole mesh, the shared sparsity
  pattern and both assemblies.

``--repeat R`` (default 1) runs the routes R times, interleaved (asm P0, build, asm arrays), and keeps
each one's fastest (the machine is shared; the ratio of the minima is the figure). Printed per size:
DOF, elements, both asm times, build [s], build / asm for both, the build's phases (``from_forms``:
geometry check, probe, DOF labels; the sparsity pattern; the two form evaluations; the two scatters),
and the 1-minute load (``os.getloadavg``) before and after.

Run: ``PYTHONPATH=.:examples python benchmarks/bench_build.py 20000 100000 500000 [--repeat 2]``.
"""
import argparse
import os
import sys
import time

import localize_bracket as lb
import numpy as np
import skfem

import skfem_update as su


def block_basis(ndofs: int):
    nx, ny, nz = lb.grid_for(ndofs)
    lx, ly, lz = lb.SIZE
    mesh = skfem.MeshTet.init_tensor(np.linspace(0, lx, nx + 1), np.linspace(0, ly, ny + 1),
                                     np.linspace(0, lz, nz + 1))
    return skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTetP1()))


def run_asm(basis, k, m, E, rho, fields):
    """asm of K and M; ``fields="p0"``: the parameters as P0 interpolations (``basis.with_element(
    ElementTetP0()).interpolate``, what a scikit-fem user writes), ``"array"``: as (nelements, nqp)
    arrays, the same kernel input the build passes."""
    t0 = time.perf_counter()
    if fields == "p0":
        b0 = basis.with_element(skfem.ElementTetP0())
        w = {"E": b0.interpolate(E), "rho": b0.interpolate(rho)}
    else:
        nq = basis.W.size
        w = {"E": np.repeat(E[:, None], nq, axis=1), "rho": np.repeat(rho[:, None], nq, axis=1)}
    skfem.asm(k, basis, **w)
    skfem.asm(m, basis, **w)
    return time.perf_counter() - t0


def run_build(basis, k, m, E, rho, fixed):
    t0 = time.perf_counter()
    model = su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": E, "rho": rho},
                                          fixed_dofs=fixed)
    t1 = time.perf_counter()
    model._pattern()                                  # the order of model.K(): pattern, forms, scatter
    t2 = time.perf_counter()
    g = model.groups[0]
    g.local("K"), g.local("M")
    t3 = time.perf_counter()
    model.K(), model.M()
    t4 = time.perf_counter()
    return t4 - t0, {"probe": t1 - t0, "pattern": t2 - t1, "forms": t3 - t2, "assembly": t4 - t3}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sizes", nargs="*", type=int, default=[20000])
    ap.add_argument("--repeat", type=int, default=1)
    a = ap.parse_args(argv)
    k, m = lb.solid_forms(nu=0.3)
    print(f"{'DOF':>8s} {'elements':>9s} {'asm(P0) s':>9s} {'asm(arr) s':>10s} {'build s':>8s} "
          f"{'build/asm(P0)':>13s} {'build/asm(arr)':>14s}   build phases [s]{'':26s} load before/after")
    for n in a.sizes:
        basis = block_basis(n)
        ne = basis.mesh.nelements
        rng = np.random.default_rng(0)
        E, rho = 1.0 + 0.1 * rng.random(ne), np.ones(ne)
        fixed = basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all()
        basis.default_parameters()                    # x and h, cached on the basis: not timed in either
        load0 = os.getloadavg()[0]
        tp, tr, tb, ph = np.inf, np.inf, np.inf, None
        for _ in range(a.repeat):
            tp = min(tp, run_asm(basis, k, m, E, rho, "p0"))
            t, p = run_build(basis, k, m, E, rho, fixed)
            if t < tb:
                tb, ph = t, p
            tr = min(tr, run_asm(basis, k, m, E, rho, "array"))
        load1 = os.getloadavg()[0]
        phases = " ".join(f"{key} {v:.2f}" for key, v in ph.items())
        print(f"{basis.N:8d} {ne:9d} {tp:9.2f} {tr:10.2f} {tb:8.2f} {tb / tp:13.2f} {tb / tr:14.2f}   "
              f"{phases:42s} {load0:.1f}/{load1:.1f}", flush=True)
        del basis
    return 0


if __name__ == "__main__":
    sys.exit(main())
