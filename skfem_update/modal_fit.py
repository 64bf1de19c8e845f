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
Nelson-adjoint shape derivatives, :mod:`skfem_update.sensitivity`): per iteration one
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
"""
from __future__ import annotations

import time

import numpy as np

__all__ = ["fit_modal_properties", "modal_residual_weights", "noise_weights", "default_modal_weighting",
           "FREQUENCIES_FIRST_SHAPE_WEIGHT"]

#: shape weight of the "frequencies first" default (see :func:`default_modal_weighting`)
FREQUENCIES_FIRST_SHAPE_WEIGHT = 0.01
#: up to this many DOF the fit runs with single-threaded BLAS (see :func:`_blas_limited`)
SMALL_MODEL_DOFS = 5000


def default_modal_weighting(data) -> float:
    """Shape weight of ``update(method="auto")`` when it chose "modal" (few global parameters):
    frequencies first, shapes only to decide between parameter sets that fit them equally.

    Every paired mode's relative eigenvalue error weighs 1 and its normalized shape residual
    (squared norm = 1 - MAC) weighs ``FREQUENCIES_FIRST_SHAPE_WEIGHT`` = 0.01. Why, measured on
    the SMU bridge (real data, 17 substructure factors, 5 modes at 58 sensors, SMU bounds):

    * a model with model-form error cannot reach the measured shapes, only the frequencies
      (17 factors, 5 frequencies); whitening by the measured std (each of 58 shape entries by its
      std) lets the shapes swamp the frequencies: 14.8 % max frequency error, 13/17 factors on
      a bound, for a mean MAC 0.953 (nominal 0.956);
    * unit frequency weights and shape weight w trace a front: w = 0.005 and 0.01 give the
      same fit (0.262 % max error, mean MAC 0.931: the limit "frequencies only, shapes break the
      ties"), 0.05: 0.373 % / 0.932, 0.1: 0.447 % / 0.933, 0.2: 0.97 % / 0.934; 20 random starts
      at w = 0.1 found no better basin, and a constrained search (SLSQP, max error <= 0.25 %)
      found at most MAC 0.933;
    * std-whitened frequencies with small shape weights let the mode with the widest std drift
      (mode 5, 2 % std: 0.61 % error).

    The frequency std of these data is the test-to-test scatter (0.5-2 %), not the error of the
    identified mean, so it does not say how closely the model may follow the frequencies.
    """
    return FREQUENCIES_FIRST_SHAPE_WEIGHT


def _blas_limited(ndofs: int):
    """A context that runs the fit with single-threaded BLAS on small models (``threadpoolctl``
    when installed, else a no-op). Measured on the 946-DOF bridge (2 cores, load 1.6): the
    Nelson adjoint solves (SuperLU, 59 right-hand sides) took 0.24 s each with OpenBLAS threads
    and 0.007 s single-threaded; the whole fit 30.5 s -> 3.8 s."""
    from contextlib import nullcontext

    if ndofs > SMALL_MODEL_DOFS:
        return nullcontext()
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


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


def noise_weights(data, frequency_tol: float = 1e-3, shape_tol: float = 1e-2):
    """Whitening weights (w_f (r,), w_s (n_M, r)) from the measured standard deviations, or, where
    the data carry none, from assumed ones: ``frequency_tol`` relative frequency error (the relative
    eigenvalue error has twice that std) and ``shape_tol`` x each mode's largest entry (the same
    assumptions as :func:`skfem_update.discover`). With these the misfit is a chi-square and a new
    parameter must lower it by the BIC penalty to count."""
    f = data.frequencies_hz
    if data.frequency_std is not None:
        wf, _ = modal_residual_weights(data, use_std=True)
    else:
        wf = np.where(f > 0, 1.0 / (2.0 * frequency_tol), 0.0)
    norms = np.linalg.norm(data.shapes, axis=0)
    if data.shape_std is not None:
        _, ws = modal_residual_weights(data, use_std=True)
    else:
        big = np.max(np.abs(data.shapes), axis=0)
        ws = np.broadcast_to(norms / (shape_tol * np.where(big > 0, big, 1.0)), data.shapes.shape).copy()
        ws = ws * (f > 0)[None, :]
    return wf, ws


def _paired_modes(model, data, rows, k, ref_full=None, M=None):
    """Analytical partners of the flexible measured modes: by MAC at the sensors
    (:func:`~skfem_update.correlation.pair_modes`), or, between iterations, by tracking the previous
    iterate's full shapes ``ref_full`` (:func:`~skfem_update.correlation.track_modes`)."""
    from .correlation import pair_modes, track_modes

    f, V = model.modes(k, dense_limit=300)
    lam = (2 * np.pi * f) ** 2
    flex = np.flatnonzero(data.frequencies_hz > 0)
    if ref_full is None:
        p = pair_modes(f, V[rows], data.frequencies_hz[flex], data.shapes[:, flex], mac_min=0.0)
        if p.unpaired_measured:
            raise ValueError(f"measured modes {[data.names[flex[j]] for j in p.unpaired_measured]} pair with no "
                             f"flexible mode among the model's {k} lowest")
        j = np.array([i for _, i in p.pairs], dtype=np.int64)
    else:
        j = track_modes(ref_full, V, M)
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


class _Problem:
    """The modal-property residual r(x) and its exact Jacobian.

    The Jacobian comes from the element sensitivities (:class:`~skfem_update.sensitivity.ModalLinearization`):
    Fox's eigenvalue derivatives and Nelson-adjoint sensor-shape derivatives, one factorization
    per paired mode for all parameters at once (finite differences cost an eigen-solution per
    parameter; they remain only as the test oracle)."""

    def __init__(self, ps, data, rows, mass, shape_weight, use_std, h):
        self.ps, self.data, self.rows, self.mass, self.h = ps, data, rows, mass, h
        self.flex = np.flatnonzero(data.frequencies_hz > 0)
        if self.flex.size == 0:
            raise ValueError("method='modal' needs at least one flexible (non-zero frequency) measured mode")
        self.wf, self.ws = modal_residual_weights(data, shape_weight, use_std)
        self.k = min(ps.model.ndofs - 1, data.n_modes + 6)
        self._eig = {}
        self.n_eigensolutions = 0
        self.n_factorizations = 0
        self.scheduler = None            # dask scheduler for the per-mode factorizations (None: in-process)

    def evaluate(self, x, ref=None, M=None):
        return self.evaluate_model(self.ps.model_at(x, self.mass), ref, M)

    def evaluate_model(self, m, ref=None, M=None):
        v0 = None if ref is None else np.sum(ref, axis=1)        # warm start from the tracked shapes
        f, V = m.modes(self.k, dense_limit=300, v0=v0)
        self.n_eigensolutions += 1
        lam_all = (2 * np.pi * f) ** 2
        lam, Vsel, j = _paired_modes(m, self.data, self.rows, self.k, ref, M)
        self._eig[id(m)] = (m, lam_all, V, j)          # a few recent models (LM trials, the accepted one)
        while len(self._eig) > 6:
            self._eig.pop(next(iter(self._eig)))
        return _residual(lam, Vsel, self.data, self.rows, self.wf, self.ws), m, Vsel

    def jacobian(self, model, cols):
        """d r / d x[cols] at ``model`` (the last evaluated one)."""
        from .sensitivity import ModalLinearization

        if id(model) not in self._eig:
            self.evaluate_model(model)
        _, lam_all, V, j = self._eig[id(model)]
        lin = ModalLinearization(model.K(), model.M(), lam_all, V, self.rows, modes=j, scheduler=self.scheduler)
        dlam, dphi = lin.parameter_derivatives(model, self.ps, self.mass, subset=cols)
        self.n_factorizations += lin.n_factorizations
        lam_m = self.data.eigenvalues[self.flex]
        blocks = [(self.wf[self.flex] / lam_m)[:, None] * dlam]
        for a, i in enumerate(self.flex):
            psi_m = self.data.shapes[:, i]
            psi_a = V[self.rows, j[a]]
            d = dphi[:, a, :]                                    # (n_rows, n_cols)
            aa = psi_a @ psi_a
            c = (psi_a @ psi_m) / aa
            dc = (psi_m @ d) / aa - 2.0 * c * (psi_a @ d) / aa
            blocks.append((self.ws[:, i] / np.linalg.norm(psi_m))[:, None] * (c * d + np.outer(psi_a, dc)))
        return np.vstack(blocks)

    def jacobian_fd(self, x, r, V, M, cols, hi):
        """Forward-difference Jacobian (the test oracle, n_cols eigen-solutions)."""
        J = np.empty((r.size, len(cols)))
        for a, q in enumerate(cols):
            xp = x.copy()
            step = self.h if x[q] + self.h <= hi[q] else -self.h
            xp[q] += step
            rp, _, _ = self.evaluate(xp, V, M)
            J[:, a] = (rp - r) / step
        return J


def _lm(prob, x, cols, lo, hi, max_iter, tol, history, bar=None, start=None):
    """Bounded Levenberg-Marquardt on the parameters ``cols`` from x; returns the final state."""
    ps = prob.ps
    r, model, V = start if start is not None else prob.evaluate(x)
    cost = float(r @ r)
    mu = 1e-3
    J = None
    converged, message = False, f"max_iter={max_iter} reached"
    cols = np.asarray(cols, dtype=np.int64)
    lo_c, hi_c = lo[cols], hi[cols]
    for it in range(1, max_iter + 1):
        t0 = time.perf_counter()
        M = model.M()
        J = prob.jacobian(model, cols)
        t1 = time.perf_counter()
        g = J.T @ r
        H = J.T @ J
        D = np.diag(np.maximum(np.diag(H), 1e-12 * max(np.max(np.diag(H)), 1e-300)))
        accepted = False
        xc = x[cols]
        for _ in range(10):
            # active set on the bounds: parameters whose step leaves the box are put on the bound
            # and held there; the others are re-solved with that (coupled) move accounted for
            free = np.ones(cols.size, dtype=bool)
            dx = np.zeros(cols.size)
            for _ in range(cols.size):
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
            xn = x.copy()
            xn[cols] = np.clip(xc + dx, lo_c, hi_c)
            rn, mn, Vn = prob.evaluate(xn, V, M)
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
        if history is not None:
            history.append(dict(iteration=len(history), residual=np.sqrt(cost),
                                corrected=[ps.label(q) for q in cols], _x=x.copy(),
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
    return dict(x=x, r=r, model=model, V=V, cost=cost, J=J, cols=cols, converged=converged, message=message)


def fit_modal_properties(ps, data, rows, lo, hi, mass, max_iter=50, tol=1e-10, shape_weight=1.0,
                         h=1e-6, bar=None, use_std=False, sparse=False, max_terms=None, scheduler=None):
    """Bounded Levenberg-Marquardt on the modal-property residual (all parameters, or a sparse
    greedy selection with ``sparse=True``). Returns a dict with x, history, converged, message,
    covariance, model, shapes (free DOF, paired, per measured flexible mode), selected."""
    prob = _Problem(ps, data, rows, mass, shape_weight, use_std, h)
    prob.scheduler = scheduler
    flex, wf, ws = prob.flex, prob.wf, prob.ws
    x = np.zeros(ps.size)
    history = [dict(iteration=0, residual=None, corrected=[], seconds={}, step=0.0, _x=x.copy())]
    selected = []
    with _blas_limited(ps.model.ndofs):
        start = prob.evaluate(x)
        history[0]["residual"] = float(np.linalg.norm(start[0]))
        if sparse:
            out, selected = _greedy_modal(prob, lo, hi, max_iter, tol, history, max_terms, start, use_std)
        else:
            out = _lm(prob, x, np.arange(ps.size), lo, hi, max_iter, tol, history, bar, start)
    x, model, V, J, converged, message = out["x"], out["model"], out["V"], out["J"], out["converged"], \
        out["message"]
    if J is not None and out["cols"].size < ps.size:
        Jf = np.zeros((J.shape[0], ps.size))
        Jf[:, out["cols"]] = J
        J = Jf
    cov = None
    if J is not None and data.frequency_std is not None and data.shape_std is not None:
        # whiten the Jacobian with the measured std, whatever weights the fit used
        wf_s, ws_s = modal_residual_weights(data, use_std=True)
        w_used = np.concatenate([wf[flex]] + [ws[:, i] for i in flex])
        w_std = np.concatenate([wf_s[flex]] + [ws_s[:, i] for i in flex])
        Jw = J * (w_std / np.where(w_used > 0, w_used, 1.0))[:, None]
        cov = np.linalg.pinv(Jw.T @ Jw)
    return dict(x=x, history=history, converged=converged, message=message, covariance=cov, model=model,
                shapes=V, weights=(wf, ws), selected=selected)


def _greedy_modal(prob, lo, hi, max_iter, tol, history, max_terms, start, whitened):
    """Forward selection on the modal-property residual: add the parameter with the largest
    linearized decrease (projected on the selected ones' columns), refit the set by LM, keep it
    while the decrease is significant. Whitened residuals (measured std): a decrease must exceed
    2 ln(N) (BIC, N residuals); otherwise it must be more than 10 % of the misfit."""
    ps = prob.ps
    x = np.zeros(ps.size)
    r, model, V = start
    cost0 = cost = float(r @ r)
    N = r.size
    max_terms = max_terms or max(1, N // 4)
    S: list = []
    state = dict(x=x, r=r, model=model, V=V, cost=cost, J=None, cols=np.zeros(0, dtype=np.int64),
                 converged=True, message="no parameter lowers the misfit significantly")
    everything = np.arange(ps.size)
    while len(S) < max_terms:
        J = prob.jacobian(state["model"], everything)
        A, g = J.copy(), state["r"].copy()
        if S:
            Q, _ = np.linalg.qr(J[:, S])
            A -= Q @ (Q.T @ A)
            g -= Q @ (Q.T @ g)
        nrm = np.einsum("ij,ij->j", A, A)
        gain = np.where(nrm > 1e-24 * max(nrm.max(), 1e-300), (A.T @ g) ** 2 / np.where(nrm > 0, nrm, 1), 0.0)
        gain[S] = -1.0
        best = None
        for k in np.argsort(gain)[::-1][:3]:
            if gain[k] <= 0:
                continue
            trial = _lm(prob, state["x"].copy(), S + [int(k)], lo, hi, max_iter, tol, None,
                        start=(state["r"], state["model"], state["V"]))
            if best is None or trial["cost"] < best[1]["cost"]:
                best = (int(k), trial)
        if best is None:
            break
        k, trial = best
        drop = state["cost"] - trial["cost"]
        significant = drop > 2.0 * np.log(N) if whitened else drop > 0.1 * state["cost"]
        if not significant:
            state["message"] = (f"adding {ps.label(k)} lowers the misfit by {drop:.3g} only "
                                f"({'BIC' if whitened else '10 % rule'}): stop")
            break
        S.append(k)
        state = trial
        history.append(dict(iteration=len(history), residual=np.sqrt(state["cost"]),
                            corrected=[ps.label(q) for q in S], _x=state["x"].copy(), seconds={}, step=0.0))
        if state["cost"] <= tol * cost0:
            state["message"] = "misfit below tol * initial"
            break
    state["converged"] = True
    return state, S
