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
* :class:`CandidateMisfit` -- discovery's noise-whitened chi2 (:mod:`skfem_update.discovery.misfit`)
  of a model family ``build(x)`` (one hidden-effect candidate and its strengths).

The solvers (:mod:`skfem_update.solvers`: bounded Levenberg-Marquardt, truncated-SVD Gauss-Newton,
projected forward-selection gains) take any of them. The point-wise protocol avoids repeated
eigen-solutions: ``at(x, near)`` evaluates once and keeps what the Jacobian needs in a
:class:`Point`; ``near`` (the current iterate) lets the modal objectives track modes between
iterates instead of re-pairing them.

Examples
--------
>>> import numpy as np, skfem_update as su
>>> from skfem_update.updating import ParameterSpace
>>> from skfem_update.modal_fit import modal_residual_weights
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
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import scipy.sparse as sp

from .expansion import expand_mode

__all__ = ["Objective", "Point", "ModalForceResidual", "ModalForceState", "ModalPropertyResidual",
           "CandidateMisfit", "modal_force_system"]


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
    :class:`~skfem_update.updating.ParameterSpace` (``size`` parameters, ``labels``).

    Subclasses implement :meth:`at` and :meth:`jacobian_at`; ``weights`` gives the weight of each
    residual entry (``r = weights * raw residual``). Counters ``n_eigensolutions`` and
    ``n_factorizations`` state the cost actually paid."""

    def __init__(self, space):
        self.ps = space
        self.n_eigensolutions = 0
        self.n_factorizations = 0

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
    def jacobian_at(self, point: Point, cols=None):
        """``d r / d x[cols]`` at an evaluated point (all parameters when ``cols`` is None)."""

    def residual(self, x: np.ndarray) -> np.ndarray:
        return self.at(np.asarray(x, dtype=float)).r

    def jacobian(self, x: np.ndarray, cols=None):
        return self.jacobian_at(self.at(np.asarray(x, dtype=float)), cols)

    def cost(self, x: np.ndarray) -> float:
        return self.at(np.asarray(x, dtype=float)).cost


# ------------------------------------------------------------------ SB-EBE: modal force residual
class ModalForceState:
    """Everything SB-EBE needs at one x: expansions ``V`` (Eq. 15), modal force residuals ``R``,
    the bases ``Q`` of the correctable residual space, the objective ``J = sum (w_i ||R_i||)^2``."""

    def __init__(self, ps, x, mass, data, rows, w2, scales, weights, want_Q=True):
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


def modal_force_system(ps, st, w2, mass, subset, projection):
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

    def __init__(self, ps, data, rows, mass, weights, scales=None, projection=True):
        super().__init__(ps)
        self.data, self.rows, self.mass, self.projection = data, rows, mass, projection
        self.w2 = data.eigenvalues
        self.mode_weights = np.asarray(weights, dtype=float)
        self.scales = np.ones(data.n_modes) if scales is None else scales

    @property
    def weights(self) -> np.ndarray:
        n = self.ps.model.ndofs
        return np.repeat(self.mode_weights, n)

    def state(self, x, want_Q=True) -> ModalForceState:
        """The expansions and residuals at ``x`` (one factorization per mode)."""
        st = ModalForceState(self.ps, x, self.mass, self.data, self.rows, self.w2, self.scales,
                             self.mode_weights, want_Q=want_Q)
        self.n_factorizations += len(self.w2)
        return st

    def point(self, st: ModalForceState) -> Point:
        r = np.concatenate([self.mode_weights[i] * st.R[i] for i in range(len(st.R))])
        return Point(x=st.x, r=r, model=st.model, shapes=st.V, state=st)

    def at(self, x, near=None) -> Point:
        return self.point(self.state(np.asarray(x, dtype=float)))

    def jacobian_at(self, point, cols=None):
        cols = np.arange(self.size) if cols is None else np.asarray(cols, dtype=np.int64)
        Bs = self.ps.columns(point.model, point.shapes, self.w2, self.mass, cols)
        return sp.vstack([self.mode_weights[i] * B for i, B in enumerate(Bs)]).tocsr()

    def system(self, st: ModalForceState, subset):
        """``(A, g)`` of :func:`modal_force_system` for this objective's settings."""
        return modal_force_system(self.ps, st, self.w2, self.mass, subset, self.projection)


# ------------------------------------------------------------------ modal properties
def paired_modes(model, data, rows, k, ref_full=None, M=None):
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


def modal_property_residual(lam_a, Vsel, data, rows, wf, ws):
    """``[w_f (lam_a - lam_m) / lam_m, w_s (c psi_a - psi_m) / ||psi_m||]`` over the flexible modes
    (``c``: the best scale of the analytical sensor shape onto the measured one)."""
    flex = np.flatnonzero(data.frequencies_hz > 0)
    lam_m = data.eigenvalues[flex]
    out = [wf[flex] * (lam_a - lam_m) / lam_m]
    for a, i in enumerate(flex):
        psi_m = data.shapes[:, i]
        psi_a = Vsel[rows, a]
        c = (psi_a @ psi_m) / (psi_a @ psi_a)
        out.append(ws[:, i] * (c * psi_a - psi_m) / np.linalg.norm(psi_m))
    return np.concatenate(out)


class ModalPropertyResidual(Objective):
    """Modal-property residual (see :mod:`skfem_update.modal_fit` for the formula and the weights
    ``wf`` (r,), ``ws`` (n_M, r)) of the modes paired by MAC, tracked between iterates.

    The Jacobian comes from the element sensitivities
    (:class:`~skfem_update.sensitivity.ModalLinearization`): Fox's eigenvalue derivatives and
    Nelson-adjoint sensor-shape derivatives, one factorization per paired mode for all parameters
    at once (finite differences cost an eigen-solution per parameter)."""

    def __init__(self, ps, data, rows, mass, wf, ws, k: int | None = None, scheduler=None):
        super().__init__(ps)
        self.data, self.rows, self.mass = data, rows, mass
        self.flex = np.flatnonzero(data.frequencies_hz > 0)
        if self.flex.size == 0:
            raise ValueError("the modal-property fit needs at least one flexible (non-zero frequency) measured mode")
        self.wf, self.ws = wf, ws
        self.k = min(ps.model.ndofs - 1, data.n_modes + 6) if k is None else int(k)
        self.scheduler = scheduler       # dask scheduler for the per-mode factorizations (None: in-process)
        self._eig = {}

    @property
    def weights(self) -> np.ndarray:
        norms = np.linalg.norm(self.data.shapes, axis=0)
        return np.concatenate([self.wf[self.flex]] + [self.ws[:, i] / norms[i] for i in self.flex])

    def at(self, x, near=None) -> Point:
        x = np.asarray(x, dtype=float)
        return self.at_model(self.ps.model_at(x, self.mass), x, near)

    def at_model(self, m, x, near=None) -> Point:
        """Evaluate the model ``m`` (built at ``x``)."""
        ref = None if near is None else near.shapes
        M = None if near is None else near.model.M()
        v0 = None if ref is None else np.sum(ref, axis=1)        # warm start from the tracked shapes
        f, V = m.modes(self.k, dense_limit=300, v0=v0)
        self.n_eigensolutions += 1
        lam_all = (2 * np.pi * f) ** 2
        lam, Vsel, j = paired_modes(m, self.data, self.rows, self.k, ref, M)
        self._eig[id(m)] = (m, lam_all, V, j)          # a few recent models (LM trials, the accepted one)
        while len(self._eig) > 6:
            self._eig.pop(next(iter(self._eig)))
        r = modal_property_residual(lam, Vsel, self.data, self.rows, self.wf, self.ws)
        return Point(x=x, r=r, model=m, shapes=Vsel)

    def jacobian_at(self, point, cols=None):
        from .sensitivity import ModalLinearization

        model = point.model
        cols = np.arange(self.size) if cols is None else np.asarray(cols, dtype=np.int64)
        if id(model) not in self._eig:
            self.at_model(model, point.x)
        _, lam_all, V, j = self._eig[id(model)]
        lin = ModalLinearization(model.K(), model.M(), lam_all, V, self.rows, modes=j, scheduler=self.scheduler)
        dlam, dphi = lin.parameter_derivatives(model, self.ps, self.mass, subset=cols)
        self.n_factorizations += lin.n_factorizations
        return self._chain(dlam, dphi, V, j)

    def _chain(self, dlam, dphi, V, j):
        """Residual derivatives from eigenvalue and sensor-shape derivatives (chain rule through
        the relative eigenvalue error and the best-scale shape residual), written in place into
        one preallocated array (at 1e5 DOF the stacked copies cost seconds)."""
        lam_m = self.data.eigenvalues[self.flex]
        r, n_s, n = self.flex.size, self.rows.size, dlam.shape[1]
        J = np.empty((r + r * n_s, n))
        np.multiply((self.wf[self.flex] / lam_m)[:, None], dlam, out=J[:r])
        for a, i in enumerate(self.flex):
            psi_m = self.data.shapes[:, i]
            psi_a = V[self.rows, j[a]]
            d = dphi[:, a, :]                                    # (n_rows, n_cols)
            aa = psi_a @ psi_a
            c = (psi_a @ psi_m) / aa
            dc = (psi_m @ d) / aa - 2.0 * c * (psi_a @ d) / aa
            blk = J[r + a * n_s:r + (a + 1) * n_s]
            np.multiply(d, c, out=blk)
            blk += np.outer(psi_a, dc)
            blk *= (self.ws[:, i] / np.linalg.norm(psi_m))[:, None]
        return J


# ------------------------------------------------------------------ discovery
class CandidateMisfit(Objective):
    """Discovery's whitened misfit (:class:`skfem_update.discovery.misfit.Misfit`) of the model
    family ``build(x)`` of one candidate (``x``: its strengths, in the candidate's own variables).

    ``derivatives(x, ev)`` (optional) returns the eigenvalue and sensor-shape derivatives
    ``(dlam (r, n), dv (n_s, r, n))`` of the paired modes at the evaluation ``ev`` (from the
    candidate's matrix directions and :func:`skfem_update.discovery.linearize.linearization`);
    without it the Jacobian is a forward difference (the test oracle, ``n`` evaluations)."""

    def __init__(self, misfit, build: Callable, n: int, derivatives: Callable | None = None, h: float = 1e-6):
        super().__init__(None)
        self.misfit, self.build, self.n, self.derivatives, self.h = misfit, build, int(n), derivatives, h

    @property
    def size(self) -> int:
        return self.n

    @property
    def labels(self) -> list:
        return [f"s{k}" for k in range(self.n)]

    @property
    def weights(self) -> np.ndarray:
        m = self.misfit
        return np.concatenate([np.r_[1.0 / m.sf[i], 1.0 / m.ss[:, i]] for i in range(m.r)])

    def at(self, x, near=None) -> Point:
        x = np.atleast_1d(np.asarray(x, dtype=float))
        ev = self.misfit.evaluate(self.build(x))
        self.n_eigensolutions += 1
        return Point(x=x, r=ev["res"], state=ev)

    def jacobian_at(self, point, cols=None):
        cols = np.arange(self.n) if cols is None else np.asarray(cols, dtype=np.int64)
        if self.derivatives is not None:
            dlam, dv = self.derivatives(point.x, point.state)
            return self.misfit.jacobian(point.state, dlam[:, cols], dv[:, :, cols])
        J = np.empty((point.r.size, cols.size))
        for a, q in enumerate(cols):
            xp = point.x.copy()
            step = self.h * max(1.0, abs(xp[q]))
            xp[q] += step
            J[:, a] = (self.at(xp).r - point.r) / step
        return J
