"""Solvers shared by every method, written against :class:`skfem_update.objective.Objective`.

* :func:`levenberg_marquardt` -- bounded LM on a subset of the parameters (``method="modal"``, the
  refits of "modal-greedy", discovery's joint strength fits). Per iteration: one Jacobian (for the
  modal objectives one factorization per paired mode) and one evaluation (one eigen-solution) per
  trial step.
* :func:`tsvd_solve` -- truncated-SVD least squares, the paper's correction (Eq. 25).
* :func:`projected_gains` -- the linearized decrease of the misfit each candidate column would
  give after projecting off the chosen ones (orthogonal matching pursuit screening), optionally
  with the candidate's step clipped to its admissible range. Used by the SB-EBE greedy selection,
  the modal-property greedy selection and the region search.

Examples
--------
>>> import numpy as np
>>> A = np.array([[1.0, 0.0], [0.0, 2.0], [0.0, 0.0]])
>>> g = np.array([1.0, 1.0, 0.5])
>>> dx, rank = tsvd_solve(A, g, 1e-12)
>>> dx.round(3).tolist(), rank
([-1.0, -0.5], 2)
>>> projected_gains(A, g, []).round(3).tolist()
[1.0, 1.0]
"""
from __future__ import annotations

import time

import numpy as np

__all__ = ["levenberg_marquardt", "tsvd_solve", "projected_gains"]


def tsvd_solve(A, g, rcond):
    """Truncated-SVD least-squares solution of ``A dx = -g``; rank rule ``s_k > rcond * s_max``.
    Returns ``(dx, rank)``."""
    if A.shape[1] == 0:
        return np.zeros(0), 0
    U, s, Wt = np.linalg.svd(A, full_matrices=False)
    if s.size == 0 or s[0] == 0:
        return np.zeros(A.shape[1]), 0
    keep = s > rcond * s[0]
    dx = -(Wt[keep].T @ ((U[:, keep].T @ g) / s[keep]))
    return dx, int(keep.sum())


def projected_gains(A, g, chosen, lo=None, hi=None):
    """Linearized misfit decrease of each column of ``A`` for the system ``A a = -g``, after the
    columns ``chosen`` are projected off (their gain is -1).

    Without bounds the gain of column k is ``(a_k^T g)^2 / ||a_k||^2``. With ``lo``, ``hi`` (one
    per column) the column's least-squares step is clipped to ``[lo, hi]`` first: a candidate that
    wants more change than it may have explains only what its admissible step gives."""
    A = np.asarray(A)
    g = np.asarray(g, dtype=float)
    chosen = list(chosen)
    if chosen:
        Q, _ = np.linalg.qr(A[:, chosen])
        A = A - Q @ (Q.T @ A)
        g = g - Q @ (Q.T @ g)
    nrm = np.einsum("ij,ij->j", A, A)
    ok = nrm > 1e-20 * max(float(nrm.max(initial=0.0)), 1e-300)
    dg = A.T @ g
    if lo is None and hi is None:
        gain = np.where(ok, dg ** 2 / np.where(ok, nrm, 1.0), 0.0)
    else:
        alpha = np.where(ok, -dg / np.where(ok, nrm, 1.0), 0.0)
        alpha = np.clip(alpha, -np.inf if lo is None else lo, np.inf if hi is None else hi)
        gain = np.where(ok, -(2.0 * alpha * dg + alpha ** 2 * nrm), 0.0)
    gain[chosen] = -1.0
    return gain


def _bounded_lm_step(H, g, D, mu, xc, lo_c, hi_c):
    """Damped Gauss-Newton step with an active set on the bounds: parameters whose step leaves the
    box are put on the bound and held there; the others are re-solved with that (coupled) move."""
    n = xc.size
    free = np.ones(n, dtype=bool)
    dx = np.zeros(n)
    for _ in range(n):
        A = H[np.ix_(free, free)] + mu * D[np.ix_(free, free)]
        dx[free] = -np.linalg.solve(A, g[free] + H[np.ix_(free, ~free)] @ dx[~free])
        xn_c = np.clip(xc + dx, lo_c, hi_c)
        hit = (xc + dx != xn_c) & free
        if not hit.any():
            break
        dx[hit] = xn_c[hit] - xc[hit]
        free &= ~hit
        if not free.any():
            break
    return np.clip(xc + dx, lo_c, hi_c)


def levenberg_marquardt(obj, x, cols, lo, hi, max_iter, tol, history=None, bar=None, start=None,
                        max_trials: int = 10, jacobian=None, expired=None):
    """Bounded Levenberg-Marquardt on the parameters ``cols`` of the objective ``obj`` from ``x``.

    Each iteration takes the exact Jacobian at the current point and tries damped steps (damping
    x4 per rejection, /3 after an acceptance) until the cost decreases. Stops when no step lowers
    the cost, or the relative decrease is below ``tol``, or the step below 1e-9. Returns a dict:
    ``point`` (the final :class:`~skfem_update.objective.Point`), ``x``, ``cost``, ``J`` (last
    Jacobian), ``cols``, ``converged``, ``message``. ``jacobian``: the Jacobian at ``start`` for
    ``cols`` when the caller has it already (the first iteration then takes no new one). ``expired``:
    a callable, True when the caller's time budget is spent (the loop stops with "time limit")."""
    p = start if start is not None else obj.at(x)
    mu, J = 1e-3, None
    converged, message = False, f"max_iter={max_iter} reached"
    cols = np.asarray(cols, dtype=np.int64)
    lo_c, hi_c = lo[cols], hi[cols]
    for it in range(1, max_iter + 1):
        if expired is not None and expired():
            message = "time limit reached"
            break
        t0 = time.perf_counter()
        J = np.asarray(jacobian) if it == 1 and jacobian is not None and start is not None else \
            np.asarray(obj.jacobian_at(p, cols))
        t1 = time.perf_counter()
        g, H = J.T @ p.r, J.T @ J
        D = np.diag(np.maximum(np.diag(H), 1e-12 * max(np.max(np.diag(H)), 1e-300)))
        pn = None
        for _ in range(max_trials):
            xn = p.x.copy()
            xn[cols] = _bounded_lm_step(H, g, D, mu, p.x[cols], lo_c, hi_c)
            pn = obj.at(xn, near=p)
            if pn.cost < p.cost:
                break
            mu *= 4.0
        accepted = pn is not None and pn.cost < p.cost
        step_size = float(np.max(np.abs(pn.x - p.x))) if accepted else 0.0
        if accepted:
            improvement = (p.cost - pn.cost) / p.cost
            p, mu = pn, max(mu / 3.0, 1e-12)
        if history is not None:
            history.append(dict(iteration=len(history), residual=np.sqrt(p.cost),
                                corrected=[obj.ps.label(q) for q in cols], _x=p.x.copy(),
                                seconds={"correction": time.perf_counter() - t1, "jacobian": t1 - t0},
                                step=step_size))
        if bar is not None:
            bar.update(1)
        if not accepted:
            converged, message = True, "no step lowers the misfit (local minimum within the bounds)"
            break
        if improvement < tol or step_size < 1e-9:
            converged, message = True, "misfit decrease below tol"
            break
    return dict(point=p, x=p.x, cost=p.cost, J=J, cols=cols, converged=converged, message=message)
