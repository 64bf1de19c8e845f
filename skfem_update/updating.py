"""The SB-EBE updating loop (paper Eq. 13 / 24) and its result.

Each iteration (i) expands the measured shapes with the current model (``expansion.py``),
(ii) forms the modal dynamic residuals R_i = Z_i v_i, (iii) chooses which parameters to
correct (all of them, the paper's zooming, or a sparse greedy selection) and (iv) corrects
them by truncated-SVD least squares on the sensitivity system B dp = -R (Eq. 25).

Two choices go beyond a literal reading of the paper and are switchable:

``projection=True`` (default)
    The correction solves the *joint* Gauss-Newton problem in (v_N, p): the columns of B
    are projected onto the complement of range(Z_N) (variable projection), so that the
    correction accounts for the unmeasured DOF moving with it. This reduces each mode to
    n_M equations and converges in a handful of iterations where the staggered form needs
    50-100 (paper Table 2). ``projection=False`` is the paper's staggered step.
``method="greedy"``
    Residual-guided sparse selection: parameters are added one at a time by the largest
    linearized decrease of the projected residual, refitted nonlinearly, and swapped while
    that lowers the residual. Localized errors with few sensors are underdetermined for
    least squares over all elements; the sparse answer is what the data support (DESIGN.md,
    "Sparsity"). ``method="sbebe"`` is the paper's algorithm (with ``zoom``).

Parameters are corrected in relative terms, p = p0 (1 + x), so the SVD is not dominated by
units; bounds are on x (default x >= -1: an area may reach 0, a missing member).
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
import scipy.sparse as sp

from .data import ModalData
from .model import MatrixGroup, ParametricModel
from .objective import ModalForceResidual, ModalPropertyResidual
from .trials import TrialObjectives
from .solvers import projected_gains, tsvd_solve

__all__ = ["update", "UpdateResult", "UpdateNotConverged", "ParameterSpace", "appendix_b_threshold", "METHODS",
           "choose_method"]

METHODS = ("auto", "regions", "sbebe", "greedy", "modal", "modal-greedy")

#: above this many candidate parameters the candidate-by-candidate refits of "greedy" (one
#: expansion of every mode per candidate) are replaced by the region search
REGIONS_MIN_PARAMETERS = 1000
#: at most this many global parameters (matrix parts, one-element groups): a plain fit of all of
#: them ("modal") is determined; element-wise parameters get it only up to FEW_LOCAL_PARAMETERS
#: and a quarter of the measured numbers (else the fit smears a local error over all of them)
FEW_PARAMETERS = 30
FEW_LOCAL_PARAMETERS = 6


def choose_method(model: ParametricModel, data: ModalData, space: "ParameterSpace") -> tuple:
    """The method ``update(method="auto")`` runs, and why (a sentence for ``res.method_reason``).

    * one parameter per element of a large model (>= 1,000 candidates, element coordinates
      known): ``"regions"`` -- localization whose cost is a few eigen-solutions and Jacobians;
    * few global parameters (<= 30 substructure factors of matrices from another code, springs)
      or very few element parameters (<= 6 and <= a quarter of the measured numbers): ``"modal"``,
      a fit of frequencies and sensor shapes of all of them, weighted "frequencies first"
      (:func:`skfem_update.modal_fit.default_modal_weighting`) unless weights are given;
    * otherwise (skeletal or small models, many local candidates): ``"modal-greedy"`` when the
      data carry standard deviations (noisy shapes: the modal-property misfit is whitened, BIC
      stop), else ``"greedy"`` (sparse SB-EBE selection with refits; exact for noise-free data).
    """
    n = space.size
    if n >= REGIONS_MIN_PARAMETERS and len(space.blocks) == 1 and model.cells is not None \
            and model.points is not None and space.blocks[0][1] == 0 \
            and space.blocks[0][3].size == model.nelements:
        return "regions", (f"{n} element parameters (>= {REGIONS_MIN_PARAMETERS}): region localization from "
                           "one linearization")
    n_eq = int(np.sum(data.frequencies_hz > 0)) * (1 + data.n_measured)
    global_only = all(isinstance(model.groups[gi], MatrixGroup) or model.groups[gi].nelements == 1
                      for _, gi, _, _ in space.blocks)
    if (global_only and n <= FEW_PARAMETERS) or n <= min(FEW_LOCAL_PARAMETERS, n_eq // 4):
        return "modal", (f"{n} {'global ' if global_only else ''}parameters for {n_eq} measured numbers: fit of "
                         "frequencies and shapes of all of them")
    if data.shape_std is not None and data.frequency_std is not None:
        return "modal-greedy", f"{n} parameters, data with standard deviations: sparse modal-property fit"
    return "greedy", f"{n} parameters, noise-free or unweighted data: sparse SB-EBE selection"


class UpdateNotConverged(RuntimeError):
    """The loop hit ``max_iter`` (with ``strict=True``); ``result`` holds the partial UpdateResult."""

    def __init__(self, msg, result=None):
        super().__init__(msg)
        self.result = result


# ------------------------------------------------------------------ parameters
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

    def values(self, x: np.ndarray) -> dict:
        out = {}
        for nm, gi, off, els in self.blocks:
            v = self.model.groups[gi].params[nm].copy()
            v[els] = self.p0[off:off + els.size] * (1.0 + x[off:off + els.size])
            out[nm] = v
        return out

    def model_at(self, x: np.ndarray, mass: bool) -> ParametricModel:
        return self.model.with_parameters(stiffness_only=not mass, **self.values(x))

    def bounds(self, bounds) -> tuple:
        lo = np.full(self.size, -1.0)
        hi = np.full(self.size, np.inf)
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


def appendix_b_threshold(errors: np.ndarray, s: float = 1.0) -> float:
    """Threshold l of the paper's Appendix B on an error distribution.

    Sort ER descending; area = sum ER, area* = ER(1) n; j = round(s (area / area*) n) (at least 1);
    l = ER(j). Entries >= l are "retained".

    Examples
    --------
    >>> appendix_b_threshold(np.array([10.0, 0.1, 0.1, 0.1]))      # localized: keep one
    10.0
    >>> appendix_b_threshold(np.ones(4))                            # uniform: keep all
    1.0
    """
    er = np.sort(np.abs(np.asarray(errors, dtype=float)))[::-1]
    n = er.size
    if n == 0 or er[0] == 0:
        return np.inf
    j = int(round(s * er.sum() / (er[0] * n) * n))
    j = min(max(j, 1), n)
    return float(er[j - 1])


# ------------------------------------------------------------------ result
@dataclass
class UpdateResult:
    """Outcome of :func:`update`. ``summary()`` gives the JSON-ready numbers."""

    model: ParametricModel
    initial_model: ParametricModel
    data: ModalData
    parameters: list
    changes: dict
    x: np.ndarray
    labels: list
    history: list
    expanded_shapes: np.ndarray
    sensor_dofs: np.ndarray
    converged: bool
    iterations: int
    seconds: float
    method: str
    mass: bool
    frequency_error_before: np.ndarray
    frequency_error_after: np.ndarray
    frequencies_before: np.ndarray
    frequencies_after: np.ndarray
    mac_before: np.ndarray
    mac_after: np.ndarray
    pairs_before: list
    pairs_after: list
    unpaired_before: list
    unpaired_after: list
    selected: list = field(default_factory=list)
    scale_factor: float = 1.0
    message: str = ""
    truth_shapes: np.ndarray | None = None
    covariance: np.ndarray | None = None
    regions: list = field(default_factory=list)
    cost: dict = field(default_factory=dict)
    method_reason: str = ""
    status: str = ""

    @property
    def parameter_std(self) -> dict:
        """First-order standard deviations of the relative changes, {name: (ne,)} (method="modal" with
        measured standard deviations; empty otherwise)."""
        if self.covariance is None:
            return {}
        sd = np.sqrt(np.clip(np.diag(self.covariance), 0, None))
        out, off = {}, 0
        for nm in self.parameters:             # x is laid out block by block, in this order
            n = self.changes[nm].size
            out[nm] = sd[off:off + n]
            off += n
        return out

    @property
    def effective_changes(self) -> dict:
        """Products that the data can see: ``"EA"`` (and ``"EI"``) relative changes for skeletal models."""
        out = {}
        p0, p1 = self.initial_model.parameters, self.model.parameters
        for a, b in (("E", "A"), ("E", "I"), ("E", "Iy"), ("E", "Iz")):
            if a in p0 and b in p0 and (a in self.parameters or b in self.parameters):
                out[a + b] = p1[a] * p1[b] / (p0[a] * p0[b]) - 1.0
        return out

    def orthogonality(self) -> np.ndarray:
        """V^T M V of the mass-normalized expanded shapes with the updated M (paper Fig. 15)."""
        V = self.expanded_shapes
        return V.T @ (self.model.M() @ V)

    def strain_energy_share(self, group: int = 0) -> np.ndarray:
        """Share of each element in each mode's strain energy (ne, r), paper Fig. 12 (updated model)."""
        E = self.model.element_energies(self.expanded_shapes, "K", group)
        tot = E.sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(tot > 0, E / np.where(tot > 0, tot, 1.0), 0.0)

    def expansion_error(self, truth_shapes: np.ndarray) -> np.ndarray:
        """Relative error ||v - v_true|| / ||v_true|| per mode after sign/scale alignment (Fig. 14)."""
        V = self.expanded_shapes
        T = np.asarray(truth_shapes)
        out = np.empty(V.shape[1])
        for i in range(V.shape[1]):
            t = T[:, i]
            c = (t @ V[:, i]) / (V[:, i] @ V[:, i])
            out[i] = np.linalg.norm(c * V[:, i] - t) / np.linalg.norm(t)
        return out

    def corrected_sets(self) -> list:
        return [h["corrected"] for h in self.history]

    def summary(self) -> dict:
        fl = lambda a: [float(v) for v in np.asarray(a).ravel()]
        flex = self.data.frequencies_hz > 0
        return {
            "method": self.method,
            "method_reason": self.method_reason,
            "mass_updating": bool(self.mass),
            "parameters": list(self.parameters),
            "iterations": int(self.iterations),
            "converged": bool(self.converged),
            "status": self.status,
            "message": self.message,
            "seconds": float(self.seconds),
            "measured_frequencies_hz": fl(self.data.frequencies_hz),
            "frequencies_before_hz": fl(self.frequencies_before),
            "frequencies_after_hz": fl(self.frequencies_after),
            "frequency_error_before": fl(self.frequency_error_before),
            "frequency_error_after": fl(self.frequency_error_after),
            "max_frequency_error_before": float(np.max(np.abs(self.frequency_error_before[flex]))) if flex.any() else 0.0,
            "max_frequency_error_after": float(np.max(np.abs(self.frequency_error_after[flex]))) if flex.any() else 0.0,
            "mac_before": fl(np.diag(self.mac_before)),
            "mac_after": fl(np.diag(self.mac_after)),
            "pairs_before": [list(map(int, p)) for p in self.pairs_before],
            "pairs_after": [list(map(int, p)) for p in self.pairs_after],
            "unpaired_measured_before": list(map(int, self.unpaired_before)),
            "unpaired_measured_after": list(map(int, self.unpaired_after)),
            "changes": {k: fl(v) for k, v in self.changes.items()},
            "effective_changes": {k: fl(v) for k, v in self.effective_changes.items()},
            "selected": list(self.selected),
            "parameter_std": {k: fl(v) for k, v in self.parameter_std.items()},
            "scale_factor": float(self.scale_factor),
            "units": getattr(self.model, "units", None),          # as the user stated them; None: not given
            "residual_history": [float(h["residual"]) for h in self.history],
            "corrected_per_iteration": [len(h["corrected"]) for h in self.history],
            "seconds_per_phase": {
                k: float(sum(h["seconds"].get(k, 0.0) for h in self.history))
                for k in ("expansion", "correction", "selection")
            },
            "regions": [{"elements": [int(e) for e in g["elements"]], "n_elements": int(len(g["elements"])),
                         "mean_change": float(g["mean_change"]), "size": float(g["size"]),
                         "centroid": fl(g["centroid"])} for g in self.regions],
            "cost": {k: (v if isinstance(v, str) else float(v) if isinstance(v, float) else int(v))
                     for k, v in self.cost.items()},
        }


# ------------------------------------------------------------------ helpers
def _pair(model: ParametricModel, data: ModalData, rows: np.ndarray, mac_min: float = 0.3, extra: int = 4):
    """Pair measured modes with analytical ones (:func:`skfem_update.correlation.pair_modes`: MAC at
    the sensors, one-to-one, rigid and repeated modes by subspace).

    Enough analytical modes are computed for the pairing to be meaningful: ``r + extra`` plus every
    zero-frequency mode beyond the measured rigid ones (a model with a mechanism, e.g. a truss with
    members removed, has more zero modes than the data; each would otherwise take the place of a
    flexible mode), and at least up to 1.1 x the highest measured frequency (measured modes need
    not be the lowest ones). Returns (paired analytical frequencies (r,), relative errors (r,), MAC matrix
    measured x paired analytical (r, r) whose diagonal is the pair's (subspace) MAC, pairs,
    unpaired measured modes)."""
    from .correlation import pair_modes

    r = data.n_modes
    n_rigid_m = int(np.sum(data.frequencies_hz == 0))
    k = max(1, min(model.ndofs - 1 if model.ndofs > 1 else 1, r + extra))
    try:
        while True:
            f, V = model.modes(k)
            n_zero = int(np.sum(f < 1e-6 * max(1.0, float(f.max()))))
            need = r + extra + max(0, n_zero - n_rigid_m)
            if f.max() < 1.1 * float(data.frequencies_hz.max()):
                need = max(need, 2 * k)      # measured modes above the computed ones (e.g. V.D's 8 and 9)
            if need <= k or k >= model.ndofs - 1:
                break
            k = min(model.ndofs - 1, need)
    except (np.linalg.LinAlgError, ValueError, RuntimeError) as e:
        warnings.warn(f"eigen-solution of the model failed ({e}); frequencies reported as NaN", stacklevel=3)
        nan = np.full(r, np.nan)
        return nan, nan, np.zeros((r, r)), [], list(range(r))
    Va = np.where((rows >= 0)[:, None], V[np.maximum(rows, 0)], 0.0)
    p = pair_modes(f, Va, data.frequencies_hz, data.shapes, mac_min=mac_min)
    fm = data.frequencies_hz
    fa = np.full(r, np.nan)
    macm = np.zeros((r, r))
    for k_, (i, j) in enumerate(p.pairs):
        fa[i] = f[j]
        macm[:, i] = p.mac_matrix[:, j]
        macm[i, i] = p.mac[k_]                 # subspace MAC for repeated / rigid clusters
    err = np.where(fm > 0, (fa - fm) / np.where(fm > 0, fm, 1.0), 0.0)
    return fa, err, macm, [tuple(q) for q in p.pairs], sorted(p.unpaired_measured)


def _weights(data: ModalData, kind) -> np.ndarray:
    """Mode weights. Rigid-body modes (0 Hz) get weight 0 in the correction: every element
    stiffness annihilates a rigid motion (dK_e v = 0) and w = 0 removes the mass term, so their
    columns of B vanish for exact data; with noisy shapes their residual K v is pure noise that
    the correction would otherwise "explain" by softening members. They are still expanded."""
    lam = data.eigenvalues
    rigid = data.frequencies_hz == 0
    if isinstance(kind, str):
        if kind == "none":
            return np.where(rigid, 0.0, 1.0)
        if kind == "relative":
            ref = lam[lam > 0].min() if np.any(lam > 0) else 1.0
            return np.where(rigid, 0.0, 1.0 / np.maximum(lam, ref))
        raise ValueError(f"weights must be 'relative', 'none' or an array, got {kind!r}")
    w = np.asarray(kind, dtype=float)
    if w.shape != lam.shape or np.any(w < 0) or not np.all(np.isfinite(w)):
        raise ValueError(f"weights must be {lam.size} finite non-negative values")
    return w


def _scale_groups(ps, mass):
    """Index sets whose common scaling scales K and M together (the scale degeneracy)."""
    if not mass:
        return []
    out = []
    for nm, gi, off, els in ps.blocks:
        g = ps.model.groups[gi]
        if isinstance(g, MatrixGroup):
            continue
        if g.enters(nm) == frozenset({"K", "M"}) and els.size == g.nelements and len(ps.model.groups) == 1:
            out.append(np.arange(off, off + els.size))
    return out


# ------------------------------------------------------------------ the loop
def update(model: ParametricModel, data: ModalData, parameters: Sequence[str] = ("E", "A"), mass: bool = False,
           zoom: bool = True, max_iter: int = 50, bounds=None, *, method: str = "auto",
           projection: bool = True, shrink: float = 0.5, rcond: float = 1e-6, tol: float = 1e-10,
           weights=None, max_step: float = 0.5, max_terms: int | None = None,
           elements: Mapping | None = None, strict: bool = False, progress: bool | None = None,
           truth_shapes: np.ndarray | None = None, shape_weight: float | None = None,
           probe_bounds: bool | None = None, scheduler=None) -> UpdateResult:
    """Update ``model`` so that it reproduces the measured modes ``data`` (SB-EBE).

    Parameters
    ----------
    model : ParametricModel
        The analytical model (never modified).
    data : ModalData
        Measured frequencies and shapes at sensors.
    parameters : sequence of str
        Parameter names to correct (e.g. ``["E", "A"]``); every element of each is a candidate.
    mass : bool
        False: stiffness only, M stays analytical (paper Sec. II). True: parameters entering M
        are corrected there too (Sec. III, d = s - w^2 t).
    zoom : bool
        With ``method="sbebe"``: correct only the parameters picked by the modal force
        residuals (Eq. 28-31, Appendix B threshold with ``shrink``). Ignored by "greedy".
    max_iter : int
        Iterations of the staggered loop (for "greedy": Gauss-Newton iterations per refit).
    bounds : (lo, hi) or {name: (lo, hi)}
        Bounds on the relative change x = p / p0 - 1 (default lo = -1: p >= 0).
    method : "auto" | "regions" | "sbebe" | "greedy" | "modal" | "modal-greedy"
        "auto" (default) picks by model size, parameter count and data noise
        (:func:`choose_method`; ``res.method`` says which ran and why). "regions": multi-resolution
        localization of compact regions from one linearization (:mod:`skfem_update.localize`), the
        choice for continua with one parameter per element. The others: the paper's loop, sparse residual-guided selection with nonlinear refits, a fit of the
        modal properties themselves (frequencies and sensor shapes, for few global parameters and
        real data; see :mod:`skfem_update.modal_fit`), or that fit with sparse selection (for
        localized errors in noisy data; small and medium models, n_p eigen-solutions per step).
    projection : bool
        Project the sensitivity columns (joint Gauss-Newton, see module doc); False = paper.
    shrink : float
        Appendix B's "s" (0 < s <= 1); smaller retains fewer DOF and parameters.
    rcond : float
        Truncated SVD rank rule: singular values below rcond * s_max are dropped.
    tol : float
        Convergence: relative objective J / J_0 below tol, or relative decrease per iteration
        below tol with a step below sqrt(tol).
    weights : None | "relative" | "none" | array (r,) | "std"
        Mode weights on the residuals (None: "none" when "auto" chose "greedy", else "relative"); "relative" divides mode i by max(w_i^2, w_ref^2) so each
        flexible mode counts by its relative eigenvalue error. "modal": "std" whitens with the
        measured standard deviations, anything else uses unit weights and ``shape_weight``.
    max_step : float
        Largest change of any relative parameter in one iteration (step control).
    max_terms : int, optional
        "greedy": the most parameters selected (default: number of informative equations / 2).
    elements : {name: element indices}, optional
        Restrict the candidate elements of a parameter.
    strict : bool
        Raise :class:`UpdateNotConverged` (with the partial result) when ``res.status`` is not
        "converged" instead of returning it.
    progress : bool, optional
        Show a tqdm progress bar (None: only when stderr is a terminal). Its total is the
        number of iterations for "sbebe" and open-ended for the selections ("greedy": one step per
        selected parameter).
    truth_shapes : (ndofs, r), optional
        For checking only: truth mode shapes on the model's free DOF, stored on the result for
        :meth:`UpdateResult.expansion_error`. Never used by the updater.
    shape_weight : float, optional
        "modal" without ``weights="std"``: weight of the shape residuals relative to the relative
        eigenvalue errors (None: 1 for an explicit ``method="modal"``; the "frequencies first" rule
        of :func:`skfem_update.modal_fit.default_modal_weighting` when "auto" chose "modal").
    probe_bounds : bool, optional
        "greedy": also test "parameter at its lower bound" hypotheses (missing members). Each probe
        costs one expansion of every mode; default: on up to 20,000 free DOF, off above.
    scheduler : None, str or dask.distributed.Client
        Where the per-mode factorizations of the exact Jacobians ("regions", "modal",
        "modal-greedy") run: None in-process; "threads" | "processes" | "sync" dask's local
        schedulers; a ``dask.distributed.Client`` or its address to run the same call on a cluster
        (:func:`skfem_update.parallel.map_tasks`).

    Returns
    -------
    UpdateResult
    """
    t_start = time.perf_counter()
    _check_settings(max_iter, rcond, tol, max_step, shrink, shape_weight, max_terms)
    data, ps, method, why = _prepare(model, data, parameters, elements, method, mass)
    rows = data.resolve(model)
    lo, hi = ps.bounds(bounds)
    _check_frequency_range(model, data)
    weights_arg, weights = _resolve_weights(data, weights, method, why)
    _check_data_against(model, data, weights)
    before = _pair(model, data, rows)
    if before[4]:
        warnings.warn(f"measured modes {[data.names[i] for i in before[4]]} pair with no analytical mode "
                      f"(MAC < 0.3 at the sensors); they are still used for updating", stacklevel=2)
    if method == "regions":
        return _update_regions(model, data, ps, rows, lo, hi, mass, strict, t_start, before, truth_shapes, why,
                               max_terms, scheduler)
    if method in ("modal", "modal-greedy"):
        use_std, shape_weight = _modal_weighting(data, weights_arg, method, why, shape_weight)
        res = _update_modal(model, data, ps, rows, lo, hi, mass, max_iter, tol, shape_weight, False,
                            t_start, before, truth_shapes, progress, use_std=use_std,
                            sparse=method == "modal-greedy", max_terms=max_terms, scheduler=scheduler)
        return _finalize_modal(res, why, strict)
    ctx = dict(ps=ps, mass=mass, data=data, rows=rows, w2=data.eigenvalues, weights=weights, lo=lo, hi=hi,
               rcond=rcond, projection=projection, max_step=max_step, scale_sets=_scale_groups(ps, mass),
               expansion_seconds=0.0, probe=model.ndofs <= 20000 if probe_bounds is None else bool(probe_bounds))
    return _update_sbebe(model, ctx, method, why, before, dict(max_iter=max_iter, tol=tol, zoom=zoom, shrink=shrink,
                                                               max_terms=max_terms), progress, strict, truth_shapes,
                         t_start)


def _prepare(model, data, parameters, elements, method, mass):
    """Checked inputs: (data with labelled sensors, the parameter space, the method, why it was chosen)."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {list(METHODS)}, got {method!r}")
    if not isinstance(data, ModalData):
        raise ValueError("data must be a ModalData")
    if not isinstance(model, ParametricModel):
        raise ValueError(f"model must be a ParametricModel, got {type(model).__name__}")
    data = data.labelled(model)       # integer sensor DOF -> (node, dof) labels of *this* model, once
    parameters = [parameters] if isinstance(parameters, str) else list(parameters)
    ps = ParameterSpace(model, parameters, elements)
    if method == "auto":
        method, why = choose_method(model, data, ps)
    else:
        why = "chosen by the caller"
    if not mass:
        only_m = [nm for nm in ps.names if model.enters(nm) == frozenset({"M"})]
        if only_m:
            raise ValueError(f"parameters {only_m} enter only M; they need mass=True")
    return data, ps, method, why


def _update_sbebe(model, ctx, method, why, before, opts, progress, strict, truth_shapes, t_start):
    """The paper's loop (Eq. 13 / 24): expand (Eq. 15), residuals (Eq. 10/28), zoom (Eq. 28-31),
    correct (Eq. 25) -- or the sparse selection ("greedy") on the same modal force residuals."""
    from .modal_fit import _blas_limited      # (modal_fit imports this module)

    ps, data, rows = ctx["ps"], ctx["data"], ctx["rows"]
    objective, st, scales, J0 = _initial_state(ps, ctx["mass"], data, rows, ctx["w2"], ctx["weights"],
                                               ctx["projection"])
    ctx.update(objective=objective, scales=scales)
    history = [dict(iteration=0, residual=np.sqrt(J0), corrected=[], _x=np.zeros(ps.size),
                    seconds={"expansion": st.seconds}, step=0.0)]
    max_iter, tol = opts["max_iter"], opts["tol"]
    bar = _progress_bar(progress, max_iter if method == "sbebe" else None, f"update ({method})")
    selected = []
    try:
        if max_iter == 0:               # nothing to do (e.g. discover's correlation run): no probing either
            converged, message = False, "max_iter=0: no iteration"
        elif method == "sbebe":
            with _blas_limited(model.ndofs):
                st, converged, message = _sbebe_loop(ctx, st, J0, history, max_iter, tol, opts["zoom"],
                                                     opts["shrink"], bar)
        else:
            with _blas_limited(model.ndofs):
                st, selected, converged, message = _greedy(ctx, st, J0, history, max_iter, tol, opts["max_terms"],
                                                           bar)
    finally:
        if bar is not None:
            bar.close()
    st, x, scale_factor = _fix_scale(ctx, st)
    label = method + ("" if method == "greedy" else (" + zoom" if opts["zoom"] else " (no zoom)"))
    res = _sbebe_result(model, ps, data, rows, st, x, history, before, label, ctx["mass"], selected, scale_factor,
                        message, truth_shapes, t_start)
    res.method_reason = why
    res.cost = _cost(objective, res.iterations)
    stopped = "no_step" if len(history) == 1 else ("stagnated" if message.startswith("stagnated") or
                                                     message.startswith("no parameter") else "max_iter")
    if message.startswith("stagnated") and history[-1].get("step", 1.0) == 0.0:
        converged = False          # no step was accepted: the loop stalled, it did not converge
    return _finalize(res, J0, st.J, converged, stopped, strict)


def _resolve_weights(data, weights, method, why):
    """(the weights argument as given or defaulted, mode weights (r,)). Default (None): the paper's
    unweighted modal force residuals when "auto" runs the sparse SB-EBE selection -- measured on V.D
    (missing members strain the high modes 8-9 most) and V.A random sensor draws, "none" found the
    members where "relative" (each mode by its relative eigenvalue error) missed them; an explicit
    method keeps the earlier default "relative"."""
    if weights is None:
        weights = "none" if why != "chosen by the caller" and method == "greedy" else "relative"
    return weights, _weights(data, "relative" if method in ("modal", "modal-greedy", "regions") else weights)


def _modal_weighting(data, weights_arg, method, why, shape_weight):
    """(use_std, shape_weight) of a modal-property fit. ``weights="std"`` whitens; "auto" ->
    "modal-greedy" with measured std whitens too (its BIC stop needs a chi-square); "auto" ->
    "modal" without a ``shape_weight`` uses :func:`~skfem_update.modal_fit.default_modal_weighting`
    (frequencies first); otherwise unit frequency weights and ``shape_weight`` (default 1)."""
    from .modal_fit import default_modal_weighting

    auto = why != "chosen by the caller"
    has_std = data.shape_std is not None and data.frequency_std is not None
    if isinstance(weights_arg, str) and weights_arg == "std":
        return True, 1.0 if shape_weight is None else shape_weight
    if auto and method == "modal" and shape_weight is None:
        return False, default_modal_weighting(data)
    if auto and has_std and (method == "modal-greedy" or shape_weight is None):
        return True, 1.0
    return False, 1.0 if shape_weight is None else shape_weight


def _finalize_modal(res, why, strict):
    """Status of a modal-property fit from its history (objective = squared residual norm)."""
    res.method_reason = why
    h = res.history
    obj0 = float(h[0]["residual"]) ** 2
    obj1 = float(h[-1]["residual"]) ** 2 if len(h) > 1 else obj0
    stopped = "max_iter" if "max_iter" in res.message else "stagnated"
    return _finalize(res, obj0, obj1, res.converged, stopped, strict)


def _progress_bar(progress, total, desc):
    """A tqdm bar when ``progress`` (None: only on a terminal); ``total`` None = open-ended."""
    import sys

    show = progress if progress is not None else bool(getattr(sys.stderr, "isatty", lambda: False)())
    if not show:
        return None
    try:
        from tqdm.auto import tqdm
    except ImportError:
        return None
    return tqdm(total=total, desc=desc, leave=False)


def _initial_state(ps, mass, data, rows, w2, weights, projection):
    """SB-EBE's objective and its state at x = 0, with each measured shape's scale fixed once
    (mass-normalized expansion; expansion is linear in the measured values and Q depends on Z
    only: rescale, do not redo). Returns (objective, state, scales, J0)."""
    r = data.n_modes
    obj = ModalForceResidual(ps, data, rows, mass, weights, scales=np.ones(r), projection=projection)
    st = obj.state(np.zeros(ps.size))
    scales = obj.scales
    M0 = st.model.M()
    for i in range(r):
        m = float(st.V[:, i] @ (M0 @ st.V[:, i]))
        scales[i] = 1.0 / np.sqrt(m) if m > 0 else 1.0 / max(np.linalg.norm(data.shapes[:, i]), 1e-300)
        st.V[:, i] *= scales[i]
        st.R[i] = st.R[i] * scales[i]
    st.J = float(sum((weights[i] * np.linalg.norm(st.R[i])) ** 2 for i in range(r)))
    return obj, st, scales, st.J


def _sbebe_loop(ctx, st, J0, history, max_iter, tol, zoom, shrink, bar):
    """The paper's staggered iterations: zoomed (or all) parameters, one bounded Gauss-Newton
    correction each (Eq. 25); returns (state, converged, message)."""
    ps, mass, w2, lo, hi = ctx["ps"], ctx["mass"], ctx["w2"], ctx["lo"], ctx["hi"]
    prev_dx, prev_set = None, np.zeros(0, dtype=np.int64)
    for it in range(1, max_iter + 1):
        t0 = time.perf_counter()
        subset = _zoom_set(ps, st, w2, mass, shrink, prev_dx, prev_set) if zoom else np.arange(ps.size)
        if subset.size:
            subset = subset[~_at_bound_pushing(ctx["objective"], st, subset, lo, hi)]
        t1 = time.perf_counter()
        st_new, dx_sub, info = _gn_step(ctx, st, subset)
        t2 = time.perf_counter()
        dx = np.zeros(ps.size)
        dx[subset] = dx_sub
        improvement = (st.J - st_new.J) / st.J if st.J > 0 else 0.0
        st = st_new
        history.append(dict(iteration=it, residual=np.sqrt(st.J), _x=st.x.copy(),
                            corrected=[ps.label(k) for k in subset],
                            seconds={"selection": t1 - t0, "correction": t2 - t1 - ctx["expansion_seconds"],
                                     "expansion": ctx["expansion_seconds"]},
                            step=float(np.max(np.abs(dx))) if dx.size else 0.0, rank=info))
        if bar is not None:
            bar.update(1)
        prev_dx, prev_set = dx, subset
        if st.J <= tol * J0:
            return st, True, "residual below tol * initial"
        if 0 <= improvement < tol and np.max(np.abs(dx), initial=0) < np.sqrt(tol):
            return st, True, "stagnated (no further decrease)"
    return st, False, f"max_iter={max_iter} reached; residual {np.sqrt(st.J):.3e} (initial {np.sqrt(J0):.3e})"


def _fix_scale(ctx, st):
    """The scale degeneracy: modal data fix (K, M) only up to a common factor. Report the
    representative in which the median element of a K-and-M scaling set is unchanged."""
    x = st.x
    scale_factor = 1.0
    for idx in ctx["scale_sets"]:
        c = float(np.median(1.0 + x[idx]))
        if c > 0 and abs(c - 1.0) > 1e-12:
            x = x.copy()
            x[idx] = (1.0 + x[idx]) / c - 1.0
            scale_factor = c
    if scale_factor != 1.0:
        st = ctx["objective"].state(x, want_Q=False)
    return st, x, scale_factor


def _sbebe_result(model, ps, data, rows, st, x, history, before, label, mass, selected, scale_factor, message,
                  truth_shapes, t_start):
    """The UpdateResult of the SB-EBE loops: pairing after, mass-normalized expanded shapes."""
    fa0, err0, mac0, pairs0, unp0 = before
    upd = st.model
    fa1, err1, mac1, pairs1, unp1 = _pair(upd, data, rows)
    _track_frequencies(history, ps, mass, data, rows)
    V = st.V.copy()
    Mu = upd.M()
    for i in range(data.n_modes):
        m = float(V[:, i] @ (Mu @ V[:, i]))
        if m > 0:
            V[:, i] /= np.sqrt(m)
    vals = ps.values(x)
    changes = {nm: vals[nm] / model.parameters[nm] - 1.0 for nm in ps.names}
    return UpdateResult(
        model=upd, initial_model=model, data=data, parameters=ps.names, changes=changes, x=x,
        labels=[ps.label(k) for k in range(ps.size)], history=history, expanded_shapes=V, sensor_dofs=rows,
        converged=False, iterations=len(history) - 1, seconds=time.perf_counter() - t_start,
        method=label, mass=mass,
        frequency_error_before=err0, frequency_error_after=err1, frequencies_before=fa0, frequencies_after=fa1,
        mac_before=mac0, mac_after=mac1, pairs_before=pairs0, pairs_after=pairs1, unpaired_before=unp0,
        unpaired_after=unp1, selected=[ps.label(k) for k in selected], scale_factor=scale_factor,
        message=message, truth_shapes=truth_shapes)


STATUSES = ("converged", "max_iter", "stagnated", "no_step", "worse_than_start")


def _finalize(res: UpdateResult, obj0: float, obj1: float, passed: bool, stopped: str, strict: bool):
    """Set ``res.status`` and ``res.converged`` from what the numbers show, and raise when ``strict``.

    ``passed``: the method's convergence test passed; ``stopped``: "max_iter" | "stagnated" |
    "no_step" otherwise. Whatever the method says, the status is "worse_than_start" when its
    objective rose, or when the independent check got worse: the largest paired flexible frequency
    error grew by more than 10 % (relative, plus 1e-4 absolute), or more measured modes are left
    unpaired. ``converged`` is True only for "converged", which also needs a decreased objective."""
    flex = res.data.frequencies_hz > 0
    e0 = np.abs(res.frequency_error_before[flex])
    e1 = np.abs(res.frequency_error_after[flex])
    m0 = float(np.nanmax(e0)) if e0.size and not np.all(np.isnan(e0)) else 0.0
    m1 = float(np.nanmax(e1)) if e1.size and not np.all(np.isnan(e1)) else 0.0
    worse_f = (np.isnan(e1).sum() > np.isnan(e0).sum()) or m1 > 1.1 * m0 + 1e-4
    worse_pairs = len(res.unpaired_after) > len(res.unpaired_before)
    if stopped == "no_step" or res.iterations == 0:
        status = "no_step"
    elif not np.isfinite(obj1) or obj1 > obj0 * (1 + 1e-12) or worse_f or worse_pairs:
        status = "worse_than_start"
        why = ("the objective rose" if not np.isfinite(obj1) or obj1 > obj0 * (1 + 1e-12) else
               f"the largest paired frequency error rose from {100 * m0:.3g} % to {100 * m1:.3g} %" if worse_f
               else f"{len(res.unpaired_after)} measured modes are unpaired after, {len(res.unpaired_before)} before")
        res.message = (res.message + "; " if res.message else "") + f"worse than the start: {why}"
    elif passed and obj1 < obj0:
        status = "converged"
    elif passed:
        status = "no_step"
    else:
        status = stopped
    res.status = status
    res.converged = status == "converged"
    if strict and not res.converged:
        raise UpdateNotConverged(f"update did not converge ({status}): {res.message}", result=res)
    return res


def _check_settings(max_iter, rcond, tol, max_step, shrink, shape_weight, max_terms):
    """Invalid settings are ValueErrors before any work is done."""
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 0:
        raise ValueError(f"max_iter must be an int >= 0, got {max_iter!r}")
    for name, v, lo_, hi_ in (("rcond", rcond, 0.0, 1.0), ("tol", tol, 0.0, 1.0), ("shrink", shrink, 0.0, 1.0)):
        if not isinstance(v, (int, float, np.floating, np.integer)) or not np.isfinite(v) or not lo_ <= v <= hi_:
            raise ValueError(f"{name} must be a finite number in [{lo_:g}, {hi_:g}], got {v!r}")
    if not 0 < shrink:
        raise ValueError(f"shrink must be in (0, 1], got {shrink}")
    for name, v in (("max_step", max_step), ("shape_weight", 1.0 if shape_weight is None else shape_weight)):
        if not isinstance(v, (int, float, np.floating, np.integer)) or not np.isfinite(v) or v <= 0:
            raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
    if max_terms is not None and (isinstance(max_terms, bool) or not isinstance(max_terms, (int, np.integer))
                                  or max_terms < 1):
        raise ValueError(f"max_terms must be an int >= 1 or None, got {max_terms!r}")


def _check_data_against(model, data, weights):
    """Data that cannot be fitted by this model are ValueErrors naming the problem."""
    if data.n_modes > model.ndofs:
        raise ValueError(f"{data.n_modes} measured modes but the model has only {model.ndofs} free DOF")
    if not np.any(data.frequencies_hz > 0):
        raise ValueError("every measured frequency is 0 Hz: rigid-body modes carry no information on "
                         "stiffness or mass")
    if isinstance(weights, np.ndarray) and not np.any(weights > 0):
        raise ValueError("all mode weights are 0: nothing would be fitted")


def _check_frequency_range(model, data, decades: float = 3.0):
    """A measured frequency three decades above every computed mode of the model pairs with nothing
    the update could reach: a units error (rad/s for Hz, kHz) or a corrupted value."""
    k = max(1, min(model.ndofs - 1 if model.ndofs > 1 else 1, data.n_modes + 4))
    try:
        f, _ = model.modes(k)
    except (np.linalg.LinAlgError, ValueError, RuntimeError):
        return
    top = float(np.max(f))
    bad = np.flatnonzero(data.frequencies_hz > 10.0 ** decades * max(top, 1e-300))
    if top > 0 and bad.size:
        raise ValueError(f"measured frequencies {data.frequencies_hz[bad].tolist()} Hz ({[data.names[i] for i in bad]}) "
                         f"are more than {10 ** decades:g} x the model's highest computed mode ({top:.4g} Hz, "
                         f"mode {k}): they pair with nothing (units? Hz, not rad/s)")


def _track_frequencies(history, ps, mass, data, rows, max_dofs: int = 3000):
    """Paired frequencies and relative errors per iteration ("frequencies_hz", "frequency_error"),
    from the parameters each iteration stored (small and medium models only: one eigen-solution
    per iteration). The stored parameter vectors are removed from the history."""
    track = ps.model.ndofs <= max_dofs
    for h in history:
        x = h.pop("_x", None)
        if track and x is not None:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                fa, err, *_ = _pair(ps.model_at(x, mass), data, rows)
            h["frequencies_hz"] = fa
            h["frequency_error"] = err


def _update_modal(model, data, ps, rows, lo, hi, mass, max_iter, tol, shape_weight, strict, t_start, before,
                  truth_shapes, progress, use_std=False, sparse=False, max_terms=None, scheduler=None):
    from .modal_fit import fit_modal_properties
    fa0, err0, mac0, pairs0, unp0 = before
    bar = None
    if progress:
        try:
            from tqdm.auto import tqdm
            bar = tqdm(total=max_iter, desc="update (modal)", leave=False)
        except ImportError:
            bar = None
    out = fit_modal_properties(ps, data, rows, lo, hi, mass, max_iter=max_iter, tol=tol,
                               shape_weight=shape_weight, bar=bar, use_std=use_std, sparse=sparse,
                               max_terms=max_terms, scheduler=scheduler)
    if bar is not None:
        bar.close()
    x, upd = out["x"], out["model"]
    fa1, err1, mac1, pairs1, unp1 = _pair(upd, data, rows)
    _track_frequencies(out["history"], ps, mass, data, rows)
    V = np.zeros((upd.ndofs, data.n_modes))
    V[:, data.frequencies_hz > 0] = out["shapes"]
    vals = ps.values(x)
    p_init = model.parameters
    changes = {nm: vals[nm] / p_init[nm] - 1.0 for nm in ps.names}
    res = UpdateResult(
        model=upd, initial_model=model, data=data, parameters=ps.names, changes=changes, x=x,
        labels=[ps.label(k) for k in range(ps.size)], history=out["history"], expanded_shapes=V,
        sensor_dofs=rows, converged=out["converged"], iterations=len(out["history"]) - 1,
        seconds=time.perf_counter() - t_start, method="modal" + (" (greedy)" if sparse else ""), mass=mass,
        frequency_error_before=err0, frequency_error_after=err1, frequencies_before=fa0, frequencies_after=fa1,
        mac_before=mac0, mac_after=mac1, pairs_before=pairs0, pairs_after=pairs1, unpaired_before=unp0,
        unpaired_after=unp1, message=out["message"], truth_shapes=truth_shapes, covariance=out["covariance"],
        selected=[ps.label(k) for k in out["selected"]])
    res.cost = _cost(out["objective"], res.iterations)
    if not res.converged and strict:
        raise UpdateNotConverged(f"update did not converge: {res.message}", result=res)
    return res


def _cost(objective, iterations: int) -> dict:
    """What the objective's evaluations and Jacobians cost: sparse factorizations (expansions,
    Nelson adjoints) and eigen-solutions, in total and per iteration (the pairings before and after
    the update add two eigen-solutions), and the evaluations taken from low-rank updates of kept
    factorizations instead (``low_rank``: the greedy selection's trials and round states)."""
    it = max(int(iterations), 1)
    return dict(iterations=int(iterations), factorizations=int(objective.n_factorizations),
                eigensolutions=int(objective.n_eigensolutions), low_rank=int(getattr(objective, "n_low_rank", 0)),
                factorizations_per_iteration=objective.n_factorizations / it,
                eigensolutions_per_iteration=objective.n_eigensolutions / it)


def _update_regions(model, data, ps, rows, lo, hi, mass, strict, t_start, before, truth_shapes, why, max_terms,
                    scheduler=None):
    """method="regions": see :mod:`skfem_update.localize`."""
    from .localize import connected_regions, localize_regions
    from .modal_fit import noise_weights

    fa0, err0, mac0, pairs0, unp0 = before
    # k: the pairing's number of modes, so that its eigen-solutions are reused
    prob = ModalPropertyResidual(ps, data, rows, mass, *noise_weights(data), k=min(model.ndofs - 1, data.n_modes + 4),
                                 scheduler=scheduler)
    history = [dict(iteration=0, residual=None, corrected=[], seconds={}, step=0.0)]
    out = localize_regions(prob, lo, hi, max_terms=max_terms, whitened=True, history=history)
    history[0]["residual"] = float(np.sqrt(out["cost0"]))
    for h in history:
        h.pop("_x", None)
    x = out["x"]
    upd = out["state"][1]
    fa1, err1, mac1, pairs1, unp1 = _pair(upd, data, rows)
    V = np.zeros((upd.ndofs, data.n_modes))
    V[:, data.frequencies_hz > 0] = out["state"][2]
    vals = ps.values(x)
    changes = {nm: vals[nm] / model.parameters[nm] - 1.0 for nm in ps.names}
    nm = ps.names[0]
    cost = dict(out["counters"], factorizations=prob.n_factorizations,
                eigensolutions=prob.n_eigensolutions, chi2_before=out["cost0"], chi2_after=out["cost"])
    res = UpdateResult(
        model=upd, initial_model=model, data=data, parameters=ps.names, changes=changes, x=x,
        labels=[ps.label(k) for k in range(ps.size)], history=history, expanded_shapes=V, sensor_dofs=rows,
        converged=True, iterations=len(history) - 1, seconds=time.perf_counter() - t_start,
        method="regions", method_reason=why, mass=mass, frequency_error_before=err0, frequency_error_after=err1,
        frequencies_before=fa0, frequencies_after=fa1, mac_before=mac0, mac_after=mac1, pairs_before=pairs0,
        pairs_after=pairs1, unpaired_before=unp0, unpaired_after=unp1, message=out["message"],
        truth_shapes=truth_shapes, selected=[f"region {k} (radius {out['dictionary'].radii[k]:.3g})"
                                             for k in out["regions"]],
        regions=connected_regions(model, changes[nm]), cost=cost)
    # converged only when the data are explained: the whitened misfit within its 99.9 % chi-square
    # quantile (measured std, or the assumed 0.1 % / 1 % noise); else the search stopped short
    from scipy.stats import chi2 as _chi2
    n_res = int(prob.flex.size * (1 + data.n_measured))
    crit = float(_chi2.ppf(0.999, n_res))
    explained = out["cost"] <= crit
    cost["chi2_critical"] = crit
    cost["noise"] = _noise_basis(data)
    if not explained:
        res.message += (f"; the misfit chi2 = {out['cost']:.4g} stays above its noise level {crit:.4g} "
                         f"({n_res} residuals): the regions found do not explain the data")
    elif cost["noise"] != "measured":
        # the stop and "explained" rest on an assumed noise level: say so (with exact data the
        # search could go further; with noisier data than assumed it may have fitted noise)
        res.message += (f"; explained within the {cost['noise']}: give frequency_std / shape_std of the "
                        "measurement for a stop at its real noise level")
    stopped = "no_step" if not out["regions"] else ("max_iter" if out["message"].startswith("max_terms")
                                                    else "stagnated")
    return _finalize(res, out["cost0"], out["cost"], bool(out["regions"]) and explained, stopped, strict)


def _noise_basis(data) -> str:
    """What the whitening of "regions" rests on: "measured" (both standard deviations given) or the
    assumed levels of :func:`skfem_update.modal_fit.noise_weights` for what is missing."""
    missing = [w for w, v in (("0.1 % frequency", data.frequency_std), ("1 % shape", data.shape_std)) if v is None]
    return "measured" if not missing else "assumed noise (" + ", ".join(missing) + ")"


def _at_bound_pushing(objective, st, subset, lo, hi):
    """Parameters sitting at a bound whose steepest-descent direction pushes further out."""
    x = st.x
    at_lo = x[subset] <= lo[subset] + 1e-14
    at_hi = x[subset] >= hi[subset] - 1e-14
    if not (at_lo.any() or at_hi.any()):
        return np.zeros(subset.size, dtype=bool)
    A, g = objective.system(st, subset)
    grad = A.T @ g                      # dJ/dx / 2
    return (at_lo & (grad > 0)) | (at_hi & (grad < 0))


def _zoom_set(ps, st, w2, mass, shrink, prev_dx, prev_set):
    """Paper Eq. 28-31 with Appendix B thresholds: DOF -> elements -> parameters."""
    # Eq. 28: modal force error per DOF (largest over modes of the weighted residual)
    ER = np.max(np.abs(np.column_stack([st.weights[i] * st.R[i] for i in range(len(st.R))])), axis=1)
    lR = appendix_b_threshold(ER, shrink)
    dofs = np.flatnonzero(ER >= lR)
    inc = ps.incidence(st.model)
    cand = np.flatnonzero(np.asarray(inc[:, dofs].sum(axis=1)).ravel() > 0)
    if cand.size == 0:
        return cand
    # Eq. 29-30: sum over modes of || d_k,i L v_i || times the previous correction
    Bs = ps.columns(st.model, st.V, w2, mass, cand)
    score = np.zeros(cand.size)
    for i, B in enumerate(Bs):
        score += st.weights[i] * np.sqrt(np.asarray(B.multiply(B).sum(axis=0)).ravel())
    if prev_dx is not None and prev_set.size:
        # the paper multiplies by |previous correction|, which is zero at the first iteration and
        # for parameters not corrected before: those keep factor 1; the others get
        # |dx_prev| / max |dx_prev| so that within an element the parameter that moved is preferred
        m = np.max(np.abs(prev_dx[prev_set]))
        was = np.isin(cand, prev_set)
        if m > 0:
            score[was] *= np.abs(prev_dx[cand[was]]) / m
    ld = appendix_b_threshold(score, shrink)
    return cand[score >= ld]


def _round_trials(ctx, st):
    """The low-rank trial evaluator at ``st`` (one factorization per mode), or None when it cannot
    apply: only matrix-group parameters, or an augmented matrix that needed regularization."""
    ps = ctx["ps"]
    if all(isinstance(st.model.groups[int(g)], MatrixGroup) for g in np.unique(ps.group_of)):
        return None
    try:
        return TrialObjectives(ctx["objective"], st)
    except ValueError:
        return None


def _state(ctx, x):
    """The SB-EBE state at ``x``: from low-rank updates of the round's base state when the greedy
    selection has one (``ctx["trials"]``, exact to a backward error of 1e-9, no factorization),
    else a new expansion of every mode."""
    fast = ctx.get("trials")
    if fast is not None:
        st = fast.state(x)
        if st is not None:
            return st
    return ctx["objective"].state(x)


def _gn_step(ctx, st, subset):
    """One bounded, damped Gauss-Newton correction of the parameters in ``subset`` (Eq. 25)."""
    ctx["expansion_seconds"] = 0.0
    if subset.size == 0:
        return st, np.zeros(0), 0
    dx, rank = _gn_direction(ctx, st, subset)
    x = st.x
    # backtracking on the true (re-expanded) objective; every trial's expansion time is booked
    t = 1.0
    ctx["expansion_seconds"] = 0.0
    for _ in range(12):
        xn = x.copy()
        xn[subset] += t * dx
        stn = _state(ctx, xn)
        ctx["expansion_seconds"] += stn.seconds
        if stn.J <= st.J or t < 1e-3:
            break
        t *= 0.5
    if stn.J > st.J:
        return st, np.zeros(subset.size), rank
    return stn, t * dx, rank


def _gn_direction(ctx, st, subset):
    """(dx, rank): the bounded Gauss-Newton correction of ``subset`` from the state's system
    (Eq. 25: truncated SVD, an active set on the bounds, at most ``max_step``)."""
    A, g = ctx["objective"].system(st, subset)
    lo, hi = ctx["lo"][subset], ctx["hi"][subset]
    x = st.x
    # scale degeneracy: when the subset holds a whole set of parameters that scale K and M
    # together, (1 + x) -> c (1 + x) leaves the modes unchanged and lets the residual shrink to
    # zero with everything (the collapse). Remove that direction from the step: A u = 0, so the
    # minimum-norm solution is orthogonal to u.
    for idx in ctx["scale_sets"]:
        pos = np.searchsorted(subset, idx)
        if pos.size and np.all(pos < subset.size) and np.array_equal(subset[np.minimum(pos, subset.size - 1)], idx):
            u = np.zeros(subset.size)
            u[pos] = 1.0 + x[idx]
            A = A - np.outer(A @ u, u) / (u @ u)
    free = np.ones(subset.size, dtype=bool)
    dx = np.zeros(subset.size)
    rank = 0
    for _ in range(3):   # active set on the bounds
        d, rank = tsvd_solve(A[:, free], g, ctx["rcond"])
        dx[:] = 0.0
        dx[free] = d
        xn = x[subset] + dx
        hit = (xn < lo) | (xn > hi)
        if not hit.any():
            break
        dx = np.clip(xn, lo, hi) - x[subset]
        # fix the clipped ones at the bound and re-solve the rest with them moved
        g = g + A[:, hit & free] @ dx[hit & free]
        free &= ~hit
        dx_fixed = dx.copy()
        d, rank = tsvd_solve(A[:, free], g, ctx["rcond"])
        dx = dx_fixed
        dx[free] = d
        xn = x[subset] + dx
        if not ((xn < lo) | (xn > hi)).any():
            break
    dx = np.clip(x[subset] + dx, lo, hi) - x[subset]
    big = np.max(np.abs(dx), initial=0)
    if big > ctx["max_step"]:
        dx *= ctx["max_step"] / big
    return dx, rank


def _greedy(ctx, st, J0, history, max_iter, tol, max_terms, bar):
    """Sparse selection on the modal force residuals: add the parameter with the largest
    linearized decrease (or a probed "member at its lower bound"), refit, swap; returns (state,
    selected parameters, converged, message).

    Cost: each round factorizes the augmented matrix of every mode once, at the round's start
    (:class:`~skfem_update.trials.TrialObjectives`); the states the round steps through (bound
    trials, candidate refits, line searches, swaps) move the parameters of a few elements and come
    from low-rank updates of those factorizations, exact to a backward error of 1e-9 (else a new
    expansion). The result is re-expanded once at the end. ``benchmarks/bench_cost.py``: V.A
    6,968 factorizations (211 per iteration) before, 64 (1.9) now, with the same selections."""
    ps = ctx["ps"]
    lam = ctx["data"].eigenvalues
    n_eq = int(sum(st.Q[i].shape[1] for i in range(len(lam)) if lam[i] > 0 and st.weights[i] > 0))
    max_terms = max_terms or max(1, n_eq // 2)
    fit = dict(J0=J0, max_iter=max_iter, tol=tol)
    S: list = []
    st.log = []
    message = f"max_terms={max_terms} parameters selected"
    while len(S) < max_terms:
        best = _best_addition(ctx, st, S, fit)
        if best is None:
            message = "no parameter can lower the residual further"
            break
        ks, stc = best
        ratio = stc.J / st.J if st.J > 0 else 0.0
        if ratio > 0.9 and S:
            message = (f"adding {', '.join(ps.label(q) for q in ks)} lowers the residual by only "
                       f"{100 * (1 - ratio):.1f} %: stop")
            break
        S, st = S + ks, stc
        if bar is not None:
            bar.update(1)
        S, st = _swap_pass(ctx, S, st, fit)
        if st.J <= tol * J0:
            message = "residual below tol * initial"
            break
    if ctx.pop("trials", None) is not None:      # the result from a fresh expansion, not from updates
        log = getattr(st, "log", [])
        st = ctx["objective"].state(st.x)
        st.log = log
    for it, h in enumerate(getattr(st, "log", []), start=1):
        history.append(dict(iteration=it, **h))
    return st, S, True, message


def _refit(ctx, st0, S_, fit):
    """Gauss-Newton on the parameters ``S_`` only (at most ``max_iter`` steps, until the decrease
    is below 0.1 %); the iterations are logged on the state."""
    ps = ctx["ps"]
    stc = st0
    sub = np.array(sorted(S_), dtype=np.int64)
    log = list(getattr(st0, "log", []))
    for _ in range(fit["max_iter"]):
        t0 = time.perf_counter()
        stn, dx, _ = _gn_step(ctx, stc, sub)
        log.append(dict(residual=np.sqrt(stn.J), corrected=[ps.label(k) for k in sub], _x=stn.x.copy(),
                        seconds={"correction": time.perf_counter() - t0 - ctx["expansion_seconds"],
                                 "expansion": ctx["expansion_seconds"]},
                        step=float(np.max(np.abs(dx), initial=0))))
        done = stn.J <= fit["tol"] * fit["J0"] or (stc.J - stn.J) <= 1e-3 * stc.J or \
            np.max(np.abs(dx), initial=0) < 1e-9
        stc = stn
        if done:
            break
    stc.log = log
    return stc


def _gains(ctx, st, S_):
    """Linearized decrease of the modal force misfit by each parameter, projected off ``S_``."""
    A, g = ctx["objective"].system(st, np.arange(ctx["ps"].size))
    return projected_gains(A, g, sorted(S_))


def _best_addition(ctx, st, S, fit, n_try: int = 3, n_probe: int = 12):
    """(parameters to add, refitted state) of the best of: the ``n_try`` best by linearized gain,
    each refitted; a probed "member(s) at the lower bound", refitted (:func:`_probe_bounds`). None
    when no parameter has a positive gain."""
    gain = _gains(ctx, st, S)
    order = [int(k) for k in np.argsort(gain)[::-1][:n_try] if gain[k] > 0]
    if not order:
        return None
    # the states of this round (candidate refits, probes, the swap pass after it) differ from st
    # in a few elements: low-rank updates of st's factorizations, one per mode (see _state)
    ctx["trials"] = _round_trials(ctx, st)
    best = None
    for k in order:
        stc = _refit(ctx, st, S + [k], fit)
        if best is None or stc.J < best[1].J:
            best = ([k], stc)
    # bound probing: a member that is missing (x at its lower bound, e.g. an area of 0) can be
    # invisible to the linearization at x = 0 (the residual drops only near the bound, where a
    # mechanism appears). Evaluate "these parameters at their lower bound" directly and refit
    # from the best.
    probe = _probe_bounds(ctx, st, S, gain, n_probe) if ctx["probe"] else None
    if probe is not None and probe[1].J < best[1].J:
        extra, stp = probe
        stp = _refit(ctx, stp, S + list(extra), fit)
        if stp.J < best[1].J:
            best = ([int(q) for q in extra], stp)
    return best


def _swap_pass(ctx, S, st, fit, n_try: int = 3):
    """Replace a selected parameter by a better one while that halves the misfit."""
    improved = True
    while improved and len(S) > 1:
        improved = False
        for s_ in _swap_screen(ctx, st, S):
            rest = [q for q in S if q != s_]
            x_rest = st.x.copy()
            x_rest[s_] = 0.0
            st_rest = _state(ctx, x_rest)
            st_rest.log = st.log
            st_rest = _refit(ctx, st_rest, rest, fit)
            gr = _gains(ctx, st_rest, rest)
            for k2 in np.argsort(gr)[::-1][:n_try]:
                if k2 == s_ or gr[k2] <= 0:
                    continue
                stc = _refit(ctx, st_rest, rest + [int(k2)], fit)
                if stc.J < 0.5 * st.J:
                    S, st, improved = rest + [int(k2)], stc, True
                    break
            if improved:
                break
    return S, st


def _swap_screen(ctx, st, S, slack: float = 0.75) -> list:
    """The members ``s`` of ``S`` (in order) worth a swap: on the linearization at ``st`` (no
    factorization), taking ``s`` back to 0 and refitting the rest plus the best other parameter
    predicts a misfit below ``slack`` J. Each is then tried on the real objective (a new state and
    refits: the whole cost of the swap pass, so only promising ones are tried). Measured on 43
    cases (V.A, V.C and V.D 10 random draws each, V.D also at 1 % noise, V.B, V.D's EfI and moved
    sensors): the same swaps and results as trying every member; the accepted swaps were
    predicted at 0.0001-0.38 J."""
    A, g = ctx["objective"].system(st, np.arange(ctx["ps"].size))
    J = float(g @ g)
    n0 = np.einsum("ij,ij->j", A, A)
    out = []
    for s_ in S:
        rest = [q for q in S if q != s_]
        gs = g - A[:, s_] * st.x[s_]
        Ap = A
        if rest:
            Qr, _ = np.linalg.qr(A[:, rest])
            gs = gs - Qr @ (Qr.T @ gs)
            Ap = A - Qr @ (Qr.T @ A)
        nrm = np.einsum("ij,ij->j", Ap, Ap)
        ok = nrm > 1e-10 * n0                 # a column (numerically) inside span(rest) explains nothing new
        ok[S] = False
        gain = np.where(ok, (Ap.T @ gs) ** 2 / np.where(ok, nrm, 1.0), 0.0)
        if float(gs @ gs) - float(np.max(gain, initial=0.0)) < slack * J:
            out.append(s_)
    return out


def _probe_bounds(ctx, st, S, gain, n_probe, exhaustive: int = 200, n_pair: int = 10):
    """Best state among 'candidate (or pair of candidates) at its lower bound'; None if none.

    A member whose loss creates a mechanism (V.D: both diagonals of a bay) is invisible to the
    linearization at the intact state: measured on V.D random 6-DOF draws, the linearized gain
    ranked members 44/45 10th-35th of 51, while the *evaluated* single removals ranked them in the
    top 5 in every draw. So: at the first selection (nothing selected yet) and with at most
    ``exhaustive`` candidates every single removal is evaluated, else the ``n_probe`` best by
    gain; then every pair among the ``n_pair`` best singles (by the evaluated objective; a
    mechanism needs two members of one panel, which need not share a node) and the pairs sharing
    DOF among the best by gain.

    The trials are evaluated exactly by low-rank updates of one factorization per mode
    (:class:`~skfem_update.trials.TrialObjectives`); only those it declines are new expansions.
    Each used to be a new expansion of every mode: on V.A that was 59 % of the selection's
    factorizations (6,968 -> 3,224 with the same result; ``benchmarks/bench_cost.py``)."""
    ps = ctx["ps"]
    lo = ctx["lo"]
    ok = [k for k in range(ps.size) if np.isfinite(lo[k]) and lo[k] < 0 and k not in S]
    by_gain = [int(k) for k in np.argsort(gain)[::-1] if gain[k] > 0 and int(k) in set(ok)][:n_probe]
    singles = ok if len(ok) <= exhaustive and not S else by_gain
    if not singles:
        return None

    def at_lower(t, fresh=False):             # a new expansion (no low-rank route), or the chosen trial
        x = st.x.copy()
        x[list(t)] = lo[list(t)]
        try:
            return _state(ctx, x) if fresh else ctx["objective"].state(x, want_Q=False)
        except (ValueError, RuntimeError):
            return None

    fast = ctx.get("trials")
    if fast is None or fast.st is not st:
        fast = _round_trials(ctx, st)

    def costs(ts):                            # J of each trial: low-rank updates, else a new state
        J = fast.costs(ts, np.where(np.isfinite(lo), lo, 0.0)) if fast is not None else np.full(len(ts), np.nan)
        for j in np.flatnonzero(np.isnan(J)):
            s_ = at_lower(ts[j])
            J[j] = np.inf if s_ is None else s_.J
        return dict(zip(ts, J))

    done = costs([(k,) for k in singles])
    ranked = sorted((J, t[0]) for t, J in done.items() if np.isfinite(J))
    top = [k for _, k in ranked[:n_pair]]
    pairs = {tuple(sorted((a, b))) for i, a in enumerate(top) for b in top[i + 1:]}
    if by_gain:
        inc = ps.incidence(st.model).tocsr()
        shared = (inc[by_gain] @ inc[by_gain].T).toarray() > 0
        pairs |= {tuple(sorted((by_gain[a], by_gain[b]))) for a in range(len(by_gain))
                  for b in range(a + 1, len(by_gain)) if shared[a, b]}
    done.update(costs(sorted(pairs)))
    best = min(((t, J) for t, J in done.items() if np.isfinite(J)), key=lambda q: q[1], default=None)
    if best is None or best[1] >= st.J:
        return None
    chosen = at_lower(best[0], fresh=True)
    return None if chosen is None else (best[0], chosen)
