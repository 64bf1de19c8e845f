"""The outcome of a discovery in words, and its status.

Status (the package's vocabulary, issue 20): ``converged`` only when the model with the named
effects reaches what the data determine -- chi2 at or below its critical value when the data carry
standard deviations; without them (noise-free or unweighted data) the whitened residual at the
noise-free floor, ``|r| <= 1e-6 max(|r_0|, sqrt(n_obs))`` (a fit "within an assumed noise" is not
converged: the assumed noise is stated). Otherwise ``not_identifiable`` (candidates at different
places tie within what the data can tell), ``time_limit`` (``max_seconds``), ``max_iter`` (the
``max_effects`` cap was reached with the misfit still beyond the noise) or ``stalled`` (no further
effect of the library lowers the misfit enough; the remaining misfit stated).
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import numpy as np
from numpy.typing import ArrayLike

from ..status import FLOOR, STATUSES, critical_chi2, significant_digits
from .naming import short

if TYPE_CHECKING:
    from ..model.parametric import ParametricModel
    from .context import Context, Effect

__all__ = ["status", "share", "top_nodes", "above", "effect_words", "tie_words", "FLOOR"]


def _floor(cx) -> float:
    """The whitened residual of noise-free data at their floor: ``FLOOR`` of the start, or what the
    data's own rounding leaves when they are written to few digits (a UFF file keeps 6): half a unit
    of the last digit of every relative frequency and shape entry, whitened by the assumed noise."""
    data = cx.data
    flex = data.frequencies_hz > 0
    q = [0.5 * 10.0 ** (1 - d) if 3 <= d <= 12 else 0.0
         for d in (significant_digits(data.frequencies_hz[flex]), significant_digits(data.shapes[:, flex]))]
    rounding = np.sqrt(np.count_nonzero(flex) * (q[0] / cx.ftol) ** 2
                       + data.shapes[:, flex].size * (q[1] / cx.stol) ** 2)
    return max(FLOOR * max(np.sqrt(cx.chi0), np.sqrt(cx.n_obs)), float(rounding))


def _at_floor(cx, chi):
    """Noise-free data fitted to their floor (:func:`_floor`)."""
    return np.sqrt(max(chi, 0.0)) <= _floor(cx)


def status(cx: Context, ev_after: dict, tie: bool = False, capped: bool = False, timed_out: bool = False,
           k: int = 0) -> tuple:
    """(status, reason in words) of a discovery whose final model evaluates to ``ev_after``; ``k``
    the effect strengths fitted (the critical chi2 has ``n_obs - k`` degrees of freedom, as in
    :func:`skfem_update.status.critical_chi2`). The status is one of :data:`skfem_update.status.STATUSES`."""
    code, why = _status(cx, ev_after, tie, capped, timed_out, k)
    assert code in STATUSES, code
    return code, why


def _status(cx, ev_after, tie, capped, timed_out, k):
    chi = float(ev_after["chi2"])
    if tie and timed_out:            # a search cut short: a better candidate may not have been fitted yet
        return "time_limit", (f"stopped at max_seconds = {cx.opt['max_seconds']:g} s with chi2 {chi:.3g}; the "
                              "candidates fitted so far tie (listed)")
    if tie:
        return "not_identifiable", "candidates at different places explain the data equally well (listed)"
    ok = cx.consistent(ev_after)
    crit = critical_chi2(cx.n_obs, k)
    if timed_out and not ok:
        return "time_limit", f"stopped at max_seconds = {cx.opt['max_seconds']:g} s with chi2 {chi:.3g}"
    if cx.has_std and ok and chi <= crit:
        return "converged", (f"chi2 {chi:.3g} <= critical {crit:.3g} ({cx.n_obs} observations, {k} strength(s); "
                             "measured standard deviations)")
    if not cx.has_std and _at_floor(cx, chi):
        rounded = _floor(cx) > FLOOR * max(np.sqrt(cx.chi0), np.sqrt(cx.n_obs))
        return "converged", (f"noise-free fit: whitened residual {np.sqrt(max(chi, 0)):.2g} at the floor "
                             + (f"the data's own rounding leaves ({_floor(cx):.2g}: the digits written)" if rounded
                                else f"({FLOOR:g} of the start)"))
    if ok:
        return "stalled", (f"chi2 {chi:.3g} is within the assumed noise ({100 * cx.ftol:g} % frequency, "
                           f"{100 * cx.stol:g} % shape: the data carry no standard deviations) but not at the "
                           f"noise-free floor ({FLOOR:g} of the start)")
    if timed_out:
        return "time_limit", f"stopped at max_seconds = {cx.opt['max_seconds']:g} s with chi2 {chi:.3g}"
    if capped:
        return "max_iter", f"max_effects = {cx.opt['max_effects']} reached and {above(cx, ev_after)}"
    return "stalled", f"no further effect of the library lowers the misfit enough: {above(cx, ev_after)}"


def share(x: float) -> str:
    p = 100.0 * x
    return f"{p:.0f} %" if p < 99 or p == 100 else f"{p:.4g} %"


def top_nodes(model: ParametricModel, node_res: ArrayLike, k: int = 3) -> str:
    order = [int(n) for n in np.argsort(node_res, kind="stable")[::-1][:k]]
    out = []
    for n in order:
        xy = "" if model.points is None else " (" + ", ".join(f"{c:.3g}" for c in np.asarray(model.points)[n]) + ")"
        out.append(f"node {n}{xy}")
    return ", ".join(out)


def above(cx: Context, ev: dict) -> str:
    """Why a model is not consistent with the data, in words (chi2 or a frequency beyond the noise)."""
    J, z = float(ev["chi2"]), cx.zmax(ev)
    if J > cx.crit:
        return f"chi2 {J:.3g} > threshold {cx.crit:.3g}"
    if z > cx.zcrit:
        return (f"chi2 {J:.3g} <= threshold {cx.crit:.3g}, but the largest frequency error is {z:.2g} sigma > "
                f"{cx.zcrit:.2g}")
    return (f"chi2 {J:.3g} <= threshold {cx.crit:.3g} and every frequency within {cx.zcrit:.2g} sigma of the "
            "assumed noise, but not at the noise-free floor")


def effect_words(cx: Context, effects: Sequence[Effect], ev_final: dict, explained: float, rows: Sequence[dict],
                 node_res: ArrayLike, model: ParametricModel) -> str:
    """The outcome in words: the effect(s), the share of the gap, and what is still missing."""
    words = " + ".join(e.description for e in effects)
    if cx.consistent(ev_final):
        if cx.has_std:
            left = "what is left is within the noise"
        elif _at_floor(cx, float(ev_final["chi2"])):
            left = "the noise-free data are fitted to their floor"
        else:
            left = ("what is left is within the assumed noise -- the data carry no standard deviations -- "
                    "but not at the noise-free floor")
        return f"{words}; explains {share(explained)} of the gap ({left})"
    n = cx.opt["n_runner_up"]
    nxt = "; ".join(f"{short(x['kind'], x['location'])} ({100 * max(0.0, x['explained']):.0f} %)"
                    for x in rows[1:1 + n] if not x.get("null"))
    one = "one effect" if len(effects) == 1 else f"these {len(effects)} effects"
    return (f"{words}; explains {share(explained)} of the gap, but what is left ({above(cx, ev_final)}) is beyond "
            f"the noise: the data are not explained by {one} of the library alone; the residual still "
            f"concentrates at {top_nodes(model, node_res)}" + (f"; next-best candidates: {nxt}" if nxt else ""))


def tie_words(cx: Context, rows: Sequence[dict], fits: Sequence[tuple], w: int, ties: Sequence[int]) -> str:
    """Words for candidates at different places that the data cannot tell apart: each place with its
    strength and misfit, the margin that makes it a tie, and (with standard deviations) the
    no-effect critical chi2."""
    group = [w] + list(ties)
    names = "; ".join(_place(cx, rows[i], fits[i][0]) for i in group[:6])
    more = f"; and {len(group) - 6} more" if len(group) > 6 else ""
    ex = min(rows[i]["explained"] for i in group)
    scale = ("BIC = chi2 + the price of its parameters" if cx.has_std else
             "BIC with the noise variance estimated from the residual")
    crit = f"; the no-effect critical chi2 is {cx.crit:.4g}" if cx.has_std else ""
    return (f"the data cannot tell apart {len(group)} candidates at different places that each explain "
            f">= {100 * max(ex, 0.0):.0f} % of the misfit ({names}{more}; a place ties when its {scale} is "
            f"within the margin {cx.opt['tie_margin']:g} of the best's (a candidate of another kind: and its "
            f"held-out modes are predicted no worse){crit}): "
            f"{cx.n_obs} observations ({cx.misfit.r} flexible mode(s) at {cx.misfit.ns} sensor(s)) do not fix "
            "where the effect is, so none is named (the places listed are those fitted; others may explain the "
            "data as well)")


def _place(cx, row, cand):
    """One tied candidate in words: kind and place (a patch: its size, strength and centre), chi2 and BIC."""
    fit = f"chi2 {row['chi2']:.4g}, BIC {row['bic']:.4g}"
    if not row["kind"].startswith("regional") or cand.elements is None:
        return f"{short(row['kind'], row['location'])}: {fit}"
    from .geometry import patch_centre
    model = cand.base or cx.model
    c, _ = patch_centre(model, cand.elements)
    par = "E" if row["kind"] == "regional_stiffness_change" else "rho"
    xyz = ", ".join(f"{v:.3g}" for v in c)
    return (f"{row['kind'].replace('_', ' ')} {par} {100 * row['strength']:+.3g} % over {len(cand.elements)} "
            f"elements centred at ({xyz}): {fit}")
