"""Modal-property updating: fit frequencies and sensor shapes directly (``update(method="modal")``).

SB-EBE minimizes modal *force* residuals ||(K - w^2 M) v||. On real test data with few, global
parameters (substructure factors, support springs) that objective can prefer a softer model
(it shrinks with K) and remove supports altogether, creating mechanisms: measured on the SMU
pedestrian bridge, J fell from 13.4 to 8.6 by softening every part by 20 %. The classical
alternative, used by SMU and most commercial updating tools, fits the modal properties:

    r = [ w_f,i (lambda_a,i - lambda_m,i) / lambda_m,i ,
          w_s,i (c_i psi_a,i - psi_m,i) / ||psi_m,i|| ]        (c_i: best scale of psi_a onto psi_m)

over measured modes i paired by MAC (tracked from iteration to iteration), solved by bounded
Levenberg-Marquardt with a Jacobian by forward differences of the eigen-solution (n_p + 1
eigen-solves per iteration: meant for tens of parameters, not for element-by-element fields).

Weights (``weights="std"``): with measured standard deviations the residuals are whitened (w_f,i = f_i / (2 s_f,i),
the std of the relative eigenvalue; w_s,ij = ||psi_m,i|| / s_ij with s floored at 0.1 x its median
because normalization entries have s = 0). Otherwise (default) w_f = 1 and w_s = ``shape_weight``:
the user states the trade-off between frequencies and shapes.
The first-order covariance of the relative parameter changes is (J^T J)^-1 of the whitened
Jacobian at the solution (only meaningful with measured standard deviations).
"""
from __future__ import annotations

import time

import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = ["fit_modal_properties", "modal_residual_weights"]


def modal_residual_weights(data, shape_weight: float = 1.0, use_std: bool = True):
    """(w_f (r,), w_s (n_M, r)) as described in the module docstring (``use_std=False``: unit
    frequency weights and ``shape_weight`` on the shapes, whatever the data's std)."""
    f = data.frequencies_hz
    r = data.n_modes
    if use_std and data.frequency_std is not None:
        s = np.asarray(data.frequency_std, dtype=float)
        s = np.maximum(s, 0.1 * np.median(s[s > 0])) if np.any(s > 0) else np.ones_like(s)
        wf = np.where(f > 0, f / (2.0 * s), 0.0)
    else:
        wf = np.where(f > 0, 1.0, 0.0)
    norms = np.linalg.norm(data.shapes, axis=0)
    if use_std and data.shape_std is not None:
        S = np.asarray(data.shape_std, dtype=float)
        floor = 0.1 * np.median(S[S > 0]) if np.any(S > 0) else 1.0
        ws = norms[None, :] / np.maximum(S, floor)
    else:
        ws = np.full(data.shapes.shape, float(shape_weight))
    ws = ws * (f > 0)[None, :]
    return wf, ws


def _paired_modes(model, data, rows, k, ref_full=None, M=None):
    f, V = model.modes(k, dense_limit=300)
    lam = (2 * np.pi * f) ** 2
    flex = np.flatnonzero(data.frequencies_hz > 0)
    if ref_full is None:
        Va = V[rows]
        num = np.abs(data.shapes[:, flex].T @ Va) ** 2
        den = np.outer(np.sum(data.shapes[:, flex] ** 2, 0), np.sum(Va ** 2, 0))
        mac = num / np.where(den > 0, den, 1)
        mac[:, lam <= 0] = -1.0
    else:
        mac = np.abs(ref_full.T @ (M @ V)) ** 2            # tracking (mass-normalized shapes)
    ri, ci = linear_sum_assignment(-mac)
    j = np.empty(flex.size, dtype=np.int64)
    j[ri] = ci
    return lam[j], V[:, j], j


def _residual(lam_a, Vsel, data, rows, wf, ws):
    flex = np.flatnonzero(data.frequencies_hz > 0)
    lam_m = data.eigenvalues[flex]
    rf = wf[flex] * (lam_a - lam_m) / lam_m
    out = [rf]
    for a, i in enumerate(flex):
        psi_m = data.shapes[:, i]
        psi_a = Vsel[rows, a]
        c = (psi_a @ psi_m) / (psi_a @ psi_a)
        out.append(ws[:, i] * (c * psi_a - psi_m) / np.linalg.norm(psi_m))
    return np.concatenate(out)


def fit_modal_properties(ps, data, rows, lo, hi, mass, max_iter=50, tol=1e-10, shape_weight=1.0,
                         h=1e-6, bar=None, use_std=False):
    """Bounded Levenberg-Marquardt on the modal-property residual. Returns a dict with
    x, history, converged, message, covariance, model, shapes (free DOF, paired, per measured mode)."""
    flex = np.flatnonzero(data.frequencies_hz > 0)
    if flex.size == 0:
        raise ValueError("method='modal' needs at least one flexible (non-zero frequency) measured mode")
    wf, ws = modal_residual_weights(data, shape_weight, use_std)
    k = min(ps.model.ndofs - 1, data.n_modes + 6)

    def evaluate(x, ref=None, M=None):
        m = ps.model_at(x, mass)
        lam, V, _ = _paired_modes(m, data, rows, k, ref, M)
        return _residual(lam, V, data, rows, wf, ws), m, V

    x = np.zeros(ps.size)
    r0, model, V = evaluate(x)
    cost = float(r0 @ r0)
    history = [dict(iteration=0, residual=np.sqrt(cost), corrected=[], seconds={}, step=0.0, _x=x.copy())]
    mu = 1e-3
    converged, message = False, f"max_iter={max_iter} reached"
    J = None
    r = r0
    for it in range(1, max_iter + 1):
        t0 = time.perf_counter()
        M = model.M()
        J = np.empty((r.size, ps.size))
        for q in range(ps.size):
            xp = x.copy()
            step = h if x[q] + h <= hi[q] else -h
            xp[q] += step
            rp, _, _ = evaluate(xp, V, M)
            J[:, q] = (rp - r) / step
        t1 = time.perf_counter()
        g = J.T @ r
        H = J.T @ J
        D = np.diag(np.maximum(np.diag(H), 1e-12 * max(np.max(np.diag(H)), 1e-300)))
        accepted = False
        for _ in range(10):
            # active set on the bounds: parameters whose step leaves the box are put on the bound
            # and held there; the others are re-solved with that (coupled) move accounted for
            free = np.ones(ps.size, dtype=bool)
            dx = np.zeros(ps.size)
            for _ in range(ps.size):
                A = H[np.ix_(free, free)] + mu * D[np.ix_(free, free)]
                dx[free] = -np.linalg.solve(A, g[free] + H[np.ix_(free, ~free)] @ dx[~free])
                xn = np.clip(x + dx, lo, hi)
                hit = (x + dx != xn) & free
                if not hit.any():
                    break
                dx[hit] = xn[hit] - x[hit]
                free &= ~hit
                if not free.any():
                    break
            xn = np.clip(x + dx, lo, hi)
            rn, mn, Vn = evaluate(xn, V, M)
            cn = float(rn @ rn)
            if cn < cost:
                accepted = True
                break
            mu *= 4.0
        step_size = float(np.max(np.abs(xn - x))) if accepted else 0.0
        if accepted:
            improvement = (cost - cn) / cost
            x, r, model, V, cost = xn, rn, mn, Vn, cn
            mu = max(mu / 3.0, 1e-12)
        history.append(dict(iteration=it, residual=np.sqrt(cost), corrected=[ps.label(q) for q in range(ps.size)],
                            _x=x.copy(),
                            seconds={"correction": time.perf_counter() - t1, "jacobian": t1 - t0}, step=step_size))
        if bar is not None:
            bar.update(1)
        if not accepted:
            converged, message = True, "no step lowers the misfit (local minimum within the bounds)"
            break
        if improvement < tol or step_size < 1e-9:
            converged, message = True, "misfit decrease below tol"
            break
    cov = None
    if J is not None and data.frequency_std is not None and data.shape_std is not None:
        # whiten the Jacobian with the measured std, whatever weights the fit used
        wf_s, ws_s = modal_residual_weights(data, use_std=True)
        w_used = np.concatenate([wf[flex]] + [ws[:, i] for i in flex])
        w_std = np.concatenate([wf_s[flex]] + [ws_s[:, i] for i in flex])
        Jw = J * (w_std / np.where(w_used > 0, w_used, 1.0))[:, None]
        cov = np.linalg.pinv(Jw.T @ Jw)
    return dict(x=x, history=history, converged=converged, message=message, covariance=cov, model=model,
                shapes=V, weights=(wf, ws))
