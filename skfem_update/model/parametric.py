"""Parametric finite element models: K(p), M(p) as sums of element contributions.

A :class:`ParametricModel` is a list of element *groups*. Each group holds per-element
parameters (name -> one value per element) and knows how to produce its element
matrices and their exact derivatives with respect to every parameter. The model adds
the groups up, removes fixed DOF and solves the eigenproblem. Groups are immutable;
methods return new objects, so a model can gain contributions later (a spring at a
released support, a lumped mass) without touching the original.

Group kinds
-----------
:class:`TermGroup`
    element matrices ``K_e = sum_t c_t(p_e) G_t[e]``: fixed base matrices times scalar
    coefficient functions with analytic derivatives (skeletal members, springs, masses).
:class:`FormGroup`
    element matrices from scikit-fem ``BilinearForm.elemental(...).tolocal()`` with
    per-element parameter fields; derivatives by complex step (exact to round-off).
:class:`MatrixGroup`
    one global sparse matrix per parameter, ``K = sum_j f_j K_j`` (matrices from other codes).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable, Mapping, Sequence

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

__all__ = [
    "ParametricModel",
    "ElementGroup",
    "TermGroup",
    "Term",
    "FormGroup",
    "MatrixGroup",
    "ModesNotConverged",
    "DOF_NAMES",
]

DOF_NAMES = ("ux", "uy", "uz", "rx", "ry", "rz")


class ModesNotConverged(RuntimeError):
    """The eigensolver did not converge; ``partial`` holds what it had."""

    def __init__(self, msg, partial=None):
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


def _shift_invert_factor(K, M, shift: float):
    """Kept factorization of ``K - shift M`` for shift-invert (see :func:`_shift_invert_eigsh`).

    MKL PARDISO when pypardiso imports and n >= ``linalg.factor.AUTO_PARDISO_MIN_DOFS``: a Cholesky
    (mtype 2, no iterative refinement) when ``shift < 0`` (K - shift M is then positive definite for
    any positive semi-definite K whose rigid motions carry mass), the symmetric indefinite
    factorization otherwise or when the Cholesky meets a non-positive pivot; else SciPy's SuperLU
    (COLAMD), which is what ``eigsh(sigma=...)`` uses by itself."""
    from ..linalg.factor import Factorization, SingularMatrix, resolve_solver

    A = (K - shift * M).tocsc()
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


def _shift_invert_eigsh(K, M, k: int, shift: float, v0=None):
    """The ``k`` eigenpairs of (K, M) nearest ``shift``: ARPACK (``eigsh`` mode 3) on a kept
    factorization of ``K - shift M`` (:func:`_shift_invert_factor`), with one BLAS thread.

    Measured on 2 shared cores (benchmarks/README.md, plate 20,400 DOF, 12 modes, 49 solves):
    ARPACK's dense vector work on OpenBLAS's default threads took 5.2 s, 1.2 s with one thread
    (the threads spin for tiny kernels); PARDISO's Cholesky solves (0.11 s factorization instead
    of SuperLU's 0.35 s) bring it to 0.8 s. The factorization keeps MKL's threads; the solves run
    on one (:func:`~skfem_update.linalg.threads.single_thread_mkl`)."""
    from ..linalg.threads import single_thread_blas
    from ..linalg.threads import single_thread_mkl

    F = _shift_invert_factor(K, M, shift)
    try:
        op = spla.LinearOperator(K.shape, matvec=F.solve, dtype=float)
        with single_thread_blas(), single_thread_mkl():
            lam, V = spla.eigsh(K, k=k, M=M, sigma=shift, which="LM", OPinv=op, v0=v0)
    except spla.ArpackNoConvergence as e:
        raise ModesNotConverged(f"eigsh did not converge for {k} modes",
                                partial=(e.eigenvalues, e.eigenvectors)) from e
    finally:
        F.free()
    return lam, V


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


# --------------------------------------------------------------------------- groups
class ElementGroup:
    """Common interface of a set of elements that share parameter names.

    Subclasses provide ``local("K"|"M", params)`` and ``dlocal(which, name, params)``
    returning arrays ``(ne, nloc, nloc)``, or override the product methods.
    Attributes: ``name``, ``dofs`` (ne, nloc) full-DOF indices, ``params`` and
    ``mass_params`` (dicts name -> (ne,) values used for K and for M).
    """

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

    def dlocal(self, which: str, name: str) -> np.ndarray:
        raise NotImplementedError

    # generic implementations on top of local/dlocal -------------------------------
    def coo(self, which: str):
        """(rows, cols, data) of the group's contribution to the full K or M."""
        L = self.local(which)
        d = self.dofs
        nloc = d.shape[1]
        rows = np.repeat(d, nloc, axis=1).ravel()
        cols = np.tile(d, (1, nloc)).ravel()
        return rows, cols, L.reshape(-1)

    def products(self, which: str, name: str, V: np.ndarray) -> np.ndarray:
        """dX_e/dp @ V[dofs_e] for every element: (ne, nloc, r); zero array if p does not enter X."""
        Vl = V[self.dofs]                                  # (ne, nloc, r)
        if which not in self.enters(name):
            return np.zeros_like(Vl)
        return np.einsum("eab,ebr->ear", self.dlocal(which, name), Vl)

    def element_energies(self, which: str, V: np.ndarray) -> np.ndarray:
        """v_e^T X_e v_e per element and column: (ne, r)."""
        Vl = V[self.dofs]
        return np.einsum("ear,eab,ebr->er", Vl, self.local(which), Vl)

    def with_values(self, values: Mapping[str, np.ndarray], stiffness_only: bool = False):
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

    def enters(self, name):
        return frozenset(w for w in ("K", "M") if any(name in t.dcoef for t in self._terms(w)))

    def local(self, which):
        vals = self._vals(which)
        ne, nloc = self.dofs.shape
        out = np.zeros((ne, nloc, nloc))
        for t in self._terms(which):
            out += np.asarray(t.coef(vals))[:, None, None] * t.base
        return out

    def dlocal(self, which, name):
        vals = self._vals(which)
        ne, nloc = self.dofs.shape
        out = np.zeros((ne, nloc, nloc))
        for t in self._terms(which):
            if name in t.dcoef:
                out += np.asarray(t.dcoef[name](vals))[:, None, None] * t.base
        return out


@dataclass(frozen=True, eq=False)
class FormGroup(ElementGroup):
    """Elements of a scikit-fem basis; matrices from ``BilinearForm.elemental(...).tolocal()``.

    Parameters enter the forms as piecewise-constant fields ``w.<name>``. Derivatives are
    computed by complex step on a complex copy of the form, exact to round-off for any
    analytic dependence (linear in E, t; rational in nu; ...).
    """

    name: str
    basis: object
    stiffness: object
    mass: object
    params: Mapping[str, np.ndarray]
    mass_params: Mapping[str, np.ndarray] = None
    dofs: np.ndarray = None
    k_names: frozenset = frozenset()
    m_names: frozenset = frozenset()
    linear: frozenset = None          # ("K"|"M", name) pairs in which the matrix is linear in the parameter
    _cache: dict = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "_cache", {})
        ne = self.basis.mesh.nelements
        p = {k: _check_values(k, v, ne) for k, v in self.params.items()}
        object.__setattr__(self, "params", p)
        mp = p if self.mass_params is None else {k: _check_values(k, v, ne) for k, v in self.mass_params.items()}
        object.__setattr__(self, "mass_params", dict(mp))
        object.__setattr__(self, "dofs", np.ascontiguousarray(self.basis.element_dofs.T, dtype=np.int64))
        if not self.k_names and not self.m_names:
            kn, mn = self._detect()
            object.__setattr__(self, "k_names", kn)
            object.__setattr__(self, "m_names", mn)
        if self.linear is None:
            object.__setattr__(self, "linear", self._detect_linear())

    def _detect_linear(self):
        """Parameters the element matrices are linear (homogeneous of degree 1) in: X_e = p_e dX_e/dp_e,
        checked once at perturbed values (then dX/dp = X / p, no complex-step evaluation per call)."""
        out = set()
        rng = np.random.default_rng(0)
        for which, names in (("K", self.k_names), ("M", self.m_names)):
            for k in names:
                vals = dict(self._vals(which))
                vals[k] = vals[k] * (1.0 + 0.5 * rng.random(vals[k].size))
                X = self._eval(which, vals)
                D = self._eval(which, vals, complex_name=k, h=1e-30).imag / 1e-30
                if np.allclose(X, vals[k][:, None, None] * D, rtol=1e-12, atol=1e-14 * np.abs(X).max()):
                    out.add((which, k))
        return frozenset(out)

    def _form(self, which):
        return self.stiffness if which == "K" else self.mass

    def with_values(self, values, stiffness_only: bool = False):
        """As :meth:`ElementGroup.with_values`; element matrices already evaluated are carried over
        when that is exact: unchanged if no parameter they depend on changed (M after an update of E),
        rescaled element by element for parameters they are linear in (K after E -> E'). An update
        loop then evaluates the forms once instead of once per trial model."""
        new = super().with_values(values, stiffness_only)
        for which in ("K", "M"):
            if which in self._cache:
                L = self._carried(which, self._cache[which], new)
                if L is not None:
                    new._cache[which] = L
        return new

    def _carried(self, which, L, new):
        names = self.k_names if which == "K" else self.m_names
        old_v, new_v = self._vals(which), new._vals(which)
        factor = None
        for k in names:
            if old_v[k] is new_v[k] or np.array_equal(old_v[k], new_v[k]):
                continue
            if self.linear is None or (which, k) not in self.linear or np.any(old_v[k] == 0):
                return None
            r = new_v[k] / old_v[k]
            factor = r if factor is None else factor * r
        return L if factor is None else L * factor[:, None, None]

    def _fields(self, vals, complex_name=None, h=0.0):
        from skfem import ElementTriP0, ElementQuad0, ElementTetP0, ElementHex0, ElementLineP0
        p0 = {"tri": ElementTriP0, "quad": ElementQuad0, "tet": ElementTetP0, "hex": ElementHex0,
              "line": ElementLineP0}
        mesh = self.basis.mesh
        kind = type(mesh).__name__.lower()
        key = next((k for k in p0 if k in kind), None)
        if key is None:
            raise ValueError(f"no piecewise-constant element known for mesh type {type(mesh).__name__}")
        b0 = self.basis.with_element(p0[key]())
        out = {}
        for k, v in vals.items():
            v = v.astype(complex) if complex_name is not None else v
            if k == complex_name:
                v = v + 1j * h
            out[k] = b0.interpolate(v)
        return out

    def _eval(self, which, vals, complex_name=None, h=0.0):
        from skfem import BilinearForm
        form = self._form(which)
        if form is None:
            ne, nloc = self.dofs.shape
            return np.zeros((ne, nloc, nloc))
        if complex_name is not None:
            form = BilinearForm(form.form, dtype=np.complex128)
        loc = form.elemental(self.basis, **self._fields(vals, complex_name, h)).tolocal()
        # tolocal() gives (ne, trial, test); symmetric forms make this irrelevant but keep the
        # (test, trial) = (row, col) convention of assembled matrices:
        return np.swapaxes(loc, 1, 2)

    def _detect(self):
        kn, mn = set(), set()
        for which, s in (("K", kn), ("M", mn)):
            if self._form(which) is None:
                continue
            for k in self.params:
                d = self.dlocal(which, k, _force=True)
                if np.any(d != 0):
                    s.add(k)
        return frozenset(kn), frozenset(mn)

    def enters(self, name):
        return frozenset(w for w, s in (("K", self.k_names), ("M", self.m_names)) if name in s)

    def local(self, which):
        if which not in self._cache:
            self._cache[which] = self._eval(which, self._vals(which))
        return self._cache[which]

    def dlocal(self, which, name, _force=False):
        if not _force and which not in self.enters(name):
            ne, nloc = self.dofs.shape
            return np.zeros((ne, nloc, nloc))
        v = self._vals(which)[name]
        if not _force and self.linear is not None and (which, name) in self.linear and np.all(v != 0):
            return self.local(which) / v[:, None, None]
        h = 1e-30
        return self._eval(which, self._vals(which), complex_name=name, h=h).imag / h


@dataclass(frozen=True, eq=False)
class MatrixGroup(ElementGroup):
    """Global matrices scaled by factors: ``X = sum_j f_j X_j`` (one 'element' per matrix).

    ``params`` maps each factor's name to a 1-element array (initially 1). ``K_parts`` and
    ``M_parts`` map a parameter name to its sparse full-size matrix (a name may appear in both).
    """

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
    def nelements(self):
        return 1

    def enters(self, name):
        return frozenset(w for w, parts in (("K", self.K_parts), ("M", self.M_parts)) if name in parts)

    def support(self, name) -> np.ndarray:
        """Full-DOF indices touched by parameter ``name``."""
        rows = []
        for parts in (self.K_parts, self.M_parts):
            if name in parts:
                rows.append(np.unique(sp.coo_matrix(parts[name]).row))
        return np.unique(np.concatenate(rows)) if rows else np.zeros(0, dtype=np.int64)

    def coo(self, which):
        parts = self.K_parts if which == "K" else self.M_parts
        vals = self._vals(which)
        r, c, d = [], [], []
        const = self.K_const if which == "K" else self.M_const
        items = [(vals[k][0], X) for k, X in parts.items()] + ([] if const is None else [(1.0, const)])
        for f, X in items:
            X = sp.coo_matrix(X)
            r.append(X.row)
            c.append(X.col)
            d.append(f * X.data)
        if not r:
            return np.zeros(0, int), np.zeros(0, int), np.zeros(0)
        return np.concatenate(r), np.concatenate(c), np.concatenate(d)

    def products_sparse(self, which, name, V):
        """(rows, values (len(rows), r)) of dX/df @ V for parameter ``name``."""
        parts = self.K_parts if which == "K" else self.M_parts
        rows = self.support(name)
        if name not in parts:
            return rows, np.zeros((rows.size, V.shape[1]))
        return rows, np.asarray(parts[name] @ V)[rows]

    def element_energies(self, which, V):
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

    def dof_label(self, i: int) -> tuple:
        """(node, dof name) of free DOF ``i`` (inverse of :meth:`dof`)."""
        j = int(self.free[int(i)])
        node, k = np.argwhere(self.dof_table == j)[0]
        return int(node), self.dof_names[int(k)]

    def dof_labels(self) -> list:
        """(node, dof name) of every free DOF, in order."""
        inv = {}
        for node, k in np.argwhere(self.dof_table >= 0):
            inv[int(self.dof_table[node, k])] = (int(node), self.dof_names[int(k)])
        return [inv[int(j)] for j in self.free]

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

    def with_parameters(self, stiffness_only: bool = False, **values) -> "ParametricModel":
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
        return replace(self, groups=tuple(groups))

    def with_group(self, group: ElementGroup) -> "ParametricModel":
        """A new model with one more element group (spring, lumped mass, new member, ...)."""
        if group.dofs.size and (group.dofs.max() >= self.ndofs_full or group.dofs.min() < 0):
            raise ValueError(f"group {group.name!r} refers to DOF outside 0..{self.ndofs_full - 1}")
        return replace(self, groups=self.groups + (group,))

    def without_group(self, name: str) -> "ParametricModel":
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

    def with_released(self, dofs: Sequence) -> "ParametricModel":
        """A new model in which the given fixed DOF ((node, name) pairs or full indices) are free."""
        fixed = self.fixed.copy()
        for d in dofs:
            j = self._full_index(d)
            if not fixed[j]:
                raise ValueError(f"DOF {d} is not fixed, cannot release it")
            fixed[j] = False
        return replace(self, fixed=fixed)

    def with_fixed(self, dofs: Sequence) -> "ParametricModel":
        """A new model in which the given DOF ((node, name) pairs or full indices) are fixed."""
        fixed = self.fixed.copy()
        for d in dofs:
            fixed[self._full_index(d)] = True
        return replace(self, fixed=fixed)

    # ------------------------------------------------------------- matrices
    def _assemble(self, which):
        key = which
        if key in self._cache:
            return self._cache[key]
        r, c, d = [], [], []
        for g in self.groups:
            rr, cc, dd = g.coo(which)
            r.append(rr)
            c.append(cc)
            d.append(dd)
        n = self.ndofs_full
        X = sp.coo_matrix((np.concatenate(d), (np.concatenate(r), np.concatenate(c))), shape=(n, n)).tocsr()
        X.sum_duplicates()
        free = self.free
        X = X[free][:, free].tocsc()
        self._cache[key] = X
        return X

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
    def modes(self, k: int, sigma: float | None = None, dense_limit: int = 500, v0: np.ndarray | None = None):
        """The ``k`` lowest natural frequencies (Hz) and mass-normalized mode shapes.

        Rigid-body modes are included (frequency ~0). Works when M is singular (massless
        DOF): sparse shift-invert with a shift just below zero, never a Cholesky of M.
        ``v0`` (sparse path only): ARPACK's starting vector, e.g. the sum of a nearby model's
        modes (fewer Lanczos steps; the result does not depend on it beyond round-off).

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
            lam, V = _shift_invert_eigsh(K, M, k, shift, None if v0 is None or np.shape(v0) != (n,)
                                         else np.asarray(v0, float))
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
            raise ValueError("a MatrixGroup has global parts, not element matrices")
        return g.local(which)

    def sensitivities(self, name: str, which: str = "K") -> np.ndarray:
        """dX_e/dp for every element of parameter ``name``'s group: (ne, nloc, nloc)."""
        g = self.groups[self.group_of(name)]
        if isinstance(g, MatrixGroup):
            raise ValueError("for matrix parts the sensitivity is the part itself (group.K_parts)")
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
    def from_forms(cls, basis, stiffness=None, mass=None, parameters=None, fixed_dofs=None,
                   mass_parameters=None, name: str = "cells") -> "ParametricModel":
        """A model from a scikit-fem basis and bilinear forms with per-element parameter fields.

        Parameters
        ----------
        basis : skfem.Basis (CellBasis)
        stiffness, mass : skfem.BilinearForm
            Forms reading parameters as ``w.<name>`` (piecewise constant per element).
            The forms must accept complex values: a parameter that is not linear in the matrices
            is differentiated by complex step (``w.<name>`` becomes ``p + i h``), so write them with
            ``skfem.helpers`` / numpy operations (no ``float()``, ``abs()`` or ``np.real`` on the
            fields). Parameters the matrices are linear in (E, rho, t) are detected once and then
            differentiated as ``X_e / p_e`` without complex evaluation.
        parameters : dict name -> scalar or (nelements,) values
        fixed_dofs : array of int (basis DOF indices), optional
            E.g. ``basis.get_dofs("left").all()``.

        Notes
        -----
        DOF names: a scalar basis has one DOF per node named ``"ux"``; a vector basis
        (``ElementVector``) has ``"ux", "uy"`` (and ``"uz"`` in 3D), so measured data address
        ``(node, "uy")`` with ``node`` a column of ``mesh.p`` (nodal DOF only: P1/Q1 vertices;
        edge or facet DOF of higher-order elements have no name). ``model.dof(node, "uy")`` gives
        the free-DOF index; ``model.points`` / ``model.cells`` are ``mesh.p.T`` / ``mesh.t.T``.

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
        ...     parameters={"E": 1.0, "rho": 1.0}, fixed_dofs=basis.get_dofs().all())
        >>> sorted(model.enters("E")), sorted(model.enters("rho"))
        (['K'], ['M'])
        """
        if parameters is None or len(parameters) == 0:
            raise ValueError("from_forms needs at least one parameter (e.g. {'E': E0})")
        if stiffness is None:
            raise ValueError("from_forms needs a stiffness form")
        ne = basis.mesh.nelements
        params = {k: _check_values(k, v, ne) for k, v in parameters.items()}
        g = FormGroup(name=name, basis=basis, stiffness=stiffness, mass=mass, params=params,
                      mass_params=mass_parameters)
        n = basis.N
        fixed = np.zeros(n, dtype=bool)
        if fixed_dofs is not None:
            fd = np.asarray(fixed_dofs, dtype=np.int64).ravel()
            if fd.size and (fd.min() < 0 or fd.max() >= n):
                raise ValueError(f"fixed_dofs refer to DOF outside 0..{n - 1}")
            fixed[fd] = True
        # DOF table: nodal DOF of a (vector) H1 basis
        nd = basis.nodal_dofs
        ncomp = nd.shape[0]
        names = tuple(DOF_NAMES[:ncomp]) if ncomp <= 3 else tuple(f"u{i}" for i in range(ncomp))
        table = np.ascontiguousarray(nd.T, dtype=np.int64)
        mesh = basis.mesh
        kind = type(mesh).__name__.lower()
        ctype = ("triangle" if "tri" in kind else "quad" if "quad" in kind else "tetra" if "tet" in kind
                 else "hexahedron" if "hex" in kind else "line")
        cells = np.ascontiguousarray(mesh.t.T)
        if ctype == "hexahedron":
            cells = cells  # skfem hex ordering differs from VTK's; reports reorder
        return cls(groups=(g,), ndofs_full=n, fixed=fixed, dof_table=table, dof_names=names,
                   points=np.ascontiguousarray(mesh.p.T), cells=cells, cell_type=ctype,
                   meta={"kind": "forms"})

    @classmethod
    def from_matrices(cls, stiffness_parts: Sequence, mass=None, mass_parts=None, names=None,
                      mass_names=None, fixed_dofs=None, K0=None) -> "ParametricModel":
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
        for X, nm in list(zip(parts, names)) + list(zip(mparts, mass_names)):
            if X.shape != (n, n):
                raise ValueError(f"matrix part {nm!r} has shape {X.shape}, expected ({n}, {n})")
            if not np.all(np.isfinite(X.data)):
                raise ValueError(f"matrix part {nm!r} contains NaN or inf")
            _check_symmetric(X, f"matrix part {nm!r}")
        for X, nm in zip(mparts, mass_names):
            _check_mass(X, f"mass part {nm!r}")
        K_parts = dict(zip(names, parts))
        M_parts = {}
        for nm, X in zip(mass_names, mparts):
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
