"""The paper's algorithm (``method="sbebe"``): the staggered loop of Eq. 13 / 24 with zooming.

Each iteration (i) expands the measured shapes with the current model (Eq. 15), (ii) forms the
modal dynamic residuals R_i = Z_i v_i (Eq. 10 / 28), (iii) chooses the parameters to correct (all,
or the paper's zoom: Eq. 28-31 with Appendix B thresholds) and (iv) corrects them by truncated-SVD
least squares on B dp = -R (Eq. 25; :func:`~skfem_update.methods.modal_force.gn_step`).

``projection=True`` (default) solves the joint Gauss-Newton problem in (v_N, p): the columns of B are
projected onto the complement of range(Z_N) (variable projection), so the correction accounts for the
unmeasured DOF moving with it; ``projection=False`` is the paper's staggered step.
"""
from __future__ import annotations

import time

import numpy as np

from ..linalg.threads import limited_threads
from ..problem import UpdateProblem
from ..progress import progress_bar
from ..result import UpdateResult
from .modal_force import ForceProblem, finish, gn_step, initial_history, start

__all__ = ["run", "sbebe_loop", "zoom_set", "appendix_b_threshold", "at_bound_pushing"]


def run(problem: UpdateProblem, weights: np.ndarray, zoom: bool) -> UpdateResult:
    """``method="sbebe"``: the paper's loop, zoomed or on every parameter."""
    fp, st, J0 = start(problem, weights)
    history = initial_history(st)
    bar = progress_bar(problem.progress, problem.max_iter, "update (sbebe)")
    try:
        if problem.max_iter == 0:      # nothing to do (e.g. discover's correlation run)
            converged, message = False, "max_iter=0: no iteration"
        else:
            with limited_threads(problem.model.ndofs):
                st, converged, message = sbebe_loop(fp, st, J0, history, zoom, bar)
    finally:
        if bar is not None:
            bar.close()
    return finish(fp, st, J0, history, "sbebe" + (" + zoom" if zoom else " (no zoom)"), [], converged, message)


def sbebe_loop(fp: ForceProblem, st, J0: float, history: list, zoom: bool, bar) -> tuple:
    """The paper's staggered iterations: zoomed (or all) parameters, one bounded Gauss-Newton
    correction each (Eq. 25); returns (state, converged, message)."""
    pr = fp.problem
    ps, mass, w2, lo, hi = pr.space, pr.mass, pr.data.eigenvalues, pr.lo, pr.hi
    max_iter, tol, shrink = pr.max_iter, fp.opts.tol, fp.opts.shrink
    prev_dx, prev_set = None, np.zeros(0, dtype=np.int64)
    for it in range(1, max_iter + 1):
        if pr.limit.expired():
            return st, False, f"time limit {pr.limit.max_seconds:g} s reached after {it - 1} iterations"
        t0 = time.perf_counter()
        subset = zoom_set(ps, st, w2, mass, shrink, prev_dx, prev_set) if zoom else np.arange(ps.size)
        if subset.size:
            subset = subset[~at_bound_pushing(fp.objective, st, subset, lo, hi)]
        t1 = time.perf_counter()
        st_new, dx_sub, info = gn_step(fp, st, subset)
        t2 = time.perf_counter()
        dx = np.zeros(ps.size)
        dx[subset] = dx_sub
        improvement = (st.J - st_new.J) / st.J if st.J > 0 else 0.0
        st = st_new
        history.append(dict(iteration=it, residual=np.sqrt(st.J), _x=st.x.copy(),
                            corrected=[ps.label(k) for k in subset],
                            seconds={"selection": t1 - t0, "correction": t2 - t1 - fp.expansion_seconds,
                                     "expansion": fp.expansion_seconds},
                            step=float(np.max(np.abs(dx))) if dx.size else 0.0, rank=info))
        if bar is not None:
            bar.update(1)
        prev_dx, prev_set = dx, subset
        if st.J <= tol * J0:
            return st, True, "residual below tol * initial"
        if 0 <= improvement < tol and np.max(np.abs(dx), initial=0) < np.sqrt(tol):
            return st, True, "stagnated (no further decrease)"
    return st, False, f"max_iter={max_iter} reached; residual {np.sqrt(st.J):.3e} (initial {np.sqrt(J0):.3e})"


def zoom_set(ps, st, w2, mass, shrink, prev_dx, prev_set):
    """Paper Eq. 28-31 with Appendix B thresholds: DOF -> elements -> parameters."""
    # Eq. 28: modal force error per DOF (largest over modes of the weighted residual)
    ER = np.max(np.abs(np.column_stack([st.weights[i] * st.R[i] for i in range(len(st.R))])), axis=1)
    lR = appendix_b_threshold(ER, shrink)
    dofs = np.flatnonzero(ER >= lR)
    inc = ps.incidence(st.model)
    cand = np.flatnonzero(np.asarray(inc[:, dofs].sum(axis=1)).ravel() > 0)
    if cand.size == 0:
        return cand
    # Eq. 29-30: sum over modes of || d_k,i L v_i || times the previous correction
    Bs = ps.columns(st.model, st.V, w2, mass, cand)
    score = np.zeros(cand.size)
    for i, B in enumerate(Bs):
        score += st.weights[i] * np.sqrt(np.asarray(B.multiply(B).sum(axis=0)).ravel())
    if prev_dx is not None and prev_set.size:
        # the paper multiplies by |previous correction|, which is zero at the first iteration and
        # for parameters not corrected before: those keep factor 1; the others get
        # |dx_prev| / max |dx_prev| so that within an element the parameter that moved is preferred
        m = np.max(np.abs(prev_dx[prev_set]))
        was = np.isin(cand, prev_set)
        if m > 0:
            score[was] *= np.abs(prev_dx[cand[was]]) / m
    ld = appendix_b_threshold(score, shrink)
    return cand[score >= ld]


def at_bound_pushing(objective, st, subset, lo, hi):
    """Parameters sitting at a bound whose steepest-descent direction pushes further out."""
    x = st.x
    at_lo = x[subset] <= lo[subset] + 1e-14
    at_hi = x[subset] >= hi[subset] - 1e-14
    if not (at_lo.any() or at_hi.any()):
        return np.zeros(subset.size, dtype=bool)
    A, g = objective.system(st, subset)
    grad = A.T @ g                      # dJ/dx / 2
    return (at_lo & (grad > 0)) | (at_hi & (grad < 0))


def appendix_b_threshold(errors: np.ndarray, s: float = 1.0) -> float:
    """Threshold l of the paper's Appendix B on an error distribution.

    Sort ER descending; area = sum ER, area* = ER(1) n; j = round(s (area / area*) n) (at least 1);
    l = ER(j). Entries >= l are "retained".

    Examples
    --------
    >>> appendix_b_threshold(np.array([10.0, 0.1, 0.1, 0.1]))      # localized: keep one
    10.0
    >>> appendix_b_threshold(np.ones(4))                            # uniform: keep all
    1.0
    """
    er = np.sort(np.abs(np.asarray(errors, dtype=float)))[::-1]
    n = er.size
    if n == 0 or er[0] == 0:
        return np.inf
    j = int(round(s * er.sum() / (er[0] * n) * n))
    j = min(max(j, 1), n)
    return float(er[j - 1])
