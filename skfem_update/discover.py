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
        Every scored candidate: kind, location, n_params, strength, chi2, bic, explained; best first.
    node_residuals : ndarray (nnodes,)
        Localization: modal force residual per node (largest first gives the candidate nodes).
    chi2_before, chi2_after, chi2_critical : float
        Misfit of the analytical and the updated model, and the no-effect threshold.
    n_observations : int
    message : str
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

    def __call__(self, model: ParametricModel, detail: bool = False):
        rows = self.data.resolve(model)
        r = self.flex.size
        k = min(model.ndofs, r + self.n_rigid_data + 6 + 3)
        f, V = model.modes(k)
        el = np.flatnonzero(f > 1e-6 * max(1.0, float(f.max())))
        Va = V[rows][:, el]
        num = (self.S.T @ Va) ** 2
        den = np.outer(np.einsum("ij,ij->j", self.S, self.S), np.einsum("ij,ij->j", Va, Va))
        mac = num / np.where(den > 0, den, 1.0)
        ri, ci = linear_sum_assignment(-mac)
        total = 0.0
        ferr = np.full(r, np.nan)
        macs = np.zeros(r)
        for i, j in zip(ri, ci):
            fa = f[el[j]]
            ferr[i] = (fa - self.fm[i]) / self.fm[i]
            w = 1.0 / self.ss[:, i] ** 2
            v = Va[:, j]
            s = self.S[:, i]
            c = float(np.sum(w * s * v) / max(np.sum(w * v * v), 1e-300))
            total += (ferr[i] / self.sf[i]) ** 2 + float(np.sum(w * (s - c * v) ** 2))
            macs[i] = mac[i, j]
        missing = r - len(ri)
        if missing:
            total += missing * 1e12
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


def _library(model: ParametricModel, nodes: Sequence[int], kinds: Sequence[str]) -> list:
    """Candidates at the support DOF and at ``nodes`` (and the elements attached to them)."""
    Kd = _full_diag(model, "K")
    out = []
    names = model.dof_names
    trans = [d for d in names if d.startswith("u")]
    params = _main_params(model)
    if "support_spring" in kinds:
        for j in np.flatnonzero(model.fixed):
            node, k = np.argwhere(model.dof_table == j)[0]
            lab = (int(node), names[int(k)])
            ref = Kd[j] if Kd[j] > 0 else 1.0
            base = model.with_released([lab])

            def build(kval, base=base, j=j):
                return base.with_group(spring_group("discovered_spring", [j], k=kval, param="k_discovered"))
            out.append(_Candidate("support_spring", lab, build, -4.0, 4.0, ref))
    total = model.total_mass()
    mref = total / max(model.nnodes, 1)
    cells = np.asarray(model.cells) if model.cells is not None else None
    elements = []
    for node in nodes:
        node = int(node)
        if "added_mass" in kinds:
            dofs = [model.full_dof(node, d) for d in trans]

            def build(m, dofs=dofs):
                return model.with_group(mass_group("discovered_mass", [dofs], m, param="m_discovered"))
            out.append(_Candidate("added_mass", (node,), build, -3.0, 1.5, mref))
        if "ground_spring" in kinds:
            for d in names:
                j = model.full_dof(node, d)
                if model.fixed[j]:
                    continue
                ref = Kd[j] if Kd[j] > 0 else 1.0

                def build(kval, j=j):
                    return model.with_group(spring_group("discovered_spring", [j], k=kval, param="k_discovered"))
                out.append(_Candidate("ground_spring", (node, d), build, -4.0, 0.5, ref))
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


# ------------------------------------------------------------------ add + update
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
        name = "m_discovered" if cand.kind == "added_mass" else "k_discovered"
        res = update(start, data, parameters=[name], mass=cand.kind == "added_mass", bounds=(-0.999, None),
                     **common)
        return res, name, float(res.model.parameters[name][0])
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
def discover(model: ParametricModel, data: ModalData, *, kinds: Sequence[str] | None = None,
             n_locations: int = 6, frequency_tol: float = 1e-3, shape_tol: float = 1e-2,
             confidence: float = 0.999, min_evidence: float = 10.0, max_iter: int = 30,
             units: tuple = ("lbf", "in"), n_runner_up: int = 3, widen: bool = True) -> DiscoveryReport:
    """Find the effect the model is missing, name it, add it and update it.

    Parameters
    ----------
    model : ParametricModel
        The analytical model (never modified). Nothing about the truth is passed in.
    data : ModalData
        Measured modes, sensors labelled ``(node, dof_name)``. Rigid-body (0 Hz) modes are ignored.
    kinds : sequence of str, optional
        Effect kinds to consider (default: all of :data:`KINDS`).
    n_locations : int
        Number of nodes of largest modal force residual at which node and element candidates
        are placed first (support DOF are always candidates).
    widen : bool
        While the best candidate leaves a misfit above the no-effect thresholds (or lacks the
        evidence ``min_evidence``), double the number
        of candidate nodes (up to all nodes) and screen the new candidates too.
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
    misfit = _Misfit(data, frequency_tol, shape_tol)
    n_obs = misfit.n_obs
    crit = float(_chi2.ppf(confidence, n_obs))

    # (1) correlate and (2) localize: expansion on the analytical model, no correction
    kpar = next((p for p in model.parameters if "K" in model.enters(p)), None)
    if kpar is None:
        raise ValueError("the model has no parameter entering K (needed for the correlation run)")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        base = update(model, data, parameters=[kpar], zoom=False, max_iter=0)
    chi0 = float(misfit(model))
    node_res = _node_residuals(model, base)

    def none_report(msg, cands=()):
        return DiscoveryReport(effect=None, updated_model=model, update_result=base, candidates=tuple(cands),
                               node_residuals=node_res, chi2_before=chi0, chi2_after=chi0, chi2_critical=crit,
                               n_observations=n_obs, message=msg)

    _, ferr0, _ = misfit(model, detail=True)
    zmax = float(np.nanmax(np.abs(ferr0) / misfit.sf)) if np.any(np.isfinite(ferr0)) else np.inf
    zcrit = float(_norm.ppf(1.0 - (1.0 - confidence) / (2.0 * n_obs)))     # Bonferroni over observations
    if chi0 <= crit and zmax <= zcrit:
        return none_report(f"no missing effect: chi2 = {chi0:.3g} <= {crit:.3g} (the {100 * confidence:g} % "
                           f"quantile for {n_obs} observations) and the largest frequency error is "
                           f"{zmax:.2g} sigma <= {zcrit:.2g}: the noise explains the gap")

    # (3) explain: candidates at the supports and the nodes of largest residual; widen the search
    # (double the node set) while the best explanation is still not consistent with the noise
    ranked = [int(n) for n in np.argsort(node_res)[::-1]]
    nz0 = _n_zero(model)
    ln = math.log(n_obs)
    rows, fitted, seen = [], [], set()
    n_loc = n_locations
    while True:
        for c in _library(model, ranked[:n_loc], kinds):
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
            J, s = _fit(c, misfit)
            if not np.isfinite(J):
                continue
            rows.append(dict(kind=c.kind, location=c.location, n_params=c.n_params, strength=float(s), chi2=J,
                             bic=J + c.n_params * ln, explained=1.0 - J / chi0, n_locations=n_loc))
            fitted.append((c, s))
        if n_loc >= len(ranked) or not widen:
            break
        if rows:
            b = int(np.argmin([r["chi2"] for r in rows]))
            Jb, fb, _ = misfit(fitted[b][0].build(fitted[b][0].value(_var(fitted[b][0], fitted[b][1]))),
                               detail=True)
            if (Jb <= crit and float(np.nanmax(np.abs(fb) / misfit.sf)) <= zcrit
                    and rows[b]["bic"] <= chi0 - min_evidence):
                break
        n_loc = min(len(ranked), max(2 * n_loc, 1))
    order = sorted(range(len(rows)), key=lambda i: rows[i]["bic"])
    rows = [rows[i] for i in order]
    fitted = [fitted[i] for i in order]
    if not rows:
        return none_report("no candidate effect could be evaluated")
    if rows[0]["bic"] > chi0 - min_evidence:
        return none_report(f"no candidate explains the gap: best {rows[0]['kind']} at {rows[0]['location']} "
                           f"lowers chi2 from {chi0:.3g} to {rows[0]['chi2']:.3g} only", rows)

    # (4) name, (5) add and update, (6) gap before/after
    cand, s = fitted[0]
    res, pname, mag = _update_with(model, data, cand, s, max_iter)
    chi1 = float(misfit(res.model))
    note = "updated by SB-EBE (modal residual)"
    if chi1 > 1.05 * rows[0]["chi2"] + 1.0:
        # with noisy shapes the modal-residual optimum can lie far from the misfit optimum (the
        # residual of noisy shapes is biased): keep the screened strength, which fits the data better
        start = cand.build(s)
        pk = pname if pname in start.parameters and cand.kind != "missing_member" else kpar
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            res = update(start, data, parameters=[pk], zoom=False, max_iter=0,
                         mass=pk in start.parameters and "K" not in start.enters(pk))
        res = dataclasses.replace(res, initial_model=model)
        note = (f"SB-EBE update rejected (chi2 {chi1:.3g} > screened {rows[0]['chi2']:.3g}); "
                "screened strength kept")
        chi1 = float(misfit(start))
        mag = (float(s) if cand.kind in ("support_spring", "ground_spring", "added_mass")
               else -1.0 if cand.kind == "missing_member" else float(s) - 1.0)
    res = _with_before(res, base)
    desc, unit = _name(cand.kind, cand.location, mag, model, units)
    runners = tuple(dict(kind=r["kind"], location=list(r["location"]), bic=float(r["bic"]),
                         explained=float(r["explained"])) for r in rows[1:1 + n_runner_up])
    effect = Effect(kind=cand.kind, location=tuple(cand.location), magnitude=mag, units=unit, description=desc,
                    score=float(max(0.0, 1.0 - chi1 / chi0)), parameter=pname, runner_up=runners)
    msg = (f"{desc}; chi2 {chi0:.3g} -> {chi1:.3g} (no-effect threshold {crit:.3g}), {note}; runner-up: "
           + (f"{rows[1]['kind']} at {rows[1]['location']} (BIC {rows[1]['bic']:.3g} vs {rows[0]['bic']:.3g})"
              if len(rows) > 1 else "none"))
    return DiscoveryReport(effect=effect, updated_model=res.model, update_result=res, candidates=tuple(rows),
                           node_residuals=node_res, chi2_before=chi0, chi2_after=chi1, chi2_critical=crit,
                           n_observations=n_obs, message=msg)
