"""Screening every candidate from one linearization of the current model.

One eigen-solution of the current model and its eigenvalue and sensor-shape derivatives along
every candidate direction give each candidate's linearized residual ``r0 + t J``; its best
bounded strength ``t*`` and predicted misfit ``|r0 + t* J|^2`` rank the library without any
re-solve. Regional patches are grown on the element adjacency graph in the same linear space
(a patch's J is the sum of its elements' J). Only the best few are then fitted nonlinearly.
"""
from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

from .library import Candidate, element_adjacency, regional_candidate
from .linearize import linearization
from .misfit import Misfit


def jacobians(model, misfit: Misfit, ev: dict, cands: list) -> np.ndarray:
    """Linearized residual derivative J (n_res, n_cand) of every candidate at ``model``."""
    n = model.ndofs
    pair = ev["pair"]
    ok = np.flatnonzero(pair >= 0)
    nd = len(cands)
    if ok.size == 0 or nd == 0:
        return np.zeros((misfit.r * (1 + misfit.ns), nd))
    V = ev["V"]
    lam_all = (2 * np.pi * ev["f"]) ** 2
    lam = lam_all[pair[ok]]
    Phi = V[:, pair[ok]]
    rows = ev["rows"]
    frows = np.flatnonzero(rows >= 0)
    dK = [c.dK for c in cands]
    dM = [c.dM for c in cands]
    lin = linearization(model.K(), model.M(), lam_all, V, rows[frows], pair[ok])
    dl = lin.eigenvalue_derivatives(dK, dM)
    ds = lin.shape_derivatives(dK, dM) if frows.size else np.zeros((0, ok.size, nd))
    dlam = np.zeros((misfit.r, nd))
    dlam[ok] = dl
    dv = np.zeros((misfit.ns, misfit.r, nd))
    dv[np.ix_(frows, ok)] = ds
    # sensors on fixed DOF: a released DOF moves by u_j = -t r_j / w_j (first order in the compliance)
    fixed_rows = np.flatnonzero(rows < 0)
    if fixed_rows.size:
        from .library import full_matrix
        Kf, Mf = full_matrix(model, "K"), full_matrix(model, "M")
        free = model.free
        fj = {}
        for jr in fixed_rows:
            d = misfit.data.dofs[jr]
            fj[model.full_dof(*d)] = jr
        for ci, c in enumerate(cands):
            for j, w in c.released:
                if j in fj:
                    b = (Kf[j][:, free] @ Phi).ravel() - lam * (Mf[j][:, free] @ Phi).ravel()
                    dv[fj[j], ok, ci] = -b / w
    return misfit.jacobian(ev, dlam, dv)


def predict(r0, J, tlo, thi, fixed_t=None):
    """Best bounded t and the linearized chi2 for each column of J."""
    JJ = np.einsum("ij,ij->j", J, J)
    Jr = J.T @ r0
    t = np.where(JJ > 0, -Jr / np.where(JJ > 0, JJ, 1.0), 0.0)
    t = np.clip(t, tlo, thi)
    if fixed_t is not None:
        t = np.where(np.isnan(fixed_t), t, fixed_t)
    chi = float(r0 @ r0) + 2 * t * Jr + t ** 2 * JJ
    return t, chi


def grow_patches(model, J_el, r0, tlo, thi, seeds, max_size, sizes):
    """Connected patches grown from each seed by adding the neighbour that lowers the linearized
    chi2 most (patch J = sum of element J). Returns {(seed, size): (elements, t, chi)}."""
    adj = element_adjacency(model)
    out = {}
    for s in seeds:
        patch = [int(s)]
        Jp = J_el[:, s].copy()
        front = set(adj[s])
        while len(patch) < max_size and front:
            fr = np.array(sorted(front))
            Jc = Jp[:, None] + J_el[:, fr]
            _, chi = predict(r0, Jc, tlo, thi)
            k = int(np.argmin(chi))
            e = int(fr[k])
            patch.append(e)
            Jp = Jc[:, k]
            front.discard(e)
            front.update(a for a in adj[e] if a not in patch)
            if len(patch) in sizes:
                t, chi1 = predict(r0, Jp[:, None], tlo, thi)
                out[(int(s), len(patch))] = (sorted(patch), float(t[0]), float(chi1[0]))
    return out


def screen(model, misfit: Misfit, cands: list, kinds, ev=None, regional=True, suffix="", n_seeds=4, others=None):
    """Linearized ranking: list of dict(cand, t, s_lin, chi_lin, bic_lin), best first.

    ``others`` (n_res, m): residual derivatives of the strengths of effects already in the model;
    each candidate is then ranked with those strengths free too (the residual and the candidate
    directions are projected off their span), so a second effect is screened jointly."""
    ev = misfit.evaluate(model) if ev is None else ev
    r0 = ev["res"]
    ln = math.log(misfit.n_obs)
    J = jacobians(model, misfit, ev, cands)
    if others is not None and others.size:
        Q, _ = np.linalg.qr(np.asarray(others, float))
        r0 = r0 - Q @ (Q.T @ r0)
        J = J - Q @ (Q.T @ J)
    tb = np.array([c.t_bounds() for c in cands]).reshape(-1, 2)
    fixed = np.array([-1.0 if c.n_params == 0 else np.nan for c in cands])
    t, chi = predict(r0, J, tb[:, 0], tb[:, 1], fixed)
    out = []
    for i, c in enumerate(cands):
        out.append(dict(cand=c, t=float(t[i]), s_lin=c.s_of_t(float(t[i])), chi_lin=float(chi[i]),
                        bic_lin=float(chi[i]) + c.n_params * ln))
    # regional patches (stiffness from the element stiffness directions, mass from the mass ones)
    if regional and model.cells is not None:
        for kind, base in (("regional_stiffness_change", "stiffness_change"), ("regional_mass_change", "mass_change")):
            if kind not in kinds:
                continue
            idx = [i for i, c in enumerate(cands) if c.kind == base and len(c.location) == 1 and c.elements]
            if len(idx) < 3:
                continue
            ne = model.groups[0].nelements
            J_el = np.zeros((J.shape[0], ne))
            for i in idx:
                J_el[:, cands[i].elements[0]] = J[:, i]
            lo, hi = cands[idx[0]].t_bounds()
            by_el = {cands[i].elements[0]: cands[i] for i in idx}
            single = np.array([out[i]["chi_lin"] for i in idx])
            seeds = [cands[idx[k]].elements[0] for k in np.argsort(single)[:n_seeds]]
            max_size = max(2, min(ne // 4, 128))
            sizes = sorted({int(round(2 ** (k / 2))) for k in range(2, 2 * int(math.log2(max_size)) + 1)} | {2})
            sizes = [s for s in sizes if 2 <= s <= max_size]
            for (seed, size), (els, tt, cc) in grow_patches(model, J_el, r0, lo, hi, seeds, max_size,
                                                            set(sizes)).items():
                c = regional_candidate(model, kind, els, suffix)
                src = [by_el[e] for e in els]
                if all(x.dK is not None or x.dM is not None for x in src):
                    c.dK = None if src[0].dK is None else sum((x.dK for x in src[1:]), src[0].dK)
                    c.dM = None if src[0].dM is None else sum((x.dM for x in src[1:]), src[0].dM)
                    c.base, c.exact = model, all(x.exact for x in src)
                out.append(dict(cand=c, t=tt, s_lin=c.s_of_t(tt), chi_lin=cc, bic_lin=cc + patch_penalty(size, ln),
                                seed=seed))
    out.sort(key=lambda d: d["bic_lin"])
    return out, ev


def patch_penalty(size, ln):
    """BIC penalty of a patch of ``size`` elements: one strength plus half a parameter per doubling
    of the patch (its shape is chosen from the data too)."""
    return ln * (1.0 + 0.5 * math.log2(max(size, 1)))
