"""The modal-force problem that the paper's loop (:mod:`.sbebe`) and the sparse selection
(:mod:`.greedy`) share: mode weights, the state at x = 0, the paper's correction system (Eq. 25) with
the scale direction removed (the step itself is :func:`skfem_update.optimize.solvers.bounded_step`),
the scale fix, and the result.

The objective is the paper's: the weighted modal dynamic residuals R_i = Z_i v_i of the expanded
measured shapes (Eq. 10 / 24; :class:`skfem_update.objective.ModalForceResidual`). Each state holds
the expansions (Eq. 15), the residuals and the projected correction system B dp = -R (Eq. 17 / 25).
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from ..linalg.expansion import expand_modes
from ..model.parametric import MatrixGroup
from ..objective import ModalForceResidual, ModalForceState
from ..optimize.solvers import bounded_step, first_decrease
from ..problem import UpdateProblem
from ..result import UpdateResult, cost_of, make_result
from ..status import Stop, finalize

if TYPE_CHECKING:
    from dask.distributed import Client
    from ..parameters import ParameterSpace

__all__ = ["ForceProblem", "ScheduledForceResidual", "warn_in_process", "scale_groups", "start",
           "state_at", "gn_step", "gn_direction", "fix_scale",
           "finish", "initial_history"]


def scale_groups(ps: ParameterSpace, mass: bool) -> list:
    """Index sets whose common scaling scales K and M together (the scale degeneracy)."""
    if not mass:
        return []
    out = []
    for nm, gi, off, els in ps.blocks:
        g = ps.model.groups[gi]
        if isinstance(g, MatrixGroup):
            continue
        if g.enters(nm) == frozenset({"K", "M"}) and els.size == g.nelements and len(ps.model.groups) == 1:
            out.append(np.arange(off, off + els.size))
    return out


class ScheduledForceResidual(ModalForceResidual):
    """:class:`~skfem_update.objective.ModalForceResidual` whose states expand the modes on a
    scheduler: the expansion of each mode (Eq. 15, one sparse factorization of its augmented
    matrix) is one task of :func:`~skfem_update.linalg.expansion.expand_modes`. With
    ``scheduler=None`` it is the plain objective (the same in-process loop)."""

    def __init__(self, *args: Any, scheduler: str | Client | None = None, **kw: Any):
        super().__init__(*args, **kw)
        self.scheduler = scheduler

    def state(self, x: ArrayLike, want_Q: bool = True) -> ModalForceState:
        if self.scheduler is None:
            return super().state(x, want_Q=want_Q)
        x = np.asarray(x, dtype=float)
        model = self.ps.model_at(x, self.mass)
        t0 = time.perf_counter()
        ex = expand_modes(model.K(), model.M(), self.w2, self.rows, self.data.shapes * self.scales[None, :],
                          want_Q=want_Q, scheduler=self.scheduler)
        self.n_factorizations += len(self.w2)
        return ModalForceState.from_parts(x, model, np.column_stack([e.v for e in ex]), [e.residual for e in ex],
                                          [e.Q for e in ex], self.mode_weights, time.perf_counter() - t0)


def warn_in_process(scheduler: str | Client | None, method: str, what: str) -> None:
    """Say (a ``UserWarning``) which part of ``method`` stays in this process although a scheduler
    was given, and why; nothing when ``scheduler`` is None. Called from a method's ``run`` (the
    warning points at the caller of ``update``)."""
    if scheduler is not None:
        warnings.warn(f"method {method!r} with a scheduler: {what}", UserWarning, stacklevel=4)


@dataclass
class ForceProblem:
    """An update on the modal force residuals: the checked inputs, the method's options, the
    objective with each measured shape's scale fixed, and the round's low-rank trial evaluator."""

    problem: UpdateProblem
    weights: np.ndarray
    objective: ModalForceResidual
    scale_sets: list
    trials: Any = None
    expansion_seconds: float = 0.0

    @property
    def ps(self) -> ParameterSpace:
        return self.problem.space

    @property
    def opts(self) -> Any:
        return self.problem.options

    @property
    def probe(self) -> bool:
        pb = getattr(self.opts, "probe_bounds", None)
        return self.problem.model.ndofs <= 20000 if pb is None else bool(pb)


def start(problem: UpdateProblem, weights: np.ndarray) -> tuple:
    """(ForceProblem, state at x = 0, J0). Each measured shape's scale is fixed once (mass-normalized
    expansion): the expansion is linear in the measured values and Q depends on Z only, so the
    state is rescaled, not redone."""
    ps, data, mass = problem.space, problem.data, problem.mass
    r = data.n_modes
    obj = ScheduledForceResidual(ps, data, problem.rows, mass, weights, scales=np.ones(r),
                                 projection=problem.options.projection, scheduler=problem.scheduler)
    st = obj.state(np.zeros(ps.size))
    scales = obj.scales
    M0 = st.model.M()
    for i in range(r):
        m = float(st.V[:, i] @ (M0 @ st.V[:, i]))
        scales[i] = 1.0 / np.sqrt(m) if m > 0 else 1.0 / max(np.linalg.norm(data.shapes[:, i]), 1e-300)
        st.V[:, i] *= scales[i]
        st.R[i] = st.R[i] * scales[i]
    st.J = float(sum((weights[i] * np.linalg.norm(st.R[i])) ** 2 for i in range(r)))
    return ForceProblem(problem, weights, obj, scale_groups(ps, mass)), st, st.J


def state_at(fp: ForceProblem, x: np.ndarray) -> ModalForceState:
    """The state at ``x``: from low-rank updates of the round's base state when the greedy selection
    has one (``fp.trials``, exact to a backward error of 1e-9, no factorization), else a new
    expansion of every mode."""
    if fp.trials is not None:
        st = fp.trials.state(x)
        if st is not None:
            return st
    return fp.objective.state(x)


def gn_step(fp: ForceProblem, st: ModalForceState, subset: np.ndarray) -> tuple:
    """(state, dx, rank): one bounded Gauss-Newton correction of ``subset`` (Eq. 25) with
    backtracking on the true (re-expanded) objective: the step halved until the residual does not
    grow, at most 11 trials (t down to 2^-10); every trial's expansion time is booked."""
    fp.expansion_seconds = 0.0
    if subset.size == 0:
        return st, np.zeros(0), 0
    dx, rank = gn_direction(fp, st, subset)

    def trial(k):
        xn = st.x.copy()
        xn[subset] += 0.5 ** k * dx
        stn = state_at(fp, xn)
        fp.expansion_seconds += stn.seconds
        return stn, 0.5 ** k
    acc, _, _ = first_decrease(trial, lambda s: s[0].J, st.J, 11, accept_equal=True)
    if acc is None:
        return st, np.zeros(subset.size), rank
    return acc[0], acc[1] * dx, rank


def _remove_scale_direction(fp: ForceProblem, A: np.ndarray, x: np.ndarray, subset: np.ndarray) -> np.ndarray:
    """Scale degeneracy: when ``subset`` holds a whole set of parameters that scale K and M together,
    (1 + x) -> c (1 + x) leaves the modes unchanged and lets the residual shrink to zero with
    everything (the collapse). That direction u is removed from A (A u = 0), so the minimum-norm
    step is orthogonal to it."""
    for idx in fp.scale_sets:
        pos = np.searchsorted(subset, idx)
        if pos.size and np.all(pos < subset.size) and np.array_equal(subset[np.minimum(pos, subset.size - 1)], idx):
            u = np.zeros(subset.size)
            u[pos] = 1.0 + x[idx]
            A = A - np.outer(A @ u, u) / (u @ u)
    return A


def gn_direction(fp: ForceProblem, st: ModalForceState, subset: np.ndarray) -> tuple:
    """(dx, rank): the bounded Gauss-Newton correction of ``subset`` from the state's system
    B dp = -R (Eq. 25) with the scale direction removed, solved by the shared bounded truncated-SVD
    step (:func:`~skfem_update.optimize.solvers.bounded_step`, rank rule ``rcond``), at most
    ``max_step`` in any parameter."""
    A, g = fp.objective.system(st, subset)
    A = _remove_scale_direction(fp, A, st.x, subset)
    dx, rank = bounded_step(A, g, st.x[subset], fp.problem.lo[subset], fp.problem.hi[subset], rcond=fp.opts.rcond)
    big = np.max(np.abs(dx), initial=0)
    if big > fp.opts.max_step:
        dx *= fp.opts.max_step / big
    return dx, rank


def fix_scale(fp: ForceProblem, st: ModalForceState) -> tuple:
    """(state, x, scale factor): modal data fix (K, M) only up to a common factor; report the
    representative in which the median element of a K-and-M scaling set is unchanged."""
    x = st.x
    scale_factor = 1.0
    for idx in fp.scale_sets:
        c = float(np.median(1.0 + x[idx]))
        if c > 0 and abs(c - 1.0) > 1e-12:
            x = x.copy()
            x[idx] = (1.0 + x[idx]) / c - 1.0
            scale_factor = c
    if scale_factor != 1.0:
        st = fp.objective.state(x, want_Q=False)
    return st, x, scale_factor


def finish(fp: ForceProblem, st: ModalForceState, J0: float, history: list, label: str, selected: list, converged: bool,
           message: str) -> UpdateResult:
    """The result and status of a modal-force update: scale fixed, mass-normalized expanded shapes,
    pairing after, cost."""
    pr = fp.problem
    st, x, scale_factor = fix_scale(fp, st)
    V = st.V.copy()
    Mu = st.model.M()
    for i in range(pr.data.n_modes):
        m = float(V[:, i] @ (Mu @ V[:, i]))
        if m > 0:
            V[:, i] /= np.sqrt(m)
    res = make_result(pr, st.model, x, history, V, label, message, scale_factor=scale_factor,
                      selected=[fp.ps.label(k) for k in selected])
    res.cost = cost_of(fp.objective, res.iterations)
    return finalize(res, pr, Stop(stop_reason(pr, history, converged, message), J0, st.J, message))


def stop_reason(problem: UpdateProblem, history: list, converged: bool, message: str) -> str:
    """How a modal-force loop stopped, for :class:`skfem_update.status.Stop`."""
    if problem.max_iter == 0 or message.startswith("max_iter"):
        return "max_iter"
    if message.startswith("time limit"):
        return "time_limit"
    stalled = len(history) == 1 or history[-1].get("step", 1.0) == 0.0 or not converged
    return "stalled" if stalled or message.startswith("stagnated") else "converged"


def initial_history(st: ModalForceState) -> list:
    """The history's entry 0: the residual at the start."""
    return [dict(iteration=0, residual=np.sqrt(st.J), corrected=[], _x=np.zeros(st.x.size),
                 seconds={"expansion": st.seconds}, step=0.0)]
