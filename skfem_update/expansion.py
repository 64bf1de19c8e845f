"""Step 1 of SB-EBE: expansion of measured mode shapes (paper Eq. 15-16).

For each measured mode i the unmeasured components minimize the modal dynamic residual,

    min over v_N  || Z_i [v_M; v_N] ||_2,    Z_i = K - w_i^2 M,

a sparse linear least-squares problem. We solve it through the augmented system

    [ a I    Z_N ] [ r   ]   [ -Z_M v_M ]
    [ Z_N^T  0   ] [ v_N ] = [    0     ]

(one sparse LU per mode), never forming Z_N^T Z_N. Why not the paper's Woodbury route
(Eq. 37-42, a Cholesky of Z_NN): Z_i is indefinite above the first frequency, so Cholesky
does not exist in general; and Z_NN is singular whenever w_i^2 meets an eigenvalue of the
model with the sensors clamped (with many modes and few sensors that happens), so any
route that inverts Z_NN or Z_i breaks down near exactly the situation updating converges
to (Z_i itself is singular once the model reproduces the measured frequency). The
augmented matrix is nonsingular whenever Z_N has full column rank, i.e. whenever the
expansion is determined, including rigid-body modes (w = 0) when the sensors fix the
rigid motion. The price is fill: at 1e5 DOF (plane stress, benchmarks/bench_expansion.py)
the augmented LU has 79x the nonzeros of K against 20x for Z_NN alone, and takes about 2x
the Woodbury route's time (pypardiso on the augmented system: 41x fill, faster than both).
At a clamped-sensor eigenvalue the same benchmark shows Woodbury off by 5e12 (cond(Z_NN)
~6e16) while the augmented system agrees with pypardiso to 1e-10: robustness wins here.

The same factorization gives the projector P_i onto the orthogonal complement of
range(Z_N): P_i y = a r(y). It has rank n_M, and its basis Q_i (n x n_M) reduces the
correction step to n_M equations per mode (variable projection, see ``correction.py``).
"""
from __future__ import annotations

import contextlib
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

__all__ = ["ModeExpansion", "expand_mode", "ExpansionError", "Factorization"]


class ExpansionError(ValueError):
    """The measured DOF do not determine the expansion of a mode."""


@dataclass
class ModeExpansion:
    """Expansion of one measured mode: the full shape, the residual and the projector basis."""

    v: np.ndarray            # expanded shape on the free DOF (measured part = the measured values)
    residual: np.ndarray     # Z v (free DOF)
    Q: np.ndarray | None     # orthonormal basis of null(Z_N^T), (n, n_M)


_PARDISO_HINT = ("pypardiso is required for solver='pardiso' (Intel MKL PARDISO); "
                 "pip install skfem-update[fast]")

# "auto" keeps splu below this many free DOF: there splu is as fast (<0.1 s) and PARDISO's
# per-call setup (reordering, threads) is not repaid (measured: 480 DOF 0.04 s vs 0.05 s, 2000 DOF 0.26 s vs 0.12 s).
AUTO_PARDISO_MIN_DOFS = 2000


def _have_pardiso() -> bool:
    try:
        import pypardiso  # noqa: F401
    except (ImportError, OSError):
        return False
    return True


def _resolve_solver(solver: str, n: int) -> str:
    if solver == "auto":
        return "pardiso" if n >= AUTO_PARDISO_MIN_DOFS and _have_pardiso() else "splu"
    if solver == "splu":
        return "splu"
    if solver == "pardiso":
        if not _have_pardiso():
            raise ImportError(_PARDISO_HINT)
        return "pardiso"
    raise ValueError(f"solver must be 'auto', 'splu' or 'pardiso', got {solver!r}")


_PARDISO_PROTO = []


def _new_pardiso_solver(mtype: int):
    """A fresh ``pypardiso.PyPardisoSolver`` (own handle ``pt``, own ``iparm``, nothing factorized).

    Constructing one searches for the MKL library (~0.15 s, a ``find_library`` subprocess); the
    search is done once and later instances are copies of that untouched prototype with new,
    zeroed solver state, so no factorization is ever shared between calls."""
    import copy

    import pypardiso

    if not _PARDISO_PROTO:
        _PARDISO_PROTO.append(pypardiso.PyPardisoSolver(mtype=mtype))
    proto = _PARDISO_PROTO[0]
    try:
        s = copy.copy(proto)
        s.pt = np.zeros_like(proto.pt)
        s.iparm = np.zeros_like(proto.iparm)
        s.perm = np.zeros(0, dtype=np.int32)
        s.factorized_A = sp.csr_matrix((0, 0))
        s.mtype, s.phase, s.msglvl = mtype, 13, False
        return s
    except AttributeError:       # a pypardiso whose internals differ: construct normally
        return pypardiso.PyPardisoSolver(mtype=mtype)


@contextlib.contextmanager
def single_thread_mkl():
    """MKL (PARDISO) on one thread in the calling thread (``mkl_set_num_threads_local``), restored
    on exit; nothing happens without pypardiso. For the single right-hand-side solves of a
    shift-invert eigen-solution: measured on the shared 2-core machine (plate, 20,400 DOF, 48
    solves), 0.52-0.82 s on one MKL thread against 0.68-5.45 s on two (a triangular solve of one
    vector gains little from threads and stalls when one of them is descheduled)."""
    prev = None
    fn = None
    try:
        import ctypes

        _new_pardiso_solver(-2)                     # makes sure the MKL library handle exists
        fn = _PARDISO_PROTO[0].libmkl.MKL_Set_Num_Threads_Local
        fn.restype, fn.argtypes = ctypes.c_int, [ctypes.c_int]
        prev = fn(1)
    except Exception:  # noqa: BLE001 - an optimization only (no pypardiso, another MKL)
        fn = None
    try:
        yield
    finally:
        if fn is not None and prev is not None:
            fn(prev)


class _Singular(RuntimeError):
    """The factorization met an (exactly or numerically) singular augmented matrix."""


def _upper_with_diagonal(A) -> sp.csr_matrix:
    """Upper triangle of symmetric ``A`` with every diagonal entry stored, zeros included
    (pypardiso rejects empty rows, PARDISO needs the diagonal of symmetric matrices)."""
    n = A.shape[0]
    T = sp.triu(A, format="coo")
    diag = np.arange(n)
    U = sp.csr_matrix((np.concatenate([T.data, np.zeros(n)]),
                       (np.concatenate([T.row, diag]), np.concatenate([T.col, diag]))), shape=A.shape)
    U.sort_indices()
    return U


def _full_from_upper(U) -> sp.csc_matrix:
    """The symmetric matrix whose upper triangle (diagonal included) is ``U``."""
    U = sp.csr_matrix(U)
    return (U + sp.triu(U, k=1).T).tocsc()


#: PARDISO settings for symmetric indefinite (saddle point) systems, (iparm index, value)
_PARDISO_IPARM = ((1, 1),      # use the iparm given here, not defaults
                  (2, 2),      # nested dissection (METIS) ordering
                  (8, 2),      # up to 2 iterative refinement steps
                  (10, 8),     # pivot perturbation 1e-8
                  (11, 1),     # symmetric scaling ...
                  (13, 1),     # ... and weighted matching (saddle point systems)
                  (18, -1),    # report nnz of the factors in iparm(18)
                  (21, 1))     # Bunch-Kaufman 1x1 / 2x2 pivoting


def _configured_pardiso_solver():
    """A fresh symmetric-indefinite (mtype -2) PARDISO solver with :data:`_PARDISO_IPARM`."""
    solver = _new_pardiso_solver(-2)
    for k, val in _PARDISO_IPARM:
        solver.set_iparm(k, val)
    return solver


def _pardiso_phase(solver, phase: int, U, ia, ja, b):
    """One direct call of MKL PARDISO (through pypardiso's ctypes handle) with prepared arrays.

    pypardiso's ``solve`` re-checks the matrix, compares it with (or hashes) the factorized one and
    copies its index arrays to 1-based int32 on *every* call; for the many single right-hand sides
    of a shift-invert eigen-solution that overhead is larger than the triangular solves at 2e4 DOF.
    Here ``ia``, ``ja`` (1-based int32) are made once; ``b`` is Fortran-ordered float64."""
    import ctypes

    import pypardiso

    x = np.empty_like(b, order="F")          # PARDISO writes every entry (phase 33); unused otherwise
    err = ctypes.c_int32(0)
    i32 = ctypes.POINTER(ctypes.c_int32)
    f64 = ctypes.POINTER(ctypes.c_double)
    solver._mkl_pardiso(solver.pt.ctypes.data_as(ctypes.POINTER(solver._pt_type[0])),
                        ctypes.byref(ctypes.c_int32(1)), ctypes.byref(ctypes.c_int32(1)),
                        ctypes.byref(ctypes.c_int32(solver.mtype)), ctypes.byref(ctypes.c_int32(phase)),
                        ctypes.byref(ctypes.c_int32(U.shape[0])), U.data.ctypes.data_as(f64),
                        ia.ctypes.data_as(i32), ja.ctypes.data_as(i32), solver.perm.ctypes.data_as(i32),
                        ctypes.byref(ctypes.c_int32(1 if b.ndim == 1 else b.shape[1])),
                        solver.iparm.ctypes.data_as(i32), ctypes.byref(ctypes.c_int32(0)),
                        b.ctypes.data_as(f64), x.ctypes.data_as(f64), ctypes.byref(err))
    if err.value != 0:
        raise pypardiso.pardiso_wrapper.PyPardisoError(err.value)
    return x


class Factorization:
    """A kept sparse factorization of a symmetric matrix: ``solve(rhs)`` many times, then ``free()``.

    ``route`` "splu" (SuperLU, COLAMD) or "pardiso" (MKL PARDISO, symmetric indefinite, as in
    :func:`_solve_pardiso`). Used for Nelson's reduced impedances (:mod:`skfem_update.sensitivity`),
    whose adjoint solves all sensor right-hand sides on one factorization, and for the shift-invert
    operator of :meth:`skfem_update.model.ParametricModel.modes`.

    ``upper=True``: ``A`` is already the CSR upper triangle with every diagonal entry stored
    (:func:`_upper_with_diagonal`), e.g. from a fixed-pattern pencil; solutions come back in
    Fortran order for PARDISO (no copy; numpy treats both orders alike).

    ``spd=True`` (pardiso only) asks for a Cholesky factorization (mtype 2: about half the time and
    memory of the indefinite one); a matrix that is not positive definite raises ``_Singular`` (the
    caller falls back to ``spd=False``). ``refine``: PARDISO's iterative refinement steps per solve
    (default 2, as :data:`_PARDISO_IPARM`). Solves go straight to PARDISO's phase 33 with index
    arrays prepared once (see :func:`_pardiso_phase`), so the factorization is never re-analysed.
    """

    def __init__(self, A, route: str = "splu", spd: bool = False, refine: int | None = None, upper: bool = False):
        self.shape = A.shape
        self.route = route
        self.n_solves = 0
        if route == "pardiso":
            self._factor_pardiso(A if upper else _upper_with_diagonal(sp.csc_matrix(A)), spd, refine)
        else:
            self._factor_splu(_full_from_upper(A) if upper else A)

    def _factor_splu(self, A):
        try:
            self._lu = spla.splu(sp.csc_matrix(A), permc_spec="COLAMD")
        except RuntimeError as e:
            raise _Singular(str(e)) from e

    def _factor_pardiso(self, U, spd, refine):
        import pypardiso

        self._U = U
        self._ia = (U.indptr + 1).astype(np.int32)
        self._ja = (U.indices + 1).astype(np.int32)
        s = _configured_pardiso_solver()
        if spd:
            s.mtype = 2
            for k in (11, 13, 21):          # scaling / matching / Bunch-Kaufman: indefinite only
                s.set_iparm(k, 0)
        if refine is not None:
            s.set_iparm(8, int(refine))
        s.set_iparm(12, 0)                  # CSR input, no transpose
        self._solver = s
        try:
            _pardiso_phase(s, 12, U, self._ia, self._ja, np.zeros((U.shape[0], 1), order="F"))
        except pypardiso.pardiso_wrapper.PyPardisoError as e:
            self.free()
            raise _Singular(str(e)) from e
        if spd and int(s.get_iparm(30)) != 0:    # Cholesky met a non-positive pivot
            self.free()
            raise _Singular("the matrix is not positive definite")

    def refactor(self, A, upper: bool = False) -> bool:
        """Factor ``A`` in place of the current matrix. With PARDISO and the same sparsity pattern
        (stored entries, zeros included) only the numeric phase runs: the ordering and symbolic
        analysis -- about half of a factorization (plate, 2e4 and 1e5 DOF) -- are kept. If that
        numeric factorization had to perturb pivots (the kept matching/ordering no longer suits
        the values), or the pattern differs, or the route is splu, ``A`` is factored from scratch.
        Returns True when the analysis was reused."""
        if self.route == "pardiso" and getattr(self, "_solver", None) is not None:
            import pypardiso

            U = A if upper else _upper_with_diagonal(sp.csc_matrix(A))
            if np.array_equal(U.indptr, self._U.indptr) and np.array_equal(U.indices, self._U.indices):
                self._U = U
                try:
                    _pardiso_phase(self._solver, 22, U, self._ia, self._ja, np.zeros((A.shape[0], 1), order="F"))
                    if int(self._solver.get_iparm(14)) == 0:
                        return True
                except pypardiso.pardiso_wrapper.PyPardisoError:
                    pass
            spd = self._solver.mtype == 2
            refine = int(self._solver.get_iparm(8))
            self.free()
            self._factor_pardiso(U, spd, refine)
            return False
        self.free()
        self._factor_splu(_full_from_upper(A) if upper else A)
        return False

    def solve(self, rhs):
        rhs = np.asarray(rhs, dtype=float)
        self.n_solves += 1 if rhs.ndim == 1 else rhs.shape[1]
        if self.route == "pardiso":
            out = _pardiso_phase(self._solver, 33, self._U, self._ia, self._ja, np.asfortranarray(rhs))
        else:
            out = self._lu.solve(rhs)
        if not np.all(np.isfinite(out)):
            raise _Singular("the factorization returned non-finite values")
        return out

    def free(self):
        if self.route == "pardiso" and getattr(self, "_solver", None) is not None:
            self._solver.free_memory(everything=True)
            self._solver = None
        self._lu = None


def _solve_splu(A, rhs):
    try:
        lu = spla.splu(sp.csc_matrix(A), permc_spec="COLAMD")
    except RuntimeError as e:            # "Factor is exactly singular"
        raise _Singular(str(e)) from e
    return lu.solve(rhs)


def _solve_pardiso(A, rhs, check_tol: float = 1e-8):
    """Factor the symmetric augmented matrix once with MKL PARDISO and solve all right-hand sides.

    Symmetric indefinite (mtype -2) on the upper triangle with Bunch-Kaufman pivoting and
    symmetric weighted matching + scaling (iparm 11, 13): the augmented matrix is a saddle point
    system with a zero (2,2) block, on which PARDISO's defaults (no matching) perturb ~70 % of
    the pivots of that block and return garbage. With matching no pivot is perturbed and the
    factors hold about half the nonzeros of the nonsymmetric (mtype 11) LU. A fresh solver
    instance per call (pypardiso's module-level solver reuses a factorization keyed by the
    matrix hash), memory freed afterwards. When PARDISO had to perturb pivots the result is
    checked against the augmented residual; a failure there is reported as singular.
    """
    import pypardiso

    U = _upper_with_diagonal(A)
    solver = _configured_pardiso_solver()
    try:
        solver.factorize(U)
        sol = solver.solve(U, np.asfortranarray(rhs))
        perturbed = int(solver.get_iparm(14))
    except pypardiso.pardiso_wrapper.PyPardisoError as e:
        raise _Singular(str(e)) from e
    finally:
        solver.free_memory(everything=True)
    if not np.all(np.isfinite(sol)):
        raise _Singular("PARDISO returned non-finite values")
    if perturbed:
        res = np.linalg.norm(A @ sol - rhs) / max(np.linalg.norm(rhs), 1e-300)
        if not res <= check_tol:
            raise _Singular(f"PARDISO perturbed {perturbed} pivots; augmented residual {res:.1e}")
    return sol


def augmented_matrix(Z: sp.spmatrix, measured: np.ndarray, regularization: float = 0.0):
    """(Aug, a, unmeasured): the augmented matrix ``[[a I, Z_N], [Z_N^T, -reg a I]]`` of the
    expansion of a mode with impedance ``Z`` and sensors ``measured`` (free-DOF indices), its
    scale ``a = max |Z|`` and the unmeasured free-DOF indices (the order of ``v_N``)."""
    Z = sp.csc_matrix(Z)
    n = Z.shape[0]
    mask = np.ones(n, dtype=bool)
    mask[np.asarray(measured, dtype=np.int64)] = False
    unmeasured = np.flatnonzero(mask)
    ZN = Z[:, unmeasured]
    nN = unmeasured.size
    a = float(abs(Z).max()) or 1.0
    I = sp.identity(n, format="csc") * a
    lower = sp.csc_matrix((nN, nN)) if regularization == 0 else -regularization * a * sp.identity(nN, format="csc")
    return sp.bmat([[I, ZN], [ZN.T, lower]], format="csc"), a, unmeasured


def expand_mode(Z: sp.spmatrix, measured: np.ndarray, v_measured: np.ndarray, want_Q: bool = True,
                regularization: float = 0.0, solver: str = "auto") -> ModeExpansion:
    """Expand one measured shape by minimizing ||Z v|| over the unmeasured DOF.

    Parameters
    ----------
    Z : sparse (n, n)
        Impedance K - w^2 M on the free DOF.
    measured : int array (n_M,)
        Free-DOF indices of the sensors.
    v_measured : (n_M,)
        Measured values (kept exactly).
    want_Q : bool
        Also return an orthonormal basis of the residual space null(Z_N^T).
    regularization : float
        Relative Tikhonov term on v_N (the (2,2) block becomes -regularization * a * I). 0 by
        default; a singular system is retried once with 1e-12.
    solver : "auto" | "splu" | "pardiso"
        Sparse factorization of the augmented matrix. "pardiso" (Intel MKL PARDISO through
        pypardiso, symmetric indefinite) is ~5-10x faster than "splu" at 1e5 DOF with about half
        the fill; "auto" uses it when pypardiso is importable and n >= AUTO_PARDISO_MIN_DOFS (2000),
        else scipy's splu. Both agree to ~1e-10.

    Examples
    --------
    >>> import numpy as np, scipy.sparse as sp
    >>> K = sp.csc_matrix(np.array([[2., -1, 0], [-1, 2, -1], [0, -1, 1]]))
    >>> lam, V = np.linalg.eigh(K.toarray())
    >>> e = expand_mode(K - lam[0] * sp.identity(3), np.array([0]), V[[0], 0])
    >>> bool(np.allclose(e.v, V[:, 0]))
    True
    """
    Z = sp.csc_matrix(Z)
    n = Z.shape[0]
    route = _resolve_solver(solver, n)
    measured = np.asarray(measured, dtype=np.int64)
    Aug, a, unmeasured = augmented_matrix(Z, measured, regularization)
    ZM = Z[:, measured]
    nN = unmeasured.size
    rhs = np.zeros((n + nN, 1 + (measured.size if want_Q else 0)))
    rhs[:n, 0] = -(ZM @ v_measured)
    if want_Q:
        rhs[measured, 1 + np.arange(measured.size)] = 1.0
    try:
        sol = _solve_pardiso(Aug, rhs) if route == "pardiso" else _solve_splu(Aug, rhs)
    except _Singular as e:
        if regularization == 0:
            return expand_mode(Z, measured, v_measured, want_Q, regularization=1e-12, solver=route)
        raise ExpansionError("the measured DOF do not determine the expansion (Z restricted to the "
                             "unmeasured DOF is rank deficient); add sensors that fix the rigid-body motion") from e
    if not np.all(np.isfinite(sol)):
        raise ExpansionError("expansion produced non-finite values (singular augmented system)")
    v = np.zeros(n)
    v[measured] = v_measured
    v[unmeasured] = sol[n:, 0]
    R = Z @ v
    Q = None
    if want_Q:
        PE = a * sol[:n, 1:]
        Q, s, _ = np.linalg.svd(PE, full_matrices=False)
        keep = s > 1e-10 * (s[0] if s.size else 1.0)
        Q = Q[:, keep]
    return ModeExpansion(v=v, residual=R, Q=Q)
