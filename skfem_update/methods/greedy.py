"""Sparse selection on the modal force residuals (``method="greedy"``).

Localized errors with few sensors make least squares over all elements underdetermined; the
sparse answer is what the data support. Parameters are added one at a time by the largest
linearized decrease of the projected residual (orthogonal matching pursuit), refitted by the
bounded Gauss-Newton step of Eq. 25, and swapped while that lowers the residual; "member at its
lower bound" hypotheses (missing members) are probed because a member whose loss creates a mechanism
is invisible to the linearization at the intact state.

Cost: each round factorizes the augmented matrix of every mode once, at the round's start
(:class:`~skfem_update.linalg.lowrank.TrialObjectives`); the states the round steps through (bound
trials, candidate refits, line searches, swaps) move the parameters of a few elements and come from
low-rank updates of those factorizations, exact to a backward error of 1e-9 (else a new expansion).
The result is re-expanded once at the end.

With a scheduler (``update(..., scheduler=client)``): every new expansion is one task per mode
(:func:`~skfem_update.linalg.expansion.expand_modes`); the refits of a round's candidates are one
task each, and the probed bound trials are split into as many chunks as the scheduler runs at
once. The factorizations the trials need do not pickle, so each worker makes the round's trial
evaluator itself, once per round (:func:`skfem_update.parallel.task_cache` keyed by the round's
state): one factorization per mode per worker, as this process does for its own. The swap pass
stays in this process: it tries the selected members one after another and stops at the first
swap that halves the misfit, so its trials are not independent.
"""
from __future__ import annotations

import copy
import dataclasses
import time
from typing import TYPE_CHECKING

import numpy as np

from ..linalg.lowrank import TrialObjectives
from ..linalg.threads import limited_threads
from ..model.parametric import MatrixGroup
from ..optimize.solvers import projected_gains
from ..problem import UpdateProblem
from ..progress import progress_bar
from ..result import UpdateResult
from .modal_force import ForceProblem, finish, gn_step, initial_history, start, state_at

if TYPE_CHECKING:
    from tqdm import tqdm
    from ..objective import ModalForceState

__all__ = ["run", "greedy_loop", "round_trials", "COUNTERS"]

#: the objective's cost counters that tasks run elsewhere report back
COUNTERS = ("n_factorizations", "n_low_rank", "n_eigensolutions")


def run(problem: UpdateProblem, weights: np.ndarray) -> UpdateResult:
    """``method="greedy"``: the sparse selection, refits and probes on the modal force residuals."""
    fp, st, J0 = start(problem, weights)
    history = initial_history(st)
    bar = progress_bar(problem.progress, None, "update (greedy)")
    selected: list = []
    try:
        if problem.max_iter == 0:      # nothing to do: no probing either
            converged, message = False, "max_iter=0: no iteration"
        else:
            with limited_threads(problem.model.ndofs):
                st, selected, converged, message = greedy_loop(fp, st, J0, history, bar)
    finally:
        if bar is not None:
            bar.close()
    return finish(fp, st, J0, history, "greedy", selected, converged, message)


def greedy_loop(fp: ForceProblem, st: ModalForceState, J0: float, history: list, bar: tqdm | None) -> tuple:
    """Sparse selection on the modal force residuals: add the parameter with the largest
    linearized decrease (or a probed "member at its lower bound"), refit, swap; returns (state,
    selected parameters, converged, message).

    Cost: each round factorizes the augmented matrix of every mode once, at the round's start
    (:class:`~skfem_update.linalg.lowrank.TrialObjectives`); the states the round steps through (bound
    trials, candidate refits, line searches, swaps) move the parameters of a few elements and come
    from low-rank updates of those factorizations, exact to a backward error of 1e-9 (else a new
    expansion). The result is re-expanded once at the end (factorization counts per iteration:
    ``benchmarks/bench_cost.py``)."""
    ps = fp.ps
    lam = fp.problem.data.eigenvalues
    max_iter, tol, max_terms = fp.problem.max_iter, fp.opts.tol, fp.opts.max_terms
    n_eq = int(sum(st.Q[i].shape[1] for i in range(len(lam)) if lam[i] > 0 and st.weights[i] > 0))
    max_terms = max_terms or max(1, n_eq // 2)
    fit = dict(J0=J0, max_iter=max_iter, tol=tol)
    S: list = []
    st.log = []
    message = f"max_terms={max_terms} parameters selected"
    while len(S) < max_terms:
        if fp.problem.limit.expired():
            message = f"time limit {fp.problem.limit.max_seconds:g} s reached with {len(S)} parameters selected"
            break
        best = _best_addition(fp, st, S, fit)
        if best is None:
            message = "no parameter can lower the residual further"
            break
        ks, stc = best
        ratio = stc.J / st.J if st.J > 0 else 0.0
        if ratio > 0.9 and S:
            message = (f"adding {', '.join(ps.label(q) for q in ks)} lowers the residual by only "
                       f"{100 * (1 - ratio):.1f} %: stop")
            break
        S, st = S + ks, stc
        if bar is not None:
            bar.update(1)
        S, st = _swap_pass(fp, S, st, fit)
        if st.J <= tol * J0:
            message = "residual below tol * initial"
            break
    if fp.trials is not None:                   # the result from a fresh expansion, not from updates
        fp.trials = None
        log = getattr(st, "log", [])
        st = fp.objective.state(st.x)
        st.log = log
    for it, h in enumerate(getattr(st, "log", []), start=1):
        history.append(dict(iteration=it, **h))
    return st, S, True, message


def _refit(fp, st0, S_, fit):
    """Gauss-Newton on the parameters ``S_`` only (at most ``max_iter`` steps, until the decrease
    is below 0.1 %); the iterations are logged on the state."""
    ps = fp.ps
    stc = st0
    sub = np.array(sorted(S_), dtype=np.int64)
    log = list(getattr(st0, "log", []))
    for _ in range(fit["max_iter"]):
        t0 = time.perf_counter()
        stn, dx, _ = gn_step(fp, stc, sub)
        log.append(dict(residual=np.sqrt(stn.J), corrected=[ps.label(k) for k in sub], _x=stn.x.copy(),
                        seconds={"correction": time.perf_counter() - t0 - fp.expansion_seconds,
                                 "expansion": fp.expansion_seconds},
                        step=float(np.max(np.abs(dx), initial=0))))
        done = stn.J <= fit["tol"] * fit["J0"] or (stc.J - stn.J) <= 1e-3 * stc.J or \
            np.max(np.abs(dx), initial=0) < 1e-9
        stc = stn
        if done:
            break
    stc.log = log
    return stc


def _gains(fp, st, S_):
    """Linearized decrease of the modal force misfit by each parameter, projected off ``S_``."""
    A, g = fp.objective.system(st, np.arange(fp.ps.size))
    return projected_gains(A, g, sorted(S_))


def _best_addition(fp, st, S, fit, n_try: int = 3, n_probe: int = 12):
    """(parameters to add, refitted state) of the best of: the ``n_try`` best by linearized gain,
    each refitted; a probed "member(s) at the lower bound", refitted (:func:`_probe_bounds`). None
    when no parameter has a positive gain."""
    gain = _gains(fp, st, S)
    order = [int(k) for k in np.argsort(gain)[::-1][:n_try] if gain[k] > 0]
    if not order:
        return None
    # the states of this round (candidate refits, probes, the swap pass after it) differ from st
    # in a few elements: low-rank updates of st's factorizations, one per mode (see _state)
    fp.trials = round_trials(fp, st)
    best = None
    for k, stc in zip(order, _refits(fp, st, S, order, fit), strict=True):
        if best is None or stc.J < best[1].J:
            best = ([k], stc)
    # bound probing: a member that is missing (x at its lower bound, e.g. an area of 0) can be
    # invisible to the linearization at x = 0 (the residual drops only near the bound, where a
    # mechanism appears). Evaluate "these parameters at their lower bound" directly and refit
    # from the best.
    probe = _probe_bounds(fp, st, S, gain, n_probe) if fp.probe else None
    if probe is not None and probe[1].J < best[1].J:
        extra, stp = probe
        stp = _refit(fp, stp, S + list(extra), fit)
        if stp.J < best[1].J:
            best = ([int(q) for q in extra], stp)
    return best


def _swap_pass(fp, S, st, fit, n_try: int = 3):
    """Replace a selected parameter by a better one while that halves the misfit."""
    improved = True
    while improved and len(S) > 1:
        improved = False
        for s_ in _swap_screen(fp, st, S):
            rest = [q for q in S if q != s_]
            x_rest = st.x.copy()
            x_rest[s_] = 0.0
            st_rest = state_at(fp, x_rest)
            st_rest.log = st.log
            st_rest = _refit(fp, st_rest, rest, fit)
            gr = _gains(fp, st_rest, rest)
            for k2 in np.argsort(gr)[::-1][:n_try]:
                if k2 == s_ or gr[k2] <= 0:
                    continue
                stc = _refit(fp, st_rest, rest + [int(k2)], fit)
                if stc.J < 0.5 * st.J:
                    S, st, improved = rest + [int(k2)], stc, True
                    break
            if improved:
                break
    return S, st


def _swap_screen(fp, st, S, slack: float = 0.75) -> list:
    """The members ``s`` of ``S`` (in order) worth a swap: on the linearization at ``st`` (no
    factorization), taking ``s`` back to 0 and refitting the rest plus the best other parameter
    predicts a misfit below ``slack`` J. Each is then tried on the real objective (a new state and
    refits: the whole cost of the swap pass, so only promising ones are tried). Measured on 43
    cases (V.A, V.C and V.D 10 random draws each, V.D also at 1 % noise, V.B, V.D's EfI and moved
    sensors): the same swaps and results as trying every member; the accepted swaps were
    predicted at 0.0001-0.38 J."""
    A, g = fp.objective.system(st, np.arange(fp.ps.size))
    J = float(g @ g)
    n0 = np.einsum("ij,ij->j", A, A)
    out = []
    for s_ in S:
        rest = [q for q in S if q != s_]
        gs = g - A[:, s_] * st.x[s_]
        Ap = A
        if rest:
            Qr, _ = np.linalg.qr(A[:, rest])
            gs = gs - Qr @ (Qr.T @ gs)
            Ap = A - Qr @ (Qr.T @ A)
        nrm = np.einsum("ij,ij->j", Ap, Ap)
        ok = nrm > 1e-10 * n0                 # a column (numerically) inside span(rest) explains nothing new
        ok[S] = False
        gain = np.where(ok, (Ap.T @ gs) ** 2 / np.where(ok, nrm, 1.0), 0.0)
        if float(gs @ gs) - float(np.max(gain, initial=0.0)) < slack * J:
            out.append(s_)
    return out


def _probe_bounds(fp, st, S, gain, n_probe, exhaustive: int = 200, n_pair: int = 10):
    """Best state among 'candidate (or pair of candidates) at its lower bound'; None if none.

    A member whose loss creates a mechanism (V.D: both diagonals of a bay) is invisible to the
    linearization at the intact state: measured on V.D random 6-DOF draws, the linearized gain
    ranked members 44/45 10th-35th of 51, while the *evaluated* single removals ranked them in the
    top 5 in every draw. So: at the first selection (nothing selected yet) and with at most
    ``exhaustive`` candidates every single removal is evaluated, else the ``n_probe`` best by
    gain; then every pair among the ``n_pair`` best singles (by the evaluated objective; a
    mechanism needs two members of one panel, which need not share a node) and the pairs sharing
    DOF among the best by gain.

    The trials are evaluated exactly by low-rank updates of one factorization per mode
    (:class:`~skfem_update.linalg.lowrank.TrialObjectives`); only those it declines are new expansions
    (the counts: ``benchmarks/bench_cost.py``)."""
    ps = fp.ps
    lo = fp.problem.lo
    ok = [k for k in range(ps.size) if np.isfinite(lo[k]) and lo[k] < 0 and k not in S]
    by_gain = [int(k) for k in np.argsort(gain)[::-1] if gain[k] > 0 and int(k) in set(ok)][:n_probe]
    singles = ok if len(ok) <= exhaustive and not S else by_gain
    if not singles:
        return None

    def at_lower(t, fresh=False):             # a new expansion (no low-rank route), or the chosen trial
        x = st.x.copy()
        x[list(t)] = lo[list(t)]
        try:
            return state_at(fp, x) if fresh else fp.objective.state(x, want_Q=False)
        except (ValueError, RuntimeError):
            return None

    fast = fp.trials
    if fast is None or fast.st is not st:
        fast = round_trials(fp, st)

    def costs(ts):                            # J of each trial: low-rank updates, else a new state
        J = _trial_costs(fp, st, fast, ts, np.where(np.isfinite(lo), lo, 0.0))
        for j in np.flatnonzero(np.isnan(J)):
            s_ = at_lower(ts[j])
            J[j] = np.inf if s_ is None else s_.J
        return dict(zip(ts, J, strict=True))

    done = costs([(k,) for k in singles])
    ranked = sorted((J, t[0]) for t, J in done.items() if np.isfinite(J))
    top = [k for _, k in ranked[:n_pair]]
    pairs = {tuple(sorted((a, b))) for i, a in enumerate(top) for b in top[i + 1:]}
    if by_gain:
        inc = ps.incidence(st.model).tocsr()
        shared = (inc[by_gain] @ inc[by_gain].T).toarray() > 0
        pairs |= {tuple(sorted((by_gain[a], by_gain[b]))) for a in range(len(by_gain))
                  for b in range(a + 1, len(by_gain)) if shared[a, b]}
    done.update(costs(sorted(pairs)))
    best = min(((t, J) for t, J in done.items() if np.isfinite(J)), key=lambda q: q[1], default=None)
    if best is None or best[1] >= st.J:
        return None
    chosen = at_lower(best[0], fresh=True)
    return None if chosen is None else (best[0], chosen)


def round_trials(fp: ForceProblem, st: ModalForceState) -> TrialObjectives | None:
    """The low-rank trial evaluator at ``st`` (one factorization per mode), or None when it cannot
    apply: only matrix-group parameters, or an augmented matrix that needed regularization."""
    return _trials_for(fp.objective, st)


def _trials_for(objective, st):
    ps = objective.ps
    if all(isinstance(st.model.groups[int(g)], MatrixGroup) for g in np.unique(ps.group_of)):
        return None
    try:
        return TrialObjectives(objective, st)
    except ValueError:
        return None




# ------------------------------------------------------------------ the candidates on a scheduler
def _portable(fp: ForceProblem) -> ForceProblem:
    """A copy of ``fp`` to send to a worker: no scheduler (a client does not travel and a worker
    runs its task in place), no progress bar, no kept factorizations (they do not pickle; the
    worker makes its own once per call, :func:`skfem_update.parallel.task_cache`)."""
    obj = copy.copy(fp.objective)
    obj.scheduler = None
    problem = dataclasses.replace(fp.problem, scheduler=None, progress=None)
    return dataclasses.replace(fp, problem=problem, objective=obj, trials=None)


def _counted(objective, work):
    """(what ``work()`` returns, the objective's counters it added)."""
    before = [getattr(objective, c) for c in COUNTERS]
    out = work()
    return out, [getattr(objective, c) - b for c, b in zip(COUNTERS, before, strict=True)]


def _book(objective, counts) -> None:
    for c, d in zip(COUNTERS, counts, strict=True):
        setattr(objective, c, getattr(objective, c) + d)


def _round_token(st) -> str:
    """A name of the round's base state that survives pickling: the worker-side cache key of the
    round's trial evaluator (the refits and the probe costs of a round share it)."""
    tok = getattr(st, "_round_token", None)
    if tok is None:
        import uuid
        tok = st._round_token = uuid.uuid4().hex
    return tok


def _cache_name() -> str:
    """One trial evaluator per thread: its column cache is not safe for concurrent use."""
    import threading

    return f"round_trials-{threading.get_ident()}"


def _refit_task(k, fp=None, st=None, S=None, fit=None):
    """One candidate's refit on a worker, from the round's trial evaluator made there once."""
    from ..parallel import task_cache

    def work():
        trials = task_cache(_cache_name(), lambda: _TrialsBox(_trials_for(fp.objective, st)),
                            scope=_round_token(st)).value
        if trials is not None:
            trials.obj = fp.objective    # its counters: this task's copy (the box may come from another call)
        return _refit(dataclasses.replace(fp, trials=trials), st, S + [k], fit)

    return _counted(fp.objective, work)


def _costs_task(chunk, objective=None, st=None, x_new=None):
    """The probe costs of a chunk of trials on a worker (the round's trial evaluator, made there once)."""
    from ..parallel import task_cache

    def work():
        fast = task_cache(_cache_name(), lambda: _TrialsBox(_trials_for(objective, st)),
                          scope=_round_token(st)).value
        if fast is None:
            return np.full(len(chunk), np.nan)
        fast.obj = objective            # its counters: this task's copy (the box may come from another call)
        return fast.costs(chunk, x_new)

    return _counted(objective, work)


class _TrialsBox:
    """A trial evaluator in the worker cache (it holds factorizations: freed with the cache)."""

    def __init__(self, value):
        self.value = value

    def free(self) -> None:
        self.value = None


def _refits(fp: ForceProblem, st, S: list, order: list, fit: dict) -> list:
    """The refitted state of each candidate ``S + [k]`` for ``k`` in ``order``: in this process,
    or one task per candidate on the problem's scheduler (each worker makes the round's trial
    evaluator once: one factorization per mode, as this process does)."""
    sched = fp.problem.scheduler
    if sched is None or len(order) < 2:
        return [_refit(fp, st, S + [k], fit) for k in order]
    from ..parallel import map_tasks

    _round_token(st)
    out = map_tasks(_refit_task, order, scheduler=sched, shared=dict(fp=_portable(fp), st=st, S=list(S), fit=fit))
    for _, counts in out:
        _book(fp.objective, counts)
    return [stc for stc, _ in out]


def _trial_costs(fp: ForceProblem, st, fast, ts: list, x_new: np.ndarray) -> np.ndarray:
    """J of each trial by low-rank updates (NaN where they do not apply): in this process, or in
    as many chunks as the scheduler runs at once (each worker makes its own trial evaluator)."""
    sched = fp.problem.scheduler
    from ..parallel import n_workers

    n_chunks = 1 if sched is None else min(len(ts), n_workers(sched))
    if n_chunks < 2:
        return fast.costs(ts, x_new) if fast is not None else np.full(len(ts), np.nan)
    from ..parallel import map_tasks

    chunks = [list(c) for c in np.array_split(np.arange(len(ts)), n_chunks)]
    obj = _portable(fp).objective
    _round_token(st)
    out = map_tasks(_costs_task, [[ts[j] for j in c] for c in chunks], scheduler=sched,
                    shared=dict(objective=obj, st=st, x_new=x_new))
    for _, counts in out:
        _book(fp.objective, counts)
    return np.concatenate([J for J, _ in out])
