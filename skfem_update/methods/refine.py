"""Finishing a region search: piecewise-constant regions whose boundaries move element by element.

The region search of :mod:`skfem_update.methods.regions` explains the data with a few balls of the mesh.
A ball is the right answer only when the damage is a ball of one of the dictionary's sizes; a
patch on an edge, in a corner, or two patches leave a misfit the balls cannot remove, and the
factor of a ball larger than the damage is diluted (the 20,400-DOF plate of issue #20: a region
3.4x the patch at -18 % for a -40 % patch). This module finishes the answer:

* the change is held as a **partition** of the elements: label 0 (unchanged) or region ``k`` with
  one relative change ``a_k`` per region (:class:`Partition`);
* from one Jacobian of the modal-property residual, a **linearized greedy** moves single elements
  across a boundary (an element of the two rings around region ``k`` joins it, an element of a
  region leaves it) while every move lowers the linearized misfit with the factors refitted (the
  factor columns are projected off), and pairs of moves where no single one pays (a boundary
  element out, its neighbour in: the region slides). A move must pay the model-selection price of
  one parameter (:class:`StopRule`), so noise is not fitted element by element. When no single
  move pays (a mesh much finer than what the data resolve), facet-connected stretches of the
  candidates are moved together, the group size growing geometrically from 4 until a group pays
  or the group is the whole candidate set of its label (:func:`_group_sizes`). The
  linearization is taken in the log-stiffness ``u = ln(1 + x)`` (see :class:`_Linear`);
* the batch of moves and the refitted factors are checked on the updated model (one
  eigen-solution); a batch whose actual decrease falls short of a quarter of the predicted one is
  halved; the next batch reuses the Jacobian (chord) until a batch fails or finds nothing, then a
  new Jacobian is taken; the whole search stays within a :class:`Budget` of Jacobians and
  eigen-solutions.

* then (:func:`relax_and_round`), when the data are still unexplained, the boundary is relaxed: one
  parameter per boundary element (a region's elements next to another label and the facet ring
  around the regions) and one log-factor per region core, Levenberg-Marquardt steps checked on the
  model, each boundary element rounded into its region when its relaxed change passes half the
  region's; passes repeat from the rounded partition until the labels settle or the floor is
  reached;
* finally (:func:`polish_elements`, the fallback), when the data are still unexplained, one parameter per element
  inside the regions and one facet ring around them, the regions' values the prior: truncated-SVD
  steps in the log-stiffness whose rank the BIC chooses (each singular direction one parameter,
  so noise is not fitted element by element; without standard deviations the noise variance is
  estimated from the residual but not below the floor's, :func:`_rank_criterion`), within a trust
  region, checked on the model, the Jacobian reused along the steps and updated by Broyden's secant
  from each accepted step (:func:`_secant_svd`); a trial that falls short of its prediction is
  corrected to second order once (:func:`_second_order`) before the trust region shrinks.

Each pass costs one Jacobian (one factorization per mode) or one eigen-solution; the moves are
dense linear algebra on the (n_residuals x n_candidates) block of the Jacobian. The trials that
mostly fail -- the halved batches of moves, the relaxation's damping ladders, the finish's
second-order corrections -- can be screened on a Rayleigh-Ritz model around the point
(:mod:`skfem_update.methods.ritz`, when :data:`REDUCED_TRIALS` is set; off by default, as it saved no
wall time where measured): one the reduced model rejects by a clear margin costs no eigen-solution
(it is charged to the budget all the same, so each stage ends where it would without it), every
other trial is decided by a full eigen-solution.

Stop rules (:class:`StopRule`): with measured standard deviations the residual is whitened, and a
further parameter must lower chi2 by ``ln N`` (BIC); without them the noise variance is not
assumed but estimated from the residual (model selection with unknown variance:
``N ln(RSS / N) + k ln N``), so exact data are fitted as far as the moves reach, and the fit is
finished at ``RSS <= floor^2 RSS_0`` (residuals at ``floor`` = 1e-6 of the start).

What the moves do not reach (measured, ``docs/notes/regions.md``): below ~1e-3 of the starting
residual on noise-free data, the single and paired moves change the misfit by 100-1000x more than
what is left and their linearized effects err by more than that, so the last few boundary
elements stay where they are. The boundary relaxation gets there on most single compact patches
(``docs/notes/regfin.md``); where it does not (the labels settle short of the floor, or the budget
ends), the search stops short of the floor and says so.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

import numpy as np

from ..model.geometry import MeshAdjacency
from ..optimize.selection import bic, bic_need
from ..optimize.solvers import bounded_step
from .ritz import HeldFactor, screened_first
from ..status import FLOOR, critical_chi2

if TYPE_CHECKING:
    from ..objective import Objective, Point

__all__ = ["MeshAdjacency", "Partition", "StopRule", "refine_partition", "polish_elements", "relax_and_round",
           "regrow_finish", "smooth_finish"]


class StopRule:
    """What a further parameter must bring, and when the fit is finished.

    ``whitened``: the residual is whitened by measured standard deviations (chi2 with known
    variance); otherwise the common noise variance is unknown and estimated from the residual.

    Examples
    --------
    >>> rule = StopRule(n=100, whitened=False, cost0=1.0)
    >>> bool(rule.need(1.0, 2) > 0.05), rule.at_floor(1e-13)
    (True, True)
    """

    def __init__(self, n: int, whitened: bool, cost0: float, floor: float = FLOOR):
        self.n = int(n)
        self.whitened = bool(whitened)
        self.cost0 = float(cost0)
        self.floor = float(floor)
        self.ln_n = float(np.log(max(self.n, 2)))
        self.critical = critical_chi2(self.n, 0) if self.whitened else None

    @property
    def sigma2(self) -> float | None:
        """The noise variance of the residual: 1 when whitened, None (estimated) otherwise."""
        return 1.0 if self.whitened else None

    def need(self, cost: float, dk: float) -> float:
        """The misfit decrease that ``dk`` more parameters must bring at misfit ``cost``: ``dk ln N``
        (chi2, known variance) or ``cost (1 - exp(-dk ln N / N))`` (BIC with the variance estimated
        from the residual: ``N ln(RSS'/RSS) + dk ln N < 0``)."""
        return bic_need(cost, self.n, dk, self.sigma2)

    def at_floor(self, cost: float) -> bool:
        """The residual fell to ``floor`` of the start (or, whitened, chi2 is below round-off)."""
        return float(cost) <= self.floor ** 2 * self.cost0

    def explained(self, cost: float) -> bool:
        """Known variance: chi2 at or below its critical value (:data:`skfem_update.status.CHI2_QUANTILE`).
        Unknown: the residual at its floor."""
        if self.whitened:
            return float(cost) <= self.critical
        return self.at_floor(cost)

    def describe(self) -> str:
        if self.whitened:
            return f"BIC on chi2 with the measured standard deviations ({self.ln_n:.3g} per parameter)"
        return (f"BIC with the noise variance estimated from the residual (N ln(RSS/N) + k ln N, N = {self.n}); "
                f"floor: residual {self.floor:.0e} of the start")


@dataclass
class Partition:
    """Piecewise-constant change: ``labels`` (n,) with 0 = unchanged and k = region k (1-based),
    ``factors`` (K,) the relative change of each region."""

    labels: np.ndarray
    factors: np.ndarray

    @property
    def x(self) -> np.ndarray:
        return np.r_[0.0, self.factors][self.labels]

    @property
    def n_regions(self) -> int:
        return int(self.factors.size)

    def members(self, k: int) -> np.ndarray:
        """Elements of region ``k`` (1-based)."""
        return np.flatnonzero(self.labels == k)

    @classmethod
    def from_x(cls, x: np.ndarray) -> Partition:
        """Regions = the distinct nonzero values of ``x`` (overlapping balls give one region per
        overlap pattern), largest sum |change| first."""
        x = np.asarray(x, dtype=float)
        nz = np.flatnonzero(x != 0)
        vals, inv = np.unique(x[nz], return_inverse=True)
        weight = np.bincount(inv, minlength=vals.size) * np.abs(vals)
        order = np.argsort(-weight, kind="stable")
        rank = np.empty_like(order)
        rank[order] = np.arange(order.size)
        labels = np.zeros(x.size, dtype=np.int64)
        labels[nz] = rank[inv] + 1
        return cls(labels=labels, factors=vals[order].astype(float))

    def compact(self) -> Partition:
        """Empty regions removed, labels renumbered (order kept)."""
        counts = np.bincount(self.labels, minlength=self.n_regions + 1)[1:]
        keep = np.flatnonzero(counts > 0)
        new = np.zeros(self.n_regions + 1, dtype=np.int64)
        new[keep + 1] = np.arange(1, keep.size + 1)
        return Partition(labels=new[self.labels], factors=self.factors[keep].copy())


def _orth(F: np.ndarray) -> np.ndarray:
    """Orthonormal basis of the range of the columns of F (rank-revealing SVD)."""
    if F.shape[1] == 0:
        return np.zeros((F.shape[0], 0))
    U, s, _ = np.linalg.svd(F, full_matrices=False)
    return U[:, s > 1e-12 * max(float(s.max(initial=0.0)), 1e-300)]


class _Linear:
    """The linearized residual around the current point in the log-stiffness variables
    ``u = ln(1 + x)``: ``r + J_U diag(1 + x) (u' - u)`` for a partition u' whose changes lie in U
    (``pos``: element -> column of ``J_U``, -1 outside).

    Why ln(1 + x): a soft inclusion changes the strain energy about as ``(s - 1) / (1 + (s - 1) / 2)``
    of its stiffness ratio s = 1 + x (it sheds strain to its surroundings), which ln s follows to
    second order; on a -40 % patch (2,000-DOF plate, near the solution) the linearized misfit at
    the truth was 146 in x and 2.6 in u against 0.31 where the linearization was taken."""

    def __init__(self, J_U, pos, r, part):
        self.J, self.pos, self.r, self.part = J_U, pos, r, part
        self.x0 = part.x
        self.u0 = np.log1p(self.x0)

    def columns(self, els):
        """Columns d r / d u of the elements ``els`` (N x len(els))."""
        return self.J[:, self.pos[els]] * (1.0 + self.x0[els])[None, :]

    def factor_columns(self, labels, K):
        """Response of each region's log-factor: the sum of its elements' columns (N x K)."""
        F = np.zeros((self.J.shape[0], K))
        for k in range(1, K + 1):
            els = np.flatnonzero(labels == k)
            if els.size:
                F[:, k - 1] = self.columns(els).sum(axis=1)
        return F

    def residual(self, labels, factors):
        u = np.log1p(np.r_[0.0, factors])[labels]
        d = np.flatnonzero(u != self.u0)
        return self.r + self.columns(d) @ (u[d] - self.u0[d])

    def refit(self, labels, lo_f, hi_f):
        """Factors refitted by bounded linear least squares at fixed labels and the predicted misfit
        (:func:`bounded_factors`, in u)."""
        a0 = self.part.factors
        rho = self.residual(labels, a0)
        F = self.factor_columns(labels, a0.size)
        b0 = np.log1p(a0)
        b = bounded_factors(F, rho, b0, np.log1p(np.maximum(lo_f, -0.98)), np.log1p(hi_f))
        rho = rho + F @ (b - b0)
        return np.expm1(b), float(rho @ rho)


#: largest change of a region's log-stiffness ln(1 + a) per linearized step (0.5: a factor 1.65
#: on the stiffness); a step within this trust region keeps the prediction useful
TRUST = 0.5


def bounded_factors(F, rho, a0, lo_f, hi_f):
    """Least-squares ``a`` minimizing ``||rho + F (a - a0)||`` within ``[lo_f, hi_f]`` and the
    trust region ``|a - a0| <= TRUST`` (the shared bounded step,
    :func:`~skfem_update.optimize.solvers.bounded_step`)."""
    if a0.size == 0:
        return a0.copy()
    lo = np.maximum(lo_f, a0 - TRUST)
    hi = np.minimum(hi_f, a0 + TRUST)
    da, _ = bounded_step(F, rho, a0, lo, hi)
    return a0 + da


def _candidates(part, adj, U_mask, rings=2):
    """(element, target label) pairs: elements of the ``rings`` rings around region k (inside U)
    may join k; every element of a region may leave it (target 0)."""
    els, tgt = [], []
    for k in range(1, part.n_regions + 1):
        inside = part.labels == k
        ring = adj.grow(inside, rings) & ~inside & U_mask
        e = np.flatnonzero(ring)
        els.append(e)
        tgt.append(np.full(e.size, k))
    sup = np.flatnonzero(part.labels > 0)
    els.append(sup)
    tgt.append(np.zeros(sup.size, dtype=np.int64))
    return np.concatenate(els).astype(np.int64), np.concatenate(tgt).astype(np.int64)


class _MoveModel:
    """The linearized misfit of single moves (and pairs of moves) with every factor refitted: the
    factor columns are projected off, ``delta_j = 2 c_j g_j + c_j^2 h_j`` for a move of coefficient
    ``c_j`` (target log-factor minus present) along the projected column ``P J_j``."""

    def __init__(self, lin, cand_e, cand_k):
        part = lin.part
        self.fext = np.log1p(np.r_[0.0, part.factors])
        self.labels = part.labels.copy()
        self.cand_e, self.cand_k = cand_e, cand_k
        self.Jc = lin.columns(cand_e)
        self.tgt = self.fext[cand_k]
        self.xc = self.fext[self.labels[cand_e]]
        self.hn = np.einsum("ij,ij->j", self.Jc, self.Jc)
        self.rho = lin.r.copy()
        self.F = lin.factor_columns(self.labels, part.n_regions)
        self.blocked = np.zeros(cand_e.size, dtype=bool)

    def deltas(self):
        """(single-move decreases delta (m,), projected residual norm^2, Q)."""
        Q = _orth(self.F)
        rp = self.rho - Q @ (Q.T @ self.rho)
        QJ = Q.T @ self.Jc
        self._Q, self._QJ = Q, QJ
        coef = self.tgt - self.xc
        delta = 2.0 * coef * (self.Jc.T @ rp) + coef ** 2 * (self.hn - np.einsum("ij,ij->j", QJ, QJ))
        delta[self.blocked | (coef == 0)] = np.inf
        return delta, float(rp @ rp)

    def group_deltas(self, S):
        """Decreases of moving whole groups of candidates at once (``S``: sparse (m, n_groups)
        membership), every factor refitted; a group whose candidates are all blocked: inf."""
        Q = _orth(self.F)
        rp = self.rho - Q @ (Q.T @ self.rho)
        coef = np.where(self.blocked, 0.0, self.tgt - self.xc)
        Jg = np.asarray((S.T @ (self.Jc * coef[None, :]).T).T)            # (N, n_groups)
        QJ = Q.T @ Jg
        delta = 2.0 * (Jg.T @ rp) + np.einsum("ij,ij->j", Jg, Jg) - np.einsum("ij,ij->j", QJ, QJ)
        active = np.asarray(S.T @ (coef != 0).astype(float)).ravel() > 0
        delta[~active] = np.inf
        return delta, float(rp @ rp)

    def best_pair(self, delta, n_best: int = 60):
        """The best pair of moves of two different elements among the ``n_best`` best single ones:
        (i, j, delta_pair) or None. A pair can pay where neither move alone does (a boundary
        element out, its neighbour in: the region slides)."""
        ok = np.flatnonzero(np.isfinite(delta))
        if ok.size < 2:
            return None
        top = ok[np.argsort(delta[ok])[:n_best]]
        coef = (self.tgt - self.xc)[top]
        P = self.Jc[:, top] - self._Q @ self._QJ[:, top]
        D = delta[top][:, None] + delta[top][None, :] + 2.0 * np.outer(coef, coef) * (P.T @ P)
        D[self.cand_e[top][:, None] == self.cand_e[top][None, :]] = np.inf
        i, j = np.unravel_index(int(np.argmin(D)), D.shape)
        return int(top[i]), int(top[j]), float(D[i, j])

    def apply(self, j):
        e, k_new = self.cand_e[j], self.cand_k[j]
        k_old = self.labels[e]
        col = self.Jc[:, j]
        self.rho += (self.tgt[j] - self.xc[j]) * col
        if k_old > 0:
            self.F[:, k_old - 1] -= col
        if k_new > 0:
            self.F[:, k_new - 1] += col
        self.labels[e] = k_new
        same = self.cand_e == e
        self.xc[same] = self.tgt[j]
        self.blocked |= same


def _greedy_moves(lin, cand_e, cand_k, need, max_moves):
    """Moves (indices into the candidates), best first: each the largest decrease of the linearized
    misfit with every factor refitted, while it exceeds ``need(cost)`` (a pair of moves: twice
    that, tried when no single move pays); an element moves at most once per batch."""
    mm = _MoveModel(lin, cand_e, cand_k)
    seq = []
    while len(seq) < int(max_moves):
        delta, cost = mm.deltas()
        j = int(np.argmin(delta))
        if delta[j] < -need(cost):
            mm.apply(j)
            seq.append(j)
            continue
        pair = mm.best_pair(delta)
        if pair is None or not pair[2] < -2.0 * need(cost):
            break
        for q in pair[:2]:
            mm.apply(q)
            seq.append(q)
    return seq


#: the smallest group of candidates moved together when no single element's move pays, and the
#: factor by which the group size grows until a group pays: on a mesh much finer than what the data
#: resolve one element changes the misfit by less than the price of a decision, while a stretch of
#: the boundary does; how long a stretch must be depends on how much finer the mesh is than the data
GROUP_MIN, GROUP_GROWTH = 4, 4

#: the largest group size tried (None: up to the largest candidate set of one target label)
MAX_GROUP: int | None = None


def _group_sizes(cand_k: np.ndarray) -> list[int]:
    """Group sizes ``GROUP_MIN * GROUP_GROWTH**i`` up to the largest candidate set of one target label
    (the last size that set itself) and :data:`MAX_GROUP`: the data's resolution decides where a group
    first pays, not a fixed list."""
    top = int(np.bincount(cand_k).max(initial=0)) if cand_k.size else 0
    if MAX_GROUP is not None:
        top = min(top, int(MAX_GROUP))
    sizes, s = [], GROUP_MIN
    while s < top:
        sizes.append(s)
        s *= GROUP_GROWTH
    return sizes + ([top] if top >= GROUP_MIN else [])


def _candidate_groups(adj, cand_e, cand_k, size):
    """Sparse (m, n_groups) membership: the candidates of each target label cut into facet-connected
    groups of up to ``size`` (breadth first from the lowest-numbered free candidate; deterministic)."""
    import collections

    import scipy.sparse as sp

    G = adj.facet_graph()
    rows, cols, n_g = [], [], 0
    for k in np.unique(cand_k):
        idx = np.flatnonzero(cand_k == k)
        sub = G[cand_e[idx]][:, cand_e[idx]].tocsr()
        seen = np.zeros(idx.size, dtype=bool)
        for s0 in range(idx.size):
            if seen[s0]:
                continue
            grp, queue = [s0], collections.deque([s0])
            seen[s0] = True
            while queue and len(grp) < size:
                a = queue.popleft()
                for b in sub.indices[sub.indptr[a]:sub.indptr[a + 1]]:
                    if not seen[b] and len(grp) < size:
                        seen[b] = True
                        grp.append(int(b))
                        queue.append(int(b))
            rows += idx[grp].tolist()
            cols += [n_g] * len(grp)
            n_g += 1
    return sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(cand_e.size, n_g))


def _group_moves(lin, cand_e, cand_k, need, max_moves, adj):
    """As :func:`_greedy_moves` with groups of candidates moved together (sizes :func:`_group_sizes`),
    the smallest size at which a group's move pays ``need``; the moves (candidate indices) of the
    chosen groups, best group first ([] when none pays at any size)."""
    mm = _MoveModel(lin, cand_e, cand_k)
    for size in _group_sizes(cand_k):
        S = _candidate_groups(adj, cand_e, cand_k, size)
        Sc = S.tocsc()
        seq = []
        for _ in range(max(10, int(max_moves) // size)):
            delta, cost = mm.group_deltas(S)
            g = int(np.argmin(delta))
            if not delta[g] < -need(cost):
                break
            for j in Sc.indices[Sc.indptr[g]:Sc.indptr[g + 1]]:
                if not mm.blocked[j] and mm.tgt[j] != mm.xc[j]:
                    mm.apply(int(j))
                    seq.append(int(j))
        if seq:
            return seq
    return []


def _labels_after(part, cand_e, cand_k, seq):
    labels = part.labels.copy()
    labels[cand_e[seq]] = cand_k[seq]
    return labels


def _factor_range(labels, K, lo, hi):
    """Admissible factor of each region: the intersection of its elements' bounds, kept off a
    bound of -1 (a vanishing modulus makes the model singular)."""
    lo_f, hi_f = np.full(K, -np.inf), np.full(K, np.inf)
    for k in range(1, K + 1):
        m = labels == k
        if m.any():
            lo_f[k - 1], hi_f[k - 1] = float(np.max(lo[m])), float(np.min(hi[m]))
    return np.where(lo_f <= -1.0, -0.98, lo_f), hi_f


#: above this many elements the refinement's Jacobians cover only the regions and three rings
#: around them (the element products of the whole mesh would dominate); below, the whole mesh,
#: so the next region can be screened on the same linearization
FULL_JACOBIAN_ELEMENTS = 200_000


@dataclass
class Fit:
    """The search's state: the evaluated ``point``, its ``partition`` and, when taken there, the
    Jacobian block ``J`` over the elements ``cols`` (``pos``: element -> column, -1 outside);
    ``fresh``: ``J`` was taken at ``point`` (else it is a chord Jacobian of an earlier point)."""

    point: object
    partition: Partition
    J: np.ndarray | None = None
    cols: np.ndarray | None = None
    pos: np.ndarray | None = None
    fresh: bool = False

    def jacobian(self, prob, adj, counters, full: bool = True, rings: int = 3):
        """The Jacobian at the point (kept): every element (``full``) or the regions and ``rings``
        rings around them; a kept full Jacobian serves any request."""
        import time

        if self.J is not None and (self.cols.size == adj.n_elements or not full):
            return self
        U = np.ones(adj.n_elements, dtype=bool) if full else adj.grow(self.partition.labels > 0, rings)
        cols = np.flatnonzero(U)
        t0 = time.perf_counter()
        self.J = prob.jacobian_at(self.point, cols=None if full else cols)
        counters["jacobian_seconds"] = counters.get("jacobian_seconds", 0.0) + time.perf_counter() - t0
        counters["jacobians"] = counters.get("jacobians", 0) + 1
        self.cols = cols
        self.pos = np.full(adj.n_elements, -1, dtype=np.int64)
        self.pos[cols] = np.arange(cols.size)
        self.fresh = True
        return self


def _try_moves(prob, fit, lin, cand_e, cand_k, seq, lo, hi, counters, budget, tries=3, held=None):
    """Apply the first t moves of ``seq`` (t = all, half, a quarter; none: a factor step) with the
    factors refitted; accept the first whose actual decrease reaches a quarter of the predicted
    one. Returns (Fit, n_moves) or None. ``held`` (:data:`REDUCED_TRIALS`): the trials are screened
    on the reduced model around the point first (:func:`skfem_update.methods.ritz.screened_first`):
    a batch it rejects by a clear margin costs no eigen-solution."""
    part, point = lin.part, fit.point
    ts = [0] if not seq else sorted({max(1, len(seq) >> s) for s in range(tries)}, reverse=True)
    trials = {}

    def make(i):                    # the refit of trial i (None: it predicts no decrease)
        if i not in trials:
            labels = _labels_after(part, cand_e, cand_k, seq[:ts[i]])
            lo_f, hi_f = _factor_range(labels, part.n_regions, lo, hi)
            a, pred = lin.refit(labels, lo_f, hi_f)
            ok = point.cost - pred > (0.0 if ts[i] else 1e-3 * point.cost)
            trials[i] = (Partition(labels=labels, factors=a).compact(), pred) if ok else None
        return None if trials[i] is None else trials[i][0].x

    def accept(pt, i):
        return pt.cost < point.cost and point.cost - pt.cost >= 0.25 * (point.cost - trials[i][1])

    got, i, _ = screened_first(prob, point, make, len(ts), accept,
                               lambda i: point.cost - 0.25 * (point.cost - trials[i][1]), counters,
                               held if REDUCED_TRIALS else None, allow_full=lambda: budget.allows(eigensolutions=1))
    return None if got is None else (Fit(point=got, partition=trials[i][0]), ts[i])


class Budget:
    """Caps on the Jacobians (one factorization per mode each) and eigen-solutions a search may
    spend; ``counters`` holds what was spent."""

    def __init__(self, counters: dict, jacobians: int, eigensolutions: int):
        self.counters, self.jacobians, self.eigensolutions = counters, int(jacobians), int(eigensolutions)

    def allows(self, jacobians: int = 0, eigensolutions: int = 0) -> bool:
        c = self.counters
        return (c.get("jacobians", 0) + jacobians <= self.jacobians
                and c.get("eigensolutions", 0) + eigensolutions <= self.eigensolutions)


def refine_partition(prob: Objective, fit: Fit, lo: np.ndarray, hi: np.ndarray, rule: StopRule, adj: MeshAdjacency,
                     counters: dict, max_iter: int = 12, log: Callable[[Fit, int], None] | None = None,
                     max_moves: int | None = None, budget: Budget | None = None) -> tuple[Fit, str]:
    """Move region boundaries element by element from ``fit`` until the misfit reaches its floor,
    no move pays ``rule``, ``max_iter`` passes, or the ``budget`` is spent (see module doc).

    ``prob``: an objective with ``at(x, near)`` and ``jacobian_at(point, cols)`` over one parameter
    per element; ``lo``, ``hi``: element bounds. Returns (Fit, reason) with reason one of
    "floor", "no significant move", "no decrease", "max_iter", "budget"; the returned Fit keeps
    its Jacobian when that was taken at its point. The halved batches of a pass are screened on a
    reduced model (:func:`_try_moves`), its factorization held for the call.
    """
    budget = Budget(counters, 10 ** 9, 10 ** 9) if budget is None else budget
    with HeldFactor(counters) as held:
        return _refine_passes(prob, fit, lo, hi, rule, adj, counters, max_iter, log, max_moves, budget, held)


def _refine_passes(prob, fit, lo, hi, rule, adj, counters, max_iter, log, max_moves, budget, held):
    """The passes of :func:`refine_partition`."""
    full = adj.n_elements <= FULL_JACOBIAN_ELEMENTS
    for _ in range(int(max_iter)):
        if rule.at_floor(fit.point.cost):
            return fit, "floor"
        if fit.J is None and not budget.allows(jacobians=1, eigensolutions=1):
            return fit, "budget"
        if not budget.allows(eigensolutions=1):
            return fit, "budget"
        fit = fit.jacobian(prob, adj, counters, full=full)
        part = fit.partition
        lin = _Linear(fit.J, fit.pos, fit.point.r, part)
        U = np.zeros(adj.n_elements, dtype=bool)
        U[fit.cols] = True
        cand_e, cand_k = _candidates(part, adj, U)
        n_sup = int(np.count_nonzero(part.labels))
        n_moves = max(10, n_sup // 2) if max_moves is None else max_moves
        seq = _greedy_moves(lin, cand_e, cand_k, lambda c: rule.need(c, 1.0), n_moves)
        grouped = not seq
        if grouped:
            seq = _group_moves(lin, cand_e, cand_k, lambda c: rule.need(c, 1.0), n_moves, adj)
        got = _try_moves(prob, fit, lin, cand_e, cand_k, seq, lo, hi, counters, budget, held=held)
        lin = None             # a refused chord's Jacobian is freed before the next one is taken
        if got is not None:
            new, t = got
            # chord: the next pass reuses this Jacobian at the new point (refreshed when it fails)
            new.J, new.cols, new.pos = fit.J, fit.cols, fit.pos
            fit = new
            counters["moves"] = counters.get("moves", 0) + t
            if grouped and t:
                counters["group_moves"] = counters.get("group_moves", 0) + t
            counters["refine_passes"] = counters.get("refine_passes", 0) + 1
            if log is not None:
                log(fit, t)
            continue
        if fit.fresh:
            return fit, ("no significant move" if not seq else "no decrease")
        fit = Fit(point=fit.point, partition=fit.partition)
    return fit, "max_iter"


# ------------------------------------------------------------------ element-level finish
def _tsvd_step(W, s, Zt, r, u, lo_u, hi_u, rule, k_paid, radius=TRUST):
    """The truncated-SVD step in the log-stiffness with the rank chosen by the BIC (each singular
    direction one parameter, ``k_paid`` already paid), shortened into the trust region and the
    bounds: (du, predicted cost, rank) or None when no rank lowers the BIC."""
    cost = float(r @ r)
    ok = s > 1e-12 * max(float(s[0]), 1e-300) if s.size else np.zeros(0, dtype=bool)
    m = int(np.count_nonzero(ok))
    if m == 0:
        return None
    c = W[:, :m].T @ r
    D = np.cumsum(Zt[:m].T * (-c / s[:m])[None, :], axis=1)                 # du of rank 1..m
    with np.errstate(divide="ignore", invalid="ignore"):
        over = np.where(D < 0, (lo_u - u)[:, None] / D, np.where(D > 0, (hi_u - u)[:, None] / D, np.inf))
    t = np.minimum(1.0, np.minimum(radius / np.maximum(np.max(np.abs(D), axis=0), 1e-300),
                                   0.95 * np.min(np.where(over > 0, over, 0.0), axis=0)))
    pred = np.maximum(cost - (2.0 * t - t ** 2) * np.cumsum(c ** 2), 0.0)
    crit = _rank_criterion(pred, rule, k_paid + np.arange(1, m + 1))
    k = int(np.argmin(crit))
    if not crit[k] < _rank_criterion(cost, rule, k_paid) or t[k] <= 0:
        return None
    return t[k] * D[:, k], float(pred[k]), k + 1


def _rank_criterion(rss, rule, k):
    """The BIC of the element finish's rank choice. Known variance (whitened): chi2 + k ln N.
    Unknown: ``-2 ln L`` with the noise variance estimated from the residual but not below the
    floor's, ``sigma^2 = max(RSS, F) / N`` with ``F = floor^2 RSS_0``, plus ``k ln N``: above the
    floor ``N ln(RSS / N) + N``, below it ``N ln(F / N) + N RSS / F`` (continuous at F).

    Why not the estimated variance alone with the prediction clamped at the floor: then a step's
    gain is at most ``N ln(RSS / F)``, which buys fewer directions the nearer the fit comes to the
    floor (none at the floor), while the last factor of a few down to it may need as many
    directions as the factors before it; residuals below the floor are worth what noise at the
    floor's level would be (``docs/notes/floor.md``)."""
    if rule.whitened:
        return bic(rss, rule.n, k, rule.sigma2)
    n, F = rule.n, max(rule.floor ** 2 * rule.cost0, 1e-300)
    rss = np.asarray(rss, dtype=float)
    with np.errstate(divide="ignore"):
        above = n * np.log(np.maximum(rss, F) / n) + n
    below = n * np.log(F / n) + n * rss / F
    return np.where(rss >= F, above, below) + np.asarray(k, dtype=float) * np.log(max(n, 2))


def polish_elements(prob: Objective, fit: Fit, lo: np.ndarray, hi: np.ndarray, rule: StopRule, adj: MeshAdjacency,
                    counters: dict, budget: Budget, rings: int = 1, max_iter: int = 8,
                    log: Callable[[np.ndarray, float], None] | None = None, measure: np.ndarray | None = None,
                    ring_scale: float = 1.0) -> tuple[np.ndarray, Point, str]:
    """Element-level Gauss-Newton inside the regions and ``rings`` facet rings around them
    (:meth:`MeshAdjacency.grow_facets`), with the regions' values as the prior.

    Each step is a truncated SVD in the log-stiffness ``u = ln(1 + x)`` (the minimum-norm
    correction from the partition, the norm weighted by the element ``measure``: the same answer on
    a finer mesh) whose rank -- every singular direction priced as one parameter -- is chosen by
    the BIC of ``rule`` (noise is not fitted element by element), shortened into a trust region on
    max |du| and the bounds, and checked on the model (one eigen-solution): the radius shrinks when
    the decrease falls short of a quarter of the prediction. Steps reuse one Jacobian (a chord; the
    first one the boundary moves' last Jacobian when it covers the elements), updated along each
    accepted step by Broyden's secant (:data:`FINISH_SECANT`), until one fails. A trial's
    second-order correction is screened on a reduced model (:func:`_second_order`), its
    factorization held for the call. Where the family keeps a factorization (3D meshes), the trials'
    eigen-solutions first try the block iteration preconditioned by it
    (:func:`skfem_update.linalg.eigen.near_trials`).

    Why: the partition fixes the place and the amount of the change, but its size/change split and
    its last boundary elements lie below what single-element moves resolve. Returns (x, point,
    reason), reason one of "floor", "explained", "no significant step", "no decrease", "max_iter",
    "budget", "no region".
    """
    from ..linalg.eigen import near_trials

    # the trials are trust-region steps from the point whose modes start the block iteration
    with HeldFactor(counters) as held, near_trials():
        return _polish_steps(prob, fit, lo, hi, rule, adj, counters, budget, rings, max_iter, log, measure,
                             ring_scale, held)


def _polish_steps(prob, fit, lo, hi, rule, adj, counters, budget, rings, max_iter, log, measure, ring_scale, held):
    """The steps of :func:`polish_elements`."""
    support = fit.partition.labels > 0
    x, point = fit.partition.x.copy(), fit.point
    if not support.any():
        return x, point, "no region"
    U = np.flatnonzero(adj.grow_facets(support, rings))
    w = np.ones(U.size) if measure is None else np.sqrt(measure[U] / np.mean(measure[U]))
    w = w / np.where(support[U], 1.0, ring_scale)
    box = (np.log1p(np.maximum(lo[U], -0.98)) * w, np.log1p(np.minimum(hi[U], 1e30)) * w)
    svd, fresh, radius = None, False, [TRUST]
    if fit.J is not None and np.all(fit.pos[U] >= 0):
        svd, fresh = _scaled_svd(fit.J[:, fit.pos[U]], x[U], w), fit.fresh
    for _ in range(int(max_iter)):
        if rule.explained(point.cost):
            return x, point, "floor" if rule.at_floor(point.cost) else "explained"
        if svd is None:
            if not budget.allows(jacobians=1, eigensolutions=1):
                return x, point, "budget"
            svd, fresh = _scaled_svd(prob.jacobian_at(point, cols=U), x[U], w), True
            # the radius shrank for the errors of a Jacobian taken elsewhere (a chord); a Jacobian
            # at the point starts from the whole trust region again
            radius[0] = TRUST
            counters["jacobians"] = counters.get("jacobians", 0) + 1
        elif not budget.allows(eigensolutions=1):
            return x, point, "budget"
        got = _polish_trial(prob, point, x, U, w, svd, box, rule, fit.partition.n_regions, counters, budget, radius,
                            held=held)
        if isinstance(got, tuple):
            if FINISH_SECANT:
                svd = _secant_svd(svd, (np.log1p(got[0][U]) - np.log1p(x[U])) * w, got[1].r - point.r)
            x, point = got
            fresh = False
            counters["polish_steps"] = counters.get("polish_steps", 0) + 1
            if log is not None:
                log(x, point.cost)
            continue
        if fresh or got == "budget":
            if got != "budget":
                counters["finish_weak"] = _weak_share(svd, point.r, w)
            return x, point, got
        svd = None
    return x, point, "max_iter"


#: the region search's element finish makes a second start (:func:`regrow_finish`) when it stalls without
#: standard deviations (``skfem_update.methods.regions._second_start``): on the 2e3-DOF plates it lowered
#: the residual 8-11x where the search's region was smaller and stronger than the patch, and cost 3-6
#: Jacobians and 10-40 eigen-solutions on every stalled case (``docs/notes/floor12.md``)
REGROW = True

#: passes of the boundary moves in :func:`regrow_finish` (within its budget)
REGROW_PASSES = 12

#: :func:`regrow_finish` runs the element finish only when its refined regions' misfit is at most this
#: multiple of the first regions' (a cost gate: where the grown regions refined to 0.2-2.1x the first
#: misfit the finish from them ended 19-76x below the first finish; at 4.4x and 10.6x no lower;
#: ``docs/notes/floor12.md``)
REGROW_GATE = 3.0


def regrow_finish(prob: Objective, fit: Fit, lo: np.ndarray, hi: np.ndarray, rule: StopRule, adj: MeshAdjacency,
                  counters: dict, budget: Budget, measure: np.ndarray | None = None, ring_scale: float = 1.0,
                  max_iter: int = 24) -> tuple[np.ndarray, Point, str, Partition] | None:
    """A second start of the element finish from the regions of ``fit`` grown by one facet ring: each
    element next to a region joins it, the region's log-factor scaled to keep its integral
    (``sum measure ln(1 + a)``), the factors refitted (:func:`_factor_steps`), the boundaries moved
    (:func:`refine_partition`, which can drop elements again) and the element finish run from there
    (:func:`polish_elements`) when the refined regions' misfit is within :data:`REGROW_GATE` of the
    first regions'. Returns (x, point, reason, the partition it started from), or None when the grown
    regions and their facet ring hold at least as many elements as the data have numbers (``rule.n``):
    a finish there is not determined by the data, and on large meshes the second start would spend its
    Jacobians and eigen-solutions on every stalled run.

    Why: a region smaller and stronger than the damage (a 30-element region at -61 % for a 50-element
    patch at -40 %) can be a local minimum of the region-level misfit -- no single element move,
    evaluated on the model with the factor refitted, lowers it -- and the element finish from it, a
    local descent, stays in its basin while the straight path to the truth rises above it
    (``docs/notes/floor12.md``). The grown region holds the patch; the moves then take the extra
    elements out at a factor nearer the truth's."""
    part = fit.partition
    labels = part.labels.copy()
    G = adj.facet_graph()
    for k in range(1, part.n_regions + 1):
        near = np.asarray(G @ (part.labels == k).astype(float)).ravel() > 0
        labels[near & (labels == 0)] = k
    if np.count_nonzero(adj.grow_facets(labels > 0, 1)) >= rule.n:
        return None
    meas = np.ones(labels.size) if measure is None else np.asarray(measure, dtype=float)
    old = np.bincount(part.labels, weights=meas, minlength=part.n_regions + 1)[1:]
    grown = np.bincount(labels, weights=meas, minlength=part.n_regions + 1)[1:]
    b = np.log1p(part.factors) * old / np.maximum(grown, 1e-300)
    start = Partition(labels=labels, factors=np.expm1(b))
    pt = prob.at(start.x, near=fit.point)
    counters["eigensolutions"] = counters.get("eigensolutions", 0) + 1
    f1, _ = _factor_steps(prob, Fit(point=pt, partition=start), lo, hi, rule, counters, budget)
    f2, _ = refine_partition(prob, f1, lo, hi, rule, adj, counters, REGROW_PASSES, budget=budget)
    if f2.point.cost > REGROW_GATE * fit.point.cost:
        return f2.partition.x, f2.point, "no decrease", f2.partition
    x, p, why = polish_elements(prob, f2, lo, hi, rule, adj, counters, budget, max_iter=max_iter, measure=measure,
                                ring_scale=ring_scale)
    return x, p, why, f2.partition


#: a singular direction of the finish's Jacobian is "seen" by the data when its singular value is at
#: least this fraction of the largest (the stall's words, :func:`_weak_share`)
SEEN = 1e-3


#: the region search makes a third start of the element finish, a continuation under a roughness prior
#: (:func:`smooth_finish`), when the finish and its second start stall without standard deviations
#: (``skfem_update.methods.regions._smooth_start``; ``docs/notes/floor13.md``)
SMOOTH = True

#: the first weight of :func:`smooth_finish`'s roughness prior, relative to the largest squared singular
#: value of the Jacobian: the prior governs the directions the data see below :data:`SEEN` of the
#: strongest (``sqrt(alpha) = SEEN``) and is lowered tenfold after every accepted step
SMOOTH_ALPHA = SEEN ** 2


def _facet_differences(adj: MeshAdjacency, U: np.ndarray) -> np.ndarray:
    """Rows ``v_i - v_j`` over the facets between two elements of ``U`` and rows ``v_i`` over the
    facets between an element ``i`` of ``U`` and one outside it (held unchanged): the roughness of a
    field on ``U`` that is zero outside it, one unit row per facet."""
    G = adj.facet_graph().tocoo()
    pos = np.full(adj.n_elements, -1, dtype=np.int64)
    pos[U] = np.arange(U.size)
    a, b = pos[G.row], pos[G.col]
    inner = (a >= 0) & (b >= 0) & (G.row < G.col)
    edge = (a >= 0) & (b < 0)
    n_in, n_edge = int(np.count_nonzero(inner)), int(np.count_nonzero(edge))
    D = np.zeros((n_in + n_edge, U.size))
    D[np.arange(n_in), a[inner]] = 1.0
    D[np.arange(n_in), b[inner]] = -1.0
    D[n_in + np.arange(n_edge), a[edge]] = 1.0
    return D


def _smooth_step(A, r, D, v, alpha, mu, box, rpp=None):
    """The step ``dv`` minimizing ``|A dv + r|^2 + alpha s0^2 |D (v + dv)|^2 + mu s0^2 |dv|^2``
    (``s0``: the largest singular value of ``A``), clipped into ``box``; (dv, predicted misfit). With
    ``rpp`` (the residual's second derivative along a step): that step's geodesic acceleration, the
    same system's solution for the right-hand side ``-rpp`` (no prior term), returned as dv."""
    from ..linalg.threads import single_thread_blas

    s0 = np.linalg.norm(A, 2)
    rows, rhs = [A], [-r if rpp is None else -rpp]
    if alpha > 0:
        rows.append(np.sqrt(alpha) * s0 * D)
        rhs.append(-np.sqrt(alpha) * s0 * (D @ v) if rpp is None else np.zeros(D.shape[0]))
    if mu > 0:
        rows.append(np.sqrt(mu) * s0 * np.eye(v.size))
        rhs.append(np.zeros(v.size))
    with single_thread_blas():
        dv = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=1e-12)[0]
    if rpp is not None:
        return dv, 0.0
    dv = np.clip(v + dv, box[0], box[1]) - v
    lin = r + A @ dv
    return dv, float(lin @ lin)


#: the probe of :func:`smooth_finish`'s geodesic acceleration: the residual at this fraction of the step
#: gives its second derivative along the step (one eigen-solution)
SMOOTH_PROBE = 0.1


def _accelerated(prob, point, x, U, A, D, v, dv, alpha, mu, box, counters):
    """``dv`` plus half its geodesic acceleration (the correction for the residual's curvature along
    ``dv``, from one probe at :data:`SMOOTH_PROBE` of the step), clipped into ``box``; ``dv`` itself
    when the acceleration is not small beside it (at least 0.75 of its length: the second-order
    model does not hold that far)."""
    h = SMOOTH_PROBE
    xh = x.copy()
    xh[U] = np.expm1(v + h * dv)
    ph = prob.at(xh, near=point)
    counters["eigensolutions"] = counters.get("eigensolutions", 0) + 1
    rpp = 2.0 / h * ((ph.r - point.r) / h - A @ dv)
    a, _ = _smooth_step(A, point.r, D, v, alpha, mu, box, rpp=rpp)
    if not np.linalg.norm(a) < 0.75 * np.linalg.norm(dv):
        return dv
    return np.clip(v + dv + 0.5 * a, box[0], box[1]) - v


def smooth_finish(prob: Objective, fit: Fit, lo: np.ndarray, hi: np.ndarray, rule: StopRule, adj: MeshAdjacency,
                  counters: dict, budget: Budget, rings: int = 1, alpha: float = SMOOTH_ALPHA,
                  tries: int = 5) -> tuple[np.ndarray, Point, str] | None:
    """The element finish as a continuation under a roughness prior, from the regions of ``fit``:
    Gauss-Newton steps in the log-stiffness ``v = ln(1 + x)`` over the regions and ``rings`` facet rings,
    each on a Jacobian taken at its point, minimizing ``|r + A dv|^2 + alpha s0^2 |D (v + dv)|^2`` (``D``:
    the facet differences of the field, zero outside, :func:`_facet_differences`), checked on the model
    and accepted when the misfit falls; ``alpha`` is lowered tenfold after each accepted step (towards the
    exact fit) and a Levenberg-Marquardt damping raised after each rejected one (``tries`` in a row end it);
    a step that does not lower the misfit is retried once with its geodesic acceleration (:func:`_accelerated`:
    one probe eigen-solution and one for the trial). Returns
    (x, point, reason) at the lowest misfit reached, reason one of "floor", "no decrease", "budget"; None
    when the support holds at least as many elements as the data have numbers.

    Why: where the finish stalls, the misfit left lies in directions the data see weakly -- patterns of
    neighbouring elements that trade against each other -- and the finish's minimum-norm steps wander
    along that valley (the patch's elements spread from -65 % to 0 for a -40 % truth, the straight path
    to the truth rising 2e4x above the stall). A rough field costs the prior, so the weak directions
    move towards the smooth fit of the data first, and the prior fades as the misfit falls; a fresh
    Jacobian per step and the acceleration follow the valley's curvature (``docs/notes/floor13.md``: with
    the acceleration on every step instead, 2 eigen-solutions a step, two of the four measured cases ended
    on the budget)."""
    support = fit.partition.labels > 0
    U = np.flatnonzero(adj.grow_facets(support, rings))
    if not support.any() or U.size >= rule.n:
        return None
    D = _facet_differences(adj, U)
    box = (np.log1p(np.maximum(lo[U], -0.98)), np.log1p(np.minimum(hi[U], 1e30)))
    x, point, mu, fails, why = fit.partition.x.copy(), fit.point, 0.0, 0, "no decrease"
    A = None
    while not rule.at_floor(point.cost):
        if A is None:
            if not budget.allows(jacobians=1, eigensolutions=1):
                why = "budget"
                break
            A = prob.jacobian_at(point, cols=U) * (1.0 + x[U])[None, :]
            counters["jacobians"] = counters.get("jacobians", 0) + 1
        elif not budget.allows(eigensolutions=1):
            why = "budget"
            break
        v = np.log1p(x[U])
        dv, pred = _smooth_step(A, point.r, D, v, alpha, mu, box)
        xn = x.copy()
        xn[U] = np.expm1(v + dv)
        pt = prob.at(xn, near=point)
        counters["eigensolutions"] = counters.get("eigensolutions", 0) + 1
        if not pt.cost < point.cost and budget.allows(eigensolutions=2):
            da = _accelerated(prob, point, x, U, A, D, v, dv, alpha, mu, box, counters)
            if da is not dv:
                xa = x.copy()
                xa[U] = np.expm1(v + da)
                pa = prob.at(xa, near=point)
                counters["eigensolutions"] = counters.get("eigensolutions", 0) + 1
                if pa.cost < pt.cost:
                    xn, pt, dv = xa, pa, da
        c0 = max(rule.cost0, 1e-300)        # the stop's words: misfits relative to the start's
        counters["smooth_last"] = (float(np.abs(dv).max(initial=0.0)), pred / c0, pt.cost / c0, point.cost / c0)
        if pt.cost < point.cost:
            x, point, A, fails = xn, pt, None, 0
            alpha, mu = alpha / 10.0, mu / 10.0
            counters["smooth_steps"] = counters.get("smooth_steps", 0) + 1
            continue
        fails += 1
        if fails >= tries:
            break
        mu = max(10.0 * mu, 1e-8)
    return x, point, ("floor" if rule.at_floor(point.cost) else why)


def _weak_share(svd, r, w=None, seen: float = SEEN):
    """Where the misfit a linear step could remove lies in the spectrum of the Jacobian ``svd``
    (``W, s, Zt``, over ``v = w ln(1 + x)``) at residual ``r``: (the directions seen, ``s >= seen
    s[0]``; the parameters; the share of the removable misfit ``sum (W^T r)^2`` in the directions not
    seen; the largest log-change ``|ln(1 + x)|`` of the Gauss-Newton step over the directions seen).

    Why: the element finish stalls where the misfit left is removed only by a long step -- along
    directions the data see weakly, or far along the ones they see -- and such a step meets the
    model's curvature (``docs/notes/floor12.md``); the stop's words give both numbers.

    Examples
    --------
    >>> W, s, Zt = np.eye(3), np.array([1.0, 1e-2, 1e-5]), np.eye(3)
    >>> k, m, share, step = _weak_share((W, s, Zt), np.array([0.0, 1e-2, 3e-2]))
    >>> (k, m, round(share, 3), round(step, 3))
    (2, 3, 0.9, 1.0)
    """
    W, s, Zt = svd
    if not s.size or not s[0] > 0:
        return 0, int(Zt.shape[1]), 0.0, 0.0
    c = W.T @ r
    k = int(np.count_nonzero(s >= seen * s[0]))
    tot = float(c @ c)
    dv = Zt[:k].T @ (c[:k] / s[:k])
    du = dv if w is None else dv / w
    return k, int(Zt.shape[1]), (float(c[k:] @ c[k:]) / tot if tot > 0 else 0.0), float(np.abs(du).max(initial=0.0))


#: the element finish's chord (the SVD of its Jacobian) is updated along every accepted step by
#: Broyden's rank-one secant -- the step's actual residual change, no adjoint solve -- instead of
#: kept as it was taken. Along the trials that fall short too: measured and not kept (the 2e4 tet
#: solid stopped 8x higher; ``docs/notes/finish10.md``)
FINISH_SECANT = True


def _secant_svd(svd, dv, dr):
    """The SVD of ``A + (dr - A dv) dv^T / |dv|^2``: Broyden's rank-one update of the chord
    ``A = W diag(s) Zt`` along a step ``dv`` whose actual residual change was ``dr`` (the updated
    chord maps ``dv`` to ``dr`` and agrees with ``A`` on every direction orthogonal to it), on one
    BLAS thread (:func:`_scaled_svd`).

    Why: the finish's steps reuse one Jacobian while they pay; far from where it was taken its
    predictions fall short (the model's curvature, ``docs/notes/floor.md``) and the trust region
    shrinks. Each trial measures the residual's change along its own step for the price of the
    eigen-solution that checks it; folded into the chord, the next step's prediction includes it.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> A, dv, dr = rng.standard_normal((5, 8)), rng.standard_normal(8), rng.standard_normal(5)
    >>> W, s, Zt = _secant_svd(np.linalg.svd(A, full_matrices=False), dv, dr)
    >>> bool(np.allclose((W * s) @ Zt @ dv, dr))
    True
    """
    from ..linalg.threads import single_thread_blas

    W, s, Zt = svd
    dd = float(dv @ dv)
    if not dd > 0:
        return svd
    A = (W * s[None, :]) @ Zt
    A += np.outer(dr - A @ dv, dv / dd)
    with single_thread_blas():
        return np.linalg.svd(A, full_matrices=False)


def _scaled_svd(J, x, w):
    """SVD of the columns d r / d v of ``v = w ln(1 + x)`` (``J``: d r / d x), on one BLAS thread: a
    few hundred rows gain nothing from threads, and threads beside the solver's oversubscribe the
    cores (a 234 x 1,500 SVD: 0.06 s on one thread, 0.2-0.8 s on the default two at load 1, 25 s at load 17)."""
    from ..linalg.threads import single_thread_blas

    with single_thread_blas():
        return np.linalg.svd(J * ((1.0 + x) / w)[None, :], full_matrices=False)


def _polish_trial(prob, point, x, U, w, svd, box, rule, k_paid, counters, budget, radius, tries: int = 3,
                  held=None):
    """One checked truncated-SVD step: (x, point), or the reason there is none ("no significant
    step", "no decrease", "budget"). ``radius`` (a one-element list, kept between steps) bounds
    max |dv|: a quarter of the tried step when the decrease falls short of a quarter of the
    prediction (the BIC then picks the rank that pays within it), doubled (up to :data:`TRUST`)
    when the prediction held. A trial that falls short first gets a second-order correction
    (:func:`_second_order`); the last shortfall is kept in ``counters`` (``finish_shortfall``: the
    trial's misfit over its prediction, ``finish_step``: its largest change) for the stop's words."""
    W, s, Zt = svd
    v = np.log1p(x[U]) * w
    for _ in range(tries):
        step = _tsvd_step(W, s, Zt, point.r, v, box[0], box[1], rule, k_paid, radius[0])
        if step is None:
            return "no significant step"
        if not budget.allows(eigensolutions=1):
            return "budget"
        dv, pred, k = step
        xn = x.copy()
        xn[U] = np.expm1((v + dv) / w)
        pt = prob.at(xn, near=point)
        counters["eigensolutions"] = counters.get("eigensolutions", 0) + 1
        ratio = (point.cost - pt.cost) / max(point.cost - pred, 1e-300)
        if ratio < 0.25:
            xn, pt = _second_order(prob, point, x, U, w, svd, box, v, dv, k, xn, pt, counters, budget,
                                   point.cost - 0.25 * (point.cost - pred), held=held)
            ratio = (point.cost - pt.cost) / max(point.cost - pred, 1e-300)
        if ratio >= 0.25:
            if ratio >= 0.75:
                radius[0] = min(TRUST, 2.0 * radius[0])
            counters.pop("finish_shortfall", None)
            counters.pop("finish_step", None)
            return xn, pt
        # how far the model's misfit stayed above the linear prediction (the stall's words)
        counters["finish_shortfall"] = float(pt.cost / max(pred, 1e-300))
        counters["finish_step"] = float(np.abs(dv).max())
        radius[0] = 0.25 * min(radius[0], float(np.abs(dv).max()))
    return "no decrease"


def _second_order(prob, point, x, U, w, svd, box, v, dv, k, xn, pt, counters, budget, enough, held=None):
    """The trial ``(xn, pt)`` of step ``dv`` (rank ``k``) corrected to second order, when it is above
    ``enough``: the departure of the model's residual from the linear prediction,
    ``e = r(v + dv) - (r + J dv)`` (the curvature along the step, measured by the trial itself), is
    removed within the step's ``k`` singular directions, ``dv - J_k^+ e``, checked on the model (one
    eigen-solution). Returns the better of the two (x, point).

    Why: near the floor the residual left lies in directions the data see weakly, and a step along
    them is long enough that its second-order error exceeds the residual; shortening the step gains
    little per eigen-solution, the corrected step keeps its length (the second-order correction of
    constrained optimization). One correction: a second, from a corrected trial that still fell
    short, did not lower the misfit on the measured cases (``docs/notes/floor.md``). ``held``
    (:data:`REDUCED_TRIALS`): the corrected trial is screened on the reduced model around
    ``point`` first (:func:`skfem_update.methods.ritz.screened_first`)."""
    if not pt.cost > enough or not budget.allows(eigensolutions=1):
        return xn, pt
    W, s, Zt = svd
    e = pt.r - point.r - W @ (s * (Zt @ dv))
    dc = np.clip(v + dv - Zt[:k].T @ ((W[:, :k].T @ e) / s[:k]), box[0], box[1]) - v
    xc = x.copy()
    xc[U] = np.expm1((v + dc) / w)
    counters["second_order"] = counters.get("second_order", 0) + 1
    # screened on the reduced model: a correction it clearly finds no better than the trial costs no
    # eigen-solution (the trial is kept, as when the correction is evaluated and found no better)
    pc, _, _ = screened_first(prob, point, lambda _k: xc, 1, lambda p, _k: p.cost < pt.cost, lambda _k: pt.cost,
                              counters, held if REDUCED_TRIALS else None)
    return (xc, pc) if pc is not None else (xn, pt)


# ------------------------------------------------------------------ relax and round
def _facet_components(adj: MeshAdjacency, mask: np.ndarray) -> np.ndarray:
    """Labels 1..n of the facet-connected components of ``mask`` (0 outside)."""
    import scipy.sparse as sp

    adj.grow_facets(np.zeros(adj.n_elements, dtype=bool), 0)          # builds the facet graph
    idx = np.flatnonzero(mask)
    labels = np.zeros(adj.n_elements, dtype=np.int64)
    if idx.size:
        _, lab = sp.csgraph.connected_components(adj._facet_graph[1][idx][:, idx], directed=False)
        labels[idx] = lab + 1
    return labels


def relax_and_round(prob: Objective, fit: Fit, lo: np.ndarray, hi: np.ndarray, rule: StopRule, adj: MeshAdjacency,
                    counters: dict, budget: Budget, max_outer: int = 14, steps: int = 2,
                    log: Callable[[Fit, str], None] | None = None) -> tuple[Fit, str]:
    """Relax the boundary of the regions of ``fit`` and round it back, until the labels settle.

    The regions are first split into their facet-connected components (one factor each). Per outer
    pass: the parameters are one log-factor per region on its core (the elements not on
    its facet boundary) and one log-change per boundary element (a region's elements next to
    another label, and the facet ring around the regions); ``steps`` Levenberg-Marquardt steps on
    them (checked on the model; the first on the previous pass's last Jacobian, a chord, when it
    covers the band, so that a pass costs one Jacobian: :func:`_relax_boundary`); then each
    boundary element is rounded into the region it borders when its relaxed change passes half the
    region's, else out (:func:`_round_boundary`). The next pass starts from the rounded partition
    (whether or not it is better: the relaxed fit drags the boundary towards the data), the best
    partition is kept, and when the labels repeat the factors are finished by Gauss-Newton
    (:func:`_factor_steps`, on the chord's columns) and the passes start once more from the best
    partition with half the step. When the passes end on the budget or their limit, the best
    partition's factors are finished on what the budget has left (its labels may be right while its
    factors are still the relaxed cores').
    Returns (best Fit, reason): "floor", "explained", "settled", "budget", "max_iter", "no region", or
    "underdetermined" (the boundary holds as many elements as the data have numbers: the data do
    not place each of them, and the relaxation is not tried).

    Why: the single-element moves of :func:`refine_partition` rank their candidates by a
    linearization whose errors exceed the differences between them; relaxed, the boundary
    elements take intermediate values whose size says which side of the boundary they belong to,
    while the core keeps the few parameters the data determine.

    The damping ladders of the steps are screened on a reduced model (:func:`_relax_ladder`), its
    factorization held for the stage and freed on return.
    """
    with HeldFactor(counters) as held:
        return _relax_passes(prob, fit, lo, hi, rule, adj, counters, budget, max_outer, steps, log, held)


def _relax_passes(prob, fit, lo, hi, rule, adj, counters, budget, max_outer, steps, log, held):
    """The passes of :func:`relax_and_round`."""
    best, part, point = fit, _split_components(fit.partition, adj), fit.point
    if part.n_regions == 0 or not np.any(part.labels):
        return best, "no region"
    seen, caps, chord = [], [RELAX_STEP, 0.5 * RELAX_STEP], None
    why, capped, stage_start = "max_iter", False, part
    lm_level = [0]
    for _ in range(int(max_outer)):
        if rule.explained(best.point.cost):
            return best, "floor" if rule.at_floor(best.point.cost) else "explained"
        if not budget.allows(jacobians=steps - (chord is not None), eigensolutions=steps + 2):
            why = "budget"
            break
        B, tgt, core = _boundary(part, adj)
        if B.size + part.n_regions >= rule.n:
            return best, "underdetermined"
        v, point, chord, cut = _relax_boundary(prob, part, point, B, core, counters, steps, caps[0], chord=chord,
                                               wide=adj.grow_facets(part.labels > 0, 2),
                                               damping=lm_level, held=held)
        capped = capped or cut
        new = _round_boundary(part, B, tgt, v)
        pt = prob.at(new.x, near=point)
        counters["eigensolutions"] = counters.get("eigensolutions", 0) + 1
        counters["roundings"] = counters.get("roundings", 0) + 1
        got = Fit(point=pt, partition=new)
        if log is not None:
            log(got, f"boundary relaxed and rounded ({new.n_regions} region(s))")
        settled = any(np.array_equal(new.labels, q) for q in seen)
        seen.append(new.labels)
        if settled:
            got, _F = _factor_steps(prob, got, lo, hi, rule, counters, budget, chord=chord)
        if got.point.cost < best.point.cost:
            best = got
        if settled and not rule.explained(best.point.cost):
            # the fixed point depends on the step: once more from the best partition, shorter steps;
            # not when no step of these passes was cut to the step and they started from the best
            # partition (the shorter step would repeat them, up to the chord it starts with)
            if len(caps) == 1 or (not capped and _same(best.partition, stage_start)):
                return best, "settled"
            caps, seen, part, point = caps[1:], [], best.partition, best.point
            stage_start, capped = best.partition, False
            continue
        part, point = new, pt
    # the passes ended on the budget or their limit: the best partition's factors finished on what is
    # left (its labels may be right and its factors not yet: they were the relaxed cores')
    if not rule.explained(best.point.cost):
        best, _F = _factor_steps(prob, best, lo, hi, rule, counters, budget, chord=chord)
        if rule.explained(best.point.cost):
            return best, "floor" if rule.at_floor(best.point.cost) else "explained"
    return best, why


#: largest change of a log-stiffness per relaxed boundary step: 1.0 lets a boundary element cross
#: a -40 % boundary (ln 0.6 = -0.51) in one step; when the rounded boundary settles short of the
#: floor the passes are repeated from the best partition with half of it (on seven 2,000-DOF
#: plates 5 reached the floor with 1.0 alone, 2 with 0.5 alone; the 576-tet beam with 0.5 only;
#: docs/notes/regfin.md)
RELAX_STEP = 1.0


def _same(a: Partition, b: Partition) -> bool:
    """The same labels and factors."""
    return bool(np.array_equal(a.labels, b.labels) and np.array_equal(a.factors, b.factors))


def _split_components(part, adj, min_elements: int = 3):
    """``part`` with every region split into its facet-connected components of at least
    ``min_elements`` elements, each with the region's factor (a region in two places may need two
    values: two patches of different strength); smaller pieces (elements attached by a vertex or an
    edge) join the component they touch, else the largest (each would add a factor the data barely
    see)."""
    labels = np.zeros_like(part.labels)
    factors = []
    for k in range(1, part.n_regions + 1):
        comp = _facet_components(adj, part.labels == k)
        sizes = np.bincount(comp, minlength=2)[1:]
        big = np.flatnonzero(sizes >= min(min_elements, sizes.max())) + 1
        new = {int(c): len(factors) + 1 + i for i, c in enumerate(big)}
        factors += [part.factors[k - 1]] * big.size
        for c, lab in new.items():
            labels[comp == c] = lab
        largest = new[int(big[np.argmax(sizes[big - 1])])]
        for e in np.flatnonzero((comp > 0) & ~np.isin(comp, big)):
            one = np.zeros(labels.size, dtype=bool)
            one[e] = True
            touch = labels[adj.grow(one, 1)]
            touch = touch[np.isin(touch, list(new.values()))]
            labels[e] = int(np.bincount(touch).argmax()) if touch.size else largest
    return Partition(labels=labels, factors=np.asarray(factors, dtype=float))


def _boundary(part, adj):
    """(boundary elements B, the region each may join (its own, or the region of a facet neighbour
    for the ring), core mask: region elements not on their facet boundary)."""
    lab = part.labels
    inside = lab > 0
    edge = np.zeros(lab.size, dtype=bool)
    for k in range(1, part.n_regions + 1):
        m = lab == k
        edge |= m & adj.grow_facets(~m, 1)
    ring = adj.grow_facets(inside, 1) & ~inside
    B = np.flatnonzero(edge | ring)
    G = adj._facet_graph[1]
    tgt = lab[B].copy()
    for i in np.flatnonzero(tgt == 0):
        nb = lab[G.indices[G.indptr[B[i]]:G.indptr[B[i] + 1]]]
        nb = nb[nb > 0]
        tgt[i] = int(np.bincount(nb).argmax()) if nb.size else 0
    return B[tgt > 0], tgt[tgt > 0], inside & ~edge


def _relax_boundary(prob, part, point, B, core, counters, steps, cap=1.0, chord=None, wide=None, damping=None,
                    held=None):
    """``steps`` Levenberg-Marquardt steps on [one log-factor per region core, the log-change of
    each boundary element], max |dv| <= ``cap``: (v = [b, u_B], point at the last accepted step,
    chord, whether an accepted step was cut to ``cap``). ``damping``: a one-element list holding
    the rung of :data:`RELAX_DAMPING` the steps start from, kept between calls (one below the last
    accepted rung: a failed trial costs an eigen-solution).

    The Jacobians are taken over the band and ``wide`` (the regions and two facet rings), and the
    last one is returned as ``chord`` = (d r / d x, element -> column): the next pass's first step
    reuses it when it covers that pass's band (a pass moves the boundary by a ring at most), and
    takes a fresh Jacobian only when the chord step fails. Each Jacobian costs one factorization per
    mode whatever its columns; the chord saves one of the two per pass. ``held``: the stage's
    :class:`~skfem_update.methods.ritz.HeldFactor`, with which the damping ladder is screened on a
    reduced model (:func:`_relax_ladder`; None: every rung in full)."""
    K = part.n_regions
    b = np.log1p(part.factors)
    u = np.log1p(part.x)
    sel = core.copy()
    sel[B] = True
    cols = np.flatnonzero(sel | (False if wide is None else wide))
    pos = np.full(part.labels.size, -1, dtype=np.int64)
    pos[cols] = np.arange(cols.size)
    coreK = [np.flatnonzero(core & (part.labels == k)) for k in range(1, K + 1)]
    use_chord = chord is not None and bool(np.all(chord[1][sel] >= 0))
    step, capped = 0, False
    if not any(c.size for c in coreK) and not np.size(B):
        return np.r_[np.log1p(part.factors), u[B]], point, chord, capped    # nothing to relax: no step
    while step < int(steps):
        if step == 0 and use_chord:
            Jx, pJ = chord
        else:
            Jx, pJ = prob.jacobian_at(point, cols=cols), pos
            counters["jacobians"] = counters.get("jacobians", 0) + 1
            chord = (Jx, pJ)

        def du(e, Jx=Jx, pJ=pJ, u=u):
            return Jx[:, pJ[e]] * np.exp(u[e])[None, :]                             # d r / d u

        G = np.column_stack([du(c).sum(axis=1) for c in coreK] + [du(B)])
        scale = max(float(np.einsum("ij,ij->", G, G)) / G.shape[1], 1e-300)   # mean of diag(G^T G)
        free = np.full(G.shape[1], np.inf)

        def trial(k, G=G, scale=scale, free=free, point=point, u=u, b=b):
            dv, _ = bounded_step(G, point.r, np.zeros(G.shape[1]), -free, free,
                                 damping=RELAX_DAMPING[k] * scale)
            big = float(np.abs(dv).max(initial=0.0))
            if big > cap:
                dv *= cap / big
            u2 = u.copy()
            for j, c in enumerate(coreK):
                u2[c] = b[j] + dv[j]
            u2[B] = u[B] + dv[K:]
            return u2, dv, big > cap

        # the ladder starts one rung below the last accepted damping (Levenberg-Marquardt's update)
        L0 = damping[0] if damping is not None else 0
        accepted, k_acc = _relax_ladder(prob, point, trial, L0, counters, held)
        if damping is not None:
            damping[0] = max(0, L0 + k_acc - 2) if accepted is not None else 0
        if accepted is None and step == 0 and use_chord:
            use_chord = False                      # the chord failed: the same step on a fresh Jacobian
            continue
        step += 1
        if accepted is None:
            break
        u, point, dv, cut = accepted
        capped = capped or cut
        b = b + dv[:K]
    return np.r_[b, u[B]], point, chord, capped


def _relax_ladder(prob, point, trial, L0, counters, held):
    """The first rung from ``L0`` of :data:`RELAX_DAMPING` whose step ``trial(rung)`` = (u, dv, cut)
    lowers the misfit: (accepted (u, point, dv, cut) or None, rungs up to the accepted one).

    With ``held`` (:data:`REDUCED_TRIALS`), the rungs are tested on the reduced model around
    ``point`` first (:func:`skfem_update.methods.ritz.screened_first`): a rung it rejects by a clear
    margin costs no eigen-solution, every other rung is decided by one."""
    n = len(RELAX_DAMPING) - L0
    steps = {}

    def make(k):
        if k not in steps:
            steps[k] = trial(L0 + k)
        return np.expm1(steps[k][0])

    got, k, _ = screened_first(prob, point, make, n, lambda p, _k: p.cost < point.cost, lambda _k: point.cost,
                               counters, held if REDUCED_TRIALS else None)
    if got is None:
        return None, n
    u2, dv, cut = steps[k]
    return (u2, got, dv, cut), k + 1


#: screen the trials of the relaxation's damping ladders and of the boundary moves' halved batches
#: on the reduced model of :mod:`skfem_update.methods.ritz` (False: every trial in full). Off by
#: default: it skips 8 % (2e4 plates) to 19 % (2e3 set) of the eigen-solutions with identical answers,
#: but each screened trial costs a third of a full one at 2e4 and it skipped none on the 2e4 tet
#: solid, so no wall time was gained (``docs/notes/relax11.md``); larger models not measured
REDUCED_TRIALS = False


#: the damping ladder of a relaxed boundary step (times the mean of diag(G^T G)): near Gauss-Newton
#: first, then more damped until the misfit decreases
RELAX_DAMPING = (1e-8, 1e-5, 1e-2, 1.0)


def _round_boundary(part, B, tgt, v):
    """The partition with region factors ``expm1(v[:K])`` and each boundary element in its target
    region when its relaxed log-change passes half the region's, else in no region."""
    K = part.n_regions
    b = v[:K]
    labels = part.labels.copy()
    labels[B] = 0
    bt = b[tgt - 1]
    labels[B[v[K:] * np.sign(bt) > 0.5 * np.abs(bt)]] = tgt[v[K:] * np.sign(bt) > 0.5 * np.abs(bt)]
    return Partition(labels=labels, factors=np.expm1(b)).compact()


def _factor_steps(prob, fit, lo, hi, rule, counters, budget, max_steps: int = 3, h: float = 1e-4, chord=None):
    """Gauss-Newton on the region factors alone (labels fixed), while each step lowers the misfit;
    returns the last improved Fit and the last factor columns (None when none was taken).

    The columns (d r / d ln(1 + a_k)) are the sums of the region's element columns of a ``chord``
    Jacobian (d r / d x, element -> column; :func:`_relax_boundary`) when it covers every region
    element, then updated along each step the model took (Broyden's secant): one eigen-solution
    per step. Without a chord, or when its step does not lower the misfit, forward differences in
    the log-factors (one eigen-solution per region and step)."""
    part = fit.partition
    K = part.n_regions
    lo_f, hi_f = _factor_range(part.labels, K, lo, hi)
    F = None
    secant = chord is not None and K > 0 and bool(np.all(chord[1][part.labels > 0] >= 0))
    if secant:
        Jx, pJ = chord
        x = part.x
        F = np.column_stack([(Jx[:, pJ[e]] * (1.0 + x[e])[None, :]).sum(axis=1)
                             for e in (part.members(k) for k in range(1, K + 1))])
    steps = 0
    while steps < max_steps:
        if rule.explained(fit.point.cost) or not budget.allows(eigensolutions=1 if secant else K + 1):
            return fit, F
        b = np.log1p(fit.partition.factors)
        if not secant:
            F = np.empty((fit.point.r.size, K))
            for k in range(K):
                bk = b.copy()
                bk[k] += h
                pk = prob.at(Partition(labels=part.labels, factors=np.expm1(bk)).x, near=fit.point)
                F[:, k] = (pk.r - fit.point.r) / h
            counters["eigensolutions"] = counters.get("eigensolutions", 0) + K
        b1 = bounded_factors(F, fit.point.r, b, np.log1p(np.maximum(lo_f, -0.98)), np.log1p(hi_f))
        new = Partition(labels=part.labels, factors=np.expm1(b1))
        pt = prob.at(new.x, near=fit.point)
        counters["eigensolutions"] = counters.get("eigensolutions", 0) + 1
        if not pt.cost < fit.point.cost:
            if secant:                      # the chord's columns failed: difference columns instead
                secant = False
                continue
            return fit, F
        steps += 1
        small = pt.cost > 0.9 * fit.point.cost              # the labels, not the factors, limit the fit
        if secant:
            db = b1 - b
            F = F + np.outer(pt.r - fit.point.r - F @ db, db) / max(float(db @ db), 1e-300)
        fit = Fit(point=pt, partition=new)
        if small:
            return fit, F
    return fit, F
