"""Element geometry of a model's mesh: centroids, measures and the element graph, computed once.

Every user of element geometry (region localization, discovery's patches, the reports' maps and
bar charts) asks here; the values are cached on the model under ``("geometry", ...)`` keys
(:meth:`~skfem_update.model.parametric.ParametricModel.cached`) and kept by
:meth:`~skfem_update.model.parametric.ParametricModel.with_parameters` (the same mesh).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

if TYPE_CHECKING:
    from .parametric import ParametricModel

__all__ = ["cell_measures", "element_centroids", "element_measures", "element_graph", "MeshAdjacency"]


def cell_measures(points: np.ndarray, cells: np.ndarray, cell_type: str | None) -> np.ndarray | None:
    """Length, area or volume of every cell: exact for lines, triangles (in 2D or 3D), quads (two
    triangles of the cyclic vertex order) and tetrahedra; the bounding box for hexahedra (exact for
    axis-aligned cells, scikit-fem's and VTK's vertex orders differ); None for other cell types.

    Examples
    --------
    >>> P = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    >>> cell_measures(P, np.array([[0, 1, 2]]), "triangle").tolist()
    [0.5]
    >>> cell_measures(P, np.array([[0, 1, 3, 2]]), "quad").tolist()
    [1.0]
    """
    P = np.asarray(points, dtype=float)
    if P.shape[1] < 3:
        P = np.hstack([P, np.zeros((P.shape[0], 3 - P.shape[1]))])
    X = P[np.asarray(cells)]
    if cell_type == "line":
        return np.linalg.norm(X[:, 1] - X[:, 0], axis=1)
    tri = lambda a, b, c: 0.5 * np.linalg.norm(np.cross(X[:, b] - X[:, a], X[:, c] - X[:, a]), axis=1)
    if cell_type == "triangle":
        return tri(0, 1, 2)
    if cell_type == "quad":
        return tri(0, 1, 2) + tri(0, 2, 3)
    if cell_type == "tetra":
        d = X[:, 1:4] - X[:, :1]
        return np.abs(np.einsum("ij,ij->i", d[:, 0], np.cross(d[:, 1], d[:, 2]))) / 6.0
    if cell_type == "hexahedron":
        ext = X.max(axis=1) - X.min(axis=1)
        ext = ext[:, np.max(ext, axis=0) > 0]
        return np.prod(ext, axis=1)
    return None


def element_measures(model: ParametricModel) -> np.ndarray | None:
    """:func:`cell_measures` of the model's drawing cells (its main group's elements), cached; None
    when the model has no mesh or the cell type has no measure here."""
    if model.points is None or model.cells is None:
        return None
    return model.cached(("geometry", "measures"),
                        lambda: cell_measures(model.points, model.cells, model.cell_type))


def element_centroids(model: ParametricModel) -> np.ndarray:
    """Centroids (vertex means) of the model's drawing cells, cached.

    Raises
    ------
    ValueError
        If the model has no element coordinates (``points`` and ``cells``).
    """
    if model.points is None or model.cells is None:
        raise ValueError("element centroids need element coordinates (model.points and model.cells)")
    return model.cached(("geometry", "centroids"),
                        lambda: np.asarray(model.points, float)[np.asarray(model.cells)].mean(axis=1))


def element_graph(model: ParametricModel) -> sp.csr_matrix:
    """Element adjacency of the drawing cells (elements sharing a node; no self loops), 0/1 CSR, cached."""
    def build() -> sp.csr_matrix:
        C = np.asarray(model.cells)
        ne = C.shape[0]
        inc = sp.csr_matrix((np.ones(C.size), (np.repeat(np.arange(ne), C.shape[1]), C.ravel())),
                            shape=(ne, int(C.max()) + 1))
        A = (inc @ inc.T).tocsr()
        A.setdiag(0)
        A.eliminate_zeros()
        A.data[:] = 1.0
        return A
    return model.cached(("geometry", "element_graph"), build)


class MeshAdjacency:
    """Node- and facet-sharing neighbourhoods of the elements of a mesh (``cells``: (n_elements,
    n_vertices)): the rings the region search grows and moves its regions by, and the rings the
    identifiability analysis compares a region with (one graph for both)."""

    #: vertices of a facet (an edge in 2D, a face in 3D) of each cell type
    FACET_VERTICES = {"triangle": 2, "quad": 2, "tetra": 3, "hexahedron": 4}

    def __init__(self, cells: np.ndarray, n_nodes: int | None = None, cell_type: str | None = None):
        self.cells = np.asarray(cells, dtype=np.int64)
        self.n_nodes = int(self.cells.max()) + 1 if n_nodes is None else int(n_nodes)
        nv = self.cells.shape[1]
        self.facet_vertices = self.FACET_VERTICES.get(cell_type, nv - 1 if nv <= 4 else nv // 2)

    @property
    def n_elements(self) -> int:
        return int(self.cells.shape[0])

    def grow_facets(self, mask: np.ndarray, rings: int = 1, facet_vertices: int | None = None) -> np.ndarray:
        """Boolean mask of ``mask`` grown by ``rings`` layers of elements sharing a facet (at least
        ``facet_vertices`` vertices; default :data:`FACET_VERTICES` of the cell type, else that of a
        simplex). A thinner shell than :meth:`grow`: in a tet mesh a node ring holds ~10x the
        elements of a facet ring."""
        G = self.facet_graph(facet_vertices)
        sel = np.asarray(mask, dtype=bool).copy()
        for _ in range(int(rings)):
            sel |= np.asarray(G @ sel.astype(float)).ravel() > 0
        return sel

    def facet_graph(self, facet_vertices: int | None = None) -> sp.csr_matrix:
        """Element adjacency (sparse CSR, n_elements x n_elements, the diagonal included) through
        facets of at least ``facet_vertices`` vertices (default: :data:`FACET_VERTICES`); kept."""
        nv = self.cells.shape[1]
        fv = self.facet_vertices if facet_vertices is None else int(facet_vertices)
        if not hasattr(self, "_facet_graph") or self._facet_graph[0] != fv:
            rows = np.repeat(np.arange(self.n_elements), nv)
            E2N = sp.csr_matrix((np.ones(rows.size), (rows, self.cells.ravel())), shape=(self.n_elements, self.n_nodes))
            G = (E2N @ E2N.T).tocsr()
            G.data = (G.data >= fv).astype(float)
            G.eliminate_zeros()
            self._facet_graph = (fv, G)
        return self._facet_graph[1]

    def grow(self, mask: np.ndarray, rings: int = 1) -> np.ndarray:
        """Boolean mask of ``mask`` grown by ``rings`` layers of node-adjacent elements."""
        sel = np.asarray(mask, dtype=bool).copy()
        for _ in range(int(rings)):
            node = np.zeros(self.n_nodes, dtype=bool)
            node[self.cells[sel].ravel()] = True
            sel |= node[self.cells].any(axis=1)
        return sel
