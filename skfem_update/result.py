"""The outcome of an update: :class:`UpdateResult`, built by one function, :func:`make_result`.

Every method hands :func:`make_result` what it found (the updated model, the relative changes ``x``,
its history and shapes); the pairing of the measured modes before and after, the per-element
changes, labels and timing are filled in here, the same way for every method. The status is set
afterwards by :func:`skfem_update.status.finish`.
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .correlation import MODE_MARGIN, modes_needed, pair_modes
from .data.modal import ModalData
from .model.parametric import ParametricModel

if TYPE_CHECKING:
    from .objective import Objective
    from .parameters import ParameterSpace
    from .problem import UpdateProblem

__all__ = ["UpdateResult", "Comparison", "make_result", "pair_with_model", "track_frequencies", "cost_of"]


def _jsonable(v):
    """Plain JSON values of a nested dict / list / numpy structure."""
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating,)):
        return float(v)
    return v


@dataclass(frozen=True)
class Comparison:
    """Measured modes against a model's.

    frequencies, errors : (r,)
        Paired analytical frequencies (Hz) and relative errors (NaN where unpaired).
    mac : (r, r)
        MAC of each measured mode (rows) with each paired analytical one; the diagonal holds each
        pair's (subspace) MAC.
    pairs, unpaired : list
        (measured, analytical) index pairs; measured modes with no partner.
    shape_residual : (r,)
        ||s_i - V_G c|| / ||s_i||: the measured sensor shape against the best combination of its
        partner's subspace (one mode, or a repeated / rigid cluster), NaN where unpaired. Computed
        from the residual vector, not from 1 - MAC, so it stays accurate down to round-off.
    model_frequencies : (k,)
        Every frequency of the model that was computed for the pairing.
    """

    frequencies: np.ndarray
    errors: np.ndarray
    mac: np.ndarray
    pairs: list
    unpaired: list
    shape_residual: np.ndarray = None
    model_frequencies: np.ndarray = None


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
    before: Comparison
    after: Comparison
    selected: list = field(default_factory=list)
    scale_factor: float = 1.0
    message: str = ""
    truth_shapes: np.ndarray | None = None
    covariance: np.ndarray | None = None
    regions: list = field(default_factory=list)
    cost: dict = field(default_factory=dict)
    method_reason: str = ""
    status: str = ""
    status_reason: str = ""
    identifiability: dict = field(default_factory=dict)

    # the measured modes against the initial (before) and the updated (after) model
    frequency_error_before = property(lambda self: self.before.errors)
    frequency_error_after = property(lambda self: self.after.errors)
    frequencies_before = property(lambda self: self.before.frequencies)
    frequencies_after = property(lambda self: self.after.frequencies)
    mac_before = property(lambda self: self.before.mac)
    mac_after = property(lambda self: self.after.mac)
    pairs_before = property(lambda self: self.before.pairs)
    pairs_after = property(lambda self: self.after.pairs)
    unpaired_before = property(lambda self: self.before.unpaired)
    unpaired_after = property(lambda self: self.after.unpaired)

    def __repr__(self) -> str:
        s = self.summary_line()
        return f"<UpdateResult {s}>"

    def summary_line(self) -> str:
        """One line: method, status, iterations, the largest paired frequency error before and after."""
        flex = self.data.frequencies_hz > 0
        e0 = np.abs(self.frequency_error_before[flex])
        e1 = np.abs(self.frequency_error_after[flex])
        f = lambda e: "n/a" if not e.size or np.all(np.isnan(e)) else f"{100 * np.nanmax(e):.3g} %"
        return (f"method={self.method!r} status={self.status!r} iterations={self.iterations} "
                f"max frequency error {f(e0)} -> {f(e1)} ({len(self.parameters)} parameter names, "
                f"{self.x.size} values)")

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
            "status_reason": self.status_reason,
            "identifiability": _jsonable(self.identifiability),
            "message": self.message,
            "seconds": float(self.seconds),
            "measured_frequencies_hz": fl(self.data.frequencies_hz),
            "frequencies_before_hz": fl(self.frequencies_before),
            "frequencies_after_hz": fl(self.frequencies_after),
            "frequency_error_before": fl(self.frequency_error_before),
            "frequency_error_after": fl(self.frequency_error_after),
            "max_frequency_error_before": _max_paired(self.frequency_error_before, flex),
            "max_frequency_error_after": _max_paired(self.frequency_error_after, flex),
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
                         "centroid": fl(g["centroid"]), **({"parameter": str(g["parameter"])} if "parameter" in g
                                                           else {})} for g in self.regions],
            "cost": {k: (v if isinstance(v, str) else float(v) if isinstance(v, float) else int(v))
                     for k, v in self.cost.items()},
        }


def _max_paired(errors: np.ndarray, flex: np.ndarray) -> float | None:
    """The largest |error| of the paired flexible measured modes (an unpaired mode's error is NaN and
    is listed in ``unpaired_measured_*``); 0.0 without flexible modes, None when none is paired."""
    e = np.abs(np.asarray(errors, dtype=float)[flex])
    if e.size == 0:
        return 0.0
    e = e[np.isfinite(e)]
    return float(np.max(e)) if e.size else None


def pair_with_model(model: ParametricModel, data: ModalData, rows: np.ndarray, mac_min: float = 0.3,
                    extra: int = MODE_MARGIN, strict: bool = False) -> Comparison:
    """Pair measured modes with analytical ones (:func:`skfem_update.correlation.pair_modes`: MAC at
    the sensors, one-to-one, rigid and repeated modes by subspace).

    Enough analytical modes are computed for the pairing to be meaningful: ``r + extra`` plus every
    zero-frequency mode beyond the measured rigid ones (a model with a mechanism, e.g. a truss with
    members removed, has more zero modes than the data; each would otherwise take the place of a
    flexible mode), and at least up to 1.1 x the highest measured frequency (measured modes need
    not be the lowest ones). Returns a :class:`Comparison`; a failed eigen-solution gives NaN frequencies
    with a warning, or (``strict``) its error."""
    r = data.n_modes
    n_rigid_m = int(np.sum(data.frequencies_hz == 0))
    kmax = modes_needed(model.n_finite_modes, model.n_finite_modes, 0)      # every mode the solver can give
    k = modes_needed(r, model.n_finite_modes, extra)
    try:
        while True:
            f, V = model.modes(k)
            n_zero = int(np.sum(f < 1e-6 * max(1.0, float(f.max()))))
            need = modes_needed(r, model.n_finite_modes, extra + max(0, n_zero - n_rigid_m))
            if f.max() < 1.1 * float(data.frequencies_hz.max()):
                need = max(need, min(kmax, 2 * k))      # measured modes above the computed ones (e.g. V.D's 8 and 9)
            if need <= k or k >= kmax:
                break
            k = need
    except (np.linalg.LinAlgError, ValueError, RuntimeError) as e:
        if strict:
            raise
        warnings.warn(f"eigen-solution of the model failed ({e}); frequencies reported as NaN", stacklevel=3)
        nan = np.full(r, np.nan)
        return Comparison(nan, nan, np.zeros((r, r)), [], list(range(r)), nan, np.zeros(0))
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
    rs = np.full(r, np.nan)
    for (i, _), g in zip(p.pairs, p.groups):
        A = Va[:, list(g)]
        b = data.shapes[:, i]
        c = np.linalg.lstsq(A, b, rcond=None)[0]
        rs[i] = float(np.linalg.norm(b - A @ c)) / max(float(np.linalg.norm(b)), 1e-300)
    return Comparison(fa, err, macm, [tuple(q) for q in p.pairs], sorted(p.unpaired_measured), rs, f)


def track_frequencies(history: list[dict], ps: ParameterSpace, mass: bool, data: ModalData, rows: np.ndarray,
                      max_dofs: int = 3000) -> None:
    """Paired frequencies and relative errors per iteration ("frequencies_hz", "frequency_error"),
    from the parameters each iteration stored (small and medium models only: one eigen-solution
    per iteration). The stored parameter vectors are removed from the history."""
    track = ps.model.ndofs <= max_dofs
    for h in history:
        x = h.pop("_x", None)
        if track and x is not None:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                c = pair_with_model(ps.model_at(x, mass), data, rows)
            h["frequencies_hz"] = c.frequencies
            h["frequency_error"] = c.errors


def cost_of(objective: Objective, iterations: int) -> dict[str, float]:
    """What the objective's evaluations and Jacobians cost: sparse factorizations (expansions,
    Nelson adjoints) and eigen-solutions, in total and per iteration (the pairings before and after
    the update add two eigen-solutions), and the evaluations taken from low-rank updates of kept
    factorizations instead (``low_rank``: the greedy selection's trials and round states)."""
    it = max(int(iterations), 1)
    return dict(iterations=int(iterations), factorizations=int(objective.n_factorizations),
                eigensolutions=int(objective.n_eigensolutions), low_rank=int(getattr(objective, "n_low_rank", 0)),
                factorizations_per_iteration=objective.n_factorizations / it,
                eigensolutions_per_iteration=objective.n_eigensolutions / it)


def make_result(problem: UpdateProblem, model: ParametricModel, x: np.ndarray, history: list[dict],
                shapes: np.ndarray, method: str, message: str, **extra: Any) -> UpdateResult:
    """The :class:`UpdateResult` of ``problem`` (:class:`skfem_update.problem.UpdateProblem`) at the
    updated ``model`` with relative changes ``x``: pairs the measured modes with the updated model,
    tracks the frequencies of each iteration (small models), and fills in changes and labels.
    ``extra``: the optional fields (``selected``, ``scale_factor``, ``covariance``, ``regions``,
    ``cost``)."""
    ps, data = problem.space, problem.data
    before = problem.before
    after = pair_with_model(model, data, problem.rows)
    track_frequencies(history, ps, problem.mass, data, problem.rows)
    vals = ps.values(x)
    changes = {nm: vals[nm] / problem.model.parameters[nm] - 1.0 for nm in ps.names}
    return UpdateResult(
        model=model, initial_model=problem.model, data=data, parameters=ps.names, changes=changes, x=x,
        labels=[ps.label(k) for k in range(ps.size)], history=history, expanded_shapes=shapes,
        sensor_dofs=problem.rows, converged=False, iterations=len(history) - 1,
        seconds=time.perf_counter() - problem.t_start, method=method, mass=problem.mass,
        before=before, after=after, message=message, truth_shapes=problem.truth_shapes,
        method_reason=problem.why, **extra)
