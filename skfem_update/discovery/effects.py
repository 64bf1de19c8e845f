"""Effects in the model: rebuild, compose, joint refits of several strengths, and the search for
further effects (with exchange and backward elimination passes).

An effect is a key ``(kind, location, suffix, elements)`` and a strength. Joint fits of several
strengths run on a joint reduced family at the analytical model's base point (every effect's
basis columns together, :func:`~.reanalysis.family`) when all effects are reducible and act on
different elements and DOF; otherwise (small models, frames with joint releases) on the composed
model itself.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import numpy as np

from ..optimize.solvers import levenberg_marquardt
from .context import Context
from .fitting import Evaluator, heldout
from .library import library, regional_candidate
from .naming import short
from .reanalysis import BasePoint, family
from .screening import jacobians, linearization_at
from .search import explain, penalty

if TYPE_CHECKING:
    from ..linalg.sensitivity import ModalLinearization
    from ..model.parametric import ParametricModel
    from .library import Candidate

__all__ = ["State", "rebuild", "compose", "joint_fit", "effect_columns", "further_effects", "exchange", "eliminate",
           "point_at"]

ERRORS = (ValueError, RuntimeError, np.linalg.LinAlgError, ArithmeticError)


def rebuild(base: ParametricModel, kind: str, location: Sequence, suffix: str, elements: Sequence[int] = (),
            point: BasePoint | None = None, directions: bool = True) -> Candidate:
    """The candidate ``(kind, location)`` on ``base`` (with its directions unless ``directions`` is
    False: building the model needs none)."""
    if kind.startswith("regional"):
        return regional_candidate(base, kind, elements, suffix, point=point)
    cs = library(base, [kind], suffix=suffix, with_directions=directions, only={(kind, tuple(location))})
    if not cs:
        raise ValueError(f"cannot rebuild {kind} at {location}")
    cs[0].point = point
    return cs[0]


def compose(model: ParametricModel, keys: Sequence[tuple],
            values: Sequence[float]) -> tuple[ParametricModel, list[Candidate]]:
    """``model`` with effects ``keys`` ((kind, location, suffix, elements)) at strengths ``values``."""
    m, cs = model, []
    for (kind, loc, sfx, els), v in zip(keys, values):
        c = rebuild(m, kind, loc, sfx, els, directions=False)
        m = c.build(v)
        cs.append(c)
    return m, cs


def point_at(cx: Context, model: ParametricModel) -> tuple[BasePoint, dict]:
    """A base point of ``model`` and the misfit evaluated on its modes."""
    p = BasePoint(model, cx.misfit.n_modes(model), cx.misfit.sigma)
    cx.all_points.append(p)
    rows = cx.misfit.rows(model)
    Vs = np.where((rows >= 0)[:, None], p.V[np.maximum(rows, 0)], 0.0)
    return p, cx.misfit.evaluate_modes(p.f, Vs, V=p.V, rows=rows)


def _joint_make(cx, keys):
    """values -> evaluand of the model with all effects: a joint reduced family on the analytical
    model's base point when it applies, else the composed model."""
    model, point = cx.model, cx.point
    if not point.dense:
        probes = [rebuild(model, k, l, s, e, point=point) for k, l, s, e in keys]
        els = [set(p.elements) for p in probes]
        disjoint = all(not (els[i] & els[j]) for i in range(len(els)) for j in range(i))
        if all(p.reducible for p in probes) and disjoint:
            try:
                fam = family(point, model, [p.term() for p in probes], cx.misfit.data.dofs, cx.misfit.n_modes(model))
            except ERRORS:
                fam = None
            if fam is not None:
                return lambda values: fam.modes([(-1.0 if p.n_params == 0 else v) for p, v in zip(probes, values)])
    return lambda values: compose(model, keys, values)[0]


def joint_fit(cx: Context, keys: Sequence[tuple], values: Sequence[float],
              max_iter: int = 10) -> tuple[float, list, dict | None]:
    """Levenberg-Marquardt on all strengths together (search variables of each effect). Returns
    (chi2, values, evaluate dict)."""
    model, misfit = cx.model, cx.misfit
    _, probe = compose(model, keys, values)
    free = [i for i, c in enumerate(probe) if c.n_params]
    make = _joint_make(cx, keys)

    def vals_of(x):
        v = list(values)
        for i, xi in zip(free, x):
            v[i] = probe[i].value(float(xi))
        return v
    F = Evaluator(misfit, lambda x: make(vals_of(x)))
    if not free:
        e = F([0.0])
        return (np.inf if e is None else e["chi2"]), list(values), e
    lo = np.array([probe[i].lo for i in free], dtype=float)
    hi = np.array([probe[i].hi for i in free], dtype=float)
    obj = misfit.over(F.make, len(free), h=1e-5 * (hi - lo))
    x0 = np.clip(np.array([probe[i].var(values[i]) for i in free], dtype=float), lo, hi)
    start = obj.at(x0)
    if not np.isfinite(start.cost):
        return np.inf, list(values), None
    out = levenberg_marquardt(obj, start.x, np.arange(len(free)), lo, hi, max_iter, 1e-10, start=start)
    p = out["point"]
    return float(p.state["chi2"]), vals_of(p.x), p.state


def effect_columns(cx: Context, point: BasePoint, ev: dict, lin: ModalLinearization, keys: Sequence[tuple],
                   values: Sequence[float]) -> np.ndarray | None:
    """Residual derivatives (n_res, m) at ``point`` (the model with the effects ``keys``) along each
    effect's own parameter: the screening of a further effect projects them out (their strengths
    stay free). Directions from the composed model's parameter groups; only their span matters."""
    cur = point.model
    _, cands = compose(cx.model, keys, values)
    dirs = []
    for c in cands:
        if not c.n_params:
            continue
        d = _parameter_direction(cur, c)
        if d is not None:
            dirs.append(d)
    if not dirs:
        return None
    return jacobians(cur, cx.misfit, ev, dirs, lin)


def _parameter_direction(cur, c):
    """A direction candidate on ``cur`` along the effect's parameter (its group's element matrices)."""
    from .library import Candidate, _assemble_free
    for g in cur.groups:
        if c.param not in g.params:
            continue
        if g is cur.groups[0] and c.elements:
            els = np.asarray(c.elements, dtype=np.int64)
        else:
            els = np.arange(g.nelements)
        out = {}
        for which in ("K", "M"):
            if which in g.enters(c.param):
                L = g.dlocal(which, c.param, els) * g._vals(which)[c.param][els][:, None, None]
                out[which] = _assemble_free(cur, g.dofs[els], L)
        if out:
            return Candidate(c.kind, c.location, c.build, dK=out.get("K"), dM=out.get("M"), base=cur)
    return None


def further_effects(cx: Context, st: State) -> None:
    """Further effects while the misfit is beyond the noise: screen again on the model with the
    effects so far (``st``, changed in place), refit all strengths jointly; add one when it lowers
    the BIC by ``min_evidence`` and its held-out misfit is below the current one."""
    o = cx.opt
    while len(st.keys) < o["max_effects"] and not cx.out_of_time():
        sfx = f"_{len(st.keys) + 1}"
        try:
            point, ev = st.current(cx)
            if cx.consistent(ev):
                return
            lin = linearization_at(point, ev)
            lin.base_model = point.model
            others = effect_columns(cx, point, ev, lin, st.keys, st.values)
            r2, f2, _, st.node_scores = explain(cx, point, ev, suffix=sfx,
                                                exclude=[(k, l) for k, l, _, _ in st.keys], others=others)
        except ERRORS:
            return
        pairs = [(r, f) for r, f in zip(r2, f2) if not r["null"]]
        if not pairs:
            st.note += "; no further candidate changes the model"
            return
        r, c2, k2, vv = _best_joint(cx, st, pairs, sfx)
        held = _heldout_joint(cx, st, c2, k2, vv)
        r.update(held)
        if not (r["bic"] <= st.chi1 - o["min_evidence"] and r["heldout"] < st.press):
            st.note += (f"; no further effect (best {short(r['kind'], r['location'])}: BIC {r['bic']:.3g} vs "
                        f"chi2 {st.chi1:.3g} of the model so far, held-out chi2 {r['heldout']:.3g} vs "
                        f"{st.press:.3g})")
            return
        st.add(k2, vv, r, [dict(x, effect=len(st.keys) + 1) for x, _ in pairs[:max(1, o["n_runner_up"] + 1)]])
        st.note += f"; effect {len(st.keys)}: strengths refitted jointly"


def _heldout_joint(cx, st, c2, k2, vv):
    """Held-out modes check of the newest effect with the others at their joint values."""
    prev_model, _ = compose(cx.model, st.keys, vv[:-1])
    c2b = rebuild(prev_model, c2.kind, c2.location, k2[2], c2.elements)
    e2 = cx.misfit.evaluate(c2b.build(vv[-1]))
    return heldout(c2b, cx.misfit, dict(s=c2b.var(vv[-1]) if c2b.n_params else 0.0, value=vv[-1], e=e2,
                                        J=None, chi2=e2["chi2"]))


def _best_joint(cx, st, pairs, sfx):
    """Joint refits of the best candidates by the joint linear screening and by their conditional
    fits; returns (row, candidate, key, strengths) of the lowest joint BIC."""
    n_joint = cx.opt["n_joint"]
    lin_first = sorted(range(len(pairs)), key=lambda i: pairs[i][0]["linear_rank"])[:n_joint]
    best = None
    for i in dict.fromkeys(lin_first + list(range(min(n_joint, len(pairs))))):
        r, (c2, fit2) = pairs[i]
        k2 = (c2.kind, tuple(c2.location), sfx, tuple(c2.elements))
        v2 = fit2["value"] if c2.n_params else -1.0
        try:
            J, vv, _e = joint_fit(cx, st.keys + [k2], st.values + [v2])
        except ERRORS:
            continue
        r.update(conditional_chi2=r["chi2"], chi2=J, joint_strengths=vv, bic=J + penalty(c2, cx.ln),
                 explained=1.0 - J / cx.chi0)
        if best is None or r["bic"] < best[0]["bic"]:
            best = (r, c2, k2, vv)
    if best is None:
        raise ValueError("no joint refit succeeded")
    return best


def exchange(cx: Context, st: State) -> str:
    """Exchange passes: replace each effect by the best candidate screened with the other effects in
    place (a first effect fitted alone absorbs part of the second one); a replacement is kept when
    the joint BIC is lower by ``min_evidence``."""
    notes = []
    keys, values, chi1, rows = st.keys, st.values, st.chi1, st.chosen
    for i in range(len(keys)):
        if cx.out_of_time() or chi1 <= cx.crit:
            break
        rest_k, rest_v = keys[:i] + keys[i + 1:], values[:i] + values[i + 1:]
        sfx = keys[i][2]
        try:
            base, _ = compose(cx.model, rest_k, rest_v)
            point, ev = point_at(cx, base)
            lin = linearization_at(point, ev)
            lin.base_model = base
            others = effect_columns(cx, point, ev, lin, rest_k, rest_v)
            r1, f1, _, _ = explain(cx, point, ev, suffix=sfx + "_x", exclude=[(k, l) for k, l, _, _ in keys],
                                   others=others)
            point.free_factorization()
        except ERRORS:
            continue
        pen_old = sum(penalty(rebuild(cx.model, *k), cx.ln) for k in keys)
        pen_i = penalty(rebuild(cx.model, *keys[i]), cx.ln)
        best = _best_replacement(cx, keys, values, i, sfx, [(r, f) for r, f in zip(r1, f1) if not r["null"]],
                                 pen_old, pen_i)
        if best is not None and best[0] <= chi1 + pen_old - cx.opt["min_evidence"]:
            notes.append(f"effect {i + 1} replaced by {short(best[4]['kind'], best[4]['location'])}")
            keys, values, chi1 = best[2], best[3], best[1]
            rows = rows[:i] + [best[4]] + rows[i + 1:]
    st.keys, st.values, st.chi1, st.chosen = keys, values, chi1, rows
    return ("; exchange pass: " + ", ".join(notes)) if notes else ""


def _best_replacement(cx, keys, values, i, sfx, pairs, pen_old, pen_i):
    n_joint = cx.opt["n_joint"]
    lin_first = sorted(range(len(pairs)), key=lambda j: pairs[j][0]["linear_rank"])[:n_joint]
    best = None
    for j in dict.fromkeys(lin_first + list(range(min(n_joint, len(pairs))))):
        r, (c, f) = pairs[j]
        k1 = (c.kind, tuple(c.location), sfx, tuple(c.elements))
        kk = keys[:i] + [k1] + keys[i + 1:]
        vv0 = values[:i] + [f["value"] if c.n_params else -1.0] + values[i + 1:]
        try:
            J, vv, _ = joint_fit(cx, kk, vv0)
        except ERRORS:
            continue
        tot = J + pen_old - pen_i + penalty(c, cx.ln)
        if best is None or tot < best[0]:
            best = (tot, J, kk, vv, dict(r, chi2=J, bic=J + penalty(c, cx.ln), joint_strengths=vv,
                                         explained=1.0 - J / cx.chi0))
    return best


def eliminate(cx: Context, st: State) -> str:
    """Backward elimination: drop an effect when the others, refitted without it, have a lower BIC, or
    explain the data without it (chi2 at or below its critical value: a further effect is searched
    only when the ones found leave the chi2 above it, so one that an exchange made unnecessary goes)."""
    note = []
    keys, values, chi1, rows = st.keys, st.values, st.chi1, st.chosen
    while len(keys) > 1:
        pen = [penalty(rebuild(cx.model, *k), cx.ln) for k in keys]
        best, fewest = None, None
        for i in range(len(keys)):
            kk, vv = keys[:i] + keys[i + 1:], values[:i] + values[i + 1:]
            kk = [(k, l, "" if j == 0 else f"_{j + 1}", e) for j, (k, l, _, e) in enumerate(kk)]
            try:
                J, v2, _ = joint_fit(cx, kk, vv)
            except ERRORS:
                continue
            tot = J + sum(pen) - pen[i]
            if best is None or tot < best[0]:
                best = (tot, J, i, kk, v2)
            if fewest is None or J < fewest[1]:
                fewest = (tot, J, i, kk, v2)
        if best is None or best[0] >= chi1 + sum(pen):
            if fewest is None or fewest[1] > cx.crit:
                break
            best = fewest
        _, chi1, i, keys, values = best
        note.append(f"effect {i + 1} ({short(rows[i]['kind'], rows[i]['location'])}) dropped")
        rows = rows[:i] + rows[i + 1:]
    st.keys, st.values, st.chi1, st.chosen = keys, values, chi1, rows
    return ("; backward elimination: " + ", ".join(note)) if note else ""


# ------------------------------------------------------------------ state of the effects found
class State:
    """The effects found so far: keys, strengths, their joint chi2 (reduced fits), the model."""

    def __init__(self, cx: Context, cand: Candidate, fit: dict, row: dict, rows: Sequence[dict]):
        self.cx = cx
        self.keys = [(cand.kind, tuple(cand.location), "", tuple(cand.elements))]
        self.values = [fit["value"] if cand.n_params else -1.0]
        self.chi1 = float(fit["chi2"])
        self.press = row["heldout"]
        self.chosen, self.all_rows = [row], list(rows)
        self.note = f"strength fitted by Gauss-Newton on the misfit ({fit['evaluations']} evaluations)"
        self.cur = cand.build(self.values[0])
        self.node_scores = None
        self._point = None

    def current(self, cx: Context) -> tuple[BasePoint, dict]:
        """(base point, evaluation) of the model with the effects so far (built once per change; the
        previous point's factorization is freed)."""
        if self._point is None or self._point[0] is not self.cur:
            if self._point is not None:
                self._point[1].free_factorization()
            self._point = (self.cur,) + point_at(cx, self.cur)
        return self._point[1], self._point[2]

    def add(self, key: tuple, values: Sequence[float], row: dict, rows: Sequence[dict]) -> None:
        self.keys.append(key)
        self.values = list(values)
        self.cur, _ = compose(self.cx.model, self.keys, self.values)
        self.chi1, self.press = float(row["chi2"]), row["heldout"]
        self.chosen.append(row)
        self.all_rows += rows

    def reset_model(self) -> None:
        self.cur, _ = compose(self.cx.model, self.keys, self.values)
