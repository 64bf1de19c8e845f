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

import numpy as np

from ..correlation import pair_modes
from ..data import ModalData
from ..model import ParametricModel, normalized_modes

__all__ = ["Misfit", "labelled", "modes_of", "UNPAIRED"]

UNPAIRED = 1e6          # residual of a measured mode that no model mode pairs with (chi2 1e12)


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


def modes_of(K, M, k, sigma):
    """The ``k`` lowest (frequencies_hz, mass-normalized shapes) of (K, M), as
    :meth:`ParametricModel.modes` returns them (dense up to 500 DOF, else shift-invert Lanczos at
    ``sigma``, a shift at the scale of the lowest measured eigenvalue)."""
    import scipy.linalg as sla
    import scipy.sparse.linalg as spla
    n = K.shape[0]
    k = min(int(k), n)
    if n <= 500:
        Kd, Md = K.toarray(), M.toarray()
        diagM = np.diag(Md)
        scale = float(np.mean(np.abs(np.diag(Kd)))) / max(float(np.mean(np.abs(diagM[diagM != 0]))), 1e-300) \
            if np.any(diagM != 0) else 1.0
        shift = -1e-6 * scale
        try:
            mu, W = sla.eigh(Md, Kd - shift * Md, subset_by_index=(n - k, n - 1))
            lam, V = shift + 1.0 / mu[::-1], W[:, ::-1]
        except (np.linalg.LinAlgError, ValueError):
            lam, V = sla.eigh(Kd, Md, subset_by_index=(0, k - 1))
    else:
        lam, V = spla.eigsh(K.tocsc(), k=k, M=M.tocsc(), sigma=sigma, which="LM")
    return normalized_modes(lam, V, M)


class Misfit:
    """Frequency + shape misfit against the flexible measured modes (sensors labelled)."""

    def __init__(self, data: ModalData, frequency_tol: float, shape_tol: float, cluster_tol: float = 0.02):
        self.data = data
        self.cluster_tol = float(cluster_tol)
        fm = data.frequencies_hz
        self.flex = np.flatnonzero(fm > 1e-6 * max(1.0, float(fm.max())))
        if self.flex.size == 0:
            raise ValueError("discover needs at least one flexible (non-zero frequency) measured mode")
        S = data.shapes[:, self.flex]
        self.S = S
        self.fm = fm[self.flex]
        if data.frequency_std is not None:
            sf = data.frequency_std[self.flex] / self.fm
        else:
            sf = np.full(self.flex.size, float(frequency_tol))
        self.sf = np.maximum(sf, 1e-12)
        if data.shape_std is not None:
            ss = data.shape_std[:, self.flex].copy()
        else:
            ss = np.broadcast_to(shape_tol * np.max(np.abs(S), axis=0), S.shape).copy()
        self.ss = np.maximum(ss, 1e-12 * np.max(np.abs(S), axis=0))
        self.n_obs = int(self.flex.size * S.shape[0])      # r frequencies + r (n_M - 1) shape dof
        self.n_rigid_data = int(fm.size - self.flex.size)
        self.ns = S.shape[0]
        self.r = self.flex.size
        # shift-invert point of the sparse eigen-solutions: below the rigid-body modes, at the
        # scale of the lowest measured eigenvalue (fast convergence of the wanted modes)
        self.sigma = -0.25 * float((2 * np.pi * self.fm.min()) ** 2)

    def block(self, i):
        """Slice of mode i's entries in the residual vector."""
        n = 1 + self.ns
        return slice(i * n, (i + 1) * n)

    def rows(self, model: ParametricModel) -> np.ndarray:
        """Free-DOF index of each sensor in ``model``; -1 where the model fixes the sensor's DOF."""
        out = np.empty(len(self.data.dofs), dtype=np.int64)
        for j, d in enumerate(self.data.dofs):
            if isinstance(d, tuple):
                fj = model.full_dof(*d)
                out[j] = -1 if model.fixed[fj] else model.full2free[fj]
            else:                                 # discover labels every sensor first
                out[j] = int(d)
        return out

    def n_modes(self, model):
        return min(model.ndofs, self.r + self.n_rigid_data + 6)

    def evaluate(self, model) -> dict:
        """Residual vector and per-mode quantities of ``model`` (pairing by MAC).

        ``model`` is a ParametricModel or a triple ``(K, M, base)``: free-DOF matrices on the DOF of
        ``base`` (a candidate linear in its strength, evaluated without building a model)."""
        if isinstance(model, tuple):
            K, M, base = model
            rows = self.rows(base)
            f, V = modes_of(K, M, self.n_modes(base), self.sigma)
        else:
            rows = self.rows(model)
            if model.ndofs <= 500:
                f, V = model.modes(self.n_modes(model))
            else:
                f, V = modes_of(model.K(), model.M(), self.n_modes(model), self.sigma)
        r = self.r
        el = np.flatnonzero(f > 1e-6 * max(1.0, float(f.max())))
        Va = np.where((rows >= 0)[:, None], V[np.maximum(rows, 0)][:, el], 0.0)
        # the package's one pairing (MAC, one-to-one; repeated analytical modes by subspace)
        pr = pair_modes(f[el], Va, self.fm, self.S, mac_min=0.0)
        mac, pairs = pr.mac_matrix, pr.pairs
        res = np.zeros(r * (1 + self.ns))
        ferr = np.full(r, np.nan)
        macs = np.zeros(r)
        pair = np.full(r, -1)
        for i in range(r):
            res[self.block(i).start] = UNPAIRED
        for i, j in pairs:
            pair[i] = j                                             # (index into el for now)
        groups = self._clusters(f[el], pair)
        coef = [np.zeros(0)] * r
        for G in groups:
            A = Va[:, pair[G]]
            for i in G:
                b = self.block(i)
                sw = 1.0 / self.ss[:, i]
                c, ri = _subspace_fit(sw[:, None] * A, sw * self.S[:, i])
                fa = f[el[pair[i]]]
                ferr[i] = (fa - self.fm[i]) / self.fm[i]
                res[b.start] = ferr[i] / self.sf[i]
                res[b.start + 1:b.stop] = ri
                macs[i] = mac[i, pair[i]]
                coef[i] = c
        pair = np.where(pair >= 0, el[np.maximum(pair, 0)], -1)
        scale = np.array([c[list(g).index(i)] if c.size else 0.0 for i, (c, g) in
                          enumerate(zip(coef, self._group_of(groups, r)))])
        chi = np.array([float(np.sum(res[self.block(i)] ** 2)) for i in range(r)])
        return dict(res=res, chi=chi, chi2=float(np.sum(chi)), ferr=ferr, mac=macs, pair=pair, f=f, V=V,
                    rows=rows, scale=scale, coef=coef, groups=self._group_of(groups, r))

    @staticmethod
    def _group_of(groups, r):
        out = [np.array([i]) for i in range(r)]
        for G in groups:
            for i in G:
                out[i] = np.asarray(G)
        return out

    def _clusters(self, fel, pair):
        """Measured modes grouped by close paired analytical frequencies (relative gap <= cluster_tol);
        within a group the pairs are re-assigned by frequency order (``pair`` is changed in place)."""
        paired = [i for i in range(pair.size) if pair[i] >= 0]
        paired.sort(key=lambda i: fel[pair[i]])
        groups, cur = [], []
        for i in paired:
            if cur and fel[pair[i]] - fel[pair[cur[-1]]] > self.cluster_tol * abs(fel[pair[cur[-1]]]):
                groups.append(cur)
                cur = []
            cur.append(i)
        if cur:
            groups.append(cur)
        for G in groups:
            if len(G) > 1:
                js = sorted(pair[G], key=lambda j: fel[j])
                for i, j in zip(sorted(G, key=lambda i: self.fm[i]), js):
                    pair[i] = j
        return [sorted(G) for G in groups]

    def per_mode(self, model):
        e = self.evaluate(model)
        return e["chi"], e["ferr"], e["mac"]

    def __call__(self, model: ParametricModel, detail: bool = False):
        e = self.evaluate(model)
        if detail:
            return e["chi2"], e["ferr"], e["mac"]
        return e["chi2"]

    def jacobian(self, ev: dict, dlam: np.ndarray, dv: np.ndarray) -> np.ndarray:
        """Linearized residual derivatives (n_res, n_dir) from eigenvalue derivatives ``dlam`` (r, n_dir) of the
        paired model modes and derivatives ``dv`` (n_s, r, n_dir) of their sensor values."""
        nd = dlam.shape[1]
        J = np.zeros((self.r * (1 + self.ns), nd))
        rows = ev["rows"]
        for i in range(self.r):
            j = ev["pair"][i]
            if j < 0:
                continue
            b = self.block(i)
            fa = ev["f"][j]
            lam = (2 * np.pi * fa) ** 2
            J[b.start] = (fa / self.fm[i]) * dlam[i] / (2.0 * lam) / self.sf[i]
            G = ev["groups"][i]
            sw = 1.0 / self.ss[:, i]
            V = np.where((rows >= 0)[:, None], ev["V"][np.maximum(rows, 0)][:, ev["pair"][G]], 0.0)
            A = sw[:, None] * V                                          # (n_s, m)
            dA = sw[:, None, None] * dv[:, G, :]                         # (n_s, m, nd)
            c = ev["coef"][i]
            rho = ev["res"][b.start + 1:b.stop]
            dAc = np.einsum("skd,k->sd", dA, c)
            dc = np.linalg.pinv(A.T @ A) @ (np.einsum("skd,s->kd", dA, rho) - A.T @ dAc)
            J[b.start + 1:b.stop] = -dAc - A @ dc
        return J


def _subspace_fit(A, b):
    """(c, b - A c) of the least-squares fit of ``b`` by the columns of ``A``."""
    if A.shape[1] == 1:
        a = A[:, 0]
        c = np.array([float(a @ b) / max(float(a @ a), 1e-300)])
    else:
        c = np.linalg.lstsq(A, b, rcond=1e-10)[0]
    return c, b - A @ c
