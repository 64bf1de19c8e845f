"""Missing-effect discovery: find, name and add what a model lacks (DESIGN.md, "Missing-effect discovery").

:func:`discover` sees only the analytical model and the measured :class:`~skfem_update.ModalData`:

1. **correlate** -- integer sensor DOF are resolved to ``(node, dof_name)`` labels against the
   input model once (supports released later renumber the free DOF); measured and analytical
   modes are paired by MAC and a noise-weighted misfit ``chi2`` (frequencies + shapes after the
   best scale, see :mod:`.misfit`) is formed over the flexible modes. Within the ``confidence``
   quantile of chi-square (and no frequency beyond the Bonferroni normal quantile): "no missing
   effect".
2. **localize** -- the measured shapes are expanded on the analytical model (paper Eq. 15) and
   nodes are ranked by their modal force residual (for the words, and where the residual still
   concentrates when one effect does not explain the data).
3. **explain** -- every candidate of the library (:mod:`.library`: at every support, every free
   node, every element, every straight boundary facet set, regional patches, global factors) is
   ranked by its *linearized* misfit from one eigen-solution of the current model and its
   eigenvalue and sensor-shape derivatives (:mod:`.screening`); the best ``n_fit`` are fitted
   nonlinearly (Gauss-Newton on the residual vector from the linear prediction and a coarse grid,
   :mod:`.fitting`) and ranked by ``BIC = chi2 + n_params ln(n_obs)`` (patches pay for their shape).
   Near-ties get a held-out modes check. The winner must lower the BIC by ``min_evidence`` and
   change the model (a fitted strength of zero is never named).
4. **name** the winner in words (:mod:`.naming`), 5. **add** it to the model as a new parameter
   (spring or mass group) or as the elements' own parameter at the fitted strength (the fit *is*
   the update of that one parameter), further effects are screened on the updated model and
   all strengths refitted jointly, 6. report the gap before/after and the share of the gap
   explained (``rep.explained``); when chi2 stays above the threshold, say so and where the
   residual still concentrates.

Magnitudes carry unit names only when ``units`` is given (e.g. ``("lbf", "in")``) or the model
states them (``model.meta["units"]``).
"""
from __future__ import annotations

import dataclasses
import math
import types
import warnings
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.stats import chi2 as _chi2
from scipy.stats import norm as _norm

from ..data.modal import ModalData
from ..model.parametric import ParametricModel
from ..linalg.threads import single_thread_blas
from ..objective import CandidateMisfit, WhitenedModalMisfit
from ..optimize.solvers import levenberg_marquardt
from .fitting import Evaluator, fit1d, heldout
from .library import EQUIVALENT, KINDS, library, regional_candidate

from .naming import describe, short
from .screening import is_compact, patch_penalty, refine_patch, screen

__all__ = ["discover", "DiscoveryReport", "Effect", "KINDS"]


# ------------------------------------------------------------------ results
@dataclass(frozen=True)
class Effect:
    """A named missing effect.

    Attributes
    ----------
    kind : str
        One of :data:`KINDS`.
    location : tuple
        ``(node, dof_name)`` for springs, ``(node,)`` for a mass, ``(element,)`` for element effects
        (0-based indices, as everywhere in the API; ``description`` numbers elements from 1, as the
        reports and the paper do: element k is row k-1).
    magnitude : float
        Spring stiffness, point mass, or relative change of the element parameter (-1 = removed).
    units : str
        Units of ``magnitude`` (e.g. ``"lbf in/rad"``, ``"relative change of E"``).
    description : str
        The effect in plain words.
    score : float
        Share of the initial misfit (chi2) explained by the updated model, in [0, 1].
    parameter : str
        Name of the parameter that carries the effect in ``DiscoveryReport.updated_model``.
    runner_up : tuple of dict
        The next candidates (kind, location, bic, explained).
    """

    kind: str
    location: tuple
    magnitude: float
    units: str
    description: str
    score: float
    parameter: str = ""
    runner_up: tuple = ()

    def summary(self) -> dict:
        """JSON-ready dict of the effect."""
        d = dataclasses.asdict(self)
        d["location"] = list(self.location)
        d["runner_up"] = [dict(r) for r in self.runner_up]
        return d


@dataclass(frozen=True)
class DiscoveryReport:
    """Outcome of :func:`discover`.

    ``effect`` is None when the data agree with the model within noise (or no candidate explains
    the gap); then ``updated_model`` is the analytical model and ``update_result`` its
    correlation (an update with no iteration). Attributes not found here are looked up on
    ``update_result`` (so :func:`skfem_update.report` can draw either case).

    Attributes
    ----------
    effect : Effect or None
    updated_model : ParametricModel
    update_result : UpdateResult
        The update of the model with the effect added. Its ``*_before`` fields describe the
        original analytical model (the whole gap).
    candidates : tuple of dict
        Every scored candidate: kind, location, n_params, strength, chi2, bic, explained, and for
        the near-ties the held-out modes check: ``heldout`` (sum of the predicted chi2 of each
        flexible mode left out of the fit), ``heldout_chi2_per_mode``, ``heldout_frequency_error``
        (relative, per mode), ``heldout_strength`` (refitted without that mode); ``None`` where not
        tested. The winner first, then by BIC; rows of a further effect's screening carry
        ``effect`` = 2, ...
    node_residuals : ndarray (nnodes,)
        Localization: modal force residual per node (largest first gives the candidate nodes).
    chi2_before, chi2_after, chi2_critical : float
        Misfit (:class:`~skfem_update.objective.WhitenedModalMisfit`) of the analytical and the updated model, and the no-effect threshold.
    n_observations : int
    message : str
    effects : tuple of Effect
        Every effect added, in order (``effect`` is the first, the main one); empty when none.
    explained : float
        Share of the gap (chi2 above the noise level, the number of observations) that the named
        effect(s) explain, in [0, 1]; 0 without an effect.
    agrees : bool
        True when the data agree with the analytical model within the noise ("no missing effect").
    verdict : str
        The outcome in words: the effect(s), how much of the gap they explain, and, when chi2 stays
        above the no-effect threshold, that one effect of the library does not explain the data and
        where the residual still concentrates (with the next-best candidates).
    fixed_dof_sensors : tuple of dict
        Sensors on DOF the analytical model fixes: ``dof``, ``max_relative_motion`` (largest
        |reading| over the modes relative to the mode's largest entry), ``max_sigma`` (in
        standard deviations) and ``moving`` (beyond the noise: evidence that the support moves).
        They stay in the misfit (the fixed DOF predicts 0) and are left out of the expansion.
    """

    effect: Effect | None
    updated_model: ParametricModel
    update_result: object
    candidates: tuple
    node_residuals: np.ndarray
    chi2_before: float
    chi2_after: float
    chi2_critical: float
    n_observations: int
    message: str = ""
    effects: tuple = ()
    fixed_dof_sensors: tuple = ()
    explained: float = 0.0
    verdict: str = ""
    agrees: bool = False

    def __getattr__(self, name):
        # only called when normal lookup fails: delegate to the update result (reports)
        if name.startswith("__") or name == "update_result":
            raise AttributeError(name)
        return getattr(object.__getattribute__(self, "update_result"), name)

    def summary(self) -> dict:
        """The update summary plus ``effect`` (words), ``effect_details``, ``candidates`` and the misfits."""
        s = dict(self.update_result.summary())
        if self.effect is not None:
            s["effect"] = self.effect.description
        else:
            s["effect"] = "no missing effect" if self.agrees else (
                "not explained by the effect library" + (f": {self.verdict}" if self.verdict else ""))
        s["effect_details"] = None if self.effect is None else self.effect.summary()
        s["effects"] = [e.description for e in self.effects]
        s["effects_details"] = [e.summary() for e in self.effects]
        s["fixed_dof_sensors"] = [dict(f) for f in self.fixed_dof_sensors]
        s["candidates"] = [_jsonable_row(c) for c in self.candidates]
        s["chi2_before"] = float(self.chi2_before)
        s["chi2_after"] = float(self.chi2_after)
        s["chi2_critical"] = float(self.chi2_critical)
        s["n_observations"] = int(self.n_observations)
        s["discovery_message"] = self.message
        s["explained"] = float(self.explained)
        s["verdict"] = self.verdict
        return s


def _jsonable_row(c):
    return {k: (list(v) if isinstance(v, tuple) else float(v) if isinstance(v, (np.floating, float)) else v)
            for k, v in c.items()}


# ------------------------------------------------------------------ helpers
def _kpar(model):
    kpar = next((p for p in model.parameters if "K" in model.enters(p)), None)
    if kpar is None:
        raise ValueError("the model has no parameter entering K (needed for the correlation run)")
    return kpar


def _usable(data: ModalData, model: ParametricModel) -> ModalData:
    """``data`` without the sensors on DOF that ``model`` fixes (the expansion cannot place them)."""
    keep = [j for j, d in enumerate(data.dofs) if not (isinstance(d, tuple) and model.fixed[model.full_dof(*d)])]
    return data if len(keep) == len(data.dofs) else data.select_dofs(keep)


def _correlate(model, data):
    """Expansion of the measured shapes on ``model`` without correction (localization, "before")."""
    from ..updating import update
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        # (method="sbebe" with no iteration: the expansion only; "auto" may pick a method that probes)
        return update(model, _usable(data, model), parameters=[_kpar(model)], zoom=False, max_iter=0,
                      method="sbebe")


def _node_residuals(model: ParametricModel, res) -> np.ndarray:
    """Modal force residual per node, from the expanded shapes of an update result."""
    K, M = model.K(), model.M()
    lam = res.data.eigenvalues
    labels = model.dof_labels()
    node_of = np.array([n for n, _ in labels])
    score = np.zeros(model.nnodes)
    for i in range(lam.size):
        if lam[i] <= 0:
            continue
        R = (K - lam[i] * M) @ res.expanded_shapes[:, i] / lam[i]
        per = np.zeros(model.nnodes)
        np.add.at(per, node_of, R ** 2)
        score += per / max(float(np.sum(R ** 2)), 1e-300)     # each mode's residual pattern counts once
    return np.sqrt(score)


def _with_before(res, base):
    """``res`` with its *before* fields taken from ``base`` (the analytical model's correlation)."""
    return dataclasses.replace(res, before=base.before)


def _consistent(misfit, model, crit, zcrit):
    J, ferr, _ = misfit(model, detail=True)
    z = float(np.nanmax(np.abs(ferr) / misfit.sf)) if np.any(np.isfinite(ferr)) else np.inf
    return J <= crit and z <= zcrit, float(J), z


def _fixed_sensors(model, data, misfit, zcrit):
    """Sensors on DOF that ``model`` fixes: their largest motion and whether it is beyond the noise."""
    out = []
    for j, d in enumerate(data.dofs):
        if not isinstance(d, tuple):
            continue
        fj = model.full_dof(*d)
        if not model.fixed[fj]:
            continue
        S = misfit.S[j]
        rel = float(np.max(np.abs(S) / np.max(np.abs(misfit.S), axis=0)))
        z = float(np.max(np.abs(S) / misfit.ss[j]))
        out.append(dict(dof=[int(d[0]), d[1]], full_dof=int(fj), max_relative_motion=rel, max_sigma=z,
                        moving=bool(z > zcrit)))
    return tuple(out)


def _n_zero(model, k=8):
    f, _ = model.modes(min(k, model.ndofs))
    return int(np.sum(f < 1e-6 * max(1.0, float(f.max()))))


def _is_null(cand, s, value):
    """True when the fitted strength leaves the model (nearly) as it was."""
    if cand.n_params == 0:
        return False
    span = cand.hi - cand.lo
    if abs(s - cand.s_null()) <= 1e-6 * span:
        return True
    return cand.log_ref is None and abs(value) < 5e-4


def _penalty(cand, ln):
    if cand.kind.startswith("regional"):
        if "penalty" in cand.meta:                     # a refined patch (see screening.refine_patch)
            return float(cand.meta["penalty"])
        return patch_penalty(len(cand.elements), ln, is_compact(cand.base, cand.elements))
    return cand.n_params * ln


def _row(cand, fit, chi0, ln, lin):
    return dict(kind=cand.kind, location=tuple(cand.location), n_params=cand.n_params,
                strength=float(fit["value"]), chi2=float(fit["chi2"]), bic=float(fit["chi2"]) + _penalty(cand, ln),
                explained=float(1.0 - fit["chi2"] / chi0), chi2_linear=float(lin["chi_lin"]),
                null=bool(_is_null(cand, fit["s"], fit["value"])), evaluations=int(fit["evaluations"]))


def _explain(model, misfit, kinds, chi0, n_fit, suffix="", exclude=(), max_regional=4, others=None,
             node_res=None):
    """Screen the library on ``model`` from one linearization, fit the best ``n_fit`` nonlinearly.

    Returns (rows, fits, n_screened) sorted by BIC; ``fits[i]`` = (candidate, fit dict); each row
    keeps its linear rank (``linear_rank``)."""
    ln = math.log(misfit.n_obs)
    ranked = _screened(model, misfit, kinds, suffix, exclude, others, node_res)
    chosen = _to_fit(model, ranked, n_fit, max_regional)
    rows, fits = [], []
    for k, r in enumerate(chosen):
        _add_fit(rows, fits, r["cand"], misfit, chi0, ln, r, k)
    rows, fits = _by_bic(rows, fits)
    _refine_leading_patches(model, misfit, kinds, rows, fits, chi0, ln)
    rows, fits = _by_bic(rows, fits)
    _singles_of_small_patches(rows, fits, ranked, misfit, chi0, ln)
    rows, fits = _by_bic(rows, fits)
    return rows, fits, len(ranked)


def _screened(model, misfit, kinds, suffix, exclude, others, node_res):
    """The library ranked by its linearized BIC (one linearization), keys in ``exclude`` and
    repeated patches left out; patch seeds include the elements at the largest modal force residuals."""
    cands = library(model, kinds, suffix=suffix)
    seeds = ()
    if node_res is not None and model.cells is not None and len(node_res) == model.nnodes:
        cells = np.asarray(model.cells)
        top = [int(n) for n in np.argsort(node_res)[::-1][:2]]
        seeds = [int(e) for n in top for e in np.flatnonzero((cells == n).any(axis=1))[:2]]
    ranked, _ev = screen(model, misfit, cands, kinds, suffix=suffix, others=others, seed_elements=seeds)
    seen, uniq = set(exclude), []
    for r in ranked:                                # patches grown from different seeds can coincide
        if r["cand"].key not in seen:
            seen.add(r["cand"].key)
            uniq.append(r)
    return uniq


def _must_fit(ranked, n_fit, max_regional):
    """Screened rows fitted besides the best ``n_fit``: the best of every kind (the linearization ranks
    kinds unevenly: a support release is linear in the compliance only near the clamp), every
    released boundary set, the best two point releases (16 on models up to 500 DOF, where a fit is
    cheap) and the best 16 joint releases (strong
    releases are far outside the compliance linearization), and the best patches of each regional kind and family (compact
    and grown separately: greedy growth finds where the linearization is most optimistic)."""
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
    more(lambda c: c.kind == "joint_flexibility", 16)   # (frames: few sites, releases far from linear)
    for kind in ("regional_stiffness_change", "regional_mass_change"):
        for compact in (True, False):
            more(lambda c: c.kind == kind and c.meta.get("compact", False) == compact, max_regional // 2)
    return extra


def _to_fit(model, ranked, n_fit, max_regional):
    """The screened rows to fit nonlinearly, in order: the best ``n_fit`` and :func:`_must_fit`; at
    most ``max_regional // 2`` patches per kind and family; a missing member that makes a mechanism
    is skipped; an element whose stiffness change is chosen is also tried removed (a removal is far
    outside the linearization)."""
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
            fam = (c.kind, c.meta.get("compact", False))
            if nreg.get(fam, 0) >= max_regional // 2:
                continue
            nreg[fam] = nreg.get(fam, 0) + 1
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


def _add_fit(rows, fits, cand, misfit, chi0, ln, lin, rank, s_lin=None, **extra):
    """Fit ``cand``'s strength (from the linear prediction) and append its row and fit."""
    f = fit1d(cand, misfit, lin["s_lin"] if s_lin is None else s_lin)
    if np.isfinite(f["chi2"]):
        rows.append(dict(_row(cand, f, chi0, ln, lin), linear_rank=rank, **extra))
        fits.append((cand, f))
        return f
    return None


def _by_bic(rows, fits):
    order = sorted(range(len(rows)), key=lambda i: (rows[i]["null"], rows[i]["bic"]))
    return [rows[i] for i in order], [fits[i] for i in order]


def _refine_leading_patches(model, misfit, kinds, rows, fits, chi0, ln):
    """The best patch of each regional kind among the leading three candidates is refined by a
    linearized local search (:func:`.screening.refine_patch`); the refined patch is appended."""
    done = set()
    for i in range(min(3, len(rows))):
        c, f = fits[i]
        if c.kind.startswith("regional") and c.kind not in done and not rows[i]["null"]:
            done.add(c.kind)
            try:
                c2, f2 = refine_patch(model, misfit, c, f, kinds, fit1d)
            except (ValueError, RuntimeError, np.linalg.LinAlgError):
                continue
            if c2 is not c:
                rows.append(dict(_row(c2, f2, chi0, ln, dict(chi_lin=np.nan)), linear_rank=len(rows), refined=True))
                fits.append((c2, f2))


def _singles_of_small_patches(rows, fits, ranked, misfit, chi0, ln):
    """Small leading patches (<= 4 elements): their single elements are fitted too (a patch of one is
    the element kind)."""
    have = {c.key for c, _ in fits}
    by_key = {r["cand"].key: r for r in ranked}
    for i in range(min(3, len(rows))):
        c, _f = fits[i]
        if c.kind.startswith("regional") and len(c.elements) <= 4:
            single = "stiffness_change" if c.kind == "regional_stiffness_change" else "mass_change"
            for e in c.elements:
                r = by_key.get((single, (int(e),)))
                if r is None or r["cand"].key in have:
                    continue
                have.add(r["cand"].key)
                _add_fit(rows, fits, r["cand"], misfit, chi0, ln, r, len(rows))


def _choose(rows, fits, misfit, tie_bic, n_heldout):
    """Held-out check of the non-null candidates within ``tie_bic`` of the best BIC; the winner is the
    smallest ``bic + heldout`` among them. Returns its index (None when every candidate is null)."""
    ok = [i for i in range(len(rows)) if not rows[i]["null"]]
    for r in rows:
        r.setdefault("heldout", None)
    if not ok:
        return None
    best = rows[ok[0]]["bic"]
    tested = [i for i in ok if rows[i]["bic"] <= best + tie_bic][:max(1, n_heldout)]
    for i in tested:
        rows[i].update(heldout(fits[i][0], misfit, fits[i][1]))
    return min(tested, key=lambda i: rows[i]["bic"] + rows[i]["heldout"])


def _rebuild(base, kind, location, suffix, elements=()):
    if kind.startswith("regional"):
        return regional_candidate(base, kind, elements, suffix)
    cs = library(base, [kind], suffix=suffix, with_directions=False, only={(kind, tuple(location))})
    if not cs:
        raise ValueError(f"cannot rebuild {kind} at {location}")
    return cs[0]


def _compose(model, keys, values):
    """``model`` with effects ``keys`` ((kind, location, suffix, elements)) at strengths ``values``."""
    m, cs = model, []
    for (kind, loc, sfx, els), v in zip(keys, values):
        c = _rebuild(m, kind, loc, sfx, els)
        m = c.build(v)
        cs.append(c)
    return m, cs


def _joint_fit(model, keys, values, misfit):
    """Gauss-Newton on all strengths together (search variables of each effect). Returns
    (chi2, values, evaluate dict)."""
    _, probe = _compose(model, keys, values)
    free = [i for i, c in enumerate(probe) if c.n_params]

    def vals_of(x):
        v = list(values)
        for i, xi in zip(free, x):
            v[i] = probe[i].value(float(xi))
        return v
    F = Evaluator(misfit, lambda x: _compose(model, keys, vals_of(x))[0])
    x0 = [probe[i].var(values[i]) for i in free]
    lin = _additive(model, keys)
    if lin is not None:
        # all effects exact-linear on the model's own DOF: K = K0 + sum t_k dK_k (no model builds)
        K0, M0 = model.K(), model.M()

        def make(x):
            v = vals_of(x)
            K, M = K0, M0
            for c, t in zip(lin, v):
                t = -1.0 if c.n_params == 0 else t
                if c.dK is not None:
                    K = K + t * c.dK
                if c.dM is not None:
                    M = M + t * c.dM
            return (K, M, model)
        F = Evaluator(misfit, make)
    if not free:
        e = F([0.0])
        return (np.inf if e is None else e["chi2"]), list(values), e
    lo = np.array([probe[i].lo for i in free], dtype=float)
    hi = np.array([probe[i].hi for i in free], dtype=float)
    # the package's bounded LM on the candidates' objective (finite-difference Jacobian in the
    # search variables: one evaluation per strength, cheaper than r factorizations for the few
    # strengths of a joint fit)
    obj = CandidateMisfit(misfit, F.make, len(free), h=1e-5 * (hi - lo))
    start = obj.at(np.clip(np.asarray(x0, dtype=float), lo, hi))
    if not np.isfinite(start.cost):
        return np.inf, list(values), None
    out = levenberg_marquardt(obj, start.x, np.arange(len(free)), lo, hi, 10, 1e-10, start=start)
    p = out["point"]
    return float(p.state["chi2"]), vals_of(p.x), p.state


def _effect_jacobian(model, keys, values, misfit):
    """Residual derivatives (n_res, m) with respect to the search variables of the effects in place
    (forward differences on the composed model)."""
    _, probe = _compose(model, keys, values)
    free = [i for i, c in enumerate(probe) if c.n_params]
    if not free:
        return None
    e0 = misfit.evaluate(_compose(model, keys, values)[0])
    cols = []
    for i in free:
        c = probe[i]
        x = c.var(values[i])
        h = 1e-5 * (c.hi - c.lo)
        xh = x + h if x + h <= c.hi else x - h
        vv = list(values)
        vv[i] = c.value(xh)
        try:
            e = misfit.evaluate(_compose(model, keys, vv)[0])
        except (ValueError, RuntimeError, np.linalg.LinAlgError):
            continue
        cols.append((e["res"] - e0["res"]) / (xh - x))
    return np.column_stack(cols) if cols else None


def _additive(model, keys):
    """Candidates of ``keys`` with directions on ``model`` when every effect is exact-linear there and
    no two act on the same element (their changes then add up); else None."""
    out, used = [], set()
    for kind, loc, sfx, els in keys:
        if kind.startswith("regional"):
            single = "stiffness_change" if kind == "regional_stiffness_change" else "mass_change"
            parts = library(model, [single], with_directions=True, only={(single, (int(e),)) for e in els})
            if len(parts) != len(els) or not all(p.exact for p in parts):
                return None
            c = regional_candidate(model, kind, els, sfx)
            c.dK = None if parts[0].dK is None else sum((p.dK for p in parts[1:]), parts[0].dK)
            c.dM = None if parts[0].dM is None else sum((p.dM for p in parts[1:]), parts[0].dM)
        else:
            cs = library(model, [kind], suffix=sfx, with_directions=True, only={(kind, tuple(loc))})
            if not cs or not cs[0].exact:
                return None
            c = cs[0]
        e = set(c.elements)
        if e & used:
            return None
        used |= e
        out.append(c)
    return out


def _changes(model, final, effects):
    """(parameters, changes) of the final model against the analytical one, for the report."""
    params, changes = [], {}
    p0, p1 = model.parameters, final.parameters
    m0, m1 = model.mass_parameters, final.mass_parameters
    for c in effects:
        if c.param in p0 and c.param not in params:
            src0, src1 = (m0, m1) if c.param == "rho" else (p0, p1)
            with np.errstate(invalid="ignore", divide="ignore"):
                ch = np.where(src0[c.param] != 0, src1[c.param] / np.where(src0[c.param] != 0, src0[c.param], 1) - 1, 0.0)
            params.append(c.param)
            changes[c.param] = ch
            if c.kind == "missing_member":
                for q in ("I", "Iy", "Iz"):
                    if q in p0 and q not in params:
                        params.append(q)
                        changes[q] = np.where(p0[q] != 0, p1[q] / np.where(p0[q] != 0, p0[q], 1) - 1, 0.0)
        elif c.param and c.param not in params:
            params.append(c.param)
    return params, changes


def _magnitude(cand, value):
    return -1.0 if cand.kind == "missing_member" else float(value)


def _share(x):
    p = 100.0 * x
    return f"{p:.0f} %" if p < 99 or p == 100 else f"{p:.4g} %"


def _top_nodes(model, node_res, k=3):
    order = [int(n) for n in np.argsort(node_res)[::-1][:k]]
    out = []
    for n in order:
        xy = "" if model.points is None else " (" + ", ".join(f"{c:.3g}" for c in np.asarray(model.points)[n]) + ")"
        out.append(f"node {n}{xy}")
    return ", ".join(out)


def _model_units(model, units):
    if units is not None:
        return tuple(units) if units else None
    u = (model.meta or {}).get("units")
    return tuple(u) if u else None


# ------------------------------------------------------------------ main
def _discover(model: ParametricModel, data: ModalData, *, kinds: Sequence[str] | None = None,
             n_locations: int = 6, frequency_tol: float = 1e-3, shape_tol: float = 1e-2,
             confidence: float = 0.999, min_evidence: float = 10.0, max_iter: int = 30,
             units: tuple | None = None, n_runner_up: int = 3, widen: bool = True,
             tie_bic: float = 10.0, n_heldout: int = 6, max_effects: int = 2,
             n_joint: int = 4, n_fit: int = 8) -> DiscoveryReport:
    """Find the effect the model is missing, name it, add it and update it.

    Parameters
    ----------
    model : ParametricModel
        The analytical model (never modified). Nothing about the truth is passed in.
    data : ModalData
        Measured modes. Sensors as ``(node, dof_name)`` labels or as integer free-DOF indices of
        ``model`` (resolved to labels once, here). Rigid-body (0 Hz) modes are ignored. A sensor
        may sit on a DOF the model fixes: if it moves beyond the noise, that is evidence that the
        support moves (``report.fixed_dof_sensors`` lists such sensors).
    kinds : sequence of str, optional
        Effect kinds to consider (default: all of :data:`KINDS` that apply to the model).
    n_locations : int
        Number of nodes of largest modal force residual named in the words when the data are not
        explained (every node and element is screened regardless).
    frequency_tol, shape_tol : float
        Standard deviations assumed when the data carry none: relative frequency error, and
        shape error relative to each mode's largest measured entry.
    confidence : float
        The data agree with the model when ``chi2 <= chi2.ppf(confidence, n_obs)``.
    min_evidence : float
        The winner must lower the BIC by at least this much against the analytical model.
    max_iter : int
        Kept for compatibility (the effect's strength is fitted by Gauss-Newton to convergence).
    units : (force, length), optional
        Unit names for the descriptions. Default: the model's ``meta["units"]`` if it states
        them, else magnitudes without unit names. The paper's examples use ``("lbf", "in")``.
    n_runner_up : int
        How many runner-up candidates the effect lists.
    widen : bool
        Kept for compatibility (every node and element is screened from the linearization).
    tie_bic : float
        Candidates within this BIC of the best get the held-out modes check (at most
        ``n_heldout``); the winner among them is the smallest ``bic + heldout``.
    max_effects : int
        After adding an effect, screen again on the updated model and add a further effect when
        the remaining misfit is beyond the noise, the new effect lowers the BIC by
        ``min_evidence`` and its held-out misfit is below the current one (1 = one effect).
    n_joint : int
        For a further effect, the best ``n_joint`` candidates are refitted together with the
        strengths of the effects already found.
    n_fit : int
        Candidates fitted nonlinearly after the linearized screening (per effect).

    Returns
    -------
    DiscoveryReport

    Examples
    --------
    Data from the model itself: nothing is missing.

    >>> import skfem_update as su
    >>> model = su.paper_cantilever2d()
    >>> data = su.ModalData.from_model(model, modes=range(3), dofs=[(5, "uy"), (12, "uy"), (20, "uy")])
    >>> rep = su.discover(model, data)
    >>> rep.effect is None, rep.summary()["effect"]
    (True, 'no missing effect')
    """
    kinds = _check_options(model, data, kinds, n_locations, confidence, max_effects, n_fit)
    cx = _context(model, data, kinds, frequency_tol, shape_tol, confidence, _model_units(model, units))
    cx.opt = dict(n_fit=n_fit, n_joint=n_joint, min_evidence=min_evidence, n_runner_up=n_runner_up,
                  tie_bic=tie_bic, n_heldout=n_heldout, max_effects=max_effects)
    ok, _, zmax = _consistent(cx.misfit, model, cx.crit, cx.zcrit)
    if ok:
        return _none_report(cx, f"no missing effect: chi2 = {cx.chi0:.3g} <= {cx.crit:.3g} (the "
                                f"{100 * confidence:g} % quantile for {cx.n_obs} observations) and the largest "
                                f"frequency error is {zmax:.2g} sigma <= {cx.zcrit:.2g}: the noise explains the gap",
                            agrees=True)
    # (3) explain: one linearization screens the library, the best few are fitted
    rows, fits, n_screened = _explain(model, cx.misfit, kinds, cx.chi0, n_fit, node_res=cx.node_res)
    if not rows:
        return _none_report(cx, f"not explained: no candidate effect of kinds {list(kinds)} applies to this model "
                                f"or could be evaluated.")
    w = _choose(rows, fits, cx.misfit, tie_bic, n_heldout)
    if w is None or rows[w]["bic"] > cx.chi0 - min_evidence:
        b = rows[0]
        return _none_report(cx, f"not explained: the best candidate ({short(b['kind'], b['location'])}) lowers "
                                f"chi2 from {cx.chi0:.3g} to {b['chi2']:.3g} only"
                                f"{' (with no change of the model)' if b['null'] else ''}.", rows)
    rows.insert(0, rows.pop(w))
    fits.insert(0, fits.pop(w))
    how = ("lowest BIC" if w == 0 else
           f"held-out modes check among near-ties (BIC {rows[0]['bic']:.3g} vs best {rows[1]['bic']:.3g}, held-out "
           f"chi2 {rows[0]['heldout']:.3g} vs {rows[1]['heldout']:.3g})")
    # (4) name, (5) add at the fitted strength (that fit is the update of its one parameter)
    cand, fit = fits[0]
    st = types.SimpleNamespace(keys=[(cand.kind, tuple(cand.location), "", tuple(cand.elements))],
                               values=[fit["value"] if cand.n_params else -1.0], chi1=float(fit["chi2"]),
                               press=rows[0]["heldout"], chosen=[rows[0]], all_rows=list(rows),
                               note=f"strength fitted by Gauss-Newton on the misfit ({fit['evaluations']} "
                                    f"eigen-solutions)")
    st.cur = cand.build(st.values[0])
    _further_effects(cx, st)
    if len(st.keys) > 1:
        # exchange passes (with the later effects in place, is there a better first one?), elimination
        st.keys, st.values, st.chi1, st.chosen, xnote = _exchange(
            model, cx.misfit, kinds, cx.chi0, n_fit, n_joint, st.keys, st.values, st.chi1, min_evidence, cx.ln,
            st.chosen)
        st.keys, st.values, st.chi1, st.chosen, bnote = _eliminate(model, cx.misfit, st.keys, st.values, st.chi1,
                                                                   st.chosen, cx.ln)
        st.note += xnote + bnote
    return _effect_report(cx, st, rows, how, n_screened)


def _check_options(model, data, kinds, n_locations, confidence, max_effects, n_fit):
    """Validated effect kinds (ValueError naming the bad argument)."""
    if not isinstance(model, ParametricModel):
        raise ValueError(f"discover needs a ParametricModel, got {type(model).__name__}")
    if not isinstance(data, ModalData):
        raise ValueError(f"discover needs a ModalData, got {type(data).__name__}")
    kinds = tuple(KINDS) if kinds is None else tuple(kinds)
    unknown = sorted(set(kinds) - set(KINDS))
    if unknown:
        raise ValueError(f"unknown effect kinds {unknown}; known: {list(KINDS)}")
    if n_locations < 0:
        raise ValueError(f"n_locations must be >= 0, got {n_locations}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    if max_effects < 1:
        raise ValueError(f"max_effects must be >= 1, got {max_effects}")
    if n_fit < 1:
        raise ValueError(f"n_fit must be >= 1, got {n_fit}")
    return kinds


def _context(model, data, kinds, frequency_tol, shape_tol, confidence, units):
    """Steps (1) correlate and (2) localize: labels, misfit, thresholds, sensors on fixed DOF, the
    expansion on the analytical model and the node residuals (a namespace shared by the steps)."""
    data = data.labelled(model)                  # integer DOF -> labels, once, against the input model
    misfit = WhitenedModalMisfit(data, frequency_tol, shape_tol)
    n_obs = misfit.n_obs
    zcrit = float(_norm.ppf(1.0 - (1.0 - confidence) / (2.0 * n_obs)))     # Bonferroni over observations
    on_fixed = _fixed_sensors(model, data, misfit, zcrit)
    if len(on_fixed) == len(data.dofs):
        raise ValueError("every sensor sits on a DOF the model fixes; nothing to correlate")
    fixed_note = ""
    if on_fixed:
        fixed_note = " Sensors on DOF the model fixes (predicted motion 0, kept in the misfit, left out of the " \
                     "expansion): " + ", ".join(
                         f"{tuple(f['dof'])} moves {100 * f['max_relative_motion']:.3g} % of the mode's largest "
                         f"entry ({f['max_sigma']:.3g} sigma{', beyond the noise: support motion' if f['moving'] else ''})"
                         for f in on_fixed) + "."
    base = _correlate(model, data)
    chi0 = float(misfit(model))
    return types.SimpleNamespace(model=model, data=data, kinds=kinds, misfit=misfit, n_obs=n_obs,
                                 ln=math.log(n_obs), crit=float(_chi2.ppf(confidence, n_obs)), zcrit=zcrit,
                                 on_fixed=on_fixed, fixed_note=fixed_note, base=base, chi0=chi0,
                                 node_res=_node_residuals(model, base), gap=max(chi0 - n_obs, 1e-300), units=units)


def _none_report(cx, msg, cands=(), agrees=False):
    """The report without an effect: "no missing effect", or not explained (where the residual is)."""
    if agrees:
        verdict = "no missing effect"
    else:
        nxt = "; ".join(f"{short(c['kind'], c['location'])} would explain {100 * max(0.0, c['explained']):.0f} %"
                        for c in list(cands)[:cx.opt["n_runner_up"]] if not c.get("null"))
        verdict = (f"the data are not explained by one effect of the library ({_above(cx, cx.model)}); the "
                   f"residual concentrates at {_top_nodes(cx.model, cx.node_res)}"
                   + (f"; best candidates: {nxt}" if nxt else ""))
    return DiscoveryReport(effect=None, updated_model=cx.model, update_result=cx.base, candidates=tuple(cands),
                           node_residuals=cx.node_res, chi2_before=cx.chi0, chi2_after=cx.chi0,
                           chi2_critical=cx.crit, n_observations=cx.n_obs,
                           message=msg + ("" if agrees else " " + verdict + ".") + cx.fixed_note,
                           fixed_dof_sensors=cx.on_fixed, explained=0.0, verdict=verdict, agrees=agrees)


def _above(cx, model):
    """Why ``model`` is not consistent with the data, in words (chi2 or a frequency beyond the noise)."""
    _, J, z = _consistent(cx.misfit, model, cx.crit, cx.zcrit)
    if J > cx.crit:
        return f"chi2 {J:.3g} > threshold {cx.crit:.3g}"
    return (f"chi2 {J:.3g} <= threshold {cx.crit:.3g}, but the largest frequency error is {z:.2g} sigma > "
            f"{cx.zcrit:.2g}")


def _further_effects(cx, st):
    """Further effects: screen again on the model with the effects so far (``st``, changed in place),
    refit all strengths jointly; add one when it lowers the BIC by ``min_evidence`` and its held-out
    misfit is below the current one."""
    model, misfit, o = cx.model, cx.misfit, cx.opt
    while len(st.keys) < o["max_effects"] and not _consistent(misfit, st.cur, cx.crit, cx.zcrit)[0]:
        sfx = f"_{len(st.keys) + 1}"
        try:
            r2, f2, _ = _explain(st.cur, misfit, cx.kinds, cx.chi0, o["n_fit"], suffix=sfx,
                                 exclude=[(k, l) for k, l, _, _ in st.keys],
                                 others=_effect_jacobian(model, st.keys, st.values, misfit))
        except (ValueError, RuntimeError, np.linalg.LinAlgError):
            return
        pairs = [(r, f) for r, f in zip(r2, f2) if not r["null"]]
        if not pairs:
            return
        r, c2, k2, vv = _best_joint(cx, st, pairs, sfx)
        prev_model, _ = _compose(model, st.keys, vv[:-1])
        c2b = _rebuild(prev_model, c2.kind, c2.location, sfx, c2.elements)
        e2 = misfit.evaluate(c2b.build(vv[-1]))
        r.update(heldout(c2b, misfit, dict(s=c2b.var(vv[-1]) if c2b.n_params else 0.0, value=vv[-1], e=e2,
                                           J=None, chi2=e2["chi2"])))
        if not (r["bic"] <= st.chi1 - o["min_evidence"] and r["heldout"] < st.press):
            st.note += (f"; no further effect (best {short(r['kind'], r['location'])}: BIC {r['bic']:.3g} vs "
                        f"chi2 {st.chi1:.3g} of the model so far, held-out chi2 {r['heldout']:.3g} vs "
                        f"{st.press:.3g})")
            return
        st.keys.append(k2)
        st.values = list(vv)
        st.cur, _ = _compose(model, st.keys, st.values)
        st.chi1, st.press = float(r["chi2"]), r["heldout"]
        st.chosen.append(r)
        st.all_rows += [dict(x, effect=len(st.keys)) for x, _ in pairs[:max(1, o["n_runner_up"] + 1)]]
        st.note += f"; effect {len(st.keys)}: strengths refitted jointly"


def _best_joint(cx, st, pairs, sfx):
    """Joint refits of the best candidates by the joint linear screening and by their conditional
    fits; returns (row, candidate, key, strengths) of the lowest joint BIC."""
    n_joint = cx.opt["n_joint"]
    lin_first = sorted(range(len(pairs)), key=lambda i: pairs[i][0]["linear_rank"])[:n_joint]
    best = None
    for i in dict.fromkeys(lin_first + list(range(min(n_joint, len(pairs))))):
        r, (c2, fit2) = pairs[i]
        k2 = (c2.kind, tuple(c2.location), sfx, tuple(c2.elements))
        v2 = fit2["value"] if c2.n_params else -1.0
        J, vv, _e = _joint_fit(cx.model, st.keys + [k2], st.values + [v2], cx.misfit)
        r.update(conditional_chi2=r["chi2"], chi2=J, joint_strengths=vv, bic=J + _penalty(c2, cx.ln),
                 explained=1.0 - J / cx.chi0)
        if best is None or r["bic"] < best[0]["bic"]:
            best = (r, c2, k2, vv)
    return best


def _effects_of(cx, cands, values, chi1, rows, all_rows):
    """The Effect objects (words, magnitude, runners-up) of the chosen candidates."""
    n = cx.opt["n_runner_up"]
    out = []
    for k, (c, v) in enumerate(zip(cands, values)):
        mag = _magnitude(c, v)
        desc, unit = describe(c.kind, c.location, mag, cx.model, cx.units, c.meta, c.elements)
        src = rows if k == 0 else [x for x in all_rows if x.get("effect") == k + 1]
        runners = tuple(dict(kind=x["kind"], location=list(x["location"]), bic=float(x["bic"]),
                             explained=float(x["explained"]),
                             heldout=None if x.get("heldout") is None else float(x["heldout"]))
                        for x in src[1:1 + n])
        out.append(Effect(kind=c.kind, location=tuple(c.location), magnitude=mag, units=unit, description=desc,
                          score=float(max(0.0, 1.0 - chi1 / cx.chi0)), parameter=c.param, runner_up=runners))
    return out


def _effect_report(cx, st, rows, how, n_screened):
    """(6) The updated model, its correlation, the effects in words and the gap before / after."""
    model = cx.model
    final, cands = _compose(model, st.keys, st.values)
    res = _correlate(final, cx.data)
    params, changes = _changes(model, final, cands)
    res = dataclasses.replace(res, initial_model=model, parameters=params or list(res.parameters),
                              changes=changes, method="discover", message=f"discover: {st.note}")
    res = _with_before(res, cx.base)
    explained = float(np.clip((cx.chi0 - st.chi1) / cx.gap, 0.0, 1.0))
    effects = _effects_of(cx, cands, st.values, st.chi1, rows, st.all_rows)
    verdict = _verdict(cx, effects, final, res, explained, rows)
    heldtxt = ""
    if st.chosen[0].get("heldout") is not None and len(st.keys) == 1:
        hf = np.abs(np.asarray(st.chosen[0]["heldout_frequency_error"], dtype=float))
        if np.any(np.isfinite(hf)):
            heldtxt = (f"; held-out modes: chi2 {st.chosen[0]['heldout']:.3g}, largest predicted frequency error "
                       f"{100 * np.nanmax(hf):.3g} %")
    eq = [EQUIVALENT[e.kind] for e in effects if e.kind in EQUIVALENT]
    msg = (verdict + f". Chosen by {how} among {n_screened} screened candidates; chi2 {cx.chi0:.3g} -> "
           f"{st.chi1:.3g} (no-effect threshold {cx.crit:.3g}), {st.note}{heldtxt}; runner-up: "
           + (f"{short(rows[1]['kind'], rows[1]['location'])} (BIC {rows[1]['bic']:.3g} vs {rows[0]['bic']:.3g})"
              if len(rows) > 1 else "none")
           + (f"; equivalently (modal data cannot tell them apart): {', '.join(eq)}" if eq else "")
           + "." + cx.fixed_note)
    return DiscoveryReport(effect=effects[0], updated_model=final, update_result=res, candidates=tuple(st.all_rows),
                           node_residuals=cx.node_res, chi2_before=cx.chi0, chi2_after=st.chi1,
                           chi2_critical=cx.crit, n_observations=cx.n_obs, message=msg, effects=tuple(effects),
                           fixed_dof_sensors=cx.on_fixed, explained=explained, verdict=verdict, agrees=False)


def _verdict(cx, effects, final, res, explained, rows):
    """The outcome in words: the effect(s), the share of the gap, and what is still missing."""
    words = " + ".join(e.description for e in effects)
    if _consistent(cx.misfit, final, cx.crit, cx.zcrit)[0]:
        return f"{words}; explains {_share(explained)} of the gap (what is left is within the noise)"
    n = cx.opt["n_runner_up"]
    nxt = "; ".join(f"{short(x['kind'], x['location'])} ({100 * max(0.0, x['explained']):.0f} %)"
                    for x in rows[1:1 + n] if not x.get("null"))
    return (f"{words}; explains {_share(explained)} of the gap. The data are not explained by "
            f"{'one effect' if len(effects) == 1 else 'these effects'} of the library ({_above(cx, final)}); "
            f"the residual still concentrates at {_top_nodes(final, _node_residuals(final, res))}"
            + (f"; next-best candidates: {nxt}" if nxt else ""))


def _exchange(model, misfit, kinds, chi0, n_fit, n_joint, keys, values, chi1, min_evidence, ln, rows):
    """Exchange passes: replace each effect by the best candidate screened with the other effects in
    place (a first effect fitted alone absorbs part of the second one), keep a replacement when
    the joint BIC is lower by ``min_evidence``; until no effect changes (at most 2 passes).
    Returns (keys, values, chi2, rows, note)."""
    notes = []
    for _pass in range(2 if model.ndofs <= 500 else 1):     # large models: one pass (time)
        changed = False
        for i in range(len(keys)):
            rest_keys = keys[:i] + keys[i + 1:]
            rest_vals = values[:i] + values[i + 1:]
            sfx = keys[i][2]
            try:
                base, _ = _compose(model, rest_keys, rest_vals)
                r1, f1, _ = _explain(base, misfit, kinds, chi0, n_fit, suffix=sfx + "_x",
                                     exclude=[(k, l) for k, l, _, _ in keys],
                                     others=_effect_jacobian(model, rest_keys, rest_vals, misfit))
            except (ValueError, RuntimeError, np.linalg.LinAlgError):
                continue
            pen_old = sum(_penalty(_rebuild_probe(model, k), ln) for k in keys)
            pen_i = _penalty(_rebuild_probe(model, keys[i]), ln)
            pairs = [(r, f) for r, f in zip(r1, f1) if not r["null"]]
            lin_first = sorted(range(len(pairs)), key=lambda j: pairs[j][0]["linear_rank"])[:n_joint]
            best = None
            for j in dict.fromkeys(lin_first + list(range(min(n_joint, len(pairs))))):
                r, (c, f) = pairs[j]
                k1 = (c.kind, tuple(c.location), sfx, tuple(c.elements))
                v1 = f["value"] if c.n_params else -1.0
                kk = keys[:i] + [k1] + keys[i + 1:]
                vv0 = values[:i] + [v1] + values[i + 1:]
                try:
                    J, vv, _ = _joint_fit(model, kk, vv0, misfit)
                except (ValueError, RuntimeError, np.linalg.LinAlgError):
                    continue
                tot = J + pen_old - pen_i + _penalty(c, ln)
                if best is None or tot < best[0]:
                    best = (tot, J, kk, vv, dict(r, chi2=J, bic=J + _penalty(c, ln), joint_strengths=vv,
                                                 explained=1.0 - J / chi0))
            if best is not None and best[0] <= chi1 + pen_old - min_evidence:
                notes.append(f"effect {i + 1} replaced by {short(best[4]['kind'], best[4]['location'])}")
                keys, values, chi1 = best[2], best[3], best[1]
                rows = rows[:i] + [best[4]] + rows[i + 1:]
                changed = True
                if best[1] <= misfit.n_obs:
                    return keys, values, chi1, rows, "; exchange pass: " + ", ".join(notes)
        if not changed:
            break
    return keys, values, chi1, rows, ("; exchange pass: " + ", ".join(notes)) if notes else ""


def _eliminate(model, misfit, keys, values, chi1, rows, ln):
    """Backward elimination: drop an effect when the others, refitted without it, have a lower BIC."""
    note = []
    while len(keys) > 1:
        pen = [_penalty(_rebuild_probe(model, k), ln) for k in keys]
        best = None
        for i in range(len(keys)):
            kk, vv = keys[:i] + keys[i + 1:], values[:i] + values[i + 1:]
            kk = [(k, l, "" if j == 0 else f"_{j + 1}", e) for j, (k, l, _, e) in enumerate(kk)]
            try:
                J, v2, _ = _joint_fit(model, kk, vv, misfit)
            except (ValueError, RuntimeError, np.linalg.LinAlgError):
                continue
            tot = J + sum(pen) - pen[i]
            if best is None or tot < best[0]:
                best = (tot, J, i, kk, v2)
        if best is None or best[0] >= chi1 + sum(pen):
            break
        _, chi1, i, keys, values = best
        note.append(f"effect {i + 1} ({short(rows[i]['kind'], rows[i]['location'])}) dropped")
        rows = rows[:i] + rows[i + 1:]
    return keys, values, chi1, rows, ("; backward elimination: " + ", ".join(note)) if note else ""


def _rebuild_probe(model, key):
    kind, loc, sfx, els = key
    if kind.startswith("regional"):
        return regional_candidate(model, kind, els, sfx)
    cs = library(model, [kind], suffix=sfx, with_directions=False, only={(kind, tuple(loc))})
    return cs[0] if cs else regional_candidate(model, "regional_stiffness_change", els or (0,), sfx)


def discover(model: ParametricModel, data: ModalData, **options) -> DiscoveryReport:
    with single_thread_blas():
        return _discover(model, data, **options)


discover.__doc__ = _discover.__doc__
discover.__wrapped__ = _discover

