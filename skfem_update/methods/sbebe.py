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

import dataclasses
import time
from typing import TYPE_CHECKING

import numpy as np

from ..linalg.threads import limited_threads
from ..optimize.solvers import projected_gains
from ..problem import UpdateProblem
from ..progress import progress_bar
from ..result import UpdateResult
from .modal_force import ForceProblem, finish, gn_step, initial_history, start, warn_in_process

if TYPE_CHECKING:
    from tqdm import tqdm
    from ..objective import ModalForceResidual, ModalForceState

__all__ = ["run", "sbebe_loop", "zoom_set", "appendix_b_threshold", "at_bound_pushing", "ZOOM_READING"]


#: what "sbebe" keeps in this process when it is given a scheduler, and why (the UserWarning's text)
IN_PROCESS = ("the expansions of Eq. 15 (one factorization per mode and state) run on it; the sensitivity blocks "
              "(Eq. 26 columns and the projections Q_i^T B_i), the zoom scores and the SVD of Eq. 25 stay in this "
              "process: element products and small dense algebra on what the expansions return, which a task "
              "would have to send back to a worker with the model at x (Q_i alone is n x n_M floats per mode)")


def run(problem: UpdateProblem, weights: np.ndarray, zoom: bool) -> UpdateResult:
    """``method="sbebe"``: the paper's loop, zoomed or on every parameter.

    With ``problem.scheduler`` the expansions of every state (one task per mode,
    :func:`~skfem_update.linalg.expansion.expand_modes`) run on it; the rest of each iteration stays
    in this process, as a ``UserWarning`` says (:data:`IN_PROCESS`)."""
    warn_in_process(problem.scheduler, "sbebe", IN_PROCESS)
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


def sbebe_loop(fp: ForceProblem, st: ModalForceState, J0: float, history: list, zoom: bool, bar: tqdm | None) -> tuple:
    """The paper's staggered iterations: zoomed (or all) parameters, one bounded Gauss-Newton
    correction each (Eq. 25); returns (state, converged, message).

    Converged means the modal force residual reached its floor, J <= tol J0. Any other stop says
    where it stopped: "stagnated" when the step no longer lowers the residual (with zooming: not
    even with Appendix B's s = 1, which retains the most), the time limit, else max_iter."""
    pr = fp.problem
    ps, lo, hi = pr.space, pr.lo, pr.hi
    max_iter, tol, shrink = pr.max_iter, fp.opts.tol, fp.opts.shrink
    prev_dx = None
    for it in range(1, max_iter + 1):
        if pr.limit.expired():
            return st, False, f"time limit {pr.limit.max_seconds:g} s reached after {it - 1} iterations"
        t_sel = t_cor = t_exp = 0.0
        for s_ in ((shrink, 1.0) if zoom and shrink < 1.0 else (shrink,)):
            t0 = time.perf_counter()
            if zoom:
                subset, system = zoom_set(fp, st, s_, prev_dx)
            else:
                subset, system = np.arange(ps.size), fp.objective
            if subset.size:
                subset = subset[~at_bound_pushing(system, st, subset, lo, hi)]
            t1 = time.perf_counter()
            st_new, dx_sub, info = _zoom_step(fp, st, subset, system) if zoom else gn_step(fp, st, subset)
            t_exp += fp.expansion_seconds
            t_sel, t_cor = t_sel + t1 - t0, t_cor + time.perf_counter() - t1 - fp.expansion_seconds
            if st_new.J < st.J:
                break
        dx = np.zeros(ps.size)
        dx[subset] = dx_sub
        improvement = (st.J - st_new.J) / st.J if st.J > 0 else 0.0
        st = st_new
        history.append({"iteration": it, "residual": np.sqrt(st.J), "_x": st.x.copy(),
                        "corrected": [ps.label(k) for k in subset],
                        "seconds": {"selection": t_sel, "correction": t_cor, "expansion": t_exp},
                        "step": float(np.max(np.abs(dx))) if dx.size else 0.0, "rank": info})
        if bar is not None:
            bar.update(1)
        prev_dx = dx
        if st.J <= tol * J0:
            return st, True, "residual below tol * initial"
        if 0 <= improvement < tol and np.max(np.abs(dx), initial=0) < np.sqrt(tol):
            return st, False, (f"stagnated (no further decrease): residual {np.sqrt(st.J):.3e} = "
                               f"{np.sqrt(st.J / J0):.3g} of the initial, above the floor sqrt(tol) = "
                               f"{np.sqrt(tol):.3g}")
    return st, False, f"max_iter={max_iter} reached; residual {np.sqrt(st.J):.3e} (initial {np.sqrt(J0):.3e})"


def at_bound_pushing(objective: ModalForceResidual, st: ModalForceState, subset: np.ndarray, lo: np.ndarray,
                     hi: np.ndarray) -> np.ndarray:
    """Parameters sitting at a bound whose steepest-descent direction pushes further out."""
    x = st.x
    at_lo = x[subset] <= lo[subset] + 1e-14
    at_hi = x[subset] >= hi[subset] - 1e-14
    if not (at_lo.any() or at_hi.any()):
        return np.zeros(subset.size, dtype=bool)
    A, g = objective.system(st, subset)
    grad = A.T @ g                      # dJ/dx / 2
    return (at_lo & (grad > 0)) | (at_hi & (grad < 0))


#: The reading of the paper's zoom (Eq. 28-31) that ``update(method="sbebe", zoom=True)`` uses.
#: Each entry names one choice where the paper is ambiguous (see :func:`zoom_set`); the
#: alternatives stay selectable so that ``benchmarks/bench_zoom.py`` can measure them side by side.
ZOOM_READING = {"dofs": "rhs", "threshold": "global", "factor": "own_step", "persist": True, "step": "damped"}


def zoom_set(fp: ForceProblem, st: ModalForceState, shrink: float, prev_dx: np.ndarray | None = None) -> tuple:
    """(the parameters corrected at this iteration, the correction system at ``st``): paper Eq. 28-31
    with Appendix B thresholds.

    DOF -> elements -> parameters, as in Sec. IV.A:

    1. Eq. 30 score of every parameter k: ``||d_k L v|| x |dp_k|``, the size of the modal force
       residual that parameter's correction removes. ``dp_k`` is its own least-squares correction
       of the current residual (Eq. 25 for that parameter alone), restricted to what one step may
       do (``max_step`` and the bounds), so the score is the square root of the linearized
       decrease of the objective, sqrt((B_k^T R)^2 / ||B_k||^2) when unrestricted.
    2. Eq. 28 DOF set: the paper selects the elements "connected to degrees of freedom where the
       right-hand side B^T R is relatively important, that is, where the modal dynamic residuals
       are the largest". Both halves agree with complete data; with a few sensors the expanded
       residual is a combination of the sensors' dynamic flexibility columns (it lies in
       null(Z_N^T)) and is largest near the sensors, not at the error. We take the first half:
       the error of DOF j is the largest score of a parameter whose element touches j
       (``dofs="residual"``: max_i |w_i R_ij|, the second half). Appendix B threshold l_R.
    3. Elements connected to those DOF; Eq. 31: their parameters whose score is >= l_d, Appendix
       B over all these parameters (``threshold="element"``: within each element, the literal
       "in a given element"; for a truss, whose relative A and E have the same column, that keeps
       every parameter of every element in the set and smears the correction).
    4. Eq. 30's factor |previous correction| (zero at the first iteration): a parameter that has
       been corrected stays in the set (``persist``), so the corrections of earlier iterations are
       refitted with the new parameters (Table 1 of the paper re-selects A24 and A46 in most
       iterations) instead of frozen. ``factor="sensitivity"`` is the other reading: column norms
       times |previous increment| / max, factor 1 where there is none; it never looks at the
       residual and keeps the largest-strain elements, not the erroneous ones.

    Measured alternatives (V.A complete data and 10 random 7-sensor draws, held-out trusses and a
    frame): ``benchmarks/bench_zoom.py --only readings,variants``.
    """
    r = ZOOM_READING
    ps = fp.ps
    A, g = fp.objective.system(st, np.arange(ps.size))
    system = _ZoomSystem(fp.objective, st, A, g)
    score = _own_step_scores(fp, st, A, g) if r["factor"] == "own_step" else _sensitivity_scores(fp, st, prev_dx)
    inc = ps.incidence(st.model)
    if r["dofs"] == "rhs":
        ER = inc.multiply(score[:, None]).tocsc().max(axis=0).toarray().ravel()
    else:
        ER = np.max(np.abs(np.column_stack([st.weights[i] * st.R[i] for i in range(len(st.R))])), axis=1)
    dofs = np.flatnonzero(ER >= appendix_b_threshold(ER, shrink))
    cand = np.flatnonzero(np.asarray(inc[:, dofs].sum(axis=1)).ravel() > 0)
    if r["threshold"] == "global":
        new = cand[score[cand] >= appendix_b_threshold(score[cand], shrink)]
    else:
        new = _within_elements(ps, cand, score, shrink)
    if r["persist"]:
        new = np.union1d(new, np.flatnonzero(st.x != 0))
    return np.unique(new), system


def _within_elements(ps, cand, score, shrink):
    """Eq. 31 read "in a given element": Appendix B's threshold over each element's parameters."""
    el = ps.group_of[cand] * (int(ps.element_of.max()) + 1) + ps.element_of[cand]
    keep = np.zeros(cand.size, dtype=bool)
    for e in np.unique(el):
        sel = el == e
        keep[sel] = score[cand[sel]] >= appendix_b_threshold(score[cand[sel]], shrink)
    return cand[keep]


def _own_step_scores(fp: ForceProblem, st, A, g):
    """Eq. 30 with each parameter's own admissible correction: ||A_k|| |dp_k|, dp_k the
    least-squares correction of the residual by parameter k alone, clipped to the step limit and
    the bounds (a parameter whose column is nearly blind to the data would need an absurd change
    to explain the residual; it explains only what one step may do)."""
    x = st.x
    lo = np.maximum(fp.problem.lo - x, -fp.opts.max_step)
    hi = np.minimum(fp.problem.hi - x, fp.opts.max_step)
    return np.sqrt(np.maximum(projected_gains(A, g, [], lo, hi), 0.0))


def _sensitivity_scores(fp: ForceProblem, st, prev_dx):
    """The other reading of Eq. 30, literally: sum over modes of w_i ||d_k,i L v_i||, times
    |previous increment| / max |previous increment| where the parameter was corrected at the
    previous iteration and 1 elsewhere."""
    pr = fp.problem
    Bs = fp.ps.columns(st.model, st.V, pr.data.eigenvalues, pr.mass)
    score = sum(st.weights[i] * np.sqrt(np.asarray(B.multiply(B).sum(axis=0)).ravel()) for i, B in enumerate(Bs))
    if prev_dx is not None and np.any(prev_dx != 0):
        was = prev_dx != 0
        score[was] *= np.abs(prev_dx[was]) / np.max(np.abs(prev_dx))
    return score


class _ZoomSystem:
    """The objective with the correction system of one state computed once (for every parameter, by
    :func:`zoom_set`) and sliced per subset; ``mu > 0`` appends Levenberg-Marquardt rows ``mu I``.
    Other states go to the objective."""

    def __init__(self, objective, st, A, g, mu=0.0):
        self.objective, self.st, self.A, self.g, self.mu = objective, st, A, g, float(mu)

    def system(self, st, subset):
        if st is not self.st:
            return self.objective.system(st, subset)
        A = self.A[:, subset]
        if self.mu == 0.0:
            return A, self.g
        n = A.shape[1]
        return np.vstack([A, self.mu * np.eye(n)]), np.concatenate([self.g, np.zeros(n)])

    def state(self, *args, **kw):
        return self.objective.state(*args, **kw)


def _damping(A, g, max_step, rcond):
    """The smallest Levenberg-Marquardt parameter mu whose step (A^T A + mu^2 I)^-1 A^T g has no
    component above ``max_step`` (0 when the Gauss-Newton step is within it). Damping shortens
    the poorly determined directions first; scaling the whole step down (the plain step control)
    lets a nearly blind parameter's huge component set the length and stalls the others."""
    if A.shape[1] == 0:
        return 0.0
    U_, s, Wt = np.linalg.svd(A, full_matrices=False)
    if s.size == 0 or s[0] == 0:
        return 0.0
    keep = s > rcond * s[0]
    c, s, W = U_[:, keep].T @ g, s[keep], Wt[keep].T

    def size(mu):
        return float(np.max(np.abs(W @ (c * s / (s ** 2 + mu ** 2)))))

    if size(0.0) <= max_step:
        return 0.0
    lo_, hi_ = 1e-8 * s[-1], 1e4 * s[0]
    for _ in range(60):
        mid = np.sqrt(lo_ * hi_)
        lo_, hi_ = (mid, hi_) if size(mid) > max_step else (lo_, mid)
    return hi_


def _zoom_step(fp: ForceProblem, st, subset, system):
    """The bounded Gauss-Newton correction of the zoomed set (Eq. 25) with the backtracking of
    :func:`~skfem_update.methods.modal_force.gn_step`, Levenberg-Marquardt damped to the step limit
    (``ZOOM_READING["step"] == "damped"``; "scaled": the plain step control). ``system``: the
    :class:`_ZoomSystem` at ``st``."""
    mu = 0.0
    if subset.size and ZOOM_READING["step"] == "damped":
        mu = _damping(system.A[:, subset], system.g, fp.opts.max_step, fp.opts.rcond)
    sub = dataclasses.replace(fp, objective=_ZoomSystem(fp.objective, st, system.A, system.g, mu))
    out = gn_step(sub, st, subset)
    fp.expansion_seconds = sub.expansion_seconds
    return out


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
