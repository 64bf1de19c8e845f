"""One search for an effect at a base point: screen the library, fit the best few, refine the
leading patches, choose the winner -- or find that the data cannot tell the best candidates apart.

Identifiability: a candidate is named only when no candidate at another place (sites -- the nodes
each one acts on -- sharing less than half of the smaller one's nodes) comes within ``tie_margin``
of it in BIC and, where the held-out modes check was possible, in held-out chi2 (on the scale of
:func:`_evidence`). For a patch, the places compared are a likelihood-ratio confidence set: balls
elsewhere chosen from the screening and fitted (:func:`.regions.alternative_places`, a fixed number
at any model size), and a patch of the same kind elsewhere within ``tie_margin`` ties on the
misfit alone (the held-out check does not break a tie between places: it is noisier than the
misfit it is computed from), when it is centred outside the winner's patch: the data then do not
fix the effect's place to within the patch named. Ties of other kinds next to the winner (sites
within one element of the winner's) are a located effect whose exact place or kind the data leave
open: the winner is named and the group stated. Ties elsewhere: nothing is named.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Iterable, Sequence

import numpy as np

from .fitting import fit1d, heldout
from .library import candidate_sets
from .regions import refine_patch
from .screening import linearization_at, patch_penalty, screen

if TYPE_CHECKING:
    from ..model.parametric import ParametricModel
    from .context import Context
    from .library import Candidate
    from .reanalysis import BasePoint

__all__ = ["explain", "choose", "penalty", "row_of", "is_null", "sites"]


def penalty(cand: Candidate, ln: float) -> float:
    """The BIC price of a candidate (:mod:`skfem_update.optimize.selection`: k ln n on the whitened chi2,
    ``ln`` = ln n): its number of strengths, or a patch's price (:func:`.screening.patch_penalty`)."""
    if cand.kind.startswith("regional"):
        if "penalty" in cand.meta:                     # a refined patch (see regions.refine_patch)
            return float(cand.meta["penalty"])
        return patch_penalty(len(cand.elements), ln, cand.meta.get("compact", False), bool(cand.meta.get("shape")))
    return cand.n_params * ln


def is_null(cand: Candidate, s: float, value: float) -> bool:
    """True when the fitted strength leaves the model (nearly) as it was."""
    if cand.n_params == 0:
        return False
    span = cand.hi - cand.lo
    if abs(s - cand.s_null()) <= 1e-6 * span:
        return True
    return cand.log_ref is None and abs(value) < 5e-4


def row_of(cand: Candidate, fit: dict, chi0: float, ln: float, chi_lin: float = np.nan) -> dict:
    return dict(kind=cand.kind, location=tuple(cand.location), n_params=cand.n_params,
                strength=float(fit["value"]), chi2=float(fit["chi2"]), bic=float(fit["chi2"]) + penalty(cand, ln),
                explained=float(1.0 - fit["chi2"] / chi0), chi2_linear=float(chi_lin),
                null=bool(is_null(cand, fit["s"], fit["value"])), evaluations=int(fit["evaluations"]))


def explain(cx: Context, point: BasePoint, ev: dict, suffix: str = "", exclude: Iterable = (),
            others: np.ndarray | None = None) -> tuple[list[dict], list[tuple], int, np.ndarray]:
    """Screen the library at ``point`` from one linearization, fit the best ``n_fit`` (and the
    must-fit rows) on reduced families, refine the leading patches. Returns (rows, fits, n_screened,
    node scores) sorted by BIC; ``fits[i]`` = (candidate, fit dict)."""
    model, misfit = point.model, cx.misfit
    cands, sets = candidate_sets(model, cx.kinds, suffix)
    for c in cands:
        c.point = point
    lin = linearization_at(point, ev)
    lin.base_model = model
    ranked, J_el, r0 = screen(point, misfit, cands, sets, ev, lin, others)
    n_screened = len(cands) + sum(s.size for s in sets)
    seen, uniq = set(exclude), []
    for r in ranked:
        if r["cand"].key not in seen:
            seen.add(r["cand"].key)
            uniq.append(r)
    ln = math.log(misfit.n_obs)
    rows, fits = [], []
    for k, r in enumerate(_to_fit(model, uniq, cx.opt["n_fit"], cx.opt["max_regional"])):
        if rows and cx.out_of_time():               # max_seconds: the best fitted so far
            break
        _add_fit(rows, fits, r["cand"], misfit, cx.chi0, ln, r, k)
    balls: dict = {}
    if not cx.out_of_time():
        n_screened += _regional(cx, point, J_el, r0, rows, fits, ln, exclude, balls)
    rows, fits = by_bic(rows, fits)
    if ("stiffness_change" in J_el or "mass_change" in J_el) and not cx.out_of_time():
        _refine_leading_patches(cx, point, rows, fits, ln, J_el, balls)
        rows, fits = by_bic(rows, fits)
    from .correlate import node_residuals
    Jk = J_el.get("stiffness_change", J_el.get("mass_change", (None,)))[0]
    return rows, fits, n_screened, node_residuals(model, J_el=Jk, r0=ev["res"])


def _regional(cx, point, J_el, r0, rows, fits, ln, exclude, balls, n_keep=2):
    """Patches of each regional kind (:func:`.regions.search_patches`): the best ``n_keep`` balls,
    refitted on the full basis, join the rows; every fitted ball (one-layer fits, best first) is kept
    in ``balls[kind]`` (the starts of the refinement). Returns the number of balls fitted."""
    from .library import regional_candidate
    from .regions import search_patches
    n = 0
    for kind, base in (("regional_stiffness_change", "stiffness_change"), ("regional_mass_change", "mass_change")):
        if kind not in cx.kinds or base not in J_el or point.model.cells is None or cx.out_of_time():
            continue
        found = search_patches(point, cx.misfit, kind, J_el[base], r0, ln, fit1d,
                               cx.seed_elements if point is cx.point else (), stop=cx.out_of_time)
        n += len(found)
        found = [x for x in found if x[0].key not in exclude]
        balls[kind] = found
        keep = found[:n_keep] + _elsewhere(cx, found, n_keep)
        cands = []
        for c1, f1, chi_lin in keep:
            c = regional_candidate(point.model, kind, c1.elements, point=point)
            c.meta.update(compact=True, shape=c1.meta.get("shape", 0))
            cands.append((c, dict(s_lin=f1["s"], chi_lin=chi_lin)))
        point.prefetch([c.term() for c, _ in cands])     # (their full bases by block solves)
        for c, lin in cands:
            _add_fit(rows, fits, c, cx.misfit, cx.chi0, ln, lin, len(rows))
    return n


def _elsewhere(cx, found, n_keep, n_alt=8, slack=3.0):
    """Fitted balls centred outside the best ``n_keep`` and outside each other that come within
    ``tie_margin + slack`` of the best on the scale of :func:`_evidence` (on the one-layer fit, whose
    chi2 is within about 1 of the full basis's): the places that might tie with the leader
    (:func:`choose`), refitted like the leaders."""
    if len(found) <= n_keep:
        return []
    model = found[0][0].base or cx.model

    def ev(x):
        return _evidence(cx, dict(chi2=x[1]["chi2"], bic=x[1]["chi2"], heldout=None))[0]
    best, kept, out = ev(found[0]), list(found[:n_keep]), []
    for x in found[n_keep:]:
        if len(out) >= n_alt:
            break
        if ev(x) - best > cx.opt["tie_margin"] + slack or not all(_centred_outside(model, k[0], x[0]) for k in kept):
            continue
        out.append(x)
        kept.append(x)
    return out


def _add_fit(rows, fits, cand, misfit, chi0, ln, lin, rank):
    f = fit1d(cand, misfit, lin["s_lin"])
    if np.isfinite(f["chi2"]):
        rows.append(dict(row_of(cand, f, chi0, ln, lin["chi_lin"]), linear_rank=rank))
        fits.append((cand, f))


def rank_key(row):
    """Sort key of a candidate row: null last, then BIC to 10 significant digits, then the key (so that
    round-off differences between runs do not reorder candidates the data cannot tell apart)."""
    b = float(row["bic"])
    b = float(f"{b:.10g}") if np.isfinite(b) else b
    return (bool(row["null"]), b, row["kind"], str(row["location"]))


def by_bic(rows, fits):
    order = sorted(range(len(rows)), key=lambda i: rank_key(rows[i]))
    return [rows[i] for i in order], [fits[i] for i in order]


def _must_fit(ranked, n_fit, max_regional):
    """Screened rows fitted besides the best ``n_fit``: the best of every kind (the linearization ranks
    kinds unevenly: a support release is linear in the compliance only near the clamp), every
    released boundary set, the best two point releases (16 on models up to 500 DOF, where a fit is
    cheap) and every joint release on those models (16 on larger ones: a strong release is far
    outside the compliance linearization, which then ranks it low), the best 16 added masses on
    those models (2 on larger ones). Patches are searched
    separately (:func:`_regional`)."""
    head = ranked[:n_fit]
    best_of_kind = {}
    for r in ranked:
        best_of_kind.setdefault(r["cand"].kind, r)
    extra = [r for r in best_of_kind.values() if r not in head]

    def more(test, k=None):
        rs = [r for r in ranked if test(r["cand"]) and r not in extra and r not in head]
        extra.extend(rs if k is None else rs[:k])
    more(lambda c: c.kind == "elastic_support" and c.compliance)
    small = ranked[0]["cand"].base is None or ranked[0]["cand"].base.ndofs <= 500
    more(lambda c: c.kind == "support_spring", 16 if small else 2)     # (small models: dense solves, cheap)
    more(lambda c: c.kind == "joint_flexibility", None if small else 16)   # (releases far from linear)
    # a large point mass is far from linear too, and its mirror site (the other end of a symmetric
    # floor) may fit as well: fitted, the places check of ``choose`` can see that tie
    more(lambda c: c.kind == "added_mass", 16 if small else 2)
    return extra


def _to_fit(model, ranked, n_fit, max_regional):
    """The screened rows to fit nonlinearly, in order: the best ``n_fit`` and :func:`_must_fit`; at
    most ``max_regional`` patches per kind; a missing member that makes a mechanism is skipped; an
    element whose stiffness change is chosen is also tried removed (a removal is far outside the
    linearization)."""
    if not ranked:
        return []
    missing = {r["cand"].location: r for r in ranked if r["cand"].kind == "missing_member"}
    extra = _must_fit(ranked, n_fit, max_regional)
    n_total = n_fit + len(extra)
    chosen, nreg, picked, nz0 = [], {}, set(), []

    def mechanism(c):
        try:
            if not nz0:
                nz0.append(_n_zero(model))
            return _n_zero(c.build(0.0)) > nz0[0]      # a mechanism: not a plausible missing member
        except (ValueError, RuntimeError, np.linalg.LinAlgError):
            return True
    for r in ranked[:n_fit] + extra + ranked[n_fit:]:
        c = r["cand"]
        if c.key in picked:
            continue
        if c.kind.startswith("regional"):
            if nreg.get(c.kind, 0) >= max_regional:
                continue
            nreg[c.kind] = nreg.get(c.kind, 0) + 1
        if c.kind == "missing_member" and mechanism(c):
            continue
        chosen.append(r)
        picked.add(c.key)
        m = missing.get(c.location) if c.kind == "stiffness_change" else None
        if m is not None and m["cand"].key not in picked and not mechanism(m["cand"]):
            chosen.append(m)
            picked.add(m["cand"].key)
        if len(chosen) >= n_total:
            break
    return chosen


def _n_zero(model, k=8):
    f, _ = model.modes(min(k, model.ndofs))
    return int(np.sum(f < 1e-6 * max(1.0, float(f.max()))))


def _refine_leading_patches(cx, point, rows, fits, ln, J_el, balls, n_lead=8):
    """Finish the patches of each regional kind found among the leading four candidates: refine the
    best few distinct patches of that kind (:func:`_patch_starts`) one pass each by moving their
    boundaries (:func:`.regions.refine_patch`, on the scale of :func:`_evidence`), then keep refining
    the best of them, the reach recentred on the patch at every pass, until the fit is finished
    (:func:`_finished`), a pass changes nothing, or the pass cap is reached. The refined patches are
    appended as rows; the finished one carries ``finish`` (how the refinement ended, in words).
    On a continuum (a mesh, sparse solves) only the probes run: the element-level finish on the
    built model takes the patch from there (:func:`.finish.finish_region`)."""
    big = point.n > 20000
    n_starts0, max_passes0, probe = (2, 1, 3) if big else (4, 2, 3)
    if not point.dense and point.model.cells is not None:
        # a continuum: the named region is finished element by element on the built model
        # (core._finish_region), which needs the truth's boundary within a few rings of the patch, not
        # the patch at the truth; the probes bring it there, the further passes of reduced fits are cut
        max_passes0 = 0

    def score(chi, pen):
        return _evidence(cx, dict(chi2=chi, bic=chi + pen, heldout=chi))[0]
    lead_kinds = dict.fromkeys(fits[i][0].kind for i in range(min(4, len(rows)))
                               if fits[i][0].kind.startswith("regional") and not rows[i]["null"])
    ok = [i for i in range(len(rows)) if not rows[i]["null"]]
    best = min((_evidence(cx, dict(rows[i], heldout=None))[0] for i in ok), default=np.inf)
    for kind in lead_kinds:
        base = "stiffness_change" if kind == "regional_stiffness_change" else "mass_change"
        if base not in J_el:
            continue
        # a kind that leads (within tie_bic of the best candidate) is finished from several starts;
        # one further behind gets one pass of its best patch
        lead = min(_evidence(cx, dict(rows[i], heldout=None))[0] for i in ok
                   if rows[i]["kind"] == kind) <= best + cx.opt["tie_bic"]
        n_starts, max_passes = (n_starts0, max_passes0) if lead else (1, 0)
        pool = [(fits[i][0], fits[i][1]) for i in range(len(rows)) if rows[i]["kind"] == kind
                and not rows[i]["null"]][:2] + [(c, f) for c, f, _ in balls.get(kind, ())]
        refined, starts = [], _patch_starts(pool, n_lead, n_starts)
        for c, f in starts:
            if cx.out_of_time():
                break
            out = _refine_once(cx, point, c, f, J_el[base], ln, score, rounds=probe if n_starts > 1 else 12)
            refined.append(out or (c, f))
        if not refined:
            continue
        c, f = min(refined, key=lambda x: score(x[1]["chi2"], penalty(x[0], ln)))
        refined = [x for x in refined if x[0] not in [y[0] for y in starts]]
        n_pass, why, line = 0, "pass cap", [c]
        while n_pass < max_passes and not _finished(cx, f["chi2"]) and not cx.out_of_time():
            out = _refine_once(cx, point, c, f, J_el[base], ln, score)
            n_pass += 1
            if out is None:
                why = "local minimum"
                break
            c, f = out
            refined.append(out)
            line.append(c)
        if _finished(cx, f["chi2"]):
            why = "finished"
        if all(c is not x[0] for x in refined) and all(c is not x[0] for x in fits):
            refined.append((c, f))                  # (a start no pass moved, not yet a row)
        words = _finish_words(why, len(starts), n_pass) if max_passes else None
        _append_refined(cx, rows, fits, refined, line, words, ln)


def _append_refined(cx, rows, fits, refined, line, words, ln):
    """The refined patches as rows; those of the finished line carry ``finish`` (``words`` + their chi2)."""
    for c2, f2 in refined:
        row = dict(row_of(c2, f2, cx.chi0, ln), linear_rank=len(rows), refined=True)
        if words and any(c2 is x for x in line):
            row["finish"] = words.format(chi2=f2["chi2"])
        rows.append(row)
        fits.append((c2, f2))


def _refine_once(cx, point, c, f, Jset, ln, score, rounds=12):
    """One pass of :func:`.regions.refine_patch` (at most ``rounds`` rounds of moves): (candidate,
    fit) when it moved the boundary, else None."""
    try:
        c2, f2 = refine_patch(point, cx.misfit, c, f, Jset, fit1d, ln, score, rounds=rounds, stop=cx.out_of_time)
    except (ValueError, RuntimeError, np.linalg.LinAlgError):
        return None
    if c2 is c or not np.isfinite(f2["chi2"]) or set(c2.elements) == set(c.elements):
        return None
    return c2, f2


def _patch_starts(pool, n_lead, n_starts, same=0.8):
    """Up to ``n_starts`` of the first ``n_lead`` (candidate, fit) pairs of ``pool`` (the leading
    rows, then the fitted balls best first) with the best chi2 first, each sharing less than ``same``
    of the smaller patch's elements with those picked before (distinct starts: the misfit over element
    sets has several valleys, and the best-fitting ball is not always in the truth's)."""
    picked = []
    for c, f in sorted(pool[:n_lead], key=lambda x: x[1]["chi2"]):
        e = set(c.elements)
        if all(len(e & set(d.elements)) < same * min(len(e), len(d.elements)) for d, _ in picked):
            picked.append((c, f))
        if len(picked) >= n_starts:
            break
    return picked


def _finished(cx, chi2):
    """A patch's fit needs no further refinement: within the noise when the data carry standard
    deviations, at the noise-free floor otherwise (:func:`.verdict._at_floor`)."""
    from .verdict import _at_floor
    if cx.has_std:
        return chi2 <= cx.crit
    return _at_floor(cx, chi2)


def _finish_words(why, n_starts, n_pass):
    """How a patch's refinement ended, in words (for the status reason; ``{chi2}`` is filled per row)."""
    head = f"the patch's boundary was refined from {n_starts} start(s), the best over {n_pass} pass(es)"
    if why == "finished":
        return head + " until the fit was finished"
    if why == "local minimum":
        return (head + " and ends at chi2 {chi2:.3g} (reduced fit) where no move of 1 to 16 boundary elements "
                "lowers the misfit: a local minimum over element sets")
    return head + " (the pass cap) and ends at chi2 {chi2:.3g} (reduced fit)"


# ------------------------------------------------------------------ choice and ties
def sites(model: ParametricModel, cand: Candidate) -> frozenset:
    """The nodes a candidate acts on (its place, for telling candidates apart)."""
    k, loc = cand.kind, tuple(cand.location)
    if k in ("added_mass", "ground_spring", "support_spring", "joint_flexibility"):
        return frozenset([int(loc[0])])
    if k == "elastic_support":
        return frozenset(int(n) for n in cand.meta.get("nodes", ()))
    if k.startswith("global"):
        return frozenset(["global"])
    els = cand.elements or loc
    if model.cells is None or cand.meta.get("part"):
        return frozenset(("part", int(e)) for e in els)
    C = np.asarray(model.cells)
    return frozenset(int(n) for n in np.unique(C[np.asarray(els, dtype=np.int64)]))


def _near(model, a, b) -> bool:
    """Whether site ``b`` meets ``a`` grown by one element (nodes sharing an element with ``a``)."""
    if a & b:
        return True
    if model.cells is None or any(not isinstance(x, (int, np.integer)) for x in a):
        return False
    C = np.asarray(model.cells)
    grown = set(a) | set(np.unique(C[np.isin(C, list(a)).any(axis=1)]).tolist())
    return bool(grown & b)


def _evidence(cx, row):
    """(BIC, held-out) on the scale the data support: chi2 units when they carry standard deviations;
    without them the noise is unknown and is estimated from the residual (BIC with unknown variance,
    ``n ln(chi2 / n)`` + penalty, chi2 floored at 1e-12 of the start: noise-free data tell a fit at
    round-off from one at 1e-3 of the noise, which the assumed noise level would call a tie)."""
    if cx.has_std:
        return row["bic"], row["heldout"]
    if row["heldout"] is None:
        row = dict(row, heldout=row["chi2"])
    n = cx.n_obs
    floor = 1e-12 * max(cx.chi0, n)

    def u(x):
        return n * math.log(max(float(x), floor) / n)
    return u(row["chi2"]) + (row["bic"] - row["chi2"]), u(row["heldout"])


def choose(cx: Context, rows: Sequence[dict], fits: Sequence[tuple]) -> tuple[int | None, list[int], bool]:
    """Winner index among the non-null rows (held-out check of the near-ties: smallest
    ``bic + heldout``, both on the scale of :func:`_evidence`) and the rows tied with it at other
    places: candidates of other kinds at sites sharing less than half of the smaller one's nodes,
    within ``tie_margin`` in BIC and held-out chi2; patches of the winner's kind centred outside the
    winner's patch within ``tie_margin`` in BIC (the likelihood-ratio set over the place). Returns
    (index or None, ties, local) where ``local`` says the ties are all next to the winner (never
    when a patch elsewhere ties)."""
    ok = [i for i in range(len(rows)) if not rows[i]["null"]]
    for r in rows:
        r.setdefault("heldout", None)
    if not ok:
        return None, [], False
    o = cx.opt
    ev = {i: _evidence(cx, rows[i])[0] for i in ok}
    best = min(ev.values())
    tested = sorted((i for i in ok if ev[i] <= best + o["tie_bic"]), key=lambda i: (ev[i],) + rank_key(rows[i])[2:])
    tested = tested[:max(1, o["n_heldout"])]
    for i in tested:
        rows[i].update(heldout(fits[i][0], cx.misfit, fits[i][1]))
    w = min(tested, key=lambda i: (float(f"{sum(_evidence(cx, rows[i])):.10g}"),) + rank_key(rows[i])[2:])
    model = fits[w][0].base or cx.model
    sw = sites(model, fits[w][0])
    ties, places = [], []
    bw, hw = _evidence(cx, rows[w])
    for i in ok:
        if i == w:
            continue
        bi, hi = _evidence(cx, rows[i])
        if _same_patch_kind(rows[w], rows[i]):        # the likelihood-ratio set over a patch's place
            if bi - bw < o["tie_margin"] and _centred_outside(model, fits[w][0], fits[i][0]):
                ties.append(i)
                places.append(i)
            continue
        si = sites(model, fits[i][0])
        if len(si & sw) >= 0.5 * min(len(si), len(sw)):
            continue
        if bi - bw < o["tie_margin"] and (rows[i]["heldout"] is None or hi - hw < o["tie_margin"]):
            ties.append(i)
    local = not places and all(_near(model, sw, sites(model, fits[i][0])) for i in ties)
    return w, ties, local


def _same_patch_kind(a, b) -> bool:
    return a["kind"] == b["kind"] and a["kind"].startswith("regional")


def _centred_outside(model, win, cand) -> bool:
    """Whether patch ``cand`` is centred outside patch ``win`` (then the two are different places: if
    both explain the data, the data do not fix the effect's place to within the named patch)."""
    from .geometry import element_centroids, inside_patch, patch_centre
    if model.cells is None or win.meta.get("part") or cand.meta.get("part"):
        return not set(win.elements) & set(cand.elements)
    c = patch_centre(model, cand.elements)[0]
    nearest = int(np.argmin(np.linalg.norm(element_centroids(model) - c, axis=1)))
    return not (nearest in set(win.elements) or inside_patch(model, win.elements, c))
