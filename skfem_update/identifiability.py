"""What the data determine at the solution: the rank of the whitened Jacobian over the changes.

At the updated model the Jacobian J of the modal-property residual (relative frequencies and sensor
shapes of the paired modes; :class:`skfem_update.objective.ModalPropertyResidual`, exact Fox and
Nelson derivatives: one linearization) is whitened by the measured standard deviations, or by the
assumed 0.1 % frequency / 1 % shape noise where none is given (only to put frequencies and shapes on
one scale). Two questions are answered, in numbers and in words:

* **rank over the changes**: the columns of J along the changed parameters (one column per changed
  parameter; for ``method="regions"`` one per connected region, whose inside the data resolve as one
  number). A singular value below the threshold -- 1 with standard deviations (one standard deviation
  of the data for a 100 % change), ``RANK_RTOL`` of the largest without -- is a direction the data
  cannot see; it is named by its largest components. More changed parameters (or regions) than
  independent measured numbers (r frequencies and r (n_M - 1) shape ratios) are not identifiable
  whatever the rank: short of a fit the shape residuals' derivatives add directions that a fit
  removes.
* **ties** (at most ``MAX_TIE_CANDIDATES`` candidates): a changed parameter whose effect another
  candidate reproduces -- the other candidate's column, after projecting out the other changes, is
  parallel to it within the noise (with standard deviations: the swap would raise chi2 by less than
  1; without: 1 - cos^2 < ``TIE_TOL``). Ties inside one element (E and A of a truss member: only their
  product enters K) are a property of the parameterization, reported as such; the result's
  ``effective_changes`` carries the product, so they do not make the answer unidentifiable. Ties
  between different elements do.
* **ties between fields** (a region search over several fields, ``["E", "rho"]``): each region's
  response against the other field's over the same elements, and against the other field's whole
  model (``field_ties``). A uniform E and a uniform rho scale change the frequencies and the shapes
  alike, so only E/rho is determined: said in words with the value the data fix. With standard
  deviations an alternative counts as tied when swapping it in keeps chi2 within its critical value
  (the data cannot refuse it).
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from .problem import UpdateProblem
    from .result import UpdateResult

__all__ = ["analyse", "RANK_RTOL", "TIE_TOL", "MAX_TIE_CANDIDATES"]

#: without standard deviations: singular values below this fraction of the largest are null directions
RANK_RTOL = 1e-7
#: without standard deviations: 1 - cos^2 below this is a tie
TIE_TOL = 1e-8
#: above this many candidates the tie test is skipped (its Jacobian has one column per candidate)
MAX_TIE_CANDIDATES = 3000
#: relative changes smaller than this count as unchanged
CHANGED = 1e-9


def _jacobian(problem, res, cols):
    """(whitened J over ``cols`` at the updated model, the objective)."""
    from .correlation import modes_needed
    from .weights import noise_weights
    from .objective import ModalPropertyResidual

    data = problem.data
    wf, ws = noise_weights(data)
    k = modes_needed(data.n_modes, problem.model.n_finite_modes, dense_limit=300)
    obj = ModalPropertyResidual(problem.space, data, problem.rows, problem.mass, wf, ws, k=k)
    point = obj.at_model(res.model, res.x)
    return obj.jacobian_at(point, cols), obj


def _region_columns(ps, reg) -> np.ndarray:
    """Parameter indices of a region of ``res.regions`` (its ``parameter``'s block; the first block
    when the region names none)."""
    _, _, off, els = next((b for b in ps.blocks if b[0] == reg.get("parameter", ps.names[0])), ps.blocks[0])
    pos = np.full(int(els.max()) + 1 if els.size else 0, -1, dtype=np.int64)
    pos[els] = off + np.arange(els.size)
    e = np.asarray(reg["elements"], dtype=np.int64)
    k = pos[e[e < pos.size]]
    return k[k >= 0]


def _directions(problem, res, changed):
    """(names, matrix D (n_changed_cols, n_dirs) mapping direction amplitudes to changed columns)."""
    ps = problem.space
    if res.regions and problem.method == "regions":
        pos = {int(k): a for a, k in enumerate(changed)}
        names, cols = [], []
        for g, reg in enumerate(res.regions):
            d = np.zeros(changed.size)
            for k in _region_columns(ps, reg):
                if int(k) in pos:
                    d[pos[int(k)]] = res.x[k]
            if np.any(d):
                field = f"{reg['parameter']} " if "parameter" in reg else ""
                names.append(f"{field}region {g + 1} ({len(reg['elements'])} elements)")
                cols.append(d / np.linalg.norm(d))
        if cols:
            return names, np.column_stack(cols)
    return [ps.label(int(k)) for k in changed], np.eye(changed.size)


def _merge_products(ps, Jch, changed, names, D, x) -> tuple:
    """Changed parameters of one element whose columns are parallel (E and A of a truss member: only
    E A enters K) merged into one direction, their actual change: (names, D, {label: [labels]})."""
    if D.shape[1] != changed.size:            # directions are regions already
        return names, D, {}
    n = np.linalg.norm(Jch, axis=0)
    key = [(int(ps.group_of[k]), int(ps.element_of[k])) for k in changed]
    owner = list(range(changed.size))
    for a in range(changed.size):
        for b in range(a):
            if owner[b] == b and key[a] == key[b] and n[a] > 0 and n[b] > 0:
                c = float(Jch[:, a] @ Jch[:, b]) / (n[a] * n[b])
                if c * c > 1.0 - 1e-10:
                    owner[a] = b
                    break
    keep = sorted(set(owner))
    D2 = np.zeros((changed.size, len(keep)))
    merged = {}
    for j, b in enumerate(keep):
        mem = [a for a in range(changed.size) if owner[a] == b]
        D2[mem, j] = x[changed[mem]]
        D2[:, j] /= max(np.linalg.norm(D2[:, j]), 1e-300)
        if len(mem) > 1:
            merged[names[b]] = [names[a] for a in mem[1:]]
    return ["*".join(names[a] for a in range(changed.size) if owner[a] == b) for b in keep], D2, merged


def _null_words(names, Vt_row) -> str:
    order = np.argsort(-np.abs(Vt_row))[:4]
    return " ".join(f"{'+' if Vt_row[a] >= 0 else '-'}{abs(Vt_row[a]):.2f} {names[a]}" for a in order
                    if abs(Vt_row[a]) > 0.05)


def _ties(problem, J, changed, cand, x, std: bool) -> tuple:
    """(cross-element ties {changed label: [labels]}, in-element products {label: [labels]})."""
    ps = problem.space
    pos = {int(k): a for a, k in enumerate(cand)}
    ties, products = {}, {}
    for k in changed:
        others = [pos[int(q)] for q in changed if q != k]
        A = J
        if others:
            Q, _ = np.linalg.qr(J[:, others])
            A = J - Q @ (Q.T @ J)
        ck = A[:, pos[int(k)]]
        nk = float(ck @ ck)
        if nk <= 0:
            continue
        nrm = np.einsum("ij,ij->j", A, A)
        cos2 = np.where(nrm > 0, (A.T @ ck) ** 2 / (np.where(nrm > 0, nrm, 1.0) * nk), 0.0)
        loss = (1.0 - cos2) * nk * x[k] ** 2 if std else 1.0 - cos2
        hit = [int(cand[a]) for a in np.flatnonzero(loss < (1.0 if std else TIE_TOL))
               if int(cand[a]) not in set(int(q) for q in changed)]
        same = [q for q in hit if ps.element_of[q] == ps.element_of[k] and ps.group_of[q] == ps.group_of[k]]
        other = [q for q in hit if q not in same]
        if same:
            products[ps.label(int(k))] = [ps.label(q) for q in same]
        if other:
            ties[ps.label(int(k))] = [ps.label(q) for q in other]
    return ties, products


def _partners(problem, res) -> list:
    """(region index, other field, parameter indices in that field, whole) for every region of a
    several-field region search (``res.regions`` carry their ``parameter``): the region's own
    elements in the other field, and the other field's whole model when the region is not it (a
    region of nearly every element is, within the noise, a uniform scale)."""
    ps = problem.space
    if problem.method != "regions" or len(ps.names) < 2:
        return []
    out = []
    for g, reg in enumerate(res.regions):
        for nm in ps.names:
            if nm != reg.get("parameter", nm):
                ks = _region_columns(ps, dict(reg, parameter=nm))
                out.append((g, nm, ks, len(reg["elements"]) == ps.model.nelements))
                if len(reg["elements"]) != ps.model.nelements:
                    every = dict(reg, parameter=nm, elements=np.arange(ps.model.nelements))
                    out.append((g, nm, _region_columns(ps, every), True))
    return out


def _field_ties(problem, res, J, cand, names, D, changed, std: bool) -> list[str]:
    """Words for every region whose change another field reproduces within the noise (E x c and
    rho x c: with the whole model, a uniform scale of K and M changes the frequencies and the shapes
    alike and only E/rho is seen). Each pair of columns is compared after the other regions'
    directions are projected off, by the rule of :func:`_ties`; with standard deviations the swap
    may raise chi2 by up to what is left below its critical value (at least 1): an alternative that
    also passes the chi2 test is one the data cannot refuse. A region whose whole change is worth
    less than that (a speck of one or two elements) is not seen at all, which is no tie of fields."""
    col = {int(k): a for a, k in enumerate(cand)}
    slack = max(1.0, float(res.cost.get("chi2_critical", 0.0)) - float(res.cost.get("chi2_after", np.inf)))
    Jc = J[:, np.searchsorted(cand, changed)] @ D
    words, seen = [], set()
    for g, nm, ks, whole in _partners(problem, res):
        reg = res.regions[g]
        own = reg.get("parameter", problem.space.names[0])
        a = next((i for i, n in enumerate(names) if n.startswith(f"{own} region {g + 1} ")), None)
        key = (frozenset((own, nm)), frozenset(map(int, reg["elements"])) if not whole else "whole")
        if a is None or key in seen:
            continue
        partner = set(map(int, problem.space.element_of[ks]))
        same = [i for i, n in enumerate(names) if n.startswith(f"{nm} region ")
                and set(map(int, res.regions[int(n.split()[2]) - 1]["elements"])) == partner]
        others = [i for i in range(len(names)) if i != a and i not in same]
        A = np.column_stack([Jc[:, a], J[:, [col[int(k)] for k in ks]].sum(axis=1)])
        if others:
            Q, _ = np.linalg.qr(Jc[:, others])
            A = A - Q @ (Q.T @ A)
        na, nb, c = float(A[:, 0] @ A[:, 0]), float(A[:, 1] @ A[:, 1]), float(A[:, 0] @ A[:, 1])
        if na <= 0 or nb <= 0:
            continue
        amp = float(np.linalg.norm(res.x[_region_columns(problem.space, reg)]))
        miss, seen_by = 1.0 - c * c / (na * nb), na * amp ** 2
        # with noise: the data see the region (its change is worth more than the slack) but not its field
        if (seen_by > slack and miss * seen_by < slack) if std else miss < TIE_TOL:
            seen.add(key)
            # D's column carries the sign of the change: the unit-change responses are compared
            words.append(_tie_sentence(problem.space, res, reg, own, nm, ks, whole, ratio=c * reg["mean_change"] < 0))
    return words


def _tie_sentence(ps, res, reg, own, other, ks, whole: bool, ratio: bool) -> str:
    """'a uniform E and a uniform rho scale cannot be told apart: only E/rho is determined (x 0.900)'."""
    comb = f"{own}/{other}" if ratio else f"{own}*{other}"
    n, ne = len(reg["elements"]), ps.model.nelements
    xo = res.x[_region_columns(ps, reg)]
    xp = res.x[ks][:xo.size]
    val = float(np.mean((1.0 + xo) / (1.0 + xp) if ratio else (1.0 + xo) * (1.0 + xp)))
    if n == ne:
        return (f"a uniform {own} and a uniform {other} scale cannot be told apart: only {comb} is determined (here "
                f"x {val:.4g}; how it splits into {own} and {other} the data do not say)")
    if whole:
        return (f"{own} x {1 + reg['mean_change']:.4g} in {n} of the {ne} elements cannot be told apart from a uniform "
                f"{other} scale within the noise: the data see about a uniform {comb} only")
    centre = ", ".join(f"{v:.3g}" for v in np.atleast_1d(reg["centroid"]))
    return (f"{own} and {other} of the {n} elements of the {own} region at ({centre}) cannot be told apart: only "
            f"{comb} there is determined (here x {val:.4g}; how it splits into {own} and {other} the data do not say)")


#: with standard deviations: a region and the same region a ring larger (or its inner part), each at
#: the factor that best reproduces its effect, are not told apart when their chi2 (linearized at the
#: solution) differ by less than this, the 95 % point of chi-square with one degree of freedom
TRADE_CHI2 = 3.84
#: the regions (largest first) whose inside is analysed
MAX_INSIDE_REGIONS = 3


def _ring_columns(ps, reg, A) -> np.ndarray:
    """Parameter indices (the region's field) of the elements sharing a facet with the region ``reg``
    but not in it (``A``: the model's facet graph, :meth:`MeshAdjacency.facet_graph
    <skfem_update.model.geometry.MeshAdjacency.facet_graph>`)."""
    e = np.asarray(reg["elements"], dtype=np.int64)
    return _region_columns(ps, dict(reg, elements=np.setdiff1d(np.unique(A[e].indices), e)))


def _inner_columns(ps, reg, A) -> np.ndarray:
    """Parameter indices of the region's elements whose every facet neighbour is in the region."""
    e = np.asarray(reg["elements"], dtype=np.int64)
    outer = np.ones(A.shape[0], dtype=bool)
    outer[e] = False
    n_out = np.asarray(A[e][:, outer].sum(axis=1)).ravel()     # facet neighbours outside the region
    return _region_columns(ps, dict(reg, elements=e[n_out == 0]))


def _inside_regions(problem, res, J, cand, A) -> list[dict]:
    """What the data (with standard deviations) say inside each region of a region search: the rank of
    the whitened Jacobian over its elements (one column per element, a 100 % change of one element
    against one standard deviation), and whether the region one facet ring larger, or its inner part,
    at the factor that reproduces the region's effect best, fits within :data:`TRADE_CHI2` of it
    (linearized at the solution): then its size and its strength are not told apart, only their
    product (the region's overall effect) is determined. ``A``: the model's facet graph."""
    ps, col = problem.space, {int(k): a for a, k in enumerate(cand)}
    out = []
    for g, reg in enumerate(res.regions[:MAX_INSIDE_REGIONS]):
        own = _region_columns(ps, reg)
        if own.size == 0 or not all(int(k) in col for k in own):
            continue
        Jr = J[:, [col[int(k)] for k in own]]
        y = Jr @ res.x[own]                                   # the region's effect on the whitened data
        s = np.linalg.svd(Jr, compute_uv=False)
        item = dict(region=g + 1, n_elements=int(own.size), rank=int(np.sum(s > 1.0)),
                    mean_change=float(reg["mean_change"]))
        alternatives = (("larger", _ring_columns(ps, reg, A), True), ("inner", _inner_columns(ps, reg, A), False))
        for key, ks, union in alternatives:
            ks = np.union1d(own, ks) if union else ks
            if ks.size == 0 or ks.size == own.size or not all(int(k) in col for k in ks):
                continue
            a = J[:, [col[int(k)] for k in ks]].sum(axis=1)
            b = float(a @ y) / max(float(a @ a), 1e-300)
            item[key] = dict(n_elements=int(ks.size), change=b, dchi2=float(np.sum((y - b * a) ** 2)))
        out.append(item)
    return out


def _inside_words(data_words: str, inside: list[dict]) -> list[str]:
    """Sentences for :func:`_inside_regions`: the elements of a region the data cannot tell apart, and
    the size / strength trade-off where it holds (an alternative whose change would remove more than
    the whole material is no alternative)."""
    words = []
    for it in inside:
        head = f"region {it['region']} ({it['n_elements']} elements, {100 * it['mean_change']:+.1f} %)"
        alike = [f"{alt['n_elements']} elements at {100 * alt['change']:+.1f} % ({key}, chi2 "
                 f"{'+' if alt['dchi2'] >= 0 else ''}{alt['dchi2']:.2g})"
                 for key, alt in ((k, it[k]) for k in ("larger", "inner") if k in it)
                 if alt["dchi2"] < TRADE_CHI2 and alt["change"] > -1.0]
        if it["rank"] < it["n_elements"]:
            words.append(f"{data_words} fix {it['rank']} combination{'s' if it['rank'] != 1 else ''} of the "
                         f"{it['n_elements']} element changes of {head}: "
                         + ("its elements cannot be told apart, only their common change" if it["rank"] <= 1
                            else "its elements cannot all be told apart"))
        if alike:
            words.append(f"{head} fits the data as well as {' or '.join(alike)}, linearized: its size and its "
                         "strength are not told apart, only its overall effect")
    return words


def _data_words(data) -> str:
    r = int(np.sum(data.frequencies_hz > 0))
    n = r * data.n_measured
    return (f"{r} mode{'s' if r > 1 else ''} at {data.n_measured} sensor{'s' if data.n_measured > 1 else ''} "
            f"({n} number{'s' if n > 1 else ''})")


def _short(labels: list, n: int = 6) -> str:
    return ", ".join(labels[:n]) + (f" and {len(labels) - n} more" if len(labels) > n else "")


def _tie_words(data_words: str, ties: dict, groups: int = 3) -> list[str]:
    """One sentence per set of parameters tied to the same candidates (a noisy fit of many parameters
    ties dozens of them to one set: one sentence each would bury the status in repeats), the
    ``groups`` largest sets named and the rest counted."""
    by: dict[tuple, list] = {}
    for k, v in ties.items():
        by.setdefault(tuple(v), []).append(k)
    order = sorted(by.items(), key=lambda kv: -len(kv[1]))
    out = [f"{data_words}: {_short(ks)} cannot be told apart from {_short(list(v))}" for v, ks in order[:groups]]
    rest = sum(len(ks) for _, ks in order[groups:])
    if rest:
        out.append(f"{rest} more changed parameters are tied to other candidates ({len(order) - groups} more sets)")
    return out


def analyse(problem: UpdateProblem, res: UpdateResult) -> dict[str, Any]:
    """Rank, null directions and ties at the solution ``res`` of ``problem`` (see the module docstring).

    Returns a JSON-ready dict: ``n_data`` (independent measured numbers), ``n_changed``, ``rank``,
    ``singular_values``, ``null_directions`` (words), ``ties``, ``products``, ``identifiable``,
    ``words``."""
    from .model.geometry import MeshAdjacency
    from .weights import has_std

    data = problem.data
    ps = problem.space
    flex = int(np.sum(data.frequencies_hz > 0))
    n_data = flex * data.n_measured            # r frequencies + r (n_M - 1) shape ratios
    changed = np.flatnonzero(np.abs(res.x) > CHANGED)
    out = dict(n_data=int(n_data), n_changed=int(changed.size), rank=0, singular_values=[], null_directions=[],
               ties={}, products={}, identifiable=True, words="")
    if changed.size == 0:
        out["words"] = "no parameter changed"
        return out
    std = has_std(data)
    tie_test = ps.size <= MAX_TIE_CANDIDATES and problem.method != "regions"
    partners = _partners(problem, res)
    cand = (np.arange(ps.size) if tie_test else
            np.union1d(changed, np.concatenate([changed] + [p[2] for p in partners]).astype(np.int64)))
    inside_test = (std and problem.method == "regions" and bool(res.regions)
                   and getattr(ps.model, "cells", None) is not None)
    if inside_test:
        A = MeshAdjacency(ps.model.cells, cell_type=getattr(ps.model, "cell_type", None)).facet_graph()
        cand = np.union1d(cand, np.concatenate([_ring_columns(ps, reg, A) for reg in res.regions[:MAX_INSIDE_REGIONS]]
                                               + [changed]).astype(np.int64))
    try:
        J, _ = _jacobian(problem, res, cand)
    except (ValueError, RuntimeError, np.linalg.LinAlgError) as e:
        out["words"] = f"identifiability not assessed ({e})"
        return out
    pos = np.searchsorted(cand, changed)
    names, D = _directions(problem, res, changed)
    names, D, merged = _merge_products(ps, J[:, pos], changed, names, D, res.x)
    Jc = J[:, pos] @ D
    s = np.linalg.svd(Jc, compute_uv=False) if Jc.size else np.zeros(0)
    _, _, Vt = np.linalg.svd(Jc, full_matrices=False)
    thr = max(1.0, 1e-8 * float(s[0])) if std else RANK_RTOL * float(s[0]) if s.size else 0.0
    rank = int(np.sum(s > thr))
    out.update(rank=rank, singular_values=[float(v) for v in s])
    null = [_null_words(names, Vt[a]) for a in range(rank, len(names)) if a < Vt.shape[0]]
    if len(names) > Vt.shape[0]:
        null.append(f"{len(names) - Vt.shape[0]} more directions than measured numbers")
    out["null_directions"] = null
    words = []
    what = "regions" if names[0].startswith("region") else "parameters"
    if rank < len(names):
        words.append(f"{n_data} measured numbers fix {rank} of the {len(names)} changed {what}"
                     + (f"; unseen: {'; '.join(null[:3])}" if null else ""))
    elif len(names) > n_data:
        # short of a fit the shape residuals add directions of their own; at a fit they cannot
        words.append(f"{n_data} measured numbers cannot fix {len(names)} changed {what} (more unknowns than "
                     "independent measured numbers)")
    ties, products = _ties(problem, J, changed, cand, res.x, std) if tie_test else ({}, {})
    fields = _field_ties(problem, res, J, cand, names, D, changed, std) if partners else []
    words += fields
    for k, v in merged.items():
        products[k] = sorted(set(products.get(k, [])) | set(v))
    out.update(ties=ties, products=products)
    words += _tie_words(_data_words(data), ties)
    if inside_test:
        out["inside_regions"] = _inside_regions(problem, res, J, cand, A)
        out["inside_words"] = _inside_words(_data_words(data), out["inside_regions"])
    for k, v in products.items():
        words.append(f"{k} and {_short(v)} enter the data only together (their product is reported)")
    out["field_ties"] = fields
    out["identifiable"] = rank == len(names) <= n_data and not out["ties"] and not fields
    out["words"] = "; ".join(words) if words else (f"{n_data} measured numbers determine the {len(names)} changed "
                                                   f"{what} (rank {rank})")
    if out.get("inside_words"):
        out["words"] += "; " + "; ".join(out["inside_words"])
    return out
