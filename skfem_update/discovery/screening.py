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

from .library import Candidate, element_adjacency, regional_candidate
from .linearize import linearization
from ..objective import WhitenedModalMisfit

__all__ = ["jacobians", "predict", "grow_patches", "compact_patches", "screen", "patch_penalty", "is_compact",
           "refine_patch"]


def jacobians(model, misfit: WhitenedModalMisfit, ev: dict, cands: list) -> np.ndarray:
    """Linearized residual derivative J (n_res, n_cand) of every candidate at ``model``."""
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


def screen(model, misfit: WhitenedModalMisfit, cands: list, kinds, ev=None, regional=True, suffix="", n_seeds=4, others=None,
           seed_elements=()):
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
            if kind in kinds:
                out += _patches(model, cands, J, r0, out, kind, base, n_seeds, seed_elements, suffix, ln)
    out.sort(key=lambda d: d["bic_lin"])
    return out, ev


def _patches(model, cands, J, r0, rows, kind, base, n_seeds, seed_elements, suffix, ln):
    """Linearized patch candidates of ``kind`` from the element candidates of kind ``base``.

    Seeds: the best single elements by the bounded and by the unbounded linear misfit decrease
    (the latter is the correlation of the element's direction with the residual: it points at
    the region even when one element alone cannot reach the change) and the elements at the
    largest modal force residuals. From each seed two families: patches grown greedily on the
    adjacency graph, and compact ones (the elements nearest to the seed). Sizes 2 .. ne / 4 on a
    half-octave ladder."""
    idx = [i for i, c in enumerate(cands) if c.kind == base and len(c.location) == 1 and c.elements]
    if len(idx) < 3:
        return []
    ne = model.groups[0].nelements
    J_el = np.zeros((J.shape[0], ne))
    for i in idx:
        J_el[:, cands[i].elements[0]] = J[:, i]
    lo, hi = cands[idx[0]].t_bounds()
    by_el = {cands[i].elements[0]: cands[i] for i in idx}
    single = np.array([rows[i]["chi_lin"] for i in idx])
    Ji = J[:, idx]
    JJ = np.einsum("ij,ij->j", Ji, Ji)
    corr = -np.where(JJ > 0, (Ji.T @ r0) ** 2 / np.where(JJ > 0, JJ, 1.0), 0.0)
    seeds = []
    for order in (np.argsort(single), np.argsort(corr)):
        seeds += [cands[idx[k]].elements[0] for k in order[:n_seeds] if cands[idx[k]].elements[0] not in seeds]
    seeds += [int(e) for e in seed_elements if int(e) in by_el and int(e) not in seeds]
    max_size = max(2, min(ne // 4, 128))
    sizes = sorted({int(round(2 ** (k / 2))) for k in range(2, 2 * int(math.log2(max_size)) + 1)} | {2})
    sizes = [q for q in sizes if 2 <= q <= max_size]
    found = {(k[0], k[1], False): v for k, v in grow_patches(model, J_el, r0, lo, hi, seeds, max_size,
                                                             set(sizes)).items()}
    found.update({(k[0], k[1], True): v for k, v in compact_patches(model, J_el, r0, lo, hi, seeds, sizes).items()})
    out = []
    for key, (els, tt, cc) in found.items():
        if any(e not in by_el for e in els):
            continue
        c = regional_candidate(model, kind, els, suffix)
        src = [by_el[e] for e in els]
        if all(x.dK is not None or x.dM is not None for x in src):
            c.dK = None if src[0].dK is None else sum((x.dK for x in src[1:]), src[0].dK)
            c.dM = None if src[0].dM is None else sum((x.dM for x in src[1:]), src[0].dM)
            c.base, c.exact = model, all(x.exact for x in src)
        c.meta["compact"] = bool(key[2] or is_compact(model, els))
        pen = patch_penalty(len(els), ln, c.meta["compact"])
        out.append(dict(cand=c, t=tt, s_lin=c.s_of_t(tt), chi_lin=cc, bic_lin=cc + pen, seed=key[0]))
    return out


def compact_patches(model, J_el, r0, tlo, thi, seeds, sizes):
    """The ``size`` elements nearest (by centroid) to each seed, for every size: {(seed, size): (elements,
    t, chi)} with the linearized best change and misfit."""
    P, C = np.asarray(model.points, float), np.asarray(model.cells)
    cen = P[C].mean(axis=1)
    out = {}
    for s in seeds:
        order = np.argsort(np.linalg.norm(cen - cen[s], axis=1), kind="stable")
        csum = np.cumsum(J_el[:, order[:max(sizes)]], axis=1)
        t, chi = predict(r0, csum[:, [q - 1 for q in sizes]], tlo, thi)
        for k, q in enumerate(sizes):
            out[(int(s), q)] = (sorted(int(e) for e in order[:q]), float(t[k]), float(chi[k]))
    return out


def patch_penalty(size, ln, compact=False):
    """BIC penalty of a patch of ``size`` elements. A compact patch (the elements nearest to one
    element, :func:`is_compact`) pays two parameters: its strength and its size (one shape per seed
    and size, like a point candidate's location). A patch whose shape was chosen from the data
    element by element (greedy growth, local toggles) pays one strength plus one parameter per
    doubling of its size: at 1 % noise such shapes otherwise fit the noise (measured on the
    generator's plate: a greedy 8-element patch at chi2 46 against the true patch's 51)."""
    if compact:
        return 2.0 * ln
    return ln * (1.0 + math.log2(max(size, 1)))


def is_compact(model, elements) -> bool:
    """True when ``elements`` are exactly the ``len(elements)`` elements nearest (by centroid, stable
    order) to one of them: the patches of :func:`compact_patches`."""
    els = np.asarray(sorted(int(e) for e in elements))
    if els.size < 2 or model.points is None or model.cells is None:
        return False
    key = ("compact", tuple(els.tolist()))
    if key in model._cache:
        return model._cache[key]
    cen = model._cache.get("centroids")
    if cen is None:
        cen = np.asarray(model.points, float)[np.asarray(model.cells)].mean(axis=1)
        model._cache["centroids"] = cen
    ok = False
    for s in els:
        near = np.argsort(np.linalg.norm(cen - cen[s], axis=1), kind="stable")[:els.size]
        if np.array_equal(np.sort(near), els):
            ok = True
            break
    model._cache[key] = ok
    return ok


def refine_patch(base, misfit, cand, fit, kinds, fit1d, rounds=5, max_toggles=None):
    """Linearized local search on a fitted patch: at the model with the patch at its fitted
    change, every boundary element is tried in (added at the patch's change) or out (back to its
    analytical value) with the patch's change refitted in the same linearization; the best toggles
    are applied and the change refitted nonlinearly; repeated while the BIC drops. The refined
    patch pays its origin's penalty plus half a parameter per toggle (``meta["penalty"]``): its
    size is not penalized, its departures from the screened shape are.

    Returns (candidate, fit) of the best patch found (the input when nothing is better)."""
    from .library import element_adjacency, library
    base_kind = "stiffness_change" if cand.kind == "regional_stiffness_change" else "mass_change"
    adj = element_adjacency(base)
    ln = math.log(misfit.n_obs)
    el_base = {c.elements[0]: c for c in library(base, [base_kind]) if c.elements}
    best_c, best_f = cand, fit
    pen0 = cand.meta.get("penalty", patch_penalty(len(cand.elements), ln, is_compact(base, cand.elements)))
    best_bic = fit["chi2"] + pen0
    n_tog = 0
    for _ in range(rounds):
        P = set(best_c.elements)
        t = float(best_f["value"])
        if abs(t) < 1e-6 or 1.0 + t <= 0:
            break
        patch, n_used = _toggles(misfit, best_c, t, P, adj, el_base, ln, max_toggles)
        if patch == P:
            break
        c2 = _patch_candidate(base, cand.kind, patch, el_base)
        f2 = fit1d(c2, misfit, c2.var(t))
        n2 = n_tog + n_used
        bic = f2["chi2"] + pen0 + 0.5 * ln * n2
        c2.meta["penalty"] = pen0 + 0.5 * ln * n2
        if not bic < best_bic - 1e-9:
            break
        best_c, best_f, best_bic, n_tog = c2, f2, bic, n2
    return best_c, best_f


def _patch_candidate(base, kind, patch, el_base):
    """A regional candidate on ``patch`` with the sum of its elements' directions."""
    from .library import regional_candidate
    c2 = regional_candidate(base, kind, sorted(patch))
    srcs = [el_base[e] for e in sorted(patch)]
    c2.dK = None if srcs[0].dK is None else sum((x.dK for x in srcs[1:]), srcs[0].dK)
    c2.dM = None if srcs[0].dM is None else sum((x.dM for x in srcs[1:]), srcs[0].dM)
    c2.exact = all(x.exact for x in srcs)
    return c2


def _toggles(misfit, cand, t, P, adj, el_base, ln, max_toggles):
    """One round of linearized toggles of the boundary elements of patch ``P`` (at change ``t``):
    returns (new patch, number of toggles); a toggle must lower the projected linear chi2 by half a
    parameter (0.5 ln n)."""
    front = sorted({a for e in P for a in adj[e]} - P)
    inner = sorted(e for e in P if any(a not in P for a in adj[e]))
    cur = cand.build(t)
    ev = misfit.evaluate(cur)
    els = front + inner
    fset = set(front)
    # directions at the current model: in = t dK_e (analytical element), out = -t dK_e
    probe = [_scaled(el_base[e], t if e in fset else -t, cur) for e in els]
    J = jacobians(cur, misfit, ev, probe + [_scaled(cand, 1.0, cur)])
    Jp = J[:, -1]
    r = ev["res"].copy()
    patch, used = set(P), set()
    for _k in range(max_toggles or max(2, len(P) // 4)):
        best = None
        cur_chi = _proj_chi(r, Jp)
        for j, e in enumerate(els):
            if e in used or (e in fset and not any(a in patch for a in adj[e])):
                continue
            if len(patch) + (1 if e in fset else -1) < 2:
                continue
            gain = cur_chi - _proj_chi(r + J[:, j], Jp) - 0.5 * ln          # half a parameter per toggle
            if gain > 0 and (best is None or gain > best[0]):
                best = (gain, j, e)
        if best is None:
            break
        _, j, e = best
        r = r + J[:, j]
        used.add(e)
        patch = patch | {e} if e in fset else patch - {e}
    return patch, len(used)


def _proj_chi(r, Jp):
    d = float(Jp @ Jp)
    if d <= 0:
        return float(r @ r)
    rr = r - Jp * (float(Jp @ r) / d)
    return float(rr @ rr)


def _scaled(c, s, model):
    """A direction-only candidate: ``s`` times ``c``'s direction, on ``model``'s DOF."""
    return Candidate(c.kind, c.location, c.build, dK=None if c.dK is None else s * c.dK,
                     dM=None if c.dM is None else s * c.dM)
