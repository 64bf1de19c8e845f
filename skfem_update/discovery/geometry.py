"""What discovery adds to the model's geometry (:mod:`skfem_update.model.geometry`: centroids,
measures, the element graph): full matrices, plane boundary sets, frame joints, and patch shape
tests (connectivity, whether a point lies inside a patch).

Everything here is computed once per model and cached on it (:meth:`ParametricModel.cached`); the
element graph is a sparse matrix (elements sharing a node), so the helpers scale to 1e5 elements.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Iterable

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike

from ..model.geometry import element_centroids, element_graph, element_measures
from ..model.parametric import FormGroup, TermGroup

if TYPE_CHECKING:
    from ..model.parametric import ParametricModel

__all__ = ["full_matrix", "element_graph", "element_adjacency", "element_sizes", "element_centroids",
           "boundary_sets", "joint_sites", "connected", "components", "inside_patch", "patch_centre"]


def full_matrix(model: ParametricModel, which: str) -> sp.csr_matrix:
    """K or M on all DOF (fixed ones included), cached on the model."""
    def build() -> sp.csr_matrix:
        r, c, d = [], [], []
        for g in model.groups:
            rr, cc, dd = g.coo(which)
            r.append(rr), c.append(cc), d.append(dd)
        n = model.ndofs_full
        X = sp.coo_matrix((np.concatenate(d), (np.concatenate(r), np.concatenate(c))), shape=(n, n)).tocsr()
        X.sum_duplicates()
        return X
    return model.cached(("full", which), build)


def element_adjacency(model: ParametricModel) -> list:
    """Elements sharing a node with each element (main group's cells), as sorted lists."""
    A = element_graph(model)
    return [A.indices[A.indptr[e]:A.indptr[e + 1]].tolist() for e in range(A.shape[0])]


def element_sizes(model: ParametricModel) -> np.ndarray:
    """Length / area / volume of every element of the main group
    (:func:`skfem_update.model.geometry.element_measures`; 1 where the mesh gives none)."""
    m = element_measures(model)
    return np.ones(model.groups[0].nelements) if m is None else m


# ------------------------------------------------------------------ patches
def components(model: ParametricModel, elements: Iterable[int]) -> list:
    """Connected components (through shared nodes) of a set of elements: list of sorted arrays."""
    from scipy.sparse.csgraph import connected_components
    els = np.asarray(sorted(int(e) for e in elements), dtype=np.int64)
    if els.size == 0:
        return []
    A = element_graph(model)[els][:, els]
    n, lab = connected_components(A, directed=False)
    return [els[lab == i] for i in range(n)]


def connected(model: ParametricModel, elements: Iterable[int]) -> bool:
    """Whether the elements form one patch (connected through shared nodes)."""
    return len(components(model, elements)) <= 1


def inside_patch(model: ParametricModel, elements: ArrayLike, point: ArrayLike, tol: float = 1e-9) -> bool:
    """Whether ``point`` lies in (or on the boundary of) one of the cells ``elements``."""
    P, C = np.asarray(model.points, float), np.asarray(model.cells)[np.asarray(elements, dtype=np.int64)]
    x = np.asarray(point, float)
    if model.cell_type == "line":
        a, b = P[C[:, 0]], P[C[:, 1]]
        d = b - a
        s = np.einsum("ij,ij->i", x - a, d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-300)
        dist = np.linalg.norm(a + s[:, None] * d - x, axis=1)
        return bool(np.any((s >= -tol) & (s <= 1 + tol) & (dist <= tol * (1 + np.linalg.norm(d, axis=1)))))
    if C.shape[1] != P.shape[1] + 1:
        return _inside_hulls(P, C, x, tol)
    T = np.transpose(P[C[:, 1:]] - P[C[:, :1]], (0, 2, 1))  # (ne, dim, dim): columns are edges
    try:
        lam = np.linalg.solve(T, (x - P[C[:, 0]])[:, :, None])[:, :, 0]
    except np.linalg.LinAlgError:
        return False
    bary = np.c_[1.0 - lam.sum(axis=1), lam]
    return bool(np.any(np.all(bary >= -tol, axis=1)))


def _inside_hulls(P, C, x, tol):
    """Whether ``x`` lies in the convex hull of the nodes of one of the cells ``C`` (quadrilaterals,
    hexahedra, quadratic simplices: cells with straight edges and plane faces are their nodes'
    hull). Only the cells whose bounding box holds ``x`` are tested, each by a triangulation of its
    nodes (no node order assumed)."""
    from scipy.spatial import Delaunay, QhullError
    X = P[C]                                                # (ne, nv, dim)
    lo, hi = X.min(axis=1), X.max(axis=1)
    pad = tol * (1.0 + np.abs(hi - lo).max(axis=1, keepdims=True))
    for e in np.flatnonzero(np.all((x >= lo - pad) & (x <= hi + pad), axis=1)):
        try:
            tri = Delaunay(X[e])
        except (QhullError, ValueError):
            continue
        if tri.find_simplex(x, tol=tol) >= 0:
            return True
    return False


def patch_centre(model: ParametricModel, elements: Iterable[int]) -> tuple[np.ndarray, bool]:
    """(centre, is_centroid): the volume-weighted centroid of a patch when it lies inside the patch,
    else the centroid of the patch element nearest to it (a point of the patch)."""
    els = np.asarray(sorted(int(e) for e in elements), dtype=np.int64)
    sz = element_sizes(model)[els]
    cen = element_centroids(model)[els]
    c = (cen * sz[:, None]).sum(axis=0) / max(float(sz.sum()), 1e-300)
    if inside_patch(model, els, c):
        return c, True
    return cen[int(np.argmin(np.linalg.norm(cen - c, axis=1)))], False


# ------------------------------------------------------------------ boundary facet sets
def boundary_sets(model: ParametricModel) -> list[dict]:
    """Plane boundary facet sets of a continuum model: list of dict(nodes, weights, normal, where,
    length, facets).

    Boundary facets are oriented outward (away from their element: the vertex order of a facet is
    arbitrary), grouped by normal and plane offset and split into connected components (facets
    sharing a node); each component is one set. ``weights`` are the nodes' tributary lengths
    (areas) on the set, ``length`` its total length (area), ``facets`` (nvf, nf) its facets'
    vertices (for the consistent spring matrix); ``where`` names the plane (``"x = 0"``), with the
    set's centre added when one plane holds several sets. Cached on the model."""
    return model.cached(("geometry", "boundary_sets"), lambda: _boundary_sets(model))


def _boundary_sets(model):
    g = model.groups[0]
    if not isinstance(g, FormGroup):
        return []
    mesh = g.basis.mesh
    P = np.asarray(mesh.p.T, float)
    dim = P.shape[1]
    bf = np.asarray(mesh.boundary_facets())
    F = np.asarray(mesh.facets)[:, bf]                     # (nvf, nbf)
    quads = dim == 3 and F.shape[0] == 4                   # hexahedra: planar quadrilateral facets
    if bf.size == 0 or not (F.shape[0] == dim or quads) or dim not in (2, 3):
        return []
    nrm, size = _facet_normals(P, F)
    away = P[F].mean(axis=0) - P[np.asarray(mesh.t)[:, np.asarray(mesh.f2t)[0, bf]]].mean(axis=0)
    nrm = np.where((np.einsum("ij,ij->i", nrm, away) < 0)[:, None], -nrm, nrm)
    nrm = np.round(nrm, 5) + 0.0                           # (+ 0.0: no negative zeros in the keys)
    tol = 1e-6 * max(float(np.ptp(P, axis=0).max()), 1e-300)
    offs = np.round(np.einsum("ij,ij->i", P[F[0]], nrm) / tol).astype(np.int64)
    groups: dict = {}
    for k in range(bf.size):
        groups.setdefault((tuple(nrm[k]), int(offs[k])), []).append(k)
    out = []
    # DOF nodes beyond the vertices (P2, ...) or facets that are not simplices: the basis's own matrix
    higher = model.nnodes > P.shape[0] or quads
    for (n, _), ks in sorted(groups.items()):
        for c in _facet_components(F[:, ks]):
            b = _facet_set(P, F[:, np.asarray(ks)[c]], size[np.asarray(ks)[c]], n)
            if higher:
                b = _higher_order_set(model, b, bf[np.asarray(ks)[c]])
            out.append(b)
    names = [b["where"] for b in out]
    for b in out:
        if names.count(b["where"]) > 1:                   # several sets on one plane: add the centre
            b["where"] += f" around ({', '.join(f'{x:.3g}' for x in b['centre'])})"
    return out


def _facet_normals(P, F):
    if P.shape[1] == 2:
        d = P[F[1]] - P[F[0]]
        nrm, size = np.c_[d[:, 1], -d[:, 0]], np.linalg.norm(d, axis=1)
    else:
        nrm = np.cross(P[F[1]] - P[F[0]], P[F[2]] - P[F[0]])
        size = 0.5 * np.linalg.norm(nrm, axis=1)
    return nrm / np.maximum(np.linalg.norm(nrm, axis=1), 1e-300)[:, None], size


def _facet_set(P, Fc, size, n):
    # (bincount: np.add.at with a broadcast value array read garbage in numpy 2.4)
    w = np.bincount(Fc.ravel(), weights=np.tile(size / Fc.shape[0], Fc.shape[0]), minlength=P.shape[0])
    nodes = np.flatnonzero(w > 0)
    axis = int(np.argmax(np.abs(n)))
    where = (f"{'xyz'[axis]} = {float(np.mean(P[nodes, axis])):.4g}" if np.isclose(abs(n[axis]), 1.0)
             else f"normal ({', '.join(f'{x:.3g}' for x in n)})")
    return dict(nodes=nodes, weights=w[nodes], normal=n, where=where, length=float(size.sum()),
                centre=(w[nodes] @ P[nodes]) / w[nodes].sum(), facets=Fc, facet_sizes=size)


def _higher_order_set(model, b, facets):
    """The set ``b`` on a higher-order element or on quadrilateral facets: every DOF node on its
    facets (edge midpoints, facet nodes), with the consistent matrix ``int N_i N_j`` of the basis's
    own shape functions on the facets (scikit-fem's facet assembly; ``"consistent"`` in the set),
    its row sums as the weights and its sum as the length (area). The vertices-only set would
    leave the other nodes of a released boundary fixed."""
    import skfem
    from skfem import BilinearForm
    from skfem.helpers import dot

    basis = model.groups[0].basis
    fb = skfem.FacetBasis(basis.mesh, basis.elem, facets=np.asarray(facets, dtype=np.int64))
    S = sp.csr_matrix(BilinearForm(lambda u, v, w: dot(u, v)).assemble(fb))
    # the facet elements' other nodes enter the pattern with (rounding-level) zeros: drop them
    S.data[np.abs(S.data) <= 1e-12 * float(np.max(np.abs(S.data), initial=0.0))] = 0.0
    S.eliminate_zeros()
    first = model.dof_names.index(next(d for d in model.dof_names if d.startswith("u")))
    col = model.dof_table[:, first]                        # one translation: the scalar pattern
    hit = np.flatnonzero(np.diff(S.indptr) > 0)
    nodes = np.flatnonzero(np.isin(col, hit) & (col >= 0))
    C = S[col[nodes]][:, col[nodes]].tocsr()
    w = np.asarray(C.sum(axis=1)).ravel()
    return dict(b, nodes=nodes, weights=w, consistent=C, length=float(C.sum()),
                centre=(np.abs(w) @ model.points[nodes]) / np.abs(w).sum())


def _facet_components(F):
    """Connected components (facets sharing a node) of the facets ``F`` (nvf, nf): list of index arrays."""
    from scipy.sparse.csgraph import connected_components
    nvf, nf = F.shape
    _, inv = np.unique(F.ravel(), return_inverse=True)
    inc = sp.csr_matrix((np.ones(F.size), (np.tile(np.arange(nf), nvf), inv)), shape=(nf, int(inv.max()) + 1))
    ncomp, lab = connected_components(inc @ inc.T, directed=False)
    return [np.flatnonzero(lab == i) for i in range(ncomp)]


def consistent_matrix(bs) -> sp.csr_matrix:
    """Consistent (``int N_i N_j``) matrix of a boundary set over its nodes, sparse (P1 facets:
    segment ``L/6 [[2, 1], [1, 2]]``, triangle ``A/12 (1 + delta_ij)``); its row sums are the
    lumped weights. Higher-order elements: the basis's own (kept in the set by
    :func:`boundary_sets`)."""
    if "consistent" in bs:
        return bs["consistent"]
    nodes, Fc, size = bs["nodes"], bs["facets"], bs["facet_sizes"]
    nv = Fc.shape[0]
    loc = (np.ones((nv, nv)) + np.eye(nv)) / (nv * (nv + 1))
    pos = np.searchsorted(nodes, Fc)                        # (nv, nf)
    r = np.concatenate([pos[a] for a in range(nv) for b in range(nv)])
    c = np.concatenate([pos[b] for a in range(nv) for b in range(nv)])
    v = np.concatenate([loc[a, b] * size for a in range(nv) for b in range(nv)])
    return sp.csr_matrix((v, (r, c)), shape=(nodes.size, nodes.size))


# ------------------------------------------------------------------ frames
def joint_sites(model: ParametricModel) -> list:
    """(node, element) of every joint a frame's members can be released at: nodes with free
    rotations where two or more members of the main group meet (one site per member; at a node of
    exactly two members releasing either is the same effect, so only the first is listed)."""
    rot = [i for i, d in enumerate(model.dof_names) if d.startswith("r")]
    g = model.groups[0]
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
