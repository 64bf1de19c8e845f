"""The library of candidate effects: each is one strength along one direction of (K, M).

Every candidate changes the model as ``K(t) = K + t dK``, ``M(t) = M + t dM`` to first order in
a linear strength variable ``t`` (exactly so for all but the support releases):

``support_spring``     a fixed DOF released and held by a grounded spring k; t = 1/k (compliance:
                       dK = -b b^T, b the coupling column of the fixed DOF, first order in 1/k)
``ground_spring``      a grounded spring at a free DOF; t = k
``added_mass``         a lumped point mass at a node, all translations; t = m
``stiffness_change``   one element's E (or one matrix part's factor) times (1 + t)
``mass_change``        one element's rho (or one mass part's factor) times (1 + t)
``missing_member``     one element removed (A = 0, and I = 0 for frames): t = -1 fixed
``regional_stiffness_change``, ``regional_mass_change``
                       E (rho) of a connected patch of elements times (1 + t): patches are grown
                       in the screening (see :mod:`.screening`)
``elastic_support``    a distributed translational spring (k per unit length or area, lumped to
                       the nodes by tributary share) along a straight boundary facet set, per
                       direction or all translations; on a fixed boundary the DOF are released
                       (t = 1/k), on a free one springs are added (t = k)
``global_stiffness_change``, ``global_mass_change``
                       all E (all rho) times (1 + t)
``joint_flexibility``  frames: one member's end rotations at an interior node released from the
                       node and held by rotational springs k (a semi-rigid joint); t = 1/k
                       (compliance: dK = -sum g g^T with g the member's stiffness column of the
                       released rotation, first order in 1/k)

The nonlinear fits use a search variable ``s``: ``log10(value / ref)`` for springs and masses,
the relative change itself for the others.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import scipy.sparse as sp

from ..model.parametric import FormGroup, MatrixGroup, ParametricModel, Term, TermGroup
from ..model.skeletal import mass_group, spring_group, with_joint_release

__all__ = ["Candidate", "KINDS", "N_PARAMS", "LOG_KINDS", "EQUIVALENT", "library", "regional_candidate",
           "full_matrix", "element_adjacency", "element_sizes", "boundary_sets", "joint_sites"]

KINDS = ("support_spring", "ground_spring", "added_mass", "stiffness_change", "mass_change", "missing_member",
         "regional_stiffness_change", "regional_mass_change", "elastic_support", "global_stiffness_change",
         "global_mass_change", "joint_flexibility")
N_PARAMS = {k: 1 for k in KINDS}
N_PARAMS["missing_member"] = 0
LOG_KINDS = ("support_spring", "ground_spring", "added_mass", "elastic_support", "joint_flexibility")
#: kinds that modal data cannot tell apart (K and M scaled together give the same modes)
EQUIVALENT = {"global_stiffness_change": "global_mass_change", "global_mass_change": "global_stiffness_change"}


@dataclass
class Candidate:
    kind: str
    location: tuple
    build: Callable                  # value -> model
    lo: float = 0.0                  # search-variable bounds
    hi: float = 0.0
    log_ref: float | None = None     # value = log_ref * 10**s; None: value = s (relative change)
    param: str = ""                  # parameter that carries the effect in the built model
    compliance: bool = False         # t = 1 / value (support releases), else t = value
    dK: object = None                # direction on the current model's free DOF (sparse) or None
    dM: object = None
    released: tuple = ()             # ((full dof, weight), ...) released DOF (sensors on them move)
    elements: tuple = ()
    dofs: tuple = ()                 # full DOF (springs, masses)
    meta: dict = field(default_factory=dict)
    base: object = None              # the model the candidate changes
    exact: bool = False              # K(t) = K + t dK, M(t) = M + t dM exactly (no model build needed)

    def evaluand(self, value):
        """What :meth:`~skfem_update.objective.WhitenedModalMisfit.evaluate` takes: ``(K, M, base)`` for exact-linear candidates, else the model."""
        if self.exact and self.base is not None and (self.dK is not None or self.dM is not None):
            t = -1.0 if self.n_params == 0 else float(value)
            K, M = self.base.K(), self.base.M()
            if self.dK is not None:
                K = K + t * self.dK
            if self.dM is not None:
                M = M + t * self.dM
            return (K, M, self.base)
        return self.build(value)

    @property
    def n_params(self):
        return N_PARAMS[self.kind]

    @property
    def key(self):
        return (self.kind, tuple(self.location))

    def value(self, s):
        return float(self.log_ref * 10.0 ** s) if self.log_ref is not None else float(s)

    def var(self, value):
        """Search variable of a strength value."""
        if self.log_ref is not None:
            return float(np.log10(max(value, 1e-300) / self.log_ref))
        return float(value)

    def t_of_s(self, s):
        v = self.value(s)
        return 1.0 / v if self.compliance else v

    def s_of_t(self, t):
        """Search variable of a linear strength (clipped to the bounds)."""
        if self.n_params == 0:
            return 0.0
        if self.compliance:
            s = self.hi if t <= 0 else self.var(1.0 / t)
        elif self.log_ref is not None:
            s = self.lo if t <= 0 else self.var(t)
        else:
            s = t
        return float(np.clip(s, self.lo, self.hi))

    def t_bounds(self):
        if self.n_params == 0:
            return -1.0, -1.0
        a, b = self.t_of_s(self.lo), self.t_of_s(self.hi)
        return (min(a, b), max(a, b))

    def s_null(self):
        """Search variable at which the effect vanishes (or comes closest to it)."""
        if self.compliance:
            return self.hi
        if self.log_ref is not None:
            return self.lo
        return 0.0


# ------------------------------------------------------------------ matrices
def full_matrix(model: ParametricModel, which: str) -> sp.csr_matrix:
    """K or M on all DOF (fixed ones included)."""
    key = ("full", which)
    if key in model._cache:
        return model._cache[key]
    r, c, d = [], [], []
    for g in model.groups:
        rr, cc, dd = g.coo(which)
        r.append(rr), c.append(cc), d.append(dd)
    n = model.ndofs_full
    X = sp.coo_matrix((np.concatenate(d), (np.concatenate(r), np.concatenate(c))), shape=(n, n)).tocsr()
    X.sum_duplicates()
    model._cache[key] = X
    return X


def _local_free(model, dofs, L):
    """Sparse free-DOF matrix of local matrix ``L`` (nloc, nloc) on full DOF ``dofs``."""
    f = model.full2free[np.asarray(dofs)]
    keep = np.flatnonzero(f >= 0)
    if keep.size == 0:
        return sp.csr_matrix((model.ndofs, model.ndofs))
    ff = f[keep]
    Ls = L[np.ix_(keep, keep)]
    rr = np.repeat(ff, ff.size)
    cc = np.tile(ff, ff.size)
    return sp.csr_matrix((Ls.ravel(), (rr, cc)), shape=(model.ndofs, model.ndofs))


def _diag_free(model, full_dofs, w):
    f = model.full2free[np.asarray(full_dofs)]
    keep = f >= 0
    return sp.csr_matrix((np.asarray(w, float)[keep], (f[keep], f[keep])), shape=(model.ndofs, model.ndofs))


def _release_direction(model, full_dofs, weights):
    """dK, dM (first order in the compliance t = 1/k) of releasing fixed DOF onto springs k * weights."""
    K, M = full_matrix(model, "K"), full_matrix(model, "M")
    free = model.free
    n = model.ndofs
    dK = sp.csr_matrix((n, n))
    dM = sp.csr_matrix((n, n))
    for j, w in zip(full_dofs, weights):
        b = sp.csr_matrix(K[j][:, free])
        m = sp.csr_matrix(M[j][:, free])
        dK = dK - (b.T @ b) / w
        if m.nnz:
            dM = dM - (b.T @ m + m.T @ b) / w
    return dK.tocsr(), (dM.tocsr() if dM.nnz else None)


def _main(model):
    return model.groups[0]


def element_adjacency(model) -> list:
    """Elements sharing a node with each element (main group's cells)."""
    cells = np.asarray(model.cells)
    by_node: dict = {}
    for e, row in enumerate(cells):
        for n in row:
            by_node.setdefault(int(n), []).append(e)
    adj = []
    for e, row in enumerate(cells):
        s = set()
        for n in row:
            s.update(by_node[int(n)])
        s.discard(e)
        adj.append(sorted(s))
    return adj


def element_sizes(model) -> np.ndarray:
    """Length / area / volume of every element of the main group (1 where unknown)."""
    if model.points is None or model.cells is None:
        return np.ones(_main(model).nelements)
    P, C = np.asarray(model.points, float), np.asarray(model.cells)
    if model.cell_type == "line":
        return np.linalg.norm(P[C[:, 1]] - P[C[:, 0]], axis=1)
    if model.cell_type == "triangle" and P.shape[1] == 2:
        a, b, c = P[C[:, 0]], P[C[:, 1]], P[C[:, 2]]
        return 0.5 * np.abs((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
    if model.cell_type == "tetra":
        a, b, c, d = (P[C[:, k]] for k in range(4))
        return np.abs(np.einsum("ij,ij->i", b - a, np.cross(c - a, d - a))) / 6.0
    return np.ones(C.shape[0])


# ------------------------------------------------------------------ boundary facet sets
def boundary_sets(model):
    """Straight boundary facet sets of a continuum model: list of dict(nodes, weights, normal, where).

    Boundary facets are grouped by outward normal and connectivity; ``weights`` are the nodes'
    tributary lengths (areas) on the set."""
    g = _main(model)
    if not isinstance(g, FormGroup):
        return []
    mesh = g.basis.mesh
    try:
        bf = np.asarray(mesh.boundary_facets())
    except Exception:  # noqa: BLE001
        return []
    P = np.asarray(mesh.p.T, float)
    F = np.asarray(mesh.facets)[:, bf]                     # (nvf, nbf)
    dim = P.shape[1]
    if dim == 2:
        d = P[F[1]] - P[F[0]]
        nrm = np.c_[d[:, 1], -d[:, 0]]
        size = np.linalg.norm(d, axis=1)
    elif dim == 3 and F.shape[0] == 3:
        nrm = np.cross(P[F[1]] - P[F[0]], P[F[2]] - P[F[0]])
        size = 0.5 * np.linalg.norm(nrm, axis=1)
    else:
        return []
    nrm = nrm / np.maximum(np.linalg.norm(nrm, axis=1), 1e-300)[:, None]
    nrm = np.round(np.abs(nrm), 6) * np.sign(np.round(nrm, 6) + 1e-12)   # stable key
    out = []
    keys = {}
    for k, n in enumerate(map(tuple, np.round(nrm, 5))):
        keys.setdefault(n, []).append(k)
    for n, ks in keys.items():
        # connected components of facets sharing a node, each on one plane / line
        ks = list(ks)
        comp = []
        left = set(ks)
        while left:
            st = [left.pop()]
            c = set(st)
            while st:
                a = st.pop()
                na = set(F[:, a])
                for b in list(left):
                    if na & set(F[:, b]):
                        left.discard(b)
                        c.add(b)
                        st.append(b)
            comp.append(sorted(c))
        for c in comp:
            offs = P[F[0, c]] @ np.asarray(n)
            if np.ptp(offs) > 1e-6 * max(1.0, float(np.ptp(P))):
                continue                                    # not on one line / plane
            w: dict = {}
            for a in c:
                for v in F[:, a]:
                    w[int(v)] = w.get(int(v), 0.0) + size[a] / F.shape[0]
            nodes = np.array(sorted(w))
            axis = int(np.argmax(np.abs(n)))
            xyz = "xyz"[axis]
            where = f"{xyz} = {float(np.mean(P[nodes, axis])):.4g}" if np.isclose(abs(n[axis]), 1.0) else \
                f"normal {tuple(float(x) for x in n)}"
            out.append(dict(nodes=nodes, weights=np.array([w[int(v)] for v in nodes]), normal=n, where=where,
                            length=float(size[c].sum())))
    return out


# ------------------------------------------------------------------ the library
def library(model: ParametricModel, kinds, suffix: str = "", with_directions: bool = True,
            only: set | None = None) -> list:
    """Every candidate of ``kinds`` on ``model`` (all supports, all free nodes, all elements,
    boundary facet sets and frame joints).

    ``only`` restricts to candidate keys ``(kind, location)`` (rebuilding chosen effects)."""
    kname = "k_discovered" + suffix
    sname = "discovered_spring" + suffix

    def want(kind, loc):
        return kind in kinds and (only is None or (kind, tuple(loc)) in only)

    need_kd = any(k in kinds for k in ("support_spring", "ground_spring")) and (
        only is None or any(k in ("support_spring", "ground_spring") for k, _ in only))
    Kd = full_matrix(model, "K").diagonal() if need_kd else np.zeros(model.ndofs_full)
    kscale = float(np.mean(np.abs(Kd[Kd != 0]))) if np.any(Kd != 0) else 1.0
    g = _main(model)
    out = []
    if "support_spring" in kinds:
        out += _supports(model, want, Kd, kscale, kname, sname, with_directions)
    out += _node_candidates(model, kinds, want, only, Kd, kscale, suffix, with_directions)
    if isinstance(g, MatrixGroup):
        out += _matrix_parts(model, g, kinds, want, with_directions)
    else:
        out += _elements(model, g, kinds, want, with_directions)
    if "elastic_support" in kinds:
        out += _elastic(model, want, kname, sname, with_directions)
    if "joint_flexibility" in kinds:
        out += _joints(model, want, kname, "discovered_joint" + suffix, with_directions)
    lin_ok = _linear_in_parameters(g) if with_directions else False
    for c in out:
        c.base = model
        c.exact = with_directions and not c.compliance and (
            c.kind in ("ground_spring", "added_mass", "elastic_support") or lin_ok)
    return out


def _supports(model, want, Kd, kscale, kname, sname, with_directions):
    """A point spring at each fixed DOF (the DOF released, t = 1/k)."""
    out = []
    for j in np.flatnonzero(model.fixed):
        node, k = np.argwhere(model.dof_table == j)[0]
        lab = (int(node), model.dof_names[int(k)])
        if not want("support_spring", lab):
            continue
        ref = Kd[j] if Kd[j] > 0 else kscale
        dK, dM = _release_direction(model, [j], [1.0]) if with_directions else (None, None)

        def build(kval, lab=lab, j=int(j)):
            return model.with_released([lab]).with_group(spring_group(sname, [j], k=kval, param=kname))
        out.append(Candidate("support_spring", lab, build, -4.0, 4.0, ref, kname, True, dK, dM,
                             released=((int(j), 1.0),), dofs=(int(j),)))
    return out


def _node_candidates(model, kinds, want, only, Kd, kscale, suffix, with_directions):
    """Point masses (all translations) and grounded springs (per DOF) at the free nodes."""
    kname, mname = "k_discovered" + suffix, "m_discovered" + suffix
    sname, gname = "discovered_spring" + suffix, "discovered_mass" + suffix
    names = model.dof_names
    trans = [d for d in names if d.startswith("u")]
    want_mass = "added_mass" in kinds and (only is None or any(k == "added_mass" for k, _ in only))
    mref = model.total_mass() / max(model.nnodes, 1) if want_mass else 1.0
    nodes_of = range(model.nnodes) if only is None else sorted(
        {int(l[0]) for k, l in only if k in ("added_mass", "ground_spring")})
    out = []
    for node in nodes_of:
        if "added_mass" in kinds and want("added_mass", (node,)):
            dofs = [int(model.dof_table[node, names.index(d)]) for d in trans]
            dofs = [j for j in dofs if j >= 0 and not model.fixed[j]]
            if dofs:
                def build(m, dofs=dofs):
                    return model.with_group(mass_group(gname, [dofs], m, param=mname))
                dM = _diag_free(model, dofs, np.ones(len(dofs))) if with_directions else None
                out.append(Candidate("added_mass", (node,), build, -3.0, 1.5, mref, mname, False, None, dM,
                                     dofs=tuple(dofs)))
        if "ground_spring" not in kinds:
            continue
        for d in names:
            j = int(model.dof_table[node, names.index(d)])
            if j < 0 or model.fixed[j] or not want("ground_spring", (node, d)):
                continue
            ref = Kd[j] if Kd[j] > 0 else kscale

            def build(kval, j=j):
                return model.with_group(spring_group(sname, [j], k=kval, param=kname))
            dK = _diag_free(model, [j], [1.0]) if with_directions else None
            out.append(Candidate("ground_spring", (node, d), build, -4.0, 0.5, ref, kname, False, dK, None,
                                 dofs=(j,)))
    return out


def _linear_in_parameters(g) -> bool:
    """Whether K is linear in E and M linear in rho for the main group (then an element's change is
    exactly ``t`` times its direction). Skeletal members and matrix parts are; forms are checked."""
    if not isinstance(g, FormGroup):
        return True
    key = "_linear_E_rho"
    if key in g.__dict__:
        return g.__dict__[key]
    ok = True
    for which, name in (("K", "E"), ("M", "rho")):
        if name in g.params and which in g.enters(name):
            L1 = g.local(which)
            vals = dict(g._vals(which))
            vals[name] = 2.0 * vals[name]
            L2 = g._eval(which, vals)
            ok &= bool(np.allclose(L2, 2.0 * L1, rtol=1e-10, atol=1e-14 * np.max(np.abs(L1))))
    g.__dict__[key] = ok                   # cached on the (frozen) group
    return ok


def _matrix_parts(model, g, kinds, want, with_directions):
    out = []
    f2 = model.free
    for kind, parts in (("stiffness_change", g.K_parts), ("mass_change", g.M_parts)):
        if kind not in kinds:
            continue
        for p, (name, X) in enumerate(parts.items()):
            if not want(kind, (p,)):
                continue
            fac = float((g.params if kind == "stiffness_change" else g.mass_params)[name][0])
            D = sp.csr_matrix(X)[f2][:, f2] * fac if with_directions else None

            def build(t, name=name, fac=fac):
                return model.with_parameters(**{name: fac * (1.0 + t)})
            lo, hi = (-0.99, 2.0) if kind == "stiffness_change" else (-0.99, 4.0)
            out.append(Candidate(kind, (p,), build, lo, hi, None, name, False,
                                 D if kind == "stiffness_change" else None,
                                 D if kind == "mass_change" else None, meta=dict(part=name)))
    for kind, which in (("global_stiffness_change", "K"), ("global_mass_change", "M")):
        parts = g.K_parts if which == "K" else g.M_parts
        if kind in kinds and parts and want(kind, ()):
            vals = dict(g.params if which == "K" else g.mass_params)

            def build(t, vals=vals, names=tuple(parts)):
                return model.with_parameters(**{n: vals[n] * (1.0 + t) for n in names})
            D = model.K() if which == "K" else model.M()
            out.append(Candidate(kind, (), build, -0.9, 2.0, None, next(iter(parts)), False,
                                 D if which == "K" else None, D if which == "M" else None))
    return out


def _elements(model, g, kinds, want, with_directions):
    out = []
    params = g.params
    ne = g.nelements
    ek = [k for k in ("stiffness_change", "missing_member", "global_stiffness_change") if k in kinds]
    emk = [k for k in ("mass_change", "global_mass_change") if k in kinds]
    LK = LM = None
    if with_directions and (ek or emk):
        if "E" in params and "K" in g.enters("E"):
            LK = g.dlocal("K", "E") * params["E"][:, None, None]
        if "rho" in params and "M" in g.enters("rho"):
            LM = g.dlocal("M", "rho") * g.mass_params["rho"][:, None, None]
    dofs = g.dofs
    needK = with_directions and "missing_member" in kinds
    LKall = g.local("K") if needK else None
    LMall = g.local("M") if needK else None
    for e in range(ne):
        if "stiffness_change" in kinds and "E" in params and want("stiffness_change", (e,)):
            def build(t, e=e):
                E = params["E"].copy()
                E[e] *= 1.0 + t
                return model.with_parameters(E=E, stiffness_only=True)
            dK = _local_free(model, dofs[e], LK[e]) if LK is not None else None
            out.append(Candidate("stiffness_change", (e,), build, -0.99, 2.0, None, "E", False, dK, None,
                                 elements=(e,)))
        if "mass_change" in kinds and "rho" in params and want("mass_change", (e,)):
            def build(t, e=e):
                rho = g.mass_params["rho"].copy()
                rho[e] *= 1.0 + t
                return model.with_parameters(rho=rho)
            dM = _local_free(model, dofs[e], LM[e]) if LM is not None else None
            out.append(Candidate("mass_change", (e,), build, -0.99, 4.0, None, "rho", False, None, dM,
                                 elements=(e,)))
        if "missing_member" in kinds and "A" in params and want("missing_member", (e,)):
            def build(_t=None, e=e):
                kw = {}
                for p in ("A", "I", "Iy", "Iz"):
                    if p in params:
                        v = params[p].copy()
                        v[e] = 0.0
                        kw[p] = v
                return model.with_parameters(**kw)
            dK = _local_free(model, dofs[e], LKall[e]) if needK else None      # at t = -1: removed
            dM = _local_free(model, dofs[e], LMall[e]) if needK else None
            out.append(Candidate("missing_member", (e,), build, 0.0, 0.0, None, "A", False, dK, dM, elements=(e,)))
    if "global_stiffness_change" in kinds and "E" in params and want("global_stiffness_change", ()):
        def build(t):
            return model.with_parameters(E=params["E"] * (1.0 + t), stiffness_only=True)
        dK = None
        if LK is not None:
            dK = _assemble_free(model, dofs, LK)
        out.append(Candidate("global_stiffness_change", (), build, -0.9, 2.0, None, "E", False, dK, None,
                             elements=tuple(range(ne))))
    if "global_mass_change" in kinds and "rho" in params and want("global_mass_change", ()):
        def build(t):
            return model.with_parameters(rho=g.mass_params["rho"] * (1.0 + t))
        dM = _assemble_free(model, dofs, LM) if LM is not None else None
        out.append(Candidate("global_mass_change", (), build, -0.9, 2.0, None, "rho", False, None, dM,
                             elements=tuple(range(ne))))
    return out


def _assemble_free(model, dofs, L):
    ne, nloc = dofs.shape
    rr = np.repeat(dofs, nloc, axis=1).ravel()
    cc = np.tile(dofs, (1, nloc)).ravel()
    X = sp.coo_matrix((L.reshape(-1), (rr, cc)), shape=(model.ndofs_full,) * 2).tocsr()
    return X[model.free][:, model.free].tocsr()


def regional_candidate(model, kind, elements, suffix=""):
    """E (rho) of ``elements`` times (1 + t) (no direction: the screening sums element directions)."""
    g = _main(model)
    el = np.asarray(sorted(elements))
    if kind == "regional_stiffness_change":
        def build(t):
            E = g.params["E"].copy()
            E[el] *= 1.0 + t
            return model.with_parameters(E=E, stiffness_only=True)
        return Candidate(kind, tuple(int(e) for e in el), build, -0.99, 2.0, None, "E", False,
                         elements=tuple(el), base=model)

    def build(t):
        rho = g.mass_params["rho"].copy()
        rho[el] *= 1.0 + t
        return model.with_parameters(rho=rho)
    return Candidate(kind, tuple(int(e) for e in el), build, -0.99, 4.0, None, "rho", False,
                     elements=tuple(el), base=model)


def _edge_group(name, dofs, weights, k, param):
    """One 'element' over ``dofs`` with stiffness k * diag(weights) (one parameter k)."""
    dofs = np.asarray(dofs, dtype=np.int64)[None, :]
    base = np.diag(np.asarray(weights, float))[None]
    return TermGroup(name=name, dofs=dofs, params={param: k},
                     K_terms=(Term(coef=lambda p: p[param], dcoef={param: lambda p: np.ones_like(p[param])},
                                   base=base),))


def _elastic(model, want, kname, sname, with_directions):
    out = []
    trans = [d for d in model.dof_names if d.startswith("u")]
    Kd = full_matrix(model, "K").diagonal()           # (reference stiffness of the supports)
    for bs in boundary_sets(model):
        nodes, w = bs["nodes"], bs["weights"]
        for dset in [[d] for d in trans] + ([trans] if len(trans) > 1 else []):
            dofs, ww = [], []
            for d in dset:
                js = model.dof_table[nodes, model.dof_names.index(d)]
                dofs += [int(j) for j in js]
                ww += list(w)
            dofs, ww = np.array(dofs), np.array(ww)
            fx = model.fixed[dofs]
            if fx.any() and not fx.all():
                continue                                   # partly supported: not one kind of support
            lab = (bs["where"], "+".join(dset))
            if not want("elastic_support", lab):
                continue
            ref = float(np.mean(Kd[dofs] / ww))
            if fx.all():
                labels = [tuple(np.argwhere(model.dof_table == j)[0]) for j in dofs]
                labels = [(int(n), model.dof_names[int(k)]) for n, k in labels]

                def build(kval, labels=labels, dofs=dofs, ww=ww):
                    return model.with_released(labels).with_group(_edge_group(sname, dofs, ww, kval, kname))
                dK, dM = _release_direction(model, dofs, ww) if with_directions else (None, None)
                out.append(Candidate("elastic_support", lab, build, -4.0, 4.0, ref, kname, True, dK, dM,
                                     released=tuple(zip(map(int, dofs), map(float, ww))), dofs=tuple(map(int, dofs)),
                                     meta=dict(nodes=nodes, fixed=True, directions=dset, where=bs["where"])))
            else:
                def build(kval, dofs=dofs, ww=ww):
                    return model.with_group(_edge_group(sname, dofs, ww, kval, kname))
                dK = _diag_free(model, dofs, ww) if with_directions else None
                out.append(Candidate("elastic_support", lab, build, -5.0, 1.0, ref, kname, False, dK, None,
                                     dofs=tuple(map(int, dofs)),
                                     meta=dict(nodes=nodes, fixed=False, directions=dset, where=bs["where"])))
    return out


def joint_sites(model) -> list:
    """(node, element) of every joint a frame's members can be released at: nodes with free
    rotations where two or more members of the main group meet (one site per member; at a node of
    exactly two members releasing either is the same effect, so only the first is listed)."""
    rot = [i for i, d in enumerate(model.dof_names) if d.startswith("r")]
    g = _main(model)
    if not rot or model.cells is None or model.cell_type != "line" or not isinstance(g, TermGroup):
        return []
    cells = np.asarray(model.cells)
    out = []
    for n in range(model.nnodes):
        js = model.dof_table[n, rot]
        if np.any(js < 0) or np.any(model.fixed[js]):
            continue
        els = [int(e) for e in np.flatnonzero((cells == n).any(axis=1))
               if np.isin(js, g.dofs[e]).all()]          # (a member released there already is not)
        if len(els) >= 2:
            out += [(n, e) for e in (els[:1] if len(els) == 2 else els)]
    return out


def _joint_direction(model, node, element):
    """(dK, dM, reference stiffness) of releasing ``element``'s end rotations at ``node`` (first order
    in the compliance 1/k)."""
    g = _main(model)
    rot = [i for i, d in enumerate(model.dof_names) if d.startswith("r")]
    dofs = np.asarray(g.dofs[element])
    LK, LM = g.local("K")[element], g.local("M")[element]
    f = model.full2free[dofs]
    keep = f >= 0
    n = model.ndofs
    dK, dM = sp.csr_matrix((n, n)), sp.csr_matrix((n, n))
    ref = []
    for j in model.dof_table[node, rot]:
        i = int(np.flatnonzero(dofs == j)[0])
        gk = sp.csr_matrix((LK[i][keep], (f[keep], np.zeros(keep.sum(), int))), shape=(n, 1))
        gm = sp.csr_matrix((LM[i][keep], (f[keep], np.zeros(keep.sum(), int))), shape=(n, 1))
        dK = dK - gk @ gk.T
        if gm.nnz:
            dM = dM - (gk @ gm.T + gm @ gk.T)
        ref.append(abs(LK[i, i]))
    return dK.tocsr(), (dM.tocsr() if dM.nnz else None), float(np.mean(ref)) or 1.0


def _joints(model, want, kname, gname, with_directions):
    out = []
    for node, e in joint_sites(model):
        if not want("joint_flexibility", (node, e)):
            continue
        dK, dM, ref = _joint_direction(model, node, e)
        if not with_directions:
            dK = dM = None

        def build(kval, node=node, e=e):
            return with_joint_release(model, node, e, kval, param=kname, name=gname)
        out.append(Candidate("joint_flexibility", (node, e), build, -4.0, 4.0, ref, kname, True, dK, dM,
                             elements=(e,), meta=dict(node=node, element=e)))
    return out
