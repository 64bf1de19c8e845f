"""Parametric finite element models: K(p), M(p) as sums of element contributions.

A :class:`ParametricModel` is a list of element *groups*. Each group holds per-element
parameters (name -> one value per element) and knows how to produce its element
matrices and their exact derivatives with respect to every parameter. The model adds
the groups up, removes fixed DOF and solves the eigenproblem. Groups are immutable;
methods return new objects, so a model can gain contributions later (a spring at a
released support, a lumped mass) without touching the original.

The model scatters the groups' element matrices into K and M on one sparsity pattern
(:mod:`skfem_update.linalg.pattern`): computed once, shared by K, M, :meth:`ParametricModel.impedance`
and by the models :meth:`ParametricModel.with_parameters` makes.

Group kinds
-----------
:class:`TermGroup`
    element matrices ``K_e = sum_t c_t(p_e) G_t[e]``: fixed base matrices times scalar
    coefficient functions with analytic derivatives (skeletal members, springs, masses).
:class:`FormGroup`
    element matrices from scikit-fem ``BilinearForm.elemental`` with per-element parameter
    fields, any scikit-fem element: which parameters enter which matrix and linearity found on a
    few elements, each form evaluated once on the whole mesh and held in one array; derivatives
    X_e / p_e for linear parameters, by complex step (exact to round-off) for the others.
:class:`MatrixGroup`
    one global sparse matrix per parameter, ``K = sum_j f_j K_j`` (matrices from other codes).
"""
from __future__ import annotations

import copy
from collections.abc import Callable, Hashable, Mapping, Sequence
from typing import Any
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from skfem import BilinearForm, CellBasis
    from ..linalg.eigen import EigenState

__all__ = [
    "DOF_NAMES",
    "ElementGroup",
    "FormGroup",
    "MatrixGroup",
    "ModesNotConverged",
    "ParametricModel",
    "Term",
    "TermGroup",
]

DOF_NAMES = ("ux", "uy", "uz", "rx", "ry", "rz")


class ModesNotConverged(RuntimeError):
    """The eigensolver did not converge; ``partial`` holds what it had."""

    def __init__(self, msg: str, partial: tuple[np.ndarray, np.ndarray] | None = None):
        super().__init__(msg)
        self.partial = partial


def _check_values(name: str, values, n: int, allow_zero: bool = True) -> np.ndarray:
    v = np.asarray(values, dtype=float)
    if v.ndim == 0:
        v = np.full(n, float(v))
    if v.shape != (n,):
        raise ValueError(f"parameter {name!r} needs a scalar or {n} values (one per element), got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"parameter {name!r} has NaN or inf at elements {np.flatnonzero(~np.isfinite(v)).tolist()}")
    if np.any(v < 0) or (not allow_zero and np.any(v == 0)):
        bad = np.flatnonzero(v < 0) if np.any(v < 0) else np.flatnonzero(v == 0)
        raise ValueError(f"parameter {name!r} must be {'>= 0' if allow_zero else '> 0'}; "
                         f"elements {bad.tolist()[:10]} have {v[bad][:10].tolist()}")
    return v


def normalized_modes(lam, V, M):
    """(frequencies_hz, shapes) from eigenpairs: sorted ascending, mass-normalized, the largest entry
    of each shape positive, round-off eigenvalues (|lam| < 1e-9 max) set to 0."""
    order = np.argsort(lam)
    lam, V = lam[order], V[:, order]
    V = V / np.sqrt(np.abs(np.einsum("ij,ij->j", V, M @ V)))
    big = np.argmax(np.abs(V), axis=0)
    V = V * np.sign(V[big, np.arange(V.shape[1])])
    tiny = np.abs(lam) < 1e-9 * max(1.0, float(np.max(np.abs(lam))))
    lam = np.where(tiny, 0.0, lam)
    return np.sqrt(np.clip(lam, 0.0, None)) / (2 * np.pi), V


def _pencil_factor(A, shift: float):
    """Kept factorization of the pencil ``A = K - shift M`` for shift-invert.

    MKL PARDISO when pypardiso imports and n >= ``linalg.factor.AUTO_PARDISO_MIN_DOFS``: a Cholesky
    (mtype 2, no iterative refinement) when ``shift < 0`` (K - shift M is then positive definite for
    any positive semi-definite K whose rigid motions carry mass), the symmetric indefinite
    factorization otherwise or when the Cholesky meets a non-positive pivot; else SciPy's SuperLU
    (COLAMD), which is what ``eigsh(sigma=...)`` uses by itself."""
    from ..linalg.factor import Factorization, SingularMatrix, resolve_solver

    A = A.tocsc()
    route = resolve_solver("auto", A.shape[0])
    if route == "pardiso" and shift < 0:
        try:
            return Factorization(A, "pardiso", spd=True, refine=0)
        except SingularMatrix:
            pass
    try:
        return Factorization(A, route)
    except SingularMatrix as e:
        raise RuntimeError(f"K - sigma M is singular at sigma = {shift:g} ({e}); choose another sigma") from e


def _shift_invert_factor(K, M, shift: float):
    """:func:`_pencil_factor` of ``K - shift M`` formed on the shared pattern."""
    from ..linalg.pattern import combine

    return _pencil_factor(combine(K, M, 1.0, -shift), shift)


def _fixed_start(n: int) -> np.ndarray:
    """ARPACK's starting vector when the caller gives none: the same pseudo-random vector for the
    same size in every call and process (generic: no eigenvector is orthogonal to it by symmetry)."""
    return np.random.default_rng(20261224).standard_normal(n)


def _arpack(K, M, k: int, shift: float, F, v0=None):
    """ARPACK (``eigsh`` mode 3) on the factorization ``F`` of ``K - shift M``, with one BLAS thread.

    Measured on 2 shared cores (benchmarks/README.md, plate 20,400 DOF, 12 modes, 49 solves):
    ARPACK's dense vector work on OpenBLAS's default threads took 5.2 s, 1.2 s with one thread
    (the threads spin for tiny kernels); PARDISO's Cholesky solves (0.11 s factorization instead
    of SuperLU's 0.35 s) bring it to 0.8 s. The factorization keeps MKL's threads; the solves run
    on one (:func:`~skfem_update.linalg.threads.single_thread_mkl`). ARPACK's tolerance is
    ``linalg.eigen.ARPACK_TOL`` (relative, on the shift-inverted Ritz values)."""
    from ..linalg.eigen import ARPACK_TOL                        # read per call (settable)
    from ..linalg.threads import single_thread_blas, single_thread_mkl

    try:
        op = spla.LinearOperator(K.shape, matvec=F.solve, dtype=float)
        with single_thread_blas(), single_thread_mkl():
            return spla.eigsh(K, k=k, M=M, sigma=shift, which="LM", OPinv=op, v0=v0, tol=ARPACK_TOL)
    except spla.ArpackNoConvergence as e:
        raise ModesNotConverged(f"eigsh did not converge for {k} modes",
                                partial=(e.eigenvalues, e.eigenvectors)) from e


def _shift_invert_eigsh(K, M, k: int, shift: float, v0=None, state=None, start=None, keep: bool = True):
    """The ``k`` eigenpairs of (K, M) nearest ``shift`` by shift-invert.

    Without ``state``: ARPACK on a factorization of ``K - shift M`` made and freed here. With an
    :class:`~skfem_update.linalg.eigen.EigenState` (the lowest modes of a model of an updating
    family): :func:`skfem_update.linalg.eigen.lowest_modes`, which reuses the state's kept
    factorization and last modes (block Davidson) and falls back to ARPACK (``v0``) on a
    factorization renewed at this point; ``keep=False``: ARPACK on the state's analysis renewed
    here, the factor freed after (the state keeps only the analysis)."""
    if state is None:
        F = _shift_invert_factor(K, M, shift)
        try:
            return _arpack(K, M, k, shift, F, v0)
        finally:
            F.free()
    from ..linalg.eigen import lowest_modes
    from ..linalg.pattern import combine

    from ..linalg.eigen import BLOCK_MIN_DOFS, block_first      # read per call (settable)

    return lowest_modes(K, M, k, shift, state, pencil=lambda: combine(K, M, 1.0, -shift),
                        new_factor=lambda A: _pencil_factor(A, shift),
                        arpack=lambda F, kk: _arpack(K, M, kk, shift, F, v0), start=start,
                        block=keep and (block_first() or K.shape[0] >= BLOCK_MIN_DOFS), keep=keep)


def _check_symmetric(X, what: str, rtol: float = 1e-10):
    """Stiffness and mass matrices of undamped structures are symmetric."""
    X = sp.csr_matrix(X)
    d = abs(X - X.T).max() if X.nnz else 0.0
    scale = abs(X).max() if X.nnz else 0.0
    if d > rtol * max(scale, 1e-300):
        raise ValueError(f"{what} is not symmetric (max |X - X^T| = {d:.3g}, {d / scale:.2g} of max |X|)")


def _check_mass(X, what: str):
    """A mass matrix has no negative diagonal entry (a negative mass)."""
    dg = sp.csr_matrix(X).diagonal()
    if np.any(dg < 0):
        bad = np.flatnonzero(dg < 0)
        raise ValueError(f"{what} has negative diagonal entries (negative mass) at DOF {bad[:10].tolist()}")


def _cell_type(mesh) -> str:
    """VTK-style cell name of a scikit-fem mesh ("triangle", "quad", "tetra", "hexahedron", "line")."""
    kind = type(mesh).__name__.lower()
    for key, name in (("tri", "triangle"), ("quad", "quad"), ("tet", "tetra"), ("hex", "hexahedron"),
                      ("wedge", "wedge")):
        if key in kind:
            return name
    return "line"


# --------------------------------------------------------------------------- groups
class ElementGroup:
    """Common interface of a set of elements that share parameter names.

    Subclasses provide ``local("K"|"M", params)`` and ``dlocal(which, name, params)``
    returning arrays ``(ne, nloc, nloc)``, or override the product methods.
    Attributes: ``name``, ``dofs`` (ne, nloc) full-DOF indices, ``params`` and
    ``mass_params`` (dicts name -> (ne,) values used for K and for M).
    """

    #: whether the group's "elements" are global matrices scaled by factors (:class:`MatrixGroup`):
    #: the lower layers (``linalg``) ask this instead of importing the class
    global_matrices = False


    name: str
    dofs: np.ndarray
    params: Mapping[str, np.ndarray]
    mass_params: Mapping[str, np.ndarray]

    @property
    def nelements(self) -> int:
        return int(self.dofs.shape[0])

    @property
    def parameter_names(self) -> tuple:
        return tuple(self.params)

    def enters(self, name: str) -> frozenset:
        """Which of "K" and "M" depend on parameter ``name``."""
        raise NotImplementedError

    def _vals(self, which):
        return self.params if which == "K" else self.mass_params

    def local(self, which: str) -> np.ndarray:
        raise NotImplementedError

    def dlocal(self, which: str, name: str, elements: np.ndarray | None = None) -> np.ndarray:
        """dX_e/dp (element, test, trial) of every element, or of ``elements`` only (an index array:
        the caller's working set, so that no array of every element's derivative is made)."""
        raise NotImplementedError

    # generic implementations on top of local/dlocal -------------------------------
    #: K and M entries come in the same order (element matrices): one slot map serves both.
    shares_index = True

    def coo_index(self, which: str = "K") -> tuple:
        """(rows, cols) full-DOF indices of the entries of :meth:`coo_data`, as broadcastable
        arrays (here (ne, nloc, 1) and (ne, 1, nloc): entry (e, a, b) is X_e[a, b])."""
        return self.dofs[:, :, None], self.dofs[:, None, :]

    def coo_data(self, which: str) -> np.ndarray:
        """The entries of the group's K or M contribution, 1-D, in :meth:`coo_index`'s order."""
        return np.ascontiguousarray(self.local(which)).reshape(-1)

    def coo(self, which: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rows, cols, data) of the group's contribution to the full K or M."""
        r, c = np.broadcast_arrays(*self.coo_index(which))
        return r.reshape(-1), c.reshape(-1), self.coo_data(which)

    def products(self, which: str, name: str, V: np.ndarray) -> np.ndarray:
        """dX_e/dp @ V[dofs_e] for every element: (ne, nloc, r); zero array if p does not enter X."""
        Vl = V[self.dofs]                                  # (ne, nloc, r)
        if which not in self.enters(name):
            return np.zeros_like(Vl)
        return np.matmul(self.dlocal(which, name), Vl)

    def element_energies(self, which: str, V: np.ndarray) -> np.ndarray:
        """v_e^T X_e v_e per element and column: (ne, r)."""
        Vl = V[self.dofs]
        return np.einsum("ear,ear->er", Vl, np.matmul(self.local(which), Vl))

    def with_values(self, values: Mapping[str, np.ndarray], stiffness_only: bool = False) -> ElementGroup:
        """A new group with some parameter values replaced (M keeps old ones if stiffness_only)."""
        p = dict(self.params)
        m = dict(self.mass_params)
        for k, v in values.items():
            if k not in p:
                raise ValueError(f"group {self.name!r} has no parameter {k!r} (has {list(p)})")
            v = _check_values(k, v, self.nelements)
            p[k] = v
            if not stiffness_only:
                m[k] = v
        return replace(self, params=p, mass_params=m)


@dataclass(frozen=True)
class Term:
    """One term c(p) * G of an element matrix.

    coef: callable(params dict) -> (ne,) ; dcoef: {name: callable(params) -> (ne,)} exact
    derivatives; base: (ne, nloc, nloc).
    """

    coef: Callable
    dcoef: Mapping[str, Callable]
    base: np.ndarray


@dataclass(frozen=True, eq=False)
class TermGroup(ElementGroup):
    """Elements whose matrices are sums of coefficient x fixed base matrix (see :class:`Term`)."""

    name: str
    dofs: np.ndarray
    params: Mapping[str, np.ndarray]
    K_terms: tuple = ()
    M_terms: tuple = ()
    mass_params: Mapping[str, np.ndarray] = None

    def __post_init__(self):
        dofs = np.asarray(self.dofs, dtype=np.int64)
        if dofs.ndim != 2:
            raise ValueError(f"group {self.name!r}: dofs must be (ne, nloc), got {dofs.shape}")
        object.__setattr__(self, "dofs", dofs)
        ne = dofs.shape[0]
        p = {k: _check_values(k, v, ne) for k, v in self.params.items()}
        object.__setattr__(self, "params", p)
        mp = p if self.mass_params is None else {k: _check_values(k, v, ne) for k, v in self.mass_params.items()}
        object.__setattr__(self, "mass_params", dict(mp))
        for t in tuple(self.K_terms) + tuple(self.M_terms):
            if t.base.shape != (ne, dofs.shape[1], dofs.shape[1]):
                raise ValueError(f"group {self.name!r}: term base has shape {t.base.shape}, "
                                 f"expected {(ne, dofs.shape[1], dofs.shape[1])}")
            unknown = set(t.dcoef) - set(p)
            if unknown:
                raise ValueError(f"group {self.name!r}: derivative given for unknown parameters {unknown}")

    def _terms(self, which):
        return self.K_terms if which == "K" else self.M_terms

    def enters(self, name: str) -> frozenset:
        return frozenset(w for w in ("K", "M") if any(name in t.dcoef for t in self._terms(w)))

    def local(self, which: str) -> np.ndarray:
        vals = self._vals(which)
        ne, nloc = self.dofs.shape
        out = np.zeros((ne, nloc, nloc))
        for t in self._terms(which):
            out += np.asarray(t.coef(vals))[:, None, None] * t.base
        return out

    def dlocal(self, which: str, name: str, elements: np.ndarray | None = None) -> np.ndarray:
        vals = self._vals(which)
        ne, nloc = self.dofs.shape
        idx = slice(None) if elements is None else np.asarray(elements, dtype=np.int64)
        out = np.zeros((ne if elements is None else idx.size, nloc, nloc))
        for t in self._terms(which):
            if name in t.dcoef:
                out += np.asarray(t.dcoef[name](vals))[idx][:, None, None] * t.base[idx]
        return out


#: Elements the forms are probed on (which parameters enter which matrix, linearity).
PROBE_ELEMENTS = 16
#: Scale factor of the probe (an exact binary fraction): p enters X if X(s p) != X(p), and X is linear
#: (homogeneous of degree one) in p if X(s p) = s X(p) to 1e-12 at every probe element.
_PROBE_SCALE = 1.03125
#: Elements per evaluation on a sub-basis (complex step of a nonlinear derivative, re-evaluation
#: without the full basis): bounds the temporaries.
EVALUATION_CHUNK = 100_000
_H = 1e-30


def _probe_elements(ne: int) -> np.ndarray:
    """A handful of elements spread over the mesh: evenly spaced and seeded random ones."""
    if ne <= PROBE_ELEMENTS:
        return np.arange(ne)
    half = PROBE_ELEMENTS // 2
    spread = np.linspace(0, ne - 1, half).astype(np.int64)
    rand = np.random.default_rng(0).choice(ne, half, replace=False)
    return np.unique(np.concatenate([spread, rand]))


def _probe_values(v: np.ndarray, S: np.ndarray) -> np.ndarray:
    """The values at the probe elements, zeros replaced by a small value (a zero hides the dependence)."""
    x = np.array(v[S], dtype=float)
    nz = np.abs(v[v != 0])
    x[x == 0] = 1e-3 * (float(np.mean(nz)) if nz.size else 1.0)
    return x


@dataclass(frozen=True, eq=False)
class FormGroup(ElementGroup):
    """Elements of a scikit-fem basis; matrices from ``BilinearForm.elemental``.

    Parameters enter the forms as piecewise-constant fields ``w.<name>``. On construction the forms
    are probed on a few elements (:data:`PROBE_ELEMENTS`): which parameters enter K and M
    (``k_names``, ``m_names``) and in which of them the element matrices are linear (homogeneous
    of degree one, ``linear``: X_e = p_e dX_e/dp_e, as E, rho or a thickness). The forms are
    evaluated on the whole mesh once, when K or M is first needed, and held in one real array per
    matrix in scikit-fem's own layout (trial, test, element), so nothing is copied; :meth:`local`
    is a (element, test, trial) view of it. Derivatives: X_e / p_e for a linear parameter (the form
    at p_e = 1 where p_e = 0), by complex step on the whole mesh, in chunks, only when asked for
    otherwise (exact to round-off for any analytic dependence, e.g. Poisson's ratio). The probe
    assumes that each form is the same expression on every element (a form that switches a
    parameter on by position would not be seen on the probe elements).
    """

    name: str
    basis: object
    stiffness: object
    mass: object
    params: Mapping[str, np.ndarray]
    mass_params: Mapping[str, np.ndarray] = None
    dofs: np.ndarray = None
    k_names: frozenset = None
    m_names: frozenset = None
    linear: frozenset = None          # ("K"|"M", name) pairs in which the matrix is linear in the parameter
    _cache: dict = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "_cache", {})
        ne = int(self.basis.nelems)
        p = {k: _check_values(k, v, ne) for k, v in self.params.items()}
        object.__setattr__(self, "params", p)
        extra = sorted(set(self.mass_params or {}) - set(p))
        if extra:
            raise ValueError(f"group {self.name!r}: mass_parameters {extra} are not parameters ({sorted(p)})")
        mp = dict(p, **{k: _check_values(k, v, ne) for k, v in (self.mass_params or {}).items()})
        object.__setattr__(self, "mass_params", mp)
        if self.dofs is None:
            object.__setattr__(self, "dofs", np.ascontiguousarray(self.basis.element_dofs.T, dtype=np.int64))
        if self.k_names is None or self.m_names is None or self.linear is None:
            kn, mn, lin = self._probe()
            for attr, val in (("k_names", kn), ("m_names", mn), ("linear", lin)):
                if getattr(self, attr) is None:
                    object.__setattr__(self, attr, val)

    @property
    def nloc(self) -> int:
        return int(self.dofs.shape[1])

    def _form(self, which):
        return self.stiffness if which == "K" else self.mass

    # ----------------------------------------------------------- evaluation
    def _evaluate(self, which, vals, elements=None, complex_name=None, h=0.0) -> np.ndarray:
        """The form on ``elements`` (None: all) with parameter values ``vals`` given on those
        elements: (nloc, nloc, n) in scikit-fem's (trial, test, element) layout."""
        from .bases import BasisSpec, element_fields, sub_basis

        form = self._form(which)
        n = self.nelements if elements is None else len(elements)
        if form is None:
            return np.zeros((self.nloc, self.nloc, n))
        if elements is None and isinstance(self.basis, BasisSpec):
            out = None
            for s in range(0, n, EVALUATION_CHUNK):
                idx = np.arange(s, min(s + EVALUATION_CHUNK, n))
                X = self._evaluate(which, {k: v[idx] for k, v in vals.items()}, idx, complex_name, h)
                out = np.empty(X.shape[:2] + (n,), dtype=X.dtype) if out is None else out
                out[:, :, idx] = X
            return out
        b = self.basis if elements is None else sub_basis(self.basis, elements)
        if complex_name is not None:
            form = copy.copy(form)
            form.dtype = np.complex128
        coo = form.elemental(b, **element_fields(vals, b.W.size, complex_name, h))
        return coo.data.reshape(self.nloc, self.nloc, n)

    def _probe(self):
        """(k_names, m_names, linear) from the forms on :func:`_probe_elements`: one evaluation per
        form, on the probe elements repeated once per parameter (block 0 at the probe values,
        block 1 + i with parameter i scaled by :data:`_PROBE_SCALE`)."""
        S = _probe_elements(self.nelements)
        names = list(self.params)
        nb = len(names) + 1
        found = {"K": set(), "M": set()}
        lin = set()
        for which in ("K", "M"):
            if self._form(which) is None:
                continue
            base = {k: _probe_values(v, S) for k, v in self._vals(which).items()}
            stacked = {k: np.concatenate([base[k] * (_PROBE_SCALE if b == i + 1 else 1.0) for b in range(nb)])
                       for i, k in enumerate(names)}
            X = self._evaluate(which, stacked, np.tile(S, nb)).reshape(self.nloc, self.nloc, nb, S.size)
            X0 = X[:, :, 0]
            _check_finite(X0, f"the {'stiffness' if which == 'K' else 'mass'} form", S)
            tol = 1e-12 * np.max(np.abs(X0), axis=(0, 1)) + 1e-300
            for i, k in enumerate(names):
                Xs = X[:, :, i + 1]
                if np.array_equal(Xs, X0):
                    continue
                found[which].add(k)
                with np.errstate(invalid="ignore", over="ignore"):
                    if np.all(np.abs(Xs - _PROBE_SCALE * X0) <= tol):
                        lin.add((which, k))
        return frozenset(found["K"]), frozenset(found["M"]), frozenset(lin)

    def _native(self, which) -> np.ndarray:
        """The element matrices of K or M, (trial, test, element), evaluated once."""
        X = self._cache.get(which)
        if isinstance(X, _Scaled):              # asked for as an array: kept from now on
            X = self._cache[which] = X.full()
        if X is None:
            X = self._evaluate(which, self._vals(which))
            _check_finite(X, f"the {'stiffness' if which == 'K' else 'mass'} form")
            self._cache[which] = X
        return X

    def _dnative(self, which, name) -> np.ndarray:
        """dX_e/dp (trial, test, element) for a parameter that enters X."""
        vals = self._vals(which)
        v = vals[name]
        if (which, name) in self.linear:
            zero = v == 0
            D = self._native(which) / np.where(zero, 1.0, v)
            if zero.any():
                idx = np.flatnonzero(zero)
                at = {k: a[idx] for k, a in vals.items()}
                at[name] = np.ones(idx.size)
                D[:, :, idx] = self._evaluate(which, at, idx)
            return D
        ne = self.nelements
        if ne <= EVALUATION_CHUNK:
            return self._evaluate(which, vals, None, complex_name=name, h=_H).imag / _H
        out = np.empty((self.nloc, self.nloc, ne))
        for s in range(0, ne, EVALUATION_CHUNK):
            idx = np.arange(s, min(s + EVALUATION_CHUNK, ne))
            at = {k: a[idx] for k, a in vals.items()}
            out[:, :, idx] = self._evaluate(which, at, idx, complex_name=name, h=_H).imag / _H
        return out

    def _eval(self, which, vals, complex_name=None, h=0.0):
        """The form on every element at ``vals``: (ne, test, trial) (complex with ``complex_name``)."""
        return self._evaluate(which, vals, None, complex_name, h).transpose(2, 1, 0)

    # ------------------------------------------------------------ interface
    def enters(self, name: str) -> frozenset:
        return frozenset(w for w, s in (("K", self.k_names), ("M", self.m_names)) if name in s)

    def local(self, which: str) -> np.ndarray:
        return self._native(which).transpose(2, 1, 0)

    def dlocal(self, which: str, name: str, elements: np.ndarray | None = None) -> np.ndarray:
        if elements is not None:
            return self._dlocal_at(which, name, np.asarray(elements, dtype=np.int64))
        if which not in self.enters(name):
            return np.zeros((self.nelements, self.nloc, self.nloc))
        return self._dnative(which, name).transpose(2, 1, 0)

    def _dlocal_at(self, which, name, idx) -> np.ndarray:
        """dX_e/dp (element, test, trial) of the elements ``idx``, each element's matrix contiguous
        (the layout of ``dlocal(which, name)[idx]``, with the same values)."""
        if which not in self.enters(name):
            return np.zeros((idx.size, self.nloc, self.nloc))
        vals = self._vals(which)
        v = vals[name][idx]
        if (which, name) in self.linear:
            X = self._cache.get(which)
            if isinstance(X, _Scaled):          # this chunk of the scaled matrices only, nothing kept
                D = X.base.transpose(2, 1, 0)[idx]
                D *= X.factor[idx][:, None, None]
            else:
                D = self._native(which).transpose(2, 1, 0)[idx]
            zero = v == 0
            D /= np.where(zero, 1.0, v)[:, None, None]
            if zero.any():
                z = idx[zero]
                at = {k: a[z] for k, a in vals.items()}
                at[name] = np.ones(z.size)
                D[zero] = self._evaluate(which, at, z).transpose(2, 1, 0)
            return D
        D = np.empty((self.nloc, self.nloc, idx.size))
        for s in range(0, idx.size, EVALUATION_CHUNK):
            part = idx[s:s + EVALUATION_CHUNK]
            D[:, :, s:s + part.size] = self._evaluate(which, {k: a[part] for k, a in vals.items()}, part,
                                                      complex_name=name, h=_H).imag / _H
        return D.transpose(2, 1, 0)[np.arange(idx.size)]

    def coo_index(self, which: str = "K") -> tuple[np.ndarray, np.ndarray]:
        d = self.dofs.T                                   # (nloc, ne); entry (j, i, e): row d[i, e], col d[j, e]
        return d[None, :, :], d[:, None, :]

    def coo_data(self, which: str) -> np.ndarray:
        X = self._cache.get(which)
        if isinstance(X, _Scaled):              # assembled once from a temporary: not kept
            return X.full().reshape(-1)
        return self._native(which).reshape(-1)

    def products(self, which: str, name: str, V: np.ndarray) -> np.ndarray:
        Vl = V[self.dofs]
        if which not in self.enters(name):
            return np.zeros_like(Vl)
        v = self._vals(which)[name]
        if (which, name) in self.linear and np.all(v != 0):
            out = np.matmul(self.local(which), Vl)
            out /= v.reshape((-1,) + (1,) * (out.ndim - 1))
            return out
        return np.matmul(self.dlocal(which, name), Vl)

    # ------------------------------------------------------------ new values
    def with_values(self, values: Mapping[str, np.ndarray], stiffness_only: bool = False) -> FormGroup:
        """As :meth:`ElementGroup.with_values`; element matrices already evaluated are carried over
        where that is exact: unchanged if no parameter they depend on changed (M after an update of
        E), rescaled element by element for parameters they are linear in (K after E -> E'), and
        re-evaluated only on the elements whose nonlinear parameters changed. An update loop then
        evaluates the forms once instead of once per trial model."""
        new = super().with_values(values, stiffness_only)
        for which in ("K", "M"):
            if which in self._cache:
                X = self._cache[which]
                lazy = not isinstance(X, _Scaled)
                X = self._carried(which, X if lazy else X.full(), new, lazy)
                if X is not None:
                    new._cache[which] = X
        return new

    def _carried(self, which, X, new, lazy=False):
        """``X`` carried to the group ``new``: ``X`` itself, a rescaled or partly re-evaluated copy,
        or None (re-evaluate all). ``lazy``: a pure rescaling of ``X`` is returned as :class:`_Scaled`
        (the trial models of an update share their parent's array instead of one copy each)."""
        names = self.k_names if which == "K" else self.m_names
        old_v, new_v = self._vals(which), new._vals(which)
        factor, redo, scaled = np.ones(self.nelements), np.zeros(self.nelements, dtype=bool), False
        for k in names:
            if old_v[k] is new_v[k] or np.array_equal(old_v[k], new_v[k]):
                continue
            changed = old_v[k] != new_v[k]
            if (which, k) in self.linear:
                ok = changed & (old_v[k] != 0)
                factor[ok] *= new_v[k][ok] / old_v[k][ok]
                redo |= changed & (old_v[k] == 0)
                scaled = True
            else:
                redo |= changed
        if not scaled and not redo.any():
            return X
        if redo.mean() > 0.5:
            return None
        if lazy and scaled and not redo.any():
            return _Scaled(X, factor)
        out = X * factor if scaled else X.copy()
        if redo.any():
            idx = np.flatnonzero(redo)
            out[:, :, idx] = new._evaluate(which, {k: a[idx] for k, a in new_v.items()}, idx)
            _check_finite(out[:, :, idx], f"the {'stiffness' if which == 'K' else 'mass'} form", idx)
        return out


class _Scaled:
    """Element matrices ``base * factor`` (trial, test, element; one factor per element) of a group
    whose linear parameters were rescaled from another group's (``FormGroup.with_values``): held as the
    other group's array and the factors, made on request. Assembly and the Jacobian's chunks use it
    without keeping the product; any other request makes the array and the group keeps it."""

    def __init__(self, base: np.ndarray, factor: np.ndarray):
        self.base, self.factor = base, factor

    @property
    def dtype(self) -> np.dtype:
        return self.base.dtype

    def full(self) -> np.ndarray:
        return self.base * self.factor


def _check_finite(X: np.ndarray, what: str, elements: np.ndarray | None = None):
    """Element matrices (trial, test, element) are finite, or the elements are named."""
    if np.isfinite(X).all():
        return
    bad = np.flatnonzero(~np.isfinite(X).all(axis=(0, 1)))
    if elements is not None:
        bad = np.asarray(elements)[bad]
    raise ValueError(f"{what} gives NaN or inf element matrices in {bad.size} elements {bad[:10].tolist()} "
                     "(degenerate geometry, or parameter values outside the form's domain)")


@dataclass(frozen=True, eq=False)
class MatrixGroup(ElementGroup):
    """Global matrices scaled by factors: ``X = sum_j f_j X_j`` (one 'element' per matrix).

    ``params`` maps each factor's name to a 1-element array (initially 1). ``K_parts`` and
    ``M_parts`` map a parameter name to its sparse full-size matrix (a name may appear in both).
    """

    global_matrices = True


    name: str
    params: Mapping[str, np.ndarray]
    K_parts: Mapping[str, sp.spmatrix]
    M_parts: Mapping[str, sp.spmatrix]
    mass_params: Mapping[str, np.ndarray] = None
    dofs: np.ndarray = None
    K_const: sp.spmatrix | None = None
    M_const: sp.spmatrix | None = None

    def __post_init__(self):
        p = {k: _check_values(k, v, 1) for k, v in self.params.items()}
        object.__setattr__(self, "params", p)
        mp = p if self.mass_params is None else {k: _check_values(k, v, 1) for k, v in self.mass_params.items()}
        object.__setattr__(self, "mass_params", dict(mp))
        object.__setattr__(self, "dofs", np.zeros((1, 0), dtype=np.int64))

    @property
    def nelements(self) -> int:
        return 1

    def enters(self, name: str) -> frozenset:
        return frozenset(w for w, parts in (("K", self.K_parts), ("M", self.M_parts)) if name in parts)

    def support(self, name: str) -> np.ndarray:
        """Full-DOF indices touched by parameter ``name``."""
        rows = []
        for parts in (self.K_parts, self.M_parts):
            if name in parts:
                rows.append(np.unique(sp.coo_matrix(parts[name]).row))
        return np.unique(np.concatenate(rows)) if rows else np.zeros(0, dtype=np.int64)

    #: K and M are sums of different global matrices: one slot map each.
    shares_index = False

    def _items(self, which):
        parts = self.K_parts if which == "K" else self.M_parts
        vals = self._vals(which)
        const = self.K_const if which == "K" else self.M_const
        return [(vals[k][0], sp.coo_matrix(X)) for k, X in parts.items()] + ([] if const is None else
                                                                             [(1.0, sp.coo_matrix(const))])

    def coo_index(self, which: str = "K") -> tuple[np.ndarray, np.ndarray]:
        items = self._items(which)
        if not items:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        return (np.concatenate([X.row for _, X in items]).astype(np.int64),
                np.concatenate([X.col for _, X in items]).astype(np.int64))

    def coo_data(self, which: str) -> np.ndarray:
        items = self._items(which)
        return np.concatenate([f * X.data for f, X in items]) if items else np.zeros(0)

    def products_sparse(self, which: str, name: str, V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rows, values (len(rows), r)) of dX/df @ V for parameter ``name``."""
        parts = self.K_parts if which == "K" else self.M_parts
        rows = self.support(name)
        if name not in parts:
            return rows, np.zeros((rows.size, V.shape[1]))
        return rows, np.asarray(parts[name] @ V)[rows]

    def element_energies(self, which: str, V: np.ndarray) -> np.ndarray:
        raise NotImplementedError("use ParametricModel.element_energies")


# --------------------------------------------------------------------------- model
@dataclass(frozen=True, eq=False)
class ParametricModel:
    """K(p) and M(p) assembled from element groups, with fixed DOF removed.

    Use the constructors (:func:`skfem_update.truss2d`, :func:`frame2d`, :func:`frame3d`,
    :meth:`from_forms`, :meth:`from_matrices`) rather than building one by hand.

    Attributes
    ----------
    groups : tuple of ElementGroup
    ndofs_full : int
        Number of DOF before fixed ones are removed.
    fixed : ndarray of bool, (ndofs_full,)
    dof_table : ndarray of int, (nnodes, len(dof_names))
        Full DOF index of (node, dof name); -1 where a node has no such DOF.
    dof_names : tuple of str
    points : ndarray (nnodes, dim) or None
        Node coordinates (for reports and for matching test geometry).
    cells : ndarray (ne, nvert) or None, cell_type : str
        Drawing connectivity of the main element group ("line", "triangle", ...).
    """

    groups: tuple
    ndofs_full: int
    fixed: np.ndarray
    dof_table: np.ndarray
    dof_names: tuple
    points: np.ndarray | None = None
    cells: np.ndarray | None = None
    cell_type: str = "line"
    meta: Mapping = field(default_factory=dict)
    _cache: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        fixed = np.zeros(self.ndofs_full, dtype=bool) if self.fixed is None else np.asarray(self.fixed, dtype=bool)
        if fixed.shape != (self.ndofs_full,):
            raise ValueError(f"fixed mask has shape {fixed.shape}, expected ({self.ndofs_full},)")
        object.__setattr__(self, "fixed", fixed)
        object.__setattr__(self, "groups", tuple(self.groups))
        names = [k for g in self.groups for k in g.params]
        dup = {k for k in names if names.count(k) > 1}
        if dup:
            raise ValueError(f"parameter names must be unique across groups; repeated: {sorted(dup)}")
        if not self.groups:
            raise ValueError("a model needs at least one element group")
        free = np.flatnonzero(~fixed)
        object.__setattr__(self, "_cache", {})
        self._cache["free"] = free
        full2free = -np.ones(self.ndofs_full, dtype=np.int64)
        full2free[free] = np.arange(free.size)
        self._cache["full2free"] = full2free

    # ----------------------------------------------------------------- DOF
    @property
    def free(self) -> np.ndarray:
        """Full-DOF indices of the free DOF (the rows of K())."""
        return self._cache["free"]

    @property
    def full2free(self) -> np.ndarray:
        return self._cache["full2free"]

    @property
    def ndofs(self) -> int:
        """Number of free DOF (size of K())."""
        return int(self.free.size)

    @property
    def n_finite_modes(self) -> int:
        """Number of finite-frequency modes: the free DOF that carry mass (a nonzero row of M).

        A DOF without mass (the rotations of a frame with translational masses only, the slave
        DOF of matrices from another code) adds no mode: ask :meth:`modes` for at most this many.
        """
        return self.cached("n_finite_modes", lambda: int(np.count_nonzero(
            np.asarray(abs(self.M()).sum(axis=1)).ravel() > 0)))

    def cached(self, key: Hashable, build: Callable[[], Any]) -> Any:
        """A value derived from this model alone (geometry, element graphs, boundary sets), built
        once by ``build()`` and kept with the model. Keys ``("geometry", ...)`` depend on the mesh
        only and are kept by :meth:`with_parameters`; other models start without them."""
        if key not in self._cache:
            self._cache[key] = build()
        return self._cache[key]

    @property
    def nnodes(self) -> int:
        return int(self.dof_table.shape[0])

    def full_dof(self, node: int, name: str) -> int:
        """Full-DOF index of (node, dof name), fixed or not."""
        if name not in self.dof_names:
            raise ValueError(f"unknown DOF name {name!r}; this model has {list(self.dof_names)}")
        if not 0 <= int(node) < self.nnodes:
            raise ValueError(f"unknown node {node}: the model has nodes 0..{self.nnodes - 1}")
        j = int(self.dof_table[int(node), self.dof_names.index(name)])
        if j < 0:
            raise ValueError(f"node {node} has no DOF {name!r}")
        return j

    def dof(self, node: int, name: str) -> int:
        """Index into the free DOF (rows of ``K()``) of DOF ``name`` at ``node``.

        Raises ``ValueError`` for an unknown node, an unknown DOF name or a fixed DOF.
        """
        j = self.full_dof(node, name)
        i = int(self.full2free[j])
        if i < 0:
            raise ValueError(f"DOF {name!r} of node {node} is fixed (a support); it has no free index")
        return i

    def _label_index(self):
        """(node, name index) of every full DOF (-1: not in the DOF table), computed once."""
        lab = self._cache.get("labels")
        if lab is None:
            T = np.asarray(self.dof_table)
            node_of = -np.ones(self.ndofs_full, dtype=np.int64)
            name_of = -np.ones(self.ndofs_full, dtype=np.int64)
            rows, cols = np.nonzero(T >= 0)
            node_of[T[rows, cols]] = rows
            name_of[T[rows, cols]] = cols
            lab = self._cache["labels"] = (node_of, name_of)
        return lab

    def _unlabelled(self, full):
        raise ValueError(f"DOF {np.asarray(full)[:10].tolist()} (full numbering) have no (node, name) label: "
                         "the model's dof_table does not list them")

    def dof_label(self, i: int) -> tuple:
        """(node, dof name) of free DOF ``i`` (inverse of :meth:`dof`)."""
        j = int(self.free[int(i)])
        node_of, name_of = self._label_index()
        if node_of[j] < 0:
            self._unlabelled([j])
        return int(node_of[j]), self.dof_names[int(name_of[j])]

    def dof_labels(self) -> list:
        """(node, dof name) of every free DOF, in order."""
        node_of, name_of = self._label_index()
        nodes, names = node_of[self.free], name_of[self.free]
        if np.any(nodes < 0):
            self._unlabelled(self.free[nodes < 0])
        dn = self.dof_names
        return [(n, dn[k]) for n, k in zip(nodes.tolist(), names.tolist(), strict=False)]

    def dof_site(self, node: int) -> tuple:
        """What a node of the DOF table is: ``("vertex", v)``, ``("edge", k)``, ``("facet", k)`` or
        ``("element", e)`` for a scikit-fem model (the mesh entity of a higher-order or non-nodal
        DOF, see :func:`skfem_update.model.bases.dof_sites`), ``("node", node)`` otherwise."""
        from .bases import KINDS

        node = int(node)
        if not 0 <= node < self.nnodes:
            raise ValueError(f"unknown node {node}: the model has nodes 0..{self.nnodes - 1}")
        sites = (self.meta or {}).get("dof_sites")
        if sites is None:
            return ("node", node)
        return (KINDS[int(sites["kind"][node])], int(sites["entity"][node]))

    # ----------------------------------------------------------- parameters
    @property
    def parameters(self) -> dict:
        """Parameter name -> values (one per element of its group), as used for K."""
        return {k: v.copy() for g in self.groups for k, v in g.params.items()}

    @property
    def mass_parameters(self) -> dict:
        """Parameter values used for M (differ from ``parameters`` after a stiffness-only update)."""
        return {k: v.copy() for g in self.groups for k, v in g.mass_params.items()}

    def group_of(self, name: str) -> int:
        for i, g in enumerate(self.groups):
            if name in g.params:
                return i
        raise ValueError(f"unknown parameter {name!r}; the model has {list(self.parameters)}")

    def enters(self, name: str) -> frozenset:
        """{"K"}, {"M"} or {"K", "M"}: the matrices parameter ``name`` enters."""
        return self.groups[self.group_of(name)].enters(name)

    @property
    def nelements(self) -> int:
        """Number of elements of the first (main) group."""
        return self.groups[0].nelements

    @property
    def units(self) -> dict | None:
        """Unit names the model's user stated, quantity -> name (``from_forms(units=...)``), or None:
        no unit is assumed for a model whose user gave none."""
        m = self.meta or {}
        if m.get("unit_system"):
            return dict(m["unit_system"])
        if m.get("units"):
            force, length = m["units"]
            return {"length": str(length), "force": str(force)}
        return None

    def summary(self) -> dict:
        """JSON-ready description: kind, element type, DOF and element counts, DOF names, each
        group's parameters with the matrices they enter, and the units (None when not given)."""
        m = self.meta or {}
        return {
            "kind": str(m.get("kind", "model")),
            "element": m.get("element"),
            "ndofs": self.ndofs,
            "ndofs_full": int(self.ndofs_full),
            "nnodes": self.nnodes,
            "nelements": self.nelements,
            "dof_names": list(self.dof_names),
            "groups": [{"name": g.name, "nelements": int(g.nelements),
                        "parameters": {k: sorted(g.enters(k)) for k in g.params}} for g in self.groups],
            "units": self.units,
        }

    def __repr__(self) -> str:
        s = self.summary()
        pars = ", ".join(f"{k} ({'+'.join(v) or '-'})" for g in s["groups"] for k, v in g["parameters"].items())
        u = s["units"]
        us = "" if not u else "; units " + ", ".join(f"{k} {v}" for k, v in u.items())
        return (f"ParametricModel({s['kind']}: {s['ndofs']} free DOF of {s['ndofs_full']}, {s['nelements']} "
                f"elements, {len(s['groups'])} group(s); parameters {pars}{us})")

    def with_parameters(self, stiffness_only: bool = False, **values: ArrayLike) -> ParametricModel:
        """A new model with parameter values replaced (scalar or one per element).

        ``stiffness_only=True`` changes the values used for K and keeps those used for M
        (the model after the paper's Sec. II stiffness-only updating).

        Examples
        --------
        >>> import skfem_update as su
        >>> m = su.truss2d([[0, 0], [1, 0]], [[0, 1]], E=1.0, A=1.0, rho=1.0)
        >>> m2 = m.with_parameters(E=2.0)
        >>> float(m.parameters["E"][0]), float(m2.parameters["E"][0])
        (1.0, 2.0)
        """
        by_group: dict = {}
        for k, v in values.items():
            by_group.setdefault(self.group_of(k), {})[k] = v
        groups = list(self.groups)
        for i, vals in by_group.items():
            groups[i] = groups[i].with_values(vals, stiffness_only=stiffness_only)
        new = replace(self, groups=tuple(groups))
        if "pattern" in self._cache:                       # same groups' DOF, same supports
            new._cache["pattern"] = self._cache["pattern"]
            # a matrix none of whose parameters changed is the same matrix (M along an update of E:
            # one assembly per trial model saved); matrices are never modified in place
            for which in ("K", "M"):
                if which in self._cache and all(which not in self.groups[i].enters(k)
                                                or (which == "M" and stiffness_only)
                                                for i, vals in by_group.items() for k in vals):
                    new._cache[which] = self._cache[which]
        for key, val in self._cache.items():               # the same mesh: its geometry holds
            if isinstance(key, tuple) and key[:1] == ("geometry",):
                new._cache[key] = val
        new._cache["eigen"] = self.eigen_state()           # same DOF: the next solution starts from this one
        return new

    def with_group(self, group: ElementGroup) -> ParametricModel:
        """A new model with one more element group (spring, lumped mass, new member, ...)."""
        if group.dofs.size and (group.dofs.max() >= self.ndofs_full or group.dofs.min() < 0):
            raise ValueError(f"group {group.name!r} refers to DOF outside 0..{self.ndofs_full - 1}")
        new = replace(self, groups=self.groups + (group,))
        if "pattern" in self._cache:                       # extended by the new group's entries only
            new._cache["pattern_base"] = (self._cache["pattern"], len(self.groups))
        return new

    def without_group(self, name: str) -> ParametricModel:
        keep = tuple(g for g in self.groups if g.name != name)
        if len(keep) == len(self.groups):
            raise ValueError(f"no group named {name!r}")
        return replace(self, groups=keep)

    def _full_index(self, d) -> int:
        """Full-DOF index of a (node, name) pair or of a full index (range-checked)."""
        if isinstance(d, (tuple, list)):
            if len(d) != 2:
                raise ValueError(f"a DOF must be (node, dof_name) or a full index, got {d!r}")
            return self.full_dof(*d)
        j = int(d)
        if not 0 <= j < self.ndofs_full:
            raise ValueError(f"full DOF index {j} outside 0..{self.ndofs_full - 1}")
        return j

    def with_released(self, dofs: Sequence) -> ParametricModel:
        """A new model in which the given fixed DOF ((node, name) pairs or full indices) are free."""
        fixed = self.fixed.copy()
        for d in dofs:
            j = self._full_index(d)
            if not fixed[j]:
                raise ValueError(f"DOF {d} is not fixed, cannot release it")
            fixed[j] = False
        return replace(self, fixed=fixed)

    def with_fixed(self, dofs: Sequence) -> ParametricModel:
        """A new model in which the given DOF ((node, name) pairs or full indices) are fixed."""
        fixed = self.fixed.copy()
        for d in dofs:
            fixed[self._full_index(d)] = True
        return replace(self, fixed=fixed)

    # ------------------------------------------------------------- matrices
    def _pattern(self):
        """The model's :class:`~skfem_update.linalg.pattern.SparsityPattern` (free DOF), computed once and
        shared with models that differ only in parameter values (:meth:`with_parameters`)."""
        from ..linalg.pattern import SparsityPattern

        P = self._cache.get("pattern")
        if P is not None:
            return P
        base = self._cache.get("pattern_base")
        start = 0 if base is None else base[1]
        f2f = self.full2free
        pieces = {}
        for gi in range(start, len(self.groups)):
            g = self.groups[gi]
            for key in (("KM",) if g.shares_index else ("K", "M")):
                r, c = g.coo_index("K" if key == "KM" else key)
                if np.size(r):
                    pieces[(gi, key)] = (f2f[r], f2f[c])
        if base is not None:
            P = base[0].extended(pieces) if pieces else base[0]
        else:
            P = SparsityPattern.build(self.ndofs, pieces)
        self._cache["pattern"] = P
        return P

    def _assemble(self, which):
        X = self._cache.get(which)
        if X is not None:
            return X
        P = self._pattern()
        values = {}
        for gi, g in enumerate(self.groups):
            key = (gi, "KM") if g.shares_index else (gi, which)
            if key in P.slots:
                values[key] = g.coo_data(which)
        X = P.assemble(values)
        self._cache[which] = X
        return X

    def impedance(self, w2: float) -> sp.csc_matrix:
        """``K - w2 M`` on the free DOF, on the same sparsity pattern (index arrays) as K and M."""
        return self._pattern().combine(self.K(), self.M(), 1.0, -float(w2))

    def K(self) -> sp.csc_matrix:
        """Stiffness matrix on the free DOF (sparse)."""
        return self._assemble("K")

    def M(self) -> sp.csc_matrix:
        """Mass matrix on the free DOF (sparse)."""
        return self._assemble("M")

    def total_mass(self, direction: str | None = None) -> float:
        """Translational mass: r^T M r for a unit rigid translation in ``direction`` (default: first)."""
        name = direction or self.dof_names[0]
        k = self.dof_names.index(name)
        r = np.zeros(self.ndofs_full)
        js = self.dof_table[:, k]
        r[js[js >= 0]] = 1.0
        r = r[self.free]
        return float(r @ (self.M() @ r))

    # --------------------------------------------------------------- modes
    def eigen_state(self, create: bool = True) -> EigenState | None:
        """The :class:`~skfem_update.linalg.eigen.EigenState` of this model's family (shared with the
        models :meth:`with_parameters` makes): the kept shift-invert factorization and the last
        modes, which the next eigen-solution of the family starts from. ``release()`` frees it.
        ``create=False``: None unless the family's eigen-solutions keep a factorization (``active``)."""
        from ..linalg.eigen import EigenState

        st = self._cache.get("eigen")
        if not create and (st is None or st.n != self.ndofs or not st.active):
            return None
        if st is None or st.n != self.ndofs:
            st = self._cache["eigen"] = EigenState(self.ndofs)
        return st

    def modes(self, k: int, sigma: float | None = None, dense_limit: int = 500, v0: np.ndarray | None = None,
              start: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` lowest natural frequencies (Hz) and mass-normalized mode shapes.

        Rigid-body modes are included (frequency ~0). Works when M is singular (massless
        DOF): sparse shift-invert with a shift just below zero, never a Cholesky of M.
        ``v0`` (sparse path only): ARPACK's starting vector, e.g. the sum of a nearby model's
        modes (fewer Lanczos steps); without it a fixed pseudo-random vector, so that the same
        model gives the same modes in any process (within repeated or nearly repeated eigenvalues
        the basis returned depends on the start).
        Where a factorization costs many solves (``linalg.eigen.pencil_route``: PARDISO's analysis of
        the pencil, 3D meshes; or ``linalg.eigen.BLOCK_MIN_DOFS`` <= ndofs), the lowest modes
        (``sigma=None``) of a sparse model are solved by
        :func:`skfem_update.linalg.eigen.lowest_modes` with the family's :meth:`eigen_state`, which
        keeps the factorization (the Jacobian at this point uses it) and, with
        ``linalg.eigen.block_first()`` or from ``BLOCK_MIN_DOFS``, starts from ``start`` (a block of
        nearby modes, ndofs x j) or the family's last modes, preconditioned by the kept
        factorization (block Davidson), ARPACK when that does not converge. Elsewhere (2D meshes),
        from ``linalg.eigen.analysis_route`` on, the family keeps PARDISO's analysis of the pencil
        and renews only the numeric factor per solution.

        Returns
        -------
        frequencies_hz : ndarray (k,)
        shapes : ndarray (ndofs, k), ``shapes.T @ M @ shapes = I``; the largest entry of
            each shape is positive.
        """
        n = self.ndofs
        k = int(k)
        if k < 1:
            raise ValueError(f"modes(k) needs k >= 1, got {k}")
        K, M = self.K(), self.M()
        # one cache entry per (sigma, dense or sparse path): a request for k modes is served from
        # an earlier solution with >= k modes (its k lowest: the same eigenpairs to round-off)
        ck = ("modes", sigma, "dense" if n <= dense_limit else "sparse")
        hit = self._cache.get(ck)
        if hit is not None and hit[0].size >= k:
            return hit[0][:k].copy(), hit[1][:, :k].copy()
        diagM = M.diagonal()
        rowK = np.asarray(abs(K).sum(axis=1)).ravel()
        rowM = np.asarray(abs(M).sum(axis=1)).ravel()
        orphan = np.flatnonzero((rowK == 0) & (rowM == 0))
        if orphan.size:
            labels = [self.dof_label(int(i)) for i in orphan[:5]]
            raise ValueError(f"free DOF {labels} have neither stiffness nor mass (an orphan node or an unused DOF): "
                             "fix them or remove the node")
        n_massive = int(np.count_nonzero(rowM > 0))
        if k > n_massive:
            raise ValueError(f"asked for {k} modes but only {n_massive} DOF carry mass (finite modes)")
        scale = float(np.mean(np.abs(K.diagonal()))) / max(float(np.mean(np.abs(diagM[diagM != 0]))), 1e-300) \
            if np.any(diagM != 0) else 1.0
        shift = -1e-6 * scale if sigma is None else sigma
        lam = V = None
        if n <= dense_limit:
            Kd, Md = K.toarray(), M.toarray()
            # Shift-invert, dense: eigen-decompose (K - shift M)^-1 M, a symmetric-definite
            # problem whose largest mu = 1 / (lam - shift) are the lowest modes. Works with a
            # singular M and keeps the lowest eigenvalues accurate to round-off relative to
            # themselves (eigh(K, M) via a Cholesky of M loses digits on them in proportion to
            # the condition number: ~1e-7 relative on an 80-element cantilever).
            try:
                if shift >= 0:
                    raise np.linalg.LinAlgError("K - shift M is not positive definite for shift >= 0")
                mu, W = sla.eigh(Md, Kd - shift * Md, subset_by_index=(n - k, n - 1))
                mu, W = mu[::-1], W[:, ::-1]
                lam = shift + 1.0 / mu
                V = W
            except (np.linalg.LinAlgError, ValueError):
                lam, V = sla.eigh(Kd, Md, subset_by_index=(0, k - 1))
        else:
            # a fixed start when none is given: ARPACK's own random start depends on the calls made
            # before in the process, and within (nearly) repeated eigenvalues so does the basis
            # returned, so the same input would not give the same output
            v0 = _fixed_start(n) if v0 is None or np.shape(v0) != (n,) else np.asarray(v0, float)
            from ..linalg.eigen import BLOCK_MIN_DOFS, analysis_route, block_first, pencil_route

            state, keep = None, True
            if sigma is None and pencil_route(K, M, shift, k):   # the lowest modes: the family's solver state
                state = self.eigen_state()
                # the block iteration reuses a factorization at the family's shift; without it each
                # model keeps its own shift (the operator ARPACK sees is the one without a state)
                if (block_first() or n >= BLOCK_MIN_DOFS) and state.shift < 0 and 0.1 < shift / state.shift < 10:
                    shift = state.shift
            elif sigma is None and analysis_route(n, shift):
                # the family keeps PARDISO's analysis of the pencil only; a solution running in
                # another thread holds it: this one makes its own factorization
                state, keep = self.eigen_state(), False
                state = None if state.lock.locked() else state
            lam, V = _shift_invert_eigsh(K, M, k, shift, v0, state=state,
                                         start=None if start is None or np.ndim(start) != 2 else start, keep=keep)
        neg = np.flatnonzero(lam < -1e-8 * max(scale, float(np.max(np.abs(lam)))))
        if neg.size:
            raise ValueError(f"the stiffness is not positive semi-definite: eigenvalue {float(lam[neg[0]]):.4g} < 0 "
                             "(a negative stiffness, spring or modulus)")
        f, V = normalized_modes(lam, V, M)
        self._cache[ck] = (f, V)
        return f.copy(), V.copy()

    # ------------------------------------------------------------ sensitivities
    def element_matrices(self, which: str = "K", group: int = 0) -> np.ndarray:
        """Element matrices (ne, nloc, nloc) of a group (full-DOF numbering: ``groups[g].dofs``)."""
        g = self.groups[group]
        if isinstance(g, MatrixGroup):
            raise ValueError("a MatrixGroup has global parts, not element matrices")  # noqa: TRY004
        return g.local(which)

    def sensitivities(self, name: str, which: str = "K") -> np.ndarray:
        """dX_e/dp for every element of parameter ``name``'s group: (ne, nloc, nloc)."""
        g = self.groups[self.group_of(name)]
        if isinstance(g, MatrixGroup):
            raise ValueError("for matrix parts the sensitivity is the part itself (group.K_parts)")  # noqa: TRY004
        if which not in g.enters(name):
            ne, nloc = g.dofs.shape
            return np.zeros((ne, nloc, nloc))
        return g.dlocal(which, name)

    def element_energies(self, V: np.ndarray, which: str = "K", group: int = 0) -> np.ndarray:
        """v_e^T X_e v_e per element and mode for free-DOF vectors V (ndofs, r): (ne, r)."""
        Vf = self.to_full(V)
        g = self.groups[group]
        if isinstance(g, MatrixGroup):
            parts = g.K_parts if which == "K" else g.M_parts
            return np.array([[float(v @ (f * (X @ v))) for v in Vf.T] for k, X in parts.items()
                             for f in [g._vals(which)[k][0]]])
        return g.element_energies(which, Vf)

    def to_full(self, V: np.ndarray) -> np.ndarray:
        """Free-DOF vectors (ndofs, r) -> full-DOF vectors with zeros at fixed DOF."""
        V = np.asarray(V)
        one = V.ndim == 1
        V2 = V[:, None] if one else V
        out = np.zeros((self.ndofs_full, V2.shape[1]), dtype=V2.dtype)
        out[self.free] = V2
        return out[:, 0] if one else out

    # ----------------------------------------------------------- constructors
    @classmethod
    def from_forms(cls, basis: CellBasis, stiffness: BilinearForm | None = None, mass: BilinearForm | None = None,
                   parameters: Mapping[str, ArrayLike] | None = None, fixed_dofs: ArrayLike | None = None,
                   mass_parameters: Mapping[str, ArrayLike] | None = None, name: str = "cells",
                   units: str | Mapping[str, str] | None = None, dof_names: Mapping[str, str] | None = None,
                   keep_basis: bool = True) -> ParametricModel:
        """A model from a scikit-fem basis and bilinear forms with per-element parameter fields.

        Parameters
        ----------
        basis : skfem.Basis (CellBasis)
            Any element: Lagrange of any order, vector elements, Hermite, Morley, Argyris, ...
        stiffness, mass : skfem.BilinearForm
            Forms reading parameters as ``w.<name>`` (piecewise constant per element).
            A parameter the matrices are not linear in (Poisson's ratio) is differentiated by complex
            step (``w.<name>`` becomes ``p + i h``), so write the forms with ``skfem.helpers`` /
            numpy operations (no ``float()``, ``abs()`` or ``np.real`` on the fields). Which
            parameters enter which matrix, and linearity, are found on a few elements
            (:class:`FormGroup`); each form is then evaluated once on the whole mesh.
        parameters : dict name -> scalar or (nelements,) values
        fixed_dofs : array of int (basis DOF indices), optional
            E.g. ``basis.get_dofs("left").all()``.
        mass_parameters : dict, optional
            Values used for M where they differ from ``parameters``.
        units : str or dict, optional
            What the numbers are in, for summaries and reports: a system name (``"SI"``,
            ``"mm-N-s"``, ``"in-lbf-s"``) or e.g. ``{"length": "m", "force": "N"}``
            (:func:`skfem_update.model.units.unit_system`). Without it no unit is printed anywhere.
        dof_names : dict, optional
            scikit-fem value name -> model DOF name, e.g. ``{"u": "w"}``.
        keep_basis : bool
            True (default): the model holds ``basis`` (``model.groups[0].basis``). False: K and M are
            evaluated now and the model holds a :class:`~skfem_update.model.bases.BasisSpec` instead (mesh,
            element, mapping, quadrature, DOF numbering), not the basis functions at every
            quadrature point, which are the largest item at scale (about 4x the element stiffness
            matrices for P1 vector tetrahedra); forms evaluated again later (a nonlinear parameter's
            derivative, changed elements) rebuild them on chunks of elements.

        Raises
        ------
        ValueError
            Bad parameter values, DOF outside the basis, elements of zero or folded measure
            (named by index), a form giving NaN or inf element matrices (named by element).

        Notes
        -----
        DOF labels (:func:`skfem_update.model.bases.dof_sites`): a vector basis (``ElementVector``) has
        ``"ux", "uy"`` (and ``"uz"`` in 3D); a scalar basis ``"ux"``, or ``"uz"`` and derivative
        names such as ``"duz/dn"`` for a plate element (Morley, Argyris, Hermite) on a 2D mesh.
        Measured data address ``(node, "uy")`` with ``node`` a column of ``mesh.p`` (a vertex);
        edge, facet and interior DOF (P2 midsides, Morley's edge slopes) are labelled at extra
        nodes ``nvertices, nvertices + 1, ...`` placed at their DOF locations
        (``model.dof_site(node)`` names the mesh entity). ``model.dof(node, "uy")`` gives the
        free-DOF index; ``model.points`` holds every node's coordinates (mesh vertices first),
        ``model.cells`` the vertex connectivity (``mesh.t.T``).

        Examples
        --------
        >>> import numpy as np, skfem
        >>> from skfem.helpers import dot, grad
        >>> import skfem_update as su
        >>> mesh = skfem.MeshTri().refined(2)
        >>> basis = skfem.Basis(mesh, skfem.ElementTriP1())
        >>> k = skfem.BilinearForm(lambda u, v, w: w.E * dot(grad(u), grad(v)))
        >>> m = skfem.BilinearForm(lambda u, v, w: w.rho * u * v)
        >>> model = su.ParametricModel.from_forms(basis, stiffness=k, mass=m,
        ...     parameters={"E": 1.0, "rho": 1.0}, fixed_dofs=basis.get_dofs().all(), units="SI")
        >>> sorted(model.enters("E")), sorted(model.enters("rho")), model.units["force"]
        (['K'], ['M'], 'N')
        """
        from .bases import degenerate_elements, dof_sites
        from .units import unit_system

        if parameters is None or len(parameters) == 0:
            raise ValueError("from_forms needs at least one parameter (e.g. {'E': E0})")
        if stiffness is None:
            raise ValueError("from_forms needs a stiffness form")
        ne = int(basis.nelems)
        params = {k: _check_values(k, v, ne) for k, v in parameters.items()}
        usys = None if units is None else unit_system(units)
        zero, folded = degenerate_elements(basis)
        for bad, what in ((zero, "zero measure (collinear or coincident vertices)"),
                          (folded, "a folded (inverted) shape: the Jacobian changes sign inside")):
            if bad.size:
                raise ValueError(f"{bad.size} elements have {what}: elements {bad[:10].tolist()}")
        g = FormGroup(name=name, basis=basis, stiffness=stiffness, mass=mass, params=params,
                      mass_params=mass_parameters)
        if not keep_basis:
            from .bases import BasisSpec

            g.local("K"), g.local("M")
            object.__setattr__(g, "basis", BasisSpec(basis))
        n = basis.N
        fixed = np.zeros(n, dtype=bool)
        if fixed_dofs is not None:
            fd = np.asarray(fixed_dofs, dtype=np.int64).ravel()
            if fd.size and (fd.min() < 0 or fd.max() >= n):
                raise ValueError(f"fixed_dofs refer to DOF outside 0..{n - 1}")
            fixed[fd] = True
        sites = dof_sites(basis, dof_names)
        mesh = basis.mesh
        t = mesh.t if basis.tind is None else mesh.t[:, basis.tind]
        meta = {"kind": "forms", "element": type(basis.elem).__name__, "mesh": type(mesh).__name__,
                "dof_sites": {"kind": sites.kind, "entity": sites.entity}}
        if usys is not None:
            meta["unit_system"] = usys
            if "force" in usys and "length" in usys:
                meta["units"] = (usys["force"], usys["length"])
        return cls(groups=(g,), ndofs_full=n, fixed=fixed, dof_table=sites.table, dof_names=sites.names,
                   points=np.ascontiguousarray(sites.points), cells=np.ascontiguousarray(t.T),
                   cell_type=_cell_type(mesh), meta=meta)

    @classmethod
    def from_matrices(cls, stiffness_parts: Sequence, mass: sp.spmatrix | sp.sparray | None = None,
                      mass_parts: Sequence | None = None, names: Sequence[str] | None = None,
                      mass_names: Sequence[str] | None = None, fixed_dofs: ArrayLike | None = None,
                      K0: sp.spmatrix | sp.sparray | None = None) -> ParametricModel:
        """A model from global matrices: ``K = K0 + sum_j (1 + a_j) K_j``, ``M = mass + sum_j (1 + b_j) M_j``.

        Parameters are the factors ``f_j = 1 + a_j`` (initially 1), named by ``names``
        (default ``"a0", "a1", ...``); relative changes reported by :func:`update` are the a_j.
        ``fixed_dofs`` (0-based indices) are removed. DOF are labelled ``(i, "u")``.

        Examples
        --------
        >>> import numpy as np, scipy.sparse as sp
        >>> import skfem_update as su
        >>> K1 = sp.csr_matrix(np.array([[2., -1.], [-1., 1.]]))
        >>> m = su.ParametricModel.from_matrices([K1], mass=sp.identity(2), names=["k"])
        >>> m.parameters
        {'k': array([1.])}
        """
        parts = [sp.csr_matrix(K) for K in stiffness_parts]
        if not parts:
            raise ValueError("from_matrices needs at least one stiffness part (an empty parameter set)")
        n = parts[0].shape[0]
        names = [f"a{j}" for j in range(len(parts))] if names is None else [str(s) for s in names]
        if len(names) != len(parts):
            raise ValueError(f"{len(parts)} stiffness parts but {len(names)} names")
        mparts = [] if mass_parts is None else [sp.csr_matrix(X) for X in mass_parts]
        mass_names = ([f"b{j}" for j in range(len(mparts))] if mass_names is None else
                      [str(s) for s in mass_names])
        if len(mass_names) != len(mparts):
            raise ValueError(f"{len(mparts)} mass parts but {len(mass_names)} mass names")
        for kind, nms in (("stiffness", names), ("mass", mass_names)):
            dup = sorted({x for x in nms if nms.count(x) > 1})
            if dup:
                raise ValueError(f"{kind} part names must be unique; repeated: {dup}")
        for X, nm in list(zip(parts, names, strict=False)) + list(zip(mparts, mass_names, strict=False)):
            if X.shape != (n, n):
                raise ValueError(f"matrix part {nm!r} has shape {X.shape}, expected ({n}, {n})")
            if not np.all(np.isfinite(X.data)):
                raise ValueError(f"matrix part {nm!r} contains NaN or inf")
            _check_symmetric(X, f"matrix part {nm!r}")
        for X, nm in zip(mparts, mass_names, strict=False):
            _check_mass(X, f"mass part {nm!r}")
        K_parts = dict(zip(names, parts, strict=False))
        M_parts = {}
        for nm, X in zip(mass_names, mparts, strict=False):
            M_parts[nm] = X
        params = {nm: np.ones(1) for nm in dict.fromkeys(names + mass_names)}
        Kc = Mc = None
        if K0 is not None:
            Kc = sp.csr_matrix(K0)
            if Kc.shape != (n, n):
                raise ValueError(f"K0 has shape {Kc.shape}, expected ({n}, {n})")
            _check_symmetric(Kc, "K0")
        if mass is not None:
            Mc = sp.csr_matrix(mass)
            if Mc.shape != (n, n):
                raise ValueError(f"mass has shape {Mc.shape}, expected ({n}, {n})")
            if not np.all(np.isfinite(Mc.data)):
                raise ValueError("mass contains NaN or inf")
            _check_symmetric(Mc, "mass")
            _check_mass(Mc, "mass")
        groups = [MatrixGroup(name="parts", params=params, K_parts=K_parts, M_parts=M_parts,
                              K_const=Kc, M_const=Mc)]
        if Mc is None and not M_parts:
            raise ValueError("from_matrices needs a mass matrix (mass=...) or mass parts")
        fixed = np.zeros(n, dtype=bool)
        if fixed_dofs is not None:
            fd = np.asarray(fixed_dofs, dtype=np.int64).ravel()
            if fd.size and (fd.min() < 0 or fd.max() >= n):
                raise ValueError(f"fixed_dofs refer to DOF outside 0..{n - 1}")
            fixed[fd] = True
        table = np.arange(n, dtype=np.int64)[:, None]
        return cls(groups=tuple(groups), ndofs_full=n, fixed=fixed, dof_table=table, dof_names=("u",),
                   meta={"kind": "matrices"})
