"""Step 1 of SB-EBE: expansion of measured mode shapes (paper Eq. 15-16).

For each measured mode i the unmeasured components minimize the modal dynamic residual,

    min over v_N  || Z_i [v_M; v_N] ||_2,    Z_i = K - w_i^2 M,

a sparse linear least-squares problem. We solve it through the augmented system

    [ a I    Z_N ] [ r   ]   [ -Z_M v_M ]
    [ Z_N^T  0   ] [ v_N ] = [    0     ]

(one sparse LU per mode), never forming Z_N^T Z_N. Why not the paper's Woodbury route
(Eq. 37-42, a Cholesky of Z_NN): Z_i is indefinite above the first frequency, so Cholesky
does not exist in general; and Z_NN is singular whenever w_i^2 meets an eigenvalue of the
model with the sensors clamped (with many modes and few sensors that happens), so any
route that inverts Z_NN or Z_i breaks down near exactly the situation updating converges
to (Z_i itself is singular once the model reproduces the measured frequency). The
augmented matrix is nonsingular whenever Z_N has full column rank, i.e. whenever the
expansion is determined, including rigid-body modes (w = 0) when the sensors fix the
rigid motion. The price is fill: at 1e5 DOF (plane stress, benchmarks/bench_expansion.py)
the augmented LU has 79x the nonzeros of K against 20x for Z_NN alone, and takes about 2x
the Woodbury route's time (pypardiso on the augmented system: 41x fill, faster than both).
At a clamped-sensor eigenvalue the same benchmark shows Woodbury off by 5e12 (cond(Z_NN)
~6e16) while the augmented system agrees with pypardiso to 1e-10: robustness wins here.

The same factorization gives the projector P_i onto the orthogonal complement of
range(Z_N): P_i y = a r(y). It has rank n_M, and its basis Q_i (n x n_M) reduces the
correction step to n_M equations per mode (variable projection: :func:`skfem_update.objective.modal_force_system`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

from .factor import SingularMatrix, resolve_solver, solve_once

if TYPE_CHECKING:
    from dask.distributed import Client

__all__ = ["ModeExpansion", "expand_mode", "expand_modes", "augmented_matrix", "ExpansionError"]


class ExpansionError(ValueError):
    """The measured DOF do not determine the expansion of a mode."""


@dataclass
class ModeExpansion:
    """Expansion of one measured mode: the full shape, the residual and the projector basis."""

    v: np.ndarray            # expanded shape on the free DOF (measured part = the measured values)
    residual: np.ndarray     # Z v (free DOF)
    Q: np.ndarray | None     # orthonormal basis of null(Z_N^T), (n, n_M)


def augmented_matrix(Z: sp.spmatrix, measured: np.ndarray,
                     regularization: float = 0.0) -> tuple[sp.spmatrix | sp.sparray, float, np.ndarray]:
    """(Aug, a, unmeasured): the augmented matrix ``[[a I, Z_N], [Z_N^T, -reg a I]]`` of the
    expansion of a mode with impedance ``Z`` and sensors ``measured`` (free-DOF indices), its
    scale ``a = max |Z|`` and the unmeasured free-DOF indices (the order of ``v_N``)."""
    Z = sp.csc_matrix(Z)
    n = Z.shape[0]
    mask = np.ones(n, dtype=bool)
    mask[np.asarray(measured, dtype=np.int64)] = False
    unmeasured = np.flatnonzero(mask)
    ZN = Z[:, unmeasured]
    nN = unmeasured.size
    a = float(abs(Z).max()) or 1.0
    Ia = sp.identity(n, format="csc") * a
    lower = sp.csc_matrix((nN, nN)) if regularization == 0 else -regularization * a * sp.identity(nN, format="csc")
    return sp.bmat([[Ia, ZN], [ZN.T, lower]], format="csc"), a, unmeasured


def expand_mode(Z: sp.spmatrix, measured: np.ndarray, v_measured: np.ndarray, want_Q: bool = True,
                regularization: float = 0.0, solver: str = "auto") -> ModeExpansion:
    """Expand one measured shape by minimizing ||Z v|| over the unmeasured DOF.

    Parameters
    ----------
    Z : sparse (n, n)
        Impedance K - w^2 M on the free DOF.
    measured : int array (n_M,)
        Free-DOF indices of the sensors.
    v_measured : (n_M,)
        Measured values (kept exactly).
    want_Q : bool
        Also return an orthonormal basis of the residual space null(Z_N^T).
    regularization : float
        Relative Tikhonov term on v_N (the (2,2) block becomes -regularization * a * I). 0 by
        default; a singular system is retried once with 1e-12.
    solver : "auto" | "splu" | "pardiso"
        Sparse factorization of the augmented matrix. "pardiso" (Intel MKL PARDISO through
        pypardiso, symmetric indefinite) is ~5-10x faster than "splu" at 1e5 DOF with about half
        the fill; "auto" uses it when pypardiso is importable and n >= AUTO_PARDISO_MIN_DOFS (2000),
        else scipy's splu. Both agree to ~1e-10.

    Examples
    --------
    >>> import numpy as np, scipy.sparse as sp
    >>> K = sp.csc_matrix(np.array([[2., -1, 0], [-1, 2, -1], [0, -1, 1]]))
    >>> lam, V = np.linalg.eigh(K.toarray())
    >>> e = expand_mode(K - lam[0] * sp.identity(3), np.array([0]), V[[0], 0])
    >>> bool(np.allclose(e.v, V[:, 0]))
    True
    """
    Z = sp.csc_matrix(Z)
    n = Z.shape[0]
    route = resolve_solver(solver, n)
    measured = np.asarray(measured, dtype=np.int64)
    Aug, a, unmeasured = augmented_matrix(Z, measured, regularization)
    ZM = Z[:, measured]
    nN = unmeasured.size
    rhs = np.zeros((n + nN, 1 + (measured.size if want_Q else 0)))
    rhs[:n, 0] = -(ZM @ v_measured)
    if want_Q:
        rhs[measured, 1 + np.arange(measured.size)] = 1.0
    try:
        sol = solve_once(Aug, rhs, route)
    except SingularMatrix as e:
        if regularization == 0:
            return expand_mode(Z, measured, v_measured, want_Q, regularization=1e-12, solver=route)
        raise ExpansionError("the measured DOF do not determine the expansion (Z restricted to the "
                             "unmeasured DOF is rank deficient); add sensors that fix the rigid-body motion") from e
    if not np.all(np.isfinite(sol)):
        raise ExpansionError("expansion produced non-finite values (singular augmented system)")
    v = np.zeros(n)
    v[measured] = v_measured
    v[unmeasured] = sol[n:, 0]
    R = Z @ v
    Q = None
    if want_Q:
        PE = a * sol[:n, 1:]
        Q, s, _ = np.linalg.svd(PE, full_matrices=False)
        keep = s > 1e-10 * (s[0] if s.size else 1.0)
        Q = Q[:, keep]
    return ModeExpansion(v=v, residual=R, Q=Q)


def _expand_task(item, K, M, measured, want_Q=True, solver="auto"):
    """One mode's expansion as a :func:`~skfem_update.parallel.map_tasks` task: ``item = (w2_i,
    v_measured_i)``; ``Z_i = K - w2_i M`` is formed where the task runs (K and M arrive once)."""
    w2_i, v_meas = item
    return expand_mode(K - w2_i * M, measured, v_meas, want_Q=want_Q, solver=solver)


def expand_modes(K: sp.spmatrix, M: sp.spmatrix, w2: np.ndarray, measured: np.ndarray, V_measured: np.ndarray,
                 want_Q: bool = True, solver: str = "auto", scheduler: str | Client | None = None) -> list:
    """The expansions of every measured mode (Eq. 15), one independent task per mode.

    Parameters
    ----------
    K, M : sparse (n, n)
        Stiffness and mass on the free DOF.
    w2 : (r,)
        Measured eigenvalues (rad^2/s^2).
    measured : int array (n_M,)
        Free-DOF indices of the sensors.
    V_measured : (n_M, r)
        Measured values of each mode (kept exactly).
    want_Q, solver
        As in :func:`expand_mode`.
    scheduler : None, str or dask.distributed.Client
        Where the per-mode tasks run (:func:`skfem_update.parallel.map_tasks`). None: this loop in
        process. On a scheduler K, M and the sensor indices go to each worker once per call; a task
        carries its eigenvalue and measured values ((n_M,) floats) and returns its
        :class:`ModeExpansion` (v and residual: 2 n floats; Q: n x n_M floats).

    Returns
    -------
    list of ModeExpansion
        In mode order.
    """
    V_measured = np.asarray(V_measured, dtype=float)
    items = [(float(w2[i]), V_measured[:, i]) for i in range(len(w2))]
    if scheduler is None:
        return [_expand_task(it, K, M, measured, want_Q, solver) for it in items]
    from ..parallel import map_tasks

    shared = dict(K=sp.csc_matrix(K), M=sp.csc_matrix(M), measured=np.asarray(measured, dtype=np.int64),
                  want_Q=bool(want_Q), solver=solver)
    return map_tasks(_expand_task, items, scheduler=scheduler, shared=shared)
