"""Cost of the one Gauss-Newton step against the solvers it replaced, same problems, same process.

``bounded_step`` (truncated SVD on the free parameters, clip-and-hold then bounded-variable least
squares) against scipy's ``lsq_linear(method="bvls")`` (the region search's former step) and
against a damped normal-equation solve ``(J^T J + mu D) dx = -J^T r`` with clip-and-hold (the
former Levenberg-Marquardt step), on random systems of the sizes the methods produce: N residual
entries (modes x (1 + sensors)), n parameters, about half of them held on a bound. Prints the
microseconds per call (median of 5 repetitions, BLAS on one thread) and the largest difference of
the steps.

Run: ``python benchmarks/bench_steps.py`` (``uptime`` is printed: the figures depend on the load).
"""
import subprocess
import time

import numpy as np
from scipy.optimize import lsq_linear

from skfem_update.linalg.threads import single_thread_blas
from skfem_update.optimize.solvers import bounded_step


def _normal_equations_step(J, r, x, lo, hi, mu):
    """The former LM step: damped normal equations, clip-and-hold on the bounds."""
    H, g = J.T @ J, J.T @ r
    D = np.diag(np.maximum(np.diag(H), 1e-12 * np.max(np.diag(H))))
    n = x.size
    free, dx = np.ones(n, dtype=bool), np.zeros(n)
    for _ in range(n):
        A = H[np.ix_(free, free)] + mu * D[np.ix_(free, free)]
        dx[free] = -np.linalg.solve(A, g[free] + H[np.ix_(free, ~free)] @ dx[~free])
        xn = np.clip(x + dx, lo, hi)
        hit = (x + dx != xn) & free
        if not hit.any():
            break
        dx[hit] = xn[hit] - x[hit]
        free &= ~hit
        if not free.any():
            break
    return np.clip(x + dx, lo, hi) - x


def _time(f, reps=5, inner=20):
    out = []
    for _ in range(reps):
        t0 = time.perf_counter()
        for _ in range(inner):
            f()
        out.append((time.perf_counter() - t0) / inner)
    return 1e6 * float(np.median(out))


def _row(N, n, rng):
    J = rng.standard_normal((N, n))
    r = 2.0 * rng.standard_normal(N)
    x, lo, hi = np.zeros(n), np.full(n, -0.1), np.full(n, 0.1)
    dx, _ = bounded_step(J, r, x, lo, hi)
    ref = lsq_linear(J, -r, bounds=(lo, hi), method="bvls").x
    held = int(np.sum(np.isclose(np.abs(dx), 0.1)))
    t_new = _time(lambda: bounded_step(J, r, x, lo, hi))
    t_old = _time(lambda: lsq_linear(J, -r, bounds=(lo, hi), method="bvls"))
    s = np.sqrt(np.maximum(np.einsum("ij,ij->j", J, J), 1e-300))
    mu = 1e-3
    dd, _ = bounded_step(J, r, x, lo, hi, rcond=0.0, damping=mu, scale=s)
    dn = _normal_equations_step(J, r, x, lo, hi, mu)
    t_dn = _time(lambda: bounded_step(J, r, x, lo, hi, rcond=0.0, damping=mu, scale=s))
    t_ne = _time(lambda: _normal_equations_step(J, r, x, lo, hi, mu))
    print(f"{N:5d} {n:4d} {held:5d} | {t_new:12.0f} {t_old:11.0f} {np.max(np.abs(dx - ref)):8.1e} | "
          f"{t_dn:8.0f} {t_ne:10.0f} {np.max(np.abs(dd - dn)):8.1e}")


def main():
    print("uptime:", subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())
    print(f"{'N':>5s} {'n':>4s} {'held':>5s} | {'bounded_step':>12s} {'lsq_linear':>11s} {'diff':>8s} | "
          f"{'damped':>8s} {'normal eq.':>10s} {'diff':>8s}   (us per call)")
    rng = np.random.default_rng(0)
    with single_thread_blas():          # (a multi-threaded BLAS on a loaded machine times the load)
        for N, n in [(40, 2), (90, 5), (300, 10), (300, 40), (1000, 100)]:
            _row(N, n, rng)
    print("uptime:", subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())


if __name__ == "__main__":
    main()
