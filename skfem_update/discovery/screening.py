"""Screening every candidate from one linearization of the current model.

One eigen-solution of the current model (a :class:`~.reanalysis.BasePoint`) and its eigenvalue
and sensor-shape derivatives along every candidate direction give each candidate's linearized
residual ``r0 + t J``; its best bounded strength ``t*`` and predicted misfit ``|r0 + t* J|^2``
rank the library without any re-solve. Candidates that act on one element or node each
(:class:`~.library.LocalSet`) are screened in one vectorized pass over small dense directions;
regional patches (compact balls of elements, :mod:`.regions`) are screened from the element
columns (a patch's J is the sum of its elements' J). Only the best few are then fitted.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Sequence

import numpy as np
from numpy.typing import ArrayLike

from ..correlation import DEGENERATE_RTOL, clusters
from ..linalg.sensitivity import ModalLinearization
from .geometry import full_matrix
from .reanalysis import SeriesLinearization

if TYPE_CHECKING:
    from ..model.parametric import ParametricModel
    from ..objective import WhitenedModalMisfit
    from .library import Candidate, LocalSet
    from .reanalysis import BasePoint

__all__ = ["linearization_at", "jacobians", "local_jacobian", "predict", "screen", "patch_penalty"]

#: rows kept (as candidates) from each local set after the screening
KEEP_PER_SET = 24


def linearization_at(point: BasePoint, ev: dict) -> ModalLinearization:
    """Eigenvalue and sensor-shape derivatives of the paired modes at a base point: exact (Nelson)
    on dense models, from the base point's one factorization on large ones (:mod:`.reanalysis`)."""
    pair = ev["pair"]
    modes = pair[pair >= 0]
    if point.dense:
        return ModalLinearization(point.K, point.M, point.lam, point.V, ev["rows"], modes)
    return SeriesLinearization(point, ev["rows"], modes)


def _to_residual(misfit, ev, dl, ds):
    """Residual derivatives (n_res, nd) from derivatives of the paired modes (r_ok, nd), (ns, r_ok, nd)."""
    ok = np.flatnonzero(ev["pair"] >= 0)
    nd = dl.shape[1]
    dlam = np.zeros((misfit.r, nd))
    dlam[ok] = dl
    dv = np.zeros((misfit.ns, misfit.r, nd))
    dv[:, ok] = ds
    return dlam, dv


def local_jacobian(lin: ModalLinearization, misfit: WhitenedModalMisfit, ev: dict, D: np.ndarray, LK: np.ndarray | None,
                   LM: np.ndarray | None, released: np.ndarray | None = None, weights: np.ndarray | None = None,
                   chunk: int = 4096) -> np.ndarray:
    """Residual derivatives J (n_res, nc) of local directions: candidate c changes K by
    ``LK[c]`` and M by ``LM[c]`` on the free DOF ``D[c]`` (-1: none). ``released`` (nc,): the full
    DOF each candidate releases (a sensor there moves by ``-t b^T phi / w``), with ``weights``."""
    nc = D.shape[0]
    J = np.zeros((misfit.r * (1 + misfit.ns), nc))
    if nc == 0 or ev["pair"].max() < 0:
        return J
    for s in range(0, nc, chunk):
        sl = slice(s, min(nc, s + chunk))
        dl, ds = _local_derivatives(lin, D[sl], None if LK is None else LK[sl], None if LM is None else LM[sl])
        dlam, dv = _to_residual(misfit, ev, dl, ds)
        if released is not None:
            _released_sensors(lin.base_model, misfit, ev, dv, released[sl],
                              np.ones(sl.stop - sl.start) if weights is None else weights[sl])
        J[:, sl] = misfit.linearized(ev, dlam, dv)
    return J


def _local_derivatives(lin, D, LK, LM):
    """(dlam (r, nc), dphi (n_rows, r, nc)) of the linearization's modes along local directions."""
    n = lin.Phi.shape[0]
    Dp = np.where(D >= 0, D, n)
    Phi = np.vstack([lin.Phi, np.zeros((1, lin.Phi.shape[1]))])
    P = Phi[:, lin.modes]
    lm = lin.lam[lin.modes]
    Pl = P[Dp]                                              # (nc, d, r)
    PK = np.einsum("cab,cbr->car", LK, Pl) if LK is not None else 0.0
    PM = np.einsum("cab,cbr->car", LM, Pl) if LM is not None else None
    F = PK - lm[None, None, :] * PM if PM is not None else PK + 0.0 * Pl
    dlam = np.einsum("car,car->rc", Pl, F)
    nr = lin.rows.size
    dphi = np.zeros((nr, lin.modes.size, D.shape[0]))
    valid = lin.rows >= 0
    Prow = np.zeros((nr, lin.Phi.shape[1]))
    Prow[valid] = lin.Phi[lin.rows[valid]]
    cl = {int(i): c for c in clusters(lin.lam, DEGENERATE_RTOL) for i in c}
    for a, i in enumerate(lin.modes):
        W = np.vstack([lin.adjoint(a), np.zeros((1, nr))])
        dphi[:, a, :] = -np.einsum("cas,ca->sc", W[Dp], F[:, :, a])
        if PM is not None:
            C = cl[int(i)]
            mj = np.einsum("caj,ca->jc", Phi[:, C][Dp], PM[:, :, a])
            dphi[:, a, :] -= 0.5 * (Prow[:, C] @ mj)
    return dlam, dphi


def _released_sensors(model, misfit, ev, dv, released, weights):
    """Sensors on DOF the model fixes: a released DOF j moves by ``u_j = -t b_j^T phi / w`` (first order
    in the compliance, ``b_j`` its coupling row of ``K - lam M``)."""
    fixed_rows = np.flatnonzero(ev["rows"] < 0)
    if fixed_rows.size == 0:
        return
    where = {model.full_dof(*misfit.data.dofs[jr]): jr for jr in fixed_rows}
    hit = [(c, where[int(j)]) for c, j in enumerate(released) if int(j) in where]
    if not hit:
        return
    Kf, Mf = full_matrix(model, "K"), full_matrix(model, "M")
    ok = np.flatnonzero(ev["pair"] >= 0)
    Phi = ev["V"][:, ev["pair"][ok]]
    lam = (2 * np.pi * ev["f"][ev["pair"][ok]]) ** 2
    for c, jr in hit:
        j = int(released[c])
        b = (Kf[j][:, model.free] @ Phi).ravel() - lam * (Mf[j][:, model.free] @ Phi).ravel()
        dv[jr, ok, c] = -b / weights[c]


def jacobians(model: ParametricModel, misfit: WhitenedModalMisfit, ev: dict, cands: Sequence[Candidate],
              lin: ModalLinearization | None = None) -> np.ndarray:
    """Linearized residual derivative J (n_res, n_cand) of :class:`~.library.Candidate` s at ``model``
    (``ev``: the misfit evaluated at ``model`` with full shapes; ``lin``: its linearization, made
    from ``ev`` on a dense solve when not given)."""
    nd = len(cands)
    J = np.zeros((misfit.r * (1 + misfit.ns), nd))
    if nd == 0 or ev["pair"].max() < 0:
        return J
    if lin is None:
        lin = linearization_at(_point_of(model, ev), ev)
    lin.base_model = model
    # small local directions are stacked (one vectorized pass); large ones (boundary sets) go sparse
    loc = [i for i, c in enumerate(cands) if c.local is not None and len(c.local[0]) <= 64]
    in_loc = set(loc)
    sps = [i for i in range(len(cands)) if i not in in_loc]
    if loc:
        d = max(len(cands[i].local[0]) for i in loc)
        D = np.full((len(loc), d), -1, dtype=np.int64)
        LK, LM = np.zeros((len(loc), d, d)), np.zeros((len(loc), d, d))
        for a, i in enumerate(loc):
            Dc, Kc, Mc = cands[i].local
            m = len(Dc)
            D[a, :m] = Dc
            if Kc is not None:
                LK[a, :m, :m] = Kc
            if Mc is not None:
                LM[a, :m, :m] = Mc
        J[:, loc] = local_jacobian(lin, misfit, ev, D, LK, LM)
    if sps:
        dK = [cands[i].directions()[0] for i in sps]
        dM = [cands[i].directions()[1] for i in sps]
        dl = lin.eigenvalue_derivatives(dK, dM)
        ds = lin.shape_derivatives(dK, dM)
        dlam, dv = _to_residual(misfit, ev, dl, ds)
        J[:, sps] = misfit.linearized(ev, dlam, dv)
    _release_columns(model, misfit, ev, cands, J, lin)
    return J


def _release_columns(model, misfit, ev, cands, J, lin):
    """Sensors on fixed DOF that a candidate releases: their first-order motion added to J."""
    fixed_rows = np.flatnonzero(ev["rows"] < 0)
    if fixed_rows.size == 0:
        return
    where = {model.full_dof(*misfit.data.dofs[jr]): jr for jr in fixed_rows}
    Kf, Mf = full_matrix(model, "K"), full_matrix(model, "M")
    ok = np.flatnonzero(ev["pair"] >= 0)
    Phi = ev["V"][:, ev["pair"][ok]]
    lam = (2 * np.pi * ev["f"][ev["pair"][ok]]) ** 2
    for ci, c in enumerate(cands):
        rel = [j for j, _ in c.released]
        if not any(j in where for j in rel):
            continue
        B = (Kf[rel][:, model.free] @ Phi) - (Mf[rel][:, model.free] @ Phi) * lam[None, :]
        S = np.diag([w for _, w in c.released]) if c.spring is None else c.spring.toarray()
        U = -np.linalg.solve(S, B)                            # (d_r, r_ok): motion per unit t
        dv = np.zeros((misfit.ns, misfit.r, 1))
        for a, j in enumerate(rel):
            if j in where:
                dv[where[j], ok, 0] = U[a]
        J[:, ci] += misfit.linearized(ev, np.zeros((misfit.r, 1)), dv)[:, 0]


def _point_of(model, ev):
    """A dense stand-in base point from an evaluation with full shapes (tests and small models)."""
    from .reanalysis import BasePoint
    p = BasePoint.__new__(BasePoint)
    p.model, p.K, p.M = model, model.K().tocsc(), model.M().tocsc()
    p.n, p.dense, p.F = p.K.shape[0], True, None
    p.f, p.V = ev["f"], ev["V"]
    p.lam = (2 * np.pi * p.f) ** 2
    p.k = p.f.size
    return p


def predict(r0: np.ndarray, J: np.ndarray, tlo: ArrayLike, thi: ArrayLike,
            fixed_t: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Best bounded t and the linearized chi2 for each column of J."""
    JJ = np.einsum("ij,ij->j", J, J)
    Jr = J.T @ r0
    t = np.where(JJ > 0, -Jr / np.where(JJ > 0, JJ, 1.0), 0.0)
    t = np.clip(t, tlo, thi)
    if fixed_t is not None:
        t = np.where(np.isnan(fixed_t), t, fixed_t)
    chi = float(r0 @ r0) + 2 * t * Jr + t ** 2 * JJ
    return t, chi


def patch_penalty(size: int, ln: float, compact: bool = False, shaped: bool = False) -> float:
    """BIC penalty of a patch of ``size`` elements. A compact patch (a ball of elements, one per
    centre and size) pays two parameters: its strength and its size (like a point candidate's
    location, its centre is not counted). A patch whose shape was chosen from the data element by
    element pays one strength plus one parameter per doubling of its size: at 1 % noise such
    shapes otherwise fit the noise (a greedy patch at a lower chi2 than the true patch's). ``shaped``:
    a ball flattened along an axis (one more parameter, the choice of shape)."""
    if compact:                                  # (a flattened ball also pays for its shape)
        return (3.0 if shaped else 2.0) * ln
    return ln * (1.0 + math.log2(max(size, 1)))


def screen(point: BasePoint, misfit: WhitenedModalMisfit, cands: Sequence[Candidate], sets: Sequence[LocalSet],
           ev: dict, lin: ModalLinearization, others: np.ndarray | None = None,
           n_keep: int = KEEP_PER_SET) -> tuple[list[dict], dict, np.ndarray]:
    """Linearized ranking: list of dict(cand, t, s_lin, chi_lin, bic_lin), best first; the element
    columns ``{kind: (J_el, set)}`` of the element sets (for patches and the words); the residual
    (projected off ``others``).

    ``others`` (n_res, m): residual derivatives of the strengths of effects already in the model;
    each candidate is then ranked with those strengths free too (the residual and the candidate
    directions are projected off their span), so a further effect is screened jointly."""
    r0 = ev["res"]
    ln = math.log(misfit.n_obs)
    Q = None
    if others is not None and others.size:
        Q, _ = np.linalg.qr(np.asarray(others, float))
        r0 = r0 - Q @ (Q.T @ r0)
    out, J_el = [], {}
    if cands:
        J = _project(jacobians(point.model, misfit, ev, cands, lin), Q)
        tb = np.array([c.t_bounds() for c in cands]).reshape(-1, 2)
        fixed = np.array([-1.0 if c.n_params == 0 else np.nan for c in cands])
        t, chi = predict(r0, J, tb[:, 0], tb[:, 1], fixed)
        out += [_row(c, t[i], chi[i], ln) for i, c in enumerate(cands)]
    for s in sets:
        J = _project(local_jacobian(lin, misfit, ev, s.D, s.LK, s.LM, s.released), Q)
        fixed = None if s.fixed_t is None else np.full(s.size, s.fixed_t)
        t, chi = predict(r0, J, s.tlo, s.thi, fixed)
        if s.elements is not None:
            J_el[s.kind] = (J, s)
        for i in np.argsort(chi, kind="stable")[:n_keep]:
            out.append(_row(s.make(int(i)), t[i], chi[i], ln))
    for r in out:
        r["cand"].point = point
    out.sort(key=lambda d: d["bic_lin"])
    return out, J_el, r0


def _project(J, Q):
    return J if Q is None else J - Q @ (Q.T @ J)


def _row(c, t, chi, ln):
    return dict(cand=c, t=float(t), s_lin=c.s_of_t(float(t)), chi_lin=float(chi), bic_lin=float(chi) + c.n_params * ln)
