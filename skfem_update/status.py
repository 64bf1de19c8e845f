"""The status of an update: one meaning of "converged", computed here for every method.

A method reports how it stopped (:class:`Stop`: its own test passed, it stalled, it ran out of
iterations or time) and its objective before and after; :func:`finalize` judges the result
against what the data determine, the same way whatever the method:

``converged``
    The fit reached what the data determine: with measured standard deviations (both frequency and
    shape), the whitened misfit chi2 is at or below its critical value (the 99.9 % quantile of
    chi-square with n_obs - k degrees of freedom, k the changed parameters); without them, the paired
    frequency and shape residuals fell to ``FLOOR`` (1e-6) of the start (noise-free data fitted to
    their floor), or to what the data's own rounding leaves (:func:`rounding_floor`: data read from a
    file that keeps 6 digits cannot be fitted closer than that). And the changed parameters are
    identifiable (:mod:`skfem_update.identifiability`).
``not_identifiable``
    The data do not determine the answer: the Jacobian over the changed parameters has a direction
    the data cannot see (or there are more changed parameters than independent measured numbers),
    or a selected parameter cannot be told apart from another candidate. ``res.identifiability``
    names them. Said whether or not the fit reached that level: a fit that stopped short (stalled,
    out of iterations or time) over parameters the data cannot fix would not be fixed by further
    iterations, so that comes first; how the method stopped and the remaining error follow in
    ``res.status_reason``. For ``method="regions"`` the rank is taken over the regions (one
    direction each), not over the element field inside them.
``model_cannot_fit``
    The fit stopped short and the model cannot reach the data: a measured mode pairs with no mode of
    the start model nor of the updated model, or the model has a mechanism that the update did not
    remove (more zero-frequency modes than the data; the rigid-body modes of a free-free model are
    none, measured or not). A pair or a mechanism lost by the update itself is ``worse_than_start``.
``worse_than_start``
    The objective rose, the largest paired flexible frequency error grew (noise-free data: by more than
    0.1 %; with standard deviations: by more than 10 % plus 1e-4), a measured mode paired at the
    start is unpaired after, or (with standard deviations) chi2 ended above its critical value and above the start's.
``stalled``, ``max_iter``, ``time_limit``
    The method stopped short of what the data determine, over identifiable changes: no further
    decrease, the iteration limit, the ``max_seconds`` budget. The remaining error is stated.

``res.status_reason`` says it in words; ``res.converged`` is True only for "converged".
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .data.modal import free_rigid_modes
from .result import UpdateResult
from .weights import has_std

if TYPE_CHECKING:
    from .problem import UpdateProblem

__all__ = ["STATUSES", "Stop", "finalize", "UpdateNotConverged", "FLOOR", "CHI2_QUANTILE",
           "fit_level", "critical_chi2"]

STATUSES = ("converged", "not_identifiable", "model_cannot_fit", "worse_than_start", "stalled", "max_iter",
            "time_limit")

#: noise-free data: the paired residuals must fall to this fraction of the start
FLOOR = 1e-6
#: data with standard deviations: chi2 at or below this quantile of its chi-square distribution
CHI2_QUANTILE = 0.999
#: residuals below this (relative frequency error, relative shape residual) are round-off
ROUNDOFF = 1e-10


class UpdateNotConverged(RuntimeError):
    """The update did not converge (with ``strict=True``); ``result`` holds the partial UpdateResult."""

    def __init__(self, msg: str, result: UpdateResult | None = None):
        super().__init__(msg)
        self.result = result


@dataclass(frozen=True)
class Stop:
    """How a method stopped: ``reason`` "converged" (its own test passed), "stalled", "max_iter" or
    "time_limit"; its objective before and after; a sentence."""

    reason: str
    objective_before: float
    objective_after: float
    message: str = ""

    def __post_init__(self):
        if self.reason not in ("converged", "stalled", "max_iter", "time_limit"):
            raise ValueError(f"unknown stop reason {self.reason!r}")


def critical_chi2(n_obs: int, k: int, q: float = CHI2_QUANTILE) -> float:
    """The ``q`` quantile of chi-square with ``max(n_obs - k, 1)`` degrees of freedom.

    From the inverse regularized incomplete gamma function (chi2.ppf(q, d) = 2 P^-1(d / 2, q)):
    ``scipy.special`` instead of ``scipy.stats``, whose import alone costs 1.5-2 s.

    >>> round(critical_chi2(10, 5, 0.999), 3)
    20.515
    """
    from scipy.special import gammaincinv

    return float(2.0 * gammaincinv(0.5 * max(int(n_obs) - int(k), 1), q))


def _paired_residual(cmp, data) -> np.ndarray:
    """[relative frequency errors, relative shape residuals] of the flexible paired modes; NaN where
    a measured mode is unpaired."""
    flex = data.frequencies_hz > 0
    return np.concatenate([cmp.errors[flex], cmp.shape_residual[flex]])


def fit_level(res: UpdateResult, identifiability: dict | None = None) -> dict:
    """How far the fit got, against what the data determine (see the module docstring).

    Returns ``kind`` ("chi2" or "floor"), the numbers before / after, the threshold, ``reached``. The
    chi2 degrees of freedom are the observations less the effective parameters (the rank of the
    changes from ``identifiability``, else their number)."""
    data = res.data
    if has_std(data):
        from .objective import WhitenedModalMisfit

        # close modes clustered as the update's residual clusters them (fixed at the start model)
        mis = WhitenedModalMisfit(data, 1e-3, 1e-2, start_clusters=True)
        c0, c1 = mis(res.initial_model), mis(res.model)
        k = int(identifiability["rank"]) if identifiability else int(np.count_nonzero(np.abs(res.x) > 1e-9))
        crit = critical_chi2(mis.n_obs, k)
        return dict(kind="chi2", before=c0, after=c1, threshold=crit, n_obs=mis.n_obs, reached=bool(c1 <= crit))
    r0 = _paired_residual(res.before, data)
    r1 = _paired_residual(res.after, data)
    if np.any(np.isnan(r1)):
        return dict(kind="floor", before=float(np.linalg.norm(np.nan_to_num(r0))), after=np.nan, threshold=np.nan,
                    reached=False)
    n0 = float(np.linalg.norm(np.nan_to_num(r0)))
    n1 = float(np.linalg.norm(r1))
    thr = max(FLOOR * n0, ROUNDOFF, rounding_floor(data))
    return dict(kind="floor", before=n0, after=n1, threshold=thr, reached=bool(n1 <= thr))


def significant_digits(values: np.ndarray, sample: int = 2000) -> int:
    """The significant digits the nonzero ``values`` are written to: the least d for which every one
    equals itself rounded to d digits (17: full double precision). At most ``sample`` values (evenly
    spaced) are looked at; a file's format gives all its numbers the same digits.

    >>> significant_digits(np.array([0.123457, -4.56789e-3, 2.0]))
    6
    >>> significant_digits(np.array([1 / 3]))
    17
    """
    v = np.abs(np.asarray(values, dtype=float).ravel())
    v = v[(v > 0) & np.isfinite(v)]
    v = v[::max(1, v.size // sample)]
    for d in range(1, 16):
        if v.size and all(float(f"{x:.{d - 1}e}") == x for x in v):
            return d
    return 17


def rounding_floor(data) -> float:
    """The norm of the paired residuals (:func:`_paired_residual`) that the data's own rounding can
    leave at the truth: data read from files that keep few digits (a UFF dataset 55 keeps 6, E13.5)
    cannot be fitted closer than that, however exact the model. Each relative frequency error and
    relative shape residual is at most half a unit of the last digit, 0.5 * 10**(1 - d). Values
    written to fewer than 3 digits (shapes typed as 0 / 1 / -1) or to 13 and more (doubles) are
    taken as exact: 0."""
    flex = data.frequencies_hz > 0
    q2 = 0.0
    for x in (data.frequencies_hz[flex], data.shapes[:, flex]):
        d = significant_digits(x)
        q2 += (0.5 * 10.0 ** (1 - d)) ** 2 if 3 <= d <= 12 else 0.0
    return float(np.sqrt(np.count_nonzero(flex) * q2))


def _worse(res: UpdateResult, obj0: float, obj1: float) -> str:
    """Why the result is worse than the start, or ""."""
    flex = res.data.frequencies_hz > 0
    e0 = np.abs(res.frequency_error_before[flex])
    e1 = np.abs(res.frequency_error_after[flex])
    m0 = float(np.nanmax(e0)) if e0.size and not np.all(np.isnan(e0)) else 0.0
    m1 = float(np.nanmax(e1)) if e1.size and not np.all(np.isnan(e1)) else 0.0
    if not np.isfinite(obj1) or obj1 > obj0 * (1 + 1e-12):
        return "the objective rose"
    # with standard deviations the largest error may move within its noise; noise-free data may not
    grew = m1 > 1.1 * m0 + 1e-4 if has_std(res.data) else m1 > (1 + 1e-3) * m0 + 1e-9
    lost = [i for i in res.unpaired_after if i not in set(res.unpaired_before)]
    if lost:
        return (f"measured modes {[res.data.names[i] for i in lost]} pair with no mode of the updated model "
                "(MAC < 0.3 at the sensors) but did at the start")
    if (np.isnan(e1).sum() > np.isnan(e0).sum()) or grew:
        return f"the largest paired frequency error rose from {100 * m0:.3g} % to {100 * m1:.3g} %"
    return ""


def _chi2_rose(level: dict) -> str:
    """With standard deviations the status judges the fit by chi2: a fit that ends above its critical
    value with a chi2 larger than the start's is worse than the start, whatever the method's own
    (weighted) objective did; "" otherwise."""
    if level["kind"] != "chi2" or level["reached"] or not level["after"] > 1.01 * level["before"]:
        return ""
    return (f"chi2 rose from {level['before']:.4g} to {level['after']:.4g} (critical {level['threshold']:.4g}) "
            "although the method's own objective fell (its weights differ from the standard deviations)")


def _cannot_fit(res: UpdateResult) -> str:
    """A structural reason the model cannot reach the data, or "".

    Only what held at the start as well: a measured mode that pairs with no mode of the start model
    nor of the updated one, a mechanism the start model has and the update did not remove. A pairing
    or a mechanism the update itself created says that the fit went wrong, not that the model cannot
    fit (:func:`_worse` names it)."""
    data = res.data
    lost = [i for i in res.unpaired_after if i in set(res.unpaired_before)]
    if lost:
        return (f"measured modes {[data.names[i] for i in lost]} pair with no mode of the start model nor of the "
                "updated one (MAC < 0.3 at the sensors)")
    n_rigid = int(np.sum(data.frequencies_hz == 0))
    n_free = free_rigid_modes(res.model)
    n_zero = [_zero_modes(r.model_frequencies) for r in (res.before, res.after)]
    # the rigid-body modes of a free-free structure are no mechanism, measured or not
    if min(n_zero) > n_rigid and min(n_zero) > n_free:
        return (f"the model has {n_zero[1]} zero-frequency mode{'s' if n_zero[1] > 1 else ''} and the data {n_rigid}: "
                "a mechanism (an unsupported part or missing connection) the parameters do not remove")
    return ""


def _created_mechanism(res: UpdateResult) -> str:
    """A mechanism the updated model has and the start model had not (a parameter driven to zero
    that frees a part), or ""."""
    n_rigid = max(int(np.sum(res.data.frequencies_hz == 0)), free_rigid_modes(res.model))
    n0, n1 = (_zero_modes(r.model_frequencies) for r in (res.before, res.after))
    if n1 > n_rigid and n1 > n0:
        return (f"the update created a mechanism ({n1} zero-frequency modes, {n0} at the start, {n_rigid} in the data "
                "or the free-free model)")
    return ""


def _zero_modes(f) -> int:
    """How many of the model frequencies ``f`` are zero (0 when they are not known)."""
    if f is None or not np.size(f):
        return 0
    f = np.asarray(f, float)
    return int(np.sum(f < 1e-6 * max(1.0, float(np.max(f)))))


def _remaining(res: UpdateResult, level: dict) -> str:
    flex = res.data.frequencies_hz > 0
    e0 = np.abs(res.frequency_error_before[flex])
    e1 = np.abs(res.frequency_error_after[flex])
    f = lambda e: "n/a" if not e.size or np.all(np.isnan(e)) else f"{100 * float(np.nanmax(e)):.3g} %"
    s = f"max paired frequency error {f(e0)} -> {f(e1)}"
    if level["kind"] == "chi2":
        return s + f"; chi2 {level['before']:.4g} -> {level['after']:.4g} (critical {level['threshold']:.4g})"
    if np.isfinite(level["after"]) and level["before"] > 0:
        thr, rel = level["threshold"], FLOOR * level["before"]
        if thr <= rel:
            floor = f"noise-free floor {FLOOR:g}"
        elif thr <= ROUNDOFF:
            # a start already within round-off of the data: the floor is absolute, not 1e-6 of the start
            floor = f"round-off floor: residual norm {level['after']:.2g}, at most {ROUNDOFF:g}"
        else:
            floor = f"floor {thr / level['before']:.2g}: the data's own rounding (digits written)"
        return s + (f"; paired residuals at {level['after'] / level['before']:.2g} of the start "
                    f"({floor}; no standard deviations given)")
    return s


def _short_stop(stop: Stop, short_of: str = " short of what the data determine") -> str:
    """How a method stopped short of what the data determine, in words (``short_of`` follows "its own
    stopping test passed")."""
    why = {"stalled": "no further decrease", "max_iter": "the iteration limit was reached",
           "time_limit": "the time limit (max_seconds) was reached",
           "converged": f"the method's own stopping test passed{short_of}"}[stop.reason]
    return why + (f" ({stop.message})" if stop.message else "")


def finalize(res: UpdateResult, problem: UpdateProblem, stop: Stop,
             identifiability: dict | None = None) -> UpdateResult:
    """Set ``res.status``, ``res.status_reason``, ``res.identifiability`` and ``res.converged`` of the
    result of ``problem`` (see the module docstring); raise :class:`UpdateNotConverged` with the
    result when ``problem.strict`` and not converged. ``identifiability``: the method's own analysis
    (default: :func:`skfem_update.identifiability.analyse` at the solution)."""
    from .identifiability import analyse

    if not res.message:
        res.message = stop.message
    ident = identifiability if identifiability is not None else analyse(problem, res)
    res.identifiability = ident
    level = fit_level(res, ident)
    res.cost = dict(res.cost, fit=level["kind"], fit_before=level["before"], fit_after=level["after"],
                    fit_threshold=level["threshold"])
    cant = "" if level["reached"] else _cannot_fit(res)
    worse = (_worse(res, stop.objective_before, stop.objective_after) or _chi2_rose(level)
             or ("" if level["reached"] else _created_mechanism(res)))
    unidentifiable = bool(ident) and not ident.get("identifiable", True)
    if cant:
        status, why = "model_cannot_fit", cant
    elif worse:
        status, why = "worse_than_start", f"worse than the start: {worse}"
    elif unidentifiable:
        status, why = "not_identifiable", ident.get("words", "the data do not determine the changes")
        if not level["reached"]:
            why += f"; the fit stopped short of what the data determine: {_short_stop(stop, '')}"
    elif level["reached"]:
        status = "converged"
        why = ("the misfit is within the measurement noise" if level["kind"] == "chi2"
               else "the paired residuals reached the noise-free floor"
               if level["threshold"] <= max(FLOOR * level["before"], rounding_floor(res.data))
               else "the paired residuals are at round-off")
    else:
        status = stop.reason if stop.reason != "converged" else "stalled"
        why = _short_stop(stop)
    res.status = status
    res.status_reason = f"{why}; {_remaining(res, level)}"
    if unidentifiable and ident.get("words") and status != "not_identifiable":
        res.status_reason += f"; {ident['words']}"
    for said in getattr(problem, "findings", ()):
        res.status_reason += f"; but the data need a look first: {said}"
    res.converged = status == "converged"
    if problem.strict and not res.converged:
        raise UpdateNotConverged(f"update did not converge ({status}): {res.status_reason}", result=res)
    return res
