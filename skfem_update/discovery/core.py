"""Missing-effect discovery: find, name and add what a model lacks.

:func:`discover` sees only the analytical model and the measured :class:`~skfem_update.ModalData`:

1. **correlate** -- integer sensor DOF are resolved to ``(node, dof_name)`` labels against the
   input model once (supports released later renumber the free DOF); measured and analytical
   modes are paired by MAC and a noise-weighted misfit ``chi2`` (frequencies + shapes after the
   best scale, :class:`~skfem_update.objective.WhitenedModalMisfit`) is formed over the flexible
   modes. Within the ``confidence`` quantile of chi-square (and no frequency beyond the Bonferroni
   normal quantile): "no missing effect" -- with measured standard deviations, or when the misfit
   is at the noise-free floor. Data without them are within an *assumed* noise only: the candidates
   are still fitted, and one is named when the data, with their noise estimated from the residual,
   give it the evidence (:func:`_strong`: noise-free data of a small effect); otherwise "no missing
   effect" stands.
2. **screen** -- at a *base point* (the current model: one factorization of ``K - sigma M`` and
   its lowest modes, :mod:`.reanalysis`) every candidate of the library (:mod:`.library`: every
   support, free node, element, plane boundary set, compact ball of elements, global factor) is
   ranked by its *linearized* misfit from the exact eigenvalue derivatives and the sensor-shape
   derivatives of that one linearization (:mod:`.screening`).
3. **explain** -- the best ``n_fit`` (and the best of every kind) are fitted nonlinearly on
   reduced families (their modes at any strength from a Rayleigh-Ritz projection on a basis built
   from the base point's modes and factorization) and ranked by ``BIC = chi2 + n_params ln(n_obs)``
   (patches pay for their shape); the leading patch is refined (its boundary moved, kept
   connected). Near-ties get a held-out modes check; candidates at different places that the data
   cannot tell apart are reported as such and none is named (:mod:`.search`). The winner must
   lower the BIC by ``min_evidence`` and change the model.
4. **name** the winner in words (:mod:`.naming`), 5. **add** it to the model as a new parameter
   (spring or mass group) or as the elements' own parameter at the fitted strength; while chi2
   stays beyond the noise, further effects are screened on the updated model (a new base point)
   and all strengths refitted jointly (:mod:`.effects`), 6. **check** the result on the model
   itself (a full eigen-solution; a Gauss-Newton polish on it when the reduced fit was not exact
   enough; on a continuum, a named region not yet fitted to what the data determine is finished
   element by element on the built model, :mod:`.finish`) and report the gap before/after, the
   share of the gap explained (``rep.explained``) and the status (:mod:`.verdict`).

Magnitudes carry unit names only when ``units`` is given (e.g. ``("lbf", "in")``) or the model
states them (``model.meta["units"]``).
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from ..data.modal import ModalData
from ..model.parametric import ParametricModel
from ..optimize.solvers import bounded_step
from ..linalg.threads import single_thread_blas
from .correlate import correlation, node_residuals
from .context import Context, Effect
from .effects import State, compose, eliminate, exchange, further_effects, point_at
from .library import EQUIVALENT, KINDS
from .correlate import labelled
from ..objective import WhitenedModalMisfit as Misfit
from .naming import describe, short
from .search import choose, explain
from .verdict import _at_floor, effect_words, status, tie_words, top_nodes

__all__ = ["discover", "DiscoveryReport"]

ERRORS = (ValueError, RuntimeError, np.linalg.LinAlgError, ArithmeticError)


# ------------------------------------------------------------------ results
@dataclass(frozen=True)
class DiscoveryReport:
    """Outcome of :func:`discover`.

    ``effect`` is None when the data agree with the model within noise, when no candidate explains
    the gap, or when the best candidates tie at different places (``status`` says which); then
    ``updated_model`` is the analytical model and ``update_result`` its correlation. Attributes not
    found here are looked up on ``update_result`` (so :func:`skfem_update.report` can draw either
    case).

    Attributes
    ----------
    effect : Effect or None
    updated_model : ParametricModel
    update_result : UpdateResult
        The correlation of the model with the effect added. Its ``*_before`` fields describe the
        original analytical model (the whole gap).
    candidates : tuple of dict
        Every scored candidate: kind, location, n_params, strength, chi2, bic, explained, and for
        the near-ties the held-out modes check: ``heldout`` (sum of the predicted chi2 of each
        flexible mode left out of the fit), ``heldout_chi2_per_mode``, ``heldout_frequency_error``
        (relative, per mode), ``heldout_strength`` (refitted without that mode); ``None`` where not
        tested. The winner first, then by BIC; rows of a further effect's screening carry
        ``effect`` = 2, ...
    node_residuals : ndarray (nnodes,)
        Localization: where the residual concentrates per node -- the modal force residual of the
        expanded shapes on small models, the share of the misfit one element's change could remove
        on large ones (:func:`.correlate.node_residuals`).
    chi2_before, chi2_after, chi2_critical : float
        Misfit of the analytical and the updated model (evaluated on the model itself), and the
        no-effect threshold.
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
        The outcome in words.
    fixed_dof_sensors : tuple of dict
        Sensors on DOF the analytical model fixes: ``dof``, ``max_relative_motion``, ``max_sigma``
        and ``moving`` (beyond the noise: evidence that the support moves).
    status, status_reason : str
        How far the discovery got (:mod:`.verdict`): ``converged`` only at what the data determine.
    ties : tuple of dict
        Candidates at other places that the data cannot tell from the named one (or, with no
        effect named, from each other).
    cost : dict
        Base points (factorizations of ``K - sigma M`` with an eigen-solution each), solves on them,
        exact eigen-solutions of built models, seconds.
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
    status: str = ""
    status_reason: str = ""
    ties: tuple = ()
    cost: dict = dataclasses.field(default_factory=dict)

    @property
    def converged(self) -> bool:
        return self.status == "converged"

    def __repr__(self) -> str:
        """A few lines: the status, what was named (or why nothing was), the misfit, ties and cost
        (the dataclass's own repr would print the models and every candidate)."""
        if self.effects:
            what = " + ".join(e.description for e in self.effects)
        elif self.agrees:
            what = "no missing effect"
        elif self.ties:
            what = f"none named: {len(self.ties)} candidates at different places tie"
        else:
            what = "none named: not explained by the effect library"
        sec = self.cost.get("seconds")
        lines = [f"<DiscoveryReport status={self.status!r}: {what}",
                 f"  chi2 {self.chi2_before:.4g} -> {self.chi2_after:.4g} (critical {self.chi2_critical:.4g}, "
                 f"{self.n_observations} observations); explained {100 * self.explained:.3g} % of the gap",
                 f"  {self.status_reason}",
                 f"  {len(self.candidates)} candidates fitted, {len(self.ties)} tied"
                 + ("" if sec is None else f"; {sec:.3g} s") + ">"]
        return "\n".join(lines)

    def __getattr__(self, name):
        # only called when normal lookup fails: delegate to the update result (reports)
        if name.startswith("__") or name == "update_result":
            raise AttributeError(name)
        return getattr(object.__getattribute__(self, "update_result"), name)

    def summary(self) -> dict:
        """The update summary plus the discovery's own status, ``effect`` (words), ``effect_details``,
        ``candidates`` and the misfits."""
        s = dict(self.update_result.summary())
        if self.effect is not None:
            s["effect"] = self.effect.description
        elif self.agrees:
            s["effect"] = "no missing effect"
        elif self.status == "not_identifiable":
            s["effect"] = "not identifiable: " + self.verdict
        else:
            s["effect"] = "not explained by the effect library" + (f": {self.verdict}" if self.verdict else "")
        s.update(method="discover", status=self.status, status_reason=self.status_reason,
                 converged=self.converged, seconds=float(self.cost.get("seconds", s.get("seconds", 0.0))))
        s["effect_details"] = None if self.effect is None else self.effect.summary()
        s["effects"] = [e.description for e in self.effects]
        s["effects_details"] = [e.summary() for e in self.effects]
        s["fixed_dof_sensors"] = [dict(f) for f in self.fixed_dof_sensors]
        s["candidates"] = [_jsonable_row(c) for c in self.candidates]
        s["ties"] = [_jsonable_row(c) for c in self.ties]
        s.update(chi2_before=float(self.chi2_before), chi2_after=float(self.chi2_after),
                 chi2_critical=float(self.chi2_critical), n_observations=int(self.n_observations),
                 discovery_message=self.message, explained=float(self.explained), verdict=self.verdict,
                 discovery_cost={k: (float(v) if isinstance(v, float) else v) for k, v in self.cost.items()})
        return s


def _jsonable_row(c):
    def conv(v):
        if isinstance(v, tuple):
            return [conv(x) for x in v]
        if isinstance(v, (np.floating, float)):
            return float(v)
        if isinstance(v, np.integer):
            return int(v)
        return v
    return {k: conv(v) for k, v in c.items()}


# ------------------------------------------------------------------ context
def _check_options(model, data, kinds, n_locations, confidence, max_effects, n_fit, max_seconds):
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
    if max_seconds is not None and not (isinstance(max_seconds, (int, float)) and max_seconds > 0):
        raise ValueError(f"max_seconds must be a positive number of seconds or None, got {max_seconds!r}")
    return kinds


def _context(model, data, kinds, opts):
    """Steps (1) correlate and the base point of the analytical model (a namespace shared by the steps)."""
    data = labelled(data, model)                 # integer DOF -> labels, once, against the input model
    misfit = Misfit(data, opts["frequency_tol"], opts["shape_tol"])
    n_obs = misfit.n_obs
    confidence = opts["confidence"]
    from scipy.special import ndtri                # the normal quantile (scipy.stats costs 1.5-2 s to import)

    from ..status import critical_chi2

    zcrit = float(ndtri(1.0 - (1.0 - confidence) / (2.0 * n_obs)))     # Bonferroni over observations
    t0 = time.perf_counter()
    cx = Context(model=model, data=data, kinds=kinds, misfit=misfit, n_obs=n_obs, ln=math.log(n_obs),
                  crit=critical_chi2(n_obs, 0, confidence), zcrit=zcrit, opt=opts, t0=t0,
                  deadline=None if opts["max_seconds"] is None else t0 + float(opts["max_seconds"]),
                  has_std=data.frequency_std is not None and data.shape_std is not None,
                  ftol=opts["frequency_tol"], stol=opts["shape_tol"], units=opts["units"], all_points=[])
    cx.on_fixed = _fixed_sensors(model, data, misfit, zcrit)
    if len(cx.on_fixed) == len(data.dofs):
        raise ValueError("every sensor sits on a DOF the model fixes; nothing to correlate")
    cx.fixed_note = _fixed_note(cx.on_fixed)
    cx.point, cx.ev0 = point_at(cx, model)
    cx.chi0 = float(cx.ev0["chi2"])
    cx.gap = max(cx.chi0 - n_obs, 1e-300)
    cx.base = correlation(model, data, cx.point)
    cx.node_res = node_residuals(model, res=cx.base)
    cx.seed_elements = _seed_elements(model, cx.node_res) if model.ndofs <= 500 else ()
    return cx


def _seed_elements(model, node_res):
    if model.cells is None or len(node_res) != model.nnodes or not np.any(node_res > 0):
        return ()
    cells = np.asarray(model.cells)
    top = [int(n) for n in np.argsort(node_res, kind="stable")[::-1][:2]]
    return tuple(int(e) for n in top for e in np.flatnonzero((cells == n).any(axis=1))[:2])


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


def _fixed_note(on_fixed):
    if not on_fixed:
        return ""
    return (" Sensors on DOF the model fixes (predicted motion 0, kept in the misfit, left out of the "
            "expansion): " + ", ".join(
                f"{tuple(f['dof'])} moves {100 * f['max_relative_motion']:.3g} % of the mode's largest "
                f"entry ({f['max_sigma']:.3g} sigma{', beyond the noise: support motion' if f['moving'] else ''})"
                for f in on_fixed) + ".")


def _model_units(model, units):
    if units is not None:
        return tuple(units) if units else None
    u = (model.meta or {}).get("units")
    return tuple(u) if u else None


# ------------------------------------------------------------------ main
#: Places tie ("the data cannot tell where the effect is") only when the leader fits the data (chi2 at
#: its critical value; with noise the share of the gap explained stays below 1) or explains at least
#: this share of the gap: candidates that leave most of it (a library restricted to added masses on data of
#: an elastic clamp: 65 % each) are not explanations whose place is uncertain, the data are not
#: explained, and the report says so (the leader, the residual's place, the next candidates).
TIE_EXPLAINED = 0.9


def _discover(model: ParametricModel, data: ModalData, *, kinds: Sequence[str] | None = None,
              n_locations: int = 6, frequency_tol: float = 1e-3, shape_tol: float = 1e-2,
              confidence: float = 0.999, min_evidence: float = 10.0, max_iter: int = 30,
              units: tuple | None = None, n_runner_up: int = 3, widen: bool = True,
              tie_bic: float = 10.0, n_heldout: int = 6, max_effects: int = 2,
              n_joint: int = 4, n_fit: int = 8, tie_margin: float = 6.0, max_regional: int = 4,
              max_seconds: float | None = None) -> DiscoveryReport:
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
        Number of nodes of largest residual named in the words when the data are not explained
        (every node and element is screened regardless).
    frequency_tol, shape_tol : float
        Standard deviations assumed when the data carry none: relative frequency error, and
        shape error relative to each mode's largest measured entry.
    confidence : float
        The data agree with the model when ``chi2 <= chi2.ppf(confidence, n_obs)``.
    min_evidence : float
        The winner must lower the BIC by at least this much against the analytical model.
    max_iter, widen :
        Kept for compatibility (strengths are fitted to convergence; every candidate is screened).
    units : (force, length), optional
        Unit names for the descriptions. Default: the model's ``meta["units"]`` if it states
        them, else magnitudes without unit names. The paper's examples use ``("lbf", "in")``.
    n_runner_up : int
        How many runner-up candidates the effect lists.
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
    tie_margin : float
        Candidates at places that do not meet the winner's, within this BIC and held-out chi2 of
        it, tie: the data cannot tell where the effect is (see :mod:`.search`).
    max_regional : int
        Patches fitted per regional kind.
    max_seconds : float, optional
        Stop with the best result so far (status ``time_limit``) after this wall time.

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
    kinds = _check_options(model, data, kinds, n_locations, confidence, max_effects, n_fit, max_seconds)
    opts = dict(frequency_tol=frequency_tol, shape_tol=shape_tol, confidence=confidence, n_fit=n_fit,
                n_joint=n_joint, min_evidence=min_evidence, n_runner_up=n_runner_up, tie_bic=tie_bic,
                n_heldout=n_heldout, max_effects=max_effects, tie_margin=tie_margin, max_regional=max_regional,
                max_seconds=max_seconds, units=_model_units(model, units))
    cx = _context(model, data, kinds, opts)
    # data without standard deviations that agree with the model within the *assumed* noise, but not
    # to the noise-free floor: an effect is still searched for, and named only when it fits the data
    # exactly (noise-free data of a small effect); otherwise "no missing effect" stands
    quiet = cx.consistent(cx.ev0)
    if quiet and (cx.has_std or _at_floor(cx, cx.chi0)):
        return _agree_report(cx)
    rows, fits, n_screened, scores = explain(cx, cx.point, cx.ev0)
    if quiet and not any(_strong(cx, r) for r in rows):
        return _agree_report(cx, searched=len(rows))
    if model.ndofs > 500:
        cx.node_res = scores
    if not rows:
        return _none_report(cx, f"not explained: no candidate effect of kinds {list(kinds)} applies to this model "
                                f"or could be evaluated.")
    w, ties, local = choose(cx, rows, fits)
    exact = quiet and w is not None and _strong(cx, rows[w])    # no std: evidence with the noise estimated
    if w is None or (rows[w]["bic"] > cx.chi0 - min_evidence and not exact):
        b = rows[0]
        return _none_report(cx, f"not explained: the best candidate ({short(b['kind'], b['location'])}) lowers "
                                f"chi2 from {cx.chi0:.3g} to {b['chi2']:.3g} only"
                                f"{' (with no change of the model)' if b['null'] else ''}.", rows)
    # a tie of places when the leader is an explanation: it fits the data (chi2 at its critical value
    # with standard deviations, the floor without), or it explains most of the gap
    if ties and not local and (_done(cx, rows[w]["chi2"]) or rows[w]["explained"] >= TIE_EXPLAINED):
        return _tie_report(cx, rows, fits, w, ties)
    rows.insert(0, rows.pop(w))
    fits.insert(0, fits.pop(w))
    ties = [i + (1 if i < w else 0) for i in ties]
    other = next((r for r in rows[1:] if r.get("heldout") is not None), None)
    how = ("lowest BIC" if w == 0 or other is None else
           f"held-out modes check among near-ties (BIC {rows[0]['bic']:.3g} vs {other['bic']:.3g}, held-out "
           f"chi2 {rows[0]['heldout']:.3g} vs {other['heldout']:.3g})")
    st = State(cx, fits[0][0], fits[0][1], rows[0], rows)
    st.group = [rows[i] for i in ties]
    _more_effects(cx, st)
    return _effect_report(cx, st, rows, how, n_screened)


#: share of the misfit a candidate must explain to be named on data without standard deviations
#: that agree with the model within the assumed noise (:func:`_strong`)
QUIET_EXPLAINED = 0.5


def _strong(cx, row) -> bool:
    """A candidate fitted to data without standard deviations that agree with the model within the
    *assumed* noise has the evidence to be named: it fits them to the noise-free floor, or it explains
    at least :data:`QUIET_EXPLAINED` of their misfit and lowers the BIC with the noise estimated from
    the residual (``n ln(chi2 / n)`` + its penalty, :func:`.search._evidence`) by ``min_evidence``
    below the model's. The assumed noise cannot decide there: noise-free data of a small effect sit
    far inside it. The share guards against naming noise: a one-strength candidate, even a patch
    chosen among hundreds, does not remove half of a misfit that is noise."""
    from .search import _evidence
    if row["null"]:
        return False
    if _at_floor(cx, row["chi2"]):
        return True
    if row["explained"] < QUIET_EXPLAINED:
        return False
    n = cx.n_obs
    start = n * math.log(max(float(cx.chi0), 1e-12 * max(cx.chi0, n)) / n)
    return _evidence(cx, dict(row, heldout=None))[0] <= start - cx.opt["min_evidence"]


def _more_effects(cx, st):
    """Further effects, then (two or more) exchange and elimination passes."""
    further_effects(cx, st)
    if len(st.keys) > 1:
        xnote = exchange(cx, st)
        bnote = eliminate(cx, st)
        st.note += xnote + bnote
        st.reset_model()


def discover(model: ParametricModel, data: ModalData, **options: Any) -> DiscoveryReport:
    with single_thread_blas():
        return _discover(model, data, **options)


discover.__doc__ = _discover.__doc__
discover.__wrapped__ = _discover


# ------------------------------------------------------------------ reports
def _cost(cx, exact=0):
    return dict(base_points=len(cx.all_points), solves=int(sum(p.n_solves for p in cx.all_points)),
                exact_evaluations=int(exact), seconds=float(time.perf_counter() - cx.t0))


def _report(cx, **kw):
    kw.setdefault("node_residuals", cx.node_res)
    kw.setdefault("chi2_critical", cx.crit)
    kw.setdefault("n_observations", cx.n_obs)
    kw.setdefault("fixed_dof_sensors", cx.on_fixed)
    kw.setdefault("chi2_before", cx.chi0)
    return DiscoveryReport(**kw)


def _agree_report(cx, searched=None):
    z = cx.zmax(cx.ev0)
    msg = (f"no missing effect: chi2 = {cx.chi0:.3g} <= {cx.crit:.3g} (the {100 * cx.opt['confidence']:g} % quantile "
           f"for {cx.n_obs} observations) and the largest frequency error is {z:.2g} sigma <= {cx.zcrit:.2g}: "
           f"the noise explains the gap")
    if searched is not None:
        msg += (f"; the data carry no standard deviations, so {searched} candidates were fitted as well: none "
                "has the evidence with the noise estimated from the residual")
    st, why = status(cx, cx.ev0)
    return _report(cx, effect=None, updated_model=cx.model, update_result=cx.base, candidates=(),
                   chi2_after=cx.chi0, message=msg + cx.fixed_note, verdict="no missing effect", agrees=True,
                   status=st, status_reason=why, cost=_cost(cx))


def _none_report(cx, msg, cands=()):
    """The report without an effect: not explained (where the residual is, the best candidates)."""
    nxt = "; ".join(f"{short(c['kind'], c['location'])} would explain {100 * max(0.0, c['explained']):.0f} %"
                    for c in list(cands)[:cx.opt["n_runner_up"]] if not c.get("null"))
    from .verdict import above
    verdict = (f"the data are not explained by one effect of the library ({above(cx, cx.ev0)}); the "
               f"residual concentrates at {top_nodes(cx.model, cx.node_res)}"
               + (f"; best candidates: {nxt}" if nxt else ""))
    st, why = status(cx, cx.ev0, timed_out=cx.out_of_time())
    return _report(cx, effect=None, updated_model=cx.model, update_result=cx.base, candidates=tuple(cands),
                   chi2_after=cx.chi0, message=msg + " " + verdict + "." + cx.fixed_note, verdict=verdict,
                   status=st, status_reason=why, cost=_cost(cx))


def _tie_report(cx, rows, fits, w, ties):
    verdict = tie_words(cx, rows, fits, w, ties)
    tied = tuple(rows[i] for i in [w] + list(ties))
    st, why = status(cx, cx.ev0, tie=True, timed_out=cx.out_of_time())
    return _report(cx, effect=None, updated_model=cx.model, update_result=cx.base, candidates=tuple(rows),
                   chi2_after=cx.chi0, message="not identifiable: " + verdict + "." + cx.fixed_note, verdict=verdict,
                   status=st, status_reason=why + f": {len(tied)} candidates, chi2 "
                   + ", ".join(f"{r['chi2']:.4g}" for r in tied[:6]) + f" (tie margin {cx.opt['tie_margin']:g}"
                   + (f"; no-effect critical chi2 {cx.crit:.4g})" if cx.has_std else ")"), ties=tied, cost=_cost(cx))


def _final_check(cx, st):
    """The model with the effects, evaluated on itself. On large models (reduced fits) a Gauss-Newton
    polish follows -- exact residuals of the built model, the joint reduced family's Jacobian --
    when the reduced fit was off by more than 1 % of chi2 (+ 0.1), or when noise-free data are not
    yet fitted to their floor."""
    from .verdict import _at_floor
    point, ev = st.current(cx)
    n_exact = 1
    chi = float(ev["chi2"])
    off = abs(chi - st.chi1) > 0.01 * st.chi1 + 0.1
    if not cx.point.dense and (off or (not cx.has_std and not _at_floor(cx, chi))):
        try:
            k = _polish(cx, st, ev)
            n_exact += k
            if k:
                point, ev = st.current(cx)
                st.note += f"; strengths polished on the model itself ({k} eigen-solutions)"
        except ERRORS:
            pass
    if not cx.point.dense and not _done(cx, float(ev["chi2"])) and not cx.out_of_time():
        try:
            got = _finish_region(cx, st, float(ev["chi2"]))
        except ERRORS:
            got = None
        if got is not None:
            n_exact += got
            point, ev = st.current(cx)
    st.chi1 = float(ev["chi2"])
    return point, ev, n_exact


def _done(cx, chi):
    """The fit is what the data determine: chi2 at its critical value (standard deviations), the
    noise-free floor without them."""
    return chi <= cx.crit if cx.has_std else _at_floor(cx, chi)


def _finish_region(cx, st, chi):
    """The element-level finish of the first regional effect on the built model
    (:func:`.finish.finish_region`); kept when it lowers the misfit, the region then renamed to the
    finished field's support (:func:`.finish.named_support`) at its mean change, the field kept in
    the model. Returns the eigen-solutions spent, or None when it does not apply."""
    from .finish import finish_region, named_support
    i = next((k for k, key in enumerate(st.keys) if key[0].startswith("regional") and key[3]), None)
    if i is None:
        return None
    kind, _, sfx, els = st.keys[i]
    vals = list(st.values)
    vals[i] = 0.0
    base, cands = compose(cx.model, st.keys, vals)
    others = [c.param for k, c in enumerate(cands) if k != i and c.n_params and c.param in base.parameters]
    got = finish_region(cx, base, kind, els, float(st.values[i]), others=others)
    if got is None:
        return None
    n = int(got["eigensolutions"])
    if not got["steps"]:
        st.chosen[0]["finish"] = _finish_text(got, chi, None)
        return n
    p, ev = point_at(cx, got["model"])
    n += 1
    if not float(ev["chi2"]) < chi:
        p.free_factorization()
        st.chosen[0]["finish"] = _finish_text(got, chi, float(ev["chi2"]))
        return n
    support = named_support(got["model"], got["x"], got["band"], float(st.values[i]))
    if support.size:
        from .geometry import element_sizes
        sz = element_sizes(cx.model)[support]
        st.keys[i] = (kind, tuple(int(e) for e in support), sfx, tuple(int(e) for e in support))
        st.values[i] = float(np.expm1(np.sum(sz * np.log1p(got["x"][support])) / sz.sum()))
    for k, c in enumerate(cands):                  # (the other strengths refitted with the region)
        rel = got["others"].get(c.param)
        p0 = base.parameters.get(c.param) if c.param else None
        if rel is not None and rel.size == 1 and p0 is not None and np.isclose(float(np.ravel(p0)[0]), st.values[k]):
            st.values[k] = float(st.values[k] * (1.0 + rel[0]))
    st.cur = got["model"]
    if st._point is not None:
        st._point[1].free_factorization()
    st._point = (st.cur, p, ev)
    st.note += "; " + _finish_text(got, chi, float(ev["chi2"]))
    st.chosen[0]["finish"] = _finish_text(got, chi, float(ev["chi2"]))
    return n


def _finish_text(got, chi, chi_after):
    """The element finish in words (for the message and the status reason)."""
    why = {"finished": "until the fit was finished", "no decrease": "until no shortened step lowered the misfit",
           "max_steps": "to its step cap", "time": "until max_seconds",
           "slow": "until 4 {}steps together lowered the misfit less than 10x".format(
               "damped " if all(h.get("damped") for h in got.get("history", [])[-4:]) else "")
           + _crawl_words(got)}[got["reason"]]
    head = (f"the region was finished element by element on the built model ({got['band'].size} elements: the "
            f"region and its facet rings; {got['steps']} Gauss-Newton step(s), {got['jacobians']} Jacobian(s)) "
            + why)
    if chi_after is None:
        return head + ": no step lowered the misfit"
    return head + f": chi2 {chi:.3g} -> {chi_after:.3g}" + ("" if chi_after < chi else " (not kept)")


def _crawl_words(got):
    """Why the finish crawled, in words: how far from linear its undamped steps were."""
    last = got.get("history", [])[-4:]
    ratio = [h["nonlinear"] for h in last if np.isfinite(h.get("nonlinear", np.nan))]
    if not ratio:
        return ""
    if not all(h.get("damped") for h in last):
        return " (its Gauss-Newton steps were accepted but each lowered the misfit little)"
    return (f" (the undamped Gauss-Newton steps missed their linear prediction by {np.median(ratio):.3g}x the "
            "residual they were to remove: the misfit left lies along directions the data barely see, where the "
            "modes are far from linear in the elements' parameters)")


def _polish(cx, st, ev, n_steps=3):
    """Gauss-Newton steps in the effects' search variables: exact residual of the built model (a base
    point each: the last one serves the report), the Jacobian of the joint reduced family (forward
    differences). Changes ``st`` when a step lowers chi2; returns the number of exact evaluations."""
    from .effects import _joint_make
    from .verdict import _at_floor
    _, probe = compose(cx.model, st.keys, st.values)
    free = [i for i, c in enumerate(probe) if c.n_params]
    if not free:
        return 0
    make = _joint_make(cx, st.keys)
    e, k = ev, 0
    for _ in range(n_steps):
        vals = list(st.values)
        x = np.array([probe[i].var(vals[i]) for i in free])
        r0 = cx.misfit.evaluate(make(vals))["res"]
        cols = []
        for a, i in enumerate(free):
            h = 1e-5 * (probe[i].hi - probe[i].lo)
            v1 = list(vals)
            v1[i] = probe[i].value(x[a] + h)
            cols.append((cx.misfit.evaluate(make(v1))["res"] - r0) / h)
        lo, hi = [probe[i].lo for i in free], [probe[i].hi for i in free]
        dx, _ = bounded_step(np.column_stack(cols), e["res"], x, lo, hi, rcond=1e-12)
        xn = np.clip(x + dx, lo, hi)
        for a, i in enumerate(free):
            st.values[i] = probe[i].value(float(xn[a]))
        st.reset_model()
        _, en = st.current(cx)
        k += 1
        if en["chi2"] >= e["chi2"]:
            st.values = vals                      # (back: the step did not help)
            st.reset_model()
            k += 1
            st.current(cx)
            break
        slow = en["chi2"] > 0.5 * e["chi2"]        # (a model error, not the reduced fit's: stop)
        e = en
        if cx.has_std or slow or _at_floor(cx, float(e["chi2"])):
            break
    return k


def _effect_report(cx, st, rows, how, n_screened):
    """(6) The updated model, its correlation, the effects in words and the gap before / after."""
    model = cx.model
    point, ev, n_exact = _final_check(cx, st)
    _, cands = compose(model, st.keys, st.values)
    final = st.cur
    res = correlation(final, cx.data, point)
    params, changes = _changes(model, final, cands)
    res = dataclasses.replace(res, initial_model=model, parameters=params or list(res.parameters),
                              changes=changes, method="discover", message=f"discover: {st.note}")
    res = _with_before(res, cx.base)
    explained = float(np.clip((cx.chi0 - st.chi1) / cx.gap, 0.0, 1.0))
    effects = _effects_of(cx, cands, st.values, st.chi1, rows, st.all_rows)
    node_res = st.node_scores if st.node_scores is not None else cx.node_res
    if final.ndofs <= 500:
        node_res = node_residuals(final, res=res)
    verdict = effect_words(cx, effects, ev, explained, rows, node_res, final)
    if st.group:
        verdict += ("; the data cannot tell it from " + ", ".join(short(r["kind"], r["location"]) for r in st.group)
                    + " next to it")
    capped = len(st.keys) >= cx.opt["max_effects"]
    k = sum(1 for c in cands if c.n_params)
    code, why = status(cx, ev, capped=capped, timed_out=cx.out_of_time(), k=k)
    if code == "stalled" and st.chosen[0].get("finish"):
        why += "; " + st.chosen[0]["finish"]
    msg = (verdict + f". Chosen by {how} among {n_screened} screened candidates; chi2 {cx.chi0:.3g} -> "
           f"{st.chi1:.3g} (no-effect threshold {cx.crit:.3g}), {st.note}{_heldout_text(st)}; runner-up: "
           + (f"{short(rows[1]['kind'], rows[1]['location'])} (BIC {rows[1]['bic']:.3g} vs {rows[0]['bic']:.3g})"
              if len(rows) > 1 else "none") + _equivalent_text(effects) + "." + cx.fixed_note)
    return _report(cx, effect=effects[0], updated_model=final, update_result=res, candidates=tuple(st.all_rows),
                   node_residuals=node_res, chi2_after=st.chi1, message=msg, effects=tuple(effects),
                   explained=explained, verdict=verdict, agrees=False, status=code, status_reason=why,
                   ties=tuple(st.group), cost=_cost(cx, n_exact))


def _heldout_text(st):
    if st.chosen[0].get("heldout") is None or len(st.keys) != 1:
        return ""
    hf = np.abs(np.asarray(st.chosen[0].get("heldout_frequency_error", [np.nan]), dtype=float))
    if not np.any(np.isfinite(hf)):
        return ""
    return (f"; held-out modes: chi2 {st.chosen[0]['heldout']:.3g}, largest predicted frequency error "
            f"{100 * np.nanmax(hf):.3g} %")


def _equivalent_text(effects):
    eq = [EQUIVALENT[e.kind] for e in effects if e.kind in EQUIVALENT]
    return f"; equivalently (modal data cannot tell them apart): {', '.join(eq)}" if eq else ""


def _with_before(res, base):
    """``res`` with its *before* fields taken from ``base`` (the analytical model's correlation)."""
    return dataclasses.replace(res, before=base.before)


def _effects_of(cx, cands, values, chi1, rows, all_rows):
    """The Effect objects (words, magnitude, runners-up) of the chosen candidates."""
    n = cx.opt["n_runner_up"]
    out = []
    for k, (c, v) in enumerate(zip(cands, values)):
        mag = -1.0 if c.kind == "missing_member" else float(v)
        desc, unit = describe(c.kind, c.location, mag, cx.model, cx.units, c.meta, c.elements)
        src = rows if k == 0 else [x for x in all_rows if x.get("effect") == k + 1]
        runners = tuple(dict(kind=x["kind"], location=list(x["location"]), bic=float(x["bic"]),
                             explained=float(x["explained"]),
                             heldout=None if x.get("heldout") is None else float(x["heldout"]))
                        for x in src[1:1 + n])
        out.append(Effect(kind=c.kind, location=tuple(c.location), magnitude=mag, units=unit, description=desc,
                          score=float(max(0.0, 1.0 - chi1 / cx.chi0)), parameter=c.param, runner_up=runners))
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
                nz = src0[c.param] != 0
                ch = np.where(nz, src1[c.param] / np.where(nz, src0[c.param], 1) - 1, 0.0)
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

