"""Sensor placement by effective independence (Kammer 1991).

How sensors are chosen decides what updating can find, so examples choose them by a rule
stated in advance: a seeded random draw (as in the paper) or effective independence on the
analytical model's target modes, never by looking at the result.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["place_sensors", "effective_independence"]


def effective_independence(Phi: np.ndarray) -> np.ndarray:
    """E_D = diag(Phi (Phi^T Phi)^+ Phi^T): each row's contribution to the rank of Phi."""
    G = np.linalg.pinv(Phi.T @ Phi)
    return np.einsum("ij,jk,ik->i", Phi, G, Phi)


def place_sensors(model, n: int, modes: Sequence[int], candidates: Sequence | None = None,
                  distinct_nodes: bool = False) -> list:
    """Choose ``n`` sensor DOF by iterative effective-independence elimination.

    Parameters
    ----------
    model : ParametricModel
        The analytical model (its mode shapes are the targets).
    n : int
        Number of sensors.
    modes : sequence of int
        Target modes (0-based positions in the ascending spectrum).
    candidates : sequence of (node, dof_name), optional
        Allowed DOF (default: every free translational DOF).
    distinct_nodes : bool
        At most one sensor per node.

    Returns
    -------
    list of (node, dof_name), in the order of the candidates.

    Examples
    --------
    >>> import numpy as np, skfem_update as su
    >>> x = np.linspace(0, 1, 11)
    >>> m = su.frame2d(np.c_[x, 0 * x], np.c_[np.arange(10), np.arange(1, 11)], E=1., A=1., I=1e-3,
    ...                rho=1., fixed=[0])
    >>> s = place_sensors(m, 3, modes=[0, 1, 2], candidates=[(i, "uy") for i in range(1, 11)])
    >>> len(s), (10, "uy") in s
    (3, True)
    """
    modes = [int(k) for k in modes]
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    if not modes:
        raise ValueError("place_sensors needs at least one target mode")
    if candidates is None:
        trans = [d for d in model.dof_names if d.startswith("u")]
        candidates = [lab for lab in model.dof_labels() if lab[1] in trans]
    candidates = [(int(a), str(b)) for a, b in candidates]
    if n > len(candidates):
        raise ValueError(f"asked for {n} sensors but only {len(candidates)} candidate DOF")
    rows = np.array([model.dof(*c) for c in candidates])
    _, V = model.modes(max(modes) + 1)
    Phi = V[rows][:, modes]
    keep = list(range(len(candidates)))
    while len(keep) > n or (distinct_nodes and len({candidates[k][0] for k in keep}) < len(keep)):
        ed = effective_independence(Phi[keep])
        if distinct_nodes:
            nodes = [candidates[k][0] for k in keep]
            dup = {q for q in nodes if nodes.count(q) > 1}
            if dup:
                # among DOF at shared nodes, drop the least informative first
                idx = [i for i, k in enumerate(keep) if candidates[k][0] in dup]
                keep.pop(min(idx, key=lambda i: ed[i]))
                continue
        keep.pop(int(np.argmin(ed)))
    return [candidates[k] for k in keep]
