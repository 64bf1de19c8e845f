"""Sparse factorizations of symmetric matrices: SciPy's SuperLU or Intel MKL PARDISO.

One place for every factorization the package pays for: the augmented systems of the expansion
(Eq. 15, :mod:`skfem_update.linalg.expansion`), the shift-invert operators of the eigen-solver, the
reduced impedances of Nelson's mode-shape derivatives (:mod:`skfem_update.linalg.sensitivity`) and
the kept factorizations that the low-rank updates start from (:mod:`skfem_update.linalg.lowrank`).
"""
from __future__ import annotations

import contextlib
import weakref
from collections.abc import Iterator
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    import ctypes

__all__ = ["Factorization", "SingularMatrix", "resolve_solver", "have_pardiso", "upper_with_diagonal",
           "solve_once", "AUTO_PARDISO_MIN_DOFS", "pardiso_library", "one_mkl_thread", "factor_cost", "pencil_cost"]

_PARDISO_HINT = ("pypardiso is required for solver='pardiso' (Intel MKL PARDISO); "
                 "pip install skfem-update[fast]")

# "auto" keeps splu below this many free DOF: there splu is as fast (<0.1 s) and PARDISO's
# per-call setup (reordering, threads) is not repaid (measured: 480 DOF 0.04 s vs 0.05 s, 2000 DOF 0.26 s vs 0.12 s).
AUTO_PARDISO_MIN_DOFS = 2000


def have_pardiso() -> bool:
    try:
        import pypardiso  # noqa: F401
    except (ImportError, OSError):
        return False
    return True


def resolve_solver(solver: str, n: int) -> str:
    if solver == "auto":
        return "pardiso" if n >= AUTO_PARDISO_MIN_DOFS and have_pardiso() else "splu"
    if solver == "splu":
        return "splu"
    if solver == "pardiso":
        if not have_pardiso():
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


def pardiso_library() -> ctypes.CDLL:
    """The ctypes handle of the MKL library pypardiso loaded (for thread control); raises ImportError
    or OSError without pypardiso."""
    _new_pardiso_solver(-2)                     # makes sure the library handle exists
    return _PARDISO_PROTO[0].libmkl


@contextlib.contextmanager
def one_mkl_thread() -> Iterator[None]:
    """MKL on one thread in the calling thread (``MKL_Set_Num_Threads_Local``), restored on exit;
    nothing happens without pypardiso (public as :func:`skfem_update.linalg.threads.single_thread_mkl`)."""
    import ctypes

    fn, prev = None, None
    try:
        fn = pardiso_library().MKL_Set_Num_Threads_Local
        fn.restype, fn.argtypes = ctypes.c_int, [ctypes.c_int]
        prev = fn(1)
    except (ImportError, OSError, AttributeError):
        fn = None
    try:
        yield
    finally:
        if fn is not None and prev is not None:
            fn(prev)


class SingularMatrix(RuntimeError):
    """The factorization met an (exactly or numerically) singular augmented matrix."""


def upper_with_diagonal(A: sp.spmatrix | sp.sparray) -> sp.csr_matrix:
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
                  (19, -1),    # report the factorization's Mflop in iparm(19)
                  (21, 1))     # Bunch-Kaufman 1x1 / 2x2 pivoting


def _free_pardiso(solver) -> None:
    """Release a PARDISO handle's memory (phase -1). PARDISO's factor lives outside Python: a
    handle dropped without this keeps its factor until the process ends (measured: 30 factorizations
    of a 22,500-DOF Laplacian dropped unfreed held 0.38 GB). Called once per handle, by
    :meth:`Factorization.free` or when the factorization is garbage-collected."""
    try:
        solver.free_memory(everything=True)
    except (OSError, AttributeError, TypeError, ValueError):     # the library already unloaded at exit
        pass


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
    :func:`_solve_pardiso`). Used for Nelson's reduced impedances (:mod:`skfem_update.linalg.sensitivity`),
    whose adjoint solves all sensor right-hand sides on one factorization, and for the shift-invert
    operator of :meth:`skfem_update.model.parametric.ParametricModel.modes`.

    ``upper=True``: ``A`` is already the CSR upper triangle with every diagonal entry stored
    (:func:`upper_with_diagonal`), e.g. from a fixed-pattern pencil; solutions come back in
    Fortran order for PARDISO (no copy; numpy treats both orders alike).

    ``spd=True`` (pardiso only) asks for a Cholesky factorization (mtype 2: about half the time and
    memory of the indefinite one); a matrix that is not positive definite raises ``SingularMatrix`` (the
    caller falls back to ``spd=False``). ``refine``: PARDISO's iterative refinement steps per solve
    (default 2, as :data:`_PARDISO_IPARM`). Solves go straight to PARDISO's phase 33 with index
    arrays prepared once (see :func:`_pardiso_phase`), so the factorization is never re-analysed.
    """

    def __init__(self, A: sp.spmatrix | sp.sparray, route: str = "splu", spd: bool = False, refine: int | None = None,
                 upper: bool = False):
        self.shape = A.shape
        self.route = route
        self.n_solves = 0
        self.released = False
        if route == "pardiso":
            self._factor_pardiso(A if upper else upper_with_diagonal(sp.csc_matrix(A)), spd, refine)
        else:
            self._factor_splu(_full_from_upper(A) if upper else A)

    def _factor_splu(self, A):
        try:
            self._lu = spla.splu(sp.csc_matrix(A), permc_spec="COLAMD")
        except RuntimeError as e:
            raise SingularMatrix(str(e)) from e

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
        # freed with this object if no one calls free(): PARDISO's memory is not Python's
        self._finalizer = weakref.finalize(self, _free_pardiso, s)
        z = np.zeros((U.shape[0], 1), order="F")
        try:
            # the analysis on one MKL thread: a handle analysed on more threads than a later solve
            # runs on crashes in its next numeric factorization (MKL 2025-2026, measured); analysed
            # on one, it is refactored and solved on any thread count (METIS is serial: the same
            # ordering, the same factor)
            with one_mkl_thread():
                _pardiso_phase(s, 11, U, self._ia, self._ja, z)
            _pardiso_phase(s, 22, U, self._ia, self._ja, z)
        except pypardiso.pardiso_wrapper.PyPardisoError as e:
            self.free()
            raise SingularMatrix(str(e)) from e
        if spd and int(s.get_iparm(30)) != 0:    # Cholesky met a non-positive pivot
            self.free()
            raise SingularMatrix("the matrix is not positive definite")

    def refactor(self, A: sp.spmatrix | sp.sparray, upper: bool = False) -> bool:
        """Factor ``A`` in place of the current matrix. With PARDISO and the same sparsity pattern
        (stored entries, zeros included) only the numeric phase runs: the ordering and symbolic
        analysis -- about half of a factorization (plate, 2e4 and 1e5 DOF) -- are kept. If that
        numeric factorization had to perturb pivots (the kept matching/ordering no longer suits
        the values), or the pattern differs, or the route is splu, ``A`` is factored from scratch.
        Returns True when the analysis was reused."""
        if self.route == "pardiso" and getattr(self, "_solver", None) is not None:
            import pypardiso

            U = A if upper else upper_with_diagonal(sp.csc_matrix(A))
            self.released = False
            if np.array_equal(U.indptr, self._U.indptr) and np.array_equal(U.indices, self._U.indices):
                self._U = U
                try:
                    _pardiso_phase(self._solver, 22, U, self._ia, self._ja, np.zeros((A.shape[0], 1), order="F"))
                    if int(self._solver.get_iparm(14)) == 0 and \
                            not (self._solver.mtype == 2 and int(self._solver.get_iparm(30)) != 0):
                        return True
                except pypardiso.pardiso_wrapper.PyPardisoError:
                    pass
            spd = self._solver.mtype == 2
            refine = int(self._solver.get_iparm(8))
            self.free()
            self._factor_pardiso(U, spd, refine)
            return False
        self.free()
        self.released = False
        self._factor_splu(_full_from_upper(A) if upper else A)
        return False

    def release_numeric(self) -> None:
        """Free the numeric factor and keep what :meth:`refactor` reuses: with PARDISO the ordering and
        symbolic analysis (phase 0 frees the factor only), about half of a factorization of a 2D
        mesh's matrix; SuperLU keeps nothing (as :meth:`free`). No :meth:`solve` until the next
        :meth:`refactor`. Solves on any MKL thread count may come between: the analysis ran on one
        thread (with an analysis on more threads than a later solve, the next numeric
        factorization crashed MKL)."""
        if self.route == "pardiso" and getattr(self, "_solver", None) is not None:
            _pardiso_phase(self._solver, 0, self._U, self._ia, self._ja, np.zeros((self.shape[0], 1), order="F"))
        else:
            self.free()
        self.released = True

    def solve(self, rhs: ArrayLike) -> np.ndarray:
        if self.released:
            raise RuntimeError("the numeric factor was released (release_numeric): refactor first")
        rhs = np.asarray(rhs, dtype=float)
        self.n_solves += 1 if rhs.ndim == 1 else rhs.shape[1]
        if self.route == "pardiso":
            out = _pardiso_phase(self._solver, 33, self._U, self._ia, self._ja, np.asfortranarray(rhs))
        else:
            out = self._lu.solve(rhs)
        if not np.all(np.isfinite(out)):
            raise SingularMatrix("the factorization returned non-finite values")
        return out

    def free(self) -> None:
        """Release the factor (PARDISO's memory at once; also done when the object is collected)."""
        if self.route == "pardiso" and getattr(self, "_solver", None) is not None:
            fin = getattr(self, "_finalizer", None)
            if fin is not None:
                fin()
            else:
                _free_pardiso(self._solver)
            self._solver = None
        self._lu = None


def factor_cost(A: sp.spmatrix | sp.sparray, spd: bool = True) -> tuple[int, float]:
    """(nonzeros of the factors, Mflop of the numeric factorization) that MKL PARDISO's analysis
    (ordering and symbolic phase only, no numeric work) predicts for symmetric ``A``; for choosing
    between routes whose cost is factorizations against solves. Raises ImportError without
    pypardiso, :class:`SingularMatrix` when the analysis fails."""
    import pypardiso

    U = upper_with_diagonal(sp.csc_matrix(A))
    s = _configured_pardiso_solver()
    if spd:
        s.mtype = 2
        for k in (11, 13, 21):
            s.set_iparm(k, 0)
    s.set_iparm(12, 0)
    ia, ja = (U.indptr + 1).astype(np.int32), (U.indices + 1).astype(np.int32)
    try:
        _pardiso_phase(s, 11, U, ia, ja, np.zeros((U.shape[0], 1), order="F"))
        return int(s.get_iparm(18)), float(s.get_iparm(19))
    except pypardiso.pardiso_wrapper.PyPardisoError as e:
        raise SingularMatrix(str(e)) from e
    finally:
        s.free_memory(everything=True)


_COSTS: dict = {}


def pencil_cost(K: sp.spmatrix | sp.sparray, M: sp.spmatrix | sp.sparray, sigma: float) -> tuple[int, float]:
    """:func:`factor_cost` of the Cholesky of ``K - sigma M``, kept per sparsity pattern (the
    eigen-solutions and Jacobians of one update share it: the analysis is paid once)."""
    key = (K.shape[0], K.nnz, M.nnz, int(K.indices[:: max(1, K.nnz // 4096)].sum()))
    if key not in _COSTS:
        while len(_COSTS) >= 8:
            _COSTS.pop(next(iter(_COSTS)))
        _COSTS[key] = factor_cost(K - sigma * M)
    return _COSTS[key]


def _solve_splu(A, rhs):
    try:
        lu = spla.splu(sp.csc_matrix(A), permc_spec="COLAMD")
    except RuntimeError as e:            # "Factor is exactly singular"
        raise SingularMatrix(str(e)) from e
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

    U = upper_with_diagonal(A)
    solver = _configured_pardiso_solver()
    try:
        solver.factorize(U)
        sol = solver.solve(U, np.asfortranarray(rhs))
        perturbed = int(solver.get_iparm(14))
    except pypardiso.pardiso_wrapper.PyPardisoError as e:
        raise SingularMatrix(str(e)) from e
    finally:
        solver.free_memory(everything=True)
    if not np.all(np.isfinite(sol)):
        raise SingularMatrix("PARDISO returned non-finite values")
    if perturbed:
        res = np.linalg.norm(A @ sol - rhs) / max(np.linalg.norm(rhs), 1e-300)
        if not res <= check_tol:
            raise SingularMatrix(f"PARDISO perturbed {perturbed} pivots; augmented residual {res:.1e}")
    return sol




def solve_once(A: sp.spmatrix | sp.sparray, rhs: ArrayLike, route: str) -> np.ndarray:
    """Factor symmetric ``A`` once (``route`` "splu" or "pardiso"), solve every column of ``rhs``, free."""
    return _solve_pardiso(A, rhs) if route == "pardiso" else _solve_splu(A, rhs)
