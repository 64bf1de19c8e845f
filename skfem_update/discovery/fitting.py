"""Nonlinear strength fits: Gauss-Newton on the residual vector, safeguarded.

A 1-D fit starts from the linearized prediction and from the best points of a coarse grid, and
runs Gauss-Newton on the residual vector (discovery's finite-difference Jacobian; the step and the
backtracking are the shared ones of :mod:`skfem_update.optimize.solvers`), so a
narrow chi2 minimum (a residual that crosses zero quickly in log k) is found from any start that
the residual's slope points at it. Joint fits of several strengths use the same iteration.
"""
from __future__ import annotations

import warnings
from typing import TYPE_CHECKING, Any, Callable

import numpy as np
from numpy.typing import ArrayLike

from ..optimize.solvers import bounded_step, first_decrease

if TYPE_CHECKING:
    from ..objective import WhitenedModalMisfit
    from .library import Candidate

__all__ = ["Evaluator", "gauss_newton", "fit1d", "heldout"]

ERRORS = (ValueError, RuntimeError, np.linalg.LinAlgError, ArithmeticError)


class Evaluator:
    """Cached ``misfit.evaluate(build(x))`` on search variables ``x`` (tuples)."""

    def __init__(self, misfit: WhitenedModalMisfit, make: Callable[[np.ndarray], Any]):
        self.misfit, self.make, self.cache, self.n = misfit, make, {}, 0

    def __call__(self, x: ArrayLike) -> dict | None:
        key = tuple(round(float(v), 12) for v in np.atleast_1d(x))
        if key not in self.cache:
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    self.cache[key] = self.misfit.evaluate(self.make(np.array(key)))
            except ERRORS:
                self.cache[key] = None
            self.n += 1
        return self.cache[key]


def _chi(e):
    return np.inf if e is None else e["chi2"]


def _fd_jacobian(F, x, e, lo, hi, span, prev):
    """Discovery's own Jacobian of the residual vector: forward differences (h = 1e-5 of the span,
    backward at the upper bound), or in 1-D the secant slope between the last two accepted iterates
    (one evaluation per step). None when an evaluation fails."""
    r = e["res"]
    if x.size == 1 and prev is not None and abs(prev[0][0] - x[0]) > 1e-7 * span[0]:
        return ((prev[1]["res"] - r) / (prev[0][0] - x[0]))[:, None]
    cols = []
    for k in range(x.size):
        h = 1e-5 * span[k]
        xs = x.copy()
        xs[k] = x[k] + h if x[k] + h <= hi[k] else x[k] - h
        es = F(xs)
        if es is None:
            return None
        cols.append((es["res"] - r) / (xs[k] - x[k]))
    return np.column_stack(cols)


def gauss_newton(F: Callable[[np.ndarray], dict | None], x0: ArrayLike, lo: ArrayLike, hi: ArrayLike,
                 max_iter: int = 12, tol: float = 1e-10) -> tuple[np.ndarray, dict | None, np.ndarray | None]:
    """Minimize ``|r(x)|^2`` over the box [lo, hi] from ``x0``; ``F(x)`` -> evaluate dict or None.

    The step is the shared bounded step (:func:`~skfem_update.optimize.solvers.bounded_step`) on the
    finite-difference Jacobian, capped at a quarter of the span per parameter, halved at most five
    times until chi2 decreases (:func:`~skfem_update.optimize.solvers.first_decrease`).
    Returns (x, e, J) with J the last finite-difference Jacobian (n_res, n) at x (or None)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    x = np.clip(np.asarray(x0, float), lo, hi)
    e = F(x)
    if e is None:
        return x, None, None
    span = hi - lo
    J, prev = None, None
    for _ in range(max_iter):
        Jn = _fd_jacobian(F, x, e, lo, hi, span, prev)
        if Jn is None:
            return x, e, J
        J = Jn
        dx, _ = bounded_step(J, e["res"], x, lo, hi, rcond=1e-12)
        dx = np.clip(dx, -0.25 * span, 0.25 * span)

        def trial(k, x=x, dx=dx):
            xn = np.clip(x + 0.5 ** k * dx, lo, hi)
            return xn, F(xn)
        acc, _, _ = first_decrease(trial, lambda t: _chi(t[1]), e["chi2"], 6)
        if acc is None:
            break
        xn, en = acc
        dec = e["chi2"] - en["chi2"]
        moved = np.max(np.abs(xn - x) / span)
        prev = (x, e)
        x, e = xn, en
        if dec <= tol * max(e["chi2"], 1e-300) + 1e-14 or moved < 1e-9:
            break
    return x, e, J


def fit1d(cand: Candidate, misfit: WhitenedModalMisfit, s_lin: float | None = None, n_grid: int = 5,
          quick: bool = False, max_iter: int = 6) -> dict:
    """Best strength of a candidate: dict(s, value, chi2, e, J, evaluations). ``quick``: Gauss-Newton
    from the linear prediction only (no grid; to compare many similar candidates, e.g. patches), at
    most ``max_iter`` steps."""
    F = Evaluator(misfit, lambda x: cand.evaluand(cand.value(float(x[0])), misfit))
    if cand.n_params == 0:
        e = F([0.0])
        return dict(s=0.0, value=0.0, chi2=_chi(e), e=e, J=None, evaluations=F.n)
    lo, hi = cand.lo, cand.hi
    if quick and s_lin is not None and np.isfinite(s_lin):
        x, e, J = gauss_newton(F, [float(np.clip(s_lin, lo, hi))], [lo], [hi], max_iter=max_iter)
        if e is not None:
            return dict(s=float(x[0]), value=cand.value(float(x[0])), chi2=e["chi2"], e=e, J=J, evaluations=F.n)
    grid = list(np.linspace(lo, hi, n_grid))
    if s_lin is not None and np.isfinite(s_lin):
        grid.append(float(np.clip(s_lin, lo, hi)))
    grid = sorted(set(round(g, 12) for g in grid))
    vals = np.array([_chi(F([g])) for g in grid])
    if not np.any(np.isfinite(vals)):
        return dict(s=np.nan, value=np.nan, chi2=np.inf, e=None, J=None, evaluations=F.n)
    order = np.argsort(vals)
    starts = []
    if s_lin is not None and np.isfinite(s_lin):
        starts.append(float(np.clip(s_lin, lo, hi)))
    # local minima of the grid, best first
    for i in order:
        left = vals[i - 1] if i > 0 else np.inf
        right = vals[i + 1] if i + 1 < len(vals) else np.inf
        if vals[i] <= left and vals[i] <= right and np.isfinite(vals[i]):
            if all(abs(grid[i] - s) > 1e-3 * (hi - lo) for s in starts):
                starts.append(float(grid[i]))
        if len(starts) >= 3:
            break
    best = None
    for s0 in starts[:2]:
        x, e, J = gauss_newton(F, [s0], [lo], [hi])
        if e is not None and (best is None or e["chi2"] < best[1]["chi2"]):
            best = (float(x[0]), e, J)
        if best is not None and best[1]["chi2"] <= np.nanmin(vals):
            break                        # the start from the linear prediction beat the whole grid
    ib = int(np.nanargmin(np.where(np.isfinite(vals), vals, np.nan)))
    if best is None or vals[ib] < best[1]["chi2"]:
        best = (float(grid[ib]), F([grid[ib]]), None)
    s, e, J = best
    return dict(s=s, value=cand.value(s), chi2=e["chi2"], e=e, J=J, evaluations=F.n)


def _step1d(J, r, s, cand):
    """The strength after one Gauss-Newton step on the kept modes' residual ``r`` (Jacobian ``J``,
    one column) from ``s``, within the candidate's range."""
    ds, _ = bounded_step(J, r, [s], [cand.lo], [cand.hi], rcond=1e-12)
    return float(np.clip(s + ds[0], cand.lo, cand.hi))


def heldout(cand: Candidate, misfit: WhitenedModalMisfit, fit: dict) -> dict:
    """Leave-one-mode-out check: per flexible mode, the strength refitted without it (one linearized
    Gauss-Newton step from the full fit, then verified by one evaluation) and the predicted chi2 of the
    held-out mode. ``heldout`` sums those (PRESS in chi2 units)."""
    r = misfit.r
    e0 = fit["e"]
    if e0 is None:
        return dict(heldout=np.inf, heldout_chi2_per_mode=[np.inf] * r, heldout_frequency_error=[np.nan] * r,
                    heldout_strength=[np.nan] * r, heldout_refit=False)
    if cand.n_params == 0 or r < 2:
        return dict(heldout=float(np.sum(e0["chi"])), heldout_chi2_per_mode=[float(x) for x in e0["chi"]],
                    heldout_frequency_error=[float(x) for x in e0["ferr"]],
                    heldout_strength=[float(fit["value"])] * r, heldout_refit=False)
    F = Evaluator(misfit, lambda x: cand.evaluand(cand.value(float(x[0])), misfit))
    J = fit["J"]
    s0 = fit["s"]
    if J is None:
        h = 1e-5 * (cand.hi - cand.lo)
        sh = s0 + h if s0 + h <= cand.hi else s0 - h
        eh = F([sh])
        J = None if eh is None else ((eh["res"] - e0["res"]) / (sh - s0))[:, None]
    chis, ferrs, strengths = [], [], []
    for i in range(r):
        keep = np.ones(e0["res"].size, bool)
        keep[misfit.block(i)] = False
        s = s0
        if J is not None:
            s = _step1d(J[keep], e0["res"][keep], s0, cand)
        e = F([s]) if s != s0 else e0
        if e is None:
            chis.append(np.inf), ferrs.append(np.nan), strengths.append(np.nan)
            continue
        # one more Gauss-Newton step on the kept modes (the linearized refit can be off for large steps)
        if J is not None and abs(s - s0) > 1e-6 * (cand.hi - cand.lo):
            s2 = _step1d(J[keep], e["res"][keep], s, cand)
            e2 = F([s2])
            if e2 is not None and float(np.sum(e2["res"][keep] ** 2)) < float(np.sum(e["res"][keep] ** 2)):
                s, e = s2, e2
        chis.append(float(e["chi"][i])), ferrs.append(float(e["ferr"][i])), strengths.append(cand.value(s))
    return dict(heldout=float(np.sum(chis)), heldout_chi2_per_mode=chis, heldout_frequency_error=ferrs,
                heldout_strength=strengths, heldout_refit=True)
