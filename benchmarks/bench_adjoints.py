"""Nelson adjoints of one Jacobian: per-mode factorizations against one Cholesky + deflated multi-shift CG.

For each ``kind:ndofs`` case (``plate`` = ``examples/localize_plate.plate``, ``solid`` =
``examples/localize_bracket.block``, the sensors of ``bench_scale.py``: 38 / 42 rows), the 10
lowest modes, and the sensor-shape derivatives of the 6 lowest with respect to E per element
(``ModalLinearization.parameter_derivatives``, what one Jacobian of the default update computes),
by the two routes alternately (direct, deflated, deflated on a given factorization, ...) in one
process; "deflated+lent" is the deflated route on the Cholesky of K - sigma M that the eigen-solver
keeps at this point (its factorization time printed once, not counted in the row). Printed: what
PARDISO's analysis predicts (factor nonzeros, Mflop), the CG iterations the gap bound predicts,
the route "auto" takes, per run the seconds, factorizations, CG iterations, fallbacks, the
largest backward error, the load, the seconds the route choice's cost model predicts
(``deflated.route_costs``); and the largest difference of the two routes' derivatives
relative to their largest entry.

Run: ``PYTHONPATH=.:examples python benchmarks/bench_adjoints.py plate:100000 solid:50000``.
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np

from skfem_update.linalg import deflated
from skfem_update.linalg.pattern import combine
from skfem_update.linalg.sensitivity import ModalLinearization, _factor_cost
from skfem_update.model.parametric import _pencil_factor
from skfem_update.updating import ParameterSpace


def case(kind: str, ndofs: int):
    if kind == "plate":
        import localize_plate as ex

        model = ex.plate(*ex.grid_for(ndofs))
        return model, ex.sensor_grid(model, 38)
    if kind == "solid":
        import localize_bracket as ex

        model = ex.block(*ex.grid_for(ndofs))
        return model, ex.sensor_grid(model, 42)
    raise ValueError(f"case kind must be 'plate' or 'solid', got {kind!r}")


def run(kind: str, ndofs: int, repeats: int = 2, rtol: float = deflated.RTOL) -> None:
    t0 = time.perf_counter()
    model, sensors = case(kind, ndofs)
    f, V = model.modes(10)
    lam = (2 * np.pi * f) ** 2
    rows = np.array([model.dof(n, d) for n, d in sensors])
    ps = ParameterSpace(model, ["E"])
    K, M = model.K(), model.M()
    todo = list(range(6))
    sigma = deflated.shift_below(K, M, lam)
    nnz, mflop = _factor_cost(K, M, sigma)
    its = deflated.estimated_iterations(lam, todo, sigma, rtol)
    auto = ModalLinearization(K, M, lam, V, rows, modes=np.arange(6), adjoint_rtol=rtol)._deflated_pays(todo)
    cost = {lent: deflated.route_costs(model.ndofs, rows.size, 6, nnz, mflop, its, factored=lent) for lent in (0, 1)}
    print(f"{kind}:{ndofs}: {model.ndofs} DOF, {model.nelements} elements, {rows.size} rows; build + modes "
          f"{time.perf_counter() - t0:.1f} s; analysis: factor nnz {nnz:.3g}, {mflop:.0f} Mflop; "
          f"CG rtol {rtol:.0e}, iteration bound {its:.1f}; auto route: {'deflated' if auto else 'direct'}; "
          f"predicted s: direct {cost[0][1]:.2f}, deflated {cost[0][0]:.2f}, deflated+lent {cost[1][0]:.2f}",
          flush=True)
    t = time.perf_counter()
    F = _pencil_factor(combine(K, M, 1.0, -sigma), sigma)
    print(f"  the eigen-solver's Cholesky of K - sigma M: {time.perf_counter() - t:.2f} s", flush=True)
    out = {}
    for route in ["direct", "deflated", "deflated+lent"] * repeats:
        lent = route == "deflated+lent"
        lin = ModalLinearization(K, M, lam, V, rows, modes=np.arange(6), adjoint_route=route.split("+")[0],
                                 factor=(sigma, F) if lent else None, adjoint_rtol=rtol)
        t = time.perf_counter()
        _, out[route] = lin.parameter_derivatives(model, ps, False)
        dt = time.perf_counter() - t
        print(f"  {route:13s} {dt:8.2f} s  factorizations {lin.n_factorizations}  CG iterations "
              f"{lin.n_krylov_iterations}  fallbacks {lin.n_krylov_fallbacks}  backward error "
              f"{lin.krylov_backward_error:.1e}  load {os.getloadavg()[0]:.1f}", flush=True)
    F.free()
    for route in ("deflated", "deflated+lent"):
        diff = np.abs(out[route] - out["direct"]).max() / np.abs(out["direct"]).max()
        print(f"  max |dphi {route} - dphi direct| / max |dphi direct| = {diff:.2e}", flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cases", nargs="*", default=["plate:20000", "solid:20000"])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--rtol", type=float, default=deflated.RTOL, help="the deflated route's CG tolerance")
    a = ap.parse_args(argv)
    for c in a.cases:
        kind, n = c.split(":")
        run(kind, int(float(n)), a.repeats, a.rtol)


if __name__ == "__main__":
    main()
