"""The correlation of a model with the data as an :class:`~skfem_update.updating.UpdateResult`
(frequency errors, MAC, pairs, expanded shapes): what reports draw for the analytical model
("before") and the model with the discovered effects ("after").

Small models (up to :data:`~.reanalysis.DENSE_LIMIT` free DOF) get the paper's expansion of the
measured shapes (Eq. 15) by an SB-EBE run without iterations. On larger ones that expansion costs
one factorization of the augmented system per mode (5,022-DOF tet block: 15 s against the whole
discovery's budget of seconds), so their "expanded shapes" are the model's own paired modes, mass
normalized, and the modes already computed by discovery are reused (no second eigen-solution).
"""
from __future__ import annotations

import time
import warnings
from typing import TYPE_CHECKING

import numpy as np

from ..correlation import modes_needed
from ..data.modal import ModalData
from .reanalysis import DENSE_LIMIT

if TYPE_CHECKING:
    from ..model.parametric import ParametricModel
    from ..result import UpdateResult
    from .reanalysis import BasePoint

__all__ = ["labelled", "usable", "correlation", "node_residuals"]


def labelled(data: ModalData, model: ParametricModel) -> ModalData:
    """``data`` with integer sensor DOF (free-DOF indices of ``model``) replaced by ``(node, dof)`` labels.

    Integer DOF name a free DOF of one particular model: once a support is released the free DOF
    are renumbered and the integers point at other sensors. Labels are resolved once, here,
    against the model they were given for."""
    import dataclasses
    f = getattr(data, "labelled", None)
    if callable(f):
        return f(model)
    if all(isinstance(d, tuple) for d in data.dofs):
        return data
    out = []
    for d in data.dofs:
        if isinstance(d, tuple):
            out.append(d)
        else:
            if not 0 <= int(d) < model.ndofs:
                raise ValueError(f"measured DOF index {d} is outside the model's {model.ndofs} free DOF")
            out.append(model.dof_label(int(d)))
    return dataclasses.replace(data, dofs=tuple(out))


def usable(data: ModalData, model: ParametricModel) -> ModalData:
    """``data`` without the sensors on DOF that ``model`` fixes (the expansion cannot place them)."""
    keep = [j for j, d in enumerate(data.dofs) if not (isinstance(d, tuple) and model.fixed[model.full_dof(*d)])]
    return data if len(keep) == len(data.dofs) else data.select_dofs(keep)


def _kpar(model):
    kpar = next((p for p in model.parameters if "K" in model.enters(p)), None)
    if kpar is None:
        raise ValueError("the model has no parameter entering K (needed for the correlation run)")
    return kpar


def correlation(model: ParametricModel, data: ModalData, point: BasePoint | None = None) -> UpdateResult:
    """UpdateResult of ``model`` against ``data`` with no change (before = after). ``point``: a base
    point of ``model`` whose modes are reused (large models)."""
    from ..updating import update
    d = usable(data, model)
    if model.ndofs <= DENSE_LIMIT:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            # (method="sbebe" with no iteration: the expansion only; "auto" may pick a method that probes)
            return update(model, d, parameters=[_kpar(model)], zoom=False, max_iter=0, method="sbebe")
    return _modal_correlation(model, d, point)


def _modal_correlation(model, data, point):
    from ..result import UpdateResult, pair_with_model
    t0 = time.perf_counter()
    if point is not None and point.model is model:
        # the pairing asks the model for its modes: serve them from the base point
        model._cache[("modes", None, "sparse")] = (point.f.copy(), point.V.copy())
    rows = data.resolve(model)
    cmp = pair_with_model(model, data, rows)
    pairs = cmp.pairs
    f, V = model.modes(modes_needed(data.n_modes, model.n_finite_modes))
    E = np.zeros((model.ndofs, data.n_modes))
    for i, j in pairs:
        if j < V.shape[1]:
            E[:, i] = V[:, j]
    kpar = _kpar(model)
    ne = model.parameters[kpar].size
    history = [dict(iteration=0, residual=float("nan"), corrected=[], _x=np.zeros(ne), seconds={}, step=0.0)]
    return UpdateResult(
        model=model, initial_model=model, data=data, parameters=[kpar], changes={kpar: np.zeros(ne)},
        x=np.zeros(ne), labels=[], history=history, expanded_shapes=E, sensor_dofs=rows, converged=False,
        iterations=0, seconds=time.perf_counter() - t0, method="sbebe (no zoom)", mass=False,
        before=cmp, after=cmp, message="correlation: the model's paired modes (no expansion on large models)")


def node_residuals(model: ParametricModel, res: UpdateResult | None = None, J_el: np.ndarray | None = None,
                   r0: np.ndarray | None = None) -> np.ndarray:
    """Where the residual concentrates, per node. From the expanded shapes of a correlation (the modal
    force residual ``(K - lam M) v / lam`` of each measured mode, each mode's pattern counting
    once) when they are the paper's expansion; else from the element columns ``J_el`` of the
    screening: the share of the misfit ``r0`` one element's change of E could remove,
    ``(J_e^T r0)^2 / |J_e|^2``, each node taking the largest of its elements."""
    if res is not None and model.ndofs <= DENSE_LIMIT:
        K, M = model.K(), model.M()
        lam = res.data.eigenvalues
        node_of = np.array([n for n, _ in model.dof_labels()])
        score = np.zeros(model.nnodes)
        for i in range(lam.size):
            if lam[i] <= 0:
                continue
            R = (K - lam[i] * M) @ res.expanded_shapes[:, i] / lam[i]
            per = np.bincount(node_of, weights=R ** 2, minlength=model.nnodes)
            score += per / max(float(np.sum(R ** 2)), 1e-300)     # each mode's residual pattern counts once
        return np.sqrt(score)
    out = np.zeros(model.nnodes)
    if J_el is None or r0 is None or model.cells is None:
        return out
    JJ = np.einsum("ij,ij->j", J_el, J_el)
    g = np.where(JJ > 0, (J_el.T @ r0) ** 2 / np.where(JJ > 0, JJ, 1.0), 0.0)
    C = np.asarray(model.cells)
    np.maximum.at(out, C.ravel(), np.repeat(g, C.shape[1]))
    return np.sqrt(out)
