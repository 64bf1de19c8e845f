"""One linearization of the current model for screening every candidate effect at once.

:func:`linearization` returns an object with the interface of
``skfem_update.linalg.sensitivity.ModalLinearization`` (the lead's module): when that module exists it
is used, else the private stand-in :class:`_StandIn` below (Fox's eigenvalue derivatives and
Nelson-type shape derivatives through one bordered factorization per mode, adjoint solves on the
sensor rows).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from ..linalg.sensitivity import ModalLinearization

__all__ = ["linearization"]


def linearization(K: sp.spmatrix | sp.sparray, M: sp.spmatrix | sp.sparray, lam: ArrayLike, Phi: ArrayLike,
                  rows: ArrayLike, modes: ArrayLike) -> ModalLinearization | _StandIn:
    """``ModalLinearization(K, M, lam, Phi, rows, modes)``: all computed modes (lam, Phi), derivatives of
    ``modes`` at the sensor rows (free-DOF sparse K, M; mass-normalized Phi)."""
    try:                                      # the lead's implementation (skfem_update.linalg.sensitivity)
        from ..linalg.sensitivity import ModalLinearization
    except ImportError:                       # pragma: no cover - stand-in for a checkout without it
        return _StandIn(K, M, np.asarray(lam)[modes], np.asarray(Phi)[:, modes], rows)
    return ModalLinearization(K, M, lam, Phi, rows, modes)


class _StandIn:
    """Stand-in with the interface of ``ModalLinearization`` (eigenvalue and sensor-shape derivatives)."""

    def __init__(self, K, M, lam, Phi, rows):
        self.K = sp.csc_matrix(K)
        self.M = sp.csc_matrix(M)
        self.lam = np.asarray(lam, dtype=float)
        self.Phi = np.asarray(Phi, dtype=float)
        self.rows = np.asarray(rows, dtype=np.int64)
        self._Y = None

    def _dirs(self, dK, dM):
        dM = [None] * len(dK) if dM is None else list(dM)
        return list(dK), dM

    def eigenvalue_derivatives(self, dK, dM=None):
        dK, dM = self._dirs(dK, dM)
        r = self.lam.size
        out = np.zeros((r, len(dK)))
        for d, (A, B) in enumerate(zip(dK, dM)):
            AP = A @ self.Phi if A is not None else 0.0
            BP = B @ self.Phi if B is not None else 0.0
            out[:, d] = np.einsum("ij,ij->j", self.Phi, AP - self.lam[None, :] * BP)
        return out

    def _adjoint(self):
        """Per mode: Y_i = B_i^{-1} [E_rows; 0] with B_i the bordered matrix [[K - lam_i M, M Phi_c], [., 0]]
        (bordered with the cluster of modes of (nearly) the same eigenvalue)."""
        if self._Y is not None:
            return self._Y
        n, r = self.Phi.shape
        MP = self.M @ self.Phi
        scale = max(1.0, float(np.max(np.abs(self.lam))))
        Ys = []
        E = np.zeros((n, self.rows.size))
        E[self.rows, np.arange(self.rows.size)] = 1.0
        for i in range(r):
            cl = np.flatnonzero(np.abs(self.lam - self.lam[i]) <= 1e-8 * scale + 1e-6 * abs(self.lam[i]))
            C = sp.csc_matrix(MP[:, cl])
            A = (self.K - self.lam[i] * self.M).tocsc()
            B = sp.bmat([[A, C], [C.T, None]], format="csc")
            rhs = np.vstack([E, np.zeros((cl.size, self.rows.size))])
            Y = spla.splu(B).solve(rhs)
            Ys.append((Y[:n], Y[n:], cl))
        self._Y = Ys
        return Ys

    def shape_derivatives(self, dK, dM=None):
        dK, dM = self._dirs(dK, dM)
        n, r = self.Phi.shape
        nd = len(dK)
        dlam = self.eigenvalue_derivatives(dK, dM)
        MP = self.M @ self.Phi
        out = np.zeros((self.rows.size, r, nd))
        Ys = self._adjoint()
        for i in range(r):
            Yu, Yc, cl = Ys[i]
            phi = self.Phi[:, i]
            F = np.zeros((n, nd))
            g = np.zeros((cl.size, nd))
            for d, (A, B) in enumerate(zip(dK, dM)):
                f = -(A @ phi) if A is not None else np.zeros(n)
                if B is not None:
                    Bp = B @ phi
                    f = f + self.lam[i] * Bp
                    g[:, d] = np.where(cl == i, -0.5 * (self.Phi[:, cl].T @ Bp), 0.0)
                F[:, d] = f
            F += np.outer(MP[:, i], dlam[i])
            out[:, i, :] = Yu.T @ F + Yc.T @ g
        return out
