"""Test-analysis correlation: MAC, COMAC, frequency errors, mode pairing, mode clusters.

All shape arguments are column matrices: ``A`` of shape ``(n, r)`` holds ``r`` mode
shapes sampled at the same ``n`` DOF (in practice the measured DOF; analytical shapes
are restricted to them with ``V[data.resolve(model)]``). Shapes may have any scale and
sign, and may be complex (the Hermitian inner product is used throughout).

Conventions
-----------
* Relative frequency error of a pair: ``(f_analytical - f_measured) / f_measured``.
* A mode is *rigid* when its frequency is at most ``rigid_tol`` (Hz). Default:
  ``1e-4`` times the largest frequency involved (numerical rigid-body frequencies of a
  free-free model are of order ``1e-5`` of the highest computed one or smaller).
* Analytical modes whose frequencies agree within ``repeated_tol`` (relative) form a
  *cluster* (repeated eigenvalue, e.g. a symmetric beam with ``Iy = Iz``). The
  eigensolver's basis of a cluster is arbitrary, so a measured mode is compared with
  the whole cluster subspace (subspace MAC, the squared cosine of the angle between the
  measured vector and the subspace) instead of with single vectors. All rigid analytical
  modes form one cluster, and rigid measured modes pair only with rigid analytical modes
  (elastic only with elastic).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    import scipy.sparse as sp


__all__ = ["mac", "clusters", "modes_needed", "DEGENERATE_RTOL", "REPEATED_RTOL", "CLOSE_RTOL", "RIGID_RTOL",
           "MODE_MARGIN", "FREQUENCY_TIEBREAK", "auto_mac", "comac", "frequency_errors", "pair_modes",
           "pair_by_frequency", "tiebroken", "Pairing", "subspace_mac", "align_degenerate"]


def _columns(A, name: str, allow_zero: bool = False) -> np.ndarray:
    A = np.asarray(A)
    if A.ndim == 1:
        A = A[:, None]
    if A.ndim != 2:
        raise ValueError(f"{name} must be a 1-D vector or a 2-D array (n_dof, n_modes), got shape {A.shape}")
    if A.shape[0] == 0 or A.shape[1] == 0:
        raise ValueError(f"{name} is empty (shape {A.shape})")
    if not np.all(np.isfinite(A)):
        bad = np.argwhere(~np.isfinite(A))
        raise ValueError(f"{name} contains NaN or inf at (row, column) {bad[:5].tolist()}")
    if not np.iscomplexobj(A):
        A = A.astype(float)
    zero = np.flatnonzero(np.all(A == 0, axis=0))
    if zero.size and not allow_zero:
        raise ValueError(f"{name} has identically zero columns {zero.tolist()}; MAC is undefined for them")
    return A


def mac(A: ArrayLike, B: ArrayLike) -> np.ndarray:
    """Modal Assurance Criterion between the columns of ``A`` and ``B``.

    ``MAC[i, j] = |a_i^H b_j|^2 / ((a_i^H a_i) (b_j^H b_j))``: 1 for parallel vectors
    (any scale, sign or complex phase), 0 for orthogonal ones.

    Parameters
    ----------
    A : array_like, shape (n, ra) or (n,)
    B : array_like, shape (n, rb) or (n,)
        Real or complex shapes at the same ``n`` DOF.

    Returns
    -------
    ndarray, shape (ra, rb)

    Raises
    ------
    ValueError
        Different row counts, NaN/inf, or an identically zero column.

    Examples
    --------
    >>> import numpy as np
    >>> A = np.array([[1.0, 0.0], [0.0, 1.0]])
    >>> mac(A, -3 * A)
    array([[1., 0.],
           [0., 1.]])
    >>> float(mac([1.0, 1.0], [1.0, 0.0])[0, 0])
    0.5
    """
    A = _columns(A, "A")
    B = _columns(B, "B")
    if A.shape[0] != B.shape[0]:
        raise ValueError(f"A and B must have the same number of rows (DOF), got {A.shape[0]} and {B.shape[0]}")
    return _mac(A, B)


def _unit(A) -> np.ndarray:
    """Columns scaled to unit 2-norm (max-abs scaling first: no under/overflow); zero columns stay zero."""
    A = _maxscaled(A)
    n = np.sqrt(np.real(np.einsum("ij,ij->j", A.conj(), A)))
    return A / np.where(n > 0, n, 1.0)


def _maxscaled(A):
    s = np.max(np.abs(A), axis=0)
    return A / np.where(s > 0, s, 1.0)


def _mac(A, B) -> np.ndarray:
    """MAC without validation; a zero column has MAC 0 with everything."""
    A, B = _maxscaled(A), _maxscaled(B)
    num = np.abs(A.conj().T @ B) ** 2
    den = np.outer(np.real(np.einsum("ij,ij->j", A.conj(), A)), np.real(np.einsum("ij,ij->j", B.conj(), B)))
    return np.clip(num / np.where(den > 0, den, 1.0), 0.0, 1.0)


def auto_mac(A: ArrayLike) -> np.ndarray:
    """MAC of the columns of ``A`` with each other (``mac(A, A)``; off-diagonal terms
    show how distinguishable the modes are with these sensors).

    Examples
    --------
    >>> import numpy as np
    >>> np.round(auto_mac(np.array([[1.0, 1.0], [0.0, 1.0]])), 3)
    array([[1. , 0.5],
           [0.5, 1. ]])
    """
    return mac(A, A)


def comac(A: ArrayLike, B: ArrayLike) -> np.ndarray:
    """Coordinate MAC per DOF for paired columns (column ``k`` of ``A`` with column ``k`` of ``B``).

    Each pair is first brought to a common scale and sign (phase): both columns are
    normalized to unit length and ``b_k`` is multiplied by the phase of ``b_k^H a_k``.
    Then, for DOF (row) ``j``::

        COMAC_j = |sum_k a_jk conj(b_jk)|^2 / (sum_k |a_jk|^2 * sum_k |b_jk|^2)

    Values near 1 mean the DOF agrees in all pairs; low values point at DOF where the
    shapes disagree. Signs count (unlike the absolute-value variant): a DOF that agrees
    in some modes and has the opposite sign in others is marked. A row
    that is zero in every column of both ``A`` and ``B`` has no defined COMAC and is
    reported as NaN.

    Parameters
    ----------
    A, B : array_like, shape (n, r)
        Paired shapes (same number of columns).

    Returns
    -------
    ndarray, shape (n,)

    Examples
    --------
    >>> import numpy as np
    >>> A = np.array([[1.0, 0.5], [2.0, -1.0], [0.5, 1.0], [1.0, 1.0]])
    >>> B = A.copy(); B[2, 1] *= -1          # DOF 2 wrongly signed in the second mode
    >>> np.round(comac(A, -2 * B), 2)
    array([1.  , 1.  , 0.59, 1.  ])
    """
    A = _columns(A, "A")
    B = _columns(B, "B")
    if A.shape != B.shape:
        raise ValueError(f"comac needs paired columns: A and B must have the same shape, got {A.shape} and {B.shape}")
    A = _unit(A)
    B = _unit(B)
    ip = np.einsum("ij,ij->j", B.conj(), A)              # b_k^H a_k
    phase = np.where(np.abs(ip) > 0, ip / np.where(np.abs(ip) > 0, np.abs(ip), 1.0), 1.0)
    B = B * phase
    num = np.abs(np.sum(A * B.conj(), axis=1)) ** 2
    den = np.sum(np.abs(A) ** 2, axis=1) * np.sum(np.abs(B) ** 2, axis=1)
    out = np.full(A.shape[0], np.nan)
    ok = den > 0
    out[ok] = np.clip(num[ok] / den[ok], 0.0, 1.0)
    return out


def _default_rigid_tol(*freqs) -> float:
    m = max((float(np.max(np.abs(f))) for f in freqs if np.size(f)), default=0.0)
    return 1e-4 * m


def frequency_errors(f_analytical: ArrayLike, f_measured: ArrayLike, rigid_tol: float | None = None,
                     absolute: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Relative frequency errors ``(f_a - f_m) / f_m`` of paired modes.

    Rigid-body modes are handled without division warnings: where the measured
    frequency is rigid (``f_m <= rigid_tol``) the relative error is **0** if the
    analytical frequency is rigid too, and **NaN** otherwise (an elastic analytical
    mode paired with a rigid measured one has no meaningful relative error; use the
    absolute error, which is always defined).

    Parameters
    ----------
    f_analytical, f_measured : array_like, shape (r,)
        Paired frequencies in Hz (element ``i`` of one belongs to element ``i`` of the other).
    rigid_tol : float, optional
        Frequencies at or below this (Hz) are rigid-body modes. Default ``1e-4`` times the
        largest frequency given.
    absolute : bool
        Also return the absolute errors ``f_a - f_m`` in Hz.

    Returns
    -------
    relative : ndarray (r,)
    absolute : ndarray (r,), only if ``absolute=True``

    Examples
    --------
    >>> import numpy as np
    >>> frequency_errors([0.0, 11.0, 19.0], [0.0, 10.0, 20.0])
    array([ 0.  ,  0.1 , -0.05])
    >>> rel, ab = frequency_errors([0.5, 10.0], [0.0, 10.0], rigid_tol=1e-3, absolute=True)
    >>> rel, ab
    (array([nan,  0.]), array([0.5, 0. ]))
    """
    fa = np.asarray(f_analytical, dtype=float).ravel()
    fm = np.asarray(f_measured, dtype=float).ravel()
    if fa.shape != fm.shape:
        raise ValueError(f"f_analytical and f_measured must be paired (same length), got {fa.size} and {fm.size}")
    for nm, f in (("f_analytical", fa), ("f_measured", fm)):
        if not np.all(np.isfinite(f)):
            raise ValueError(f"{nm} contains NaN or inf")
        if np.any(f < 0):
            raise ValueError(f"{nm} must be >= 0 Hz, got {f[f < 0].tolist()}")
    tol = _default_rigid_tol(fa, fm) if rigid_tol is None else float(rigid_tol)
    ab = fa - fm
    rigid_m = fm <= tol
    rel = np.zeros_like(fa)
    el = ~rigid_m
    rel[el] = ab[el] / fm[el]
    rel[rigid_m & (fa > tol)] = np.nan
    return (rel, ab) if absolute else rel


def align_degenerate(lam: ArrayLike, V: np.ndarray, j: ArrayLike, rows: ArrayLike, shapes: ArrayLike,
                     rtol: float | None = None) -> np.ndarray:
    """``V`` with the basis of every degenerate eigenspace rotated to the measured shapes it pairs with.

    Inside a cluster of equal eigenvalues (within ``rtol``, default :data:`DEGENERATE_RTOL`) any
    orthonormal basis is an eigenbasis, and the solver picks one freely (a square plate, a
    symmetric solid). The data select one: the measured shapes of the modes paired with the
    cluster. Each is projected on the cluster's sensor subspace (least squares), the projections
    (unit length) are replaced by the nearest orthonormal set (polar factor) and completed to a
    basis of the cluster. The model is unchanged (same eigenvalues, same eigenspaces, M-orthonormal
    columns); only the shape residual against the data and the derivatives taken at this basis
    change: Fox's and Nelson's formulas for a degenerate eigenvalue hold in the basis the
    perturbation selects, which is the measured one to first order.

    Parameters
    ----------
    lam : array_like (k,)
        Eigenvalues (or frequencies) of the computed modes, ascending.
    V : ndarray (n, k)
        Their M-orthonormal shapes.
    j : array_like of int (q,)
        The computed mode paired with each measured mode (column of ``shapes``).
    rows : array_like of int (n_s,)
        Sensor rows of ``V``.
    shapes : array_like (n_s, q)
        The measured shapes, one column per entry of ``j``.
    rtol : float, optional
        Relative gap of a degenerate cluster.

    Returns
    -------
    ndarray (n, k)
        ``V`` itself when no cluster of two or more modes holds a paired one, else a copy.

    Examples
    --------
    >>> V = np.eye(3)
    >>> W = align_degenerate([1.0, 1.0, 4.0], V, [0], [0, 1, 2], np.array([[1.0], [1.0], [0.0]]))
    >>> np.round(W[:, 0] * np.sqrt(2), 6).tolist(), np.round(W[:, 2], 6).tolist()
    ([1.0, 1.0, 0.0], [0.0, 0.0, 1.0])
    """
    lam, j, rows = np.asarray(lam, dtype=float), np.asarray(j, dtype=np.int64), np.asarray(rows, dtype=np.int64)
    shapes = np.asarray(shapes, dtype=float)
    out = V
    for c in clusters(lam, DEGENERATE_RTOL if rtol is None else rtol, rigid=np.zeros(lam.size, dtype=bool)):
        at = [a for a in range(j.size) if j[a] in c]
        if c.size < 2 or not at or len(at) > c.size:
            continue
        Q = _cluster_rotation(V[rows][:, c], shapes[:, at])
        if Q is None:
            continue
        if out is V:
            out = V.copy()
        rot = V[:, c] @ Q                                    # paired columns first, then the complement
        mine = [int(j[a]) for a in at]
        rest = [int(i) for i in c if int(i) not in mine]
        out[:, mine + rest] = rot
    return out


def _cluster_rotation(A: np.ndarray, B: np.ndarray) -> np.ndarray | None:
    """Orthogonal (m, m) matrix whose first q columns are the nearest orthonormal set to the
    sensor-space projections of the measured shapes ``B`` (n_s, q) on ``A`` (n_s, m); None when the
    sensors see none of them."""
    G = np.linalg.lstsq(A, B, rcond=None)[0]                 # (m, q)
    norms = np.linalg.norm(G, axis=0)
    if np.any(norms <= 1e-12 * max(1.0, float(np.max(norms)))):
        return None
    U, _, Wt = np.linalg.svd(G / norms, full_matrices=False)
    Q1 = U @ Wt
    m, q = Q1.shape
    if q == m:
        return Q1
    # complete to an orthonormal basis of the cluster (the unpaired members)
    P = np.eye(m) - Q1 @ Q1.T
    Uc, _, _ = np.linalg.svd(P)
    return np.hstack([Q1, Uc[:, :m - q]])


def subspace_mac(V: ArrayLike, v: ArrayLike) -> np.ndarray:
    """Squared cosine of the angle between each column of ``v`` and the span of ``V``'s columns.

    ``||Q^H v||^2 / ||v||^2`` with ``Q`` an orthonormal basis of ``range(V)`` (numerical
    rank). Equals ``mac(V, v)`` when ``V`` has one column.

    Examples
    --------
    >>> import numpy as np
    >>> V = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    >>> np.round(subspace_mac(V, np.array([[1.0], [1.0], [0.0]])), 6)
    array([1.])
    """
    V = _columns(V, "V")
    v = _columns(v, "v")
    if V.shape[0] != v.shape[0]:
        raise ValueError(f"V and v must have the same number of rows, got {V.shape[0]} and {v.shape[0]}")
    return _subspace_mac(V, v)


def _subspace_mac(V, v) -> np.ndarray:
    Q = _orth(V)
    return np.clip(np.sum(np.abs(Q.conj().T @ _unit(v)) ** 2, axis=0), 0.0, 1.0)


def _orth(V, rtol: float = 1e-8) -> np.ndarray:
    """Orthonormal basis of range(V); directions weaker than rtol * the strongest are dropped."""
    m = float(np.max(np.abs(V))) if V.size else 0.0
    if m == 0:
        return np.zeros((V.shape[0], 0), dtype=V.dtype)
    U, s, _ = np.linalg.svd(V / m, full_matrices=False)
    return U[:, :int(np.sum(s > rtol * s[0]))]


#: Relative gap under which two computed eigenvalues are one repeated eigenvalue for derivatives:
#: below it the derivative of a single mode is not defined and the cluster's subspace is used
#: (:class:`skfem_update.linalg.sensitivity.ModalLinearization`).
DEGENERATE_RTOL = 1e-6
#: Relative gap under which analytical modes count as repeated for pairing and for the report's
#: MAC (a measured mode is then compared with their subspace, whose basis the solver picks freely).
REPEATED_RTOL = 1e-3
#: Relative gap under which paired modes are close enough to swap order between parameter points
#: (``methods/regions.py`` retries from the frequency pairing; the misfits' subspace clusters use
#: :data:`REPEATED_RTOL`, see docs/notes/close11.md and probe10.md).
CLOSE_RTOL = 0.02
#: Eigenvalues below this fraction of the largest one are rigid-body (zero) modes.
RIGID_RTOL = 1e-9


def clusters(values: np.ndarray, rtol: float, rigid: np.ndarray | None = None) -> list[np.ndarray]:
    """Index groups of (nearly) equal values: the one cluster rule of the package.

    Values sorted ascending are chained into one group while consecutive ones differ by at most
    ``rtol`` relative to the larger magnitude; ``rtol <= 0`` never groups (not even bit-identical
    values). Rigid entries (``rigid`` mask, or ``|v| <= RIGID_RTOL * max |v|`` when not given)
    form one group of their own, first.

    Parameters
    ----------
    values : array_like (n,)
        Eigenvalues or frequencies.
    rtol : float
        Relative gap: :data:`DEGENERATE_RTOL`, :data:`REPEATED_RTOL` or :data:`CLOSE_RTOL` by purpose.
    rigid : array_like of bool (n,), optional
        Which entries are rigid-body modes.

    Returns
    -------
    list of ndarray of int
        Each group's indices, ascending; groups in ascending order of value.

    Examples
    --------
    >>> [c.tolist() for c in clusters(np.array([0.0, 1e-12, 4.0, 4.0 + 1e-9, 9.0]), DEGENERATE_RTOL)]
    [[0, 1], [2, 3], [4]]
    >>> [c.tolist() for c in clusters(np.array([10.0, 10.1, 30.0]), CLOSE_RTOL)]
    [[0, 1], [2]]
    """
    v = np.asarray(values, dtype=float).ravel()
    if v.size == 0:
        return []
    if rigid is None:
        rigid = np.abs(v) <= RIGID_RTOL * max(float(np.max(np.abs(v))), 1e-300)
    rigid = np.asarray(rigid, dtype=bool).ravel()
    groups = []
    rig = np.flatnonzero(rigid)
    if rig.size:
        groups.append(rig.astype(int))
    el = np.flatnonzero(~rigid)
    el = el[np.argsort(v[el], kind="stable")]
    cur: list[int] = []
    for i in el:
        if cur and (rtol <= 0 or abs(v[i] - v[cur[-1]]) > rtol * max(abs(v[i]), abs(v[cur[-1]]))):
            groups.append(np.array(sorted(cur), dtype=int))
            cur = []
        cur.append(int(i))
    if cur:
        groups.append(np.array(sorted(cur), dtype=int))
    return groups


#: Pairing by MAC breaks near-ties by frequency: a pair's score is its MAC minus this much per unit of
#: ``|ln(f_a / f_m)|`` (a pair a factor e apart in frequency gives up 0.05 of MAC). Where the sensors
#: tell the modes apart the MACs differ by far more and decide alone (swapped modes are still found by
#: shape); where a few sensors see two modes alike (MACs within a few hundredths) the closer
#: frequency wins instead of an arbitrary one.
FREQUENCY_TIEBREAK = 0.05

#: Analytical modes computed beyond the measured ones: a measured mode may pair with a mode the
#: model places a few positions later (a mode the test missed, or modes in another order).
MODE_MARGIN = 6


def modes_needed(n_measured: int, ndofs: int, margin: int = MODE_MARGIN, dense_limit: int = 500) -> int:
    """How many analytical modes to compute to pair ``n_measured`` measured modes: the one rule.

    ``n_measured + margin``, capped by what the eigen-solver can return: every mode of a model
    solved densely (``ndofs <= dense_limit``), ``ndofs - 1`` for the sparse Lanczos path.
    Callers that find more zero-frequency modes than the data's rigid ones, or computed modes
    below the measured band, ask again with a larger ``margin``.

    Examples
    --------
    >>> modes_needed(5, 10_000), modes_needed(5, 8), modes_needed(3, 1)
    (11, 8, 1)
    """
    kmax = int(ndofs) if int(ndofs) <= dense_limit else int(ndofs) - 1
    return max(1, min(kmax, int(n_measured) + int(margin)))


@dataclass(frozen=True, eq=False)
class Pairing:
    """Measured-analytical mode pairs found by :func:`pair_modes`.

    Attributes
    ----------
    pairs : list of (int, int)
        ``(measured index, analytical index)``, sorted by measured index.
    mac : ndarray (n_pairs,)
        Correlation of each pair: the MAC, or the subspace MAC when the analytical mode
        belongs to a cluster of repeated (or rigid-body) modes.
    freq_error : ndarray (n_pairs,)
        Relative frequency errors ``(f_a - f_m) / f_m`` (rigid modes: see
        :func:`frequency_errors`).
    freq_error_hz : ndarray (n_pairs,)
        Absolute errors ``f_a - f_m``.
    unpaired_measured, unpaired_analytical : list of int
        Modes with no partner (no candidate reached ``mac_min``, frequency gate, or simply
        more modes on one side).
    swapped : list of (int, int)
        Pairs whose order differs from index order (another pair has measured and
        analytical indices in the opposite order), e.g. ``[(0, 1), (1, 0)]``.
    groups : list of tuple of int
        Per pair, the analytical modes spanning the subspace it was compared with (one
        index unless the analytical mode is repeated or rigid).
    coefficients : list of ndarray
        Per pair, least-squares coefficients ``c`` (unit 2-norm) such that
        ``V_a[:, groups[k]] @ c`` is the vector of that subspace closest to the measured
        shape (sign/phase aligned with it). See :meth:`analytical_shapes`.
    f_measured, f_analytical : ndarray
        All frequencies passed to :func:`pair_modes` (Hz).
    mac_matrix : ndarray (r_measured, r_analytical)
        Plain MAC of every measured with every analytical shape.
    rigid_tol : float
        The rigid-body threshold used (Hz).
    """

    pairs: list
    mac: np.ndarray
    freq_error: np.ndarray
    freq_error_hz: np.ndarray
    unpaired_measured: list
    unpaired_analytical: list
    swapped: list
    groups: list
    coefficients: list
    f_measured: np.ndarray
    f_analytical: np.ndarray
    mac_matrix: np.ndarray
    rigid_tol: float = 0.0
    mac_min: float = 0.5

    @property
    def measured(self) -> np.ndarray:
        """Measured indices of the pairs."""
        return np.array([j for j, _ in self.pairs], dtype=int)

    @property
    def analytical(self) -> np.ndarray:
        """Analytical indices of the pairs."""
        return np.array([i for _, i in self.pairs], dtype=int)

    @property
    def n_pairs(self) -> int:
        return len(self.pairs)

    def table(self) -> list:
        """Rows (dicts of plain Python values, JSON-ready) for reports.

        One row per measured mode in measured order: paired rows carry the analytical
        index and frequency, the relative error, the MAC and flags ``swapped`` and
        ``subspace`` (compared with a cluster of repeated/rigid modes); unpaired rows
        have ``status = "unpaired"`` and ``None`` in the analytical fields. Unpaired
        analytical modes follow with ``measured = None``.
        """
        rows = []
        by_m = {j: k for k, (j, _) in enumerate(self.pairs)}
        sw = set(self.swapped)
        for j in range(self.f_measured.size):
            if j in by_m:
                k = by_m[j]
                i = self.pairs[k][1]
                fe = float(self.freq_error[k])
                rows.append({"status": "paired", "measured": j, "analytical": i,
                             "f_measured_hz": float(self.f_measured[j]),
                             "f_analytical_hz": float(self.f_analytical[i]),
                             "freq_error": None if np.isnan(fe) else fe,
                             "freq_error_hz": float(self.freq_error_hz[k]),
                             "mac": float(self.mac[k]), "swapped": (j, i) in sw,
                             "subspace": len(self.groups[k]) > 1,
                             "group": [int(g) for g in self.groups[k]]})
            else:
                best = int(np.argmax(self.mac_matrix[j])) if self.mac_matrix.shape[1] else None
                rows.append({"status": "unpaired", "measured": j, "analytical": None,
                             "f_measured_hz": float(self.f_measured[j]), "f_analytical_hz": None,
                             "freq_error": None, "freq_error_hz": None,
                             "mac": None if best is None else float(self.mac_matrix[j, best]),
                             "swapped": False, "subspace": False, "group": [],
                             "best_analytical": best})
        for i in self.unpaired_analytical:
            rows.append({"status": "unpaired", "measured": None, "analytical": int(i), "f_measured_hz": None,
                         "f_analytical_hz": float(self.f_analytical[i]), "freq_error": None,
                         "freq_error_hz": None, "mac": None, "swapped": False, "subspace": False,
                         "group": []})
        return rows

    def raise_unpaired(self) -> "Pairing":
        """Raise ``ValueError`` naming every measured mode (and its frequency) left unpaired.

        Returns the pairing itself when every measured mode is paired (so it chains:
        ``pair_modes(...).raise_unpaired()``).
        """
        if self.unpaired_measured:
            desc = []
            for j in self.unpaired_measured:
                row = self.mac_matrix[j]
                best = int(np.argmax(row)) if row.size else None
                extra = "" if best is None else (f" (best MAC {row[best]:.3f} with analytical mode {best} at "
                                                 f"{self.f_analytical[best]:.4g} Hz)")
                desc.append(f"measured mode {j} at {self.f_measured[j]:.4g} Hz{extra}")
            raise ValueError(f"no analytical partner with MAC >= {self.mac_min} for: " + "; ".join(desc))
        return self

    def analytical_shapes(self, V: ArrayLike) -> np.ndarray:
        """Analytical shapes matching each pair, from any row-extension of ``V_a``.

        ``V`` has the analytical modes as columns (same column order as the ``V_a`` given
        to :func:`pair_modes`, any number of rows, e.g. all free DOF). Returns
        ``(n_rows, n_pairs)``: column ``k`` is ``V[:, groups[k]] @ coefficients[k]``. For
        an isolated mode this is that mode (sign aligned with the measured shape); for a
        repeated or rigid cluster it is the member of the subspace closest to the measured
        shape. Coefficients have unit norm, so M-orthonormal inputs give M-normalized
        columns.
        """
        V = np.asarray(V)
        if V.ndim != 2 or V.shape[1] != self.f_analytical.size:
            raise ValueError(f"V must have {self.f_analytical.size} columns (the analytical modes), got shape "
                             f"{V.shape}")
        dtype = np.result_type(V.dtype, *(c.dtype for c in self.coefficients)) if self.coefficients else V.dtype
        out = np.zeros((V.shape[0], self.n_pairs), dtype=dtype)
        for k, (g, c) in enumerate(zip(self.groups, self.coefficients)):
            out[:, k] = V[:, list(g)] @ c
        return out


def tiebroken(S: np.ndarray, fa: np.ndarray, fm: np.ndarray, rig_a: np.ndarray | None = None,
              rig_m: np.ndarray | None = None) -> np.ndarray:
    """Pairing scores (measured x analytical) less :data:`FREQUENCY_TIEBREAK` per unit of
    ``|ln(f_a / f_m)|`` between flexible modes (rigid ones: ``rig_a`` / ``rig_m``, default 0 Hz)."""
    rig_a = fa <= 0 if rig_a is None else rig_a
    rig_m = fm <= 0 if rig_m is None else rig_m
    flex = ~rig_m[:, None] & ~rig_a[None, :]
    ratio = np.where(flex, np.where(rig_a, 1.0, fa)[None, :] / np.where(rig_m, 1.0, fm)[:, None], 1.0)
    return S - FREQUENCY_TIEBREAK * np.abs(np.log(ratio))


def _assign(S: np.ndarray, ok: np.ndarray) -> list:
    """One-to-one pairs (row, col) maximizing the total admissible score (the only assignment in
    the package: pairing, mode tracking and discovery all come through here)."""
    from scipy.optimize import linear_sum_assignment

    W = np.where(ok, S, 0.0)
    # maximize sum of admissible scores; a tiny bonus keeps admissible zero-score pairs out of ties
    rows, cols = linear_sum_assignment(-(W + ok * 1e-12))
    return [(int(j), int(i)) for j, i in zip(rows, cols) if ok[j, i]]


def track_modes(V_ref: ArrayLike, V: ArrayLike, M: sp.spmatrix | sp.sparray | np.ndarray) -> np.ndarray:
    """Column of ``V`` that continues each column of ``V_ref`` (mass-weighted MAC, one-to-one).

    Used between iterations of an update, where the full shapes are known on both sides.
    Returns an int array (n_ref,); raises ``ValueError`` if a reference mode finds no partner.

    Examples
    --------
    >>> import numpy as np, scipy.sparse as sp
    >>> V = np.eye(3); track_modes(V[:, [2, 0]], V, sp.identity(3)).tolist()
    [2, 0]
    """
    V_ref, V = np.asarray(V_ref, dtype=float), np.asarray(V, dtype=float)
    C = np.abs(V_ref.T @ (M @ V)) ** 2
    n1 = np.einsum("ij,ij->j", V_ref, M @ V_ref)
    n2 = np.einsum("ij,ij->j", V, M @ V)
    S = C / np.where(np.outer(n1, n2) > 0, np.outer(n1, n2), 1.0)
    pairs = _assign(S, np.ones_like(S, dtype=bool))
    out = np.full(V_ref.shape[1], -1, dtype=np.int64)
    for j, i in pairs:
        out[j] = i
    if np.any(out < 0):
        raise ValueError(f"modes {np.flatnonzero(out < 0).tolist()} could not be tracked")
    return out


def pair_modes(f_a: ArrayLike, V_a: ArrayLike, f_m: ArrayLike, V_m: ArrayLike, mac_min: float = 0.5, *,
               rigid_tol: float | None = None, repeated_tol: float = REPEATED_RTOL, max_freq_error: float | None = None,
               require_all: bool = False) -> Pairing:
    """Pair measured with analytical modes by MAC (one-to-one, maximal total correlation).

    Parameters
    ----------
    f_a : array_like (ra,)
        Analytical frequencies (Hz).
    V_a : array_like (n_measured, ra)
        Analytical shapes **at the measured DOF** (rows in the order of ``V_m``).
    f_m : array_like (rm,)
        Measured frequencies (Hz; rigid-body modes 0).
    V_m : array_like (n_measured, rm)
        Measured shapes (any scale and sign; complex allowed).
    mac_min : float
        Candidate pairs below this correlation are not paired; the modes are reported in
        ``unpaired_measured`` / ``unpaired_analytical``.
    rigid_tol : float, optional
        Rigid-body threshold (Hz); default ``1e-4`` times the largest frequency.
    repeated_tol : float
        Relative frequency tolerance that groups analytical modes into a repeated-frequency
        cluster compared by subspace MAC. Raise it (e.g. ``0.01``) for close modes whose
        analytical basis is ill-determined.
    max_freq_error : float, optional
        Also reject candidate pairs whose relative frequency error exceeds this.
    require_all : bool
        Raise ``ValueError`` (see :meth:`Pairing.raise_unpaired`) if a measured mode is
        left unpaired.

    Returns
    -------
    Pairing

    Notes
    -----
    The score of measured mode ``j`` with analytical mode ``i`` is ``MAC(j, i)``, or the
    subspace MAC of ``j`` with ``i``'s cluster (rigid-body modes, repeated frequencies;
    see the module notes). Scores below ``mac_min`` (or failing the frequency gate, or
    mixing rigid and elastic modes) are excluded; the assignment maximizing the total
    score is found with :func:`scipy.optimize.linear_sum_assignment` (in ``_assign``). Within a cluster
    the measured modes take the cluster's analytical indices in frequency order.
    Analytical modes whose largest entry at the sensors is below ``1e-8`` times that of
    the most visible mode (e.g. torsion seen by translation sensors only) are never
    paired. Frequencies only break near-ties (:data:`FREQUENCY_TIEBREAK`: 0.05 of MAC per unit
    of ``|ln(f_a / f_m)|``) and gate through ``max_freq_error``, so swapped modes (index order
    differs) are found by shape.

    Examples
    --------
    The first two modes of the analytical model are in the opposite order:

    >>> import numpy as np
    >>> Vm = np.array([[1.0, 0.0, 0.2], [0.0, 1.0, 0.1], [0.3, 0.2, 1.0]])
    >>> Va = Vm[:, [1, 0, 2]] * [2.0, -1.0, 0.5]
    >>> p = pair_modes([4.66, 4.88, 7.1], Va, [4.063, 4.550, 6.823], Vm)
    >>> p.pairs, p.swapped
    ([(0, 1), (1, 0), (2, 2)], [(0, 1), (1, 0)])
    >>> np.round(p.freq_error, 3)
    array([0.201, 0.024, 0.041])
    """
    fa = np.asarray(f_a, dtype=float).ravel()
    fm = np.asarray(f_m, dtype=float).ravel()
    Va = _columns(V_a, "V_a", allow_zero=True)
    Vm = _columns(V_m, "V_m")
    # analytical modes (practically) invisible at the sensors are never paired
    na = np.max(np.abs(Va), axis=0)
    invisible = na <= 1e-8 * float(np.max(na))
    _check_pairing_input(fa, fm, Va, Vm, mac_min, repeated_tol)
    tol = _default_rigid_tol(fa, fm) if rigid_tol is None else float(rigid_tol)
    rig_a, rig_m = fa <= tol, fm <= tol
    M = _mac(Vm, Va)                                          # (rm, ra)
    S, group_of = _cluster_scores(M, Va, Vm, [tuple(int(i) for i in g) for g in clusters(fa, repeated_tol, rig_a)])
    ok = S >= mac_min
    ok &= rig_m[:, None] == rig_a[None, :]
    ok &= ~invisible[None, :]
    if max_freq_error is not None:
        rel = np.abs(fa[None, :] - fm[:, None]) / np.where(rig_m, 1.0, fm)[:, None]
        ok &= np.where(rig_m[:, None], True, rel <= max_freq_error)
    final = _order_in_clusters(_assign(tiebroken(S, fa, fm, rig_a, rig_m), ok), group_of, fm)
    macs, coefs, grps = [], [], []
    for j, i in final:
        g = group_of[i]
        c, *_ = np.linalg.lstsq(Va[:, list(g)], Vm[:, j], rcond=None)
        nc = np.linalg.norm(c)
        coefs.append(c / nc if nc > 0 else np.eye(len(g))[g.index(i)])
        macs.append(float(S[j, i]))
        grps.append(g)
    fa_p = fa[[i for _, i in final]] if final else np.zeros(0)
    fm_p = fm[[j for j, _ in final]] if final else np.zeros(0)
    rel, ab = frequency_errors(fa_p, fm_p, rigid_tol=tol, absolute=True) if final else (np.zeros(0), np.zeros(0))
    swapped = [(j, i) for (j, i) in final if any((j - j2) * (i - i2) < 0 for (j2, i2) in final)]
    paired_m = {j for j, _ in final}
    paired_a = {i for _, i in final}
    p = Pairing(pairs=final, mac=np.array(macs), freq_error=rel, freq_error_hz=ab,
                unpaired_measured=[j for j in range(fm.size) if j not in paired_m],
                unpaired_analytical=[i for i in range(fa.size) if i not in paired_a],
                swapped=swapped, groups=grps, coefficients=coefs, f_measured=fm, f_analytical=fa,
                mac_matrix=M, rigid_tol=tol, mac_min=float(mac_min))
    if require_all:
        p.raise_unpaired()
    return p


def pair_by_frequency(f_a: ArrayLike, f_m: ArrayLike, usable: ArrayLike | None = None) -> list[tuple[int, int]]:
    """Pair measured with analytical modes by frequency alone: the one-to-one assignment minimizing
    the total ``|ln(f_a / f_m)|`` (order-preserving; analytical modes may be skipped).

    The alternative to :func:`pair_modes` where the sensors cannot tell the analytical modes apart
    (a few sensors on a structure with close modes: their MACs at the sensors are all high, and the
    assignment of largest total MAC may pair a measured mode with one twice its frequency). Measured
    modes at 0 Hz and analytical ones not in ``usable`` (default: all with ``f_a > 0``) are left out.
    Returns ``(measured, analytical)`` index pairs sorted by the measured index.

    Examples
    --------
    >>> pair_by_frequency([1.0, 2.0, 2.9, 4.1], [2.1, 4.0])
    [(0, 1), (1, 3)]
    """
    from scipy.optimize import linear_sum_assignment

    fa = np.asarray(f_a, dtype=float).ravel()
    fm = np.asarray(f_m, dtype=float).ravel()
    ok_a = (fa > 0) if usable is None else (np.asarray(usable, dtype=bool) & (fa > 0))
    ia, jm = np.flatnonzero(ok_a), np.flatnonzero(fm > 0)
    if ia.size == 0 or jm.size == 0:
        return []
    C = np.abs(np.log(fa[ia][None, :]) - np.log(fm[jm][:, None]))
    rj, ci = linear_sum_assignment(C)
    return sorted((int(jm[a]), int(ia[b])) for a, b in zip(rj, ci, strict=True))


def _check_pairing_input(fa, fm, Va, Vm, mac_min, repeated_tol):
    """ValueError naming the first inconsistent argument of :func:`pair_modes`."""
    if Va.shape[0] != Vm.shape[0]:
        raise ValueError(f"V_a must be given at the measured DOF: V_a has {Va.shape[0]} rows, V_m has "
                         f"{Vm.shape[0]} (restrict analytical shapes with V[data.resolve(model)])")
    if Va.shape[1] != fa.size:
        raise ValueError(f"V_a has {Va.shape[1]} columns but {fa.size} analytical frequencies were given")
    if Vm.shape[1] != fm.size:
        raise ValueError(f"V_m has {Vm.shape[1]} columns but {fm.size} measured frequencies were given")
    for nm, f in (("f_a", fa), ("f_m", fm)):
        if not np.all(np.isfinite(f)) or np.any(f < 0):
            raise ValueError(f"{nm} must be finite and >= 0 Hz")
    if not 0.0 <= mac_min <= 1.0:
        raise ValueError(f"mac_min must be in [0, 1], got {mac_min}")
    if repeated_tol < 0:
        raise ValueError(f"repeated_tol must be >= 0, got {repeated_tol}")


def _cluster_scores(M, Va, Vm, groups):
    """(scores (rm, ra), {analytical mode: its cluster}): the MAC, or a cluster's subspace MAC."""
    group_of = {}
    S = M.copy()
    for g in groups:
        for i in g:
            group_of[i] = g
        if len(g) > 1:
            S[:, list(g)] = _subspace_mac(Va[:, list(g)], Vm)[:, None]
    return S, group_of


def _order_in_clusters(chosen, group_of, fm) -> list:
    """Inside a cluster the measured modes (by frequency, then index) take its analytical indices in order."""
    by_group: dict = {}
    for j, i in chosen:
        by_group.setdefault(group_of[i], []).append(j)
    final = []
    for g, js in by_group.items():
        assigned = sorted(i for j, i in chosen if group_of[i] == g)
        js = sorted(js, key=lambda j: (fm[j], j))
        final.extend(zip(js, assigned))
    final.sort()
    return final
