"""Modal-property updating: fit frequencies and sensor shapes directly (``update(method="modal")``).

SB-EBE minimizes modal *force* residuals ||(K - w^2 M) v||. On real test data with few, global
parameters (substructure factors, support springs) that objective can prefer a softer model
(it shrinks with K) and remove supports altogether, creating mechanisms: measured on the SMU
pedestrian bridge, J fell from 13.4 to 8.6 by softening every part by 20 %. The classical
alternative, used by SMU and most commercial updating tools, fits the modal properties:

    r = [ w_f,i (lambda_a,i - lambda_m,i) / lambda_m,i ,
          w_s,i (c_i psi_a,i - psi_m,i) / ||psi_m,i|| ]        (c_i: best scale of psi_a onto psi_m)

over measured modes i paired by MAC (tracked from iteration to iteration), solved by bounded
Levenberg-Marquardt with the exact Jacobian from the element sensitivities (Fox eigenvalue and
Nelson-adjoint shape derivatives, :mod:`skfem_update.linalg.sensitivity`): per iteration one
eigen-solution and one sparse factorization per paired mode, whatever the number of parameters.

Weights (``weights="std"``): with measured standard deviations the residuals are whitened (w_f,i = f_i / (2 s_f,i),
the std of the relative eigenvalue; w_s,ij = ||psi_m,i|| / s_ij with s floored at 0.1 x its median
because normalization entries have s = 0). Otherwise (default) w_f = 1 and w_s = ``shape_weight``:
the user states the trade-off between frequencies and shapes.
The first-order covariance of the relative parameter changes is (J^T J)^+ of the whitened
Jacobian at the last linearization point (computed when the data carry both frequency and shape
standard deviations). It ignores the bounds: a parameter resting on a bound reports the spread of
the unconstrained linearization, and with "modal-greedy" the unselected parameters report 0
(the covariance is conditional on the selection).

Every LM fit here with exact Jacobians corrects a rejected step once for the curvature of the residual before the
damping grows (``second_order``, :func:`~skfem_update.optimize.solvers.levenberg_marquardt`): many
sloppy parameters (a storey factor per storey) fitted to few modes leave a curved valley along
which plain LM only crawls. With both standard deviations the fit of all parameters stops at the
discrepancy principle (:func:`_within_noise`): once chi2 is at most the number of observations,
further iterations fit the noise.

With a scheduler (``update(..., scheduler=client)``) the Nelson adjoint of each paired mode in
every Jacobian is one task (:meth:`skfem_update.linalg.sensitivity.ModalLinearization.adjoints`),
and "modal-greedy" fits its (up to 3) candidates of a round as one task each, the worker taking
their Jacobians in place. The eigen-solution of each evaluation stays in this process: one
shift-invert Lanczos run gives all modes at once, it is not per-mode work.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Callable

import numpy as np

from ..objective import ModalPropertyResidual
from ..linalg.threads import limited_threads
from ..optimize.selection import bic, bic_need
from ..optimize.solvers import levenberg_marquardt, projected_gains
from ..weights import default_modal_weighting, modal_residual_weights

if TYPE_CHECKING:
    from dask.distributed import Client
    from tqdm import tqdm
    from ..data.modal import ModalData
    from ..parameters import ParameterSpace
    from ..problem import UpdateProblem
    from ..result import UpdateResult

__all__ = ["run", "fit_modal_properties"]

def fit_modal_properties(ps: ParameterSpace, data: ModalData, rows: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                         mass: bool, max_iter: int = 50, tol: float = 1e-10, shape_weight: float = 1.0,
                         bar: tqdm | None = None, use_std: bool = False, sparse: bool = False,
                         max_terms: int | None = None, scheduler: str | Client | None = None,
                         expired: Callable[[], bool] | None = None) -> dict:
    """Bounded Levenberg-Marquardt (:func:`skfem_update.optimize.solvers.levenberg_marquardt`) on the
    modal-property residual (:class:`skfem_update.objective.ModalPropertyResidual`): all parameters,
    or a sparse greedy selection with ``sparse=True``. Returns a dict with x, history, converged,
    message, covariance, model, shapes (free DOF, paired, per measured flexible mode), selected,
    start_pairing. ``expired``: a callable, True when the time budget is spent.

    The measured modes are paired with the start model's by MAC at the sensors and then tracked.
    When that fit stops short of what the data determine and pairing by frequency
    (:func:`~skfem_update.correlation.pair_by_frequency`) would pair the start differently, the fit
    is repeated from the frequency pairing and the smaller misfit kept: a few sensors on a structure
    with close modes cannot tell its modes apart, and the assignment of largest MAC can then pair a
    measured mode with a model mode far from its frequency, a start from which the fit does not
    recover."""
    wf, ws = modal_residual_weights(data, shape_weight, use_std)
    args = (lo, hi, max_iter, tol, bar, sparse, max_terms, use_std, expired)
    with limited_threads(ps.model.ndofs):
        obj = ModalPropertyResidual(ps, data, rows, mass, wf, ws, scheduler=scheduler)
        fit = _fit_from_start(obj, *args)
        if fit["frequency_pairing_differs"] and not _at_data_level(fit, use_std) and \
                not (expired is not None and expired()):
            alt_obj = ModalPropertyResidual(ps, data, rows, mass, wf, ws, scheduler=scheduler)
            alt_obj.start_pairing = "frequency"
            alt = _fit_from_start(alt_obj, *args)
            for c in ("n_eigensolutions", "n_factorizations"):   # the cost of both fits is the cost
                setattr(alt_obj, c, getattr(alt_obj, c, 0) + getattr(obj, c, 0))
                setattr(obj, c, getattr(alt_obj, c))
            if alt["out"]["cost"] < fit["out"]["cost"]:
                fit, obj = alt, alt_obj
        _repair(obj, fit, lo, hi, max_iter, tol, expired)
        if sparse and use_std and not _at_data_level(fit, True) and not (expired is not None and expired()):
            fit["selected"], fit["out"] = _far_from_noise(obj, fit["selected"], fit["out"], lo, hi, max_iter, tol,
                                                          fit["history"], fit["start"], expired)
    out = fit["out"]
    p = out["point"]
    return dict(x=p.x, history=fit["history"], converged=out["converged"], message=out["message"],
                covariance=_covariance(data, obj, out["J"], out["cols"]), model=p.model, shapes=p.shapes,
                weights=(wf, ws), selected=fit["selected"], objective=obj, start_pairing=obj.start_pairing)


def _fit_from_start(obj, lo, hi, max_iter, tol, bar, sparse, max_terms, use_std, expired) -> dict:
    """One fit of ``obj`` from x = 0: dict(out (the LM / selection state), history, selected, start,
    frequency_pairing_differs)."""
    ps = obj.ps
    x = np.zeros(ps.size)
    history = [dict(iteration=0, residual=None, corrected=[], seconds={}, step=0.0, _x=x.copy())]
    selected = []
    start = obj.at(x)
    history[0]["residual"] = float(np.sqrt(start.cost))
    differs = obj.start_pairing == "mac" and _frequency_pairing_differs(obj, start)
    if sparse:
        out, selected = _greedy_modal(obj, lo, hi, max_iter, tol, history, max_terms, start, use_std, expired)
    else:
        out = levenberg_marquardt(obj, x, np.arange(ps.size), lo, hi, max_iter, tol, history, bar, start,
                                  expired=expired, second_order=True, enough=_within_noise(obj))
    return dict(out=out, history=history, selected=selected, start=start, frequency_pairing_differs=differs)


def _repair(obj: ModalPropertyResidual, fit: dict, lo: np.ndarray, hi: np.ndarray, max_iter: int, tol: float,
            expired: Callable[[], bool] | None) -> None:
    """Pair the fitted model's modes afresh (MAC at the sensors) and, when that pairing explains the
    data better than the one tracked from the start, refit the same parameters from it (in place).

    Tracking keeps the pairing continuous between iterates, but a pairing that was wrong at the start
    stays wrong: at the solution the model is near the data and the fresh pairing is the reliable one."""
    out = fit["out"]
    cols = np.asarray(out["cols"], dtype=np.int64)
    for _ in range(3):
        if cols.size == 0 or (expired is not None and expired()):
            return
        kept, obj.start_pairing = obj.start_pairing, "mac"
        try:
            fresh = obj.at(out["point"].x)
        except ValueError:
            return
        finally:
            obj.start_pairing = kept
        if not fresh.cost < (1.0 - 1e-9) * out["cost"]:
            return
        again = levenberg_marquardt(obj, fresh.x.copy(), cols, lo, hi, max_iter, tol, None, start=fresh,
                                    expired=expired, second_order=True)
        fit["out"] = out = again if again["cost"] <= fresh.cost else dict(out, point=fresh, x=fresh.x,
                                                                        cost=fresh.cost, J=None)
        fit["history"].append(dict(iteration=len(fit["history"]), residual=float(np.sqrt(out["cost"])),
                                   corrected=[obj.ps.label(q) for q in cols], _x=out["x"].copy(), seconds={},
                                   step=0.0))


def _within_noise(obj: ModalPropertyResidual) -> Callable | None:
    """The discrepancy principle of a fit of all parameters to data with standard deviations: a
    test, True once the chi2 of a point (its residual whitened by the measured std, whatever weights
    the fit uses) is at most the number of observations, the chi2 the truth itself is expected to
    leave. Iterating further fits the noise (Hanke's regularizing Levenberg-Marquardt); None
    without both standard deviations."""
    data = obj.data
    if data.frequency_std is None or data.shape_std is None:
        return None
    flex = obj.flex
    wf_s, ws_s = modal_residual_weights(data, use_std=True)
    w_used = np.concatenate([obj.wf[flex]] + [obj.ws[:, i] for i in flex])
    ratio = np.concatenate([wf_s[flex]] + [ws_s[:, i] for i in flex]) / np.where(w_used > 0, w_used, 1.0)
    n_obs = flex.size * data.n_measured             # r frequencies + r (n_M - 1) shape numbers
    return lambda p: float(np.sum((ratio * p.r) ** 2)) <= n_obs


def _at_data_level(fit: dict, whitened: bool) -> bool:
    """Whether a fit reached what the data determine: chi2 at its critical value (whitened), or the
    residual at the noise-free floor of the start (:mod:`skfem_update.status`)."""
    from ..status import FLOOR, critical_chi2

    cost, cost0 = fit["out"]["cost"], fit["start"].cost
    if whitened:
        k = len(fit["selected"]) if fit["selected"] else fit["start"].x.size
        return cost <= critical_chi2(fit["start"].r.size, k)
    return cost <= FLOOR ** 2 * cost0


def _pairings_differ(obj: ModalPropertyResidual, start) -> bool:
    """Whether the start pairs differently by MAC and by frequency: true for an objective started
    from the frequency pairing (it exists because they differ), and when the start's solution is no
    longer kept (it cannot be compared)."""
    return obj.start_pairing != "mac" or obj.kept(start.model) is None or _frequency_pairing_differs(obj, start)


def _frequency_pairing_differs(obj: ModalPropertyResidual, start) -> bool:
    """Whether pairing the start model's modes by frequency differs from its MAC pairing."""
    from ..objective import paired_modes

    kept = obj.kept(start.model)
    if kept is None:
        return False
    m, lam_all, V, j = kept
    f = np.sqrt(np.maximum(lam_all, 0.0)) / (2 * np.pi)
    try:
        j_f = paired_modes(f, V, obj.data, obj.rows, by="frequency")[2]
    except ValueError:
        return False
    return not np.array_equal(j_f, j)


def _covariance(data, obj, J, cols):
    """First-order covariance of the relative changes: (J^T J)^+ of the Jacobian whitened with the
    measured std (whatever weights the fit used); None without both stds or a Jacobian."""
    if J is None or data.frequency_std is None or data.shape_std is None:
        return None
    if cols.size < obj.size:
        Jf = np.zeros((J.shape[0], obj.size))
        Jf[:, cols] = J
        J = Jf
    flex = obj.flex
    wf_s, ws_s = modal_residual_weights(data, use_std=True)
    w_used = np.concatenate([obj.wf[flex]] + [obj.ws[:, i] for i in flex])
    w_std = np.concatenate([wf_s[flex]] + [ws_s[:, i] for i in flex])
    Jw = J * (w_std / np.where(w_used > 0, w_used, 1.0))[:, None]
    return np.linalg.pinv(Jw.T @ Jw)


#: Levenberg-Marquardt iterations of a candidate's screening fit in "modal-greedy": enough to rank
#: the (up to 3) candidates of a round; the chosen one's fit is then finished.
TRIAL_ITER = 8


def _greedy_modal(obj, lo, hi, max_iter, tol, history, max_terms, start, whitened, expired=None):
    """Forward selection on the modal-property residual: add the parameter with the largest
    linearized decrease (:func:`~skfem_update.optimize.solvers.projected_gains`), refit the set by LM, keep
    it while the decrease is significant by the BIC (:func:`~skfem_update.optimize.selection.bic_need`,
    two numbers per selection: value and location; N residuals): with whitened residuals (measured
    std) a decrease must exceed 2 ln(N); otherwise the noise variance is estimated from the residual
    (N ln(RSS/N) + k ln N). Then exchanges (:func:`_exchange`), when the selection is within the
    noise (whitened, chi2 at most its critical value) and the forward stop was a near miss (the best
    rejected candidate lowered chi2 by at least ``NEAR_MISS`` of its price): the exchanges decide
    between sets that fit the data, one member short or one misplaced, which shows as a further
    member that almost pays; a selection far from the noise is short for another reason, and each
    exchange costs a forward selection. Then backward elimination (:func:`_prune`)."""
    from ..status import critical_chi2

    N = start.r.size
    max_terms = max_terms or max(1, N // 4)
    state = dict(point=start, x=start.x, cost=start.cost, J=None, cols=np.zeros(0, dtype=np.int64),
                 converged=True, message="no parameter lowers the misfit significantly")
    args = (lo, hi, max_iter, tol, max_terms, whitened, expired)
    S, state = _forward(obj, [], state, (), history, start.cost, *args)
    n_obs = N - N // (1 + obj.data.n_measured)
    if whitened and state["cost"] <= critical_chi2(n_obs, 2 * len(S)) and state.get("near_miss", 0.0) >= NEAR_MISS:
        S, state = _exchange(obj, S, state, history, start.cost, *args)
    S, state = _prune(obj, S, state, lo, hi, max_iter, tol, whitened, history, expired)
    state["converged"] = True
    return state, S


def _far_from_noise(obj, S, state, lo, hi, max_iter, tol, history, start, expired):
    """A whitened selection that stopped far from the noise (chi2 above its critical value, from
    either pairing of the start, repaired), retried from the frequencies-first weighting
    (:func:`~skfem_update.weights.default_modal_weighting`), which far from the data is the smooth
    part of the misfit: the fit of all parameters (:func:`_from_full_fit`, on a model with no more
    parameters than observations), and the sparse selection
    (:func:`_from_frequency_selection`: it also serves models with more parameters than observations,
    and finds members the fit of all of them smears, as on the portal of
    ``benchmarks/heldout_skeletal.py frame`` seed 1).
    The one of lowest BIC (the selection's own, two numbers per parameter) replaces ``S`` when it
    is lower than ``S``'s. Both run: a fit of all parameters can reach the noise with most of them
    changed (a 3D frame seen by 12 ux sensors: 33 of 42 members, chi2 39) where the sparse selection
    reaches it with the two that changed. Returns (S, state)."""
    N = state["point"].r.size
    score = lambda S_, st: float(bic(max(st["cost"], 0.0), N, 2 * len(S_), 1.0))    # noqa: E731
    n_obs = N - obj.flex.size                                  # less one shape scale per mode
    tries = ([_from_full_fit] if obj.ps.size <= n_obs else []) + [_from_frequency_selection]
    best = (S, state)
    for retry in tries:
        if expired is not None and expired():
            break
        S2, st2 = retry(obj, S, state, lo, hi, max_iter, tol, history, start, expired)
        if st2 is not state and score(S2, st2) < score(*best):
            best = (S2, st2)
    if best[1] is not state:
        history.append(dict(iteration=len(history), residual=np.sqrt(best[1]["cost"]),
                            corrected=[obj.ps.label(q) for q in best[0]], _x=best[1]["x"].copy(), seconds={},
                            step=0.0))
    return best


def _from_frequency_selection(obj, S, state, lo, hi, max_iter, tol, history, start, expired):
    """The sparse selection on the misfit weighted frequencies first (unwhitened, the noise variance
    estimated from the residual), from the MAC and from the frequency pairing of the start; its
    set refitted whitened, extended by the whitened forward selection and pruned by its BIC. The
    eigenvalues are smooth in the parameters where the shapes at a few sensors that barely tell
    close modes apart are not, so far from the data the frequencies choose the members the shapes
    then confirm. Returns (S, state) of the lowest BIC (two numbers per parameter), or the given ones."""
    N = state["point"].r.size
    score = lambda S_, st: float(bic(max(st["cost"], 0.0), N, 2 * len(S_), 1.0))    # noqa: E731
    wf, ws = modal_residual_weights(obj.data, default_modal_weighting(obj.data), use_std=False)
    differs = _pairings_differ(obj, start)
    best = (S, state)
    for pairing in ("mac", "frequency") if differs else ("mac",):
        first = ModalPropertyResidual(obj.ps, obj.data, obj.rows, obj.mass, wf, ws, scheduler=obj.scheduler)
        first.start_pairing = pairing
        try:
            st, S1 = _greedy_modal(first, lo, hi, max_iter, tol, [], None, first.at(np.zeros(obj.ps.size)), False,
                                   expired)
            if not S1:
                continue
            p = obj.at(st["x"].copy())
            fit = levenberg_marquardt(obj, p.x.copy(), S1, lo, hi, max_iter, tol, None, start=p, expired=expired,
                                      second_order=True)
            S2, st2 = _forward(obj, S1, dict(fit, message=""), (), [], start.cost, lo, hi, max_iter, tol,
                               max(1, N // 4), True, expired)
            S2, st2 = _prune(obj, S2, st2, lo, hi, max_iter, tol, True, [], expired)
        except ValueError:                   # the fit lost a measured mode's partner
            continue
        finally:
            for c in _COUNTERS:
                setattr(obj, c, getattr(obj, c, 0) + getattr(first, c, 0))
        if score(S2, st2) < score(*best):
            st2["message"] = (f"the forward selection stopped at chi2 {state['cost']:.4g} ({state['message']}); the "
                              f"selection weighted frequencies first (from the {pairing} pairing), refitted "
                              f"whitened and pruned by BIC to {len(S2)}, reached chi2 {st2['cost']:.4g}")
            best = (S2, st2)
    return best


def _from_full_fit(obj, S, state, lo, hi, max_iter, tol, history, start, expired):
    """The selection from a fit of all parameters, when the forward selection (from either pairing
    of the start, repaired) stopped far from the noise (chi2 above its critical value) on a model
    with no more parameters than observations.

    Forward selection decides each member on the linearization at the present point; far from the
    data (large changes, a few sensors that barely tell the close modes apart) the whitened misfit,
    dominated by the shapes, is multimodal, and the first choices can lead into a basin the later
    ones cannot leave. The fit of all parameters together, weighted frequencies first
    (:func:`~skfem_update.weights.default_modal_weighting`: the eigenvalues are smooth in the
    parameters, the shapes at a few sensors are not), moves every member at once towards the data;
    from there the whitened fit of all parameters is finished and pruned by the same BIC
    (:func:`_prune`). The pruned set replaces ``S`` when its BIC is lower. Returns (S, state)."""
    N = state["point"].r.size
    score = lambda S_, st: float(bic(max(st["cost"], 0.0), N, 2 * len(S_), 1.0))    # noqa: E731
    everything = np.arange(obj.ps.size)
    p0 = _frequencies_first(obj, lo, hi, max_iter, tol, start, expired)
    if p0 is None:
        return S, state
    full = levenberg_marquardt(obj, p0.x.copy(), everything, lo, hi, max_iter, tol, None, start=p0,
                               expired=expired, second_order=True, enough=_within_noise(obj))
    S2, st2 = _prune(obj, [int(q) for q in everything], full, lo, hi, max_iter, tol, True, [], expired)
    if not score(S2, st2) < score(S, state):
        return S, state
    st2["message"] = (f"the forward selection stopped at chi2 {state['cost']:.4g} ({state['message']}); the fit of "
                      f"all {obj.ps.size} parameters (frequencies first, then whitened), pruned by BIC to "
                      f"{len(S2)}, reached chi2 {st2['cost']:.4g}")
    return S2, st2


def _forward(obj, S, state, excluded, history, cost0, lo, hi, max_iter, tol, max_terms, whitened, expired):
    """Forward selection from the set ``S`` fitted in ``state``, never choosing a parameter of
    ``excluded``: each round screens the three largest linearized gains by chord LM fits, finishes
    the best with exact Jacobians and keeps it while its decrease pays its BIC price. Returns (S, state)."""
    ps = obj.ps
    S, N = list(S), state["point"].r.size
    everything = np.arange(ps.size)
    while len(S) < max_terms:
        if expired is not None and expired():
            state["message"] = "time limit reached"
            break
        p = state["point"]
        J_all = np.asarray(obj.jacobian_at(p, everything))
        gain = projected_gains(J_all, p.r, S)
        gain[list(excluded)] = -1.0
        ks = [int(k) for k in np.argsort(gain)[::-1][:3] if gain[k] > 0]
        if not ks:
            break
        trials = _candidate_fits(obj, p, S, ks, lo, hi, min(max_iter, TRIAL_ITER), tol, J_all, expired)
        k, trial = min(zip(ks, trials, strict=True), key=lambda kt: kt[1]["cost"])
        if max_iter > TRIAL_ITER:     # the chosen candidate's fit, finished with exact Jacobians
            trial = levenberg_marquardt(obj, trial["x"].copy(), S + [k], lo, hi, max_iter - TRIAL_ITER, tol, None,
                                        start=trial["point"], expired=expired, second_order=True)
        drop = state["cost"] - trial["cost"]
        # a selected parameter pays for two numbers, its value and which candidate it is (BIC on chi2)
        # (whitened: chi2, unit variance; otherwise the variance is estimated from the residual)
        need = bic_need(state["cost"], N, 2.0, sigma2=1.0 if whitened else None)
        if not drop > need:
            state["near_miss"] = float(drop / need) if need > 0 else 0.0
            state["message"] = (f"adding {ps.label(k)} lowers the misfit by {drop:.3g} only "
                                f"(BIC{'' if whitened else ', noise variance estimated from the residual'}): stop")
            break
        S.append(k)
        state = trial
        history.append(dict(iteration=len(history), residual=np.sqrt(state["cost"]),
                            corrected=[ps.label(q) for q in S], _x=state["x"].copy(), seconds={}, step=0.0))
        if state["cost"] <= tol * cost0:
            state["message"] = "misfit below tol * initial"
            break
    return S, state


def _frequencies_first(obj, lo, hi, max_iter, tol, start, expired):
    """The point of a fit of all parameters weighted frequencies first, from the MAC pairing of the
    start and, when it differs, from the frequency pairing (the one of lower whitened misfit), each
    stopped at the discrepancy principle; None when every such fit lost a measured mode's partner."""
    wf, ws = modal_residual_weights(obj.data, default_modal_weighting(obj.data), use_std=False)
    differs = _pairings_differ(obj, start)
    pairings = ("mac", "frequency") if differs else ("mac",)
    best = None
    for pairing in pairings:
        first = ModalPropertyResidual(obj.ps, obj.data, obj.rows, obj.mass, wf, ws, scheduler=obj.scheduler)
        first.start_pairing = pairing
        try:
            ff = levenberg_marquardt(first, np.zeros(obj.ps.size), np.arange(obj.ps.size), lo, hi, max_iter, tol,
                                     None, expired=expired, second_order=True, enough=_within_noise(first))
            p = obj.at(ff["x"].copy())
        except ValueError:                   # the fit lost a measured mode's partner
            p = None
        finally:
            for c in _COUNTERS:
                setattr(obj, c, getattr(obj, c, 0) + getattr(first, c, 0))
        if p is not None and (best is None or p.cost < best.cost):
            best = p
    return best


#: at most this many exchanges are taken after a forward selection
MAX_EXCHANGES = 6
#: exchanges are tried when the forward selection's last rejected candidate lowered the misfit by
#: at least this fraction of its BIC price (the probes' one-member-short cases: 0.90 and 0.95)
NEAR_MISS = 0.5


def _exchange(obj, S, state, history, cost0, lo, hi, max_iter, tol, max_terms, whitened, expired):
    """Sequential replacement after the forward selection. The forward path is decided by the
    linearization at each round: a first choice that explains the first-order effect of two
    parameters (a member between two changed ones) makes each of them, added alone, too small to
    pay, and forward selection cannot take it back. So each selected parameter (smallest |change|
    first) is taken out, the others refitted, and the forward selection run again from there
    without it; the new set replaces ``S`` when its BIC (the forward selection's price, two
    numbers per parameter) is lower. Repeated until no exchange pays. Returns (S, state)."""
    N = state["point"].r.size
    sigma2 = 1.0 if whitened else None
    score = lambda S_, st: float(bic(max(st["cost"], 0.0), N, 2 * len(S_), sigma2))    # noqa: E731
    seen = {frozenset(S)}
    for _ in range(MAX_EXCHANGES):
        better = None
        for s in sorted(S, key=lambda q: abs(state["x"][q])):
            if expired is not None and expired():
                return S, state
            rest = [q for q in S if q != s]
            x0 = state["x"].copy()
            x0[s] = 0.0
            base = obj.at(x0, near=state["point"])
            base = (levenberg_marquardt(obj, x0, rest, lo, hi, max_iter, tol, None, start=base, expired=expired,
                                        second_order=True) if rest else
                    dict(state, point=base, x=base.x, cost=base.cost, J=None, cols=np.zeros(0, dtype=np.int64)))
            S2, st2 = _forward(obj, rest, dict(base, message=""), (s,), [], cost0, lo, hi, max_iter, tol, max_terms,
                               whitened, expired)
            if frozenset(S2) not in seen and score(S2, st2) < score(S, state):
                better = (s, S2, st2)
                break
            seen.add(frozenset(S2))
        if better is None:
            break
        s, S2, st2 = better
        seen.add(frozenset(S2))
        gone, new = obj.ps.label(s), [obj.ps.label(q) for q in S2 if q not in S]
        st2["message"] = (state["message"] + f"; exchanged {gone} for {', '.join(new) or 'nothing'} "
                          "(lower BIC)")
        S, state = S2, st2
        history.append(dict(iteration=len(history), residual=np.sqrt(state["cost"]),
                            corrected=[obj.ps.label(q) for q in S], _x=state["x"].copy(), seconds={}, step=0.0))
    return S, state


#: backward elimination first tries the largest changes alone when the selection has at most this
#: many parameters (:func:`_largest_alone`)
PRUNE_LARGEST_MAX = 8


def _largest_alone(obj, S, state, lo, hi, max_iter, tol, whitened, expired):
    """The selection cut to its ``m`` largest |changes| (m = 1, 2, ...), each refitted from their
    present values with the rest at 0: the first cut whose BIC (two numbers per parameter) is lower
    than the selection's, or the selection itself. Returns (S, state, dropped labels).

    Small members that compensate a misfit of the large ones form a local minimum: removing one of
    them and refitting the others from where they are stays in its basin (a 3D frame seen by 12 ux
    sensors: a member at -0.41 and four at 0.1-0.19, chi2 83, where that member with one other
    reaches chi2 65), and a fit from the start model goes elsewhere (the sensors do not tell the
    close modes apart there). Cutting all the small ones at once leaves the large ones near their values."""
    N = state["point"].r.size
    sigma2 = 1.0 if whitened else None
    score = lambda S_, st: float(bic(max(st["cost"], 0.0), N, 2 * len(S_), sigma2))    # noqa: E731
    order = sorted(S, key=lambda q: -abs(state["x"][q]))
    for m in range(1, len(S) - 1):
        if expired is not None and expired():
            break
        top = order[:m]
        x0 = np.zeros_like(state["x"])
        x0[top] = state["x"][top]
        fit = None
        for near in (state["point"], None):        # modes tracked from the selection, and paired afresh
            kept, obj.start_pairing = obj.start_pairing, ("mac" if near is None else obj.start_pairing)
            try:
                p0 = obj.at(x0, near=near)
            except ValueError:                   # the fit lost a measured mode's partner
                continue
            finally:
                obj.start_pairing = kept
            try:
                f = levenberg_marquardt(obj, x0.copy(), top, lo, hi, max_iter, tol, None, start=p0, expired=expired,
                                        second_order=True)
            except ValueError:
                continue
            if fit is None or f["cost"] < fit["cost"]:
                fit = f
        if fit is None:
            continue
        if score(top, fit) < score(S, state):
            return top, fit, [obj.ps.label(q) for q in order[m:]]
    return S, state, []


def _prune(obj, S, state, lo, hi, max_iter, tol, whitened, history, expired):
    """Backward elimination after the forward selection: a parameter chosen early (on the
    linearization at the start) can be made redundant by later ones. The selected parameters are
    tried in the order of their |change|; one whose removal, the others refitted, raises the misfit by
    less than it pays for (the same BIC as its selection) is dropped; the first that
    stays ends the pass (larger changes explain more). Returns (S, state)."""
    N = state["point"].r.size
    message = state["message"]
    dropped = []
    if 2 < len(S) <= PRUNE_LARGEST_MAX:
        S, state, dropped = _largest_alone(obj, S, state, lo, hi, max_iter, tol, whitened, expired)
    while len(S) > 1 and not (expired is not None and expired()):
        k = min(S, key=lambda q: abs(state["x"][q]))
        rest = [q for q in S if q != k]
        x0 = state["x"].copy()
        x0[k] = 0.0
        p0 = obj.at(x0, near=state["point"])
        fit = levenberg_marquardt(obj, x0, rest, lo, hi, max_iter, tol, None, start=p0, expired=expired,
                                  second_order=True)
        rise = fit["cost"] - state["cost"]
        need = bic_need(fit["cost"], N, 2.0, sigma2=1.0 if whitened else None)
        if not rise < need:
            break
        S, state = rest, fit
        dropped.append(obj.ps.label(k))
        history.append(dict(iteration=len(history), residual=np.sqrt(state["cost"]),
                            corrected=[obj.ps.label(q) for q in S], _x=state["x"].copy(), seconds={}, step=0.0))
    state["message"] = message + (f"; dropped {', '.join(dropped)} (made redundant by the later choices)"
                                  if dropped else "")
    return S, state


#: the objective's cost counters that candidate fits run on a worker report back
_COUNTERS = ("n_eigensolutions", "n_factorizations")


class _Chord:
    """The objective with its Jacobian frozen at the selection round's point (``J_all``): the
    screening fits of a round's candidates take eigen-solutions only (chord steps); the chosen
    candidate is then finished with exact Jacobians."""

    def __init__(self, obj, J_all):
        self.obj, self.J_all, self.ps = obj, J_all, obj.ps

    def at(self, x, near=None):
        return self.obj.at(x, near)

    def jacobian_at(self, point, cols=None):
        return self.J_all if cols is None else self.J_all[:, np.asarray(cols, dtype=np.int64)]


def _candidate_fit(k, obj=None, p=None, S=None, lo=None, hi=None, max_iter=None, tol=None, J_all=None,
                   expired=None):
    """Screening LM refit of ``S + [k]`` from ``p`` on the round's Jacobian ``J_all`` (chord steps,
    :class:`_Chord`); returns (the fit, the counters it added to ``obj``). Plain LM: the
    second-order correction reads the residual's change beyond ``J dx`` as curvature, which with a
    frozen Jacobian it is not (it holds the Jacobian's change since the round's point)."""
    before = [getattr(obj, c) for c in _COUNTERS]
    cols = S + [int(k)]
    out = levenberg_marquardt(_Chord(obj, J_all), p.x.copy(), cols, lo, hi, max_iter, tol, None, start=p,
                              jacobian=J_all[:, cols], expired=expired)
    return out, [getattr(obj, c) - b for c, b in zip(_COUNTERS, before, strict=True)]


def _candidate_fits(obj, p, S, ks, lo, hi, max_iter, tol, J_all, expired) -> list:
    """The LM refit of each candidate ``S + [k]``: in this process, or one task per candidate on
    the objective's scheduler. A task gets a copy of the objective without scheduler (a worker
    fits its candidate in place, its Jacobians included) and without the eigen-solution cache,
    and no time limit: on a scheduler the budget is checked between selection rounds."""
    sched = obj.scheduler
    if sched is None or len(ks) < 2:
        return [_candidate_fit(k, obj, p, S, lo, hi, max_iter, tol, J_all, expired)[0] for k in ks]
    import copy

    from ..parallel import map_tasks

    remote = copy.copy(obj)
    remote.scheduler, remote._eig = None, {}
    out = map_tasks(_candidate_fit, ks, scheduler=sched,
                    shared=dict(obj=remote, p=p, S=list(S), lo=lo, hi=hi, max_iter=max_iter, tol=tol, J_all=J_all))
    for _, counts in out:
        for c, d in zip(_COUNTERS, counts, strict=True):
            setattr(obj, c, getattr(obj, c) + d)
    return [fit for fit, _ in out]


# ------------------------------------------------------------------ the method behind update()
def modal_weighting(problem) -> tuple:
    """(use_std, shape_weight) of a modal-property fit. ``weights="std"`` whitens; "auto" ->
    "modal-greedy" with measured std whitens too (its BIC stop needs a chi-square); "auto" ->
    "modal" without a ``shape_weight`` uses :func:`default_modal_weighting` (frequencies first);
    otherwise unit frequency weights and ``shape_weight`` (default 1)."""
    data, sw = problem.data, problem.options.shape_weight
    has_std = data.shape_std is not None and data.frequency_std is not None
    if isinstance(problem.weights_arg, str) and problem.weights_arg == "std":
        return True, 1.0 if sw is None else sw
    if problem.auto and problem.method == "modal" and sw is None:
        return False, default_modal_weighting(data)
    if problem.auto and has_std and (problem.method == "modal-greedy" or sw is None):
        return True, 1.0
    return False, 1.0 if sw is None else sw


def run(problem: UpdateProblem) -> UpdateResult:
    """``method="modal"`` / ``"modal-greedy"``: the fit of frequencies and sensor shapes (bounded LM,
    exact Jacobian), with sparse selection and a BIC stop for "modal-greedy"."""
    from ..progress import progress_bar
    from ..result import cost_of, make_result
    from ..status import Stop, finalize

    use_std, shape_weight = modal_weighting(problem)
    sparse = problem.method == "modal-greedy"
    bar = progress_bar(bool(problem.progress), problem.max_iter, "update (modal)") if problem.progress else None
    try:
        out = fit_modal_properties(problem.space, problem.data, problem.rows, problem.lo, problem.hi, problem.mass,
                                   max_iter=problem.max_iter, tol=problem.options.tol, shape_weight=shape_weight,
                                   bar=bar, use_std=use_std, sparse=sparse, max_terms=problem.options.max_terms,
                                   scheduler=problem.scheduler, expired=problem.limit.expired)
    finally:
        if bar is not None:
            bar.close()
    upd = out["model"]
    V = np.zeros((upd.ndofs, problem.data.n_modes))
    V[:, problem.data.frequencies_hz > 0] = out["shapes"]
    message = out["message"]
    if out["start_pairing"] == "frequency":
        message += ("; the measured modes were paired with the start model's by frequency (from the MAC pairing "
                    "the fit stopped at a larger misfit: the sensors cannot tell the model's close modes apart)")
    res = make_result(problem, upd, out["x"], out["history"], V, "modal" + (" (greedy)" if sparse else ""),
                      message, covariance=out["covariance"],
                      selected=[problem.space.label(k) for k in out["selected"]])
    res.cost = cost_of(out["objective"], res.iterations)
    h = res.history
    obj0 = float(h[0]["residual"]) ** 2
    obj1 = float(h[-1]["residual"]) ** 2 if len(h) > 1 else obj0
    msg = res.message
    reason = ("max_iter" if problem.max_iter == 0 or "max_iter" in msg else "time_limit" if "time limit" in msg
              else "converged" if out["converged"] else "stalled")
    return finalize(res, problem, Stop(reason, obj0, obj1, msg))
