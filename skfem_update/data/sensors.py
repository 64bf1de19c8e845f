"""Sensor placement by effective independence (Kammer 1991).

How sensors are chosen decides what updating can find, so examples choose them by a rule
stated in advance: a seeded random draw (as in the paper) or effective independence on the
analytical model's target modes, never by looking at the result.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import numpy as np

if TYPE_CHECKING:
    from ..model.parametric import ParametricModel

__all__ = ["place_sensors", "effective_independence", "eliminate"]


def effective_independence(Phi: np.ndarray) -> np.ndarray:
    """E_D = diag(Phi (Phi^T Phi)^+ Phi^T): each row's contribution to the rank of Phi."""
    G = np.linalg.pinv(Phi.T @ Phi)
    return np.einsum("ij,jk,ik->i", Phi, G, Phi)


def place_sensors(model: ParametricModel, n: int, modes: Sequence[int],
                  candidates: Sequence[tuple[int, str]] | None = None,
                  distinct_nodes: bool = False) -> list[tuple[int, str]]:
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
    nodes = np.array([c[0] for c in candidates]) if distinct_nodes else None
    keep = eliminate(V[rows][:, modes], n, nodes)
    return [candidates[k] for k in keep]


def eliminate(Phi: np.ndarray, n: int, nodes: np.ndarray | None = None) -> np.ndarray:
    """Rows kept by Kammer's backward elimination: drop the row of least effective independence, one
    at a time, until ``n`` rows remain (with ``nodes``: first, while a node holds several rows, the
    least independent of the rows at shared nodes; then also until every node holds one).

    Each removal is exact (the row of smallest current E_D) at a cost independent of the number of
    rows. Removing a row only increases the others' E_D (the inverse Fisher matrix ``G`` grows by the
    rank-one term ``G phi phi^T G / (1 - E_D)``), so E_D values computed earlier are lower bounds.
    The rows with the ``q ~ sqrt(N)`` smallest bounds are re-evaluated exactly at every step; the
    smallest of them is the global minimum when it is at most the smallest bound outside them. Else
    (and when they run out) every E_D and ``G`` are recomputed; with ``2 m`` rows or fewer left, E_D is
    recomputed at every step (near rank deficiency all E_D approach 1 and rounding decides). Cost
    about ``N^1.5 m^2`` for N rows and m modes instead of ``N^2 m^2`` for recomputing E_D at every
    step.

    Parameters
    ----------
    Phi : ndarray (N, m)
        Target mode shapes at the candidate rows.
    n : int
        Rows to keep.
    nodes : ndarray (N,), optional
        Node of each row: at most one row per node is kept.

    Returns
    -------
    ndarray of int
        Kept rows, ascending.
    """
    return _Elimination(np.asarray(Phi, dtype=float), nodes).run(int(n))


class _Elimination:
    """State of the backward elimination (see :func:`eliminate`)."""

    def __init__(self, Phi, nodes):
        self.Phi = Phi
        self.N = Phi.shape[0]
        self.alive = np.ones(self.N, dtype=bool)
        self.nodes = nodes
        if nodes is not None:
            _, self.node_of, self.count = np.unique(nodes, return_inverse=True, return_counts=True)
        self.q = max(16, int(np.ceil(np.sqrt(self.N))))
        self.E = np.zeros(self.N)
        self.cand = np.zeros(0, dtype=int)
        self.P = np.zeros((0, Phi.shape[1]))
        self.bound = np.inf
        self.shared = None
        self.G = None        # (Phi^T Phi)^+ over the rows in play, once the candidate route has run

    def run(self, n):
        self.left = self.N
        n_shared = 0 if self.nodes is None else int(np.sum(self.count > 1))
        while self.left > n or n_shared:
            i = self.pop(n_shared > 0)
            self.remove(i)
            if self.nodes is not None and self.count[self.node_of[i]] == 1:
                n_shared -= 1
        return np.flatnonzero(self.alive)

    def eligible(self, idx, shared):
        ok = self.alive[idx]
        if shared:
            ok &= self.count[self.node_of[idx]] > 1
        return idx[ok]

    def refresh(self, shared):
        """Exact E_D and G over the rows still in play; the ``q`` smallest become the candidates."""
        live = np.flatnonzero(self.alive)
        P = self.Phi[live]
        self.G = np.linalg.pinv(P.T @ P)
        self.E[live] = np.einsum("ij,ij->i", P @ self.G, P)
        idx = self.eligible(live, shared)
        if idx.size <= self.q:
            self.cand, self.bound = idx, np.inf
        else:
            part = np.argpartition(self.E[idx], self.q)
            self.cand, self.bound = np.sort(idx[part[:self.q]]), float(self.E[idx[part[self.q]]])
        self.P = self.Phi[self.cand]

    def pop(self, shared):
        """The eligible row of smallest current E_D (lowest index among equal values)."""
        if self.left <= 2 * self.Phi.shape[1]:     # a few rows: E_D from scratch, as defined
            live = np.flatnonzero(self.alive)
            ed = effective_independence(self.Phi[live])
            ok = self.eligible(live, shared) if shared else live
            return int(ok[np.argmin(ed[np.searchsorted(live, ok)])])
        fresh = False
        if shared != self.shared:                # the rows in play changed: candidates from scratch
            self.shared, self.cand, self.P = shared, self.cand[:0], self.P[:0]
        while True:
            if shared:
                ok = self.count[self.node_of[self.cand]] > 1
                self.cand, self.P = self.cand[ok], self.P[ok]
            if self.cand.size:
                e = np.einsum("ij,ij->i", self.P @ self.G, self.P)
                j = int(np.argmin(e))
                if e[j] <= self.bound or fresh:
                    return int(self.cand[j])
            if fresh and not self.cand.size:
                raise RuntimeError("effective independence: no eligible row left")
            self.refresh(shared)
            fresh = True

    def remove(self, i):
        self.alive[i] = False
        self.left -= 1
        keep = self.cand != i
        self.cand, self.P = self.cand[keep], self.P[keep]
        if self.nodes is not None:
            self.count[self.node_of[i]] -= 1
        if self.G is None:                       # E_D from scratch so far (a few rows): nothing to update
            return
        phi = self.Phi[i]
        g = self.G @ phi
        d = 1.0 - float(phi @ g)
        if d > 1e-8:
            self.G = self.G + np.outer(g, g) / d
        else:                                    # a row the rank needed: G from scratch
            self.cand, self.P = self.cand[:0], self.P[:0]
