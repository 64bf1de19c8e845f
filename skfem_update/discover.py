"""Missing-effect discovery: find, name and add what a model lacks (DESIGN.md, "Missing-effect discovery").

:func:`discover` sees only the analytical model and the measured :class:`~skfem_update.ModalData`:

1. **correlate** -- pair measured and analytical modes by MAC and form a noise-weighted misfit
   ``chi2 = sum_i (df_i / (f_i s_f))^2 + sum_i sum_j ((s_ji - c_i v_ji) / s_ji^std)^2`` over the
   flexible measured modes (frequency term plus the weighted least-squares shape residual after
   the best scale ``c_i``). Standard deviations come from the data (``frequency_std``,
   ``shape_std``) or, when the data carry none, from ``frequency_tol`` and ``shape_tol``. If
   ``chi2`` is within the 99.9 % quantile of a chi-square distribution with one degree of
   freedom per observation and no frequency error exceeds the Bonferroni-corrected normal
   quantile (one strongly shifted mode is not diluted by many well-fitting observations), the
   noise explains the gap: "no missing effect".
2. **localize** -- expand the measured shapes on the analytical model (paper Eq. 15, through
   :func:`skfem_update.update` with ``max_iter=0``) and rank nodes by the modal force residual
   ``Z_i v_i / w_i^2`` at their DOF (one weight per mode as in the updater).
3. **explain** -- a library of one-parameter (or zero-parameter) effects at the supports and at
   the ``n_locations`` nodes of largest residual and the elements attached to them:

   ``support_spring``  a fixed DOF released and held by a grounded spring k (fit log k)
   ``ground_spring``   a grounded spring at a free DOF (fit log k)
   ``added_mass``      a lumped point mass at a node, all translations (fit log m)
   ``stiffness_change`` one element's E times a factor in [0, 3]
   ``mass_change``     one element's rho times a factor in [0, 5]
   ``missing_member``  one element removed (A = 0, and I = 0 for frames; no parameter); skipped
                       where the removal creates a mechanism

   Each strength is fitted by a 1-D search (grid, then bounded Brent) on ``chi2``; candidates
   are ranked by ``BIC = chi2 + n_params ln(n_obs)``. The winner must beat the analytical model
   by ``min_evidence`` in BIC, else the report says no effect was found.
4. **name** the winner in words with location and magnitude, 5. **add** it to the model as a new
   parameter (a spring or mass group, or the element's own parameter) and update it with
   :func:`skfem_update.update` (``method="modal"``: frequencies + shapes), 6. report the gap before/after.

Units in the descriptions follow the project's convention (inch, lbf, s) unless ``units`` says
otherwise.
"""
from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment, minimize_scalar
from scipy.stats import chi2 as _chi2
from scipy.stats import norm as _norm

from .data import ModalData
from .model import ParametricModel
from .skeletal import mass_group, spring_group

__all__ = ["discover", "DiscoveryReport", "Effect", "KINDS"]

KINDS = ("support_spring", "ground_spring", "added_mass", "stiffness_change", "mass_change", "missing_member")
_N_PARAMS = {"support_spring": 1, "ground_spring": 1, "added_mass": 1, "stiffness_change": 1,
             "mass_change": 1, "missing_member": 0}


# ------------------------------------------------------------------ results
@dataclass(frozen=True)
class Effect:
    """A named missing effect.

    Attributes
    ----------
    kind : str
        One of :data:`KINDS`.
    location : tuple
        ``(node, dof_name)`` for springs, ``(node,)`` for a mass, ``(element,)`` for element effects
        (0-based indices, as everywhere in the API; ``description`` numbers elements from 1, as the
        reports and the paper do: element k is row k-1).
    magnitude : float
        Spring stiffness, point mass, or relative change of the element parameter (-1 = removed).
    units : str
        Units of ``magnitude`` (e.g. ``"lbf in/rad"``, ``"relative change of E"``).
    description : str
        The effect in plain words.
    score : float
        Share of the initial misfit (chi2) explained by the updated model, in [0, 1].
    parameter : str
        Name of the parameter that carries the effect in ``DiscoveryReport.updated_model``.
    runner_up : tuple of dict
        The next candidates (kind, location, bic, explained).
    """

    kind: str
    location: tuple
    magnitude: float
    units: str
    description: str
    score: float
    parameter: str = ""
    runner_up: tuple = ()

    def summary(self) -> dict:
        """JSON-ready dict of the effect."""
        d = dataclasses.asdict(self)
        d["location"] = list(self.location)
        d["runner_up"] = [dict(r) for r in self.runner_up]
        return d


@dataclass(frozen=True)
class DiscoveryReport:
    """Outcome of :func:`discover`.

    ``effect`` is None when the data agree with the model within noise (or no candidate explains
    the gap); then ``updated_model`` is the analytical model and ``update_result`` its
    correlation (an update with no iteration). Attributes not found here are looked up on
    ``update_result`` (so :func:`skfem_update.report` can draw either case).

    Attributes
    ----------
    effect : Effect or None
    updated_model : ParametricModel
    update_result : UpdateResult
        The update of the model with the effect added. Its ``*_before`` fields describe the
        original analytical model (the whole gap).
    candidates : tuple of dict
        Every scored candidate: kind, location, n_params, strength, chi2, bic, explained, and for
        the near-ties the held-out modes check: ``heldout`` (sum of the predicted chi2 of each
        flexible mode left out of the fit), ``heldout_chi2_per_mode``, ``heldout_frequency_error``
        (relative, per mode), ``heldout_strength`` (refitted without that mode); ``None`` where not
        tested. The winner first, then by BIC; rows of a further effect's screening carry
        ``effect`` = 2, ...
    node_residuals : ndarray (nnodes,)
        Localization: modal force residual per node (largest first gives the candidate nodes).
    chi2_before, chi2_after, chi2_critical : float
        Misfit of the analytical and the updated model, and the no-effect threshold.
    n_observations : int
    message : str
    effects : tuple of Effect
        Every effect added, in order (``effect`` is the first, the main one); empty when none.
    fixed_dof_sensors : tuple of dict
        Sensors on DOF the analytical model fixes: ``dof``, ``max_relative_motion`` (largest
        |reading| over the modes relative to the mode's largest entry), ``max_sigma`` (in
        standard deviations) and ``moving`` (beyond the noise: evidence that the support moves).
        They stay in the misfit (the fixed DOF predicts 0) and are left out of the expansion.
    """

    effect: Effect | None
    updated_model: ParametricModel
    update_result: object
    candidates: tuple
    node_residuals: np.ndarray
    chi2_before: float
    chi2_after: float
    chi2_critical: float
    n_observations: int
    message: str = ""
    effects: tuple = ()
    fixed_dof_sensors: tuple = ()

    def __getattr__(self, name):
        # only called when normal lookup fails: delegate to the update result (reports)
        if name.startswith("__") or name == "update_result":
            raise AttributeError(name)
        return getattr(object.__getattribute__(self, "update_result"), name)

    def summary(self) -> dict:
        """The update summary plus ``effect`` (words), ``effect_details``, ``candidates`` and the misfits."""
        s = dict(self.update_result.summary())
        s["effect"] = self.effect.description if self.effect is not None else "no missing effect"
        s["effect_details"] = None if self.effect is None else self.effect.summary()
        s["effects"] = [e.description for e in self.effects]
        s["effects_details"] = [e.summary() for e in self.effects]
        s["fixed_dof_sensors"] = [dict(f) for f in self.fixed_dof_sensors]
        s["candidates"] = [_jsonable_row(c) for c in self.candidates]
        s["chi2_before"] = float(self.chi2_before)
        s["chi2_after"] = float(self.chi2_after)
        s["chi2_critical"] = float(self.chi2_critical)
        s["n_observations"] = int(self.n_observations)
        s["discovery_message"] = self.message
        return s


def _jsonable_row(c):
    return {k: (list(v) if isinstance(v, tuple) else float(v) if isinstance(v, (np.floating, float)) else v)
            for k, v in c.items()}


# ------------------------------------------------------------------ misfit
class _Misfit:
    """Noise-weighted frequency + shape misfit of a model against the flexible measured modes."""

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

    def rows(self, model: ParametricModel) -> np.ndarray:
        """Free-DOF index of each sensor in ``model``; -1 where the model fixes the sensor's DOF
        (the model predicts no motion there)."""
        out = np.empty(len(self.data.dofs), dtype=np.int64)
        for j, d in enumerate(self.data.dofs):
            if isinstance(d, tuple):
                fj = model.full_dof(*d)
                out[j] = -1 if model.fixed[fj] else model.full2free[fj]
            else:
                if not 0 <= d < model.ndofs:
                    raise ValueError(f"measured DOF index {d} is outside the model's {model.ndofs} free DOF")
                out[j] = d
        return out

    def per_mode(self, model: ParametricModel):
        """(chi2 contribution, relative frequency error, MAC) of each flexible measured mode."""
        rows = self.rows(model)
        r = self.flex.size
        k = min(model.ndofs, r + self.n_rigid_data + 6 + 3)
        f, V = model.modes(k)
        el = np.flatnonzero(f > 1e-6 * max(1.0, float(f.max())))
        Va = np.where((rows >= 0)[:, None], V[np.maximum(rows, 0)][:, el], 0.0)
        num = (self.S.T @ Va) ** 2
        den = np.outer(np.einsum("ij,ij->j", self.S, self.S), np.einsum("ij,ij->j", Va, Va))
        mac = num / np.where(den > 0, den, 1.0)
        ri, ci = linear_sum_assignment(-mac)
        chi = np.full(r, 1e12)                               # an unpaired mode costs "infinitely" much
        ferr = np.full(r, np.nan)
        macs = np.zeros(r)
        for i, j in zip(ri, ci):
            fa = f[el[j]]
            ferr[i] = (fa - self.fm[i]) / self.fm[i]
            w = 1.0 / self.ss[:, i] ** 2
            v = Va[:, j]
            s = self.S[:, i]
            c = float(np.sum(w * s * v) / max(np.sum(w * v * v), 1e-300))
            chi[i] = (ferr[i] / self.sf[i]) ** 2 + float(np.sum(w * (s - c * v) ** 2))
            macs[i] = mac[i, j]
        return chi, ferr, macs

    def __call__(self, model: ParametricModel, detail: bool = False):
        chi, ferr, macs = self.per_mode(model)
        total = float(np.sum(chi))
        if detail:
            return total, ferr, macs
        return total


# ------------------------------------------------------------------ candidates
@dataclass(frozen=True)
class _Candidate:
    kind: str
    location: tuple
    build: Callable          # strength variable -> model
    lo: float = 0.0
    hi: float = 0.0
    log_ref: float | None = None   # strength = log_ref * 10**s (None: linear factor)
    param: str = ""                # new parameter of spring / mass candidates

    @property
    def n_params(self):
        return _N_PARAMS[self.kind]

    def value(self, s):
        return float(self.log_ref * 10.0 ** s) if self.log_ref is not None else float(s)


def _full_diag(model: ParametricModel, which: str) -> np.ndarray:
    d = np.zeros(model.ndofs_full)
    for g in model.groups:
        r, c, v = g.coo(which)
        on = r == c
        np.add.at(d, r[on], v[on])
    return d


def _main_params(model):
    return model.groups[0].params


def _n_zero(model, k=8):
    f, _ = model.modes(min(k, model.ndofs))
    return int(np.sum(f < 1e-6 * max(1.0, float(f.max()))))


def _library(model: ParametricModel, nodes: Sequence[int], kinds: Sequence[str], suffix: str = "",
             first: Sequence[int] = ()) -> list:
    """Candidates at the support DOF and at ``nodes`` (and the elements attached to them).

    ``suffix`` makes the new group and parameter names unique (second effect); support DOF in
    ``first`` (full indices: fixed DOF that carry a moving sensor) come first."""
    kname, mname = "k_discovered" + suffix, "m_discovered" + suffix
    sname, gname = "discovered_spring" + suffix, "discovered_mass" + suffix
    Kd = _full_diag(model, "K")
    out = []
    names = model.dof_names
    trans = [d for d in names if d.startswith("u")]
    params = _main_params(model)
    if "support_spring" in kinds:
        fixed = [int(j) for j in np.flatnonzero(model.fixed)]
        for j in [j for j in first if j in fixed] + [j for j in fixed if j not in first]:
            node, k = np.argwhere(model.dof_table == j)[0]
            lab = (int(node), names[int(k)])
            ref = Kd[j] if Kd[j] > 0 else 1.0
            base = model.with_released([lab])

            def build(kval, base=base, j=j):
                return base.with_group(spring_group(sname, [j], k=kval, param=kname))
            out.append(_Candidate("support_spring", lab, build, -4.0, 4.0, ref, kname))
    total = model.total_mass()
    mref = total / max(model.nnodes, 1)
    cells = np.asarray(model.cells) if model.cells is not None else None
    elements = []
    for node in nodes:
        node = int(node)
        if "added_mass" in kinds:
            dofs = [model.full_dof(node, d) for d in trans]

            def build(m, dofs=dofs):
                return model.with_group(mass_group(gname, [dofs], m, param=mname))
            out.append(_Candidate("added_mass", (node,), build, -3.0, 1.5, mref, mname))
        if "ground_spring" in kinds:
            for d in names:
                j = model.full_dof(node, d)
                if model.fixed[j]:
                    continue
                ref = Kd[j] if Kd[j] > 0 else 1.0

                def build(kval, j=j):
                    return model.with_group(spring_group(sname, [j], k=kval, param=kname))
                out.append(_Candidate("ground_spring", (node, d), build, -4.0, 0.5, ref, kname))
        if cells is not None and model.cell_type == "line":
            elements += [int(e) for e in np.flatnonzero((cells == node).any(axis=1))]
    elements = list(dict.fromkeys(elements))
    for e in elements:
        if "stiffness_change" in kinds and "E" in params:
            def build(c, e=e):
                E = params["E"].copy()
                E[e] *= c
                return model.with_parameters(E=E, stiffness_only=True)
            out.append(_Candidate("stiffness_change", (e,), build, 0.0, 3.0))
        if "mass_change" in kinds and "rho" in params:
            def build(c, e=e):
                rho = params["rho"].copy()
                rho[e] *= c
                return model.with_parameters(rho=rho)
            out.append(_Candidate("mass_change", (e,), build, 0.0, 5.0))
        if "missing_member" in kinds and "A" in params:
            def build(_c=None, e=e):
                kw = {}
                for p in ("A", "I", "Iy", "Iz"):
                    if p in params:
                        v = params[p].copy()
                        v[e] = 0.0
                        kw[p] = v
                return model.with_parameters(**kw)
            out.append(_Candidate("missing_member", (e,), build))
    return out


def _var(cand: _Candidate, value: float) -> float:
    """Search variable of a strength value (inverse of :meth:`_Candidate.value`)."""
    return float(np.log10(value / cand.log_ref)) if cand.log_ref is not None else float(value)


def _fit(cand: _Candidate, misfit: _Misfit, n_grid: int = 9):
    """Best strength of one candidate: (chi2, strength value)."""
    def J(s):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                return float(misfit(cand.build(cand.value(s))))
        except (ValueError, RuntimeError, np.linalg.LinAlgError, ArithmeticError):
            return np.inf

    if cand.n_params == 0:
        return J(0.0), 0.0
    grid = np.linspace(cand.lo, cand.hi, n_grid)
    vals = np.array([J(s) for s in grid])
    if not np.any(np.isfinite(vals)):
        return np.inf, np.nan
    b = int(np.nanargmin(np.where(np.isfinite(vals), vals, np.nan)))
    a, c = grid[max(b - 1, 0)], grid[min(b + 1, n_grid - 1)]
    xatol = 1e-4 * (cand.hi - cand.lo)
    r = minimize_scalar(J, bounds=(a, c), method="bounded", options={"xatol": xatol, "maxiter": 40})
    s, Js = (float(r.x), float(r.fun)) if r.fun <= vals[b] else (float(grid[b]), float(vals[b]))
    return Js, cand.value(s)


# ------------------------------------------------------------------ localization
def _node_residuals(model: ParametricModel, res) -> np.ndarray:
    """Modal force residual per node, from the expanded shapes of an update result."""
    K, M = model.K(), model.M()
    lam = res.data.eigenvalues
    labels = model.dof_labels()
    node_of = np.array([n for n, _ in labels])
    score = np.zeros(model.nnodes)
    for i in range(lam.size):
        if lam[i] <= 0:
            continue
        R = (K - lam[i] * M) @ res.expanded_shapes[:, i] / lam[i]
        per = np.zeros(model.nnodes)
        np.add.at(per, node_of, R ** 2)
        score += per / max(float(np.sum(R ** 2)), 1e-300)     # each mode's residual pattern counts once
    return np.sqrt(score)


# ------------------------------------------------------------------ naming
def _fmt(x):
    return f"{x:.3g}"


def _name(kind, loc, value, model, units):
    force, length = units
    mass_u = f"{force} s^2/{length}"
    if kind in ("support_spring", "ground_spring"):
        node, d = loc
        rot = d.startswith("r")
        u = f"{force} {length}/rad" if rot else f"{force}/{length}"
        what = "rotational" if rot else "translational"
        where = (f"at support node {node} ({d} released)" if kind == "support_spring"
                 else f"to ground at node {node} ({d})")
        return f"{what} spring {where}, k = {_fmt(value)} {u}", u
    if kind == "added_mass":
        xy = ", ".join(_fmt(c) for c in np.asarray(model.points)[loc[0]]) if model.points is not None else ""
        return f"lumped mass at node {loc[0]} ({xy}), m = {_fmt(value)} {mass_u}", mass_u
    e = loc[0]
    nodes = "" if model.cells is None else f" (nodes {'-'.join(str(int(n)) for n in np.asarray(model.cells)[e])})"
    if kind == "missing_member":
        return f"missing member: element {e + 1}{nodes} carries nothing", "relative change of A"
    if kind == "stiffness_change":
        return f"stiffness change of element {e + 1}{nodes}: E {100 * value:+.1f} %", "relative change of E"
    if kind == "mass_change":
        return f"mass change of element {e + 1}{nodes}: rho {100 * value:+.1f} %", "relative change of rho"
    raise ValueError(f"unknown effect kind {kind!r}")


# ------------------------------------------------------------------ held-out modes
def _heldout(cand: _Candidate, misfit: _Misfit, strength: float, n_grid: int = 9) -> dict:
    """Leave-one-out over the flexible measured modes.

    For each mode i the strength is refitted on the misfit of the other modes only, and mode i is
    predicted: its chi2 contribution (frequency + shape, same weights as the fit) and its relative
    frequency error. ``heldout`` is the sum of the predicted contributions (PRESS in chi2 units).
    A zero-parameter candidate fits nothing, so its held-out errors are its in-sample errors; with
    a single flexible mode nothing can be held out (the in-sample errors are returned, flagged).
    The MAC pairing of a model's modes is done with all measured modes (it uses no values that
    are fitted), the strength never sees the held-out mode's frequency or shape.
    """
    r = misfit.flex.size
    cache: dict = {}

    def E(s):
        key = round(float(s), 12)
        if key not in cache:
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    chi, ferr, _ = misfit.per_mode(cand.build(cand.value(s)))
            except (ValueError, RuntimeError, np.linalg.LinAlgError, ArithmeticError):
                chi, ferr = np.full(r, np.inf), np.full(r, np.nan)
            cache[key] = (chi, ferr)
        return cache[key]

    if cand.n_params == 0 or r < 2:
        chi, ferr = E(0.0 if cand.n_params == 0 else _var(cand, strength))
        return dict(heldout=float(np.sum(chi)), heldout_chi2_per_mode=[float(x) for x in chi],
                    heldout_frequency_error=[float(x) for x in ferr],
                    heldout_strength=[float(strength)] * r, heldout_refit=False)
    s_full = _var(cand, strength)
    grid = np.unique(np.r_[np.linspace(cand.lo, cand.hi, n_grid), s_full])
    xatol = 1e-4 * (cand.hi - cand.lo)
    chis, ferrs, strengths = [], [], []
    for i in range(r):
        keep = np.arange(r) != i

        def J(s, keep=keep):
            return float(np.sum(E(s)[0][keep]))
        vals = np.array([J(g) for g in grid])
        if not np.any(np.isfinite(vals)):
            chis.append(np.inf), ferrs.append(np.nan), strengths.append(np.nan)
            continue
        b = int(np.nanargmin(np.where(np.isfinite(vals), vals, np.nan)))
        a, c = grid[max(b - 1, 0)], grid[min(b + 1, grid.size - 1)]
        sb = float(grid[b])
        if c > a:
            rr = minimize_scalar(J, bounds=(a, c), method="bounded", options={"xatol": xatol, "maxiter": 40})
            if rr.fun <= vals[b]:
                sb = float(rr.x)
        chi, ferr = E(sb)
        chis.append(float(chi[i])), ferrs.append(float(ferr[i])), strengths.append(cand.value(sb))
    return dict(heldout=float(np.sum(chis)), heldout_chi2_per_mode=chis, heldout_frequency_error=ferrs,
                heldout_strength=strengths, heldout_refit=True)


def _choose(rows, fitted, misfit, tie_bic, n_heldout):
    """Held-out check of the candidates within ``tie_bic`` of the best BIC (at most ``n_heldout``;
    the best always). Returns the index of the winner: the smallest ``bic + heldout`` among them
    (in-sample evidence and prediction of left-out modes, both in chi2 units), and reorders
    nothing."""
    if not rows:
        return 0
    best = rows[0]["bic"]
    tested = [i for i in range(len(rows)) if rows[i]["bic"] <= best + tie_bic][:max(1, n_heldout)]
    for i in tested:
        rows[i].update(_heldout(fitted[i][0], misfit, fitted[i][1]))
    for i in range(len(rows)):
        rows[i].setdefault("heldout", None)
    return min(tested, key=lambda i: rows[i]["bic"] + rows[i]["heldout"])


# ------------------------------------------------------------------ add + update
def _usable(data: ModalData, model: ParametricModel) -> ModalData:
    """``data`` without the sensors on DOF that ``model`` fixes (the updater cannot place them)."""
    keep = [j for j, d in enumerate(data.dofs) if not (isinstance(d, tuple) and model.fixed[model.full_dof(*d)])]
    return data if len(keep) == len(data.dofs) else data.select_dofs(keep)


def _spec(cand: _Candidate, model: ParametricModel):
    """(parameters, elements, enters M, bounds) of an added effect for :func:`skfem_update.update`."""
    if cand.kind in ("support_spring", "ground_spring", "added_mass"):
        return [cand.param], {}, cand.kind == "added_mass", {cand.param: (-0.999, None)}
    e = cand.location[0]
    if cand.kind == "stiffness_change":
        return ["E"], {"E": [e]}, False, {}
    if cand.kind == "mass_change":
        return ["rho"], {"rho": [e]}, True, {}
    kw = {p: [e] for p in ("A", "I", "Iy", "Iz") if p in _main_params(model)}
    return list(kw), kw, True, {}


def _magnitude(cand: _Candidate, final: ParametricModel, original: ParametricModel) -> float:
    """Strength of an effect in ``final``: spring / mass value or relative change of the element parameter."""
    if cand.kind in ("support_spring", "ground_spring", "added_mass"):
        return float(final.parameters[cand.param][0])
    p = {"stiffness_change": "E", "mass_change": "rho", "missing_member": "A"}[cand.kind]
    e = cand.location[0]
    src = final.mass_parameters if p == "rho" else final.parameters
    return float(src[p][e] / original.parameters[p][e] - 1.0)


def _update_with(model, data, cand, strength, max_iter):
    """Add the winning effect and update its strength; returns (UpdateResult, parameter, magnitude)."""
    from .updating import update

    params = _main_params(model)
    # the final update fits the modal properties (frequencies + shapes), the same misfit the
    # screening used; SB-EBE's modal-force residual is biased by noisy sensor values (measured:
    # a root spring updated from k = 5e4 ran down to k = 51 on 1 % shape noise)
    weights = "std" if data.frequency_std is not None and data.shape_std is not None else "relative"
    common = dict(method="modal", weights=weights, max_iter=max_iter)
    if cand.kind in ("support_spring", "ground_spring", "added_mass"):
        start = cand.build(strength)
        name = cand.param
        res = update(start, _usable(data, start), parameters=[name], mass=cand.kind == "added_mass",
                     bounds=(-0.999, None), **common)
        return res, name, float(res.model.parameters[name][0])
    data = _usable(data, model)
    e = cand.location[0]
    if cand.kind == "stiffness_change":
        res = update(model, data, parameters=["E"], elements={"E": [e]}, mass=False, **common)
        return res, "E", float(res.changes["E"][e])
    if cand.kind == "mass_change":
        res = update(model, data, parameters=["rho"], elements={"rho": [e]}, mass=True, **common)
        return res, "rho", float(res.changes["rho"][e])
    if cand.kind == "missing_member":
        kw = {p: [e] for p in ("A", "I", "Iy", "Iz") if p in params}
        res = update(model, data, parameters=list(kw), elements=kw, mass=True, **common)
        return res, "A", float(res.changes["A"][e])
    raise ValueError(f"unknown effect kind {cand.kind!r}")


def _with_before(res, base):
    """``res`` with its *before* fields taken from ``base`` (the analytical model's correlation)."""
    return dataclasses.replace(
        res, frequency_error_before=base.frequency_error_before, frequencies_before=base.frequencies_before,
        mac_before=base.mac_before, pairs_before=base.pairs_before, unpaired_before=base.unpaired_before)


# ------------------------------------------------------------------ main
def _kpar(model):
    kpar = next((p for p in model.parameters if "K" in model.enters(p)), None)
    if kpar is None:
        raise ValueError("the model has no parameter entering K (needed for the correlation run)")
    return kpar


def _correlate(model, data):
    """Expansion of the measured shapes on ``model`` without correction (localization, "before")."""
    from .updating import update
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return update(model, _usable(data, model), parameters=[_kpar(model)], zoom=False, max_iter=0)


def _consistent(misfit, model, crit, zcrit):
    J, ferr, _ = misfit(model, detail=True)
    z = float(np.nanmax(np.abs(ferr) / misfit.sf)) if np.any(np.isfinite(ferr)) else np.inf
    return J <= crit and z <= zcrit, float(J), z


def _screen(model, misfit, node_res, kinds, n_locations, widen, crit, zcrit, chi0, min_evidence, suffix="",
            first=()):
    """Fit every candidate of the library (widening the node set); rows and (candidate, strength) by BIC.

    Widening stops when the best candidate is consistent with the noise, has the evidence, and
    stayed the best over the last doubling of the node set (one confirming ring: a weak effect
    two bays away from the residual peak is otherwise never screened)."""
    ranked = [int(n) for n in np.argsort(node_res)[::-1]]
    nz0 = _n_zero(model)
    ln = math.log(misfit.n_obs)
    rows, fitted, seen = [], [], set()
    n_loc, prev = n_locations, None
    while True:
        for c in _library(model, ranked[:n_loc], kinds, suffix=suffix, first=first):
            key = (c.kind, c.location)
            if key in seen:
                continue
            seen.add(key)
            if c.kind == "missing_member":
                try:
                    if _n_zero(c.build(0.0)) > nz0:
                        continue                    # a mechanism: not a plausible missing member
                except (ValueError, RuntimeError, np.linalg.LinAlgError):
                    continue
            J, st = _fit(c, misfit)
            if not np.isfinite(J):
                continue
            rows.append(dict(kind=c.kind, location=c.location, n_params=c.n_params, strength=float(st), chi2=J,
                             bic=J + c.n_params * ln, explained=1.0 - J / chi0, n_locations=n_loc))
            fitted.append((c, st))
        if n_loc >= len(ranked) or not widen:
            break
        if rows:
            b = int(np.argmin([r["bic"] for r in rows]))
            ok, _, _ = _consistent(misfit, fitted[b][0].build(fitted[b][0].value(_var(fitted[b][0], fitted[b][1]))),
                                   crit, zcrit)
            key = (rows[b]["kind"], rows[b]["location"])
            if ok and rows[b]["bic"] <= chi0 - min_evidence:
                if key == prev:
                    break
                prev = key
            else:
                prev = None
        n_loc = min(len(ranked), max(2 * n_loc, 1))
    order = sorted(range(len(rows)), key=lambda i: rows[i]["bic"])
    return [rows[i] for i in order], [fitted[i] for i in order]


def _add(model, data, cand, s, row_chi2, max_iter, misfit):
    """Add one effect and update it: (result, parameter name, magnitude, chi2 after, note)."""
    from .updating import update
    res, pname, mag = _update_with(model, data, cand, s, max_iter)
    chi1 = float(misfit(res.model))
    note = "updated by the modal-property fit"
    if chi1 > 1.05 * row_chi2 + 1.0:
        # the update can end far from the screened optimum (a local minimum, or biased by noisy
        # shapes): keep the screened strength, which fits the data better
        start = cand.build(s)
        pk = pname if pname in start.parameters and cand.kind != "missing_member" else _kpar(start)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            res = update(start, _usable(data, start), parameters=[pk], zoom=False, max_iter=0,
                         mass=pk in start.parameters and "K" not in start.enters(pk))
        res = dataclasses.replace(res, initial_model=model)
        note = f"update rejected (chi2 {chi1:.3g} > screened {row_chi2:.3g}); screened strength kept"
        chi1 = float(misfit(start))
        mag = (float(s) if cand.kind in ("support_spring", "ground_spring", "added_mass")
               else -1.0 if cand.kind == "missing_member" else float(s) - 1.0)
    return res, pname, mag, chi1, note


def _rebuild(base: ParametricModel, kind: str, location: tuple, suffix: str) -> _Candidate:
    """The candidate ``kind`` at ``location`` built on ``base`` (to compose several effects)."""
    if kind == "support_spring":
        nodes = []
    elif kind in ("ground_spring", "added_mass"):
        nodes = [location[0]]
    else:
        nodes = [int(n) for n in np.asarray(base.cells)[location[0]]]
    for c in _library(base, nodes, [kind], suffix=suffix):
        if c.location == tuple(location):
            return c
    raise ValueError(f"cannot rebuild {kind} at {location}")


def _compose(model, keys, vals):
    """``model`` with the effects ``keys`` ((kind, location, suffix)) at search variables ``vals``."""
    m, cs = model, []
    for (kind, loc, sfx), v in zip(keys, vals):
        c = _rebuild(m, kind, loc, sfx)
        m = c.build(c.value(v))
        cs.append(c)
    return m, cs


def _joint_fit(model, keys, vals, misfit, maxfev=80):
    """Refit the strengths of all effects together (bounded Nelder-Mead on the search variables)."""
    from scipy.optimize import minimize
    free = [i for i, (k, _, _) in enumerate(keys) if _N_PARAMS[k]]
    probe = [None] * len(keys)
    m = model
    for i, ((kind, loc, sfx), v) in enumerate(zip(keys, vals)):
        probe[i] = _rebuild(m, kind, loc, sfx)
        m = probe[i].build(probe[i].value(v))

    def J(x):
        vv = list(vals)
        for i, xi in zip(free, x):
            vv[i] = float(np.clip(xi, probe[i].lo, probe[i].hi))
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                return float(misfit(_compose(model, keys, vv)[0]))
        except (ValueError, RuntimeError, np.linalg.LinAlgError, ArithmeticError):
            return np.inf

    x0 = np.array([vals[i] for i in free], dtype=float)
    J0 = J(x0)
    if not free:
        return J0, list(vals)
    step = np.array([0.05 * (probe[i].hi - probe[i].lo) for i in free])
    simplex = np.vstack([x0] + [x0 + np.eye(len(free))[k] * step[k] for k in range(len(free))])
    r = minimize(J, x0, method="Nelder-Mead", options=dict(maxfev=maxfev, initial_simplex=simplex,
                                                            xatol=1e-5, fatol=1e-10 * max(J0, 1.0)))
    vv = list(vals)
    if r.fun < J0:
        for i, xi in zip(free, r.x):
            vv[i] = float(np.clip(xi, probe[i].lo, probe[i].hi))
        return float(r.fun), vv
    return J0, vv


def _fixed_sensors(model, data, misfit, zcrit):
    """Sensors on DOF that ``model`` fixes: their largest motion (relative to the mode's largest
    measured entry, and in standard deviations) and whether that motion is beyond the noise."""
    out = []
    for j, d in enumerate(data.dofs):
        if not isinstance(d, tuple):
            continue
        fj = model.full_dof(*d)
        if not model.fixed[fj]:
            continue
        S = misfit.S[j]
        rel = float(np.max(np.abs(S) / np.max(np.abs(misfit.S), axis=0)))
        z = float(np.max(np.abs(S) / misfit.ss[j]))
        out.append(dict(dof=[int(d[0]), d[1]], full_dof=int(fj), max_relative_motion=rel, max_sigma=z,
                        moving=bool(z > zcrit)))
    return tuple(out)


def discover(model: ParametricModel, data: ModalData, *, kinds: Sequence[str] | None = None,
             n_locations: int = 6, frequency_tol: float = 1e-3, shape_tol: float = 1e-2,
             confidence: float = 0.999, min_evidence: float = 10.0, max_iter: int = 30,
             units: tuple = ("lbf", "in"), n_runner_up: int = 3, widen: bool = True,
             tie_bic: float = 10.0, n_heldout: int = 6, max_effects: int = 2,
             n_joint: int = 16) -> DiscoveryReport:
    """Find the effect the model is missing, name it, add it and update it.

    Parameters
    ----------
    model : ParametricModel
        The analytical model (never modified). Nothing about the truth is passed in.
    data : ModalData
        Measured modes, sensors labelled ``(node, dof_name)``. Rigid-body (0 Hz) modes are ignored.
        A sensor may sit on a DOF the model fixes: the model predicts no motion there; if the
        sensor moves beyond the noise, that is evidence that the support moves, and the support
        spring at that DOF is screened first (``report.fixed_dof_sensors`` lists such sensors).
    kinds : sequence of str, optional
        Effect kinds to consider (default: all of :data:`KINDS`).
    n_locations : int
        Number of nodes of largest modal force residual at which node and element candidates
        are placed first (support DOF are always candidates).
    widen : bool
        Double the number of candidate nodes (up to all nodes) and screen the new candidates
        until the best candidate is consistent with the noise, has the evidence ``min_evidence``
        and stayed the best over one more doubling.
    frequency_tol, shape_tol : float
        Standard deviations assumed when the data carry none: relative frequency error, and
        shape error relative to each mode's largest measured entry.
    confidence : float
        The data agree with the model when ``chi2 <= chi2.ppf(confidence, n_obs)``.
    min_evidence : float
        The winner must lower the BIC by at least this much against the analytical model.
    max_iter : int
        Iterations of the final update.
    units : (force, length)
        Unit names for the description (the project's examples use lbf and in).
    n_runner_up : int
        How many runner-up candidates the effect lists.
    tie_bic : float
        Candidates within this BIC of the best are near-ties: each gets the held-out modes check
        (leave one flexible mode out, refit the strength on the others, predict it; at most
        ``n_heldout`` candidates), and the winner among them is the smallest ``bic + heldout``.
    max_effects : int
        After adding an effect, screen again on the updated model and add a further effect when
        the remaining misfit is beyond the noise and the new effect lowers the BIC by
        ``min_evidence`` and the held-out misfit below the current model's misfit (1 = one effect).
    n_joint : int
        For a further effect, the best ``n_joint`` candidates of the screening on the updated
        model are refitted together with the strengths of the effects already found (a first
        effect fitted alone absorbs part of the second one).

    Returns
    -------
    DiscoveryReport

    Examples
    --------
    Data from the model itself: nothing is missing.

    >>> import skfem_update as su
    >>> model = su.paper_cantilever2d()
    >>> data = su.ModalData.from_model(model, modes=range(3), dofs=[(5, "uy"), (12, "uy"), (20, "uy")])
    >>> rep = su.discover(model, data)
    >>> rep.effect is None, rep.summary()["effect"]
    (True, 'no missing effect')
    """
    from .updating import update

    if not isinstance(model, ParametricModel):
        raise ValueError(f"discover needs a ParametricModel, got {type(model).__name__}")
    if not isinstance(data, ModalData):
        raise ValueError(f"discover needs a ModalData, got {type(data).__name__}")
    kinds = tuple(KINDS) if kinds is None else tuple(kinds)
    unknown = sorted(set(kinds) - set(KINDS))
    if unknown:
        raise ValueError(f"unknown effect kinds {unknown}; known: {list(KINDS)}")
    if n_locations < 0:
        raise ValueError(f"n_locations must be >= 0, got {n_locations}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    if max_effects < 1:
        raise ValueError(f"max_effects must be >= 1, got {max_effects}")
    misfit = _Misfit(data, frequency_tol, shape_tol)
    n_obs = misfit.n_obs
    crit = float(_chi2.ppf(confidence, n_obs))
    zcrit = float(_norm.ppf(1.0 - (1.0 - confidence) / (2.0 * n_obs)))     # Bonferroni over observations
    on_fixed = _fixed_sensors(model, data, misfit, zcrit)
    if len(on_fixed) == len(data.dofs):
        raise ValueError("every sensor sits on a DOF the model fixes; nothing to correlate")
    moving = [f["full_dof"] for f in on_fixed if f["moving"]]
    fixed_note = ""
    if on_fixed:
        fixed_note = " Sensors on DOF the model fixes (predicted motion 0, kept in the misfit, left out of the " \
                     "expansion): " + ", ".join(
                         f"{tuple(f['dof'])} moves {100 * f['max_relative_motion']:.3g} % of the mode's largest "
                         f"entry ({f['max_sigma']:.3g} sigma{', beyond the noise: support motion' if f['moving'] else ''})"
                         for f in on_fixed) + "."

    # (1) correlate and (2) localize: expansion on the analytical model, no correction
    base = _correlate(model, data)
    chi0 = float(misfit(model))
    node_res = _node_residuals(model, base)

    def none_report(msg, cands=()):
        return DiscoveryReport(effect=None, updated_model=model, update_result=base, candidates=tuple(cands),
                               node_residuals=node_res, chi2_before=chi0, chi2_after=chi0, chi2_critical=crit,
                               n_observations=n_obs, message=msg + fixed_note, fixed_dof_sensors=on_fixed)

    ok, _, zmax = _consistent(misfit, model, crit, zcrit)
    if ok:
        return none_report(f"no missing effect: chi2 = {chi0:.3g} <= {crit:.3g} (the {100 * confidence:g} % "
                           f"quantile for {n_obs} observations) and the largest frequency error is "
                           f"{zmax:.2g} sigma <= {zcrit:.2g}: the noise explains the gap")

    # (3) explain, with the held-out modes check among near-ties
    rows, fitted = _screen(model, misfit, node_res, kinds, n_locations, widen, crit, zcrit, chi0, min_evidence,
                           first=moving)
    if not rows:
        return none_report("no candidate effect could be evaluated")
    w = _choose(rows, fitted, misfit, tie_bic, n_heldout)
    if rows[w]["bic"] > chi0 - min_evidence:
        return none_report(f"no candidate explains the gap: best {rows[0]['kind']} at {rows[0]['location']} "
                           f"lowers chi2 from {chi0:.3g} to {rows[0]['chi2']:.3g} only", rows)
    rows.insert(0, rows.pop(w))
    fitted.insert(0, fitted.pop(w))
    how = ("lowest BIC" if w == 0 else
           f"held-out modes check among near-ties (BIC {rows[0]['bic']:.3g} vs best {rows[1]['bic']:.3g}, held-out "
           f"chi2 {rows[0]['heldout']:.3g} vs {rows[1]['heldout']:.3g})")

    # (4) name, (5) add and update, (6) gap before/after
    cand, s = fitted[0]
    res, pname, mag, chi1, note = _add(model, data, cand, s, rows[0]["chi2"], max_iter, misfit)
    chosen = [(cand, pname, rows[0])]
    all_rows = list(rows)

    # further effects: screen again on the model with the effects so far, refit all strengths
    # jointly for the best few, and add the new one if it is clearly supported (BIC and held-out)
    v1 = (0.0 if cand.n_params == 0 else _var(cand, mag) if cand.log_ref is not None else _var(cand, 1.0 + mag))
    keys, vals = [(cand.kind, cand.location, "")], [v1]
    press = rows[0]["heldout"]
    cur, cur_res = res.model, res
    while len(chosen) < max_effects:
        ok, _, _ = _consistent(misfit, cur, crit, zcrit)
        if ok:
            break
        sfx = f"_{len(chosen) + 1}"
        try:
            nr = _node_residuals(cur, _correlate(cur, data))
        except (ValueError, RuntimeError, np.linalg.LinAlgError):
            break
        first = [f["full_dof"] for f in _fixed_sensors(cur, data, misfit, zcrit) if f["moving"]]
        taken = {(k, l) for k, l, _ in keys}
        r2, f2 = _screen(cur, misfit, nr, kinds, n_locations, widen, crit, zcrit, chi1, min_evidence,
                         suffix=sfx, first=first)
        keep = [i for i in range(len(r2)) if (r2[i]["kind"], r2[i]["location"]) not in taken]
        r2, f2 = [r2[i] for i in keep], [f2[i] for i in keep]
        if not r2:
            break
        ln = math.log(n_obs)
        for i in range(min(n_joint, len(r2))):       # joint refit of all strengths
            c2, s2 = f2[i]
            v2 = 0.0 if c2.n_params == 0 else _var(c2, s2)
            J, vv = _joint_fit(model, keys + [(c2.kind, c2.location, sfx)], vals + [v2], misfit)
            r2[i].update(conditional_chi2=r2[i]["chi2"], chi2=J, joint_strengths=vv,
                         bic=J + c2.n_params * ln,        # against the model so far (its parameters count alike)
                         explained=1.0 - J / chi0)
        order = sorted(range(len(r2)), key=lambda i: r2[i]["bic"])
        r2, f2 = [r2[i] for i in order], [f2[i] for i in order]
        row2 = r2[0]
        k2 = (row2["kind"], row2["location"], sfx)
        vv = row2.get("joint_strengths", vals + [0.0 if f2[0][0].n_params == 0 else _var(f2[0][0], f2[0][1])])
        m_prev, cs = _compose(model, keys + [k2], vv)
        prev_model, _ = _compose(model, keys, vv[:-1])
        c2 = cs[-1]
        row2.update(_heldout(c2, misfit, c2.value(vv[-1]) if c2.n_params else 0.0))
        if not (row2["bic"] <= chi1 - min_evidence and row2["heldout"] < press):
            note += (f"; no further effect (best {row2['kind']} at {row2['location']}: BIC {row2['bic']:.3g} vs "
                     f"chi2 {chi1:.3g} of the model so far, held-out chi2 {row2['heldout']:.3g} vs {press:.3g})")
            break
        chi2b = float(misfit(m_prev))
        note2 = "strengths refitted jointly"
        # joint update of all added effects by the modal-property fit, kept if it fits better
        params, elements, massf, bounds = [], {}, False, {}
        for c in cs:
            p_, e_, m_, b_ = _spec(c, model)
            params += [q for q in p_ if q not in params]
            for q, es in e_.items():
                elements[q] = sorted(set(elements.get(q, [])) | set(es))
            massf, bounds = massf or m_, {**bounds, **b_}
        weights = "std" if data.frequency_std is not None and data.shape_std is not None else "relative"
        resj, chij = None, np.inf
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                resj = update(m_prev, _usable(data, m_prev), parameters=params, elements=elements or None,
                              mass=massf, bounds=bounds or None, method="modal", weights=weights, max_iter=max_iter)
            chij = float(misfit(resj.model))
        except (ValueError, RuntimeError, np.linalg.LinAlgError):
            pass
        if chij < chi2b:
            cur_res, cur, chi1, note2 = resj, resj.model, chij, note2 + f", then updated together ({params})"
        else:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                cur_res = update(m_prev, _usable(data, m_prev), parameters=[_kpar(m_prev)], zoom=False, max_iter=0)
            cur, chi1 = m_prev, chi2b
        chosen.append((c2, c2.param or _spec(c2, model)[0][0], row2))
        keys, vals, press = keys + [k2], list(vv), row2["heldout"]
        all_rows += [dict(r, effect=len(chosen)) for r in r2[:max(1, n_runner_up + 1)]]
        note += f"; effect {len(chosen)}: {note2}"
        cs_final = cs
    if len(chosen) > 1:
        chosen = [(c, c.param or _spec(c, model)[0][0], row) for c, (_, _, row) in zip(cs_final, chosen)]

    res = _with_before(cur_res, base)
    final = cur
    effects = []
    for k, (c, pn, row) in enumerate(chosen):
        m_k = mag if len(chosen) == 1 else _magnitude(c, final, model)
        desc, unit = _name(c.kind, c.location, m_k, model, units)
        srcrows = rows if k == 0 else [r for r in all_rows if r.get("effect") == k + 1]
        runners = tuple(dict(kind=r["kind"], location=list(r["location"]), bic=float(r["bic"]),
                             explained=float(r["explained"]),
                             heldout=None if r.get("heldout") is None else float(r["heldout"]))
                        for r in srcrows[1:1 + n_runner_up])
        effects.append(Effect(kind=c.kind, location=tuple(c.location), magnitude=m_k, units=unit, description=desc,
                              score=float(max(0.0, 1.0 - chi1 / chi0)), parameter=pn, runner_up=runners))
    effect = effects[0]
    heldtxt = ""
    if rows[0].get("heldout") is not None:
        hf = np.abs(np.asarray(rows[0]["heldout_frequency_error"], dtype=float))
        heldtxt = (f"; held-out modes: chi2 {rows[0]['heldout']:.3g}, largest predicted frequency error "
                   f"{100 * np.nanmax(hf):.3g} %")
    msg = (" + ".join(e.description for e in effects)
           + f"; chosen by {how}; chi2 {chi0:.3g} -> {chi1:.3g} (no-effect threshold {crit:.3g}), {note}{heldtxt}; "
           + "runner-up: "
           + (f"{rows[1]['kind']} at {rows[1]['location']} (BIC {rows[1]['bic']:.3g} vs {rows[0]['bic']:.3g})"
              if len(rows) > 1 else "none") + "." + fixed_note)
    return DiscoveryReport(effect=effect, updated_model=final, update_result=res, candidates=tuple(all_rows),
                           node_residuals=node_res, chi2_before=chi0, chi2_after=chi1, chi2_critical=crit,
                           n_observations=n_obs, message=msg, effects=tuple(effects), fixed_dof_sensors=on_fixed)
