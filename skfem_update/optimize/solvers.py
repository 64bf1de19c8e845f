"""Solvers shared by every method, written against :class:`skfem_update.objective.Objective`.

* :func:`bounded_step` -- the one Gauss-Newton step: bounded, optionally damped, rank-truncated
  linear least squares (active set on the bounds, truncated SVD on the free parameters). Used by the
  paper's correction (Eq. 25, :mod:`skfem_update.methods.modal_force`), the region search's factor
  steps (:mod:`skfem_update.methods.regions`, :mod:`skfem_update.methods.refine`), discovery's strength
  fits (:mod:`skfem_update.discovery.fitting`, ``discovery.core``) and :func:`levenberg_marquardt`.
* :func:`first_decrease` -- the one acceptance loop: trial steps (halved, or more damped) until one
  lowers the true objective.
* :func:`levenberg_marquardt` -- the one LM driver: bounded LM on a subset of the parameters
  (``method="modal"``, the refits of "modal-greedy", discovery's joint strength fits). Per
  iteration: one Jacobian (for the modal objectives one factorization per paired mode) and one
  evaluation (one eigen-solution) per trial step.
* :func:`tsvd_solve` -- truncated-SVD least squares, the kernel of :func:`bounded_step`.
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
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from tqdm import tqdm

    from ..objective import Objective, Point

__all__ = ["levenberg_marquardt", "bounded_step", "first_decrease", "tsvd_solve", "projected_gains"]


def tsvd_solve(A: np.ndarray, g: np.ndarray, rcond: float) -> tuple[np.ndarray, int]:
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


def projected_gains(A: ArrayLike, g: ArrayLike, chosen: Iterable[int], lo: ArrayLike | None = None,
                    hi: ArrayLike | None = None) -> np.ndarray:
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


def _free_solve(A, rhs, free, rcond, sqrt_mu, scale):
    """TSVD solution of the free columns' system, the damping rows appended when ``sqrt_mu`` > 0."""
    Af = A[:, free]
    if sqrt_mu > 0.0 and Af.shape[1]:
        Af = np.vstack([Af, np.diag(sqrt_mu * scale[free])])
        rhs = np.concatenate([rhs, np.zeros(Af.shape[1])])
    return tsvd_solve(Af, rhs, rcond)


class _Box:
    """The linear least-squares problem of :func:`bounded_step` in the step ``dx``: the system, the
    bounds on ``dx``, the damping; ``solve(free, dx)`` is the TSVD solution of the free parameters
    with the others held at ``dx``."""

    def __init__(self, A, r, lo_d, hi_d, rcond, damping, scale):
        self.A, self.r, self.lo, self.hi, self.rcond = A, r, lo_d, hi_d, rcond
        self.damping, self.scale = damping, scale
        self.sqrt_mu = float(np.sqrt(damping)) if damping > 0 else 0.0

    def solve(self, free, dx):
        d, rank = _free_solve(self.A, self.r + self.A[:, ~free] @ dx[~free], free, self.rcond, self.sqrt_mu,
                              self.scale)
        z = dx.copy()
        z[free] = d
        return z, rank

    def wrong_side(self, free, dx):
        """Held parameters whose gradient points back into the box (the KKT conditions fail)."""
        res = self.A @ dx + self.r
        grad = self.A.T @ res + self.damping * self.scale ** 2 * dx
        tol = 1e-10 * np.linalg.norm(self.A, axis=0) * max(float(np.linalg.norm(res)), 1e-300)
        back = ~free & (((dx <= self.lo) & (grad < -tol)) | ((dx >= self.hi) & (grad > tol)))
        return back, np.abs(grad)


def _clip_and_hold(box, n):
    """First pass: free parameters whose step leaves the box are put on the bound and held there,
    the others re-solved with that (coupled) move, until none leaves. Returns (dx, free, rank)."""
    free, dx, rank = np.ones(n, dtype=bool), np.zeros(n), 0
    for _ in range(n + 1):
        dx, rank = box.solve(free, dx)
        out = free & ((dx < box.lo) | (dx > box.hi))
        if not out.any():
            break
        dx[out] = np.clip(dx[out], box.lo[out], box.hi[out])
        free &= ~out
    return dx, free, rank


def _release(box, dx, free, rank, n):
    """Second pass (bounded-variable least squares, Stark and Parker): while a held parameter's
    gradient points into the box, free it and re-solve, moving from the feasible ``dx`` towards the
    new solution only as far as the box allows (those reaching a bound are held). Returns (dx, rank)."""
    for _ in range(3 * n + 3):
        back, g = box.wrong_side(free, dx)
        if not back.any():
            break
        free[int(np.argmax(np.where(back, g, -1.0)))] = True
        for _ in range(n + 1):
            z, rank = box.solve(free, dx)
            out = free & ((z < box.lo) | (z > box.hi))
            if not out.any():
                dx = z
                break
            with np.errstate(divide="ignore", invalid="ignore"):
                lim = np.where(z < box.lo, (box.lo - dx) / (z - dx), (box.hi - dx) / (z - dx))
            alpha = float(np.clip(np.min(lim[out]), 0.0, 1.0))
            dx = np.clip(dx + alpha * (z - dx), box.lo, box.hi)
            hit = out & (lim <= alpha + 1e-14)
            dx[hit] = np.where(z[hit] < box.lo[hit], box.lo[hit], box.hi[hit])
            free &= ~hit
    return dx, rank


def bounded_step(A: ArrayLike, r: ArrayLike, x: ArrayLike, lo: ArrayLike, hi: ArrayLike, *, rcond: float = 1e-12,
                 damping: float = 0.0, scale: ArrayLike | None = None) -> tuple[np.ndarray, int]:
    """The Gauss-Newton step of every solver: ``dx`` minimizing ``|A dx + r|^2 + damping |diag(scale) dx|^2``
    with ``lo <= x + dx <= hi``, each free subproblem solved by truncated SVD (:func:`tsvd_solve`,
    rank rule ``s_k > rcond * s_max``). Returns ``(dx, rank)``, the rank of the last free subproblem.

    Active set on the bounds: the free parameters whose step leaves the box are put on the bound and
    held there, the others re-solved with that (coupled) move; then, while a held parameter's
    gradient points back into the box (the Karush-Kuhn-Tucker conditions fail), it is released and
    the step re-solved within the box (bounded-variable least squares), so that the step is the
    box-constrained minimizer of the linear model, not only a feasible point. A start ``x`` outside
    the box is moved onto it. With ``damping`` (Levenberg-Marquardt) the system is full rank and the
    rank rule need not truncate; ``scale`` defaults to ones (Tikhonov damping).

    Examples
    --------
    >>> import numpy as np
    >>> A = np.eye(2)
    >>> dx, rank = bounded_step(A, np.array([-2.0, 1.0]), np.zeros(2), -np.ones(2), np.ones(2))
    >>> dx.tolist(), rank
    ([1.0, -1.0], 1)
    """
    A, r = np.asarray(A, dtype=float), np.asarray(r, dtype=float)
    x = np.asarray(x, dtype=float)
    n = x.size
    scale = np.ones(n) if scale is None else np.asarray(scale, dtype=float)
    box = _Box(A, r, np.asarray(lo, dtype=float) - x, np.asarray(hi, dtype=float) - x, rcond, damping, scale)
    dx, free, rank = _clip_and_hold(box, n)
    dx, rank = _release(box, dx, free, rank, n)
    return np.clip(dx, box.lo, box.hi), rank


def first_decrease(trial: Callable[[int], Any], cost: Callable[[Any], float], current: float, max_trials: int, *,
                   accept_equal: bool = False) -> tuple[Any, Any, int]:
    """The acceptance loop of every solver: evaluate ``trial(0)``, ``trial(1)``, ... (a shorter step,
    or a more damped one) until one's ``cost`` is below ``current`` (or equal, ``accept_equal``).

    Returns ``(accepted, best, k)``: the accepted trial (None when none of the ``max_trials``
    lowered the cost), the lowest-cost trial evaluated (the earliest on ties; None when no trial ran)
    and the number of trials evaluated. A trial whose cost is not a number counts as infinite.

    Examples
    --------
    >>> acc, best, k = first_decrease(lambda k: 0.5 ** k, lambda t: (t - 0.3) ** 2, 0.05, 6)
    >>> acc, k
    (0.5, 2)
    """
    accepted, best, best_cost, k = None, None, np.inf, 0
    for k in range(1, max_trials + 1):
        t = trial(k - 1)
        c = cost(t)
        c = np.inf if c is None or not np.isfinite(c) else float(c)
        if best is None or c < best_cost:
            best, best_cost = t, c
        if c < current or (accept_equal and c <= current):
            accepted = t
            break
    return accepted, best, k


#: failures of a trial point's evaluation (e.g. a part at a zero factor leaves DOF with neither
#: stiffness nor mass; a singular or non-converging eigen-solution): the trial counts as a rise
TRIAL_ERRORS = (ValueError, RuntimeError, np.linalg.LinAlgError, ArithmeticError)


#: second-order correction: tried only when it is at most this fraction of the step it corrects
#: (in the Marquardt-scaled norm; Transtrum and Sethna's acceptance ratio of geodesic acceleration)
SOC_RATIO = 0.75


def _lm_trials(obj, p, J, cols, lo_c, hi_c, mu, max_trials, second_order=False):
    """(accepted point or None, trials evaluated): the damped steps mu, 4 mu, 16 mu, ... from ``p``
    until one lowers the cost; damping scaled by diag(J^T J) (Marquardt). A trial whose evaluation
    fails (:data:`TRIAL_ERRORS`) has an infinite cost.

    ``second_order``: a rejected step ``dx`` is corrected once before the damping grows. Its
    evaluation gives the residual's nonlinear part ``c = r(x + dx) - r - J dx`` for free; the
    correction ``a`` is the damped bounded least-squares solution of ``J a = -c`` and ``x + dx + a``
    is evaluated when ``|a| <= SOC_RATIO |dx|`` (the second-order correction of SQP methods, or
    geodesic acceleration along the step: Transtrum and Sethna 2012). It bends the step along a
    curved valley of the misfit, where a linear step leaves the valley by O(|dx|^2) and plain LM can
    only take ever shorter steps along it (many sloppy parameters fitted to noise-free data)."""
    h = np.einsum("ij,ij->j", J, J)
    scale = np.sqrt(np.maximum(h, 1e-12 * max(float(np.max(h, initial=0.0)), 1e-300)))
    xc = p.x[cols]

    def at(dx):
        xn = p.x.copy()
        xn[cols] = np.clip(xc + dx, lo_c, hi_c)
        try:
            return obj.at(xn, near=p)
        except TRIAL_ERRORS:            # a model that cannot be solved there: the step is rejected
            return type(p)(x=xn, r=np.full(p.r.size, np.inf))

    def trial(k):
        damping = mu * 4.0 ** k
        dx, _ = bounded_step(J, p.r, xc, lo_c, hi_c, rcond=0.0, damping=damping, scale=scale)
        q = at(dx)
        if not second_order or q.cost < p.cost or not np.all(np.isfinite(q.r)):
            return q
        a, _ = bounded_step(J, q.r - p.r - J @ dx, xc + dx, lo_c, hi_c, rcond=0.0, damping=damping, scale=scale)
        if not np.linalg.norm(scale * a) <= SOC_RATIO * np.linalg.norm(scale * dx):
            return q
        q2 = at(dx + a)
        return q2 if q2.cost < q.cost else q
    pn, _, k = first_decrease(trial, lambda q: q.cost, p.cost, max_trials)
    return pn, k


def levenberg_marquardt(obj: Objective, x: np.ndarray, cols: ArrayLike, lo: np.ndarray, hi: np.ndarray, max_iter: int,
                        tol: float, history: list[dict] | None = None, bar: tqdm | None = None,
                        start: Point | None = None, max_trials: int = 10, jacobian: ArrayLike | None = None,
                        expired: Callable[[], bool] | None = None, second_order: bool = False,
                        enough: Callable[[Point], bool] | None = None) -> dict[str, Any]:
    """Bounded Levenberg-Marquardt on the parameters ``cols`` of the objective ``obj`` from ``x``.

    Each iteration takes the exact Jacobian at the current point and tries damped steps (damping
    x4 per rejection, /3 after an acceptance) until the cost decreases. Stops when no step lowers
    the cost, or the relative decrease is below ``tol``, or the step below 1e-9. Returns a dict:
    ``point`` (the final :class:`~skfem_update.objective.Point`), ``x``, ``cost``, ``J`` (last
    Jacobian), ``cols``, ``converged``, ``message``. ``jacobian``: the Jacobian at ``start`` for
    ``cols`` when the caller has it already (the first iteration then takes no new one). ``expired``:
    a callable, True when the caller's time budget is spent (the loop stops with "time limit"). A point
    at which the Jacobian cannot be computed (:class:`numpy.linalg.LinAlgError`) ends the loop there,
    not converged, with the reason in ``message`` and ``J`` None. ``second_order``: a rejected trial
    step is corrected once for the curvature of the residual before the damping grows (see
    :func:`_lm_trials`; one more evaluation per corrected trial). ``enough``: a test of an accepted
    point; when it passes the loop stops there, converged (a fit to noisy data stopped once it is
    within the noise: the discrepancy principle)."""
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
        try:
            J = np.asarray(jacobian) if it == 1 and jacobian is not None and start is not None else \
                np.asarray(obj.jacobian_at(p, cols))
        except np.linalg.LinAlgError as e:       # e.g. a mode of the iterate repeated by one not computed
            J, message = None, f"stopped: no Jacobian at the current point ({e})"
            break
        t1 = time.perf_counter()
        pn, k = _lm_trials(obj, p, J, cols, lo_c, hi_c, mu, max_trials, second_order)
        accepted = pn is not None
        mu *= 4.0 ** (k - 1 if accepted else k)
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
        if enough is not None and enough(p):
            converged, message = True, "the misfit is within the noise (discrepancy principle)"
            break
    return dict(point=p, x=p.x, cost=p.cost, J=J, cols=cols, converged=converged, message=message)
