"""One objective interface for every misfit the package minimizes.

An objective is a weighted residual vector ``r(x)`` of the relative parameter changes ``x``
(``p = p0 (1 + x)``) with ``J(x) = ||r(x)||^2`` and a Jacobian ``dr/dx`` computed from the element
sensitivities (never by re-solves; finite differences only in the tests). Three implementations:

* :class:`ModalForceResidual` -- SB-EBE (Farhat & Hemez Eq. 10 / 24): ``r_i = w_i (K - w_i^2 M) v_i``
  with ``v_i`` the expansion of measured shape ``i`` (Eq. 15); the Jacobian is the staggered one,
  Eq. 13's ``B_i = dK/dp v_i`` (``- w_i^2 dM/dp v_i`` with mass updating), expansion held fixed.
* :class:`ModalPropertyResidual` -- relative eigenvalue errors and scaled sensor-shape residuals of
  the MAC-paired modes (``method="modal"``, ``"modal-greedy"``, ``"regions"``); Jacobian from Fox +
  Nelson-adjoint derivatives.
* :class:`WhitenedModalMisfit` -- discovery's noise-whitened chi2 (frequency and best-fit shape
  residuals of the paired modes, close modes by cluster subspace): it scores any model
  (``evaluate``), and ``misfit.over(build, n)`` is the objective of the strengths ``x`` of the
  effects it is asked about, the model being ``build(x)``.

The solvers (:mod:`skfem_update.optimize.solvers`: bounded Levenberg-Marquardt, truncated-SVD Gauss-Newton,
projected forward-selection gains) take any of them. The point-wise protocol avoids repeated
eigen-solutions: ``at(x, near)`` evaluates once and keeps what the Jacobian needs in a
:class:`Point`; ``near`` (the current iterate) lets the modal objectives track modes between
iterates instead of re-pairing them.

Examples
--------
>>> import numpy as np, skfem_update as su
>>> from skfem_update.parameters import ParameterSpace
>>> from skfem_update.weights import modal_residual_weights
>>> from skfem_update.objective import ModalPropertyResidual
>>> model = su.paper_cantilever2d()
>>> truth = model.with_parameters(E=model.parameters["E"] * 0.9)
>>> data = su.ModalData.from_model(truth, modes=range(3), dofs=[(i, "uy") for i in range(1, 21, 4)])
>>> ps = ParameterSpace(model, ["E"])
>>> obj = ModalPropertyResidual(ps, data, data.resolve(model), False, *modal_residual_weights(data))
>>> p = obj.at(np.zeros(ps.size))
>>> obj.jacobian_at(p).shape == (p.r.size, ps.size)
True
>>> bool(obj.cost(np.full(ps.size, -0.1)) < 1e-12 < p.cost)
True
"""
from __future__ import annotations

import abc
import copy
import time
import warnings
import weakref
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable, Sequence

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike

from .correlation import REPEATED_RTOL, align_degenerate, clusters, modes_needed, pair_modes
from .linalg.expansion import expand_mode
from .data.modal import ModalData
from .model.parametric import ParametricModel, normalized_modes

if TYPE_CHECKING:
    from dask.distributed import Client
    from .parameters import ParameterSpace

__all__ = ["Objective", "Point", "ModalForceResidual", "ModalForceState", "ModalPropertyResidual",
           "WhitenedModalMisfit", "modal_force_system", "modes_of", "UNPAIRED"]


@dataclass
class Point:
    """One evaluation of an objective: ``x``, the weighted residual ``r``, the model built at ``x``
    and whatever the Jacobian needs (``shapes``: paired analytical shapes; ``state``: method data)."""

    x: np.ndarray
    r: np.ndarray
    model: Any = None
    shapes: np.ndarray | None = None
    state: Any = None
    cost: float = field(init=False)

    def __post_init__(self):
        self.cost = float(self.r @ self.r)


class Objective(abc.ABC):
    """``J(x) = ||r(x)||^2`` over the relative parameters of a
    :class:`~skfem_update.parameters.ParameterSpace` (``size`` parameters, ``labels``).

    Subclasses implement :meth:`at` and :meth:`jacobian_at`; ``weights`` gives the weight of each
    residual entry (``r = weights * raw residual``). Counters ``n_eigensolutions`` and
    ``n_factorizations`` state the cost actually paid (``n_krylov_iterations`` /
    ``n_krylov_fallbacks``: the Nelson adjoints' one-factorization route,
    :mod:`skfem_update.linalg.deflated`); ``n_low_rank`` counts the evaluations
    taken from low-rank updates of kept factorizations instead (:mod:`skfem_update.linalg.lowrank`)."""

    def __init__(self, space: ParameterSpace):
        self.ps = space
        self.n_eigensolutions = 0
        self.n_factorizations = 0
        self.n_low_rank = 0          # evaluations from low-rank updates of kept factorizations
        self.n_krylov_iterations = 0  # deflated multi-shift CG iterations of the Nelson adjoints
        self.n_krylov_fallbacks = 0   # modes whose adjoint went back to a direct factorization

    @property
    def size(self) -> int:
        return self.ps.size

    @property
    def labels(self) -> list:
        return [self.ps.label(k) for k in range(self.ps.size)]

    @property
    @abc.abstractmethod
    def weights(self) -> np.ndarray:
        """Weight of each residual entry."""

    @abc.abstractmethod
    def at(self, x: np.ndarray, near: Point | None = None) -> Point:
        """Evaluate at ``x`` (modes tracked from ``near`` when given)."""

    @abc.abstractmethod
    def jacobian_at(self, point: Point, cols: ArrayLike | None = None) -> np.ndarray | sp.spmatrix | sp.sparray:
        """``d r / d x[cols]`` at an evaluated point (all parameters when ``cols`` is None)."""

    def residual(self, x: np.ndarray) -> np.ndarray:
        return self.at(np.asarray(x, dtype=float)).r

    def jacobian(self, x: np.ndarray, cols: ArrayLike | None = None) -> np.ndarray | sp.spmatrix | sp.sparray:
        return self.jacobian_at(self.at(np.asarray(x, dtype=float)), cols)

    def cost(self, x: np.ndarray) -> float:
        return self.at(np.asarray(x, dtype=float)).cost


# ------------------------------------------------------------------ SB-EBE: modal force residual
class ModalForceState:
    """Everything SB-EBE needs at one x: expansions ``V`` (Eq. 15), modal force residuals ``R``,
    the bases ``Q`` of the correctable residual space, the objective ``J = sum (w_i ||R_i||)^2``."""

    def __init__(self, ps: ParameterSpace, x: np.ndarray, mass: bool, data: ModalData, rows: np.ndarray, w2: np.ndarray,
                 scales: np.ndarray, weights: np.ndarray, want_Q: bool = True):
        self.x = x
        self.model = ps.model_at(x, mass)
        K, M = self.model.K(), self.model.M()
        t0 = time.perf_counter()
        V, R, Q = [], [], []
        for i in range(len(w2)):
            e = expand_mode(K - w2[i] * M, rows, scales[i] * data.shapes[:, i], want_Q=want_Q)
            V.append(e.v)
            R.append(e.residual)
            Q.append(e.Q)
        self.seconds = time.perf_counter() - t0
        self.V = np.column_stack(V)
        self.R = R
        self.Q = Q
        self.weights = weights
        self.J = float(sum((weights[i] * np.linalg.norm(R[i])) ** 2 for i in range(len(w2))))

    @classmethod
    def from_parts(cls, x: np.ndarray, model: ParametricModel, V: np.ndarray, R: Sequence[np.ndarray],
                   Q: Sequence[np.ndarray | None], weights: np.ndarray, seconds: float = 0.0) -> "ModalForceState":
        """A state whose expansions were computed elsewhere (:mod:`skfem_update.linalg.lowrank`)."""
        st = cls.__new__(cls)
        st.x, st.model, st.V, st.R, st.Q, st.weights, st.seconds = x, model, V, R, Q, weights, seconds
        st.J = float(sum((weights[i] * np.linalg.norm(R[i])) ** 2 for i in range(len(R))))
        return st


def modal_force_system(ps: ParameterSpace, st: ModalForceState, w2: np.ndarray, mass: bool, subset: np.ndarray,
                       projection: bool) -> tuple[np.ndarray, np.ndarray]:
    """Weighted (reduced) sensitivity system ``A dx = -g`` of Eq. 13 / 24 for the parameters in
    ``subset``: ``A = [w_i Q_i^T B_i]``, ``g = [w_i Q_i^T R_i]`` (``projection``) or the unprojected
    ``[w_i B_i]``, ``[w_i R_i]`` (the paper)."""
    Bs = ps.columns(st.model, st.V, w2, mass, subset)
    A, g = [], []
    for i, B in enumerate(Bs):
        wi = st.weights[i]
        if wi == 0:
            continue
        if projection:
            Q = st.Q[i]
            A.append(wi * np.asarray((B.T @ Q).T))
            g.append(wi * (Q.T @ st.R[i]))
        else:
            A.append(wi * B.toarray())
            g.append(wi * st.R[i])
    return np.vstack(A), np.concatenate(g)


class ModalForceResidual(Objective):
    """SB-EBE's objective: ``r = [w_i R_i]`` with ``R_i = (K - w_i^2 M) v_i`` and ``v_i`` the expansion
    of the measured shape ``i`` (scaled by ``scales[i]``) on the free DOF.

    :meth:`jacobian_at` is the staggered Jacobian (expansion held fixed), sparse ``[w_i B_i]``;
    :meth:`system` the (projected) correction system the paper's loop solves."""

    def __init__(self, ps: ParameterSpace, data: ModalData, rows: np.ndarray, mass: bool, weights: ArrayLike,
                 scales: np.ndarray | None = None, projection: bool = True):
        super().__init__(ps)
        self.data, self.rows, self.mass, self.projection = data, rows, mass, projection
        self.w2 = data.eigenvalues
        self.mode_weights = np.asarray(weights, dtype=float)
        self.scales = np.ones(data.n_modes) if scales is None else scales

    @property
    def weights(self) -> np.ndarray:
        n = self.ps.model.ndofs
        return np.repeat(self.mode_weights, n)

    def state(self, x: np.ndarray, want_Q: bool = True) -> ModalForceState:
        """The expansions and residuals at ``x`` (one factorization per mode)."""
        st = ModalForceState(self.ps, x, self.mass, self.data, self.rows, self.w2, self.scales,
                             self.mode_weights, want_Q=want_Q)
        self.n_factorizations += len(self.w2)
        return st

    def point(self, st: ModalForceState) -> Point:
        r = np.concatenate([self.mode_weights[i] * st.R[i] for i in range(len(st.R))])
        return Point(x=st.x, r=r, model=st.model, shapes=st.V, state=st)

    def at(self, x: ArrayLike, near: Point | None = None) -> Point:
        return self.point(self.state(np.asarray(x, dtype=float)))

    def jacobian_at(self, point: Point, cols: ArrayLike | None = None) -> sp.csr_matrix:
        cols = np.arange(self.size) if cols is None else np.asarray(cols, dtype=np.int64)
        Bs = self.ps.columns(point.model, point.shapes, self.w2, self.mass, cols)
        return sp.vstack([self.mode_weights[i] * B for i, B in enumerate(Bs)]).tocsr()

    def system(self, st: ModalForceState, subset: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(A, g)`` of :func:`modal_force_system` for this objective's settings."""
        return modal_force_system(self.ps, st, self.w2, self.mass, subset, self.projection)


# ------------------------------------------------------------------ modal properties
def paired_modes(f: np.ndarray, V: np.ndarray, data: ModalData, rows: np.ndarray, ref_full: np.ndarray | None = None,
                 M: sp.spmatrix | sp.sparray | None = None,
                 by: str = "mac") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Analytical partners (among the computed modes ``f``, ``V``) of the flexible measured modes:
    by MAC at the sensors (``by="mac"``, :func:`~skfem_update.correlation.pair_modes`) or by frequency
    (``by="frequency"``, :func:`~skfem_update.correlation.pair_by_frequency`, among the modes visible
    at the sensors), or, between iterations, by tracking the previous iterate's full shapes
    ``ref_full`` (:func:`~skfem_update.correlation.track_modes`)."""
    from .correlation import pair_by_frequency, track_modes

    k = f.size
    lam = (2 * np.pi * f) ** 2
    flex = np.flatnonzero(data.frequencies_hz > 0)
    if ref_full is None and by == "frequency":
        na = np.max(np.abs(V[rows]), axis=0)
        usable = (na > 1e-8 * float(np.max(na))) & (f > 1e-4 * float(np.max(f)))
        pairs = pair_by_frequency(f, data.frequencies_hz[flex], usable)
        if len(pairs) < flex.size:
            raise ValueError(f"only {len(pairs)} of the {flex.size} flexible measured modes find a flexible mode "
                             f"among the model's {k} lowest")
        j = np.array([i for _, i in pairs], dtype=np.int64)
    elif ref_full is None:
        p = pair_modes(f, V[rows], data.frequencies_hz[flex], data.shapes[:, flex], mac_min=0.0)
        if p.unpaired_measured:
            raise ValueError(f"measured modes {[data.names[flex[j]] for j in p.unpaired_measured]} pair with no "
                             f"flexible mode among the model's {k} lowest")
        j = np.array([i for _, i in p.pairs], dtype=np.int64)
    else:
        j = track_modes(ref_full, V, M)
    return lam[j], V[:, j], j


def _best_scale(psi_a: np.ndarray, psi_m: np.ndarray) -> float:
    """The scale ``c`` that brings ``c psi_a`` closest to ``psi_m`` (least squares); 0 when ``psi_a``
    is zero at every sensor: no multiple of it matches any of the measured shape, and the residual
    is then the whole measured shape (a relative shape residual of 1), not NaN."""
    aa = float(psi_a @ psi_a)
    return float(psi_a @ psi_m) / aa if aa > 0.0 else 0.0


def modal_property_residual(lam_a: np.ndarray, Vsel: np.ndarray, data: ModalData, rows: np.ndarray, wf: np.ndarray,
                            ws: np.ndarray, groups: Sequence[Sequence[int]] = (),
                            mix: Sequence[float] = ()) -> np.ndarray:
    """``[w_f (lam_a - lam_m) / lam_m, w_s (c psi_a - psi_m) / ||psi_m||]`` over the flexible modes
    (``c``: the best scale of the analytical sensor shape onto the measured one).

    ``groups``: clusters of close measured modes (positions among the flexible ones, see
    :meth:`ModalPropertyResidual.close_groups`). A measured shape of a cluster is compared with its
    least-squares fit by all the cluster's analytical sensor shapes, ``A c - psi_m`` with
    ``c = argmin ||A c - psi_m||``: the residual depends on the cluster's subspace only, not on
    the basis in which the eigen-solver returns it (which rotates fast as a close pair splits).
    ``mix``: per cluster, the weight ``w`` in [0, 1] of the per-vector fit ``c psi_a`` blended
    into the subspace fit, ``(1 - w) A c + w c psi_a`` (0 when not given; see
    :meth:`ModalPropertyResidual.handover_weight`)."""
    flex = np.flatnonzero(data.frequencies_hz > 0)
    lam_m = data.eigenvalues[flex]
    out = [wf[flex] * (lam_a - lam_m) / lam_m]
    group_of = {a: list(G) for G in groups if len(G) > 1 for a in G}
    w_of = {a: float(w) for G, w in zip(groups, mix) for a in G}
    for a, i in enumerate(flex):
        psi_m = data.shapes[:, i]
        psi_a = Vsel[rows, a]
        vector = _best_scale(psi_a, psi_m) * psi_a
        if a in group_of:
            A = Vsel[rows][:, group_of[a]]
            w = w_of.get(a, 0.0)
            fit = A @ np.linalg.lstsq(A, psi_m, rcond=None)[0]
            fit = fit if w == 0.0 else (1.0 - w) * fit + w * vector
        else:
            fit = vector
        out.append(ws[:, i] * (fit - psi_m) / np.linalg.norm(psi_m))
    return np.concatenate(out)


class ModalPropertyResidual(Objective):
    """Modal-property residual (see :mod:`skfem_update.methods.modal` for the formula and the weights
    ``wf`` (r,), ``ws`` (n_M, r)) of the modes paired by MAC, tracked between iterates.

    The Jacobian comes from the element sensitivities
    (:class:`~skfem_update.linalg.sensitivity.ModalLinearization`): Fox's eigenvalue derivatives and
    Nelson-adjoint sensor-shape derivatives, one factorization per paired mode for all parameters
    at once (finite differences cost an eigen-solution per parameter).

    Close modes are one cluster (:meth:`close_groups`): measured modes whose measured frequencies,
    or whose partners' frequencies in the first model evaluated (the start), lie within
    :attr:`close_rtol` of each other -- e.g. the bending pairs of a square section, repeated in the
    symmetric model and split a little by the structure's asymmetry. Their analytical partners are
    paired in ascending frequency order and each measured shape is compared with the cluster's
    sensor subspace (:func:`modal_property_residual`). As a pair splits, its individual vectors
    rotate within the pair at a rate of order 1 / gap (veering), by an angle that depends on where
    the stiffness changed: a per-vector residual and its Nelson derivatives hold only within a step
    of order the gap, and a trial change at the wrong place rotates the pair against the measured
    shapes; the subspace and its derivative do not depend on the gap. The clusters are fixed once
    (by the data and the start), so the residual's definition is the same at every later point.
    What the subspace gives up is the angle of each pair within its plane, and with it which
    measured frequency goes with which shape: a model whose pair is split the other way round (its
    lower mode bending the way the measured upper one does) fits the subspace and the sorted
    frequencies as well, a basin of its own. With :attr:`handover` a cluster the data resolve
    (measured split at least :attr:`close_rtol`) hands over smoothly to the per-vector residual as
    the model's own pair splits (:meth:`handover_weight`); off by default: the region search's
    trial steps split a pair at once, and the per-vector residual then rejects them again (see
    docs/notes/close11.md, "hex2reg")."""

    #: relative frequency gap below which measured modes (or their partners at the start) form one
    #: close cluster (0: none, the per-mode residual throughout); see docs/notes/close11.md for why
    #: REPEATED_RTOL and not CLOSE_RTOL
    close_rtol: float = REPEATED_RTOL
    #: blend a resolved cluster into the per-vector residual as the model's pair splits
    #: (:meth:`handover_weight`); False (default): the subspace residual at every split
    handover: bool = False

    def __init__(self, ps: ParameterSpace, data: ModalData, rows: np.ndarray, mass: bool, wf: np.ndarray,
                 ws: np.ndarray, k: int | None = None, scheduler: str | Client | None = None):
        super().__init__(ps)
        self.data, self.rows, self.mass = data, rows, mass
        self.flex = np.flatnonzero(data.frequencies_hz > 0)
        if self.flex.size == 0:
            raise ValueError("the modal-property fit needs at least one flexible (non-zero frequency) measured mode")
        self.wf, self.ws = wf, ws
        self.k = modes_needed(data.n_modes, ps.model.n_finite_modes, dense_limit=300) if k is None else int(k)
        self.scheduler = scheduler       # dask scheduler for the per-mode factorizations (None: in-process)
        self.start_pairing = "mac"       # how a point without a near one pairs: "mac" or "frequency"
        #: rotate degenerate eigenspaces to the measured shapes (:func:`~skfem_update.correlation.align_degenerate`);
        #: ``degenerate_start``: a point without a near one had such a paired eigenspace
        self.align_degenerate, self.degenerate_start = True, False
        #: close partners (positions among the flexible measured modes) in the first model evaluated
        self._start_close: list | None = None
        self._eig = {}                   # id(model) -> (weak reference to the model, lam_all, V, j)

    def __getstate__(self):
        d = dict(self.__dict__)
        d["_eig"] = {}                   # weak references do not pickle; the receiver solves again
        return d

    def close_groups(self) -> list[list[int]]:
        """Clusters (two or more) of close flexible measured modes, as positions among the flexible
        ones (:func:`~skfem_update.correlation.clusters` of the measured frequencies at
        :attr:`close_rtol`), merged with those whose analytical partners were that close in the first
        model evaluated (the start: a symmetric model's repeated pairs, whatever the measured split)."""
        if self.close_rtol <= 0:
            return []
        fm = self.data.frequencies_hz[self.flex]
        none = np.zeros(fm.size, dtype=bool)
        label = np.arange(fm.size)
        sets = [g for g in clusters(fm, self.close_rtol, rigid=none) if g.size > 1]
        sets += [np.asarray(g) for g in self._start_close or ()]
        for g in sets:                                   # union of overlapping clusters
            label[np.isin(label, label[g])] = label[g].min()
        return [np.flatnonzero(label == v).tolist() for v in np.unique(label) if np.sum(label == v) > 1]

    def handover_weight(self, G: Sequence[int], lam: np.ndarray) -> tuple[float, dict]:
        """(w, coef): the weight of the per-vector residual in the close cluster ``G`` at the
        partners' eigenvalues ``lam`` (per flexible position, sorted within the cluster), and the
        derivative of ``w`` as coefficients of the partners' eigenvalue derivatives
        (``dw = sum_a coef[a] dlam_a``).

        ``w = 3 rho^2 - 2 rho^3`` (1 beyond ``rho = 1``) of ``rho = g_a / g_m``, the model's
        relative eigenvalue gap over the measured one, at the adjacent pair of the cluster where
        that ratio is least. 0 when the data do not resolve the cluster (a measured frequency gap
        below :attr:`close_rtol`: no measured order to keep). The per-vector shape derivatives
        grow as 1 / gap; ``w`` vanishes as gap^2, so their product stays bounded."""
        if not self.handover or self.close_rtol <= 0:
            return 0.0, {}
        fm = self.data.frequencies_hz[self.flex]
        order = sorted(G, key=lambda a: (fm[a], a))
        if np.min(1.0 - fm[order][:-1] / fm[order][1:]) < self.close_rtol:
            return 0.0, {}
        lm, la = self.data.eigenvalues[self.flex][order], lam[order]
        gm = 1.0 - lm[:-1] / lm[1:]
        ratio = (1.0 - la[:-1] / la[1:]) / gm
        k = int(np.argmin(ratio))
        rho = float(ratio[k])
        if rho >= 1.0 or rho <= 0.0:
            return (1.0 if rho >= 1.0 else 0.0), {}
        ds = 6.0 * rho * (1.0 - rho) / gm[k]                     # dw / dg_a
        return 3.0 * rho ** 2 - 2.0 * rho ** 3, {order[k]: -ds / la[k + 1], order[k + 1]: ds * la[k] / la[k + 1] ** 2}

    def _sorted_in_groups(self, lam_all: np.ndarray, j: np.ndarray) -> np.ndarray:
        """``j`` with the analytical partners of every close cluster given to its measured modes in
        ascending frequency order (the measured by frequency, then position)."""
        groups = self.close_groups()
        if not groups:
            return j
        j = j.copy()
        fm = self.data.frequencies_hz[self.flex]
        for G in groups:
            js = sorted(j[G].tolist(), key=lambda i: (lam_all[i], i))
            j[sorted(G, key=lambda a: (fm[a], a))] = js
        return j

    def kept(self, model: ParametricModel) -> tuple | None:
        """(model, all eigenvalues, all computed modes, paired columns) of the last solution at
        ``model`` (this very object, while it is alive and among the recent ones), else None."""
        e = self._eig.get(id(model))
        return None if e is None or e[0]() is not model else (model,) + e[1:]

    def _keep_solution(self, m: ParametricModel, lam_all: np.ndarray, V: np.ndarray, j: np.ndarray) -> None:
        """Keep the solution at ``m`` for its Jacobian and its neighbours' starts, referring to the
        model weakly: a kept solution must not keep a trial model (its K, M and element matrices)
        alive after the search dropped it."""
        self._eig = {k: e for k, e in self._eig.items() if e[0]() is not None and k != id(m)}
        self._eig[id(m)] = (weakref.ref(m), lam_all, V, j)     # a few recent models (LM trials, the accepted one)
        while len(self._eig) > 6:
            self._eig.pop(next(iter(self._eig)))

    @property
    def weights(self) -> np.ndarray:
        norms = np.linalg.norm(self.data.shapes, axis=0)
        return np.concatenate([self.wf[self.flex]] + [self.ws[:, i] / norms[i] for i in self.flex])

    def at(self, x: ArrayLike, near: Point | None = None) -> Point:
        x = np.asarray(x, dtype=float)
        return self.at_model(self.ps.model_at(x, self.mass), x, near)

    def at_model(self, m: ParametricModel, x: np.ndarray, near: Point | None = None) -> Point:
        """Evaluate the model ``m`` (built at ``x``)."""
        ref = None if near is None else near.shapes
        M = None if near is None else near.model.M()
        # warm start from the tracked shapes; without them a fixed (seeded) start: ARPACK's own
        # random start advances within a process, and the same input would not give the same output
        v0 = np.random.default_rng(0).standard_normal(m.ndofs) if ref is None else np.sum(ref, axis=1)
        # the block solver (linalg.eigen) starts from the near point's computed modes when they are
        # at hand, else from the model family's last solution
        kept = None if near is None else self.kept(near.model)
        start = kept[2] if kept is not None else None
        f, V = m.modes(self.k, dense_limit=300, v0=v0, start=start)
        self.n_eigensolutions += 1
        lam_all = (2 * np.pi * f) ** 2
        lam, Vsel, j = paired_modes(f, V, self.data, self.rows, ref, M, by=self.start_pairing)
        if self._start_close is None:               # the first model evaluated fixes its close partners
            self._start_close = [g.tolist() for g in clusters(f[j], self.close_rtol, rigid=np.zeros(j.size, dtype=bool))
                                 if g.size > 1]
        j2 = self._sorted_in_groups(lam_all, j)
        if j2 is not j:
            lam, Vsel, j = lam_all[j2], V[:, j2], j2
        # a degenerate eigenspace's basis is the solver's choice: take the one the data select
        if self.align_degenerate:
            W = align_degenerate(lam_all, V, j, self.rows, self.data.shapes[:, self.flex])
            self.degenerate_start = self.degenerate_start or (near is None and W is not V)
            V, Vsel = W, W[:, j]
        self._keep_solution(m, lam_all, V, j)
        groups = self.close_groups()
        mix = [self.handover_weight(G, lam)[0] for G in groups]
        r = modal_property_residual(lam, Vsel, self.data, self.rows, self.wf, self.ws, groups, mix)
        return Point(x=x, r=r, model=m, shapes=Vsel)

    def jacobian_at(self, point: Point, cols: ArrayLike | None = None) -> np.ndarray:
        from .linalg.deflated import JACOBIAN_RTOL
        from .linalg.sensitivity import ModalLinearization

        model = point.model
        restricted = cols is not None
        cols = np.arange(self.size) if cols is None else np.asarray(cols, dtype=np.int64)
        if self.kept(model) is None:
            self.at_model(model, point.x)
        _, lam_all, V, j = self.kept(model)
        key = self._jacobian_key(lam_all, V, j)
        hit = _kept_jacobian(model, key, cols)
        if hit is not None:
            return hit
        K, M = model.K(), model.M()
        # the derivatives are written into the Jacobian's own array and chained there in place (at
        # 2e5 DOF each of the two arrays was ~0.75 GB), made once the adjoints are solved: the
        # adjoint solver's blocks and the Jacobian are not held at once
        shape = (self.flex.size * (1 + self.rows.size), cols.size)
        make = (lambda: np.empty(shape)) if len(j) == self.flex.size else (lambda: None)
        state = model.eigen_state(create=False) if self.scheduler is None else None
        if state is None:
            lin = ModalLinearization(K, M, lam_all, V, self.rows, modes=j, scheduler=self.scheduler,
                                     adjoint_rtol=JACOBIAN_RTOL)
            lin.adjoints(scheduler=self.scheduler)
            J = make()
            dlam, dphi = lin.parameter_derivatives(model, self.ps, self.mass, subset=cols, out=J)
        else:
            lin, dlam, dphi, J = self._linearize_sharing(state, model, lam_all, V, j, cols, make)
        self.n_factorizations += lin.n_factorizations
        self.n_krylov_iterations += lin.n_krylov_iterations
        self.n_krylov_fallbacks += lin.n_krylov_fallbacks
        J = self._chain(dlam, dphi, V, j, J, lam=lam_all[j])
        if restricted:
            model._cache["jacobian"] = (key, cols.copy(), J)
        return J

    def _jacobian_key(self, lam_all: np.ndarray, V: np.ndarray, j: np.ndarray) -> tuple:
        """What a Jacobian at one model depends on besides the model and its columns: the parameter
        space, data, sensor rows, mass flag, weights, the paired modes (their eigenvalues and sensor
        shapes: a rotated degenerate basis is another residual) and the close clusters."""
        parts = (self.rows, self.wf, self.ws, j, lam_all[j], V[self.rows][:, j])
        return (id(self.ps), id(self.data), bool(self.mass), tuple(tuple(G) for G in self.close_groups()),
                self.handover, float(self.close_rtol)) + tuple(np.ascontiguousarray(a).tobytes() for a in parts)

    def _linearize_sharing(self, state, model, lam_all, V, j, cols, make_out=lambda: None):
        """The linearization at ``model`` sharing one Cholesky of ``K - shift M`` with the family's
        eigen-solver state: its kept factorization when it is this model's (tet solids, and plates
        with ``linalg.eigen.LEND_FACTOR``: the deflated adjoints then factorize nothing, where the
        route choice prices them cheaper), else, when the state's block iteration is on
        (``linalg.eigen.REUSE_BLOCK``, or ``near_trials`` with a state that keeps modes), the one the
        deflated adjoints make, handed to the state (it
        preconditions the next trial points' eigen-solutions). Held under the state's lock: an
        eigen-solution may not refactor it meanwhile. ``make_out()``: the array the derivatives are
        written into (``parameter_derivatives(out=)``), made after the adjoints; returned last."""
        from .linalg.deflated import JACOBIAN_RTOL
        from .linalg.eigen import BLOCK_MIN_DOFS, REUSE_BLOCK, block_first      # read per call (settable)
        from .linalg.sensitivity import ModalLinearization

        K, M = model.K(), model.M()
        with state.lock:
            kept = state.factor_for(K, M)
            # inside linalg.eigen.near_trials: only a state that keeps modes (the kept-factorization
            # route) starts block iterations, the plates' analysis-only state does not; its kept
            # factorization is freed before this one is made (adopted after), so one is held at a time
            near = kept is None and block_first() and state.modes is not None
            adopt = kept is None and (REUSE_BLOCK or K.shape[0] >= BLOCK_MIN_DOFS or near)
            if kept is None and (not adopt or (near and not REUSE_BLOCK and K.shape[0] < BLOCK_MIN_DOFS)):
                # the kept factorization is another model's and, without the block iteration, serves
                # nothing but that model's Jacobian: freed before this one factorizes, so that two
                # Cholesky factors (5 GB each at 5e5 DOF) are never held at once
                state.release()
            lin = ModalLinearization(K, M, lam_all, V, self.rows, modes=j, factor=kept, keep_factor=adopt,
                                     adjoint_rtol=JACOBIAN_RTOL)
            if kept is not None and not adopt and not lin.takes_deflated():
                # priced direct even with the lent factorization (plates: a factorization costs
                # about one block solve): its numeric factor freed before the direct route
                # factorizes, its analysis kept for the next eigen-solution's refactorization
                state.release_numeric()
                lin = ModalLinearization(K, M, lam_all, V, self.rows, modes=j, adjoint_rtol=JACOBIAN_RTOL)
                kept = None
            try:
                lin.adjoints(scheduler=lin.scheduler)
                out = make_out()
                dlam, dphi = lin.parameter_derivatives(model, self.ps, self.mass, subset=cols, out=out)
            except BaseException:
                if lin.kept_factor is not None:
                    lin.kept_factor[1].free()
                raise
            if kept is not None and lin.route == "deflated":
                state.count("lent")
            if lin.kept_factor is not None:
                sigma, F, seconds = lin.kept_factor
                state.adopt(K, M, sigma, F, seconds)
        return lin, dlam, dphi, out

    def _chain(self, dlam, dphi, V, j, J=None, lam=None):
        """Residual derivatives from eigenvalue and sensor-shape derivatives (chain rule through
        the relative eigenvalue error and the best-scale shape residual), written in place into
        one preallocated array (at 1e5 DOF the stacked copies cost seconds). ``J``: the array that
        ``dlam`` and ``dphi`` are views of (``parameter_derivatives(..., out=J)``), chained in place
        (each block of rows depends on its own mode's derivatives only). ``lam``: the partners'
        eigenvalues (per flexible position), for the clusters' hand-over (:meth:`handover_weight`)."""
        lam_m = self.data.eigenvalues[self.flex]
        r, n_s, n = self.flex.size, self.rows.size, dlam.shape[1]
        J = np.empty((r + r * n_s, n)) if J is None else J
        groups = self.close_groups()
        mixes = [self.handover_weight(G, lam) if lam is not None else (0.0, {}) for G in groups]
        dl = {a: np.array(dlam[a]) for G, (w, _) in zip(groups, mixes) if w > 0 for a in G}   # before J[:r] is
        np.multiply((self.wf[self.flex] / lam_m)[:, None], dlam, out=J[:r])                    # written over
        for G, (w, coef) in zip(groups, mixes):
            dA = dphi[:, G, :].copy()                            # (a copy: J's blocks are dphi's)
            self._chain_group(G, dA, V, j, J)
            if w > 0:
                dw = sum((c * dl[a] for a, c in coef.items()), np.zeros(n))
                self._blend_group(G, w, dw, dA, V, j, J)
        done = {a for G in groups for a in G}
        for a in range(r):
            if a not in done:
                self._vector_rows(a, dphi[:, a, :], V[self.rows, j[a]], J[r + a * n_s:r + (a + 1) * n_s])
        return J

    def _vector_rows(self, a: int, d: np.ndarray, psi_a: np.ndarray, blk: np.ndarray) -> None:
        """The per-vector shape rows of flexible position ``a`` into ``blk`` (n_s, n): the derivative of
        ``c psi_a`` (best scale ``c``) from the sensor-shape derivatives ``d`` (n_s, n), weighted."""
        i = self.flex[a]
        psi_m = self.data.shapes[:, i]
        aa = float(psi_a @ psi_a)
        if aa == 0.0:          # a mode zero at every sensor: its best-scale fit has no derivative
            blk[:] = 0.0
            return
        c = (psi_a @ psi_m) / aa
        dc = (psi_m @ d) / aa - 2.0 * c * (psi_a @ d) / aa
        np.multiply(d, c, out=blk)
        blk += np.outer(psi_a, dc)
        blk *= (self.ws[:, i] / np.linalg.norm(psi_m))[:, None]

    def _blend_group(self, G: list, w: float, dw: np.ndarray, dA: np.ndarray, V: np.ndarray, j: np.ndarray,
                     J: np.ndarray) -> None:
        """Rows of the cluster ``G`` handed over by ``w`` (:meth:`handover_weight`; ``dw`` its
        derivative, (n,)): ``(1 - w) J_sub + w J_vec + (r_vec - r_sub) dw``, over the subspace rows
        ``J_sub`` already in ``J`` (:meth:`_chain_group`) and the per-vector ones (:meth:`_vector_rows`)."""
        r, n_s = self.flex.size, self.rows.size
        A = V[self.rows][:, j[G]]
        for q, a in enumerate(G):
            i = self.flex[a]
            psi_m, psi_a = self.data.shapes[:, i], A[:, q]
            scale = self.ws[:, i] / np.linalg.norm(psi_m)
            r_sub = scale * (A @ np.linalg.lstsq(A, psi_m, rcond=None)[0] - psi_m)
            r_vec = scale * (_best_scale(psi_a, psi_m) * psi_a - psi_m)
            blk = J[r + a * n_s:r + (a + 1) * n_s]
            vec = np.empty_like(blk)
            self._vector_rows(a, dA[:, q, :], psi_a, vec)
            blk *= 1.0 - w
            blk += w * vec + np.outer(r_vec - r_sub, dw)

    def _chain_group(self, G: list, dA: np.ndarray, V: np.ndarray, j: np.ndarray, J: np.ndarray) -> None:
        """Rows of the close cluster ``G`` in ``J``: the derivative of the subspace fit ``A c`` of each
        measured shape, ``dA c + A dc`` with ``dc = (A^T A)^-1 (dA^T rho - A^T dA c)``, ``rho = psi_m - A c``
        (``dA``: the members' sensor-shape derivatives (n_s, m, n)). A rotation within the cluster,
        ``dA = A X``, gives 0 (``A^T rho = 0``): the ill-conditioned within-pair parts of the
        individual derivatives cancel."""
        r, n_s = self.flex.size, self.rows.size
        A = V[self.rows][:, j[G]]
        G_inv = np.linalg.pinv(A.T @ A)
        for a in G:
            i = self.flex[a]
            psi_m = self.data.shapes[:, i]
            c = np.linalg.lstsq(A, psi_m, rcond=None)[0]
            rho = psi_m - A @ c
            dAc = np.einsum("skd,k->sd", dA, c)
            dc = G_inv @ (np.einsum("skd,s->kd", dA, rho) - A.T @ dAc)
            blk = J[r + a * n_s:r + (a + 1) * n_s]
            np.add(dAc, A @ dc, out=blk)
            blk *= (self.ws[:, i] / np.linalg.norm(psi_m))[:, None]


def _kept_jacobian(model: ParametricModel, key: tuple, cols: np.ndarray) -> np.ndarray | None:
    """A copy of the Jacobian over ``cols`` from the one last taken at this very ``model`` over
    explicit columns (``model._cache["jacobian"]``: key, columns, J) when its ``key``
    (:meth:`ModalPropertyResidual._jacobian_key`) is the same and its columns hold ``cols``, else None.

    Why: the element finish ends on a Jacobian at its final point, and the identifiability analysis
    at the updated model asks for the same derivatives over the changed elements (a subset); at 1e6
    DOF that second linearization is a minute. Only restricted Jacobians are kept: a whole-mesh one
    (1e6 columns: ~2 GB) would outlive the search's use of it."""
    kept = model._cache.get("jacobian")
    if kept is None or kept[0] != key:
        return None
    kc, J = kept[1], kept[2]
    if kc.size == cols.size and np.array_equal(kc, cols):
        return J.copy()
    pos = np.full(int(max(kc.max(initial=-1), cols.max(initial=-1))) + 1, -1, dtype=np.int64)
    pos[kc] = np.arange(kc.size)
    idx = pos[cols]
    return None if np.any(idx < 0) else J[:, idx]


# ------------------------------------------------------------------ discovery
# ------------------------------------------------------------------ discovery's whitened chi2
# Noise-weighted misfit of a model against measured modes, as a residual vector.
#
# ``chi2 = sum_i (df_i / (f_i s_f))^2 + sum_i sum_j ((s_ji - c_i v_ji) / s_ji^std)^2`` over the
# flexible measured modes (frequency term plus the weighted least-squares shape residual after the
# best scale ``c_i``). The residual vector is laid out mode by mode: ``[frequency_i, shape_i (n_s)]``.
#
# Close modes: analytical modes paired with measured ones whose frequencies lie within
# ``cluster_tol`` (relative; default REPEATED_RTOL, the update residual's threshold: at 2 % a pair
# 0.1-2 % apart with distinct shapes lost its in-plane angle, see docs/notes/probe10.md) of each
# other form a cluster. A small change of the model rotates the shapes of a cluster into each
# other (the shape derivatives grow as 1 / frequency gap), so the MAC pairing and a one-shape
# residual jump and the linearization fails. Within a cluster the
# modes are therefore paired by frequency order, and each measured shape is compared with the
# cluster's *subspace* (least-squares fit by all its shapes, ``s_i - V_C c_i``), which changes
# smoothly with the model.
UNPAIRED = 1e6          # residual of a measured mode that no model mode pairs with (chi2 1e12)


def modes_of(K: sp.spmatrix | sp.sparray, M: sp.spmatrix | sp.sparray, k: int,
             sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` lowest (frequencies_hz, mass-normalized shapes) of (K, M), as
    :meth:`ParametricModel.modes` returns them (dense up to 500 DOF, else shift-invert Lanczos at
    ``sigma``, a shift at the scale of the lowest measured eigenvalue, on a kept factorization)."""
    import scipy.linalg as sla
    n = K.shape[0]
    k = min(int(k), n)
    if n <= 500:
        Kd, Md = K.toarray(), M.toarray()
        diagM = np.diag(Md)
        scale = float(np.mean(np.abs(np.diag(Kd)))) / max(float(np.mean(np.abs(diagM[diagM != 0]))), 1e-300) \
            if np.any(diagM != 0) else 1.0
        shift = -1e-6 * scale
        try:
            mu, W = sla.eigh(Md, Kd - shift * Md, subset_by_index=(n - k, n - 1))
            lam, V = shift + 1.0 / mu[::-1], W[:, ::-1]
        except (np.linalg.LinAlgError, ValueError):
            lam, V = sla.eigh(Kd, Md, subset_by_index=(0, k - 1))
    else:
        from .model.parametric import _shift_invert_eigsh
        # (a fixed start vector: ARPACK's own random start depends on the calls made before)
        v0 = 1.0 + 0.37 * np.sin(np.arange(n, dtype=float))
        lam, V = _shift_invert_eigsh(K.tocsc(), M.tocsc(), k, sigma, v0)
    return normalized_modes(lam, V, M)


def _merged(paired: np.ndarray, sets: list) -> list[list[int]]:
    """The positions ``paired`` grouped by the union of the overlapping ``sets`` (each a list of
    positions; positions not in ``paired`` are dropped), every position in one group."""
    label = {int(i): int(i) for i in paired}
    for g in sets:
        g = [int(i) for i in g if int(i) in label]
        if len(g) > 1:
            old = {label[i] for i in g}
            new = min(old)
            for i in label:
                if label[i] in old:
                    label[i] = new
    out: dict = {}
    for i in paired:
        out.setdefault(label[int(i)], []).append(int(i))
    return list(out.values())


class WhitenedModalMisfit(Objective):
    """Discovery's noise-whitened frequency + shape misfit against the flexible measured modes
    (sensors labelled; see the section comment above for the formula and the close-mode rule).

    Two uses, one residual: :meth:`evaluate` scores any model (the residual vector and the per-mode
    quantities), and as an :class:`Objective` its parameters are the strengths of the effects it is
    asked about. :meth:`over` returns the objective over ``x -> build(x)`` (``n`` strengths): ``at``
    evaluates the built model, ``jacobian_at`` is exact from ``derivatives(x, ev)`` (the eigenvalue
    and sensor-shape derivatives ``(dlam (r, n), dv (n_s, r, n))`` of the paired modes, from the
    candidate's matrix directions) or, without it, a forward difference with steps ``h`` (the test
    oracle, ``n`` evaluations). The misfit as constructed has no parameters (``size`` 0)."""

    #: evaluation failures of a candidate build (e.g. a singular model at an extreme strength): the
    #: point gets an infinite cost, so a solver rejects it instead of stopping
    ERRORS = (ValueError, RuntimeError, np.linalg.LinAlgError, ArithmeticError)

    def __init__(self, data: ModalData, frequency_tol: float, shape_tol: float, cluster_tol: float = REPEATED_RTOL,
                 start_clusters: bool = False):
        super().__init__(None)
        self.build: Callable | None = None
        self.n, self.derivatives, self.h = 0, None, np.zeros(0)
        self.data = data
        self.cluster_tol = float(cluster_tol)
        #: clusters as :class:`ModalPropertyResidual` forms them (the update's residual): measured modes
        #: within ``cluster_tol`` merged with those whose partners were that close in the first model
        #: evaluated, fixed from then on (the status judges an update by the misfit it fitted);
        #: False: re-clustered at every model by its partners (discovery)
        self.start_clusters = bool(start_clusters)
        self._start_groups: list | None = None
        fm = data.frequencies_hz
        self.flex = np.flatnonzero(fm > 1e-6 * max(1.0, float(fm.max())))
        if self.flex.size == 0:
            raise ValueError("discover needs at least one flexible (non-zero frequency) measured mode")
        S = data.shapes[:, self.flex]
        self.S = S
        self.fm = fm[self.flex]
        if data.frequency_std is not None:
            sf = data.frequency_std[self.flex] / self.fm
        else:
            sf = np.full(self.flex.size, float(frequency_tol))
        self.sf = np.maximum(sf, 1e-12)
        if data.shape_std is not None:
            ss = data.shape_std[:, self.flex].copy()
        else:
            ss = np.broadcast_to(shape_tol * np.max(np.abs(S), axis=0), S.shape).copy()
        self.ss = np.maximum(ss, 1e-12 * np.max(np.abs(S), axis=0))
        self.n_obs = int(self.flex.size * S.shape[0])      # r frequencies + r (n_M - 1) shape dof
        self.n_rigid_data = int(fm.size - self.flex.size)
        self.ns = S.shape[0]
        self.r = self.flex.size
        # shift-invert point of the sparse eigen-solutions: below the rigid-body modes, at the
        # scale of the lowest measured eigenvalue (fast convergence of the wanted modes)
        self.sigma = -0.25 * float((2 * np.pi * self.fm.min()) ** 2)

    def over(self, build: Callable, n: int, derivatives: Callable | None = None,
             h: ArrayLike = 1e-6) -> WhitenedModalMisfit:
        """This misfit as the objective of ``n`` strengths ``x``, the model being ``build(x)`` (see the
        class doc); the data, tolerances and weights are shared, the cost counters are its own."""
        out = copy.copy(self)
        Objective.__init__(out, None)
        out.build, out.n, out.derivatives = build, int(n), derivatives
        out.h = np.broadcast_to(np.asarray(h, dtype=float), (int(n),))
        return out

    @property
    def size(self) -> int:
        return self.n

    @property
    def labels(self) -> list:
        return [f"s{k}" for k in range(self.n)]

    @property
    def weights(self) -> np.ndarray:
        return np.concatenate([np.r_[1.0 / self.sf[i], 1.0 / self.ss[:, i]] for i in range(self.r)])

    def at(self, x: ArrayLike, near: Point | None = None) -> Point:
        if self.build is None:
            raise ValueError("WhitenedModalMisfit has no parameters: use over(build, n) for the strengths' objective")
        x = np.atleast_1d(np.asarray(x, dtype=float))
        self.n_eigensolutions += 1
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                ev = self.evaluate(self.build(x))
        except self.ERRORS:
            return Point(x=x, r=np.full(self.r * (1 + self.ns), np.inf), state=None)
        return Point(x=x, r=ev["res"], state=ev)

    def jacobian_at(self, point: Point, cols: ArrayLike | None = None) -> np.ndarray:
        cols = np.arange(self.n) if cols is None else np.asarray(cols, dtype=np.int64)
        if self.derivatives is not None:
            dlam, dv = self.derivatives(point.x, point.state)
            return self.linearized(point.state, dlam[:, cols], dv[:, :, cols])
        J = np.empty((point.r.size, cols.size))
        for a, q in enumerate(cols):
            step = self.h[q] * max(1.0, abs(point.x[q]))
            for s_ in (step, -step):          # backward where the forward build fails
                xp = point.x.copy()
                xp[q] += s_
                rp = self.at(xp).r
                if np.all(np.isfinite(rp)):
                    break
            J[:, a] = (rp - point.r) / s_
        return J

    def block(self, i: int) -> slice:
        """Slice of mode i's entries in the residual vector."""
        n = 1 + self.ns
        return slice(i * n, (i + 1) * n)

    def rows(self, model: ParametricModel) -> np.ndarray:
        """Free-DOF index of each sensor in ``model``; -1 where the model fixes the sensor's DOF."""
        out = np.empty(len(self.data.dofs), dtype=np.int64)
        for j, d in enumerate(self.data.dofs):
            if isinstance(d, tuple):
                fj = model.full_dof(*d)
                out[j] = -1 if model.fixed[fj] else model.full2free[fj]
            else:                                 # discover labels every sensor first
                out[j] = int(d)
        return out

    def n_modes(self, model: ParametricModel) -> int:
        return modes_needed(self.r + self.n_rigid_data, model.n_finite_modes)

    def evaluate(self, model: Any) -> dict:
        """Residual vector and per-mode quantities of ``model`` (pairing by MAC).

        ``model`` is a ParametricModel, a triple ``(K, M, base)`` of free-DOF matrices on the DOF of
        ``base`` (a candidate linear in its strength, evaluated without building a model), or an
        object with the modes already computed: ``f`` (Hz) and ``Vs`` (their values at the sensors,
        0 where the sensor's DOF is fixed), e.g. a reduced candidate family's modes."""
        if hasattr(model, "Vs") and hasattr(model, "f"):
            return self.evaluate_modes(np.asarray(model.f), np.asarray(model.Vs))
        if isinstance(model, tuple):
            K, M, base = model
            rows = self.rows(base)
            f, V = modes_of(K, M, self.n_modes(base), self.sigma)
        else:
            rows = self.rows(model)
            if model.ndofs <= 500:
                f, V = model.modes(self.n_modes(model))
            else:
                f, V = modes_of(model.K(), model.M(), self.n_modes(model), self.sigma)
        return self.evaluate_modes(f, _sensor_values(V, rows), V=V, rows=rows)

    def evaluate_modes(self, f: np.ndarray, Vs: np.ndarray, V: np.ndarray | None = None,
                       rows: np.ndarray | None = None) -> dict:
        """:meth:`evaluate` from computed modes: frequencies ``f`` (Hz, ascending) and their sensor
        values ``Vs`` (n_sensors, k); ``V`` (full shapes) and ``rows`` are only passed through."""
        r = self.r
        el = np.flatnonzero(f > 1e-6 * max(1.0, float(f.max())))
        Va = Vs[:, el]
        mac, pairs = self._pairing(f[el], Va)
        res = np.zeros(r * (1 + self.ns))
        ferr = np.full(r, np.nan)
        macs = np.zeros(r)
        pair = np.full(r, -1)
        for i in range(r):
            res[self.block(i).start] = UNPAIRED
        for i, j in pairs:
            pair[i] = j                                             # (index into el for now)
        groups = self._clusters(f[el], pair)
        coef = [np.zeros(0)] * r
        for G in groups:
            A = Va[:, pair[G]]
            for i in G:
                b = self.block(i)
                sw = 1.0 / self.ss[:, i]
                c, ri = _subspace_fit(sw[:, None] * A, sw * self.S[:, i])
                fa = f[el[pair[i]]]
                ferr[i] = (fa - self.fm[i]) / self.fm[i]
                res[b.start] = ferr[i] / self.sf[i]
                res[b.start + 1:b.stop] = ri
                macs[i] = mac[i, pair[i]]
                coef[i] = c
        pair = np.where(pair >= 0, el[np.maximum(pair, 0)], -1)
        scale = np.array([c[list(g).index(i)] if c.size else 0.0 for i, (c, g) in
                          enumerate(zip(coef, self._group_of(groups, r)))])
        chi = np.array([float(np.sum(res[self.block(i)] ** 2)) for i in range(r)])
        return dict(res=res, chi=chi, chi2=float(np.sum(chi)), ferr=ferr, mac=macs, pair=pair, f=f, V=V, Vs=Vs,
                    rows=rows, scale=scale, coef=coef, groups=self._group_of(groups, r))

    def _pairing(self, fa, Va):
        """(MAC matrix, pairs) of the package's one pairing (:func:`~skfem_update.correlation.pair_modes`:
        MAC, one-to-one by the package's assignment, repeated analytical modes by subspace, modes
        invisible at the sensors never paired). With no repeated or rigid analytical modes the
        subspace and cluster steps do nothing, and the assignment is called directly (discovery
        evaluates thousands of trial models; the general routine's checks cost more than the solve)."""
        from .correlation import _assign, _default_rigid_tol, _mac, tiebroken
        if fa.size and np.all(np.isfinite(fa)) and np.all(np.isfinite(Va)):
            fs = np.sort(fa)
            close = np.diff(fs) <= 1e-3 * np.maximum(fs[1:], fs[:-1])
            if fs[0] > _default_rigid_tol(fa, self.fm) and not np.any(close):
                na = np.max(np.abs(Va), axis=0)
                M = _mac(self.S, Va)
                ok = np.broadcast_to(~(na <= 1e-8 * float(np.max(na))), M.shape)
                return M, sorted(_assign(tiebroken(M, fa, self.fm), ok))
        pr = pair_modes(fa, Va, self.fm, self.S, mac_min=0.0)
        return pr.mac_matrix, pr.pairs

    @staticmethod
    def _group_of(groups, r):
        out = [np.array([i]) for i in range(r)]
        for G in groups:
            for i in G:
                out[i] = np.asarray(G)
        return out

    def _clusters(self, fel, pair):
        """Measured modes grouped by close paired analytical frequencies (:func:`~skfem_update.correlation.clusters`
        at ``cluster_tol``; with ``start_clusters`` the groups of the first model evaluated, merged with the
        measured close modes); within a group the pairs are re-assigned by frequency order (``pair`` is
        changed in place)."""
        paired = np.array([i for i in range(pair.size) if pair[i] >= 0], dtype=int)
        if paired.size == 0:
            return []
        none = np.zeros(paired.size, dtype=bool)
        groups = [paired[g].tolist() for g in clusters(fel[pair[paired]], self.cluster_tol, none)]
        if self.start_clusters:
            if self._start_groups is None:
                self._start_groups = [G for G in groups if len(G) > 1]
            groups = _merged(paired, [paired[g].tolist() for g in clusters(self.fm[paired], self.cluster_tol, none)]
                             + self._start_groups)
        for G in groups:
            if len(G) > 1:
                js = sorted(pair[G], key=lambda j: fel[j])
                for i, j in zip(sorted(G, key=lambda i: self.fm[i]), js):
                    pair[i] = j
        return [sorted(G) for G in groups]

    def per_mode(self, model: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        e = self.evaluate(model)
        return e["chi"], e["ferr"], e["mac"]

    def __call__(self, model: ParametricModel, detail: bool = False) -> float | tuple[float, np.ndarray, np.ndarray]:
        e = self.evaluate(model)
        if detail:
            return e["chi2"], e["ferr"], e["mac"]
        return e["chi2"]

    def linearized(self, ev: dict, dlam: np.ndarray, dv: np.ndarray) -> np.ndarray:
        """Linearized residual derivatives (n_res, n_dir) from eigenvalue derivatives ``dlam`` (r, n_dir) of the
        paired model modes and derivatives ``dv`` (n_s, r, n_dir) of their sensor values."""
        nd = dlam.shape[1]
        J = np.zeros((self.r * (1 + self.ns), nd))
        for i in range(self.r):
            j = ev["pair"][i]
            if j < 0:
                continue
            b = self.block(i)
            fa = ev["f"][j]
            lam = (2 * np.pi * fa) ** 2
            J[b.start] = (fa / self.fm[i]) * dlam[i] / (2.0 * lam) / self.sf[i]
            G = ev["groups"][i]
            sw = 1.0 / self.ss[:, i]
            V = ev["Vs"][:, ev["pair"][G]]
            A = sw[:, None] * V                                          # (n_s, m)
            dA = sw[:, None, None] * dv[:, G, :]                         # (n_s, m, nd)
            c = ev["coef"][i]
            rho = ev["res"][b.start + 1:b.stop]
            dAc = np.einsum("skd,k->sd", dA, c)
            dc = np.linalg.pinv(A.T @ A) @ (np.einsum("skd,s->kd", dA, rho) - A.T @ dAc)
            J[b.start + 1:b.stop] = -dAc - A @ dc
        return J


def _sensor_values(V, rows):
    """Rows ``rows`` of ``V`` (n_sensors, k), zero where the row is -1 (a sensor on a fixed DOF)."""
    return np.where((rows >= 0)[:, None], V[np.maximum(rows, 0)], 0.0)


def _subspace_fit(A, b):
    """(c, b - A c) of the least-squares fit of ``b`` by the columns of ``A``."""
    if A.shape[1] == 1:
        a = A[:, 0]
        c = np.array([float(a @ b) / max(float(a @ a), 1e-300)])
    else:
        c = np.linalg.lstsq(A, b, rcond=1e-10)[0]
    return c, b - A @ c
