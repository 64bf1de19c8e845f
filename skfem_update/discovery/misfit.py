"""Noise-weighted misfit of a model against measured modes, as a residual vector.

``chi2 = sum_i (df_i / (f_i s_f))^2 + sum_i sum_j ((s_ji - c_i v_ji) / s_ji^std)^2`` over the
flexible measured modes (frequency term plus the weighted least-squares shape residual after the
best scale ``c_i``). The residual vector is laid out mode by mode: ``[frequency_i, shape_i (n_s)]``.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from ..correlation import _assign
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

    def __init__(self, data: ModalData, frequency_tol: float, shape_tol: float):
        self.data = data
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
        num = (self.S.T @ Va) ** 2
        den = np.outer(np.einsum("ij,ij->j", self.S, self.S), np.einsum("ij,ij->j", Va, Va))
        mac = num / np.where(den > 0, den, 1.0)
        pairs = _assign(mac, np.ones_like(mac, dtype=bool))     # the package's one assignment
        ri, ci = [p[0] for p in pairs], [p[1] for p in pairs]
        res = np.zeros(r * (1 + self.ns))
        ferr = np.full(r, np.nan)
        macs = np.zeros(r)
        pair = np.full(r, -1)
        scale = np.zeros(r)
        for i in range(r):
            res[self.block(i).start] = UNPAIRED
        for i, j in zip(ri, ci):
            fa = f[el[j]]
            ferr[i] = (fa - self.fm[i]) / self.fm[i]
            w = 1.0 / self.ss[:, i] ** 2
            v = Va[:, j]
            s = self.S[:, i]
            c = float(np.sum(w * s * v) / max(np.sum(w * v * v), 1e-300))
            b = self.block(i)
            res[b.start] = ferr[i] / self.sf[i]
            res[b.start + 1:b.stop] = np.sqrt(w) * (s - c * v)
            macs[i] = mac[i, j]
            pair[i] = el[j]
            scale[i] = c
        chi = np.array([float(np.sum(res[self.block(i)] ** 2)) for i in range(r)])
        return dict(res=res, chi=chi, chi2=float(np.sum(chi)), ferr=ferr, mac=macs, pair=pair, f=f, V=V,
                    rows=rows, scale=scale)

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
            w = 1.0 / self.ss[:, i] ** 2
            v = np.where(rows >= 0, ev["V"][np.maximum(rows, 0), j], 0.0)
            s = self.S[:, i]
            B = max(float(np.sum(w * v * v)), 1e-300)
            c = ev["scale"][i]
            D = dv[:, i, :]                                              # (n_s, nd)
            dc = (w * s) @ D / B - 2.0 * c * ((w * v) @ D) / B
            J[b.start + 1:b.stop] = -np.sqrt(w)[:, None] * (np.outer(v, dc) + c * D)
        return J
