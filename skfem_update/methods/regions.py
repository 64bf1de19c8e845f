"""Sparse localization at scikit-fem scale: multi-resolution regions chosen from one linearization.

``update(method="regions")`` (the ``"auto"`` choice for continua) finds where a model with one
parameter per element is wrong when there are far more elements (1e4-1e6) than measured numbers
(frequencies and sensor shapes, ~1e2). The paper's zooming picks DOF, then elements, by the size of
modal force residuals; here the same idea works on *regions* of the mesh:

1. **Dictionary** -- compact regions of every size: balls of element centroids, radii growing by
   sqrt(2) from a ball of max(6, n/2000) elements (n/20 on meshes under 120 elements) up to a
   quarter of the model, centres on a grid of spacing equal to the radius (every scale covers the
   mesh with overlapping balls; about n_elements regions in all), plus the whole model (a wrong
   material constant changes every element alike: :func:`with_whole_model`).
2. **Screen** -- from *one* linearization of the modal-property residual ``r(x)`` (frequencies and
   sensor shapes, :mod:`skfem_update.methods.modal`) with the exact Jacobian of every element
   (:mod:`skfem_update.linalg.sensitivity`: one eigen-solution + one factorization per mode), the
   linearized misfit decrease of every ball is ``(a_R^T r)^2 / ||a_R||^2`` with ``a_R = J 1_R``
   over its elements not yet in a region, the present regions' factors projected off. The ball
   whose response is most parallel to the residual wins (larger balls dilute the damage, smaller
   ones explain less); its decrease is taken *within the bounds* (the least-squares factor
   clipped: a ball smaller than the damage would otherwise win with a factor below -1).
3. **Add** the ball as a new region: one bounded Gauss-Newton step on all factors (in the
   log-stiffness ln(1 + a), within a trust region; one eigen-solution, halved up to twice).
4. **Refine** -- the region's boundary moves element by element until the residual reaches its
   floor or no move pays (:mod:`skfem_update.methods.refine`): a ball is rarely the shape of the damage
   (an edge, a corner, an ellipse), and a ball larger than the damage dilutes its factor.
5. **Relax and round** -- when the regions leave the data unexplained, their boundaries are
   relaxed (one parameter per boundary element, one per region core), moved by Levenberg-Marquardt
   steps and rounded back to regions, until the labels settle or the residual reaches its floor
   (:func:`skfem_update.methods.refine.relax_and_round`): the last boundary elements of a
   piecewise-constant region lie below what the linearized single-element moves resolve, and the
   rounded partition keeps the few parameters the data determine.
   Where the boundary holds more elements than the data have numbers (the relaxation is not
   tried), the boundary moves continue instead, on half of the relaxation's budget, until a round
   of passes gains less than :data:`MORE_MOVE_GAIN` of the misfit.
6. **Finish** (fallback) -- when the rounded regions still leave the data unexplained, an
   element-level Gauss-Newton inside the regions and one facet ring around them, with the regions'
   values as the prior (:func:`skfem_update.methods.refine.polish_elements`: truncated-SVD steps
   whose rank the BIC chooses, checked on the model), on what the relaxation left of its budget
   and a reserve of its own (:data:`FINISH_RESERVE`): on meshes finer than the data resolve it is
   the stage that reaches the floor.
7. **Stop** when a further region does not pay the model-selection price of two parameters (its
   factor and its place): with measured standard deviations ``2 ln N`` on chi2, without them the
   noise variance is estimated from the residual (``N ln(RSS/N) + k ln N``, nothing assumed), or
   when the residual is at its floor (1e-6 of the start), at ``max_terms``, or when the budget of
   Jacobians and eigen-solutions is spent.

Why this (measured in ``benchmarks/bench_peers.py`` on the plates of ``examples/localize_plate.py``):
least squares with finite-difference Jacobians over the element parameters (what a user would
write) cannot take one step in 420 s at 2e3 DOF (1,924 parameters), nor at 2e4 DOF with the
elements grouped in 50 blocks; a Tikhonov-regularized Gauss-Newton on all elements with exact
eigenvalue derivatives matches the frequencies in one step but spreads the change (6-10 % of
sum |dE| in the damaged patch, against 92-100 % here). Not measured here, reasons only:
candidate-by-candidate nonlinear refits (``method="greedy"``) cost an expansion per candidate; a
sparse selection of single elements has no notion of a compact patch.

Cost per iteration: one eigen-solution of the updated model (shift-invert, one factorization) and
``r`` factorizations for the Jacobian (Nelson, adjoint on the sensors), plus
``O(n_elements n_loc^2 n_sensors)`` element products; screening is a dense-sparse product of the
Jacobian with the region indicators (``O(n_residuals x nnz(B))``). The search is capped at
``max_jacobians`` Jacobians and ``max_eigensolutions`` eigen-solutions (defaults measured at 2e4
DOF to keep it within 10x one iteration, ``benchmarks/bench_regions.py``), whatever the number
of elements; the relaxation may spend ``relax_budget`` more (one Jacobian and three
eigen-solutions per pass: its first step runs on the previous pass's Jacobian) and the finish
what the relaxation left plus :data:`FINISH_RESERVE` -- the price of reaching the floor
(``docs/notes/regfin.md``, ``docs/notes/regcost.md``, ``docs/notes/regfloor.md``).

**Several fields** (``parameters=["E", "rho"]``, every name one parameter per element of the mesh):
the parameters are taken as one mesh of disjoint copies, one per field (:class:`FieldMesh`), and the
dictionary holds every region once per field (:func:`field_dictionary`, the whole model included).
The screening then picks the (region, field) pair whose response is most parallel to the residual,
a region never mixes fields, and the boundary moves, the relaxation and the element finish move
elements within a field: each stage works on the parameter vector unchanged. The search's budget
of Jacobians and eigen-solutions is per field (each field may hold its own region). A uniform E
and a uniform rho scale change the frequencies and shapes alike (only E/rho is seen): the
dictionary's two whole-model columns are collinear, the search takes one of them, and
:mod:`skfem_update.identifiability` names the tie.

``refine=False`` keeps the balls alone (the search before the refinement existed: overlapping
balls, a chord Gauss-Newton polish of their factors, an exchange pass), for comparison.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike

from ..model.geometry import element_centroids, element_graph, element_measures
from ..optimize.solvers import bounded_step, first_decrease, projected_gains

if TYPE_CHECKING:
    from ..model.parametric import ParametricModel
    from ..objective import ModalPropertyResidual
    from ..parameters import ParameterSpace
    from .refine import MeshAdjacency
    from ..problem import UpdateProblem
    from ..result import UpdateResult

__all__ = ["run", "connected_regions", "grow", "localize_regions", "region_dictionary", "share_inside"]


@dataclass(frozen=True)
class RegionDictionary:
    """Indicator matrix ``B`` (n_elements x n_regions) of candidate regions with centres and radii."""

    B: sp.csc_matrix
    centres: np.ndarray
    radii: np.ndarray
    min_elements: int = 1
    #: field (index into the parameter names) of each column; None: one field
    fields: np.ndarray | None = None
    names: tuple = ()

    @property
    def size(self) -> int:
        return int(self.B.shape[1])

    @property
    def resolution(self) -> int:
        """Elements of the smallest ball inside the mesh (at least 1): finer than this, modal data
        see no shape (balls cut by the boundary hold fewer)."""
        return max(1, int(self.min_elements))


def region_dictionary(centroids: np.ndarray, min_elements: int | None = None, max_fraction: float = 0.25,
                      ratio: float = np.sqrt(2.0), spacing: float = 1.0) -> RegionDictionary:
    """Balls of element centroids at geometric radii (factor ``ratio``), centres on a grid of
    spacing ``spacing`` x radius (1: neighbouring balls overlap by ~40 % of the radius; every point
    lies in a ball of each scale). The smallest balls hold ``min_elements`` elements (default
    max(6, n / 2000): below that a region is finer than modal data resolve and only fits
    round-off; on meshes of fewer than 120 elements n / 20, down to single elements, so that a
    patch of a few elements is not smaller than every ball); ~n regions in all.

    Examples
    --------
    >>> c = np.stack(np.meshgrid(np.arange(20.0), np.arange(10.0)), -1).reshape(-1, 2)
    >>> d = region_dictionary(c)
    >>> d.B.shape[0], bool(d.size > 50), bool(d.radii.min() < d.radii.max())
    (200, True, True)
    """
    from scipy.spatial import cKDTree

    c = np.asarray(centroids, dtype=float)
    n, _dim = c.shape
    min_elements = max(1, min(6, n // 20), n // 2000) if min_elements is None else int(min_elements)
    lo, hi = c.min(axis=0), c.max(axis=0)
    ext = np.maximum(hi - lo, 1e-12 * max(float(np.max(hi - lo)), 1.0))
    vol = float(np.prod(ext[ext > 1e-9 * ext.max()]))
    d_eff = int(np.sum(ext > 1e-9 * ext.max()))
    unit = {1: 2.0, 2: np.pi, 3: 4.0 * np.pi / 3.0}[max(1, min(d_eff, 3))]
    # radius holding ~min_elements elements, up to a ball holding max_fraction of them
    r0 = (min_elements / n * vol / unit) ** (1.0 / d_eff)
    r1 = (max_fraction * vol / unit) ** (1.0 / d_eff)
    tree = cKDTree(c)
    cols, centres, radii = [], [], []
    r = r0
    while r <= r1 * (1 + 1e-9) or not radii:
        h = spacing * r
        cell = np.floor((c - lo) / h).astype(np.int64)
        _, first = np.unique(cell, axis=0, return_index=True)
        # one centre per grid cell: the element nearest the cell's middle
        mids = lo + (cell[first] + 0.5) * h
        _, idx = tree.query(mids)
        idx = np.unique(idx)
        members = tree.query_ball_point(c[idx], r)
        for i, m in zip(idx, members, strict=True):
            if len(m) >= 1:
                cols.append(np.asarray(m, dtype=np.int64))
                centres.append(c[i])
                radii.append(r)
        r *= ratio
    rows = np.concatenate(cols)
    colidx = np.repeat(np.arange(len(cols)), [m.size for m in cols])
    B = sp.csc_matrix((np.ones(rows.size), (rows, colidx)), shape=(n, len(cols)))
    return RegionDictionary(B=B, centres=np.array(centres), radii=np.array(radii), min_elements=min_elements)


def with_whole_model(d: RegionDictionary) -> RegionDictionary:
    """``d`` with one more candidate: every element. A change of the whole model (a wrong material
    constant, a density off everywhere) is the plainest error a model has, and no ball of ``d``
    (at most a quarter of the model) nor a sum of the few regions a search adds fits it.

    Examples
    --------
    >>> c = np.stack(np.meshgrid(np.arange(20.0), np.arange(10.0)), -1).reshape(-1, 2)
    >>> d = with_whole_model(region_dictionary(c))
    >>> int(d.B[:, -1].sum()), d.size == region_dictionary(c).size + 1
    (200, True)
    """
    n = d.B.shape[0]
    B = sp.hstack([d.B, sp.csc_matrix(np.ones((n, 1)))], format="csc")
    centre = d.centres.mean(axis=0, keepdims=True)
    return RegionDictionary(B=B, centres=np.vstack([d.centres, centre]), radii=np.r_[d.radii, np.inf],
                            min_elements=d.min_elements)


def _region_label(d: RegionDictionary, k: int) -> str:
    field = f"{d.names[int(d.fields[k])]} of " if d.fields is not None and d.names else ""
    return (f"region {k} ({field}the whole model)" if np.isinf(d.radii[k]) else
            f"region {k} ({field}radius {d.radii[k]:.3g})")


@dataclass(frozen=True)
class FieldMesh:
    """Several fields (one parameter per element each: E, rho) of one continuum mesh as one mesh of
    disjoint copies: parameter ``f n + e`` (field f, element e) is element ``e`` of copy ``f``.

    Why: a region is a set of parameters that change by one factor, and its boundary moves between
    neighbours; with the copies disjoint, a region never mixes fields, neighbours are neighbours in
    one field, and every stage of the search (screening, moves, relaxation, element finish) works
    on the parameter vector unchanged. The copies share the geometry, so the dictionary is the
    one-field dictionary repeated per field (:func:`field_dictionary`)."""

    names: tuple
    n_elements: int
    cells: np.ndarray
    n_nodes: int
    cell_type: str | None

    @property
    def n_fields(self) -> int:
        return len(self.names)

    def adjacency(self, typed: bool = True) -> MeshAdjacency:
        """Node and facet neighbourhoods of the parameters (:class:`~skfem_update.methods.refine.MeshAdjacency`)."""
        from .refine import MeshAdjacency
        return MeshAdjacency(self.cells, self.n_nodes, self.cell_type if typed else None)


def field_mesh(ps: ParameterSpace) -> FieldMesh:
    """The :class:`FieldMesh` of a parameter space whose every block is one parameter per element
    of the main group, in element order (a ValueError otherwise)."""
    model = ps.model
    for _nm, gi, _off, els in ps.blocks:
        if gi != 0 or els.size != model.nelements or not np.array_equal(els, np.arange(model.nelements)):
            raise ValueError("method='regions' needs every element of the main group as a parameter of each name "
                             "(e.g. parameters=['E'] or ['E', 'rho'])")
    nf, npts = len(ps.blocks), model.points.shape[0]
    cells = np.vstack([np.asarray(model.cells, dtype=np.int64) + f * npts for f in range(nf)])
    return FieldMesh(names=tuple(ps.names), n_elements=model.nelements, cells=cells, n_nodes=nf * npts,
                     cell_type=model.cell_type)


def field_dictionary(d: RegionDictionary, names: Sequence[str]) -> RegionDictionary:
    """The dictionary ``d`` of one field repeated for every field of ``names`` (block-diagonal ``B``):
    each region of the mesh is a candidate in each field, and the screening picks the (region,
    field) pair whose response is most parallel to the residual.

    Examples
    --------
    >>> c = np.stack(np.meshgrid(np.arange(20.0), np.arange(10.0)), -1).reshape(-1, 2)
    >>> d = field_dictionary(region_dictionary(c), ["E", "rho"])
    >>> d.B.shape[0], d.size == 2 * region_dictionary(c).size, int(d.fields.max())
    (400, True, 1)
    """
    nf = len(names)
    return RegionDictionary(B=sp.block_diag([d.B] * nf, format="csc"), centres=np.vstack([d.centres] * nf),
                            radii=np.tile(d.radii, nf), min_elements=d.min_elements,
                            fields=np.repeat(np.arange(nf), d.size), names=tuple(names))


def _measures(model: ParametricModel) -> np.ndarray:
    """Element measures (:func:`skfem_update.model.geometry.element_measures`), 1 where the mesh gives none."""
    m = element_measures(model)
    return np.ones(model.nelements) if m is None else m


def connected_regions(model: ParametricModel, change: np.ndarray, rtol: float = 0.05, group: int = 0,
                      scale: float | None = None) -> list:
    """Connected patches (through shared nodes) of elements whose |change| exceeds ``rtol`` x max
    (``scale``, when given, replaces max |change|: the largest change over several fields).

    Returns a list of dicts (largest total |change| x size first) with keys ``elements`` (0-based),
    ``mean_change``, ``size`` (area, volume or length: the measure of the cells), ``centroid``.
    """
    change = np.asarray(change, dtype=float)
    top = float(np.max(np.abs(change))) if scale is None else float(scale)
    big = np.abs(change) > rtol * max(top, 1e-300)
    if not big.any() or model.cells is None:
        return []
    els = np.flatnonzero(big)
    # element-element adjacency through shared nodes, restricted to the changed elements
    ncomp, label = sp.csgraph.connected_components(element_graph(model)[els][:, els], directed=False)
    meas = _measures(model)
    cen = element_centroids(model)
    out = []
    for k in range(ncomp):
        e = els[label == k]
        w = meas[e]
        out.append({"elements": e, "mean_change": float(np.sum(change[e] * w) / np.sum(w)), "size": float(w.sum()),
                        "centroid": (cen[e] * w[:, None]).sum(axis=0) / w.sum()})
    out.sort(key=lambda d: -abs(d["mean_change"]) * d["size"])
    return out


def grow(model: ParametricModel, elements: ArrayLike, rings: int = 1) -> np.ndarray:
    """``elements`` grown by ``rings`` layers of node-adjacent elements (sorted indices)."""
    sel = np.zeros(model.nelements, dtype=bool)
    sel[np.asarray(elements, dtype=np.int64)] = True
    for _ in range(rings):
        sel |= np.isin(model.cells, np.unique(model.cells[sel])).any(axis=1)
    return np.flatnonzero(sel)


def share_inside(model: ParametricModel, change: ArrayLike, elements: ArrayLike, rings: int = 1) -> float:
    """Share of sum |change| inside ``elements`` grown by ``rings`` (0 for no change at all)."""
    change = np.abs(np.asarray(change, dtype=float))
    tot = change.sum()
    return float(change[grow(model, elements, rings)].sum() / tot) if tot > 0 else 0.0


# ------------------------------------------------------------------ the search
class _Search:
    """State of the region search: current factors, residual, model, shapes and Jacobian."""

    def __init__(self, prob, lo, hi, B, counters, p0=None):
        self.prob, self.lo, self.hi, self.B, self.counters = prob, lo, hi, B, counters
        self.S: list = []
        self.a = np.zeros(0)
        self.x = np.zeros(prob.ps.size)
        self.p = prob.at(self.x) if p0 is None else p0
        self.r, self.model, self.V, self.cost = self.p.r, self.p.model, self.p.shapes, self.p.cost
        self.J = None
        self.J_at_current = False
        # admissible factor range of each region (bounds of its elements) and its current mean change
        Bc = sp.csc_matrix(B)
        cnt = np.maximum(np.diff(Bc.indptr), 1)
        lo_f = np.where(np.isfinite(lo), lo, -1e30)
        hi_f = np.where(np.isfinite(hi), hi, 1e30)
        starts = Bc.indptr[:-1]                                   # every region holds >= 1 element
        self.lo_region = np.maximum.reduceat(lo_f[Bc.indices], starts)
        self.hi_region = np.minimum.reduceat(hi_f[Bc.indices], starts)
        self._cnt = cnt
        self.base = np.zeros(Bc.shape[1])

    def refresh_jacobian(self):
        t0 = time.perf_counter()
        self.J = self.prob.jacobian_at(self.p)
        self.counters["jacobian_seconds"] += time.perf_counter() - t0
        self.counters["jacobians"] += 1
        self.J_at_current = True

    def _box(self, x0, dx):
        """Largest t in (0, 1] keeping x0 + t dx inside the element bounds."""
        with np.errstate(divide="ignore", invalid="ignore"):
            over = np.where(dx < 0, (self.lo - x0) / dx, np.where(dx > 0, (self.hi - x0) / dx, np.inf))
        return min(1.0, 0.95 * float(np.min(over[np.isfinite(over)], initial=np.inf)))

    def gn_step(self, S, a0):
        """Gauss-Newton step on the factors of regions S from a0 with the current J, and the
        misfit decrease the linearization predicts for it (after the bound-keeping shortening).

        The factor parametrization is this method's own: x = B_S a, each factor bounded by its
        region's admissible range, the step solved by the shared bounded step
        (:func:`~skfem_update.optimize.solvers.bounded_step`) and then shortened where overlapping
        regions would still leave an element's bounds (:meth:`_box`)."""
        BS = self.B[:, S]
        Ja = np.asarray(self.J @ BS)
        x0 = np.asarray(BS @ a0).ravel()
        r0 = self.r + Ja @ (a0 - self._embed(S))          # residual predicted at a0 (new factors start at 0)
        lo_a = np.maximum(self.lo_region[S], -1e30)
        hi_a = np.minimum(self.hi_region[S], 1e30)
        da, _ = bounded_step(Ja, r0, a0, lo_a, hi_a)
        t = self._box(x0, np.asarray(BS @ da).ravel())
        pred = self.cost - float(np.sum((r0 + t * (Ja @ da)) ** 2))
        return da, t, pred

    def gn_trial(self, S, a0, n_halvings: int = 3, step=None):
        """One Gauss-Newton step on the factors of regions S (from factors a0) with the current J,
        halved at most ``n_halvings`` times until the misfit decreases; returns (a, r, model, V,
        cost, point) of the best trial (cost may exceed the current one)."""
        BS = self.B[:, S]
        da, t, _ = self.gn_step(S, a0) if step is None else step

        def trial(k):
            a = a0 + 0.5 ** k * t * da
            pt = self.prob.at(np.asarray(BS @ a).ravel(), near=self.p)
            self.counters["eigensolutions"] += 1
            return a, pt.r, pt.model, pt.shapes, pt.cost, pt
        _, best, _ = first_decrease(trial, lambda b: b[4], self.cost, n_halvings + 1)
        return best

    def _embed(self, S):
        """Current factors laid out on S (new regions at 0)."""
        out = np.zeros(len(S))
        for j, k in enumerate(S):
            if k in self.S:
                out[j] = self.a[self.S.index(k)]
        return out

    def set_point(self, point, x):
        """Move to an evaluated point outside the balls' span (the refined partition)."""
        self.p, self.r, self.model, self.V, self.cost = point, point.r, point.model, point.shapes, point.cost
        self.x = np.asarray(x, dtype=float)
        self.J_at_current = False

    def accept(self, S, trial):
        self.S = list(S)
        self.a, self.r, self.model, self.V, self.cost, self.p = trial
        self.x = np.asarray(self.B[:, self.S] @ self.a).ravel()
        self.J_at_current = False
        self.base = np.asarray(self.B.T @ self.x).ravel() / self._cnt      # mean current change per region

    def screen(self):
        """Linearized misfit decrease of every region (OMP: projected off the chosen ones)."""
        t0 = time.perf_counter()
        D = np.asarray(self.B.T @ self.J.T).T                 # (N, n_regions): a_R = J 1_R
        # the decrease a region can give *within the bounds*: its least-squares factor clipped to
        # the admissible range (a ball smaller than the damage wants a factor below -1, i.e. more
        # than removing the material; unclipped, it wins the screening and then explains little)
        gain = projected_gains(D, self.r, self.S, self.lo_region - self.base, self.hi_region - self.base)
        self.counters["screen_seconds"] += time.perf_counter() - t0
        return gain


def _exchange(st, need_fn, log):
    """Replace each chosen region by the best alternative when that lowers the misfit enough."""
    for j in list(range(len(st.S))):
        if not st.J_at_current:
            st.refresh_jacobian()
        keep = [k for i, k in enumerate(st.S) if i != j]
        a_keep = np.array([a for i, a in enumerate(st.a) if i != j])
        saved = (list(st.S), st.a.copy())
        # screen as if region j were not there: linearized residual with its factor removed
        BS_j = st.B[:, [st.S[j]]]
        r_saved = st.r
        st.r = st.r - np.asarray(st.J @ BS_j).ravel() * st.a[j]
        st.S, st.a = keep, a_keep
        gain = st.screen()
        gain[saved[0][j]] = -1.0
        k = int(np.argmax(gain))
        st.r, (st.S, st.a) = r_saved, saved
        if gain[k] <= 0:
            continue
        S_new = keep + [k]
        a0 = np.append(a_keep, 0.0)
        # the GN step is taken from the current point: express the start in the new layout
        step = st.gn_step(S_new, a0)
        trial = st.gn_trial(S_new, a0, n_halvings=1, step=step)
        if st.cost - trial[4] > need_fn():
            st.accept(S_new, trial)
            log([f"region {q}" for q in st.S])


def localize_regions(prob: ModalPropertyResidual, lo: np.ndarray, hi: np.ndarray, *, max_terms: int | None = None,
                     polish_iter: int = 3, polish_tol: float = 0.1, refit_iter: int = 3, whitened: bool = False,
                     dictionary: RegionDictionary | None = None, history: list[dict] | None = None, refine: bool = True,
                     refine_iter: int = 12, floor: float = 1e-6, max_jacobians: int = 5, max_eigensolutions: int = 14,
                     polish_rings: int = 1, polish_budget: tuple = (0, 4), relax: bool = True,
                     relax_budget: tuple = (16, 40)) -> dict:
    """Multi-resolution region search on the modal-property problem ``prob`` (see module doc).

    ``prob`` is a :class:`skfem_update.objective.ModalPropertyResidual` whose parameter space holds one
    parameter per element of the main group for each of its names (several names: see the module doc).
    With ``refine`` (default): per region, one screening of the dictionary on the current Jacobian (the
    new region takes the chosen ball's elements that are in no region yet), one bounded Gauss-Newton
    step on all factors, then the boundaries are moved element by element
    (:func:`skfem_update.methods.refine.refine_partition`, at most ``refine_iter`` passes) until the
    residual reaches ``floor`` of the start or no move pays the stop rule. Without ``refine``: the balls
    alone, with ``polish_iter`` chord Gauss-Newton steps on their factors.

    ``relax``: when the regions leave the data unexplained, relax them to one parameter per element
    on a band around them and round the relaxed field back to regions
    (:func:`skfem_update.methods.refine.relax_and_round`), within ``relax_budget`` (Jacobians,
    eigen-solutions) more. ``polish_rings``: facet rings around the regions the element finish (the
    fallback when the rounded regions still leave the data unexplained) may change (-1: no finish);
    ``polish_budget``: (Jacobians, eigen-solutions) of the budget kept for it.

    ``whitened``: the residual is whitened by measured standard deviations (a further parameter
    must lower chi2 by ln N); otherwise the noise variance is estimated from the residual (BIC
    ``N ln(RSS/N) + k ln N``, :class:`skfem_update.methods.refine.StopRule`). Returns a dict with x, the
    chosen balls (dictionary columns), the factors, the final ``partition``
    (:class:`skfem_update.methods.refine.Partition`), the counters (eigen-solutions, Jacobians, moves), the
    stop ``reason``, the ``rule`` and a message.
    """
    from .refine import StopRule

    ps = prob.ps
    fm = field_mesh(ps)
    t0 = time.perf_counter()
    if dictionary is None:
        dictionary = with_whole_model(region_dictionary(element_centroids(ps.model)))
    if fm.n_fields > 1 and dictionary.B.shape[0] != ps.size:
        dictionary = field_dictionary(dictionary, fm.names)
    # each field may hold its own region (a soft patch and a heavy one): the search's budget is per field
    max_jacobians, max_eigensolutions = fm.n_fields * max_jacobians, fm.n_fields * max_eigensolutions
    counters = {"eigensolutions": 1, "jacobians": 0, "jacobian_seconds": 0.0,
                "dictionary_seconds": time.perf_counter() - t0, "screen_seconds": 0.0, "moves": 0,
                "refine_passes": 0}
    x0 = np.zeros(ps.size)
    p0 = prob.at(x0)
    N = p0.r.size
    rule = StopRule(N, whitened, p0.cost, floor)
    max_terms = max_terms or max(1, min(4, N // 20))

    def log(x, cost, label):
        if history is not None:
            history.append({"iteration": len(history), "residual": np.sqrt(cost), "corrected": label,
                            "seconds": {}, "step": 0.0, "_x": x.copy()})

    if refine:
        from .refine import Budget
        out = _refined_search(prob, p0, lo, hi, dictionary, rule, counters, max_terms, refine_iter, log,
                              Budget(counters, max_jacobians - polish_budget[0], max_eigensolutions - polish_budget[1]))
        # the relaxation spends up to relax_budget more
        used = (counters["jacobians"], counters["eigensolutions"])
        cap = (max(used[0], max_jacobians - polish_budget[0]) + (relax_budget[0] if relax else 0),
               max(used[1], max_eigensolutions - polish_budget[1]) + (relax_budget[1] if relax else 0))
        if out["regions"]:
            # a screening that adds no region is not charged to the relaxation and the finish
            spent = _more_regions(prob, p0, out, lo, hi, rule, counters, max_terms, refine_iter, log,
                                  Budget(counters, *cap))
            cap = (cap[0] + spent[0], cap[1] + spent[1])
        if relax and out["regions"] and not rule.explained(out["cost"]):
            _relax(prob, out, lo, hi, rule, counters, Budget(counters, *cap), log)
        # the finish takes what the relaxation left of its budget, and its own reserve on top: it is
        # the stage that reaches the floor where the rounded regions do not
        if polish_rings >= 0 and out["regions"] and not rule.explained(out["cost"]):
            _finish(prob, out, lo, hi, rule, counters,
                    Budget(counters, cap[0] + polish_budget[0] + FINISH_RESERVE[0],
                           cap[1] + polish_budget[1] + FINISH_RESERVE[1]), polish_rings, log, max_iter=FINISH_STEPS)
        return out
    st = _Search(prob, lo, hi, dictionary.B.tocsc(), counters, p0)

    def need():
        return rule.need(st.cost, 2.0)

    def st_log(label):
        return log(st.x, st.cost, label)

    message = _select(st, max_terms, need, rule, refit_iter, st_log)
    # exchange: when the data are still not explained, a region chosen early may be a local
    # minimum (a ball of the wrong size or place); try replacing each by the best region screened
    # with the others kept (one trial eigen-solution each, on the current Jacobian)
    if st.S and not rule.explained(st.cost):
        _exchange(st, need_fn=need, log=st_log)
    _polish(st, polish_iter, polish_tol, st_log)
    from .refine import Partition
    return {"x": st.x, "regions": st.S, "factors": st.a, "state": (st.r, st.model, st.V, st.J),
            "counters": counters, "message": message, "cost": st.cost, "cost0": p0.cost, "dictionary": dictionary,
            "partition": Partition.from_x(st.x), "reason": "balls only", "rule": rule}


def _refined_search(prob, p0, lo, hi, dictionary, rule, counters, max_terms, refine_iter, log, budget,
                    start: tuple | None = None) -> dict:
    """Regions one at a time from the dictionary, each followed by the boundary refinement, within
    ``budget`` (Jacobians, eigen-solutions). ``start``: (Fit, chosen balls) of an earlier search to
    continue, each further region then held to :func:`_add_region`'s ``dominant`` test (apart from the
    regions and their node ring)."""
    from .refine import Fit, Partition, refine_partition

    adj = field_mesh(prob.ps).adjacency(typed=False)
    n = adj.n_elements
    B = dictionary.B.tocsc()
    fit = Fit(point=p0, partition=Partition(labels=np.zeros(n, dtype=np.int64), factors=np.zeros(0)))
    chosen = []
    if start is not None:
        fit, chosen = start[0], list(start[1])
    message, reason = f"max_terms={max_terms} regions selected", "max_terms"
    for _ in range(max_terms - len(chosen)):
        # the first region is screened even with chi2 within its critical value: a change that shows
        # clearly in a few residuals (the frequencies) can hide in the chi2 of many (the shapes), and it
        # must pay its BIC price anyway; further ones too (SEARCH_PAST_EXPLAINED)
        if rule.at_floor(fit.point.cost) or (chosen and rule.explained(fit.point.cost) and not SEARCH_PAST_EXPLAINED):
            message = "the residual is at its floor" if rule.at_floor(fit.point.cost) else "the data are explained"
            break
        if not budget.allows(jacobians=0 if fit.fresh and fit.cols.size == n else 1, eigensolutions=3):
            message, reason = "the budget of Jacobians and eigen-solutions is spent", "budget"
            break
        fit = fit.jacobian(prob, adj, counters, full=True)
        apart = adj.grow(fit.partition.labels > 0, 1) if start is not None else None
        got, k, message = _add_region(prob, fit, B, lo, hi, rule, counters, dictionary.resolution, dominant=apart)
        if got is None:           # no further region pays the stop rule: the search stopped, no cap hit
            reason = "no region"
            break
        chosen.append(k)
        fit = got
        log(fit.partition.x, fit.point.cost, [f"region {k}"])
        fit, reason = refine_partition(
            prob, fit, lo, hi, rule, adj, counters, refine_iter,
            log=lambda f, t: log(f.partition.x, f.point.cost, [f"{t} elements moved"]), budget=budget)
        message = f"region {len(chosen)} refined: {reason}"
    pt = fit.point
    part = fit.partition
    return {"x": part.x, "regions": chosen, "factors": part.factors, "state": (pt.r, pt.model, pt.shapes, fit.J),
            "counters": counters, "message": message + f" ({counters['moves']} element moves in all)",
            "cost": pt.cost, "cost0": p0.cost, "dictionary": dictionary, "partition": part, "reason": reason,
            "rule": rule, "fit": fit}


#: with standard deviations, further regions are searched while each pays its BIC price (2 ln N on
#: chi2), also once chi2 is within its critical value: that value (the 99.9 % quantile) lies far
#: above the chi2 the truth leaves (about N), and a wrong region can reach it first. Measured on tet
#: blocks with a softer and a stiffer patch at 0.5-2 % noise (360 tets, 24 sensors, seeds 0-3):
#: stopping there ended 4 of 12 ``worse_than_start`` (chi2 within its critical value, the largest
#: frequency error grown) with the truth's chi2 up to 75 lower; searching on, 12 of 12 end
#: ``converged`` with the truth's chi2 at most 31 lower. On the 2e3-DOF plate with two patches the
#: second one is found (chi2 243.5 -> 218.8, the truth's 219.9); single patches are unchanged
#: (docs/notes/noisy12.md)
SEARCH_PAST_EXPLAINED = True

#: a further region searched beyond the search's budget must be predicted to remove at least this
#: share of the misfit above its explained level (chi2's critical value, or 0 without standard
#: deviations): a region the data still miss, not a refinement of the ones found
DOMINANT_SHARE = 0.5

#: ... and only when the regions found leave at least this share of the start's misfit above the
#: explained level: a missing error of the size of the one found leaves a large part of it (a softer
#: and a stiffer patch: 22-29 %), a region found but not yet shaped a small one (sensors all on one
#: side of the patch: 0.13 %, where a further region apart fitted the rest at the wrong place)
MISSING_SHARE = 0.05


def _more_regions(prob, p0, out, lo, hi, rule, counters, max_terms, refine_iter, log, budget) -> tuple:
    """The region search continued on ``budget`` (the relaxation's) when its own budget ended with
    the data unexplained and fewer regions than ``max_terms``, written into ``out``. Returns the
    (Jacobians, eigen-solutions) a screening that added no region spent, (0, 0) otherwise.

    Why: the boundary moves of the first region may spend the search's budget before a second,
    distinct error is screened (a softer and a stiffer patch: the stiffer one found, its moves
    taking every Jacobian, the softer one never looked at, and the largest frequency error grows).
    Relaxing the boundaries of the regions found cannot explain a region that is missing, so a
    further region apart from them (not touching them or their ring: next to a region, a ball only
    completes its shape, the relaxation's work) that is predicted to remove most of what is left
    (:data:`DOMINANT_SHARE`) is searched first; otherwise the search's output is left as it was
    (the relaxation and the finish then run as without this screening, their budgets raised by what
    it spent)."""
    target = rule.critical if rule.whitened else 0.0
    if (out["reason"] != "budget" or len(out["regions"]) >= max_terms or rule.explained(out["cost"])
            or out["cost"] - target < MISSING_SHARE * (out["cost0"] - target)
            or not budget.allows(jacobians=1, eigensolutions=3)):
        return 0, 0
    used = (counters["jacobians"], counters["eigensolutions"])
    more = _refined_search(prob, p0, lo, hi, out["dictionary"], rule, counters, max_terms, refine_iter, log,
                           budget, start=(dataclasses.replace(out["fit"]), out["regions"]))
    if len(more["regions"]) == len(out["regions"]):       # out and its fit unchanged
        return counters["jacobians"] - used[0], counters["eigensolutions"] - used[1]
    more["message"] = f"{out['message']}; beyond the search's budget: {more['message']}"
    out.update(more)
    return 0, 0


#: prior standard deviation of a ring element's log-change in the element finish, relative to a
#: region element's: the ring lies outside what the search selected (measured on the 2e3-DOF edge
#: plate, the 2,600-DOF tet and hex blocks and the 576-tet beam, 1.0 -> 0.4: share of |dE| in the
#: patch + 1 ring 0.85 -> 0.90, 0.68 -> 0.75, 0.60 -> 0.63 with the frequency error still 130-1,400x
#: down; docs/notes/regions2.md)
RING_SCALE = 0.4

#: steps (checked trials and Jacobians) of the element finish, within its budget: on meshes finer
#: than the data resolve the rounded regions stop short of the floor and the finish reaches it
FINISH_STEPS = 24

#: (Jacobians, eigen-solutions) the element finish may spend on top of the search's and the
#: relaxation's caps: on the 2e4-DOF plates the relaxation ends on its budget or settles with the
#: residual at 1e-4 ... 5e-3 of the start, and the finish gains 10-100x per Jacobian from there
FINISH_RESERVE = (2, 8)


def _relax(prob, out, lo, hi, rule, counters, budget, log) -> None:
    """Relax-and-round of a refined search (:func:`skfem_update.methods.refine.relax_and_round`) written
    into its output ``out`` when it lowers the misfit."""
    from .refine import relax_and_round

    fit = out["fit"]
    adj = field_mesh(prob.ps).adjacency()
    got, why = relax_and_round(prob, fit, lo, hi, rule, adj, counters, budget,
                               log=lambda f, t: log(f.partition.x, f.point.cost, [t]))
    if why == "underdetermined":
        out["message"] += ("; region boundaries not relaxed: they hold at least as many elements as the data "
                           f"have numbers ({rule.n})")
        _more_moves(prob, out, lo, hi, rule, adj, counters, budget, log)
        return
    if not got.point.cost < fit.point.cost:
        out["message"] += f"; region boundaries relaxed and rounded: no improvement ({why})"
        return
    pt, part = got.point, got.partition
    out.update(x=part.x, cost=pt.cost, state=(pt.r, pt.model, pt.shapes, None), partition=part, fit=got,
               reason="floor" if why in ("floor", "explained") else "budget" if why == "budget" else
               "max_iter" if why == "max_iter" else "no decrease")
    words = {"floor": "the residual reached its floor", "explained": "the data are explained",
             "settled": "the rounded boundary repeats", "budget": "the budget", "max_iter": "its pass limit",
             "no region": "no region"}.get(why, why)
    out["message"] += (f"; region boundaries relaxed and rounded: {part.n_regions} region(s) "
                       f"(changes {', '.join(f'{100 * a:+.1f} %' for a in part.factors)}), stopped by {words}")


#: passes of the continued boundary moves (each one eigen-solution, a Jacobian when the chord fails;
#: within half of the relaxation's budget): on the 1e5-DOF plate 10 of 12 passes were accepted and
#: the last still lowered the misfit (4x over the 12)
MORE_MOVE_PASSES = 24

#: the continued moves run in rounds of this many passes and stop when a round lowers the misfit by
#: less than :data:`MORE_MOVE_GAIN` (a fraction of its value at the round's start): the moves have
#: stalled, and the budget is left to the element finish. On the 1e6-DOF plate 24 passes lowered the
#: misfit by 13 % in all (1.8e-2 -> 1.57e-2 of the start) at 18 eigen-solutions; on the 1e5 plate a
#: round of 3 lowered it by ~30 %.
MORE_MOVE_ROUND = 3
MORE_MOVE_GAIN = 0.1


def _more_moves(prob, out, lo, hi, rule, adj, counters, budget, log) -> None:
    """The boundary moves continued on the relaxation's budget, written into ``out``.

    Why: where the boundary holds more elements than the data have numbers (a mesh much finer than
    the data resolve) the relaxation is not tried, while the moves in groups may still be paying when
    the search's budget ends: a region inside the patch with its factor overshooting the truth
    grows towards the patch only by these moves. They stop when a round of
    :data:`MORE_MOVE_ROUND` passes gains less than :data:`MORE_MOVE_GAIN` of the misfit."""
    from .refine import Budget, refine_partition

    if not budget.allows(jacobians=1, eigensolutions=2):
        return
    # half of what is left: the element finish after the moves is the stage that reaches the floor
    half = Budget(counters, (budget.jacobians + counters.get("jacobians", 0) + 1) // 2,
                  (budget.eigensolutions + counters.get("eigensolutions", 0) + 1) // 2)
    fit, why = out["fit"], "no decrease"
    for _ in range(0, MORE_MOVE_PASSES, MORE_MOVE_ROUND):
        c0 = fit.point.cost
        fit, why = refine_partition(prob, fit, lo, hi, rule, adj, counters, MORE_MOVE_ROUND, budget=half,
                                    log=lambda f, t: log(f.partition.x, f.point.cost, [f"{t} elements moved"]))
        if why != "max_iter":
            break
        if fit.point.cost > (1.0 - MORE_MOVE_GAIN) * c0:
            why = "stalled"
            break
    if not fit.point.cost < out["fit"].point.cost:
        return
    pt, part = fit.point, fit.partition
    out.update(x=part.x, cost=pt.cost, state=(pt.r, pt.model, pt.shapes, fit.J), partition=part, fit=fit,
               reason={"floor": "floor", "budget": "budget", "max_iter": "max_iter"}.get(why, "no decrease"))
    out["message"] += f"; boundary moves continued: {why}"


def _finish(prob, out, lo, hi, rule, counters, budget, rings, log, max_iter: int = 8) -> None:
    """The element-level finish of a refined search (:func:`skfem_update.methods.refine.polish_elements`)
    written into its output ``out``; when it stalls, a second start (:func:`_second_start`)."""
    from .refine import Fit, polish_elements

    fm = field_mesh(prob.ps)
    fit = out["fit"]
    measure = np.tile(_measures(prob.ps.model), fm.n_fields)
    x, pt, why = polish_elements(prob, fit, lo, hi, rule, fm.adjacency(), counters, budget, rings=rings,
                                 max_iter=max_iter, log=lambda x, c: log(x, c, ["element polish"]),
                                 measure=measure, ring_scale=RING_SCALE)
    words, part = _stop_words(why, counters), fit.partition
    second = _second_start(prob, fit, lo, hi, rule, counters, why, pt, measure, max_iter, fm)
    if second is not None:
        x, pt, why, part = second
        words += (f"; a second start from the regions grown by a facet ring, refined to {int(np.sum(part.labels > 0))} "
                  f"elements (changes {', '.join(f'{100 * a:+.1f} %' for a in part.factors)}), finished lower, "
                  f"stopped by {_stop_words(why, counters)}")
    third = _smooth_start(prob, fit, part, lo, hi, rule, counters, why, pt, fm, rings)
    if third is not None:
        x, pt, why = third
        words += ("; a continuation under a roughness prior from those regions ended lower, stopped by "
                  f"{_smooth_words(why, counters)}")
    counters.pop("finish_weak", None)                  # tuples: not among the reported counts
    counters.pop("smooth_last", None)
    if pt is fit.point:
        out["message"] += f"; element finish: no step ({words})"
        return
    out.update(x=x, cost=pt.cost, state=(pt.r, pt.model, pt.shapes, None), reason="budget" if why == "budget" else
               "max_iter" if why == "max_iter" else "floor" if why in ("floor", "explained") else "no decrease",
               fit=Fit(point=pt, partition=part))
    out["message"] += f"; element finish in the regions and {rings} facet ring(s), stopped by {words}"


def _stop_words(why: str, counters: dict) -> str:
    """The element finish's stop in words, with the stall's numbers (``refine._weak_share``)."""
    from .refine import SEEN

    words = {"floor": "the residual reached its floor", "explained": "the data are explained",
             "no significant step": "no further singular direction pays its BIC price",
             "no decrease": "no step lowers the misfit", "max_iter": "its step limit", "budget": "the budget",
             "no region": "no region"}.get(why, why)
    if why not in ("no significant step", "no decrease"):
        return words
    short = counters.get("finish_shortfall")
    if short is not None:
        words += (f" (its last trial step, largest log-change {counters['finish_step']:.2g}, left a misfit "
                  f"{short:.3g}x its linear prediction, and shorter steps did not pay: the model is nonlinear "
                  "at the step length the residual left needs)")
    weak = counters.get("finish_weak")
    if weak is not None:
        k, m, share, step = weak
        words += (f"; at the stop the data see {k} of the {m} directions of the element changes (singular values of "
                  f"the Jacobian at least {SEEN:g} of the largest), {100 * share:.3g} % of the misfit a linear step "
                  f"could remove lies beyond them, and the Gauss-Newton step along those {k} needs log-changes up "
                  f"to {step:.2g}")
    return words


#: (Jacobians, eigen-solutions) of :func:`_second_start` on top of what the finish spent: measured on the
#: 900-triangle and 2e3-DOF plates, its factor steps, moves and finish took 4-7 Jacobians and 25-40
#: eigen-solutions (docs/notes/floor12.md)
SECOND_START_BUDGET = (6, 40)


def _second_start(prob, fit, lo, hi, rule, counters, why, pt, measure, max_iter, fm):
    """The element finish from the regions grown by a facet ring
    (:func:`skfem_update.methods.refine.regrow_finish`) when the first finish stalled short of the floor
    without standard deviations; (x, point, reason, partition) when it ends lower, else None."""
    from .refine import REGROW, Budget, regrow_finish

    if not REGROW or rule.whitened or why not in ("no significant step", "no decrease") or rule.at_floor(pt.cost):
        return None
    budget = Budget(counters, counters.get("jacobians", 0) + SECOND_START_BUDGET[0],
                    counters.get("eigensolutions", 0) + SECOND_START_BUDGET[1])
    got = regrow_finish(prob, fit, lo, hi, rule, fm.adjacency(), counters, budget, measure=measure,
                        ring_scale=RING_SCALE, max_iter=max_iter)
    return got if got is not None and got[1].cost < pt.cost else None


#: (Jacobians, eigen-solutions) of :func:`_smooth_start` on top of what the finishes spent: where it reached
#: the floor (2e3-DOF triangle and quad plates, the 576-tet beam) its continuation took 7-9 Jacobians and
#: 11-17 eigen-solutions; with (10, 40) two plates ended 1.2-1.5x above the floor (``docs/notes/floor13.md``)
SMOOTH_BUDGET = (14, 48)


def _smooth_start(prob, fit, part, lo, hi, rule, counters, why, pt, fm, rings):
    """The element finish as a continuation under a roughness prior
    (:func:`skfem_update.methods.refine.smooth_finish`) from the regions ``part`` the last finish started
    from (``fit``'s, or the second start's), when the finishes stalled short of the floor without
    standard deviations; (x, point, reason) when it ends lower than ``pt``, else None."""
    from .refine import SMOOTH, Budget, Fit, smooth_finish

    if not SMOOTH or rule.whitened or why not in ("no significant step", "no decrease") or rule.at_floor(pt.cost):
        return None
    budget = Budget(counters, counters.get("jacobians", 0) + SMOOTH_BUDGET[0],
                    counters.get("eigensolutions", 0) + SMOOTH_BUDGET[1])
    if part is not fit.partition:
        fit = Fit(point=prob.at(part.x, near=fit.point), partition=part)
        counters["eigensolutions"] = counters.get("eigensolutions", 0) + 1
    got = smooth_finish(prob, fit, lo, hi, rule, fm.adjacency(), counters, budget, rings=max(rings, 1))
    return got if got is not None and got[1].cost < pt.cost else None


def _smooth_words(why: str, counters: dict) -> str:
    """The continuation's stop in words: at a stall, its last step's length and the misfit the linear
    model predicted for it against the one the eigen-solution gave (the model's curvature)."""
    last = counters.pop("smooth_last", None)
    words = {"floor": "the residual reached its floor", "budget": "the budget",
             "no decrease": "no step lowers the misfit"}.get(why, why)
    if why != "floor" and last is not None:
        step, pred, got, cost = last
        words += (f" (its last step, largest log-change {step:.2g}, was predicted by the linear model to take the "
                  f"misfit from {cost:.3g} to {pred:.3g} of the start's; the eigen-solution gave {got:.3g})")
    return words


def _add_region(prob, fit, B, lo, hi, rule, counters, resolution: int = 1, dominant: np.ndarray | None = None):
    """The best ball of the dictionary as a new region over the elements in no region yet (screened
    on ``fit``'s Jacobian with the present factors refitted), one bounded Gauss-Newton step on all
    factors (halved up to twice when it fails). ``dominant`` (a further region searched beyond the
    search's budget, :func:`_more_regions`): a mask of the elements the new region must not touch
    (the regions found and their ring: a ball there refines a region's shape, which the relaxation
    does), and the region must be predicted to remove at least :data:`DOMINANT_SHARE` of the misfit
    above its explained level. Returns (Fit or None, ball, message)."""
    from .refine import Fit, Partition, _factor_range, _Linear, bounded_factors

    t0 = time.perf_counter()
    part, point = fit.partition, fit.point
    K = part.n_regions
    Bf = (sp.diags((part.labels == 0).astype(float)) @ B).tocsc()       # balls minus the regions
    Bf.eliminate_zeros()
    lin = _Linear(fit.J, fit.pos, point.r, part)
    D = np.asarray(Bf.T @ fit.J.T).T                                    # (N, n_balls): J 1_ball (full J)
    lo_b, hi_b = _column_bounds(Bf, lo, hi)
    gain = projected_gains(np.hstack([D, lin.factor_columns(part.labels, K)]), point.r,
                           list(range(D.shape[1], D.shape[1] + K)), np.r_[lo_b, np.zeros(K)],
                           np.r_[hi_b, np.zeros(K)])[:D.shape[1]]
    # a new region needs at least the dictionary's resolution of elements in no region yet: a ball
    # that mostly overlaps a region would add a speck whose factor only fits what is left over
    gain[np.diff(Bf.indptr) < resolution] = -1.0
    if dominant is not None:
        gain[np.asarray(Bf.T @ dominant.astype(float)).ravel() > 0] = -1.0
    counters["screen_seconds"] += time.perf_counter() - t0
    k = int(np.argmax(gain))
    need = rule.need(point.cost, 2.0)
    if gain[k] <= need:
        return None, k, (f"the best further region is predicted to lower the misfit by {max(gain[k], 0):.3g} <= "
                         f"{need:.3g} ({rule.describe()}): stop")
    excess = point.cost - (rule.critical if rule.whitened else 0.0)
    if dominant is not None and gain[k] < DOMINANT_SHARE * excess:
        return None, k, (f"the best further region is predicted to lower the misfit by {gain[k]:.3g}, less than "
                         f"{DOMINANT_SHARE:g} of its excess {excess:.3g} over the explained level: no further region")
    labels = part.labels.copy()
    labels[Bf[:, k].nonzero()[0]] = K + 1
    b0 = np.log1p(np.r_[part.factors, 0.0])                   # log-stiffness factors (see refine._Linear)
    lo_f, hi_f = _factor_range(labels, K + 1, lo, hi)
    b1 = bounded_factors(lin.factor_columns(labels, K + 1), point.r, b0, np.log1p(lo_f), np.log1p(hi_f))
    best = None
    for t in (1.0, 0.5, 0.25):
        new = Partition(labels=labels, factors=np.expm1(b0 + t * (b1 - b0)))
        pt = prob.at(new.x, near=point)
        counters["eigensolutions"] += 1
        if best is None or pt.cost < best[0].cost:
            best = (pt, new)
        if point.cost - pt.cost > need:
            return Fit(point=pt, partition=new), k, "region added"
    return None, k, (f"a further region lowers the misfit by {point.cost - best[0].cost:.3g} <= {need:.3g} "
                     f"({rule.describe()}): stop")


def _column_bounds(Bc, lo, hi):
    """Per column of the 0/1 matrix ``Bc`` (csc): the intersection of its rows' bounds, kept off a
    bound of -1 (a vanishing modulus makes the model singular); empty columns get (0, 0)."""
    lo_b, hi_b = np.zeros(Bc.shape[1]), np.zeros(Bc.shape[1])
    nz = np.flatnonzero(np.diff(Bc.indptr) > 0)
    if nz.size:           # the columns between two nonempty ones are empty: one reduceat serves all
        lo_b[nz] = np.maximum.reduceat(np.where(np.isfinite(lo), lo, -1e30)[Bc.indices], Bc.indptr[nz])
        hi_b[nz] = np.minimum.reduceat(np.where(np.isfinite(hi), hi, 1e30)[Bc.indices], Bc.indptr[nz])
    return np.maximum(lo_b, -0.98), hi_b


def _select(st, max_terms, need, rule, refit_iter, log) -> str:
    """Forward selection: screen every region on the current Jacobian, take the best while its
    (predicted, then actual) decrease exceeds ``need()``; returns the stop message."""
    while len(st.S) < max_terms:
        if not st.J_at_current:
            st.refresh_jacobian()
        gain = st.screen()
        k = int(np.argmax(gain))
        if gain[k] <= 0:
            return "no region lowers the linearized misfit"
        S_try = st.S + [k]
        step = st.gn_step(S_try, st._embed(S_try))
        if step[2] <= need():           # not even the linearization expects enough: no trial solve
            return (f"the best further region is predicted to lower the misfit by {step[2]:.3g} "
                    f"<= {need():.3g} ({rule.describe()}): stop")
        trial = st.gn_trial(S_try, st._embed(S_try), step=step)
        drop = st.cost - trial[4]
        if drop <= need():
            return f"a further region lowers the misfit by {drop:.3g} <= {need():.3g} ({rule.describe()}): stop"
        st.accept(S_try, trial)
        log([f"region {j}" for j in st.S])
        _refit(st, drop, need, refit_iter, log)
        if rule.at_floor(st.cost):
            return "misfit at its floor"
    return f"max_terms={max_terms} regions selected"


def _refit(st, drop, need, refit_iter, log):
    """Strongly nonlinear changes (large regions, large shifts): further Gauss-Newton steps on the
    chosen factors while each still removes more than half of the misfit; every step's Jacobian is
    also the next screening's linearization."""
    for _ in range(refit_iter):
        if drop <= 0.5 * (st.cost + drop):
            return
        st.refresh_jacobian()
        step = st.gn_step(st.S, st.a)
        if step[2] <= need():
            return
        trial = st.gn_trial(st.S, st.a, n_halvings=1, step=step)
        drop = st.cost - trial[4]
        if drop <= 0:
            return
        st.accept(st.S, trial)
        log([f"region {j}" for j in st.S])


def _polish(st, polish_iter, polish_tol, log):
    """Chord Gauss-Newton on all chosen factors; the Jacobian is refreshed only when a step fails."""
    for _ in range(polish_iter if st.S else 0):
        step = st.gn_step(st.S, st.a)
        if step[2] < polish_tol * st.cost:
            return
        trial = st.gn_trial(st.S, st.a, n_halvings=1, step=step)
        if trial[4] >= st.cost:
            if st.J_at_current:
                return
            st.refresh_jacobian()
            continue
        dec = (st.cost - trial[4]) / st.cost
        st.accept(st.S, trial)
        log([f"region {j}" for j in st.S])
        if dec < polish_tol:
            return


# ------------------------------------------------------------------ the method behind update()
def run(problem: UpdateProblem) -> UpdateResult:
    """``method="regions"``: localization of compact regions from one linearization of the
    modal-property residual (frequencies and sensor shapes). With both measured standard deviations
    the misfit is a chi-square (known variance); without them the weights of
    :func:`skfem_update.weights.noise_weights` only balance frequencies against shapes and the noise
    variance is estimated from the residual."""
    from ..result import make_result
    from ..status import Stop, finalize

    model, data, ps = problem.model, problem.data, problem.space
    whitened = data.shape_std is not None and data.frequency_std is not None
    prob, out, history = _search_from(problem, "mac", whitened)
    if _unexplained(problem, out) and prob.degenerate_start:
        prob, out, history = _keep_better(prob, out, history, _search_from(problem, "mac", whitened, align=False))
    if _unexplained(problem, out):
        prob, out, history = _retry_by_frequency(problem, whitened, prob, out, history)
    if not out["cost"] <= out["cost0"]:
        out = _start_kept(prob, out)
    history[0]["residual"] = float(np.sqrt(out["cost0"]))
    for h in history:
        h.pop("_x", None)
    upd = out["state"][1]
    V = np.zeros((upd.ndofs, data.n_modes))
    V[:, data.frequencies_hz > 0] = out["state"][2]
    rule = out["rule"]
    cost = dict(out["counters"], factorizations=prob.n_factorizations, eigensolutions=prob.n_eigensolutions,
                krylov_iterations=getattr(prob, "n_krylov_iterations", 0),
                krylov_fallbacks=getattr(prob, "n_krylov_fallbacks", 0),
                chi2_before=out["cost0"], chi2_after=out["cost"], stop=out["reason"],
                noise="measured" if whitened else "estimated from the residual",
                residual_ratio=float(np.sqrt(out["cost"] / out["cost0"])) if out["cost0"] > 0 else 0.0)
    if whitened:
        cost["chi2_critical"] = rule.critical
    res = make_result(problem, upd, out["x"], history, V, "regions", out["message"], cost=cost,
                      selected=[_region_label(out["dictionary"], k) for k in out["regions"]])
    res.regions = _field_regions(model, ps, res.changes)
    explained = rule.explained(out["cost"])
    if not explained:
        what = (f"chi2 = {out['cost']:.4g} stays above its critical value {rule.critical:.4g}" if whitened else
                f"the residual is {cost['residual_ratio']:.3g} of the start, above its floor {rule.floor:.0e}")
        res.message += f"; {what}: the regions found do not explain the data"
    # a cap (passes, regions, the budget of Jacobians and eigen-solutions) is the iteration limit
    reason = ("converged" if out["regions"] and explained else
              "time_limit" if out["reason"] == "time_limit" else
              "max_iter" if out["reason"] in ("max_iter", "budget", "max_terms") else "stalled")
    res = finalize(res, problem, Stop(reason, out["cost0"], out["cost"], out["message"]))
    inside = res.identifiability.get("inside_words") if res.identifiability else None
    if inside:
        res.status_reason += "; " + "; ".join(inside)
    return res


def _start_kept(prob, out) -> dict:
    """The search's output with the start model in place of a final point whose misfit exceeds the
    start's: no stage should accept such a point, and an answer worse than the model it began from
    is none (the message says so)."""
    from .refine import Fit, Partition

    p0 = prob.at(np.zeros(prob.ps.size))
    n = prob.ps.size
    part = Partition(labels=np.zeros(n, dtype=np.int64), factors=np.zeros(0))
    msg = (f"{out['message']}; its final misfit {out['cost']:.4g} exceeds the start's {out['cost0']:.4g}: "
           "the start model is returned")
    return dict(out, x=np.zeros(n), regions=[], factors=np.zeros(0), state=(p0.r, p0.model, p0.shapes, None),
                cost=p0.cost, partition=part, fit=Fit(point=p0, partition=part), reason="no region", message=msg)


def _field_regions(model: ParametricModel, ps: ParameterSpace, changes: dict) -> list:
    """The connected regions of every field's change (:func:`connected_regions`), each with its
    ``parameter`` name (with several fields), largest total |change| x size first."""
    if len(ps.names) == 1:
        return connected_regions(model, changes[ps.names[0]])
    top = max(float(np.max(np.abs(changes[nm]))) for nm in ps.names)
    out = [dict(g, parameter=nm) for nm in ps.names for g in connected_regions(model, changes[nm], scale=top)]
    out.sort(key=lambda d: -abs(d["mean_change"]) * d["size"])
    return out


def _unexplained(problem: UpdateProblem, out: dict) -> bool:
    """The search left the data unexplained, with time left for another start."""
    return not out["rule"].explained(out["cost"]) and out["reason"] != "time_limit" and not problem.limit.expired()


def _keep_better(prob, out, history, alt) -> tuple:
    """Of two searches (objective, output, history), the one with the smaller final misfit; the cost
    counters of both are summed on each."""
    for c in ("n_eigensolutions", "n_factorizations", "n_krylov_iterations", "n_krylov_fallbacks"):
        total = getattr(alt[0], c, 0) + getattr(prob, c, 0)
        setattr(alt[0], c, total)
        setattr(prob, c, total)
    return alt if alt[1]["cost"] < out["cost"] else (prob, out, history)


def _search_from(problem: UpdateProblem, pairing: str, whitened: bool, align: bool = True) -> tuple:
    """(objective, search output, history) of one region search whose start pairs the measured modes
    with the model's by ``pairing`` ("mac" or "frequency"); ``align``: a degenerate eigenspace of the
    start in the basis the data select, else in the solver's.

    Why both bases at a degenerate start (a symmetric model: a square plate's pairs of equal
    eigenvalues): in the solver's basis the shape residual and its Jacobian describe a rotation
    the data do not have, and the first region can raise the misfit (the update returned the model
    unchanged); in the data's basis the start's misfit is the lowest over all bases, while any
    region other than the truth's splits the pair into its own basis, so its first step can raise
    the misfit as well. Neither start is reliable alone; the caller keeps the smaller final misfit."""
    from ..correlation import modes_needed
    from ..objective import ModalPropertyResidual
    from ..weights import noise_weights

    model, data = problem.model, problem.data
    # k: the pairing's number of modes, so that its eigen-solutions are reused
    prob = ModalPropertyResidual(problem.space, data, problem.rows, problem.mass, *noise_weights(data),
                                 k=modes_needed(data.n_modes, model.ndofs, dense_limit=300),
                                 scheduler=problem.scheduler)
    prob.start_pairing, prob.align_degenerate = pairing, align
    history = [dict(iteration=0, residual=None, corrected=[], seconds={}, step=0.0)]
    out = localize_regions(prob, problem.lo, problem.hi, max_terms=problem.options.max_terms, whitened=whitened,
                           history=history)
    return prob, out, history


def _retry_by_frequency(problem: UpdateProblem, whitened: bool, prob, out, history) -> tuple:
    """When the search from the MAC pairing leaves the data unexplained and pairing the start model
    by frequency differs, the search is repeated from the frequency pairing and the smaller final
    misfit kept (both searches' cost counted). A few sensors that see one direction only cannot
    tell close modes apart: MAC then pairs a measured mode of a close pair that the damage mixed
    with a model mode at several times its frequency, and the search does not recover from that
    start (as in the modal-property fit, :func:`skfem_update.methods.modal.fit_modal_properties`)."""
    from .modal import _frequency_pairing_differs

    if not _frequency_pairing_differs(prob, prob.at(np.zeros(prob.ps.size))):
        return prob, out, history
    try:
        alt = _search_from(problem, "frequency", whitened, align=prob.align_degenerate)
    except ValueError:                       # too few modes visible at the sensors to pair by frequency
        return prob, out, history
    return _keep_better(prob, out, history, alt)
