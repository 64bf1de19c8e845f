"""Sparse localization at scikit-fem scale: multi-resolution regions chosen from one linearization.

``update(method="regions")`` (the ``"auto"`` choice for continua) finds where a model with one
parameter per element is wrong when there are far more elements (1e4-1e6) than measured numbers
(frequencies and sensor shapes, ~1e2). The paper's zooming picks DOF, then elements, by the size of
modal force residuals; here the same idea works on *regions* of the mesh:

1. **Dictionary** -- compact regions of every size: balls of element centroids, radii growing by
   sqrt(2) from a ball of max(6, n/2000) elements up to a quarter of the model, centres on a grid of
   spacing equal to the radius (every scale covers the mesh with overlapping balls; about
   n_elements regions in all).
2. **Screen** -- from *one* linearization of the modal-property residual ``r(x)`` (frequencies and
   sensor shapes, :mod:`skfem_update.methods.modal`) with the exact Jacobian of every element
   (:mod:`skfem_update.linalg.sensitivity`: one eigen-solution + one factorization per mode), the
   linearized misfit decrease of every region is ``(a_R^T r)^2 / ||a_R||^2`` with ``a_R = J 1_R``
   (orthogonal matching pursuit: columns projected off the regions already chosen). The region
   that best explains the residual wins; by Cauchy-Schwarz it is the one whose response is most
   parallel to the residual, so regions larger than the damage lose (they dilute it) and smaller
   ones explain less.
3. **Refit** -- one bounded Gauss-Newton step on the factors of the chosen regions (a handful of
   unknowns, each kept in its admissible range; one eigen-solution, a halving if it fails), more
   steps while a step still removes more than half the misfit; the new Jacobian is also the next
   screening's linearization -- no solve per candidate. Screening ranks a region by the decrease it
   can give *within the bounds* (its least-squares factor clipped): a ball smaller than the damage
   would otherwise win with a factor below -1 and then explain little.
4. **Stop** when a further region lowers the whitened misfit (chi-square: measured standard
   deviations, or where the data carry none the assumed 0.1 % frequency / 1 % shape noise of
   :func:`skfem_update.weights.noise_weights`) by less than the BIC penalty ``2 ln N``, or at
   ``max_terms``. Noise-free synthetic data are thus fitted down to the assumed noise, not to
   round-off. If the data are still not explained, an exchange pass tries to replace each chosen
   region by the best alternative (a region chosen early can be a local minimum).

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
Jacobian with the region indicators (``O(n_residuals x nnz(B))``).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..optimize.solvers import projected_gains

__all__ = ["run", "region_dictionary", "connected_regions", "localize_regions", "grow", "share_inside"]


@dataclass(frozen=True)
class RegionDictionary:
    """Indicator matrix ``B`` (n_elements x n_regions) of candidate regions with centres and radii."""

    B: sp.csc_matrix
    centres: np.ndarray
    radii: np.ndarray

    @property
    def size(self) -> int:
        return int(self.B.shape[1])


def element_centroids(model, group: int = 0) -> np.ndarray:
    """Centroids of the elements of a group (drawing cells of the main group, else its DOF nodes)."""
    if group == 0 and model.cells is not None and model.points is not None:
        return model.points[model.cells].mean(axis=1)
    raise ValueError("regions need element coordinates (model.points and model.cells)")


def region_dictionary(centroids: np.ndarray, min_elements: int | None = None, max_fraction: float = 0.25,
                      ratio: float = np.sqrt(2.0), spacing: float = 1.0) -> RegionDictionary:
    """Balls of element centroids at geometric radii (factor ``ratio``), centres on a grid of
    spacing ``spacing`` x radius (1: neighbouring balls overlap by ~40 % of the radius; every point
    lies in a ball of each scale). The smallest balls hold ``min_elements`` (default
    max(6, n / 2000)) elements: below that a region is finer than modal data resolve and only
    fits round-off; ~n regions in all.

    Examples
    --------
    >>> c = np.stack(np.meshgrid(np.arange(20.0), np.arange(10.0)), -1).reshape(-1, 2)
    >>> d = region_dictionary(c)
    >>> d.B.shape[0], bool(d.size > 50), bool(d.radii.min() < d.radii.max())
    (200, True, True)
    """
    from scipy.spatial import cKDTree

    c = np.asarray(centroids, dtype=float)
    n, dim = c.shape
    min_elements = max(6, n // 2000) if min_elements is None else int(min_elements)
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
        for i, m in zip(idx, members):
            if len(m) >= 1:
                cols.append(np.asarray(m, dtype=np.int64))
                centres.append(c[i])
                radii.append(r)
        r *= ratio
    rows = np.concatenate(cols)
    colidx = np.repeat(np.arange(len(cols)), [m.size for m in cols])
    B = sp.csc_matrix((np.ones(rows.size), (rows, colidx)), shape=(n, len(cols)))
    return RegionDictionary(B=B, centres=np.array(centres), radii=np.array(radii))


def connected_regions(model, change: np.ndarray, rtol: float = 0.05, group: int = 0) -> list:
    """Connected patches (through shared nodes) of elements whose |change| exceeds ``rtol`` x max.

    Returns a list of dicts (largest total |change| x size first) with keys ``elements`` (0-based),
    ``mean_change``, ``size`` (area, volume or length: the measure of the cells), ``centroid``.
    """
    change = np.asarray(change, dtype=float)
    big = np.abs(change) > rtol * max(float(np.max(np.abs(change))), 1e-300)
    if not big.any() or model.cells is None:
        return []
    cells = model.cells
    els = np.flatnonzero(big)
    # element-element adjacency through shared nodes, restricted to the changed elements
    nn = model.points.shape[0]
    rows = np.repeat(els, cells.shape[1])
    E2N = sp.csr_matrix((np.ones(rows.size), (rows, cells[els].ravel())), shape=(change.size, nn))
    A = (E2N @ E2N.T).tocsr()
    ncomp, label = sp.csgraph.connected_components(A[els][:, els], directed=False)
    meas = _cell_measures(model)
    cen = model.points[cells].mean(axis=1)
    out = []
    for k in range(ncomp):
        e = els[label == k]
        w = meas[e]
        out.append(dict(elements=e, mean_change=float(np.sum(change[e] * w) / np.sum(w)), size=float(w.sum()),
                        centroid=(cen[e] * w[:, None]).sum(axis=0) / w.sum()))
    out.sort(key=lambda d: -abs(d["mean_change"]) * d["size"])
    return out


def grow(model, elements, rings: int = 1) -> np.ndarray:
    """``elements`` grown by ``rings`` layers of node-adjacent elements (sorted indices)."""
    sel = np.zeros(model.nelements, dtype=bool)
    sel[np.asarray(elements, dtype=np.int64)] = True
    for _ in range(rings):
        sel |= np.isin(model.cells, np.unique(model.cells[sel])).any(axis=1)
    return np.flatnonzero(sel)


def share_inside(model, change, elements, rings: int = 1) -> float:
    """Share of sum |change| inside ``elements`` grown by ``rings`` (0 for no change at all)."""
    change = np.abs(np.asarray(change, dtype=float))
    tot = change.sum()
    return float(change[grow(model, elements, rings)].sum() / tot) if tot > 0 else 0.0


def _cell_measures(model) -> np.ndarray:
    P = model.points[model.cells]                       # (ne, nv, dim)
    ct = model.cell_type
    if ct == "triangle":
        a, b = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
        if P.shape[2] == 2:
            return 0.5 * np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
        return 0.5 * np.linalg.norm(np.cross(a, b), axis=1)
    if ct == "tetra":
        a, b, d = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0], P[:, 3] - P[:, 0]
        return np.abs(np.einsum("ij,ij->i", a, np.cross(b, d))) / 6.0
    if ct == "line":
        return np.linalg.norm(P[:, 1] - P[:, 0], axis=1)
    # quads / hexahedra: bounding-box measure of each cell (exact for axis-aligned cells)
    ext = P.max(axis=1) - P.min(axis=1)
    ext = ext[:, np.max(ext, axis=0) > 0]
    return np.prod(ext, axis=1)


# ------------------------------------------------------------------ the search
class _Search:
    """State of the region search: current factors, residual, model, shapes and Jacobian."""

    def __init__(self, prob, lo, hi, B, counters):
        self.prob, self.lo, self.hi, self.B, self.counters = prob, lo, hi, B, counters
        self.S: list = []
        self.a = np.zeros(0)
        self.x = np.zeros(prob.ps.size)
        self.p = prob.at(self.x)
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
        misfit decrease the linearization predicts for it (after the bound-keeping shortening)."""
        BS = self.B[:, S]
        Ja = np.asarray(self.J @ BS)
        x0 = np.asarray(BS @ a0).ravel()
        r0 = self.r + Ja @ (a0 - self._embed(S))          # residual predicted at a0 (new factors start at 0)
        # bounded linear least squares on the factors (each within its region's admissible range),
        # then the whole step shortened where overlapping regions would still leave an element's bounds
        from scipy.optimize import lsq_linear
        lo_a = np.maximum(self.lo_region[S], -1e30)
        hi_a = np.minimum(self.hi_region[S], 1e30)
        a_start = np.clip(a0, lo_a, hi_a)
        sol = lsq_linear(Ja, Ja @ a_start - (r0 + Ja @ (a_start - a0)), bounds=(lo_a, hi_a), lsmr_tol="auto",
                         method="bvls" if len(S) <= 50 else "trf")
        da = sol.x - a0
        t = self._box(x0, np.asarray(BS @ da).ravel())
        pred = self.cost - float(np.sum((r0 + t * (Ja @ da)) ** 2))
        return da, t, pred

    def gn_trial(self, S, a0, n_halvings: int = 3, step=None):
        """One Gauss-Newton step on the factors of regions S (from factors a0) with the current J;
        returns (a, r, model, V, cost, point) of the best trial (cost may exceed the current one)."""
        BS = self.B[:, S]
        da, t, _ = self.gn_step(S, a0) if step is None else step
        best = None
        for _ in range(n_halvings + 1):
            a = a0 + t * da
            pt = self.prob.at(np.asarray(BS @ a).ravel(), near=self.p)
            self.counters["eigensolutions"] += 1
            if best is None or pt.cost < best[4]:
                best = (a, pt.r, pt.model, pt.shapes, pt.cost, pt)
            if pt.cost < self.cost:
                break
            t *= 0.5
        return best

    def _embed(self, S):
        """Current factors laid out on S (new regions at 0)."""
        out = np.zeros(len(S))
        for j, k in enumerate(S):
            if k in self.S:
                out[j] = self.a[self.S.index(k)]
        return out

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


def localize_regions(prob, lo, hi, *, max_terms: int | None = None, polish_iter: int = 3, polish_tol: float = 0.1,
                     refit_iter: int = 3,
                     whitened: bool = False, dictionary: RegionDictionary | None = None, history=None):
    """Multi-resolution region search on the modal-property problem ``prob`` (see module doc).

    ``prob`` is a :class:`skfem_update.objective.ModalPropertyResidual` whose parameter space holds one parameter
    per element of the main group. Per selected region: one screening (on the current Jacobian),
    one Gauss-Newton step on all selected factors (one eigen-solution, a halving if it fails) and
    one new Jacobian; then ``polish_iter`` Gauss-Newton steps on the final set (chord: the Jacobian
    is refreshed only when a step fails). Returns a dict with x, the chosen regions (dictionary
    columns), their factors, the counters (eigen-solutions, Jacobians) and a message.
    """
    ps = prob.ps
    if len(ps.blocks) != 1:
        raise ValueError("method='regions' needs one parameter name per element (e.g. parameters=['E'])")
    nm, gi, off, els = ps.blocks[0]
    if gi != 0 or els.size != ps.model.nelements:
        raise ValueError("method='regions' needs every element of the main group as a parameter")
    t0 = time.perf_counter()
    if dictionary is None:
        dictionary = region_dictionary(element_centroids(ps.model))
    counters = dict(eigensolutions=1, jacobians=0, jacobian_seconds=0.0,
                    dictionary_seconds=time.perf_counter() - t0, screen_seconds=0.0)
    st = _Search(prob, lo, hi, dictionary.B.tocsc(), counters)
    cost0 = st.cost
    N = st.r.size
    from scipy.stats import chi2 as _chi2
    crit_chi2 = float(_chi2.ppf(0.999, N)) if whitened else 0.0
    max_terms = max_terms or max(1, min(4, N // 20))

    def need():
        """The decrease a further region must bring: BIC's 2 ln N (whitened) or 10 % of the misfit."""
        return 2.0 * np.log(N) if whitened else 0.1 * st.cost

    def log(label):
        if history is not None:
            history.append(dict(iteration=len(history), residual=np.sqrt(st.cost), corrected=label, seconds={},
                                step=0.0, _x=st.x.copy()))

    rule = "BIC: 2 ln N" if whitened else "10 % of the misfit"
    message = _select(st, max_terms, need, rule, refit_iter, cost0, log)
    # exchange: when the data are still not explained, a region chosen early may be a local
    # minimum (a ball of the wrong size or place); try replacing each by the best region screened
    # with the others kept (one trial eigen-solution each, on the current Jacobian)
    if st.S and st.cost > crit_chi2:
        _exchange(st, need_fn=need, log=log)
    _polish(st, polish_iter, polish_tol, log)
    return dict(x=st.x, regions=st.S, factors=st.a, state=(st.r, st.model, st.V, st.J), counters=counters,
                message=message, cost=st.cost, cost0=cost0, dictionary=dictionary)


def _select(st, max_terms, need, rule, refit_iter, cost0, log) -> str:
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
                    f"<= {rule} = {need():.3g}: stop")
        trial = st.gn_trial(S_try, st._embed(S_try), step=step)
        drop = st.cost - trial[4]
        if drop <= need():
            return f"a further region lowers the misfit by {drop:.3g} <= {rule} = {need():.3g}: stop"
        st.accept(S_try, trial)
        log([f"region {j}" for j in st.S])
        _refit(st, drop, need, refit_iter, log)
        if st.cost <= 1e-20 * cost0:
            return "misfit at round-off"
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
def run(problem):
    """``method="regions"``: localization of compact regions from one linearization of the
    modal-property residual (frequencies and sensor shapes), whitened by the measured standard
    deviations or the assumed noise of :func:`skfem_update.weights.noise_weights`."""
    from scipy.stats import chi2 as _chi2

    from ..objective import ModalPropertyResidual
    from ..result import make_result
    from ..status import Stop, finalize, noise_basis
    from ..weights import noise_weights

    model, data, ps = problem.model, problem.data, problem.space
    # k: the pairing's number of modes, so that its eigen-solutions are reused
    prob = ModalPropertyResidual(ps, data, problem.rows, problem.mass, *noise_weights(data),
                                 k=min(model.ndofs - 1, data.n_modes + 4), scheduler=problem.scheduler)
    history = [dict(iteration=0, residual=None, corrected=[], seconds={}, step=0.0)]
    out = localize_regions(prob, problem.lo, problem.hi, max_terms=problem.options.max_terms, whitened=True,
                           history=history)
    history[0]["residual"] = float(np.sqrt(out["cost0"]))
    for h in history:
        h.pop("_x", None)
    upd = out["state"][1]
    V = np.zeros((upd.ndofs, data.n_modes))
    V[:, data.frequencies_hz > 0] = out["state"][2]
    cost = dict(out["counters"], factorizations=prob.n_factorizations,
                eigensolutions=prob.n_eigensolutions, chi2_before=out["cost0"], chi2_after=out["cost"])
    res = make_result(problem, upd, out["x"], history, V, "regions", out["message"], cost=cost,
                      selected=[f"region {k} (radius {out['dictionary'].radii[k]:.3g})" for k in out["regions"]])
    res.regions = connected_regions(model, res.changes[ps.names[0]])
    # converged only when the data are explained: the whitened misfit within its 99.9 % chi-square
    # quantile (measured std, or the assumed 0.1 % / 1 % noise); else the search stopped short
    n_res = int(prob.flex.size * (1 + data.n_measured))
    crit = float(_chi2.ppf(0.999, n_res))
    explained = out["cost"] <= crit
    cost["chi2_critical"] = crit
    cost["noise"] = noise_basis(data)
    if not explained:
        res.message += (f"; the misfit chi2 = {out['cost']:.4g} stays above its noise level {crit:.4g} "
                        f"({n_res} residuals): the regions found do not explain the data")
    elif cost["noise"] != "measured":
        # the stop and "explained" rest on an assumed noise level: say so (with exact data the
        # search could go further; with noisier data than assumed it may have fitted noise)
        res.message += (f"; explained within the {cost['noise']}: give frequency_std / shape_std of the "
                        "measurement for a stop at its real noise level")
    reason = "converged" if out["regions"] and explained else (
        "time_limit" if out["message"].startswith("time limit") else "stalled")
    return finalize(res, problem, Stop(reason, out["cost0"], out["cost"], out["message"]),
                    identifiability=None)
