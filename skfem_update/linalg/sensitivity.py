"""Exact first derivatives of eigenpairs from the element sensitivities (no re-solves).

For ``K(p) phi_i = lam_i M(p) phi_i`` with mass-normalized shapes (``phi_i^T M phi_i = 1``) and a
direction ``(dK, dM)`` in parameter space:

* **eigenvalues** (Fox & Kapoor 1968): ``dlam_i = phi_i^T (dK - lam_i dM) phi_i`` -- element
  products only, no solve;
* **mode shapes** (Nelson 1976, extended to clusters of repeated and rigid-body modes): the
  derivative solves the singular system ``Z_i dphi_i = -(dK - lam_i dM) phi_i + dlam_i M phi_i``
  (``Z_i = K - lam_i M``) with the normalization ``phi_i^T M dphi_i = -phi_i^T dM phi_i / 2``.
  Removing the ``m`` DOF chosen by a pivoted QR of the cluster's shapes (``m`` = cluster size;
  Nelson removes the largest entry of a simple mode) makes the rest of ``Z_i`` nonsingular: one
  sparse factorization per mode. Only the sensor values of ``dphi_i`` are needed, so the
  factorization is used *adjointly*: ``n_sensors`` solves per mode give a matrix ``W_i`` with
  ``dphi_i[rows] = -W_i^T (dK - lam_i dM) phi_i - Phi_c[rows] (Phi_c^T dM phi_i) / 2`` for *every*
  direction at once -- for element parameters that is one element-by-element product per mode,
  whatever the number of parameters.

Cost per linearization: ``r`` sparse factorizations (one per mode, of the size of K) and
``r x n_sensors`` triangular solves; then ``O(n_elements x n_loc^2 x n_sensors)`` flops per mode for
the element products. This is the floor that every sensitivity-based method pays once per
iteration; finite differences pay an eigen-solution per parameter instead. Where a factorization
costs many solves (3D meshes), one Cholesky of ``K - sigma M`` and a deflated multi-shift CG serve
every mode instead (:mod:`skfem_update.linalg.deflated`, ``adjoint_route``).

Repeated modes: inside a cluster of (numerically) equal eigenvalues the derivative depends on
which basis of the eigenspace the perturbation selects; here the in-cluster coupling is dropped
(the derivative is that of the given basis vectors projected off the cluster, with the symmetric
split ``-phi_j^T dM phi_i / 2`` of the normalization). Pair repeated modes by subspace, not by
vector, when comparing with data. Pass *all* computed modes, so that the partners of a repeated
mode are known; derivatives are returned only for ``modes``.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any, Sequence

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
from numpy.typing import ArrayLike

from ..correlation import DEGENERATE_RTOL, clusters
from .factor import Factorization, SingularMatrix, pencil_cost, resolve_solver, upper_with_diagonal

if TYPE_CHECKING:
    from dask.distributed import Client
    _Directions = sp.spmatrix | sp.sparray | np.ndarray | Sequence[sp.spmatrix | sp.sparray | np.ndarray | None]

__all__ = ["ModalLinearization"]


def _as_list(d, n):
    if d is None:
        return []
    if sp.issparse(d) or (isinstance(d, np.ndarray) and d.ndim == 2):
        return [d]
    return list(d)


class _Pencil:
    """K and M stored on one sparsity pattern: the upper triangle (every diagonal entry stored) of
    the union of their patterns, CSR. ``K - lam M`` with the rows and columns of some DOF replaced
    by the identity then has the same pattern for every ``lam`` and every choice of DOF, so a
    factorization's analysis can be reused
    (:meth:`~skfem_update.linalg.factor.Factorization.refactor`), and no matrix is re-assembled."""

    def __init__(self, K, M):
        K, M = sp.coo_matrix(K), sp.coo_matrix(M)
        rows, cols = np.concatenate([K.row, M.row]), np.concatenate([K.col, M.col])
        zk, zm = np.zeros(K.nnz), np.zeros(M.nnz)
        # coo -> csr sums duplicates and keeps explicit zeros: both get the union pattern
        Kp = sp.csr_matrix((np.concatenate([K.data, zm]), (rows, cols)), shape=K.shape)
        Mp = sp.csr_matrix((np.concatenate([zk, M.data]), (rows, cols)), shape=K.shape)
        self.UK, self.UM = upper_with_diagonal(Kp), upper_with_diagonal(Mp)
        if not (np.array_equal(self.UK.indptr, self.UM.indptr) and np.array_equal(self.UK.indices, self.UM.indices)):
            raise AssertionError("K and M patterns differ after the union")  # pragma: no cover
        self.row = np.repeat(np.arange(K.shape[0]), np.diff(self.UK.indptr))
        self.col = self.UK.indices
        d = np.abs(Kp.diagonal())
        self.unit = float(np.mean(d[d > 0])) if np.any(d > 0) else 1.0

    def impedance(self, lam, drop):
        """Upper triangle of ``K - lam M`` with the rows and columns of ``drop`` zeroed and ``unit``
        on their diagonal (CSR sharing the pencil's index arrays)."""
        data = self.UK.data - lam * self.UM.data
        out = np.zeros(self.UK.shape[0], dtype=bool)
        out[drop] = True
        hit = out[self.row] | out[self.col]
        data[hit] = 0.0
        data[hit & (self.row == self.col)] = self.unit
        U = sp.csr_matrix(self.UK.shape)
        U.data, U.indices, U.indptr = data, self.UK.indices, self.UK.indptr
        return U


#: Models up to this many free DOF solve Nelson's reduced impedance densely (LAPACK's symmetric
#: indefinite solve): below it the sparse factorization's set-up costs more than the dense solve.
DENSE_MAX = 400


class _DensePencil:
    """(K, M) of a small model as dense arrays, for Nelson's dense solves (:data:`DENSE_MAX`)."""

    def __init__(self, K, M):
        self.K = K.toarray() if sp.issparse(K) else np.asarray(K, dtype=float)
        self.M = M.toarray() if sp.issparse(M) else np.asarray(M, dtype=float)
        d = np.abs(np.diag(self.K))
        self.unit = float(np.mean(d[d > 0])) if np.any(d > 0) else 1.0

    def solve(self, lam, drop, G) -> np.ndarray:
        """Solve ``Z W = G``, ``Z = K - lam M`` with the ``drop`` rows and columns replaced by ``unit``
        on the diagonal (LAPACK's symmetric indefinite solve)."""
        Z = self.K - lam * self.M
        Z[drop, :] = 0.0
        Z[:, drop] = 0.0
        Z[drop, drop] = self.unit
        try:
            return sla.solve(Z, G, assume_a="sym", check_finite=False)
        except np.linalg.LinAlgError as e:
            raise np.linalg.LinAlgError(f"Nelson's reduced impedance is singular ({e}); is a repeated "
                                        "partner of this mode missing from Phi?") from e


def _pencil(K, M, solver):
    """The pencil of :func:`_nelson_adjoint`: dense for small models with the automatic solver."""
    return _DensePencil(K, M) if K.shape[0] <= DENSE_MAX and solver == "auto" else _Pencil(K, M)


def _nelson_adjoint(item, K, M, rows, solver="auto", pencil=None, holder=None):
    """Adjoint ``W`` (n, n_rows) of one mode (a pure function of its inputs: a task for dask).

    ``item = (index, lam_i, Phi_c)`` with ``Phi_c`` the shapes of the mode's cluster (M-orthonormal).
    Nelson: remove the ``m`` DOF that determine the cluster's shapes best (pivoted QR; here they
    become identity rows and columns, so every mode's matrix has one pattern), factor the rest of
    ``Z = K - lam_i M`` once and solve for the sensor rows; ``W`` is projected off the cluster (see
    the module doc for the formula it serves). ``pencil``: a :class:`_Pencil` of (K, M) (made here
    if None); ``holder``: a dict in which the factorization is kept for the next mode (sequential
    use only: its analysis is reused, :meth:`~skfem_update.linalg.factor.Factorization.refactor`); the
    caller frees ``holder["F"]``."""
    i, lam_i, Pc = item
    n = K.shape[0]
    valid = rows >= 0
    if not valid.any():
        return np.zeros((n, rows.size))
    m = Pc.shape[1]
    _, _, piv = sla.qr(Pc.T, mode="economic", pivoting=True)
    drop = np.sort(piv[:m])
    MPc = M @ Pc
    G = (-(Pc[np.maximum(rows, 0)] @ MPc.T)).T                    # (n, n_rows), Fortran order
    G[rows[valid], np.flatnonzero(valid)] += 1.0
    G[:, ~valid] = 0.0
    G[drop] = 0.0
    pencil = _pencil(K, M, solver) if pencil is None else pencil
    if isinstance(pencil, _DensePencil):
        W = pencil.solve(lam_i, drop, G)
        W[drop] = 0.0
        return W - Pc @ (MPc.T @ W)
    Z = pencil.impedance(lam_i, drop)
    route = resolve_solver(solver, n)
    try:
        F = None if holder is None else holder.get("F")
        if F is not None and F.route == route:
            F.refactor(Z, upper=True)
        else:
            # no iterative refinement: on K - lam_i M it changed W by ~1e-12 relative (residual 7e-14
            # against 4e-14) and made the 38-right-hand-side solve 3x dearer than the factorization
            # (plate, 20,400 DOF); PARDISO still refines by itself when it had to perturb pivots
            F = Factorization(Z, route, refine=0, upper=True) if route == "pardiso" \
                else Factorization(Z, route, upper=True)
        try:
            W = F.solve(G)
        finally:
            if holder is None:
                F.free()
            else:
                holder["F"] = F
    except SingularMatrix as e:
        raise np.linalg.LinAlgError(f"Nelson's reduced impedance of mode {i} is singular ({e}); "
                                    "is a repeated partner of this mode missing from Phi?") from e
    W[drop] = 0.0
    W -= Pc @ (MPc.T @ W)
    return W


_factor_cost = pencil_cost           # the name the benchmarks import


class _Holder(dict):
    """A kept factorization (``holder["F"]``) for :func:`_nelson_adjoint`, freed with the cache."""

    def free(self) -> None:
        F = self.pop("F", None)
        if F is not None:
            F.free()


def _nelson_adjoint_task(item, K, M, rows, solver="auto"):
    """:func:`_nelson_adjoint` as a :func:`~skfem_update.parallel.map_tasks` task: the pencil of
    (K, M) is made once per process and call, and each thread keeps its factorization for its next
    mode (the analysis is reused), as the in-process loop does."""
    import threading

    from ..parallel import task_cache

    pencil = task_cache("pencil", lambda: _pencil(K, M, solver))
    holder = task_cache(f"holder-{threading.get_ident()}", _Holder)
    return _nelson_adjoint(item, K, M, rows, solver, pencil=pencil, holder=holder)


class ModalLinearization:
    """First derivatives of the eigenpairs of (K, M) at sensor DOF.

    Parameters
    ----------
    K, M : sparse (n, n)
        Stiffness and mass on the free DOF.
    lam : (k,)
        Eigenvalues of every computed mode (rad^2/s^2).
    Phi : (n, k)
        Their mass-normalized shapes.
    rows : int array, optional
        Free-DOF indices of the sensors (-1: a sensor on a fixed DOF, derivative 0 there).
    modes : int array, optional
        Columns of ``Phi`` whose derivatives are wanted (default all); outputs follow this order.
    solver : "auto" | "splu" | "pardiso"
        Sparse factorization of the reduced impedances (as in :func:`~skfem_update.linalg.expansion.expand_mode`).
    adjoint_route : "auto" | "direct" | "deflated"
        How the in-process adjoints are solved: "direct" factorizes each mode's reduced impedance;
        "deflated" uses one Cholesky of ``K - sigma M`` for every mode
        (:func:`~skfem_update.linalg.deflated.deflated_adjoints`, modes it does not solve to its
        backward-error tolerance fall back to "direct"); "auto" takes "deflated" from
        :data:`~skfem_update.linalg.deflated.MIN_DOFS` free DOF up when PARDISO's analysis predicts
        it cheaper (:func:`~skfem_update.linalg.deflated.pays`). Counters: ``route``,
        ``n_krylov_iterations``, ``n_krylov_fallbacks``, ``krylov_backward_error``.
    factor : (sigma, Factorization), optional
        A Cholesky of ``K - sigma M`` (sigma below every eigenvalue) made elsewhere, e.g. the
        eigen-solver's at this model: the deflated route then makes no factorization (and "auto"
        prices it so). Not freed here.
    keep_factor : bool
        Keep the Cholesky the deflated route makes in ``kept_factor`` ((sigma, Factorization,
        seconds), the caller frees it) instead of freeing it.
    adjoint_rtol : float, optional
        Relative residual at which the deflated route's CG stops (default
        :data:`~skfem_update.linalg.deflated.RTOL`, adjoints to ~1e-10); a looser one (e.g.
        :data:`~skfem_update.linalg.deflated.JACOBIAN_RTOL` for a Gauss-Newton Jacobian) takes fewer
        block solves, and "auto" prices the route with the iterations it needs. Each mode's
        backward error is then accepted up to ``max(BACKWARD_TOL, 10 adjoint_rtol)``.
    cluster_rtol : float
        Relative eigenvalue gap below which modes count as repeated.

    Examples
    --------
    A spring-mass chain: the eigenvalue derivative of a spring equals the finite difference.

    >>> import numpy as np, scipy.sparse as sp, scipy.linalg as sla
    >>> K = sp.csc_matrix(np.array([[2., -1, 0], [-1, 2, -1], [0, -1, 1]])); M = sp.identity(3, format="csc")
    >>> lam, Phi = sla.eigh(K.toarray())
    >>> dK = sp.csc_matrix(np.array([[1., 0, 0], [0, 0, 0], [0, 0, 0]]))   # spring to ground at DOF 0
    >>> lin = ModalLinearization(K, M, lam, Phi, rows=[2])
    >>> h = 1e-6; lam2 = sla.eigh((K + h * dK).toarray(), eigvals_only=True)
    >>> bool(np.allclose(lin.eigenvalue_derivatives([dK])[:, 0], (lam2 - lam) / h, atol=1e-5))
    True
    """

    def __init__(self, K: sp.spmatrix | sp.sparray, M: sp.spmatrix | sp.sparray, lam: ArrayLike, Phi: ArrayLike,
                 rows: ArrayLike | None = None, modes: ArrayLike | None = None, *, solver: str = "auto",
                 cluster_rtol: float = DEGENERATE_RTOL, scheduler: str | Client | None = None,
                 adjoint_route: str = "auto", factor: tuple[float, Factorization] | None = None,
                 keep_factor: bool = False, adjoint_rtol: float | None = None):
        self.K = sp.csc_matrix(K)
        self.M = sp.csc_matrix(M)
        n = self.K.shape[0]
        Phi = np.asarray(Phi, dtype=float)
        lam = np.asarray(lam, dtype=float)
        if Phi.ndim != 2 or Phi.shape[0] != n or lam.shape != (Phi.shape[1],):
            raise ValueError(f"Phi must be ({n}, k) and lam (k,), got {Phi.shape} and {lam.shape}")
        mn = np.sqrt(np.abs(np.einsum("ij,ij->j", Phi, self.M @ Phi)))
        if np.any(mn == 0):
            raise ValueError("a mode shape has zero mass norm")
        self.Phi = Phi / mn
        self.lam = lam
        self.modes = np.arange(lam.size) if modes is None else np.asarray(modes, dtype=np.int64)
        self.rows = np.zeros(0, dtype=np.int64) if rows is None else np.asarray(rows, dtype=np.int64)
        if self.rows.size and self.rows.max() >= n:
            raise ValueError(f"sensor rows must be < {n}")
        self.solver = solver
        self._cluster = {}
        for c in clusters(lam, cluster_rtol):
            for i in c:
                self._cluster[int(i)] = c
        self._W = {}
        self.n_factorizations = 0
        self.scheduler = scheduler
        if adjoint_route not in ("auto", "direct", "deflated"):
            raise ValueError(f"adjoint_route must be 'auto', 'direct' or 'deflated', got {adjoint_route!r}")
        self.adjoint_route = adjoint_route
        self.route = "direct"
        self.n_krylov_iterations = 0
        self.n_krylov_fallbacks = 0
        self.krylov_backward_error = 0.0
        self.factor = factor
        self.keep_factor = keep_factor
        self.kept_factor = None
        from . import deflated

        self.adjoint_rtol = deflated.RTOL if adjoint_rtol is None else float(adjoint_rtol)

    # ------------------------------------------------------------------ eigenvalues
    def eigenvalue_derivatives(self, dK: _Directions, dM: _Directions | None = None) -> np.ndarray:
        """Fox's ``phi_i^T (dK - lam_i dM) phi_i`` for each direction: (len(modes), n_dir)."""
        dKs, dMs = _as_list(dK, 0), _as_list(dM, 0)
        n_dir = max(len(dKs), len(dMs))
        P = self.Phi[:, self.modes]
        lm = self.lam[self.modes]
        out = np.zeros((self.modes.size, n_dir))
        for d in range(n_dir):
            if dKs and dKs[d] is not None:
                out[:, d] += np.einsum("ij,ij->j", P, dKs[d] @ P)
            if dMs and dMs[d] is not None:
                out[:, d] -= lm * np.einsum("ij,ij->j", P, dMs[d] @ P)
        return out

    # ------------------------------------------------------------------ adjoint
    def adjoint(self, a: int) -> np.ndarray:
        """``W`` (n, n_rows) of mode ``modes[a]`` (one factorization, cached): see module doc."""
        i = int(self.modes[a])
        if i not in self._W:
            self.adjoints([a])
        return self._W[i]

    def adjoints(self, which: ArrayLike | None = None, scheduler: str | Client | None = None) -> None:
        """Compute (and cache) the adjoints of ``modes[which]`` (default all). In-process, by the
        route of ``adjoint_route`` (the one-Cholesky deflated CG where it pays); otherwise one
        factorization per mode, independent tasks run through :func:`skfem_update.parallel.map_tasks` (``scheduler``:
        None = in-process, or a dask scheduler / ``dask.distributed.Client`` / address).

        On a scheduler the task of a mode is its factorization and ``n_rows`` solves; K, M and the
        sensor rows go to each worker once per call (the shared objects), each task carries its
        mode's eigenvalue and cluster shapes ((n, m) floats) and returns ``W`` ((n, n_rows) floats).
        A worker makes the union pattern once per call and reuses its factorization's analysis for
        its next mode, as the in-process loop does."""
        which = range(self.modes.size) if which is None else which
        todo = [int(self.modes[a]) for a in which if int(self.modes[a]) not in self._W]
        if not todo:
            return
        items = [(i, float(self.lam[i]), self.Phi[:, self._cluster[i]]) for i in todo]
        shared = dict(K=self.K, M=self.M, rows=self.rows, solver=self.solver)
        if scheduler is None and (self.rows >= 0).any() and self._deflated_pays(todo):
            todo = self._deflated(todo)
            if not todo:
                return
            items = [(i, float(self.lam[i]), self.Phi[:, self._cluster[i]]) for i in todo]
        if scheduler is None:
            # in-process: one pencil, one factorization whose analysis serves every mode
            holder = {}
            pencil = _pencil(self.K, self.M, self.solver)
            try:
                results = [_nelson_adjoint(it, **shared, pencil=pencil, holder=holder) for it in items]
            finally:
                if holder.get("F") is not None:
                    holder["F"].free()
        else:
            from ..parallel import map_tasks
            results = map_tasks(_nelson_adjoint_task, items, scheduler=scheduler, shared=shared)
        for i, W in zip(todo, results, strict=True):
            self._W[i] = W
        self.n_factorizations += sum(1 for W in results if W is not None and (self.rows >= 0).any())

    def takes_deflated(self) -> bool:
        """Whether :meth:`adjoints` of every mode (in-process) takes the one-factorization route."""
        return bool((self.rows >= 0).any()) and self._deflated_pays([int(i) for i in self.modes])

    def _deflated_pays(self, todo: list[int]) -> bool:
        """Whether :meth:`adjoints` takes the one-factorization route for ``todo`` (see the class doc)."""
        from . import deflated

        n = self.K.shape[0]
        if self.adjoint_route != "auto":
            return self.adjoint_route == "deflated"
        if n < deflated.MIN_DOFS or len(todo) < 2 or resolve_solver(self.solver, n) != "pardiso":
            return False
        sigma = deflated.shift_below(self.K, self.M, self.lam)
        its = deflated.estimated_iterations(self.lam, todo, sigma, self.adjoint_rtol)
        if not np.isfinite(its):
            return False
        try:
            nnz, mflop = _factor_cost(self.K, self.M, sigma)
        except SingularMatrix:
            return False
        factored = self.factor is not None and self.factor[0] < float(np.min(self.lam))
        return deflated.pays(n, self.rows.size, len(todo), nnz, mflop, its, factored=factored)

    def _deflated(self, todo: list[int]) -> list[int]:
        """Adjoints of ``todo`` by :func:`~skfem_update.linalg.deflated.deflated_adjoints`; returns
        the modes left to the direct route."""
        from .deflated import BACKWARD_TOL, deflated_adjoints

        res = deflated_adjoints(self.K, self.M, self.lam, self.Phi, todo, self._cluster, self.rows,
                                rtol=self.adjoint_rtol, backward_tol=max(BACKWARD_TOL, 10.0 * self.adjoint_rtol),
                                solver=self.solver, factor=self.factor, keep=self.keep_factor)
        self._W.update(res.W)
        self.route = "deflated"
        if res.factor is not None:
            self.kept_factor = (res.sigma, res.factor, res.factor_seconds)
        self.n_factorizations += 1 if res.factorized else 0
        self.n_krylov_iterations += res.iterations
        self.n_krylov_fallbacks += len(res.failed)
        self.krylov_backward_error = max([self.krylov_backward_error, *res.backward_error.values()])
        return [i for i in todo if i in set(res.failed)]

    def shape_derivatives(self, dK: _Directions, dM: _Directions | None = None) -> np.ndarray:
        """Sensor values of ``dphi_i`` for each direction: (n_rows, len(modes), n_dir)."""
        dKs, dMs = _as_list(dK, 0), _as_list(dM, 0)
        n_dir = max(len(dKs), len(dMs))
        out = np.zeros((self.rows.size, self.modes.size, n_dir))
        valid = self.rows >= 0
        for a, i in enumerate(self.modes):
            W = self.adjoint(a)
            phi = self.Phi[:, i]
            C = self._cluster[int(i)]
            Pc = self.Phi[:, C]
            for d in range(n_dir):
                f = np.zeros_like(phi)
                c = np.zeros(C.size)
                if dKs and dKs[d] is not None:
                    f -= dKs[d] @ phi
                if dMs and dMs[d] is not None:
                    mphi = dMs[d] @ phi
                    f += self.lam[i] * mphi
                    c = -0.5 * (Pc.T @ mphi)
                out[:, a, d] = W.T @ f
                out[valid, a, d] += Pc[self.rows[valid]] @ c
        return out

    # ------------------------------------------------------------------ parameters
    def parameter_derivatives(self, model: Any, space: Any, mass: bool,
                              subset: Sequence[int] | None = None, shapes: bool = True,
                              chunk: int = 20000,
                              out: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """Derivatives with respect to the relative parameters ``x`` of a
        :class:`~skfem_update.parameters.ParameterSpace` (``p = p0 (1 + x)``), from the element
        sensitivities of ``model`` (the :class:`~skfem_update.model.parametric.ParametricModel` whose
        free-DOF K, M this linearization was built from; typed ``Any`` here because linear algebra
        sits below the model layer and does not import it).

        ``out``: an array of shape (len(modes) (1 + n_rows), n_x) to write into (with ``shapes``), so
        that a caller that stacks the derivatives into one Jacobian holds them once: ``dlam`` is then
        ``out[:len(modes)]`` and ``dphi[:, a]`` is ``out[len(modes) (1 + a):len(modes) + (a + 1) n_rows]``.

        Returns
        -------
        dlam : (len(modes), n_x)
        dphi : (n_rows, len(modes), n_x) or None when ``shapes`` is False
        """

        subset = np.arange(space.size) if subset is None else np.asarray(subset, dtype=np.int64)
        r = self.modes.size
        if out is not None and shapes:
            if out.shape != (r * (1 + self.rows.size), subset.size):
                raise ValueError(f"out must have shape {(r * (1 + self.rows.size), subset.size)}, got {out.shape}")
            out[...] = 0.0
            dlam = out[:r]
            dphi = out[r:].reshape(r, self.rows.size, subset.size).transpose(1, 0, 2)
        else:
            dlam = np.zeros((r, subset.size))
            dphi = np.zeros((self.rows.size, r, subset.size)) if shapes else None
        Pall = model.to_full(self.Phi)                                  # (nfull, k)
        P = Pall[:, self.modes]
        lm = self.lam[self.modes]
        if shapes:
            self.adjoints(scheduler=self.scheduler)
        # the adjoints stay in free-DOF numbering (gathered per element chunk, zero at fixed DOF):
        # full-DOF copies of all of them would be another len(modes) x n x n_rows floats
        Ws = (model.full2free, [self.adjoint(a) for a in range(r)]) if shapes else None
        valid = self.rows >= 0
        Prow = np.zeros((self.rows.size, self.Phi.shape[1]))
        Prow[valid] = self.Phi[self.rows[valid]]
        for nm, gi, off, els in space.blocks:
            pos = np.flatnonzero((subset >= off) & (subset < off + els.size))   # subset may be unsorted
            if pos.size == 0:
                continue
            ks = subset[pos]
            g = model.groups[gi]
            scale = space.p0[ks]
            enters = g.enters(nm)
            use_M = mass and "M" in enters
            if g.global_matrices:
                rows_full = g.support(nm)
                PK = g.products_sparse("K", nm, P)[1] if "K" in enters else np.zeros((rows_full.size, r))
                PM = g.products_sparse("M", nm, P)[1] if use_M else np.zeros((rows_full.size, r))
                self._accumulate(dlam, dphi, P[rows_full][None], PK[None], PM[None], lm, Ws,
                                 rows_full[None], pos, scale, Prow, use_M, Pall)
                continue
            loc = els[ks - off]
            for s0 in range(0, loc.size, chunk):
                loc_e, pos_e, sc_e = loc[s0:s0 + chunk], pos[s0:s0 + chunk], scale[s0:s0 + chunk]
                dofs = g.dofs[loc_e]                                    # (ne, nloc)
                Pl = P[dofs]                                            # (ne, nloc, r)
                # the element derivatives of this chunk only (an array of every element's is the
                # size of the element matrices themselves)
                PK = np.einsum("eab,ebr->ear", g.dlocal("K", nm, elements=loc_e), Pl) if "K" in enters \
                    else np.zeros_like(Pl)
                PM = np.einsum("eab,ebr->ear", g.dlocal("M", nm, elements=loc_e), Pl) if use_M \
                    else np.zeros_like(Pl)
                self._accumulate(dlam, dphi, Pl, PK, PM, lm, Ws, dofs, pos_e, sc_e, Prow, use_M, Pall)
        return dlam, dphi

    def _accumulate(self, dlam, dphi, Pl, PK, PM, lm, Ws, dofs, pos, scale, Prow, use_M, Pall):
        """Add one block of elements' columns (products PK = dK_e phi_e, PM = dM_e phi_e)."""
        F = PK - lm[None, None, :] * PM                                 # (ne, nloc, r)
        dlam[:, pos] += (np.einsum("ear,ear->re", Pl, F) * scale[None, :])
        if dphi is None:
            return
        dofs = np.asarray(dofs)
        f2f, W_free = Ws
        fdofs = f2f[dofs]
        fixed = fdofs < 0
        take = np.where(fixed, 0, fdofs)
        for a, i in enumerate(self.modes):
            Wl = W_free[a][take]
            Wl[fixed] = 0.0
            col = -np.einsum("eas,ea->se", Wl, F[:, :, a])
            if use_M:
                # normalization: -Phi_c[rows] (Phi_c^T dM_e phi_i) / 2 over the mode's cluster
                C = self._cluster[int(i)]
                mj = np.einsum("eaj,ea->je", Pall[:, C][dofs], PM[:, :, a])    # (m, ne)
                col -= 0.5 * (Prow[:, C] @ mj)
            dphi[:, a, pos] += col * scale[None, :]
