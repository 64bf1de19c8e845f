"""The element-level finish of a named region on the built model.

Discovery names a regional effect as one strength over a set of elements, fitted on reduced
families at the analytical base point. A ball or a refined patch of tets is not the truth's set of
tets, so that fit stops well above what noise-free data determine (the residual at 1e-6 of the
start) or, with standard deviations, possibly above the critical chi2. The finish frees the
parameter of every element of the named region and of ``rings`` facet rings around it (the band
in which the truth's boundary lies when the region overlaps it) and fits them on the *built*
model: Gauss-Newton steps (damped where the undamped one fails) in the log-parameter
``u = ln(1 + x)``, the minimum-norm correction from the current point (the region at its fitted
strength is the prior: elements the data do not see stay where the region put them), exact
Jacobians of the modal-property residual (:class:`skfem_update.objective.ModalPropertyResidual`:
Fox eigenvalue and Nelson-adjoint sensor-shape derivatives, one factorization per mode), every
step checked by an eigen-solution.

It stops at the noise-free floor of the discovery's misfit (:func:`.verdict._at_floor`), at chi2 <=
its critical value when the data carry standard deviations (the discrepancy principle: a band of
free elements would otherwise fit the noise), when no shortened step lowers the misfit, when it
crawls (:data:`SLOW`), or at the step cap. The
region named after it is the band's elements whose log-change passes half of the region's, its
largest connected component; the model keeps the whole field.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from ..model.parametric import ParametricModel
    from .context import Context

__all__ = ["finish_region", "named_support"]

#: facet rings around the named region freed by the finish: the truth's boundary must lie inside the
#: band for the data to be fitted exactly (docs/notes/discover8.md: two rings left the 3,024-DOF
#: block's fit short of the floor where three reached it)
RINGS = 3

#: the finish stops when ``SLOW[0]`` steps together lowered chi2 by less than ``SLOW[1]`` and none of
#: them was an undamped step shortened by the cap (:func:`_gn`): it crawls towards a floor it will
#: not reach within the step cap (a 6,048-DOF small ball near the root: 24 damped steps, 122
#: eigen-solutions, 8.5e-9 of a floor 2.2e-10)
SLOW = (4, 10.0)

#: the step cap grows (x2, to at most ``GROW[1]`` times the first) after capped undamped steps whose
#: misfit fell by at least ``GROW[0]`` of the linear model's prediction (:func:`_radius`)
GROW = (0.5, 4.0)

#: smallest damping of the fallback steps (relative to the largest singular value squared)
LAM_MIN = 1e-14


def finish_region(cx: Context, base: ParametricModel, kind: str, elements: ArrayLike, value: float,
                  others: Sequence[str] = (), max_steps: int = 24, rings: int = RINGS) -> dict | None:
    """Fit the parameter of every element of ``elements`` and ``rings`` facet rings on ``base`` (the
    model with every other effect, without this one) to the data, from the region at ``value``; the
    parameters ``others`` of ``base`` (the other effects' strengths) are refitted with them (a
    region finished with a mass held at its reduced fit's value stops where the mass's error does).

    Returns None when the finish does not apply (no mesh, a parameter that is not per element);
    else dict(model, x (per element), others (name -> relative change), chi2_start, chi2 (the
    discovery's misfit of the model), steps, jacobians, eigensolutions, reason, band (element indices
    freed)). ``reason``: "finished",
    "no decrease", "max_steps", "slow" (:data:`SLOW`), "time"."""
    from ..methods.refine import MeshAdjacency
    from ..objective import ModalPropertyResidual
    from ..parameters import ParameterSpace
    from ..weights import noise_weights
    from .geometry import element_sizes

    par, mass = ("E", False) if kind == "regional_stiffness_change" else ("rho", True)
    if base.cells is None or par not in base.groups[0].params:
        return None
    data = cx.data
    others = [nm for nm in dict.fromkeys(others) if nm != par]
    ps = ParameterSpace(base, [par] + others)
    mass = mass or any("M" in base.enters(nm) for nm in others)
    prob = ModalPropertyResidual(ps, data, data.resolve(base), mass, *noise_weights(data, cx.ftol, cx.stol))
    adj = MeshAdjacency(base.cells, base.points.shape[0], base.cell_type)
    ne = ps.blocks[0][3].size
    mask = np.zeros(ne, dtype=bool)
    mask[np.asarray(elements, dtype=np.int64)] = True
    band = np.flatnonzero(adj.grow_facets(mask, rings))
    sz = element_sizes(base)[band]
    cols = np.r_[band, np.arange(ne, ps.size)]       # (the other strengths after the elements)
    w = np.r_[np.sqrt(sz / sz.mean()), np.ones(ps.size - ne)]    # (the same answer on a finer mesh)
    x = np.zeros(ps.size)
    x[:ne][mask] = value
    pt = prob.at(x)
    out = dict(band=band, steps=0, jacobians=0, chi2_start=_chi2(cx, prob, pt))
    pt, x, chi, why = _gn(cx, prob, pt, x, cols, w, out["chi2_start"], max_steps, out)
    out.update(model=pt.model, x=x[:ne], chi2=chi, reason=why, eigensolutions=prob.n_eigensolutions,
               others={nm: x[off:off + e.size].copy() for nm, _, off, e in ps.blocks[1:]})
    return out


def _chi2(cx, prob, pt) -> float:
    """The discovery's misfit of the model of ``pt``, from the modes its evaluation computed."""
    kept = prob.kept(pt.model)
    if kept is None:
        return float(cx.misfit.evaluate(pt.model)["chi2"])
    _, lam, V, _ = kept
    f = np.sqrt(np.maximum(lam, 0.0)) / (2.0 * np.pi)
    rows = cx.misfit.rows(pt.model)
    Vs = np.where((rows >= 0)[:, None], V[np.maximum(rows, 0)], 0.0)
    return float(cx.misfit.evaluate_modes(f, Vs)["chi2"])


def _gn(cx, prob, pt, x, band, w, chi, max_steps, out, cap=0.7, rconds=(1e-10, 1e-8, 1e-6), tries=5):
    """Gauss-Newton on ``v = w ln(1 + x[band])`` with a Levenberg-Marquardt fallback (one step:
    :func:`_step`). Returns (point, x, chi2, reason); ``out["history"]`` gets one dict per accepted
    step (chi2, the cap it had as ``radius``, and damped, capped, gain, nonlinear of :func:`_step`).

    Stops at the data's floor / critical chi2, when no step lowers the misfit, at ``max_steps``, or
    when it crawls (:data:`SLOW`): ``SLOW[0]`` steps together lowering chi2 less than ``SLOW[1]``
    times *and none of them an undamped step shortened by the cap*. A capped undamped step that
    is accepted is Gauss-Newton still far from the data and limited by the cap, not a crawl: on the
    17,940-DOF block's soft ball the first four such steps lowered chi2 2.31 -> 0.38 only (6x) and
    the next six reached 2.8e-12 (the floor 3.1e-10), quadratically at the end. A crawl is the
    damped fallback's: the undamped steps fail because the misfit left lies along directions the
    data barely see, where the modal properties are far from linear in the element parameters."""
    from .verdict import _at_floor

    def done(c):
        return c <= cx.crit if cx.has_std else _at_floor(cx, c)
    lam, hist, radius = [1e-6], [chi], cap
    out.setdefault("history", [])
    for _ in range(max_steps):
        if done(chi):
            return pt, x, chi, "finished"
        if cx.out_of_time():
            return pt, x, chi, "time"
        got, info = _step(prob, pt, x, band, w, lam, radius, rconds, tries)
        out["jacobians"] += 1
        if got is None:
            return pt, x, chi, "no decrease"
        x, pt = got
        chi = _chi2(cx, prob, pt)
        out["steps"] += 1
        out["history"].append(dict(info, chi2=chi, radius=radius))
        radius = _radius(radius, info, cap)
        hist.append(chi)
        recent = out["history"][-SLOW[0]:]
        if (len(hist) > SLOW[0] and hist[-1] > hist[-1 - SLOW[0]] / SLOW[1] and not done(chi)
                and not any(h["capped"] and not h["damped"] for h in recent)):
            return pt, x, chi, "slow"
    return pt, x, chi, "finished" if done(chi) else "max_steps"


def _radius(radius, info, cap):
    """The next step's cap: doubled (up to ``GROW[1]`` times ``cap``) after an undamped step that the
    cap shortened and whose misfit fell by at least ``GROW[0]`` of the linear prediction (the cap,
    not the model, limited it), halved back towards ``cap`` after a damped one."""
    if info["capped"] and not info["damped"] and info["gain"] >= GROW[0]:
        return min(2.0 * radius, GROW[1] * cap)
    return max(radius / 2.0, cap) if info["damped"] else radius


def _step(prob, pt, x, band, w, lam, cap, rconds, tries):
    """One accepted step from ``pt`` or None: first the minimum-norm steps of the SVD truncated at each
    of ``rconds`` (the shape residual's scale directions are null; the weakest directions the data
    see are dropped next); when none lowers the misfit, damped steps (``lam[0]`` times the largest
    singular value squared, adapted in place: / 10 on success, x 10 on failure, at most ``tries``).
    Every step's largest change is capped at ``cap``; every try costs one eigen-solution. Returns
    ((x, point) or None, info: damped, capped, gain = the last try's decrease of the misfit over its
    linear prediction's, nonlinear = how far the first undamped try's residual lies from its linear
    prediction, relative to the residual it was to remove).

    Why both: far from the data the undamped step overshoots (it must be shortened 30x on the
    648-DOF beam) and the damped one makes the progress; near them the misfit left lies along
    singular directions 1e-5 ... 1e-9 of the largest, which a damping at the scale of the largest
    filters out, and only the undamped step converges (a 1,710-DOF block: 1.8e-12 of the start after
    30 damped steps, 5.6e-20 after 4 undamped ones; docs/notes/discover8.md)."""
    J = prob.jacobian_at(pt, cols=band) * ((1.0 + x[band]) / w)[None, :]
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    g = U.T @ pt.r
    info = dict(damped=False, capped=False, nonlinear=np.nan)

    def trial(dv):
        f = min(1.0, cap / max(float(np.abs(dv / w).max()), 1e-300))
        info["capped"] = f < 1.0
        xn = x.copy()
        xn[band] = np.maximum(np.expm1(np.log1p(x[band]) + f * dv / w), -0.98)
        p = prob.at(xn, near=pt)
        lin = pt.r + f * (J @ dv)
        info["gain"] = float((pt.r @ pt.r - p.r @ p.r) / max(pt.r @ pt.r - lin @ lin, 1e-300))
        if np.isnan(info["nonlinear"]):
            miss = np.linalg.norm(p.r - pt.r - f * (J @ dv))
            info["nonlinear"] = float(miss / max(np.linalg.norm(pt.r), 1e-300))
        return xn, p
    for rc in rconds:
        keep = s > rc * s[0]
        got = trial(-(Vt[keep].T @ (g[keep] / s[keep])))
        if got[1].cost < pt.cost:
            return got, info
    info["damped"] = True
    for _ in range(tries):
        got = trial(-(Vt.T @ (s / (s ** 2 + lam[0] * s[0] ** 2) * g)))
        ok = got[1].cost < pt.cost
        lam[0] = max(lam[0] / 10.0, LAM_MIN) if ok else lam[0] * 10.0
        if ok:
            return got, info
    return None, info


def named_support(model: ParametricModel, x: np.ndarray, band: np.ndarray, value: float) -> np.ndarray:
    """The elements of ``band`` whose log-change passes half of the region's (``value``), their
    largest connected component (sorted element indices; the region named after the finish)."""
    from .geometry import components
    u0 = np.log1p(value)
    u = np.log1p(x[band])
    sel = band[u / u0 >= 0.5] if u0 != 0 else band[:0]
    parts = components(model, sel)
    return max(parts, key=len) if parts else sel
