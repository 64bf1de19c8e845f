"""One sparsity pattern for K, M and every combination a K - w^2 M of a model.

A model's element groups scatter their element matrices into the free-DOF matrices. The pattern
(CSC, sorted, int32 indices) and, for every group, the position of each element-matrix entry in it
(a *slot map*) are computed once; assembling K, M or any linear combination is then one
``np.bincount`` per group, and all results share the same ``indptr`` / ``indices`` arrays (made
read-only so that no caller can change one matrix's structure under the others). The pattern is the
structural one: an entry every element touches is stored even where the values cancel to zero, so K
and M have the same pattern (the union of all groups' entries).
"""
from __future__ import annotations

from collections.abc import Hashable, Mapping

import numpy as np
import scipy.sparse as sp

__all__ = ["SparsityPattern", "combine"]


def _keys(n: int, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Column-major keys ``col * n + row`` (int64, raveled, broadcast); >= ``n * n`` where a row or
    column is dropped (< 0): a dropped column counts as column n, a dropped row as row n * n."""
    r = np.asarray(rows, dtype=np.int64)
    c = np.asarray(cols, dtype=np.int64)
    r = np.where(r < 0, n * n, r)
    c = np.where(c < 0, n, c) * n
    q = np.empty(np.broadcast_shapes(r.shape, c.shape), dtype=np.int64)
    np.add(c, r, out=q)
    return q.reshape(-1)


class SparsityPattern:
    """A CSC pattern on ``n`` DOF and the slot map of each piece of COO entries scattered into it.

    Build it with :meth:`build`; ``slots[key][k]`` is the position in ``data`` of entry ``k`` of
    piece ``key`` (``nnz`` for an entry that is dropped: a row or column of a fixed DOF).

    Attributes
    ----------
    n : int
    indptr, indices : ndarray of int32 (read-only)
    slots : dict key -> ndarray of int32
    """

    def __init__(self, n: int, indptr: np.ndarray, indices: np.ndarray, slots: Mapping[Hashable, np.ndarray]):
        self.n = int(n)
        self.indptr = indptr
        self.indices = indices
        for a in (self.indptr, self.indices):
            a.flags.writeable = False
        self.slots = dict(slots)

    @property
    def nnz(self) -> int:
        return int(self.indices.size)

    @property
    def nbytes(self) -> int:
        """Memory held by the pattern and its slot maps."""
        return int(self.indptr.nbytes + self.indices.nbytes + sum(s.nbytes for s in self.slots.values()))

    @classmethod
    def build(cls, n: int, pieces: Mapping[Hashable, tuple]) -> SparsityPattern:
        """The union pattern of ``pieces``: key -> (rows, cols), broadcastable integer arrays in free-DOF
        numbering (< 0: dropped). One stable sort of all entries' keys (it exploits the runs that
        element-ordered entries have)."""
        if not pieces:
            return cls(n, np.zeros(n + 1, dtype=np.int32), np.zeros(0, dtype=np.int32), {})
        keys = [_keys(n, r, c) for r, c in pieces.values()]
        sizes = [k.size for k in keys]
        q = keys[0] if len(keys) == 1 else np.concatenate(keys)
        del keys
        order = np.argsort(q, kind="stable")
        qs = q[order]
        del q
        valid_end = int(np.searchsorted(qs, n * n))          # dropped entries sort last
        new = np.empty(qs.size, dtype=bool)
        new[:1] = True
        np.not_equal(qs[1:], qs[:-1], out=new[1:])
        new[valid_end:] = False
        pos = np.cumsum(new, dtype=np.int32)
        pos -= 1
        uniq = qs[new]
        del qs, new
        nnz = uniq.size
        pos[valid_end:] = nnz
        slot_all = np.empty(pos.size, dtype=np.int32)
        slot_all[order] = pos
        del order, pos
        indices = (uniq % n).astype(np.int32)
        counts = np.bincount(uniq // n, minlength=n) if nnz else np.zeros(n, dtype=np.int64)
        indptr = np.zeros(n + 1, dtype=np.int32)
        np.cumsum(counts, out=indptr[1:])
        slots, off = {}, 0
        for key, s in zip(pieces, sizes, strict=False):
            slots[key] = slot_all[off:off + s]
            off += s
        return cls(n, indptr, indices, slots)

    def _column_keys(self) -> np.ndarray:
        cols = np.repeat(np.arange(self.n, dtype=np.int64), np.diff(self.indptr))
        return cols * self.n + self.indices

    def extended(self, pieces: Mapping[Hashable, tuple]) -> SparsityPattern:
        """This pattern with more pieces (the union). When the new entries all lie in the pattern
        (a spring or mass on existing DOF couplings) the index arrays and old slot maps are shared."""
        old = self._column_keys()
        newq = {k: _keys(self.n, r, c) for k, (r, c) in pieces.items()}
        allq = np.concatenate([q[q < self.n * self.n] for q in newq.values()] + [np.zeros(0, np.int64)])
        extra = np.setdiff1d(allq, old)
        if extra.size == 0:
            slots = dict(self.slots)
            for k, q in newq.items():
                slots[k] = self._locate(old, q, self.nnz)
            return SparsityPattern(self.n, self.indptr, self.indices, slots)
        union = np.union1d(old, extra)
        remap = np.append(np.searchsorted(union, old), union.size).astype(np.int32)
        slots = {k: remap[s] for k, s in self.slots.items()}
        for k, q in newq.items():
            slots[k] = self._locate(union, q, union.size)
        indices = (union % self.n).astype(np.int32)
        indptr = np.zeros(self.n + 1, dtype=np.int32)
        np.cumsum(np.bincount(union // self.n, minlength=self.n), out=indptr[1:])
        return SparsityPattern(self.n, indptr, indices, slots)

    def _locate(self, sorted_keys, q, dump):
        pos = np.searchsorted(sorted_keys, q)
        out = np.full(q.size, dump, dtype=np.int32)
        ok = q < self.n * self.n
        out[ok] = pos[ok]
        return out

    def assemble(self, values: Mapping[Hashable, np.ndarray]) -> sp.csc_matrix:
        """The CSC matrix sum_k scatter(values[k]) over the given pieces (1-D data in each piece's order)."""
        nnz = self.nnz
        data = None
        for key, v in values.items():
            part = np.bincount(self.slots[key], weights=np.ravel(v), minlength=nnz + 1)
            data = part if data is None else data + part
        data = np.zeros(nnz) if data is None else data[:nnz]
        return self.matrix(data)

    def matrix(self, data: np.ndarray) -> sp.csc_matrix:
        """A CSC matrix with this pattern and ``data`` (length nnz), sharing the index arrays."""
        X = sp.csc_matrix((data, self.indices, self.indptr), shape=(self.n, self.n), copy=False)
        X.has_sorted_indices = True
        X.has_canonical_format = True
        return X

    def shares(self, X) -> bool:
        """Whether sparse matrix ``X`` was assembled on this pattern (its index arrays are views of it)."""
        return (sp.issparse(X) and X.format == "csc" and X.shape == (self.n, self.n)
                and X.indices.size == self.nnz and np.may_share_memory(X.indices, self.indices)
                and np.may_share_memory(X.indptr, self.indptr))

    def combine(self, A: sp.csc_matrix, B: sp.csc_matrix, a: float, b: float) -> sp.csc_matrix:
        """``a A + b B`` for two matrices of this pattern, on the same index arrays."""
        if not (self.shares(A) and self.shares(B)):
            raise ValueError("combine needs matrices assembled on this pattern")
        return self.matrix(a * A.data + b * B.data)


def combine(A, B, a: float, b: float) -> sp.spmatrix:
    """``a A + b B``; on the shared index arrays when A and B are CSC matrices of one pattern (K and M
    of a model), so that every shifted matrix ``K - s M`` has the same structure (a factorization's
    analysis can be reused, no pattern is recomputed); else SciPy's sum."""
    if (sp.issparse(A) and sp.issparse(B) and A.format == B.format == "csc" and A.shape == B.shape
            and A.indices.size == B.indices.size and np.may_share_memory(A.indices, B.indices)
            and np.may_share_memory(A.indptr, B.indptr)):
        X = sp.csc_matrix((a * A.data + b * B.data, A.indices, A.indptr), shape=A.shape, copy=False)
        X.has_sorted_indices = A.has_sorted_indices
        X.has_canonical_format = A.has_canonical_format
        return X
    return a * A + b * B
