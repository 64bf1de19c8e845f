"""The lowest eigenpairs of (K, M) along an updating path: one solver, one cache.

An updater asks for the lowest modes of many models that differ a little from each other (the
iterates, line-search and trust-region trials of one update). Solving each from scratch repeats
two costs: a sparse factorization of ``K - s M`` (the shift-invert operator) and a Krylov
iteration with one triangular solve per Lanczos step (ARPACK: some hundred single right-hand
sides for ten modes). :class:`EigenState` keeps what the next solution can reuse:

* the **factorization** of ``K0 - s M0`` at an earlier point. At a nearby point it is an excellent
  preconditioner for the new pencil; a block Davidson iteration (Rayleigh-Ritz on (K, M) over the
  start block and the preconditioned residuals, :func:`block_davidson`) converges in a few block
  solves. When it does not within :data:`REUSE_ITERATIONS`, the factorization is renewed at the
  new point (numeric phase only: PARDISO keeps the ordering and symbolic analysis on the model's
  fixed sparsity pattern), and with the exact shift-invert operator the same iteration is a block
  shift-invert Krylov method;
* the **modes** of the last solution as the start block (a few seeded random columns are added so
  that a mode which moves down into the wanted range from above is still found).

A block of right-hand sides costs PARDISO less per column than single solves (2-4x at 1e5 DOF).
When no earlier solution exists, or the iteration does not converge, ARPACK's shift-invert
Lanczos runs on the exact factorization (the previous behaviour): the block method is an
acceleration, never the only route. From the previous point's modes the block iteration needs
about 9 iterations (~110 right-hand sides for 12 modes) where ARPACK needs ~40-50 single solves,
and its tall dense products cost about as much as its solves: it can pay only where a
factorization costs many solves, i.e. where the factor's fill is large against the model's size
(3D meshes). :func:`reuse_pays` says where from what PARDISO's analysis predicts
(:func:`block_route`, :func:`pencil_route`); there the family keeps a state. Whether the state's
solutions try the block iteration is :data:`REUSE_BLOCK` (off by default: in the updates measured
the trial points were often too far from the kept point for it to pay), or, for the calls inside it,
:func:`near_trials` (the element finish's trust-region trials: near enough).

The kept factorization is Cholesky of ``K - shift M`` with a shift below the lowest eigenvalue:
the matrix the deflated Nelson adjoints (:mod:`skfem_update.linalg.deflated`) factorize. So a
Jacobian at a point whose factorization the state holds (:meth:`EigenState.factor_for`; with the
defaults: the point solved last) makes none. With :data:`REUSE_BLOCK` a Jacobian that had to make
one hands it to the state (:meth:`EigenState.adopt`), where it preconditions the next trial
points' eigen-solutions.

Where :func:`pencil_route` says no (2D meshes: a factorization costs a few solves), the family
still keeps PARDISO's ordering and symbolic analysis of the pencil (:func:`analysis_route`;
``lowest_modes(keep=False)``): each solution renews the numeric factor only (phase 22: about half
of a factorization on a plate) and frees it after ARPACK (:meth:`Factorization.release_numeric`),
or with :data:`LEND_FACTOR` keeps it until the next solution renews it, lent to the Jacobian at
the point solved last as on the tet solids; that factorization is made on one MKL
thread, as ARPACK's single right-hand sides are solved. Where the factorization is
kept (tet solids), :data:`KEEP_ANALYSIS` renews it in place the same way. Both are possible because
PARDISO's analysis runs on one MKL thread (:class:`~skfem_update.linalg.factor.Factorization`): a
numeric refactorization after solves on fewer threads than the analysis's crashed MKL (measured).

The state is shared by the models of one family (``ParametricModel.with_parameters`` carries it)
and is not pickled (a factorization is process-local).
"""
from __future__ import annotations

import contextlib
import threading
import time
import weakref
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable, Iterator

import numpy as np

if TYPE_CHECKING:
    import scipy.sparse as sp
    from .factor import Factorization

__all__ = ["ARPACK_GUARDS", "ARPACK_TOL", "BLOCK_MIN_DOFS", "EXACT_ITERATIONS", "KEEP_ANALYSIS", "LEND_FACTOR",
           "REUSE_BLOCK",
           "REUSE_ITERATIONS", "REUSE_MIN_DOFS", "TOLERANCE", "EigenNotConverged", "EigenState", "analysis_route",
           "block_davidson", "block_first", "block_route", "guard", "lowest_modes", "near_trials", "pencil_route",
           "reuse_pays"]

#: models with at least this many free DOF always solve their lowest modes through
#: :func:`lowest_modes` (set it to 0 to force the block route everywhere); below it the route is
#: chosen by :func:`reuse_pays` from :data:`REUSE_MIN_DOFS` up
BLOCK_MIN_DOFS = 2 ** 62
#: below this many free DOF the lowest modes are always ARPACK's on a factorization made and freed
#: per solution (a factorization costs milliseconds there)
REUSE_MIN_DOFS = 5000
#: cost model of :func:`reuse_pays` (seconds on the reference machine; only the ratios decide): the
#: numeric factorization per Mflop PARDISO's analysis predicts, a triangular sweep per factor
#: nonzero and right-hand side (a solve of c columns costs c + :data:`SOLVE_FIXED_COLUMNS` sweeps),
#: the block iteration's dense work per DOF, basis column and wanted pair. The first three are the
#: calibration :func:`skfem_update.linalg.deflated.pays` had before its own was remeasured, kept
#: here so that the eigen-solver's route choice stays as measured
FACTOR_S_PER_MFLOP = 5e-4
SOLVE_S_PER_NNZ_COLUMN = 1.5e-9
SOLVE_FIXED_COLUMNS = 4
VECTOR_S_PER_ENTRY = 8e-9
#: whether the block iteration preconditioned by the kept factorization is tried where
#: :func:`block_route` holds (else the kept factorization serves the Jacobians only). Off: in the
#: default update of the 2e4 and 5e4 tet blocks it made the eigen-solutions slower (26.2 s against
#: 23.2 s, 121.5 s against 87.3 s; the regions method's trial points are often too far from the
#: kept point, and the failed attempts cost more than the factorizations saved) and its eigenpairs,
#: converged to :data:`TOLERANCE`, moved chi2 by 4e-8 relative (benchmarks/README.md)
REUSE_BLOCK = False
_NEAR = [0]          # depth of :func:`near_trials` contexts (the calls inside try the block iteration first)


def block_first() -> bool:
    """Whether an eigen-solution of a family whose factorization is kept (:func:`pencil_route`) tries
    the block iteration preconditioned by it before renewing it: :data:`REUSE_BLOCK`, or inside
    :func:`near_trials`."""
    return REUSE_BLOCK or _NEAR[0] > 0


@contextlib.contextmanager
def near_trials() -> Iterator[None]:
    """Within: the eigen-solutions of the kept-factorization route (:func:`pencil_route`) try the block
    iteration preconditioned by the kept factorization first (:func:`block_first`), and a Jacobian
    that factorizes hands its factorization to the family (:meth:`EigenState.adopt`).

    Why a context and not :data:`REUSE_BLOCK`: a stage whose trial points are trust-region steps from
    the point whose modes start the iteration (the element finish) converges in a few block solves
    from the kept factorization, where the region search's trials (whole regions added or moved) are
    often too far for it to pay. Where the block iteration does not converge within the seconds a
    renewal would take (:meth:`EigenState.budget`) the solution renews the factorization as without
    the context: the decision is the measured rate against measured seconds, not the model's size."""
    _NEAR[0] += 1
    try:
        yield
    finally:
        _NEAR[0] -= 1


#: whether a family whose factorization is kept (:func:`pencil_route`: tet solids) renews it in place
#: at the next solution (PARDISO's numeric phase on the kept ordering and symbolic analysis) rather
#: than making a new one: the same factor (the ordering does not depend on the values), without the
#: analysis (5e4 tets: ~0.8 s of ~4.7 s)
KEEP_ANALYSIS = True
#: whether a family on the analysis route (``lowest_modes(keep=False)``: 2D meshes) keeps the
#: numeric factor after ARPACK until its next solution renews it in place, so that the Jacobian at
#: the point solved last (:meth:`EigenState.factor_for`) is served by it: the deflated adjoints then
#: make no factorization. It holds one factor between solutions (plate 1e6: ~0.9 GB more peak RSS).
#: Off: on plates the lent deflated route was measured no cheaper than the direct one (2e4-3e5),
#: and the 1e6 update with it on was not resolved against the direct route (docs/notes/jac11.md)
LEND_FACTOR = False
#: whether ARPACK also computes the guard pairs (:func:`guard`) when no block iteration follows
#: (they are only the next block start: 16 pairs instead of 12 cost ~30 % more solves)
ARPACK_GUARDS = False
#: ARPACK's stopping tolerance (``eigsh(tol=)``: relative residual of the shift-inverted Ritz
#: pairs; 0 = machine precision). 1e-12 stops at the restart before the one machine precision needs
#: (tet blocks 2e4 / 5e4: 33 solves instead of 40; plate 1e5: 40 instead of 49) with eigenvalues
#: within 3e-15 and mode shapes within 2e-13 of the machine-precision ones
ARPACK_TOL = 1e-12
#: ARPACK's single solves and the block iterations from a nearby point's modes (measured: 40 and
#: 9 for 12 modes on plates and tet blocks, 2e4-1e5 DOF)
ARPACK_SOLVES = 40
BLOCK_ITERATIONS = 10
#: block Davidson iterations with a factorization from another point before it is renewed
REUSE_ITERATIONS = 12
#: block iterations with the exact shift-invert operator before ARPACK takes over
EXACT_ITERATIONS = 12
#: relative residual ||K x - lam M x|| / (||K x|| + (|lam| + |s|) ||M x||) of a converged pair
TOLERANCE = 1e-10


def block_route(n: int, cost: tuple[int, float] | None = None, k: int = 12) -> bool:
    """Whether a model of ``n`` free DOF solves its ``k`` lowest modes by :func:`lowest_modes`:
    always from :data:`BLOCK_MIN_DOFS` up, else from :data:`REUSE_MIN_DOFS` up when ``cost`` (factor
    nonzeros, Mflop of ``K - shift M`` by PARDISO's analysis) says :func:`reuse_pays`."""
    if n >= BLOCK_MIN_DOFS:
        return True
    return cost is not None and n >= REUSE_MIN_DOFS and reuse_pays(n, k, *cost)


def pencil_route(K: sp.spmatrix | sp.sparray, M: sp.spmatrix | sp.sparray, shift: float, k: int) -> bool:
    """:func:`block_route` for the lowest ``k`` modes of (K, M) with the shift-invert shift ``shift``
    (< 0): the cost comes from PARDISO's analysis of ``K - shift M``, kept per sparsity pattern
    (:func:`~skfem_update.linalg.factor.pencil_cost`); without PARDISO (no kept Cholesky to reuse)
    only :data:`BLOCK_MIN_DOFS` decides."""
    from .factor import SingularMatrix, pencil_cost, resolve_solver

    n = K.shape[0]
    if n >= BLOCK_MIN_DOFS:
        return True
    if n < REUSE_MIN_DOFS or not shift < 0 or resolve_solver("auto", n) != "pardiso":
        return False
    try:
        return block_route(n, pencil_cost(K, M, shift), k)
    except SingularMatrix:
        return False


def analysis_route(n: int, shift: float) -> bool:
    """Whether a family of models of ``n`` free DOF whose factorization is not kept
    (:func:`pencil_route` false) keeps PARDISO's analysis of ``K - shift M`` between its
    eigen-solutions (``lowest_modes(keep=False)``): a Cholesky (``shift`` < 0) by PARDISO, from
    :data:`REUSE_MIN_DOFS` DOF up (below, a factorization costs milliseconds)."""
    from .factor import resolve_solver

    return n >= REUSE_MIN_DOFS and shift < 0 and resolve_solver("auto", n) == "pardiso"


def reuse_pays(n: int, k: int, nnz_factor: int, mflop: float) -> bool:
    """True when a block iteration preconditioned by a kept factorization (no factorization,
    :data:`BLOCK_ITERATIONS` block solves of ``k`` columns and its dense work over a basis of 4 (k +
    guard) columns) is predicted cheaper than a factorization and ARPACK's :data:`ARPACK_SOLVES`
    single solves. 2D meshes: the dense work on n rows outweighs the factorization (no); 3D meshes:
    the factorization's fill costs many solves (yes)."""
    sweep = SOLVE_S_PER_NNZ_COLUMN * nnz_factor
    cold = FACTOR_S_PER_MFLOP * mflop + ARPACK_SOLVES * (1 + SOLVE_FIXED_COLUMNS) * sweep
    dense = VECTOR_S_PER_ENTRY * n * 4 * (k + guard(k)) * k
    warm = BLOCK_ITERATIONS * ((k + SOLVE_FIXED_COLUMNS) * sweep + dense)
    return warm < cold


class EigenNotConverged(RuntimeError):
    """The block iteration did not reach the tolerance; ``partial`` holds its last Ritz pairs."""

    def __init__(self, msg: str, partial: tuple[np.ndarray, np.ndarray] | None = None):
        super().__init__(msg)
        self.partial = partial


@dataclass
class EigenState:
    """What one eigen-solution leaves for the next one of the same family of models.

    ``factor`` (:class:`~skfem_update.linalg.factor.Factorization`) of ``K - shift M`` at the point
    of the last factorization (``factor_of``: weak references to that point's K and M); ``modes``
    the last solution's eigenvectors (ndofs, k) and ``lam`` its eigenvalues; ``counts`` how each
    solution was obtained (``block_reused``, ``block_exact``, ``arpack``, ``factorizations``,
    ``refactorizations``, ``block_solves`` = right-hand sides; ``adopted``: factorizations a
    Jacobian made and handed over, ``lent``: Jacobians served by the kept one); ``active``: an
    eigen-solution of the family went through :func:`lowest_modes` (only then is a factorization
    worth keeping for the next one)."""

    n: int
    factor: object = None
    shift: float = 0.0
    modes: np.ndarray | None = None
    lam: np.ndarray | None = None
    counts: dict = field(default_factory=dict)
    refactorable: bool = True
    seconds: dict = field(default_factory=dict)
    factor_of: tuple | None = None
    active: bool = False
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def budget(self) -> float:
        """Seconds a preconditioned run with the kept factorization may take before renewing it pays:
        the renewal (the last factorization's time) plus the run on it (the last exact block run's
        time, else the last ARPACK run's)."""
        run = self.seconds.get("exact", self.seconds.get("arpack", 0.0))
        return self.seconds.get("factorization", 0.0) + run

    def factor_for(self, K: sp.spmatrix | sp.sparray,
                   M: sp.spmatrix | sp.sparray) -> tuple[float, Factorization] | None:
        """(shift, factorization) when the kept factorization is that of ``K - shift M`` for these
        very matrices (the same objects) and a Cholesky (shift < 0), else None."""
        if self.factor is None or self.factor_of is None or not self.shift < 0:
            return None
        k, m = (r() for r in self.factor_of)
        return (self.shift, self.factor) if k is K and m is M else None

    def mark(self, K: sp.spmatrix | sp.sparray, M: sp.spmatrix | sp.sparray) -> None:
        """Record that the kept factorization is of ``K - shift M`` for these matrices."""
        self.factor_of = (weakref.ref(K), weakref.ref(M))

    def adopt(self, K: sp.spmatrix | sp.sparray, M: sp.spmatrix | sp.sparray, shift: float, F: Factorization,
              seconds: float) -> None:
        """Keep ``F``, a Cholesky of ``K - shift M`` made elsewhere (a Jacobian's), in place of the
        kept factorization: the next eigen-solutions of nearby points are preconditioned by it."""
        if F is self.factor:
            return
        self.release()
        self.factor, self.shift, self.refactorable = F, float(shift), True
        self.seconds["factorization"] = float(seconds)
        self.mark(K, M)
        self.count("adopted")

    def count(self, key: str, by: int = 1) -> None:
        self.counts[key] = self.counts.get(key, 0) + by

    def release_numeric(self) -> None:
        """Free the kept numeric factor, keep PARDISO's analysis for the next solution's in-place
        refactorization (:meth:`Factorization.release_numeric`; without PARDISO: :meth:`release`)."""
        F = self.factor
        if F is None or getattr(F, "route", None) != "pardiso" or not self.refactorable:
            self.release()
            return
        if not getattr(F, "released", False):
            F.release_numeric()
        self.factor_of = None

    def release(self) -> None:
        """Free the kept factorization (its memory is the state's largest item)."""
        if self.factor is not None:
            self.factor.free()
        self.factor = None
        self.factor_of = None

    def __del__(self):
        try:
            self.release()
        except (AttributeError, TypeError, OSError, RuntimeError, ValueError, ImportError):   # interpreter shutdown
            pass

    def __getstate__(self):
        return {"n": self.n, "shift": self.shift, "modes": None, "lam": None, "counts": dict(self.counts)}

    def __setstate__(self, d):
        self.__init__(**d)


class _Basis:
    """The search space of :func:`block_davidson`: an M-orthonormal Q and the projected Q^T K Q, in
    preallocated Fortran-ordered arrays (appending copies nothing). K Q and M Q are not kept: a
    sparse product with a block of columns costs less than the tall dense products that would
    update them (and a third of the memory)."""

    def __init__(self, K, M, n: int, cap: int):
        self.K, self.M, self.cap, self.q = K, M, cap, 0
        self.Q = np.empty((n, cap), order="F")
        self.A = np.zeros((cap, cap))

    def views(self):
        return self.Q[:, :self.q], self.A[:self.q, :self.q]

    def append(self, W, MW=None, drop: float = 1e-10) -> int:
        """Append the columns of ``W`` (``MW`` = M W when known) made M-orthonormal and M-orthogonal
        to Q (classical Gram-Schmidt; a second pass when a column lost more than half its norm in
        the first: "twice is enough"); directions whose eigenvalue in the Gram matrix of the
        normalized columns is below ``drop`` of the largest are dropped (a residual block of a
        low-rank change spans few directions; the rest is round-off that 1 / sqrt(d) would
        amplify). Returns the number appended."""
        W = np.array(W, dtype=float, order="F")
        MW = self.M @ W if MW is None else MW
        nrm = np.sqrt(np.abs(np.einsum("ij,ij->j", W, MW)))
        keep = nrm > 0
        W, MW = W[:, keep] / nrm[keep], MW[:, keep] / nrm[keep]
        Q, _ = self.views()
        for p in range(2 if self.q else 0):
            W -= Q @ (Q.T @ MW)
            MW = self.M @ W
            if p == 0 and np.all(np.einsum("ij,ij->j", W, MW) > 0.25):
                break
        G = W.T @ MW
        d, U = np.linalg.eigh(0.5 * (G + G.T))
        ok = d > drop * max(float(d.max()), 0.0)         # relative: round-off in G is ~1e-16 of its largest
        b = min(int(np.count_nonzero(ok)), self.cap - self.q)
        if b == 0:
            return 0
        W = W @ (U[:, ok][:, :b] / np.sqrt(d[ok][:b]))
        KW = self.K @ W
        q = self.q
        B = Q.T @ KW
        self.A[:q, q:q + b], self.A[q:q + b, :q] = B, B.T
        self.A[q:q + b, q:q + b] = 0.5 * (W.T @ KW + KW.T @ W)
        self.Q[:, q:q + b] = W
        self.q = q + b
        return b

    def restart(self, C, theta) -> None:
        """Thick restart: the basis becomes the Ritz vectors Q C."""
        Q, _ = self.views()
        m = C.shape[1]
        self.Q[:, :m] = Q @ C
        self.A[:m, :m] = np.diag(theta)
        self.q = m


def block_davidson(K: sp.spmatrix | sp.sparray, M: sp.spmatrix | sp.sparray, k: int, start: np.ndarray,
                   precondition: Callable[[np.ndarray], np.ndarray], shift: float, max_iter: int,
                   tol: float = TOLERANCE, max_basis: int | None = None,
                   budget: float | None = None) -> tuple[np.ndarray, np.ndarray, int, int]:
    """The ``k`` lowest eigenpairs of (K, M) by block Davidson from the block ``start``.

    Each iteration: Rayleigh-Ritz on the M-orthonormal basis Q (the projected matrix Q^T K Q is
    extended by the new columns only); residuals R = K Y - M Y Theta of the ``k`` lowest Ritz
    pairs, preconditioned, W = T R, by ``precondition`` (a solve with ``K0 - shift M0``). With the
    exact operator T = (K - shift M)^-1, T r = -(theta - shift) (T M y - y / (theta - shift)):
    ||W||_M is the relative residual of the shift-inverted problem, the measure ARPACK's tolerance
    applies to (unlike ||K y - theta M y||, it carries no round-off of the order of the largest
    eigenvalue). A pair is converged when ||W||_M <= ``tol``; the other columns of W are appended to
    Q (with T exact the iteration is block shift-invert Krylov). The start's columns beyond ``k``
    are guard vectors: kept in the Rayleigh-Ritz (they set the rate of the k-th pair) but not
    expanded. The basis restarts from the Ritz vectors when it would exceed ``max_basis`` (default
    4 x the start's columns).

    ``budget`` (seconds): give up early when the observed convergence rate projects past it (a
    preconditioner from a point too far away). Returns (lam (m,), V (n, m), iterations, right-hand
    sides solved): the ``k`` wanted pairs converged, then the guard pairs as they are; raises
    :class:`EigenNotConverged` with the last Ritz pairs otherwise."""
    t0 = time.perf_counter()
    n, m = start.shape
    K, M = K.tocsr(), M.tocsr()                    # block products: CSR is ~1.5x faster than CSC here
    S = _Basis(K, M, n, max(4 * m if max_basis is None else int(max_basis), m + k))
    S.append(start)
    nrhs, worst, theta, Y = 0, [], None, None
    for it in range(max_iter + 1):
        if S.q < k:
            break
        Q, A = S.views()
        theta, C = np.linalg.eigh(0.5 * (A + A.T))
        theta, C = theta[:min(m, theta.size)], C[:, :min(m, theta.size)]
        Y = Q @ C[:, :k]
        R = K @ Y - (M @ Y) * theta[:k]
        W = np.asarray(precondition(np.asfortranarray(R)), dtype=float).reshape(R.shape)
        nrhs += k
        MW = M @ W
        rel = np.sqrt(np.abs(np.einsum("ij,ij->j", W, MW)))
        worst.append(float(rel.max()))
        if worst[-1] <= tol:                               # the guard pairs too (the next start)
            return theta, np.hstack([Y, Q @ C[:, k:]]), it, nrhs
        if it == max_iter or _hopeless(worst, tol, time.perf_counter() - t0, it + 1, budget):
            break
        todo = np.flatnonzero(rel > tol)
        if S.q + todo.size > S.cap:                        # thick restart on the Ritz vectors
            S.restart(C, theta)
        if S.append(W[:, todo], MW[:, todo]) == 0:
            break
    raise EigenNotConverged(f"block Davidson: {k} eigenpairs not converged in {len(worst)} iterations "
                            f"(residual {worst[-1] if worst else float('nan'):.1e})",
                            partial=None if Y is None else (theta[:k], Y))


def _hopeless(worst: list, tol: float, seconds: float, iters: int, budget: float | None) -> bool:
    """Whether the residual's observed rate needs more time than ``budget`` (None: never)."""
    if budget is None or len(worst) < 2:
        return False
    rate = worst[-1] / max(worst[-2], 1e-300)
    if rate >= 0.9:
        return True
    need = np.log(tol / worst[-1]) / np.log(max(rate, 1e-12))
    return seconds + need * seconds / iters > budget


def _start_block(state: EigenState, k: int, start, n: int) -> np.ndarray | None:
    """The start block: the given or the last modes (at least k columns), completed to k + guard
    columns by the state's last modes beyond the given ones (the higher pairs of a nearby point:
    they converge as guards where random columns stall the k-th pair), then seeded random ones."""
    X = start if start is not None else state.modes
    if X is None or X.ndim != 2 or X.shape[0] != n or X.shape[1] < 1:
        return None
    X = X[:, :k + guard(k)]
    last = state.modes
    if X.shape[1] < k + guard(k) and last is not None and last is not X and last.shape[0] == n:
        X = np.hstack([X, last[:, X.shape[1]:k + guard(k)]])
    missing = k + guard(k) - X.shape[1]
    if missing <= 0:
        return X
    return np.hstack([X, np.random.default_rng(X.shape[1]).standard_normal((n, missing))])


def guard(k: int) -> int:
    """Guard columns carried beside ``k`` wanted pairs (they set the convergence rate of the k-th)."""
    return max(3, k // 3)


def _factor(state: EigenState, A, new_factor):
    """A factorization of ``A`` in the state: renewed in place when one is kept (PARDISO: the
    numeric phase only on an unchanged pattern), else a new one from ``new_factor(A)``."""
    if state.factor is not None and state.refactorable and getattr(state.factor, "route", None) == "pardiso":
        reused = state.factor.refactor(A)
        state.count("refactorizations" if reused else "factorizations")
        return state.factor
    state.release()
    state.factor = new_factor(A)
    state.refactorable = True
    state.count("factorizations")
    return state.factor


def lowest_modes(K: sp.spmatrix | sp.sparray, M: sp.spmatrix | sp.sparray, k: int, shift: float, state: EigenState,
                 pencil: Callable[[], sp.spmatrix | sp.sparray],
                 new_factor: Callable[[sp.spmatrix | sp.sparray], Factorization],
                 arpack: Callable[[Factorization, int], tuple[np.ndarray, np.ndarray]],
                 start: np.ndarray | None = None, block: bool = True,
                 keep: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` lowest eigenpairs (lam, V) of (K, M), reusing and updating ``state``.

    ``pencil()`` returns ``K - shift M`` (on the model's fixed pattern), ``new_factor(A)`` a
    :class:`~skfem_update.linalg.factor.Factorization` of it, ``arpack(F, k)`` ARPACK's (lam, V) on
    the factorization ``F`` (the cold route). ``start``: a start block (n, >= 1), e.g. a nearby
    point's modes; default the state's last modes. Order: (1) block Davidson preconditioned by the
    kept factorization (another point's), (2) the same with the factorization renewed here, (3)
    ARPACK on it. ``block=False``: (3) only (the factorization is still kept, for the Jacobian at
    this point: :meth:`EigenState.factor_for`). The state keeps the factorization and the new modes.
    ``keep=False`` (implies ``block=False``): the factorization on one MKL thread, ARPACK on ``k``
    pairs, then the numeric factor is freed and only its analysis kept for the next solution's
    refactorization; no modes are kept. ``arpack`` solves on one MKL thread (see the module doc)."""
    from .threads import single_thread_blas, single_thread_mkl

    n = K.shape[0]
    # the Rayleigh-Ritz and orthogonalization kernels are tall-skinny products: OpenBLAS's threads
    # spin on them (several times slower on a shared machine); PARDISO keeps its own threads
    with state.lock, single_thread_blas():
        state.active = True
        X0 = _start_block(state, k, start, n) if block and keep else None
        if X0 is not None and state.factor is not None and state.shift == shift:
            try:
                lam, V, _, nrhs = block_davidson(K, M, k, X0, state.factor.solve, shift, REUSE_ITERATIONS,
                                                 budget=state.budget())
                state.count("block_reused")
                return _keep(state, lam, V, nrhs, k)
            except (EigenNotConverged, np.linalg.LinAlgError) as e:
                part = getattr(e, "partial", None)
                if part is not None:
                    X0 = np.hstack([part[1], X0[:, k:]])
        t0 = time.perf_counter()
        with contextlib.nullcontext() if keep else single_thread_mkl():
            F = _factor(state, pencil(), new_factor)
        state.shift = shift
        state.mark(K, M)
        t1 = time.perf_counter()
        state.seconds["factorization"] = t1 - t0
        if X0 is not None:
            try:
                lam, V, _, nrhs = block_davidson(K, M, k, X0, F.solve, shift, EXACT_ITERATIONS,
                                                 budget=state.seconds.get("arpack"))
                state.count("block_exact")
                state.seconds["exact"] = time.perf_counter() - t1
                return _keep(state, lam, V, nrhs, k)
            except (EigenNotConverged, np.linalg.LinAlgError):
                pass
        t2 = time.perf_counter()
        try:
            # the guard pairs are the next block iteration's start: computed only where one may follow
            lam, V = arpack(F, max(k, min(k + guard(k), n - 2)) if keep and (block or ARPACK_GUARDS) else k)
        finally:
            if not keep and not LEND_FACTOR:      # the analysis only: no factor held between solutions
                F.release_numeric()
                state.factor_of = None
        state.seconds["arpack"] = time.perf_counter() - t2
        # the next solution renews this factor in place (numeric phase only): safe after ARPACK's
        # one-thread solves because the analysis ran on one MKL thread (Factorization)
        state.refactorable = KEEP_ANALYSIS or not keep
        state.count("arpack")
        return _keep(state, lam, V, 0, k) if keep else (lam, V)


def _keep(state: EigenState, lam, V, nrhs: int, k: int):
    """Keep all pairs (wanted and guard) as the next start; return the ``k`` lowest."""
    state.count("block_solves", nrhs)
    order = np.argsort(lam)
    lam, V = np.asarray(lam)[order], np.asarray(V)[:, order]
    state.modes, state.lam = V, lam
    return lam[:k], V[:, :k]
