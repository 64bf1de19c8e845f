"""Nelson adjoints of many modes from ONE factorization: deflated multi-shift conjugate gradients.

The adjoint of mode ``i`` (:mod:`skfem_update.linalg.sensitivity`) is ``W_i = Q_i S_i Q_i^T E``:
``E`` the sensor columns of the identity, ``Q_i = I - Phi_c Phi_c^T M`` the M-projector off the
mode's cluster and ``S_i`` the inverse of ``Z_i = K - lam_i M`` on the M-complement of the cluster.
With the ``k`` lowest modes ``Phi`` computed (M-orthonormal), split ``W_i`` into

* the computed modes outside the cluster, exactly: ``sum_j phi_j phi_j[rows]^T / (lam_j - lam_i)``;
* the rest ``y_i``, M-orthogonal to every computed mode, solving ``Z_i y_i = b`` with the *same*
  right-hand side ``b = E - M Phi Phi[rows]^T`` for every mode.

Let ``A = K - sigma M`` with ``sigma`` below the lowest eigenvalue (positive definite: one sparse
Cholesky) and ``T = A^-1 (I - M Phi Phi^T) M``, self-adjoint in the A-inner product. Then
``Z_i y_i = b`` reads ``(I - mu_i T) y_i = A^-1 b`` with ``mu_i = lam_i - sigma``: one operator
and one right-hand side up to a shift, so one Krylov space serves every mode (multi-shift CG,
Jegerlehner 1996 / Frommer 2003; one block solve with ``A`` per iteration for all modes at once).
On the uncomputed modes ``j`` the operator ``I - mu_i T`` has the eigenvalues
``(lam_j - lam_i) / (lam_j - sigma)``: positive when ``lam_i`` is below every uncomputed eigenvalue,
clustered near 1, the smallest set by the first uncomputed mode. So CG converges in a number of
iterations that depends on the gap ``lam_{k+1} / lam_i``, not on the mesh size.

The stopping test is the recurrence's relative residual in the ``A^-1`` norm,
``||b - Z_i y||_{A^-1} / ||b||_{A^-1}``; each mode's result is then checked by its true normwise
backward error ``||b - Z_i y|| / (||Z_i||_1 ||y|| + ||b||)`` per column. A mode that does not pass,
or a curvature that is not positive (a lower mode missing from ``Phi``), is reported as not solved:
the caller then factorizes that mode's reduced impedance directly.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from .factor import Factorization, SingularMatrix, resolve_solver
from .threads import single_thread_blas

__all__ = ["DeflatedAdjoints", "deflated_adjoints", "estimated_iterations", "pays", "route_costs", "shift_below",
           "RTOL", "JACOBIAN_RTOL", "BACKWARD_TOL", "MAXITER", "MIN_DOFS"]

#: Relative residual (A^-1 norm) at which the multi-shift CG stops.
RTOL = 1e-10
#: Largest accepted normwise backward error of a mode's adjoint (else: direct factorization).
BACKWARD_TOL = 1e-10
#: Iterations after which the modes not yet converged go to the direct factorization.
MAXITER = 200
#: Below this many free DOF the direct per-mode factorizations are always used.
MIN_DOFS = 5000
#: Cost model of :func:`pays` (seconds, measured on the reference machine with MKL PARDISO; only
#: their ratios decide): numeric factorization per Mflop PARDISO's analysis predicts, triangular
#: solve per factor nonzero and right-hand side, vector work per n x column x block operation
#: (plate 1e5: a numeric factorization ~0.25 s, a 38-column solve ~0.25 s, a multi-shift CG
#: iteration's dense work ~0.8 of its solve; plate 1e6: a numeric factorization ~8 s).
FACTOR_S_PER_MFLOP = 1.2e-4
SOLVE_S_PER_NNZ_COLUMN = 7e-10
VECTOR_S_PER_ENTRY = 4e-9
#: the multi-shift CG's dense work per iteration besides the shifts' coefficients (n x columns
#: blocks: the mass product, the projection, the recurrences, the kept residual, the final sums)
CG_VECTOR_BLOCKS = 10
#: the direct route's dense work per mode (its right-hand sides, the projection of W off the mode's
#: cluster) in n x columns blocks
DIRECT_VECTOR_BLOCKS = 4
#: CG tolerance of a Gauss-Newton Jacobian's adjoints (``ModalLinearization(adjoint_rtol=)``):
#: the adjoints to ~1e-7 relative, a Jacobian error that does not change the updates' steps
#: measurably (the residual itself is exact) for about 2/3 of the block solves of :data:`RTOL`
JACOBIAN_RTOL = 1e-6
#: A block solve of c columns costs as c + SOLVE_FIXED_COLUMNS single-column sweeps (measured at
#: 1e5 DOF: 1, 8 and 38 columns in 0.04, 0.2 and 0.5 s).
SOLVE_FIXED_COLUMNS = 4
#: Floats the CG's blocks may hold at once (n x columns x blocks); columns are processed in chunks.
MEMORY_FLOATS = 150_000_000


@dataclass
class DeflatedAdjoints:
    """Result of :func:`deflated_adjoints`: ``W[i]`` for the modes solved, the rest in ``failed``."""

    W: dict = field(default_factory=dict)
    failed: list = field(default_factory=list)
    iterations: int = 0
    block_solves: int = 0
    backward_error: dict = field(default_factory=dict)
    sigma: float = 0.0
    reason: str = ""
    factorized: bool = False
    factor: Factorization | None = None
    factor_seconds: float = 0.0


def shift_below(K: sp.spmatrix | sp.sparray, M: sp.spmatrix | sp.sparray, lam: np.ndarray) -> float:
    """A shift below every eigenvalue, the eigen-solver's own rule (-1e-6 of the stiffness-to-mass
    diagonal scale) or lower when a computed eigenvalue is below it."""
    dk, dm = np.abs(K.diagonal()), np.abs(M.diagonal())
    scale = float(np.mean(dk)) / max(float(np.mean(dm[dm > 0])), 1e-300) if np.any(dm > 0) else 1.0
    return min(-1e-6 * scale, float(np.min(lam)) - 1e-6 * scale)


def _factor_spd(A, n, solver="auto"):
    """Cholesky of the positive definite ``A`` (PARDISO mtype 2, or SuperLU)."""
    route = resolve_solver(solver, n)
    if route == "pardiso":
        return Factorization(A, "pardiso", spd=True, refine=0)
    return Factorization(A, "splu")


def _multishift_cg(A, F, M, MPhi, Phi, c, mus, rtol, maxiter):
    """Solve ``(I - mu_s T) y_s = c`` for every ``mu_s`` (see module doc), columns of ``c`` at once.

    Returns (y per shift (n, m) or None if that shift did not converge, iterations, block solves,
    breakdown flag). Base system: the largest ``mu`` (smallest ``1/mu``), ``(1/mu_0 - T) x = c``;
    the others are shifted by ``s = 1/mu_s - 1/mu_0 >= 0`` and scaled back by ``1/mu_s``.

    One block solve with ``A`` per iteration and no product with ``A``: ``A T p`` is the projected
    ``M p`` the solve was given, so ``A q`` and ``A r`` follow by recurrence (the true residual of
    every result is checked afterwards, :func:`_backward_errors`). The shifted systems' search
    directions and solutions are combinations of the base residuals (the Krylov basis): the
    iteration keeps those residuals and per shift only the combination's coefficients (scalars per
    column), and forms each shift's solution once at the end. A shifted system updated as vectors
    costs four passes over an n x columns block per shift and iteration, on 2D meshes more than the
    block solve itself. At most ``maxiter`` residual blocks are kept (:func:`_chunk` sizes the
    columns so that they fit)."""
    mus = np.asarray(mus, dtype=float)
    s0 = 1.0 / mus.max()
    shifts = 1.0 / mus - s0
    ns, m = shifts.size, c.shape[1]
    r, p = c.copy(), c.copy()
    Ar = np.asarray(A @ r)
    Ap = Ar.copy()
    rr = np.einsum("ij,ij->j", r, Ar)
    c_norm = np.sqrt(np.maximum(rr, 1e-300))
    R = [c]                                              # the base residuals: the Krylov basis
    cp = np.zeros((ns, m, maxiter + 1))                  # shifted search directions in that basis
    cp[:, :, 0] = 1.0
    cx = np.zeros_like(cp)                               # shifted solutions in that basis
    z_old, z = np.ones((ns, m)), np.ones((ns, m))
    a_old, b_old = np.ones(m), np.zeros(m)
    done = np.zeros(ns, dtype=bool)
    solves = 0
    for it in range(1, maxiter + 1):
        Mp = np.asarray(M @ p)
        Mp -= MPhi @ (Phi.T @ Mp)                       # A T p
        q = np.asarray(F.solve(Mp)).reshape(p.shape)    # T p
        np.subtract(s0 * p, q, out=q)                   # q = (s0 - T) p
        Aq = s0 * Ap
        Aq -= Mp
        solves += m
        pq = np.einsum("ij,ij->j", Ap, q)
        if np.any(pq <= 0):
            return [None] * ns, it, solves, True
        a = rr / pq
        denom = a * b_old * (z_old - z) + z_old * a_old * (1.0 + shifts[:, None] * a)
        z_new = np.where(denom != 0, z * z_old * a_old / np.where(denom != 0, denom, 1.0), 0.0)
        ratio = np.where(z != 0, z_new / np.where(z != 0, z, 1.0), 0.0)
        cx[:, :, :it] += (a * ratio)[:, :, None] * cp[:, :, :it]
        np.multiply(q, a, out=q)
        r = r - q
        np.multiply(Aq, a, out=Aq)
        Ar -= Aq
        rr_new = np.einsum("ij,ij->j", r, Ar)
        b = rr_new / rr
        rel = np.abs(z_new) * np.sqrt(np.maximum(rr_new, 0.0)) / c_norm        # (ns, m)
        done = np.all(rel <= rtol, axis=1)
        if done.all() or it == maxiter:
            break
        R.append(r)
        cp[:, :, :it] *= (b * ratio ** 2)[:, :, None]
        cp[:, :, it] = z_new
        p *= b
        p += r
        Ap *= b
        Ap += Ar
        z_old, z, a_old, b_old, rr = z, z_new, a, b, rr_new
    out = []
    for s in range(ns):
        if not done[s]:
            out.append(None)
            continue
        y = R[0] * (cx[s, :, 0] / mus[s])
        for k in range(1, len(R)):
            y += R[k] * (cx[s, :, k] / mus[s])
        out.append(y)
    return out, it, solves, False


def _chunk(n, n_rows, blocks):
    """Sensor columns per multi-shift CG: its ``blocks`` blocks of n x columns (the kept residuals
    and its working blocks) within :data:`MEMORY_FLOATS`."""
    return max(1, min(n_rows, int(MEMORY_FLOATS // (n * blocks))))


def _basis_blocks(lam, todo, sigma, rtol, maxiter):
    """Residual blocks the multi-shift CG keeps at most (its iteration cap): twice the gap bound
    (:func:`estimated_iterations`) and 10 more, within ``maxiter``; a mode not converged by then
    goes to the direct route."""
    its = estimated_iterations(lam, todo, sigma, rtol)
    return int(min(maxiter, 2 * its + 10)) if np.isfinite(its) else int(maxiter)


def _expected_blocks(lam, todo, sigma, rtol, cap):
    """Blocks of n x columns one multi-shift CG holds when it stops at the gap bound: its kept
    residuals and :data:`CG_WORK_BLOCKS` (more, up to ``cap`` residuals, when it runs longer)."""
    its = estimated_iterations(lam, todo, sigma, rtol)
    return int(min(cap, its if np.isfinite(its) else cap)) + 1 + CG_WORK_BLOCKS


#: working blocks of the multi-shift CG besides its kept residuals (p, A p, A r, q, A q, M p, the
#: result being formed)
CG_WORK_BLOCKS = 8


def _backward_errors(K, M, lam_i, y, b, knorm, mnorm):
    """Normwise backward error of ``Z y = b`` per column, ``Z = K - lam_i M``."""
    R = b - (K @ y - lam_i * (M @ y))
    zn = knorm + abs(lam_i) * mnorm
    return np.linalg.norm(R, axis=0) / (zn * np.linalg.norm(y, axis=0) + np.linalg.norm(b, axis=0) + 1e-300)


def deflated_adjoints(K: sp.spmatrix | sp.sparray, M: sp.spmatrix | sp.sparray, lam: np.ndarray, Phi: np.ndarray,
                      todo: list[int], cluster_of: dict, rows: np.ndarray, *, rtol: float = RTOL,
                      backward_tol: float = BACKWARD_TOL, maxiter: int = MAXITER,
                      solver: str = "auto", factor: tuple[float, Factorization] | None = None,
                      keep: bool = False) -> DeflatedAdjoints:
    """The Nelson adjoints ``W_i`` (n, n_rows) of the modes ``todo`` (columns of ``Phi``) from one
    Cholesky of ``K - sigma M`` and one multi-shift CG (module doc).

    ``Phi`` (n, k): the computed modes, M-orthonormal, eigenvalues ``lam``; ``cluster_of[i]``: the
    columns of ``Phi`` in mode ``i``'s cluster of repeated eigenvalues; ``rows``: sensor rows (-1:
    none, a zero column). Modes that the iteration does not solve to ``backward_tol`` are listed in
    ``failed`` (the caller factorizes them directly); nothing is solved when the Cholesky fails.

    ``factor``: (sigma, a Cholesky of ``K - sigma M``) made elsewhere (the eigen-solver's at this
    model), sigma below every eigenvalue: used instead of a new factorization, not freed. ``keep``:
    a factorization made here is returned in ``factor`` (with ``factor_seconds``; the caller frees
    it) instead of being freed."""
    if factor is not None and not factor[0] < float(np.min(lam)):
        factor = None                                    # not below every eigenvalue: not this method's A
    # the dense work is tall-skinny products and axpys: OpenBLAS threads only spin on them
    # (measured 60x slower on 2 loaded cores); PARDISO's solves keep MKL's threads
    with single_thread_blas():
        return _deflated_adjoints(K, M, lam, Phi, todo, cluster_of, rows, rtol, backward_tol, maxiter, solver,
                                  factor, keep)


def _deflated_adjoints(K, M, lam, Phi, todo, cluster_of, rows, rtol, backward_tol, maxiter, solver, factor, keep):
    import time

    n, nr = K.shape[0], rows.size
    out = DeflatedAdjoints()
    valid = rows >= 0
    Prow = np.zeros((nr, Phi.shape[1]))
    Prow[valid] = Phi[rows[valid]]
    sigma = shift_below(K, M, lam) if factor is None else factor[0]
    out.sigma = sigma
    A = sp.csc_matrix(K - sigma * M)
    if factor is None:
        t0 = time.perf_counter()
        try:
            F = _factor_spd(A, n, solver)
        except SingularMatrix as e:
            out.failed, out.reason = list(todo), f"K - sigma M not positive definite ({e})"
            return out
        out.factorized, out.factor_seconds = True, time.perf_counter() - t0
    else:
        F = factor[1]
    MPhi = np.asarray(M @ Phi)
    mus = np.array([lam[i] - sigma for i in todo])
    knorm = float(abs(K).sum(axis=0).max())
    mnorm = float(abs(M).sum(axis=0).max())
    Y = {i: np.zeros((n, nr)) for i in todo}
    ok = {i: True for i in todo}
    cap = _basis_blocks(lam, todo, sigma, rtol, maxiter)
    chunk = _chunk(n, nr, _expected_blocks(lam, todo, sigma, rtol, cap))
    try:
        for c0 in range(0, nr, chunk):
            cols = np.arange(c0, min(nr, c0 + chunk))
            cols = cols[valid[cols]]
            if cols.size == 0:
                continue
            b = -(MPhi @ Prow[cols].T)
            b[rows[cols], np.arange(cols.size)] += 1.0
            c = F.solve(b)
            out.block_solves += cols.size
            ys, it, solves, broke = _multishift_cg(A, F, M, MPhi, Phi, np.asarray(c), mus, rtol, cap)
            out.iterations = max(out.iterations, it)
            out.block_solves += solves
            if broke:
                out.reason = "non-positive curvature (is a lower mode missing from Phi?)"
            for i, y in zip(todo, ys, strict=True):
                if y is None or not ok[i]:
                    ok[i] = False
                    continue
                y -= Phi @ (MPhi.T @ y)                  # exactly off every computed mode
                be = float(np.max(_backward_errors(K, M, lam[i], y, b, knorm, mnorm)))
                out.backward_error[i] = max(out.backward_error.get(i, 0.0), be)
                if be > backward_tol:
                    ok[i] = False
                else:
                    Y[i][:, cols] = y
    finally:
        if keep and out.factorized:
            out.factor = F
        elif factor is None:
            F.free()
    for i in todo:
        if not ok[i]:
            out.failed.append(i)
            continue
        C = np.asarray(cluster_of[i])
        rest = np.setdiff1d(np.arange(Phi.shape[1]), C)
        W = Y.pop(i)
        W += Phi[:, rest] @ (Prow[:, rest] / (lam[rest] - lam[i])[None, :]).T
        out.W[i] = W
    return out


def estimated_iterations(lam: np.ndarray, todo: list[int], sigma: float, rtol: float = RTOL) -> float:
    """CG iterations the multi-shift solve needs for the modes ``todo``: the bound
    ``ln(2 / rtol) / ln(1 / rho)``, ``rho = (sqrt(kappa) - 1) / (sqrt(kappa) + 1)``, with the condition
    number ``kappa = (lam_k - sigma) / (lam_k - lam_i)`` that the largest computed eigenvalue
    ``lam_k`` bounds from above (the first uncomputed one is >= lam_k). ``inf`` when a mode of
    ``todo`` has the largest computed eigenvalue (its gap to the uncomputed modes is unknown)."""
    top = float(np.max(lam))
    gaps = top - np.asarray([lam[i] for i in todo])
    if np.any(gaps <= 1e-8 * max(abs(top), 1e-300)):
        return float("inf")
    kappa = float(np.max((top - sigma) / gaps))
    rho = (np.sqrt(kappa) - 1.0) / (np.sqrt(kappa) + 1.0)
    return float(np.log(2.0 / rtol) / -np.log(max(rho, 1e-16)))


def route_costs(n: int, n_rows: int, n_modes: int, nnz_factor: int, mflop: float, iterations: float,
                factored: bool = False) -> tuple[float, float]:
    """Predicted seconds (deflated, direct) of one Jacobian's adjoints by the cost model
    :data:`FACTOR_S_PER_MFLOP`, :data:`SOLVE_S_PER_NNZ_COLUMN`, :data:`VECTOR_S_PER_ENTRY` from what
    PARDISO's analysis of ``K - sigma M`` predicts (``nnz_factor``, ``mflop``): the deflated route
    is one factorization (none when ``factored``: the eigen-solver's Cholesky is at hand) and
    ``iterations + 2`` block solves of the sensor columns with the multi-shift CG's vector work; the
    direct route ``n_modes`` factorizations, block solves and the per-mode right-hand sides and
    projections. A 2D mesh's factorization costs about one block solve (the direct route can win);
    a 3D mesh's fill makes it many (the deflated route wins)."""
    if not np.isfinite(iterations) or iterations > MAXITER:
        return float("inf"), 0.0
    factor = FACTOR_S_PER_MFLOP * mflop
    chunk = _chunk(n, n_rows, int(iterations) + 1 + CG_WORK_BLOCKS)
    n_chunks = -(-n_rows // chunk)
    direct = n_modes * (factor + SOLVE_S_PER_NNZ_COLUMN * nnz_factor * (n_rows + SOLVE_FIXED_COLUMNS)
                        + VECTOR_S_PER_ENTRY * n * n_rows * DIRECT_VECTOR_BLOCKS)
    solves = SOLVE_S_PER_NNZ_COLUMN * nnz_factor * (n_rows + n_chunks * SOLVE_FIXED_COLUMNS)
    vector = VECTOR_S_PER_ENTRY * n * n_rows * (CG_VECTOR_BLOCKS + n_modes / 2)
    krylov = (0.0 if factored else factor) + (iterations + 2) * (solves + vector)
    return krylov, direct


def pays(n: int, n_rows: int, n_modes: int, nnz_factor: int, mflop: float, iterations: float,
         factored: bool = False) -> bool:
    """True when :func:`route_costs` predicts the deflated route (one factorization, or none when
    ``factored``, + ``iterations`` block solves, :func:`deflated_adjoints`) cheaper than
    ``n_modes`` factorizations + block solves (the direct Nelson route)."""
    krylov, direct = route_costs(n, n_rows, n_modes, nnz_factor, mflop, iterations, factored)
    return krylov < direct
