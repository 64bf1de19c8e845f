"""The flat vector of relative parameter changes that every update method works on.

Parameters are corrected in relative terms, ``p = p0 (1 + x)``, so that no method is dominated by
units; bounds are on ``x`` (default ``-1 <= x``: an area may reach 0, a missing member; and for
element properties ``x <= DEFAULT_UPPER``, see there). The sensitivity columns of the paper's Eq. 26
come from :meth:`ParameterSpace.columns`.
"""
from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike

from .model.parametric import MatrixGroup, ParametricModel

__all__ = ["ParameterSpace", "DEFAULT_UPPER"]

#: default upper bound on the relative change of an element property (E, rho, A, I, thickness):
#: ``p <= 10 p0``. A modulus or density off by more than an order of magnitude is a modelling error
#: (a wrong unit, a missing part, a mis-assigned material), not a property the data correct, and
#: without a bound an element the data barely see can run to any value (an element subset that
#: misses the damage ended at E x 2e6). Factors of foreign matrix parts (substructures, springs
#: given as matrices) have no default upper bound. ``bounds=`` overrides it (None: open); the
#: result says when a parameter ends on it (:meth:`ParameterSpace.at_default_upper`).
DEFAULT_UPPER = 9.0


class ParameterSpace:
    """The flat vector of relative parameter changes x over (name, element) pairs."""

    def __init__(self, model: ParametricModel, names: Sequence[str], elements: Mapping | None = None):
        if not names:
            raise ValueError("update needs a non-empty set of parameters")
        self.model = model
        self.names = list(dict.fromkeys(names))
        self.blocks = []
        off = 0
        p0 = []
        if elements is not None:
            unknown = sorted(set(elements) - set(self.names))
            if unknown:
                raise ValueError(f"elements given for {unknown}, which are not among the updated parameters "
                                 f"{self.names}")
        for nm in self.names:
            gi = model.group_of(nm)
            vals = model.groups[gi].params[nm]
            els = np.arange(vals.size) if elements is None or nm not in elements else \
                self._elements(nm, elements[nm], vals.size)
            self.blocks.append((nm, gi, off, els))
            p0.append(vals[els])
            off += els.size
        self.p0 = np.concatenate(p0)
        self.size = off
        self.name_of = np.concatenate([[nm] * els.size for nm, _, _, els in self.blocks])
        self.element_of = np.concatenate([els for _, _, _, els in self.blocks])
        self.group_of = np.concatenate([[gi] * els.size for _, gi, _, els in self.blocks])
        if self.size == 0:
            raise ValueError("update needs a non-empty set of parameters (every element list is empty)")
        if np.any(self.p0 == 0):
            bad = [self.label(k) for k in np.flatnonzero(self.p0 == 0)[:5]]
            raise ValueError(f"parameters with initial value 0 cannot be corrected in relative terms: {bad} "
                             "(give them a nonzero start or leave them out with elements=...)")

    @staticmethod
    def _elements(name, given, n) -> np.ndarray:
        els = np.asarray(given)
        if els.ndim != 1 or (els.size and not np.issubdtype(els.dtype, np.integer)):
            raise ValueError(f"elements[{name!r}] must be a 1-D list of element indices (0-based ints), got {given!r}")
        els = els.astype(np.int64)
        bad = els[(els < 0) | (els >= n)]
        if bad.size:
            raise ValueError(f"elements[{name!r}] has indices {bad[:5].tolist()} outside 0..{n - 1} "
                             "(element k of the reports is index k-1)")
        if np.unique(els).size != els.size:
            raise ValueError(f"elements[{name!r}] lists an element twice")
        return els

    def label(self, k: int) -> str:
        g = self.model.groups[int(self.group_of[k])]
        if isinstance(g, MatrixGroup):
            return str(self.name_of[k])
        return f"{self.name_of[k]}{int(self.element_of[k]) + 1}"

    def values(self, x: np.ndarray) -> dict[str, np.ndarray]:
        out = {}
        for nm, gi, off, els in self.blocks:
            v = self.model.groups[gi].params[nm].copy()
            v[els] = self.p0[off:off + els.size] * (1.0 + x[off:off + els.size])
            out[nm] = v
        return out

    def model_at(self, x: np.ndarray, mass: bool) -> ParametricModel:
        """The model at ``x``; the analytical model itself (its assembled matrices and computed modes
        with it) where ``x`` changes nothing, so the start point is not solved twice."""
        if not np.any(x) and self._unchanged(mass):
            return self.model
        return self.model.with_parameters(stiffness_only=not mass, **self.values(x))

    def _unchanged(self, mass: bool) -> bool:
        """Whether :meth:`model_at` at ``x = 0`` gives the analytical model's values for K and, with
        ``mass``, for M (after a stiffness-only update the values used for M may differ)."""
        if not mass:
            return True
        for nm, gi, _, _ in self.blocks:
            g = self.model.groups[gi]
            mp = getattr(g, "mass_params", {})
            if nm in mp and not np.array_equal(mp[nm], g.params[nm]):
                return False
        return True

    def bounds(self, bounds: Sequence[ArrayLike | None] | Mapping[str, Sequence[float | None]] | None
               ) -> tuple[np.ndarray, np.ndarray]:
        lo = np.full(self.size, -1.0)
        hi = np.where(self.default_upper(bounds), DEFAULT_UPPER, np.inf)
        if bounds is None:
            return lo, hi
        if isinstance(bounds, Mapping):
            for nm, b in bounds.items():
                if not isinstance(b, (tuple, list)) or len(b) != 2:
                    raise ValueError(f"bounds[{nm!r}] must be a (lower, upper) pair, got {b!r}")
            for nm, (l, h) in bounds.items():
                if nm not in self.names:
                    raise ValueError(f"bounds given for {nm!r}, which is not among the updated parameters {self.names}")
                sel = self.name_of == nm
                lo[sel] = -np.inf if l is None else l
                hi[sel] = np.inf if h is None else h
        else:
            if not isinstance(bounds, (tuple, list)) or len(bounds) != 2:
                raise ValueError(f"bounds must be (lower, upper) or {{name: (lower, upper)}}, got {bounds!r}")
            l, h = bounds
            lo[:] = -np.inf if l is None else np.broadcast_to(l, lo.shape)
            hi[:] = np.inf if h is None else np.broadcast_to(h, hi.shape)
        if np.any(np.isnan(lo)) or np.any(np.isnan(hi)):
            raise ValueError("bounds contain NaN (use None or inf for an open side)")
        if np.any(lo > 0) or np.any(hi < 0):
            raise ValueError("bounds must contain 0 (the initial model)")
        return lo, hi

    def default_upper(self, bounds: object = None) -> np.ndarray:
        """Mask of the parameters whose upper bound is :data:`DEFAULT_UPPER`: element properties
        (not factors of matrix parts) for which ``bounds`` gives no upper bound (None, or a mapping
        without their name; an explicit None in a given pair opens the side)."""
        elem = np.array([not isinstance(self.model.groups[int(g)], MatrixGroup) for g in self.group_of])
        if bounds is None:
            return elem
        if isinstance(bounds, Mapping):
            return elem & ~np.isin(self.name_of, list(bounds))
        return np.zeros(self.size, dtype=bool)

    def at_default_upper(self, x: np.ndarray, bounds: object = None, rtol: float = 1e-6) -> list[str]:
        """Labels of the parameters that end on the default upper bound (``x`` the relative changes)."""
        on = self.default_upper(bounds) & (np.asarray(x, dtype=float) >= DEFAULT_UPPER * (1.0 - rtol))
        return [self.label(int(k)) for k in np.flatnonzero(on)]

    def columns(self, model: ParametricModel, V: np.ndarray, w2: np.ndarray, mass: bool,
                subset: np.ndarray | None = None) -> list:
        """Sensitivity columns per mode: list over modes of sparse (ndofs, len(subset)) matrices
        with column k = p0_k (dK/dp_k - w_i^2 dM/dp_k) v_i (Eq. 26), on the free DOF."""
        subset = np.arange(self.size) if subset is None else np.asarray(subset, dtype=np.int64)
        Vf = model.to_full(V)
        r = V.shape[1]
        f2f = model.full2free
        pieces = [[[], [], []] for _ in range(r)]      # rows, cols, vals
        for nm, gi, off, els in self.blocks:
            ks = subset[(subset >= off) & (subset < off + els.size)]
            if ks.size == 0:
                continue
            g = model.groups[gi]
            loc_e = els[ks - off]
            pos = np.searchsorted(subset, ks)
            scale = self.p0[ks]
            for which in ("K", "M"):
                if which == "M" and not mass:
                    continue
                if which not in g.enters(nm):
                    continue
                if isinstance(g, MatrixGroup):
                    rows, vals = g.products_sparse(which, nm, Vf)      # (nrows, r)
                    rows_b = np.broadcast_to(rows[None, :], (1, rows.size))
                    vals_b = vals[None, :, :]
                else:
                    full = g.products(which, nm, Vf)                 # (ne, nloc, r)
                    vals_b = full[loc_e]
                    rows_b = g.dofs[loc_e]
                fr = f2f[rows_b]
                for i in range(r):
                    fac = 1.0 if which == "K" else -w2[i]
                    vv = vals_b[:, :, i] * (fac * scale)[:, None]
                    keep = fr >= 0
                    pieces[i][0].append(fr[keep])
                    pieces[i][1].append(np.broadcast_to(pos[:, None], fr.shape)[keep])
                    pieces[i][2].append(vv[keep])
        n = model.ndofs
        out = []
        for i in range(r):
            if pieces[i][0]:
                B = sp.csc_matrix((np.concatenate(pieces[i][2]), (np.concatenate(pieces[i][0]),
                                                                   np.concatenate(pieces[i][1]))),
                                  shape=(n, subset.size))
            else:
                B = sp.csc_matrix((n, subset.size))
            out.append(B)
        return out

    def incidence(self, model: ParametricModel) -> sp.csr_matrix:
        """Parameter x free-DOF incidence (which DOF each parameter's element touches)."""
        rows, cols = [], []
        f2f = model.full2free
        for nm, gi, off, els in self.blocks:
            g = model.groups[gi]
            if isinstance(g, MatrixGroup):
                d = f2f[g.support(nm)]
                d = d[d >= 0]
                rows.append(np.full(d.size, off))
                cols.append(d)
            else:
                d = f2f[g.dofs[els]]
                k = np.broadcast_to((off + np.arange(els.size))[:, None], d.shape)
                keep = d >= 0
                rows.append(k[keep])
                cols.append(d[keep])
        r, c = np.concatenate(rows), np.concatenate(cols)
        return sp.csr_matrix((np.ones(r.size), (r, c)), shape=(self.size, model.ndofs))
