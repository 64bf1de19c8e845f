"""Exact SB-EBE objective of many trial parameter changes at one state, without re-solving.

The sparse selection of ``method="greedy"`` asks, before it picks a member, what the modal force
misfit ``J = sum_i (w_i ||R_i||)^2`` becomes when one parameter (or a pair) is moved to a trial
value, e.g. a member's area to its lower bound (a missing member: V.D). Answered as a new state,
each would cost one assembly and one expansion (factorization) per mode: a probe of 200 candidates,
200 r factorizations (the measured counts are in ``benchmarks/README.md``, ``bench_cost.py``).

A trial changes the elements of its parameters only, so it changes each impedance
``Z_i = K - w_i^2 M`` by ``P D_i P^T`` with ``P`` the element DOF (a few columns) and ``D_i`` the
change of the element matrices. The expansion's augmented matrix (:func:`~skfem_update.linalg.expansion.
augmented_matrix`) then changes by ``W S W^T``,

    S = [[0, D_N], [D_N^T, 0]],   W = [P (first block) | P_N (second block, unmeasured DOF)],

and its right-hand side by ``P c`` with ``c = -D_M v_M`` (the element's measured DOF). Woodbury on
the kept factorization of the current augmented matrix (one per mode: the floor of one iteration)
gives the trial's solution exactly,

    y' = y + Y_P c,   x' = y' - Y (I + S W^T Y)^{-1} S W^T y',   Y = Aug^{-1} W,

whose first block is ``-R_i' / a`` and second ``v_N'``; the unit right-hand sides at the sensors
give the residual basis ``Q_i'`` the same way, so :meth:`TrialObjectives.state` returns a whole
state (what the greedy refits and line searches step through). Per trial and mode that is one
solve per element DOF (cached over trials) and a dense system of twice the trial's DOF count. The
element matrices of every trial come from one evaluation of each group's local matrices at the
trial values.

A trial that moves two parameters of one element (the element matrix need not be additive in
them, e.g. E A) gets that element's matrices at both values. Reported as NaN (``costs``) or None
(``state``), for the caller to evaluate directly: parameters of matrix groups, and a trial whose
low-rank solution fails the backward-error check of its own augmented system (``1e-9``: the trial
makes the expansion undetermined or the update loses precision).
"""
from __future__ import annotations

import time
from typing import Any, Sequence

import numpy as np

from .expansion import augmented_matrix
from .factor import Factorization, SingularMatrix

__all__ = ["TrialObjectives"]

#: per mode, the cached columns of the inverse augmented matrix hold at most this many numbers
#: (2.5e6: 20 MB; a 3,000-DOF model's probe touches ~6,000 positions of 6,000 entries each)
CACHE_ENTRIES = 2_500_000


class _ModeInverse:
    """Kept factorization of one mode's augmented matrix, with cached columns of its inverse."""

    def __init__(self, Aug, a, unmeasured, R, V):
        n = R.size
        self.n, self.a = n, a
        self.fac = Factorization(Aug, route="splu")
        self.Aug = Aug
        self.norm_aug = float(abs(Aug).sum(axis=0).max())     # 1-norm, for the backward error
        self.posN = np.full(n, -1, dtype=np.int64)
        self.posN[unmeasured] = np.arange(unmeasured.size)
        self.unmeasured = unmeasured
        self.y = np.concatenate([-R / a, V[unmeasured]])
        self.size = n + unmeasured.size
        self._col = {}

    def columns(self, pos: np.ndarray) -> np.ndarray:
        """``Aug^-1 e_p`` for the positions ``pos``: (size, len(pos)). Solved in one batch for the
        positions not cached; the cache holds at most ``CACHE_ENTRIES`` numbers (then it starts over).
        No positions (a trial on an element whose DOF are all fixed): no columns."""
        if len(pos) == 0:
            return np.zeros((self.size, 0))
        need = [int(p) for p in dict.fromkeys(int(q) for q in pos) if int(p) not in self._col]
        if need:
            if (len(self._col) + len(need)) * self.size > CACHE_ENTRIES:
                self._col.clear()
                need = list(dict.fromkeys(int(q) for q in pos))
            E = np.zeros((self.size, len(need)))
            E[need, np.arange(len(need))] = 1.0
            X = np.asarray(self.fac.solve(E)).reshape(self.size, len(need))
            for j, p in enumerate(need):
                self._col[p] = X[:, j].copy()
        return np.column_stack([self._col[int(p)] for p in pos])


class TrialObjectives:
    """``J`` of trial changes of a few parameters at one :class:`~skfem_update.objective.ModalForceState`.

    Parameters
    ----------
    objective : ModalForceResidual
        The SB-EBE objective (its parameter space, data, sensors, mass flag and mode weights).
    st : ModalForceState
        The state the trials start from.

    Construction factorizes each mode's augmented matrix once (counted on the objective);
    :meth:`costs` then evaluates any number of trials by low-rank updates.

    Raises
    ------
    ValueError
        When a mode's augmented matrix is singular (the state's expansion needed regularization):
        evaluate the trials directly instead.

    Examples
    --------
    Which member's removal explains data from a truss that lost bay 9's diagonals (V.D)?

    >>> import numpy as np, skfem_update as su
    >>> from skfem_update.parameters import ParameterSpace
    >>> from skfem_update.objective import ModalForceResidual
    >>> model = su.paper_truss()
    >>> A = model.parameters["A"].copy(); A[[43, 44]] = 1e-3
    >>> data = su.ModalData.from_model(model.with_parameters(A=A), modes=range(3, 8),
    ...                                dofs=[(3, "uy"), (9, "uy"), (14, "uy"), (18, "ux"), (21, "ux")])
    >>> ps = ParameterSpace(model, ["A"])
    >>> obj = ModalForceResidual(ps, data, data.resolve(model), True, np.ones(5))
    >>> st = obj.state(np.zeros(ps.size))
    >>> trials = [(k,) for k in range(ps.size)] + [(43, 44)]
    >>> J = TrialObjectives(obj, st).costs(trials, np.full(ps.size, -1.0))
    >>> trials[int(np.argmin(J))]
    (43, 44)
    >>> x = np.zeros(ps.size); x[0] = -1.0                   # the same as a new expansion
    >>> bool(np.isclose(J[0], obj.state(x).J, rtol=1e-9))
    True
    """

    def __init__(self, objective: Any, st: Any):
        self.obj, self.st = objective, st
        model = st.model
        K, M = model.K(), model.M()
        self.modes = []
        for i, lam in enumerate(objective.w2):
            Aug, a, unmeasured = augmented_matrix(K - lam * M, objective.rows)
            try:
                self.modes.append(_ModeInverse(Aug, a, unmeasured, st.R[i], st.V[:, i]))
            except SingularMatrix as e:
                raise ValueError(f"mode {i + 1}: augmented matrix singular at this state") from e
        objective.n_factorizations += len(objective.w2)

    def _element_deltas(self, ks: np.ndarray, values: np.ndarray) -> dict:
        """{k: (free DOF (m,), dK (m, m), dM (m, m) | None)} for parameters ``ks`` moved to relative
        changes ``values``, each alone; parameters of matrix groups are left out."""
        ps, st, mass = self.obj.ps, self.st, self.obj.mass
        f2f = st.model.full2free
        out = {}
        for gi in np.unique(ps.group_of[ks]):
            g = st.model.groups[int(gi)]
            if g.global_matrices:
                continue
            sel = ks[ps.group_of[ks] == gi]
            for nm in np.unique(ps.name_of[sel]):
                kk = sel[ps.name_of[sel] == nm]
                els = ps.element_of[kk]
                if np.unique(els).size != els.size:
                    raise ValueError("one parameter listed twice")
                v = g.params[nm].copy()
                v[els] = ps.p0[kk] * (1.0 + values[np.searchsorted(ks, kk)])
                gt = g.with_values({nm: v}, stiffness_only=not mass)
                dK = gt.local("K")[els] - g.local("K")[els]
                dM = gt.local("M")[els] - g.local("M")[els] if mass and "M" in g.enters(nm) else None
                for j, k in enumerate(kk):
                    d = f2f[g.dofs[els[j]]]
                    keep = d >= 0
                    out[int(k)] = (d[keep], dK[j][np.ix_(keep, keep)],
                                   None if dM is None else dM[j][np.ix_(keep, keep)])
        return out

    def costs(self, trials: Sequence[Sequence[int]], x_new: np.ndarray) -> np.ndarray:
        """``J`` after moving the parameters of each trial to ``x_new[k]`` (others as at the state);
        NaN where the low-rank route is not exact (see the module notes)."""
        trials = [tuple(int(k) for k in t) for t in trials]
        x_new = np.asarray(x_new, dtype=float)
        ks = np.array(sorted({k for t in trials for k in t}), dtype=np.int64)
        delta = self._element_deltas(ks, x_new[ks]) if ks.size else {}
        out = np.full(len(trials), np.nan)
        for j, t in enumerate(trials):
            parts = self._parts(t, x_new, delta)
            if parts is not None:
                out[j] = self._cost(parts)
        self.obj.n_low_rank += int(np.isfinite(out).sum())
        return out

    def state(self, x: np.ndarray, want_Q: bool = True, max_elements: int = 60) -> Any | None:
        """The :class:`~skfem_update.objective.ModalForceState` at ``x`` (expansions, residuals,
        residual bases, J) by low-rank updates, when ``x`` differs from the base state in the
        parameters of at most ``max_elements`` elements; None when it does not apply (then
        evaluate directly). Costs no factorization. (The state class is the base state's own.)"""
        ModalForceState = type(self.st)
        x = np.asarray(x, dtype=float)
        t = tuple(int(k) for k in np.flatnonzero(x != self.st.x))
        if not t:                           # a copy: callers attach their own logs to states
            b = self.st
            return ModalForceState.from_parts(x.copy(), b.model, b.V.copy(), list(b.R), list(b.Q), b.weights, 0.0)
        ps = self.obj.ps
        if len({(int(ps.group_of[k]), int(ps.element_of[k])) for k in t}) > max_elements:
            return None
        parts = self._parts(t, x)
        if parts is None:
            return None
        t0 = time.perf_counter()
        d, Ds = self._assemble(parts)
        model = ps.model_at(x, self.obj.mass)
        V, R, Q = self.st.V.copy(), [], []
        rows = self.obj.rows
        for i, mi in enumerate(self.modes):
            sol = self._trial_solution(mi, d, Ds[i], self.st.V[:, i], rows if want_Q else None)
            if sol is None:
                return None
            x1, XQ = sol
            V[mi.unmeasured, i] = x1[mi.n:]
            R.append(-mi.a * x1[:mi.n])
            if want_Q:
                U, sv, _ = np.linalg.svd(mi.a * XQ[:mi.n], full_matrices=False)
                Q.append(U[:, sv > 1e-10 * (sv[0] if sv.size else 1.0)])
            else:
                Q.append(None)
        self.obj.n_low_rank += 1
        return ModalForceState.from_parts(x, model, V, R, Q, self.obj.mode_weights, time.perf_counter() - t0)

    def _parts(self, t, x_new, delta=None):
        """[(free DOF, dK, dM | None)] per element moved by trial ``t``; None if not applicable."""
        ps = self.obj.ps
        owners = [(int(ps.group_of[k]), int(ps.element_of[k])) for k in t]
        if any(self.st.model.groups[gi].global_matrices for gi, _ in owners):
            return None
        if len(set(owners)) < len(t):        # parameters sharing an element: its matrix at all of them
            return self._joint_deltas(t, x_new, owners)
        if delta is None:
            ks = np.array(sorted(t), dtype=np.int64)
            delta = self._element_deltas(ks, x_new[ks])
        return [delta[k] for k in t]

    def _joint_deltas(self, t, x_new, owners) -> list:
        """Element-matrix changes of a trial that moves several parameters of one element (the
        element matrix need not be additive in them, e.g. E A): one per element."""
        ps, st, mass = self.obj.ps, self.st, self.obj.mass
        f2f = st.model.full2free
        parts = []
        for gi, e in sorted(set(owners)):
            g = st.model.groups[gi]
            vals = {}
            for k, o in zip(t, owners):
                if o == (gi, e):
                    v = vals.setdefault(str(ps.name_of[k]), g.params[str(ps.name_of[k])].copy())
                    v[e] = ps.p0[k] * (1.0 + x_new[k])
            gt = g.with_values(vals, stiffness_only=not mass)
            d = f2f[g.dofs[e]]
            keep = d >= 0
            dK = (gt.local("K")[e] - g.local("K")[e])[np.ix_(keep, keep)]
            mass_in = mass and any("M" in g.enters(nm) for nm in vals)
            dM = (gt.local("M")[e] - g.local("M")[e])[np.ix_(keep, keep)] if mass_in else None
            parts.append((d[keep], dK, dM))
        return parts

    def _assemble(self, parts):
        """(union of free DOF, [D_i per mode]): the trial's impedance change on those DOF."""
        d = np.unique(np.concatenate([p[0] for p in parts]))
        loc = {int(q): i for i, q in enumerate(d)}
        Kd, Md = np.zeros((d.size, d.size)), np.zeros((d.size, d.size))
        for dofs, dK, dM in parts:
            ix = np.array([loc[int(q)] for q in dofs], dtype=np.int64)
            Kd[np.ix_(ix, ix)] += dK
            if dM is not None:
                Md[np.ix_(ix, ix)] += dM
        return d, [Kd - lam * Md for lam in self.obj.w2]

    def _cost(self, parts) -> float:
        d, Ds = self._assemble(parts)
        J = 0.0
        for i, mi in enumerate(self.modes):
            sol = self._trial_solution(mi, d, Ds[i], self.st.V[:, i])
            if sol is None:
                return np.nan
            J += (self.obj.mode_weights[i] * mi.a * np.linalg.norm(sol[0][:mi.n])) ** 2
        return float(J)

    @staticmethod
    def _trial_solution(mi: _ModeInverse, d, D, v, q_rows=None):
        """(x', X_Q' | None): the trial's augmented solution for the mode (first block -R'/a,
        second v_N') and, with ``q_rows``, its solutions for the unit right-hand sides at the
        sensors (the residual basis); None when the backward-error check fails."""
        un = mi.posN[d] >= 0
        DN, DM = D[:, un], D[:, ~un]
        pos = np.concatenate([d, mi.n + mi.posN[d[un]]])
        Y = mi.columns(pos)
        c = -DM @ v[d[~un]]
        y1 = mi.y + Y[:, :d.size] @ c
        S = np.zeros((pos.size, pos.size))
        S[:d.size, d.size:] = DN
        S[d.size:, :d.size] = DN.T
        C = np.eye(pos.size) + S @ Y[pos]
        try:
            x1 = y1 - Y @ np.linalg.solve(C, S @ y1[pos])
            if q_rows is not None:
                YQ = mi.columns(q_rows)
                XQ = YQ - Y @ np.linalg.solve(C, S @ YQ[pos])
        except np.linalg.LinAlgError:
            return None
        # backward error of the trial's own augmented system, Aug' x1 = rhs' (the capacitance
        # matrix's condition number says little here: it carries the scale of S and of Aug^-1)
        res = mi.Aug @ (x1 - mi.y)
        res[pos] += S @ x1[pos]
        res[d] -= c
        scale = mi.norm_aug * np.linalg.norm(x1) + np.linalg.norm(S) * np.linalg.norm(x1[pos]) + np.linalg.norm(c)
        if not np.isfinite(x1).all() or np.linalg.norm(res) > 1e-9 * max(scale, 1e-300):
            return None
        return x1, (XQ if q_rows is not None else None)
