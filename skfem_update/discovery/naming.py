"""An effect in plain words, with location and magnitude."""
from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import numpy as np

if TYPE_CHECKING:
    from ..model.parametric import ParametricModel

__all__ = ["describe", "short", "unit_names", "drawing"]


def _fmt(x):
    return f"{x:.3g}"


def _pct(x):
    """Relative change in percent with enough digits to never print a non-zero change as 0.0 %."""
    p = 100.0 * x
    if p == 0 or abs(p) >= 0.1:
        return f"{p:+.1f} %"
    return f"{p:+.2g} %"


def unit_names(units: tuple[str, str] | None) -> tuple[str, str, str, str]:
    """(stiffness, rotational stiffness, mass, per-length suffix) unit strings ('' without units)."""
    if not units:
        return "", "", "", ""
    force, length = units
    return f" {force}/{length}", f" {force} {length}/rad", f" {force} s^2/{length}", f"/{length}"


def describe(kind: str, loc: Sequence, value: float, model: ParametricModel, units: tuple[str, str] | None,
             meta: dict | None = None, elements: Sequence[int] = ()) -> tuple[str, str]:
    """(description, units) of an effect."""
    meta = meta or {}
    ku, kru, mu, per = unit_names(units)
    if kind in ("support_spring", "ground_spring"):
        node, d = loc
        rot = d.startswith("r")
        u = kru if rot else ku
        what = "rotational" if rot else "translational"
        where = (f"at support node {node} ({d} released)" if kind == "support_spring"
                 else f"to ground at node {node} ({d})")
        return f"{what} spring {where}, k = {_fmt(value)}{u}", u.strip()
    if kind == "added_mass":
        xy = ", ".join(_fmt(c) for c in np.asarray(model.points)[loc[0]]) if model.points is not None else ""
        return f"lumped mass at node {loc[0]}{f' ({xy})' if xy else ''}, m = {_fmt(value)}{mu}", mu.strip()
    if kind == "elastic_support":
        where, dirs = loc[:2]
        variant = loc[2] if len(loc) > 2 else "lumped"
        state = "released from its fixed support onto" if meta.get("fixed") else "held by"
        nodes = meta.get("nodes", ())
        if variant == "per node":
            return (f"elastic support along the boundary {where} ({len(nodes)} nodes, {state} an equal spring "
                    f"at each node in {dirs.replace('+', ', ')}), k = {_fmt(value)}{ku} per node"), ku.strip()
        u = (ku + per) if ku else ""
        how = "consistent (k int N_i N_j)" if variant == "consistent" else "lumped to the nodes"
        return (f"elastic support along the boundary {where} ({len(nodes)} nodes, {state} a distributed "
                f"spring in {dirs.replace('+', ', ')}, {how}), k = {_fmt(value)}{u} per unit "
                f"{'length' if model.points is None or np.asarray(model.points).shape[1] == 2 else 'area'}"), u.strip()
    if kind == "joint_flexibility":
        node, e = loc
        nodes = "" if model.cells is None else f" (nodes {'-'.join(str(int(n)) for n in np.asarray(model.cells)[e])})"
        return (f"flexible joint at node {node}: element {e + 1}{nodes} held to the node by a rotational spring "
                f"(semi-rigid connection), k = {_fmt(value)}{kru}"), kru.strip()
    if kind in ("global_stiffness_change", "global_mass_change"):
        par = "E" if kind == "global_stiffness_change" else "rho"
        other = "rho" if par == "E" else "E"
        return (f"global {'stiffness' if par == 'E' else 'mass'} change: all {par} {_pct(value)} (modal data "
                f"cannot tell it from all {other} {_pct(1.0 / (1.0 + value) - 1.0)})"), f"relative change of {par}"
    if kind in ("regional_stiffness_change", "regional_mass_change"):
        return _regional_words(kind, loc, value, model, elements)
    e = loc[0]
    if meta.get("part"):
        par = meta["part"]
        if kind == "stiffness_change":
            return f"stiffness change of matrix part {par!r}: factor {_pct(value)}", f"relative change of {par}"
        return f"mass change of matrix part {par!r}: factor {_pct(value)}", f"relative change of {par}"
    nodes = "" if model.cells is None else f" (nodes {'-'.join(str(int(n)) for n in np.asarray(model.cells)[e])})"
    if kind == "missing_member":
        return f"missing member: element {e + 1}{nodes} carries nothing", "relative change of A"
    if kind == "stiffness_change":
        return f"stiffness change of element {e + 1}{nodes}: E {_pct(value)}", "relative change of E"
    if kind == "mass_change":
        return f"mass change of element {e + 1}{nodes}: rho {_pct(value)}", "relative change of rho"
    raise ValueError(f"unknown effect kind {kind!r}")


def _regional_words(kind, loc, value, model, elements):
    """(words, units) of a regional change: strength, size, share of the model, where its centre is."""
    from .geometry import components, element_sizes, patch_centre
    par = "E" if kind == "regional_stiffness_change" else "rho"
    els = np.asarray(elements if len(elements) else loc)
    sz = element_sizes(model)
    share = float(sz[els].sum() / max(sz.sum(), 1e-300))
    cen = ""
    if model.points is not None and model.cells is not None:
        c, is_centroid = patch_centre(model, els)
        parts = len(components(model, els))
        cen = (f", {'centred at' if is_centroid else 'around'} ({', '.join(_fmt(x) for x in c)})"
               + (f", in {parts} separate parts" if parts > 1 else ""))
    word = "stiffness" if par == "E" else "mass"
    return (f"regional {word} change: {par} {_pct(value)} over {els.size} elements "
            f"({100 * share:.2g} % of the {_measure(model)}{cen})"), f"relative change of {par}"


def _measure(model) -> str:
    """What a patch's share is a share of: the model's length, area or volume."""
    if model.cell_type == "line":
        return "length"
    return "area" if model.cell_type in ("triangle", "quad") else "volume"


def short(kind: str, loc: Sequence) -> str:
    """Compact label of a candidate for lists of runners-up."""
    if kind.startswith("regional"):
        return f"{kind} over {len(loc)} elements"
    if kind.startswith("global"):
        return kind
    return f"{kind} at {tuple(loc)}"


def drawing(kind: str, loc: Sequence, value: float, units: tuple[str, str] | None, model: ParametricModel) -> dict:
    """Keyword arguments of :func:`skfem_update.reporting.viz.render_effect_map` for the continuum, joint and
    global kinds (region patch, boundary spring, joint spiral, global tint); ValueError otherwise."""
    loc = tuple(loc)
    u = f" {units}" if units else ""
    if kind in ("regional_stiffness_change", "regional_mass_change"):
        par = "E" if kind == "regional_stiffness_change" else "rho"
        word = ("stiffer" if value > 0 else "softer") if par == "E" else ("heavier" if value > 0 else "lighter")
        return dict(kind="region", elements=[int(e) for e in loc], value=float(value),
                    label=f"{len(loc)} elements: {par} {_pct(value)}",
                    legend=f"filled {'red' if value > 0 else 'blue'} patch + black outline = region of "
                           f"{len(loc)} elements, {word} ({par} {_pct(value)})")
    if kind == "elastic_support":
        from .geometry import boundary_sets
        where, dirs = loc[:2]
        bs = next((b for b in boundary_sets(model) if b["where"] == where), None)
        if bs is None:
            raise ValueError(f"no straight boundary {where!r} on this model")
        return dict(kind="boundary_spring", nodes=[int(n) for n in bs["nodes"]], direction=tuple(bs["normal"]),
                    label=f"{where}: k = {_fmt(value)}{u} ({dirs.replace('+', ', ')})",
                    legend=f"orange boundary + zig-zags + hatch = elastic support along {where} "
                           f"(distributed spring in {dirs.replace('+', ', ')})")
    if kind == "joint_flexibility":
        node, e = (int(x) for x in loc)
        return dict(kind="joint", node=node, element=e, direction=(0.0, 0.0, 1.0),
                    label=f"joint {node}, element {e + 1}: k = {_fmt(value)}{u}",
                    legend=f"orange spiral + orange member = element {e + 1} held to node {node} by a rotational "
                           f"spring (semi-rigid joint)")
    if kind in ("global_stiffness_change", "global_mass_change"):
        par = "E" if kind == "global_stiffness_change" else "rho"
        return dict(kind="global", value=float(value), label=f"all elements: {par} {_pct(value)}",
                    legend=f"every element tinted {'red' if value > 0 else 'blue'} = global change, all {par} "
                           f"{_pct(value)}")
    raise ValueError(f"no drawing for effect kind {kind!r}")
