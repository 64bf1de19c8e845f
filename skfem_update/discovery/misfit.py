"""Noise-weighted misfit of a model against measured modes, as a residual vector.

``chi2 = sum_i (df_i / (f_i s_f))^2 + sum_i sum_j ((s_ji - c_i v_ji) / s_ji^std)^2`` over the
flexible measured modes (frequency term plus the weighted least-squares shape residual after the
best scale ``c_i``). The residual vector is laid out mode by mode: ``[frequency_i, shape_i (n_s)]``.

Close modes: analytical modes paired with measured ones whose frequencies lie within
``cluster_tol`` (relative) of each other form a cluster. A small change of the model rotates the
shapes of a cluster into each other (the shape derivatives grow as 1 / frequency gap), so the
MAC pairing and a one-shape residual jump and the linearization fails. Within a cluster the
modes are therefore paired by frequency order, and each measured shape is compared with the
cluster's *subspace* (least-squares fit by all its shapes, ``s_i - V_C c_i``), which changes
smoothly with the model.
"""
from __future__ import annotations

import dataclasses

from ..data import ModalData
from ..model import ParametricModel
from ..objective import UNPAIRED, WhitenedModalMisfit, modes_of

__all__ = ["Misfit", "labelled", "modes_of", "UNPAIRED"]

#: the misfit itself lives with the package's other objectives (:mod:`skfem_update.objective`)
Misfit = WhitenedModalMisfit


def labelled(data: ModalData, model: ParametricModel) -> ModalData:
    """``data`` with integer sensor DOF (free-DOF indices of ``model``) replaced by ``(node, dof)`` labels.

    Integer DOF name a free DOF of one particular model: once a support is released the free DOF
    are renumbered and the integers point at other sensors. Labels are resolved once, here,
    against the model they were given for."""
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
