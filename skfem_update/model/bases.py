"""What a model needs to know about any scikit-fem cell basis: DOF labels, element geometry, sub-bases.

* :func:`dof_sites` labels every global DOF of a basis, whatever its element: the vertex DOF of
  Lagrange, Hermite, Morley or Argyris elements, and the edge, facet and interior DOF of higher-order
  and non-nodal elements (P2 midside values, Morley's edge normal slopes, bubbles). Every DOF gets a
  *site* (a point: a mesh vertex, or the DOF's location on its edge, facet or element) and a name, so
  a model addresses it as ``(site, name)`` like the nodes of a skeletal model.
* :func:`degenerate_elements` finds elements of zero or folded measure before any form is evaluated
  on them (scikit-fem integrates with ``|det J|``, so they would give NaN or wrong matrices silently).
* :func:`sub_basis` and :func:`element_fields` evaluate forms on a few elements of a basis with the
  basis's own quadrature, mapping and DOF numbering (probing a form, re-evaluating changed elements).

Names
-----
scikit-fem names local DOF ``u`` (scalar), ``u^1``, ``u^2``, ``u^3`` (vector components) with
derivative suffixes (``u_x``, ``u_xy``, ``u_n``: Hermite, Argyris, Morley). Here: vector components are
``"ux"``, ``"uy"``, ``"uz"``; a scalar value is ``"ux"``, except for an element with derivative DOF
(a C1 plate element: Morley, Argyris, Hermite) on a 2D mesh, whose value is the transverse deflection
``"uz"``; a derivative is ``"d<value>/d<suffix>"`` (``"duz/dn"``, ``"duz/dxx"``); a bubble (``NA``) is
``"bubble"``. ``names={"u": "w"}`` in :func:`dof_sites` renames a value (its derivatives follow).
Names starting with ``"u"`` are translations (sensors, added masses); derivative names are not.
"""
from __future__ import annotations

import re
from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from skfem import CellBasis

__all__ = ["BasisSpec", "DofSites", "degenerate_elements", "dof_sites", "element_fields", "sub_basis"]

_COMPONENTS = ("ux", "uy", "uz")
_NAME = re.compile(r"u(?:\^(\d+))?(?:_([a-z]+))?")
KINDS = ("vertex", "edge", "facet", "element")


class DofSites:
    """Labels of every DOF of a basis (see :func:`dof_sites`).

    Attributes
    ----------
    table : ndarray of int64 (nsites, len(names))
        Global DOF of (site, name); -1 where a site has no such DOF.
    names : tuple of str
    points : ndarray (nsites, dim)
        Site coordinates: mesh vertices first (site v = vertex v), then DOF locations.
    kind : ndarray of int8 (nsites,)
        Index into ``("vertex", "edge", "facet", "element")``.
    entity : ndarray of int64 (nsites,)
        Vertex, edge, facet or element index of the site in the mesh.
    """

    def __init__(self, table, names, points, kind, entity):
        self.table, self.names, self.points, self.kind, self.entity = table, tuple(names), points, kind, entity

    def describe(self, site: int) -> str:
        """Words for a site: ``"vertex 3"``, ``"facet 12"``, ``"element 5"``."""
        return f"{KINDS[int(self.kind[site])]} {int(self.entity[site])}"


def _model_names(sknames, dim: int, names: Mapping[str, str] | None) -> list:
    """Model names for scikit-fem's local DOF names (see the module notes)."""
    parsed = [_NAME.fullmatch(s) if isinstance(s, str) else None for s in sknames]
    has_value = any(m is not None and m.group(2) is None for m in parsed)
    has_deriv = has_value and any(m is not None and m.group(2) is not None for m in parsed)
    vector = any(m is not None and m.group(1) is not None for m in parsed)
    scalar = "uz" if (has_deriv and not vector and dim == 2) else "ux"
    out = []
    for s, m in zip(sknames, parsed, strict=False):
        if m is None or (m.group(2) is not None and not has_value):
            out.append("bubble" if s == "NA" else str(s))
            continue
        base = "u" if m.group(1) is None else f"u^{m.group(1)}"
        comp = int(m.group(1)) - 1 if m.group(1) else None
        value = scalar if comp is None else (_COMPONENTS[comp] if comp < 3 else f"u{comp + 1}")
        value = (names or {}).get(base, value)
        out.append(value if m.group(2) is None else f"d{value}/d{m.group(2)}")
    return out


def _slices(basis, names):
    """(kind, global DOF (nslots, nentities), model names of the slots) for vertex, edge, facet and
    interior DOF (scikit-fem's numbering order)."""
    arrays = (basis.nodal_dofs, basis.edge_dofs, basis.facet_dofs, basis.interior_dofs)
    counts = [a.shape[0] if a.size else 0 for a in arrays]
    sk = list(getattr(basis.elem, "dofnames", []) or [])
    if len(sk) != sum(counts):
        sk = [f"dof{k}" for k in range(sum(counts))]
    model = _model_names(sk, basis.mesh.p.shape[0], names)
    cuts = np.cumsum([0] + counts)
    return [(k, np.asarray(arrays[k]), model[cuts[k]:cuts[k + 1]]) for k in range(4) if counts[k]]


def _entity_centres(mesh, kind: int) -> np.ndarray:
    ent = (None, getattr(mesh, "edges", None), mesh.facets, mesh.t)[kind]
    return mesh.p[:, ent].mean(axis=1).T


def _site_points(basis, kind, arr, first, per):
    """Coordinates of the sites of one entity kind: the DOF location of each site's first DOF."""
    centres = np.repeat(_entity_centres(basis.mesh, kind), per, axis=0)
    locs = getattr(basis, "doflocs", None)
    if locs is None or locs.shape[1] != basis.N:
        return centres
    P = locs[:, arr[first].T.reshape(-1)].T
    bad = ~np.all(np.isfinite(P), axis=1)                         # bubbles have no location
    P[bad] = centres[bad]
    return P


def dof_sites(basis, names: Mapping[str, str] | None = None) -> DofSites:
    """Sites and names of every DOF of a scikit-fem cell basis.

    Parameters
    ----------
    basis : skfem.CellBasis
    names : mapping, optional
        scikit-fem value name -> model name, e.g. ``{"u": "w"}`` (derivative names follow).

    Returns
    -------
    DofSites
        Sites ``0 .. nvertices-1`` are the mesh vertices (columns of ``mesh.p``). Edge, facet and
        interior DOF follow, one site per entity and DOF location: a P2 edge's components share a
        site, a P3 edge has two. A site's point is its DOF location (``basis.doflocs``), or the
        entity's centre when scikit-fem gives none.

    Examples
    --------
    >>> import skfem
    >>> b = skfem.Basis(skfem.MeshTri(), skfem.ElementTriMorley())
    >>> s = dof_sites(b)
    >>> s.names, s.table.shape, s.describe(4)
    (('uz', 'duz/dn'), (9, 2), 'facet 0')
    """
    mesh = basis.mesh
    pieces = _slices(basis, names)
    all_names = list(dict.fromkeys(n for _, _, mn in pieces for n in mn))
    col = {n: i for i, n in enumerate(all_names)}
    nv = mesh.p.shape[1]
    layout, nsite = [], nv
    for k, arr, mn in pieces:
        occ = [mn[:s].count(mn[s]) for s in range(len(mn))]       # a repeated name: another site
        if k == 0 and max(occ) > 0:
            raise ValueError(f"element {type(basis.elem).__name__} repeats a vertex DOF name: {mn}")
        per = max(occ) + 1
        base = 0 if k == 0 else nsite
        layout.append((k, arr, mn, occ, per, base))
        nsite += 0 if k == 0 else arr.shape[1] * per
    table = -np.ones((nsite, len(all_names)), dtype=np.int64)
    pts, kinds, ents = [mesh.p.T], [np.zeros(nv, dtype=np.int8)], [np.arange(nv)]
    for k, arr, mn, occ, per, base in layout:
        nent = arr.shape[1]
        for s, nm in enumerate(mn):
            table[base + np.arange(nent) * per + occ[s], col[nm]] = arr[s]
        if k == 0:
            continue
        first = [occ.index(o) for o in range(per)]
        pts.append(_site_points(basis, k, arr, first, per))
        kinds.append(np.full(nent * per, k, dtype=np.int8))
        ents.append(np.repeat(np.arange(nent), per))
    return DofSites(table, all_names, np.vstack(pts), np.concatenate(kinds), np.concatenate(ents))


def degenerate_elements(basis, rtol: float = 1e-10) -> tuple:
    """Elements of zero or folded measure: (zero, folded) index arrays (basis element numbering).

    ``zero``: measure <= ``rtol`` h^d (h the element's longest vertex distance, d the mesh dimension),
    e.g. a triangle with collinear vertices. ``folded``: the Jacobian determinant changes sign between
    quadrature points (an inverted corner of a quadrilateral or hexahedron, a tangled curved element).
    A consistently negative determinant (clockwise vertex order) is not an error: scikit-fem
    integrates with ``|det J|`` and the element matrices are right.
    """
    mesh = basis.mesh
    tind = basis.tind
    t = mesh.t if tind is None else mesh.t[:, tind]
    P = mesh.p[:, t]                                              # (dim, nverts, ne)
    d = P.shape[0]
    h2 = np.zeros(t.shape[1])
    for a in range(t.shape[0]):
        for b in range(a + 1, t.shape[0]):
            h2 = np.maximum(h2, np.sum((P[:, a] - P[:, b]) ** 2, axis=0))
    measure = np.sum(basis.dx, axis=1)
    zero = np.flatnonzero(~(measure > rtol * h2 ** (d / 2)))
    folded = np.zeros(0, dtype=np.int64)
    try:
        det = basis.mapping.detDF(basis.X, tind=tind)
        det = np.broadcast_to(det, basis.dx.shape)
        folded = np.flatnonzero((np.min(det, axis=1) < 0) & (np.max(det, axis=1) > 0))
    except (AttributeError, TypeError, ValueError):
        pass
    return zero, np.setdiff1d(folded, zero)


class BasisSpec:
    """A cell basis without its basis functions: what evaluating forms on chosen elements needs.

    scikit-fem's ``CellBasis`` holds every basis function and its derivatives at every quadrature
    point (for P1 vector tetrahedra about four times the memory of the element stiffness matrices).
    A model built with ``from_forms(..., keep_basis=False)`` holds this instead and builds
    :func:`sub_basis` objects on chunks of elements when it evaluates a form again.

    Attributes: ``mesh``, ``elem``, ``mapping``, ``X``, ``W``, ``dofs``, ``tind``, ``nelems``, ``N``,
    ``Nbfun``, ``element_dofs``, ``nodal_dofs``, ``facet_dofs``, ``edge_dofs``, ``interior_dofs``
    (those of the basis it was made from).
    """

    def __init__(self, basis):
        for a in ("mesh", "elem", "mapping", "X", "W", "dofs", "tind", "nelems", "N", "Nbfun", "element_dofs",
                  "nodal_dofs", "facet_dofs", "edge_dofs", "interior_dofs"):
            setattr(self, a, getattr(basis, a))

    def full(self) -> CellBasis:
        """The CellBasis again (basis functions recomputed)."""
        from skfem import CellBasis

        return CellBasis(self.mesh, self.elem, mapping=self.mapping, quadrature=(self.X, self.W),
                         elements=self.tind, dofs=self.dofs)


def sub_basis(basis, elements: np.ndarray) -> CellBasis:
    """A CellBasis on ``elements`` (indices into ``basis``'s elements) with ``basis``'s element,
    mapping, quadrature and DOF numbering: forms evaluated on it give exactly the rows of the
    full evaluation."""
    from skfem import CellBasis

    tind = np.asarray(elements, dtype=np.int64)
    if basis.tind is not None:
        tind = np.asarray(basis.tind)[tind]
    return CellBasis(basis.mesh, basis.elem, mapping=basis.mapping, quadrature=(basis.X, basis.W),
                     elements=tind, dofs=basis.dofs, disable_doflocs=True)


def element_fields(values: Mapping[str, np.ndarray], nqp: int, complex_name: str | None = None,
                   h: float = 0.0) -> dict:
    """Piecewise-constant fields at the quadrature points, (ne, nqp) each, for ``form.elemental``:
    ``w.<name>`` equals the element's value at every point (what a P0 interpolation gives, for any
    mesh type). ``complex_name`` gets ``+ 1j h`` and all fields become complex (complex step)."""
    out = {}
    for k, v in values.items():
        v = np.asarray(v, dtype=complex if complex_name is not None else float)
        if k == complex_name:
            v = v + 1j * h
        out[k] = np.repeat(v[:, None], nqp, axis=1)
    return out
