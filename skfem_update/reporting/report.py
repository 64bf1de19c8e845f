"""One folder per updating run: PNG figures, ``summary.json`` and an ``index.html`` showing them.

:func:`report` takes the result of :func:`skfem_update.update` (or of
:func:`skfem_update.discover`) and writes

* ``map_<parameter>.png``: each updated parameter's relative change drawn on the structure
  (PyVista, :func:`skfem_update.viz.render_parameter_map`), one per effective product
  (``map_effective_EA.png``; ``map_effective_rhoA.png``, mass per length, when rho is updated)
  too, with the sensors marked, each quantity's own true change (when known) dashed, and the
  result's ``regions`` (continua) outlined;
* ``changes.png`` (bars per element, paper Fig. 3), ``frequency_errors.png`` (Fig. 2),
  ``mac.png``, ``history.png``, ``parameter_sets.png`` (Table 1), ``orthogonality.png``
  (Fig. 15), ``strain_energy.png`` (Fig. 12), ``expansion_errors.png`` (Fig. 14), each when
  the result has the data for it (what was skipped, and why, is in ``summary.json``);
* ``effect.png`` (a :func:`skfem_update.discover` report with an effect): where the effect is,
  on the analytical model in grey (:func:`skfem_update.viz.render_effect_map`): a spring symbol
  at its node and DOF, a sphere for a point mass, the changed or missing element highlighted;
  first on the page, under the effect's description;
* ``summary.json``: ``result.summary()`` plus ``"run_id"``, ``"files"``, ``"skipped"``,
  ``"element_numbering"``, ``"headline"`` (the frequency errors of the well-paired flexible
  modes, with the weakly paired and unpaired ones listed), ``"report_seconds"`` (per figure)
  and, where they apply, ``"truth_changes"``, ``"mac_subspace_before/after"`` (repeated pairs),
  ``"history_events"`` and ``"regions"``. Strict JSON: a NaN or infinity is ``null``, and
  ``"null_reasons"`` says why (a rigid-body mode, an unpaired mode, ...);
* ``index.html``: everything on one page, with a table of the key numbers;
* ``.skfem-update-manifest.json``: the run id and the files written (with their sizes). A later
  report into the same folder drops the files listed there (no stale figures of an earlier run),
  keeps other files, and refuses to replace them unless ``overwrite=True``.

With more than :data:`BAR_LIMIT` elements (continua) the per-element bar charts become
summaries: the distribution of the change, one bar per located region (``regions``), the largest
single changes named with their region (or "outside"), and each mode's strain energy share in
the regions against their share of the area or volume. Captions and map legends name the
located regions, not the single largest element.

The folder is written atomically (:mod:`skfem_update.outdir`): everything goes into a temporary
folder beside it, which replaces it as a whole when complete, under an exclusive writer lock.
An interrupt, a full disk or an error leave the previous report (or no folder); every PNG,
``summary.json`` and ``index.html`` carry the run id (:func:`skfem_update.outdir.verify_report`
reads a folder back).

:func:`paper_index` writes the page linking the paper examples' reports (``skfem-update paper``).

The result is duck-typed: any object with the attributes documented in :func:`report` works.
"""
from __future__ import annotations

import html
import json
import math
import re
import os
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from ..correlation import REPEATED_RTOL, clusters, modes_needed
from ..model.geometry import cell_measures
from .outdir import (
    MANIFEST,
    WRITE_ERRNOS,
    ReportWriteError,
    Staging,
    check_folder,
    folder_lock,
    new_run_id,
    previous_files,
    write_atomic,
)

if TYPE_CHECKING:
    from ..discovery.core import DiscoveryReport
    from ..model.parametric import ParametricModel
    from ..result import UpdateResult

__all__ = ["MANIFEST", "check_out_dir", "paper_index", "paper_rows", "report", "strict_json"]

_DIR = {"ux": (1.0, 0.0, 0.0), "uy": (0.0, 1.0, 0.0), "uz": (0.0, 0.0, 1.0)}
_AXIS = {"rx": (1.0, 0.0, 0.0), "ry": (0.0, 1.0, 0.0), "rz": (0.0, 0.0, 1.0)}


def _plain(x, path: tuple, nulls: list):
    """Plain JSON types; a NaN or infinity becomes None and its path is appended to ``nulls``."""
    if isinstance(x, dict):
        return {str(k): _plain(v, path + (str(k),), nulls) for k, v in x.items()}
    if isinstance(x, np.ndarray):
        x = x.tolist()
    if isinstance(x, (list, tuple)):
        if len(x) > 8 and all(type(v) in (float, int) for v in x):        # long numeric lists: one pass
            a = np.asarray(x, dtype=float)
            bad = np.flatnonzero(~np.isfinite(a))
            out = list(x)
            for i in bad:
                out[i] = None
                nulls.append(path + (int(i),))
            return out
        return [_plain(v, path + (i,), nulls) for i, v in enumerate(x)]
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, (float, np.floating)):
        if math.isfinite(float(x)):
            return float(x)
        nulls.append(path)
        return None
    if x is None or isinstance(x, (str, int)):
        return x
    return str(x)                                  # a Path, a complex number, ...: its text


def _path_text(path: tuple) -> str:
    return "".join(f"[{p}]" if isinstance(p, int) else (f".{p}" if k else p) for k, p in enumerate(path))


def strict_json(obj: Any, reason: Callable[[tuple], str] | None = None, indent: int | None = 2) -> str:
    """``obj`` as strict JSON text (no NaN, no Infinity): each non-finite number is null, and
    ``"null_reasons"`` says why, per list: ``{"frequency_error_after": [{"entries": [3], "reason":
    "..."}]}``. ``reason(path)`` gives the words for one null (``path``: the keys and indices
    leading to it); default "not a finite number (NaN or infinity) in the result".

    Examples
    --------
    >>> s = strict_json({"e": [0.1, float("nan")]}, indent=None)
    >>> s[:53]
    '{"e": [0.1, null], "null_reasons": {"e": [{"entries":'
    >>> json.loads(s)["null_reasons"]["e"][0]["reason"]
    'not a finite number (NaN or infinity) in the result'
    """
    nulls: list = []
    plain = _plain(obj, (), nulls)
    if nulls and isinstance(plain, dict):
        groups: dict = {}
        for path in nulls:
            where, last = (path[:-1], path[-1]) if path and isinstance(path[-1], int) else (path, None)
            words = (reason(path) if reason is not None else None) or \
                "not a finite number (NaN or infinity) in the result"
            by_reason = groups.setdefault(_path_text(where), {})
            by_reason.setdefault(words, []).append(last)
        plain["null_reasons"] = {k: [{"entries": [e for e in v if e is not None], "reason": w}
                                     for w, v in g.items()] for k, g in groups.items()}
    return json.dumps(plain, indent=indent, allow_nan=False)


#: summary.json keys with one entry per measured mode.
_PER_MODE = ("frequency_error_before", "frequency_error_after", "frequencies_before_hz", "frequencies_after_hz",
             "mac_before", "mac_after", "measured_frequencies_hz")


def _null_reason(run):
    """The words for a null in summary.json: rigid-body or unpaired modes, undefined relative changes."""
    rigid = run.rigid
    unpaired = {"before": set(map(int, _get(run.result, "unpaired_before") or [])),
                "after": set(map(int, _get(run.result, "unpaired_after") or []))}

    def reason(path):
        top, i = path[0] if path else "", path[-1] if path and isinstance(path[-1], int) else None
        if top in _PER_MODE and i is not None:
            when = "after" if top.endswith(("after", "after_hz")) else "before"
            if i < rigid.size and rigid[i]:
                return "rigid-body mode (0 Hz): it has no relative frequency error"
            if i in unpaired[when]:
                return f"measured mode {i + 1} is unpaired {when} updating: no analytical mode pairs with it"
            return f"mode {i + 1}: the model gave no finite value {when} updating"
        if top in ("changes", "effective_changes", "truth_changes"):
            return "relative change undefined: the initial value is 0 or not finite"
        return None
    return reason


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", str(name)) or "p"


def _get(obj, name):
    """Attribute or None (also None when a property raises)."""
    try:
        return getattr(obj, name, None)
    except Exception:  # noqa: BLE001 - a failing optional property just means "no data"
        return None


def _sensors(model, result):
    """(xyz, direction) of each measured translational DOF; rotations are not drawn."""
    dofs = _get(result, "sensor_dofs")
    if dofs is None or model is None or _get(model, "points") is None:
        return None
    P = np.asarray(model.points, dtype=float)
    out = []
    for i in np.asarray(dofs).ravel():
        try:
            node, name = model.dof_label(int(i))
        except Exception:  # noqa: BLE001, S112 - a sensor we cannot place is just not drawn
            continue
        if name in _DIR:
            out.append((P[int(node)], _DIR[name]))
    return out or None


#: Effective products drawn when both factors are in the models: name -> (factors, words).
PRODUCTS = {"EA": (("E", "A"), "axial stiffness"), "EI": (("E", "I"), "bending stiffness"),
            "EIy": (("E", "Iy"), "bending stiffness"), "EIz": (("E", "Iz"), "bending stiffness"),
            "rhoA": (("rho", "A"), "mass per length")}

#: Said once on every page and in summary.json.
ELEMENT_NUMBERING = "1-based in figures and tables (element k = paper member k); 0-based in arrays (row k-1)"
#: The same for continua (cells have no paper member numbers).
CELL_NUMBERING = "1-based in figures and tables (element k = array row k-1); 0-based in arrays"


def _numbering(run) -> str:
    return ELEMENT_NUMBERING if run.word == "member" or not run.geom else CELL_NUMBERING



def _factors(name):
    return PRODUCTS[name][0] if name in PRODUCTS else None


def _is_model(x) -> bool:
    return x is not None and not isinstance(x, (dict, np.ndarray, list, tuple)) and \
        isinstance(_get(x, "parameters"), dict)


def _truth_table(truth, initial, names, ne) -> dict:
    """{name: (ne,) true relative change} for the drawn quantities ``names``; only what is known.

    ``truth`` is the truth model (its parameters are compared with the initial model's, name by
    name; a product such as EA from its factors), a dict {name: (ne,) relative change} (taken
    literally: a product gets a truth only from its own key or from all its factors), or one
    (ne,) array (then it belongs to the only drawn quantity, else to none).
    """
    out = {}
    if truth is None:
        return out
    if _is_model(truth):
        p1 = truth.parameters
        p0 = _get(initial, "parameters") or {}

        def rel(k):
            if k not in p1 or k not in p0:
                return None
            a, b = (np.asarray(v, dtype=float).ravel() for v in (p1[k], p0[k]))
            if a.size != ne or b.size != ne:
                return None
            with np.errstate(divide="ignore", invalid="ignore"):
                return np.where(b != 0, a / np.where(b != 0, b, 1.0) - 1.0, 0.0)

        for nm in names:
            f = _factors(nm)
            if f is None:
                t = rel(nm)
            else:
                parts = [rel(k) for k in f]
                t = None if any(q is None for q in parts) else np.prod([1 + q for q in parts], axis=0) - 1.0
            if t is not None:
                out[nm] = t
        return out
    if not isinstance(truth, dict):
        t = np.asarray(truth, dtype=float).ravel()
        if len(names) == 1 and t.size == ne:
            out[names[0]] = t
        return out
    truth, _ = _untangle(truth, ne)
    for nm in names:
        if nm in truth:
            t = np.asarray(truth[nm], dtype=float).ravel()
            if t.size == ne:
                out[nm] = t
            continue
        f = _factors(nm)
        if f and all(k in truth for k in f):
            parts = [np.asarray(truth[k], dtype=float).ravel() for k in f]
            if all(q.size == ne for q in parts):
                out[nm] = np.prod([1 + q for q in parts], axis=0) - 1.0
    return out


def _untangle(truth: dict, ne):
    """A truth dict whose factor entries were copied from a product (V.A passed the EA truth as "E" and
    "A" too; V.C the rho*A truth as "A" and "rho"): the factors' changes do not multiply to the
    product's, or both factors carry the same nonzero change. Then only the product's truth is kept.
    Returns (dict, note or None)."""
    d = {k: np.asarray(v, dtype=float).ravel() for k, v in truth.items()}
    notes = []
    for prod, (fac, _) in PRODUCTS.items():
        if not all(f in d and d[f].size == ne for f in fac):
            continue
        tf = [d[f] for f in fac]
        same = all(np.allclose(tf[0], x) for x in tf[1:]) and bool(np.any(tf[0] != 0))
        if prod in d and d[prod].size == ne:
            copied = not np.allclose(np.prod([1 + x for x in tf], axis=0) - 1, d[prod], atol=1e-9)
        else:
            copied = same
        if copied:
            d.setdefault(prod, tf[0])
            for f in fac:
                d.pop(f, None)
            notes.append(f"the true changes given for {' and '.join(fac)} do not combine to one of {prod} "
                         f"(one change copied to both): shown as the true {prod} change only")
    return d, ("; ".join(notes) or None)


def _truth_elements(table: dict, ne) -> list:
    hit = np.zeros(ne, dtype=bool)
    for t in table.values():
        if t.size == ne:
            hit |= np.abs(t) > 1e-12
    return np.flatnonzero(hit).tolist()


def _products(result, params) -> dict:
    """Effective products: the result's own (EA, EI, ...) plus rho*A (mass per length) when rho is updated."""
    eff = dict(_get(result, "effective_changes") or {})
    m0, m1 = _get(result, "initial_model"), _get(result, "model")
    p0, p1 = (_get(m, "parameters") or {} for m in (m0, m1))
    if "rhoA" not in eff and "rho" in params and all(k in p0 and k in p1 for k in ("rho", "A")):
        try:
            with np.errstate(divide="ignore", invalid="ignore"):
                eff["rhoA"] = (np.asarray(p1["rho"], dtype=float) * np.asarray(p1["A"], dtype=float)
                               / (np.asarray(p0["rho"], dtype=float) * np.asarray(p0["A"], dtype=float)) - 1.0)
        except (TypeError, ValueError):
            pass
    return eff


def _product_caption(k):
    if k in PRODUCTS:
        (a, b), words = PRODUCTS[k]
        return f"Effective {a}*{b} ({words})"
    return f"Effective {k} (product)"


# ------------------------------------------------------------------ output folder
def _check_foreign(out: Path, planned, overwrite: bool) -> list:
    """Files of the previous report (its manifest); FileExistsError for files this report would
    replace that no earlier report wrote (unless ``overwrite``)."""
    previous = previous_files(out)
    if not overwrite and out.is_dir():
        foreign = sorted(f for f in planned if f not in previous and (out / f).exists())
        if foreign:
            raise FileExistsError(
                f"{out} holds {', '.join(foreign[:5])}{' ...' if len(foreign) > 5 else ''} that this report "
                f"would replace and that no earlier report wrote (no {MANIFEST} lists them); "
                "pass overwrite=True or choose an empty folder")
    return previous


def check_out_dir(out_dir: str | os.PathLike, overwrite: bool = False, planned: Iterable[str] | None = None) -> Path:
    """Check a report folder before a (long) run: the checks :func:`report` makes before drawing.

    ``planned``: the file names the report would write (default: every fixed name and the
    ``map_*.png`` already in the folder). Raises NotADirectoryError, ValueError (a mount point,
    the current directory), FileExistsError (foreign files) or FolderBusyError.
    """
    out = check_folder(out_dir)
    if planned is None:
        planned = list(_FIXED_FILES) + ([p.name for p in out.glob("map_*.png")] if out.is_dir() else [])
    _check_foreign(out, planned, overwrite)
    return out


def _effect_text(effect) -> str:
    for attr in ("description", "summary", "text"):
        v = _get(effect, attr)
        if callable(v):
            try:
                v = v()
            except Exception:  # noqa: BLE001
                v = None
        if isinstance(v, str) and v:
            return v
    return str(effect)


def _effect_drawing(effect, model) -> dict:
    """Keyword arguments of :func:`skfem_update.viz.render_effect_map` for a discovered effect.

    ``effect`` has ``kind`` and ``location`` (``(node, dof_name)``, ``(node,)`` or ``(element,)``,
    0-based) and optionally ``magnitude``, ``units`` and ``parameter``; raises ValueError when
    it cannot be drawn.
    """
    kind, loc = _get(effect, "kind"), _get(effect, "location")
    if kind is None or loc is None:
        raise ValueError("the effect has no kind/location to draw")
    loc = tuple(loc)
    mag = _get(effect, "magnitude")
    mag = float(mag) if mag is not None else float("nan")
    units = str(_get(effect, "units") or "")
    if kind in ("support_spring", "ground_spring"):
        node, d = int(loc[0]), str(loc[1])
        rot = d in _AXIS
        if not rot and d not in _DIR:
            raise ValueError(f"no drawing direction for DOF {d!r}")
        where = f"support node {node} ({d} released)" if kind == "support_spring" else f"node {node} ({d})"
        return {"kind": "spring", "node": node, "direction": (_AXIS if rot else _DIR)[d], "rotational": rot,
                    "label": f"node {node} {d}: k = {mag:.3g} {units}".rstrip(),
                    "legend": f"orange {'spiral' if rot else 'zig-zag'} + hatch = "
                           f"{'rotational' if rot else 'translational'} spring to ground at {where}"}
    if kind == "added_mass":
        node = int(loc[0])
        frac = None
        try:
            frac = mag / float(model.total_mass())
        except Exception:  # noqa: BLE001, S110 - without the model's mass the sphere gets a medium size
            pass
        share = f" ({100 * frac:.2g} % of the structure)" if frac is not None and math.isfinite(frac) else ""
        return {"kind": "mass", "node": node, "mass_fraction": frac,
                "label": f"node {node}: m = {mag:.3g} {units}{share}",
                    "legend": f"orange sphere = point mass at node {node} (size grows with the mass)"}
    if kind in ("stiffness_change", "mass_change"):
        e = int(loc[0])
        par = _get(effect, "parameter") or ("E" if kind == "stiffness_change" else "rho")
        word = "stiffer" if kind == "stiffness_change" and mag > 0 else "softer" if kind == "stiffness_change" \
            else "heavier" if mag > 0 else "lighter"
        return {"kind": "element", "element": e, "value": mag, "label": f"{e + 1}: {par} {100 * mag:+.1f} %",
                    "legend": f"thick {'red' if mag > 0 else 'blue'} member = element {e + 1}, {word} "
                           f"({par} {100 * mag:+.1f} %)"}
    if kind == "missing_member":
        e = int(loc[0])
        return {"kind": "missing", "element": e, "label": f"{e + 1}: missing",
                    "legend": f"red dashes = missing member {e + 1} (carries nothing)"}
    from ..discovery.naming import drawing  # continuum, joint and global kinds
    return drawing(kind, loc, mag, units, model)


def _mode_names(data, r):
    """Measured mode labels with their frequency ("mode 4 (12.3 Hz)", "mode 1 (rigid)")."""
    names = _get(data, "names")
    names = [str(n) for n in names] if names is not None and len(names) == r else \
        [f"mode {i + 1}" for i in range(r)]
    f = _get(data, "frequencies_hz")
    if f is not None and len(f) == r:
        names = [f"{n} ({float(x):.3g} Hz)" if x > 0 else f"{n} (rigid)" for n, x in zip(names, f)]
    return names


def _rigid_mask(data, r):
    f = _get(data, "frequencies_hz")
    if f is None or len(f) != r:
        return np.zeros(r, dtype=bool)
    f = np.asarray(f, dtype=float)
    return f <= 1e-6 * max(1.0, float(np.nanmax(f)) if f.size else 1.0)


def _repeated_pairs(model, data, rows, pairs, rel_tol=REPEATED_RTOL, max_dofs=20000) -> dict:
    """Measured modes paired with one of several analytical modes at one frequency (a repeated pair).

    Returns {measured i: {"modes": [1-based analytical modes of the cluster], "hz": f, "mac":
    MAC of the measured shape with the cluster's subspace at the sensors}}; the MAC with one mode
    of such a pair depends on the arbitrary basis the eigen-solver returns for the pair.
    """
    if model is None or data is None or rows is None or not pairs:
        return {}
    try:
        if int(model.ndofs) > max_dofs:
            return {}
        r = int(data.n_modes)
        f, V = model.modes(modes_needed(r, model.n_finite_modes))
    except Exception:  # noqa: BLE001 - no repeated-pair check rather than no report
        return {}
    f = np.asarray(f, dtype=float)
    rigid = f <= 1e-6 * max(1.0, float(f.max()))
    rows = np.asarray(rows).ravel().astype(int)
    S = np.asarray(data.shapes, dtype=float)
    fm = np.asarray(data.frequencies_hz, dtype=float)
    out = {}
    for i, j in pairs:
        i, j = int(i), int(j)
        if j >= f.size or fm[i] <= 0 or f[j] <= 1e-6 * max(1.0, f.max()):
            continue
        cl = next(g for g in clusters(f, rel_tol, rigid) if j in g)
        if cl.size < 2:
            continue
        Q, _ = np.linalg.qr(V[rows][:, cl])
        s = S[:, i]
        out[i] = {"modes": [int(c) + 1 for c in cl], "hz": float(f[j]),
                  "mac": float(np.linalg.norm(Q.T @ s) ** 2 / max(float(s @ s), 1e-300))}
    return out


def _history_events(history) -> list:
    """(iteration, text) where the corrected parameter set changed (parameters added or swapped out).

    The greedy search refits after each change, starting from the new set: the residual can rise
    there (a parameter swapped out restarts at 0). Empty when the set changes at nearly every
    iteration (zooming picks a new set each time) or never.
    """
    ev = []
    prev = None
    for h in history:
        cur = h.get("corrected")
        if cur is None:
            continue
        cur = list(map(str, cur))
        if prev is not None and set(cur) != set(prev) and prev:
            add = [c for c in cur if c not in prev]
            rem = [c for c in prev if c not in cur]
            parts = []
            if add and rem:
                parts.append(f"swap {', '.join(rem)} -> {', '.join(add)}")
            elif add:
                parts.append("+" + ", +".join(add))
            elif rem:
                parts.append("-" + ", -".join(rem))
            ev.append((int(h.get("iteration", 0)), "; ".join(parts), len(add) + len(rem)))
        prev = cur
    steps = sum(1 for h in history if h.get("corrected"))
    if not ev or len(ev) > 12 or len(ev) > 0.5 * max(steps, 1) or any(n > 6 for *_, n in ev):
        return []
    return [(it, txt) for it, txt, _ in ev]


def _discovery_status(top) -> dict:
    """How a discovery report is to be worded: explained or not, read defensively.

    ``explained`` is False when the misfit after the update stays above the no-effect threshold
    (chi2_after > chi2_critical), or the report says so (``explained`` share < 1 with chi2 above
    threshold, a message saying "not explained").
    """
    def num(name):
        v = _get(top, name)
        try:
            v = float(v)
        except (TypeError, ValueError):
            return None
        return v if math.isfinite(v) else None

    c0, c1, crit = num("chi2_before"), num("chi2_after"), num("chi2_critical")
    summ = {}
    fn = _get(top, "summary")
    if callable(fn):
        try:
            summ = dict(fn())
        except Exception:  # noqa: BLE001
            summ = {}
    c0 = c0 if c0 is not None else summ.get("chi2_before")
    c1 = c1 if c1 is not None else summ.get("chi2_after")
    crit = crit if crit is not None else summ.get("chi2_critical", summ.get("chi2_threshold"))
    msg = " ".join(str(x) for x in (_get(top, "message"), summ.get("discovery_message")) if x)
    word = str(summ.get("effect", "") or "")
    explained = None
    if c1 is not None and crit is not None:
        explained = bool(c1 <= crit)
    if "not explained" in (msg + " " + word).lower():
        explained = False
    return {"chi2_before": c0, "chi2_after": c1, "chi2_critical": crit, "explained": explained,
            "share": num("explained"), "message": msg.strip()}


# ------------------------------------------------------------------ what one report collects
@dataclass
class _Discovery:
    """A discovery report's words: the effect(s), or why there is none, and whether the data are explained."""

    top: object                                   # the object handed to report() (its summary() wins)
    effect: str | None = None                     # the effect(s) in words
    effect_objs: list = field(default_factory=list)
    no_effect: str | None = None                  # a discovery report without an effect: its message
    status: dict | None = None                    # explained or not (:func:`_discovery_status`)


@dataclass
class _Run:
    """The update result's quantities the figures, summary and page are drawn from."""

    result: object
    model: object
    initial: object
    changes: dict
    params: list
    eff: dict                                     # effective products (EA, rhoA, ...)
    data: object
    regions: list
    truth: object
    geom: bool                                    # the model has points and cells to draw
    ne_draw: int
    ne_model: int
    ne_truth: int
    ttable: dict                                  # {quantity: (ne,) true relative change}
    hl: list                                      # truly changed elements
    maps: list                                    # (quantity, values, file, caption)
    sensors: list | None = None
    region_sets: list = field(default_factory=list)
    names: list | None = None                     # measured mode labels
    rigid: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    rep_b: dict = field(default_factory=dict)     # repeated pairs before / after
    rep_a: dict = field(default_factory=dict)
    history: list = field(default_factory=list)
    events: list = field(default_factory=list)    # (iteration, text) where the corrected set changed
    summarize: bool = False                       # too many elements for one bar each: summaries
    word: str = "element"                         # what an element is called ("member" for skeletal ones)
    measure: str = "area"                         # what its size is ("length", "area", "volume")
    sizes: np.ndarray | None = None               # element lengths / areas / volumes (None: unknown)


class _Page:
    """The folder being written: figures drawn (file, caption), figures skipped (key: why), notes.

    ``out`` is the staging folder (:class:`skfem_update.outdir.Staging`): every figure is drawn
    there, checked complete and stamped with the run id; nothing reaches the report folder before
    the whole report is written.
    """

    def __init__(self, staging: Staging | None, title: str):
        self.staging, self.title = staging, title
        self.out = staging.dir if staging is not None else None
        self.run_id = staging.run_id if staging is not None else ""
        self.files: list = []
        self.skipped: dict = {}
        self.notes: dict = {}                     # figure key -> explanation shown under the figure
        self.effect_fig = None                    # (file, caption) of the effect map
        self.seconds: dict = {}                   # figure key -> seconds spent drawing it

    def attempt(self, key, fn, caption):
        """Draw one figure with ``fn()``; a failure is recorded under ``key`` and loses no other figure.

        Write errors (disk full, I/O errors) are not a failure of one figure: they end the report
        (the previous report stays in place).
        """
        t0 = time.perf_counter()
        try:
            p = Path(fn())
            self.stamp(p.name)
        except ReportWriteError:
            raise
        except OSError as exc:
            if exc.errno in WRITE_ERRNOS:
                raise
            self.skipped[key] = f"{type(exc).__name__}: {exc}"
            return
        except Exception as exc:  # noqa: BLE001 - one bad figure must not lose the others
            self.skipped[key] = f"{type(exc).__name__}: {exc}"
            return
        finally:
            self.seconds[key] = round(time.perf_counter() - t0, 3)
        self.files.append((p.name, caption))

    def stamp(self, name):
        if self.staging is not None:
            self.staging.stamp(name)


def _unwrap(result):
    """(discovery words, update result) of ``result``: a discovery report is reported through its update."""
    if result is None:
        raise TypeError("report() needs an UpdateResult or a DiscoveryReport, got None")
    inner = _get(result, "update_result") if _get(result, "update_result") is not None else result
    if all(_get(inner, k) is None for k in ("changes", "model", "summary", "history")):
        raise TypeError(f"report() needs an UpdateResult or a DiscoveryReport, got {type(result).__name__} "
                        "(no changes, model, summary or history)")
    disc = _Discovery(top=result)
    if _get(result, "update_result") is None:
        return disc, result
    disc.status = _discovery_status(result)
    if _get(result, "effect") is not None:
        many = list(_get(result, "effects") or [])
        disc.effect_objs = many if many and many[0] is result.effect else [result.effect]
        disc.effect = " + ".join(_effect_text(e) for e in disc.effect_objs)
    else:
        disc.no_effect = str(_get(result, "message") or "no missing effect")
    return disc, result.update_result


def _collect(result, truth) -> _Run:
    """Model, changes, products, truth table and the planned maps of an update result."""
    model = _get(result, "model") or _get(result, "initial_model")
    initial = _get(result, "initial_model") or model
    changes = dict(_get(result, "changes") or {})
    params = [p for p in (_get(result, "parameters") or list(changes)) if p in changes]
    eff = _products(result, params)
    geom = model is not None and _get(model, "points") is not None and _get(model, "cells") is not None
    ne_draw = int(np.asarray(model.cells).shape[0]) if geom else 0
    ne_model = int(_get(model, "nelements") or 0) if model is not None else 0
    ne_truth = ne_draw or ne_model
    ttable = _truth_table(truth, initial, params + list(eff), ne_truth) if ne_truth else {}
    hl = _truth_elements(ttable, ne_model) if ne_model and ne_model == ne_truth else []
    maps = [(p, changes[p], f"map_{_safe(p)}.png", f"{p}: relative change per element") for p in params]
    maps += [(k, v, f"map_effective_{_safe(k)}.png", f"{_product_caption(k)}: relative change per element")
             for k, v in eff.items()]
    run = _Run(result=result, model=model, initial=initial, changes=changes, params=params, eff=eff,
               data=_get(result, "data"), regions=list(_get(result, "regions") or []), truth=truth,
               geom=geom, ne_draw=ne_draw, ne_model=ne_model, ne_truth=ne_truth, ttable=ttable, hl=hl,
               maps=maps)
    _words(run)
    return run


#: Above this many elements the bar charts per element become summaries (a bar each is unreadable).
BAR_LIMIT = 200


def _words(run: _Run):
    """How elements are called and measured, their sizes, and whether the figures summarize them."""
    ne = max([np.asarray(v).size for v in list(run.changes.values()) + list(run.eff.values())] + [run.ne_model])
    run.summarize = ne > BAR_LIMIT
    if run.geom:
        P, C = np.asarray(run.model.points, dtype=float), np.asarray(run.model.cells)
        ct = str(_get(run.model, "cell_type") or "")
        run.word = "member" if ct == "line" else "element"
        flat = P.ndim == 2 and (P.shape[1] < 3 or np.ptp(P[:, 2]) <= 1e-9 * max(np.ptp(P), 1e-300))
        run.measure = "length" if ct == "line" else "area" if ct in ("triangle", "quad") and flat else "volume"
        run.sizes = cell_measures(P, C, ct)


#: Every file name a report may write besides the maps (checked against the folder before drawing).
_FIXED_FILES = ("effect.png", "changes.png", "frequency_errors.png", "mac.png", "history.png",
                "parameter_sets.png", "orthogonality.png", "strain_energy.png", "expansion_errors.png",
                "summary.json", "index.html")


def _mode_info(run: _Run):
    """Mode labels, rigid-body modes, repeated pairs and history events (shared by several figures)."""
    result = run.result
    fb = _get(result, "frequency_error_before")
    r = len(fb) if fb is not None else 0
    run.names = _mode_names(run.data, r) if r else None
    run.rigid = _rigid_mask(run.data, r) if r else np.zeros(0, dtype=bool)
    rows = _get(result, "sensor_dofs")
    if _get(result, "mac_before") is not None:
        run.rep_b = _repeated_pairs(run.initial, run.data, rows, _get(result, "pairs_before"))
    if _get(result, "mac_after") is not None:
        run.rep_a = _repeated_pairs(_get(result, "model"), run.data, rows, _get(result, "pairs_after"))
    run.history = list(_get(result, "history") or [])
    run.events = _history_events(run.history)


def report(result: UpdateResult | DiscoveryReport, out_dir: str | os.PathLike,
           truth: ParametricModel | dict[str, ArrayLike] | ArrayLike | None = None, title: str | None = None,
           overwrite: bool = False) -> Path:
    """Write the figures, ``summary.json`` and ``index.html`` of an updating run into ``out_dir``.

    Parameters
    ----------
    result : UpdateResult or DiscoveryReport
        Used attributes (missing optional ones skip their figure): ``model`` and
        ``initial_model`` (``points``, ``cells``, ``cell_type``, ``dof_label(i)``,
        ``nelements``, ``parameters``), ``parameters``, ``changes`` {name: (ne,) relative},
        optional ``effective_changes``, ``regions`` (list of dicts with "elements",
        "mean_change", "size", "centroid": outlined on the maps and listed), ``data``
        (ModalData), ``sensor_dofs``, ``history`` (dicts with "iteration", "residual",
        "frequency_error", "corrected"), ``frequency_error_before`` / ``_after``,
        ``mac_before`` / ``_after``, ``pairs_before`` / ``_after``, ``orthogonality()``,
        ``strain_energy_share()``, ``expansion_error(truth_shapes)`` with ``truth_shapes``,
        ``converged``, ``iterations``, ``seconds``, ``summary()``. An object with ``effect``
        and ``update_result`` (a discovery report) is reported through its update result,
        with the effect described at the top of the page (and whether the data are explained:
        ``chi2_after`` against ``chi2_critical``).
    out_dir : str or Path
        Folder to write (created; its parent must be writable). Checked before anything is
        drawn: not a file, a mount point or the current directory, not being written by
        another process, and files this report would replace must have been written by an
        earlier report (listed in its manifest ``.skfem-update-manifest.json``). The report
        replaces the folder as a whole once complete; files in it that no report wrote are
        kept (hard links).
    truth : truth model, dict of str -> (ne,) array, or (ne,) array, optional
        For synthetic cases. Best the truth model (a ParametricModel): each drawn quantity's
        true change is its truth parameter over the initial model's, per name (EA from E and A,
        rho*A from rho and A). A dict is taken per name (a product from its own key or all its
        factors; one change copied to both factors of a product counts as the product's only);
        a quantity without a truth gets none (never another parameter's).
        Marked on the maps and bar charts, listed in the table.
    title : str, optional
        Page title (default "Model updating report").
    overwrite : bool, optional
        Replace files in ``out_dir`` that no earlier report wrote (default: refuse).

    Returns
    -------
    pathlib.Path
        ``out_dir``.

    Raises
    ------
    TypeError
        ``result`` is None or has nothing to report.
    NotADirectoryError, PermissionError, FileExistsError, ValueError
        ``out_dir`` is a file, not writable, holds foreign files (see ``overwrite``), or is a
        mount point or the current directory.
    skfem_update.outdir.FolderBusyError
        Another process is writing ``out_dir`` (a ``BlockingIOError``).
    skfem_update.outdir.ReportWriteError
        Writing failed (disk full, I/O error): an ``OSError`` saying that the previous report
        is intact (or that none was written).
    KeyboardInterrupt
        Passed on; the folder holds the previous report (or none).
    """
    from . import plots, viz

    disc, result = _unwrap(result)
    run = _collect(result, truth)
    t0 = time.perf_counter()
    run_id = new_run_id()
    with folder_lock(out_dir, run_id):
        out = check_folder(out_dir)
        planned = [f for *_, f, _ in run.maps] + [f[:-4] + "_zoom.png" for *_, f, _ in run.maps]
        previous = _check_foreign(out, planned + list(_FIXED_FILES), overwrite)
        with Staging(out, run_id) as staging:
            page = _Page(staging, title or "Model updating report")
            _draw_maps(page, run, viz)
            _draw_effect(page, run, disc, viz)
            _mode_info(run)
            for figure in _FIGURES:
                figure(page, run, plots)
            written = _write_pages(page, run, disc, t0)
            staging.commit(written, previous)
    return Path(out_dir)


def _write_pages(page: _Page, run: _Run, disc: _Discovery, t0: float) -> list:
    """``summary.json`` (strict JSON, with the run id) and ``index.html`` into the staging folder."""
    summary = _summary(page, run, disc)
    written = ([page.effect_fig[0]] if page.effect_fig else []) + [f for f, _ in page.files] + \
        ["summary.json", "index.html"]
    summary["run_id"] = page.run_id
    summary["files"] = written
    summary["skipped"] = page.skipped
    summary["report_seconds"] = {**page.seconds, "total": round(time.perf_counter() - t0, 3)}
    page.staging.write_text("summary.json", strict_json(summary, _null_reason(run)))
    page.staging.write_text("index.html", _html(page, run, disc))
    return written


# ------------------------------------------------------------------ figures
def _own_regions(regions: list, name: str) -> list:
    """Element sets of the located regions of parameter ``name`` (regions that name none: all)."""
    out = []
    for rg in regions:
        try:
            if rg.get("parameter", name) == name:
                out.append(np.asarray(rg["elements"], dtype=int).ravel())
        except (AttributeError, KeyError, TypeError, ValueError):
            continue
    return out


def _draw_maps(page: _Page, run: _Run, viz):
    """``map_<quantity>.png``: each updated parameter's and product's change on the structure (PyVista)."""
    run.sensors = _sensors(run.model, run.result) if run.geom else None
    for rg in run.regions:
        try:
            run.region_sets.append(np.asarray(rg["elements"], dtype=int).ravel())
        except (KeyError, TypeError, ValueError):
            continue
    for name, vals, fname, caption in run.maps:
        key = fname[:-4]
        if not run.geom:
            page.skipped[key] = "the model has no drawing geometry (points/cells)"
            continue
        vals = np.asarray(vals, dtype=float).ravel()
        if vals.size != run.ne_draw:
            page.skipped[key] = (f"{vals.size} values for {run.ne_draw} drawn elements (parameter of another "
                                 "element group)")
            continue
        t = run.ttable.get(name)

        # with several fields (E and rho) a map outlines the regions of its own parameter only
        own = _own_regions(run.regions, name)

        def draw(vals=vals, fname=fname, caption=caption, t=t, name=name, own=own):
            return viz.render_parameter_map(
                run.model.points, run.model.cells, run.model.cell_type, vals, page.out / fname,
                title=f"{page.title}: {caption}", truth=t, truth_label=f"true {name} change", sensors=run.sensors,
                regions=own or None)
        truth_words = "; true change dashed" if run.word == "member" else "; truly changed elements outlined in black"
        page.attempt(key, draw, caption + (truth_words if t is not None else "")
                     + (f"; {_regions_words(run)} (outlined)" if run.region_sets else ""))
        box = _zoom_box(run)
        if box is not None:
            _draw_zoom(page, run, viz, name, vals, fname, t, box)


#: A continuum's located regions get an enlarged map when they span less than this share of the model.
ZOOM_SHARE = 0.2


def _zoom_box(run: _Run):
    """(lo, hi) corners of the enlarged view of the located regions on a continuum, None when they are
    large enough to be seen on the whole map (or there are none)."""
    if not (run.geom and run.region_sets and run.word != "member"):
        return None
    P = np.asarray(run.model.points, dtype=float)
    C = np.asarray(run.model.cells)
    els = np.unique(np.concatenate(run.region_sets))
    els = els[(els >= 0) & (els < C.shape[0])]
    if not els.size:
        return None
    X = P[C[els]].reshape(-1, P.shape[1])
    lo, hi = X.min(axis=0), X.max(axis=0)
    span = float(np.linalg.norm(np.ptp(P, axis=0)))
    if float(np.linalg.norm(hi - lo)) >= ZOOM_SHARE * span:
        return None
    half = np.maximum(1.5 * (hi - lo), 0.04 * span)              # the regions and their surroundings
    mid = 0.5 * (lo + hi)
    return np.maximum(mid - half, P.min(axis=0)), np.minimum(mid + half, P.max(axis=0))


def _draw_zoom(page: _Page, run: _Run, viz, name, vals, fname, t, box):
    """``map_<quantity>_zoom.png``: the elements around the located regions, with their own numbers."""
    P = np.asarray(run.model.points, dtype=float)
    C = np.asarray(run.model.cells)
    cen = P[C].mean(axis=1)
    keep = np.flatnonzero(np.all((cen >= box[0]) & (cen <= box[1]), axis=1))
    nodes, inv = np.unique(C[keep], return_inverse=True)
    where = np.full(C.shape[0], -1)
    where[keep] = np.arange(keep.size)
    regions = [where[r_[(r_ < C.shape[0])]] for r_ in run.region_sets]
    regions = [r_[r_ >= 0] for r_ in regions]
    sensors = [(x, d) for x, d in (run.sensors or [])
               if np.all(np.ravel(x)[:P.shape[1]] >= box[0]) and np.all(np.ravel(x)[:P.shape[1]] <= box[1])]
    zname = fname[:-4] + "_zoom.png"
    corners = "(" + ", ".join(f"{a:.3g}" for a in box[0]) + ") .. (" + ", ".join(f"{b:.3g}" for b in box[1]) + ")"
    page.attempt(zname[:-4], lambda: viz.render_parameter_map(
        P[nodes], inv.reshape(keep.size, -1), run.model.cell_type, vals[keep], page.out / zname,
        title=f"{page.title}: {name} around the located region{'s' if len(regions) > 1 else ''} (enlarged)",
        truth=t[keep] if t is not None else None, truth_label=f"true {name} change", sensors=sensors or None,
        regions=regions or None, element_numbers=keep + 1, element_labels=False),
        f"{name} around the located region{'s' if len(regions) > 1 else ''}, enlarged: the {keep.size:,} "
        f"{run.word}s with centroids in {corners} (same element numbers as the whole map)")


def _draw_effect(page: _Page, run: _Run, disc: _Discovery, viz):
    """``effect.png``: where the discovered effect(s) are, on the analytical model."""
    if not disc.effect_objs:
        return
    base = run.initial
    if base is None or _get(base, "points") is None or _get(base, "cells") is None:
        page.skipped["effect"] = "the model has no drawing geometry (points/cells)"
        return
    several = len(disc.effect_objs) > 1

    def draw():
        drawn = [_effect_drawing(e, base) for e in disc.effect_objs]
        return viz.render_effect_map(base.points, base.cells, base.cell_type, page.out / "effect.png", drawn,
                                     title=f"Discovered effect{'s' if several else ''}: {disc.effect}",
                                     sensors=run.sensors)
    page.attempt("effect", draw, f"Where the discovered effect{'s are' if several else ' is'}, "
                                 "on the analytical model (grey)")
    if page.files and page.files[-1][0] == "effect.png":
        page.effect_fig = page.files.pop()


def _fig_changes(page: _Page, run: _Run, plots):
    """``changes.png``: bars per element (paper Fig. 3), or for many elements their summary (distribution,
    located regions, largest single elements)."""
    bars = {p: run.changes[p] for p in run.params}
    bars.update({k: v for k, v in run.eff.items()})
    if not bars:
        page.skipped["changes"] = "no parameter changes in the result"
        return
    tt = run.ttable
    tb = {k: tt[k] for k in bars if k in tt and np.asarray(bars[k]).size == tt[k].size} or None
    if not run.summarize:
        page.attempt("changes", lambda: plots.plot_parameter_changes(bars, page.out / "changes.png", truth=tb,
                                                                     title="Adjusted parameters (relative change)"),
                     "Relative change of every updated parameter per element (paper Fig. 3)")
        return
    ne = max(np.asarray(v).size for v in bars.values())
    page.attempt("changes", lambda: plots.plot_change_summary(
        bars, page.out / "changes.png", regions=run.region_sets, sizes=run.sizes, truth=tb, word=run.word,
        measure=run.measure, title=f"Adjusted parameters (relative change) over {ne:,} {run.word}s"),
        f"Relative change over the {ne:,} {run.word}s, summarized: distribution, "
        + (_regions_words(run) if run.region_sets else "no located region")
        + ", and the largest single changes with the region they lie in (or outside)")


def _regions_words(run: _Run, n: int = 3) -> str:
    """"located region R1: 157 elements, mean -61.2 %, 0.78 % of the area, centroid (0.81, 0.42)"."""
    parts = []
    total = float(np.sum(run.sizes)) if run.sizes is not None else None
    for k, rg in enumerate(run.regions[:n]):
        try:
            els = np.asarray(rg.get("elements", []), dtype=int).ravel()
            field = f" ({rg['parameter']})" if rg.get("parameter") else ""
            txt = (f"R{k + 1}{field}: {els.size:,} {run.word}{'s' if els.size != 1 else ''}, "
                   f"mean {_fmt(rg.get('mean_change'), pct=True)}")
            if total and run.sizes is not None and els.size and els.max() < run.sizes.size:
                txt += f", {100 * float(np.sum(run.sizes[els])) / total:.2g} % of the {run.measure}"
            cen = rg.get("centroid")
            if cen is not None:
                txt += ", centroid (" + ", ".join(f"{float(c):.3g}" for c in np.ravel(cen)) + ")"
            parts.append(txt)
        except (TypeError, ValueError, AttributeError):
            continue
    more = len(run.regions) - n
    return ("located region" + ("s " if len(parts) > 1 else " ") + "; ".join(parts)
            + (f" (+{more} more)" if more > 0 else ""))


def _fig_frequency_errors(page: _Page, run: _Run, plots):
    """``frequency_errors.png``: relative frequency errors before and after (paper Fig. 2)."""
    fb, fa = _get(run.result, "frequency_error_before"), _get(run.result, "frequency_error_after")
    if fb is None or fa is None:
        page.skipped["frequency_errors"] = "no frequency_error_before/after"
        return
    fbp = np.where(run.rigid, np.nan, np.asarray(fb, dtype=float))
    fap = np.where(run.rigid, np.nan, np.asarray(fa, dtype=float))
    page.attempt("frequency_errors", lambda: plots.plot_frequency_errors(
        fbp, fap, page.out / "frequency_errors.png", labels=run.names, na_text="rigid"),
        "Relative frequency errors before and after updating (paper Fig. 2); rigid-body modes (0 Hz) have none")


def _fig_mac(page: _Page, run: _Run, plots):
    """``mac.png``: MAC of the paired modes before and after, with a note on repeated pairs."""
    mb, ma = _get(run.result, "mac_before"), _get(run.result, "mac_after")
    if mb is None or ma is None:
        page.skipped["mac"] = "no mac_before/mac_after"
        return
    names, rep_b, rep_a = run.names, run.rep_b, run.rep_a
    mlab = names if names is not None and np.asarray(mb).shape[0] == len(names) else None
    page.attempt("mac", lambda: plots.plot_mac(mb, ma, page.out / "mac.png", labels=mlab,
                                               subspace_before={i: d["mac"] for i, d in rep_b.items()},
                                               subspace_after={i: d["mac"] for i, d in rep_a.items()}),
                 "MAC of measured vs paired analytical modes, before and after")
    if not (rep_b or rep_a):
        return
    lines = []
    for i in sorted(set(rep_b) | set(rep_a)):
        d = rep_a.get(i) or rep_b.get(i)
        nm = names[i] if names is not None and i < len(names) else f"mode {i + 1}"
        b = f"{rep_b[i]['mac']:.3f}" if i in rep_b else "n/a"
        a = f"{rep_a[i]['mac']:.3f}" if i in rep_a else "n/a"
        lines.append(f"measured {nm} with analytical modes {', '.join(map(str, d['modes']))}: {b} before, "
                     f"{a} after")
    page.notes["mac.png"] = (
        "Repeated pairs: some measured modes pair with one of several analytical modes that share "
        "one frequency. Any combination of those is a mode, so the MAC with the one paired mode "
        "depends on the basis the eigen-solver picked and can drop although the fit is exact. "
        "MAC with the pair's subspace (\"pair\" in the figure where it differs): " + "; ".join(lines) + ".")


def _fig_history(page: _Page, run: _Run, plots):
    """``history.png``: residual and largest frequency error per iteration, parameter-set changes marked."""
    history, events = run.history, run.events
    if not (history and any("residual" in h for h in history)):
        page.skipped["history"] = "no iteration history"
        return
    page.attempt("history", lambda: plots.plot_history(history, page.out / "history.png", events=events),
                 "Convergence: residual norm and largest frequency error per iteration")
    if events:
        page.notes["history.png"] = ("Dashed lines: the set of corrected parameters changed at that iteration ("
                                     + "; ".join(f"{it}: {t}" for it, t in events)
                                     + "). The search then refits from the new set (a parameter swapped out "
                                       "restarts at zero), so the residual can jump up there before it falls.")


def _fig_parameter_sets(page: _Page, run: _Run, plots):
    """``parameter_sets.png``: the parameters corrected at each iteration (paper Table 1)."""
    steps = [h for h in run.history if "corrected" in h and h.get("iteration", 1) != 0]
    if not (steps and any(h["corrected"] for h in steps)):
        page.skipped["parameter_sets"] = "no corrected-parameter sets in the history"
        return
    page.attempt("parameter_sets", lambda: plots.plot_parameter_sets(
        [h["corrected"] for h in steps], page.out / "parameter_sets.png", highlight=run.hl or None,
        iterations=[h.get("iteration", k + 1) for k, h in enumerate(steps)]),
        "Parameters corrected at each iteration (paper Table 1)")


def _fig_orthogonality(page: _Page, run: _Run, plots):
    """``orthogonality.png``: V^T M V of the expanded shapes (paper Fig. 15)."""
    orth = _get(run.result, "orthogonality")
    if not callable(orth):
        page.skipped["orthogonality"] = "result has no orthogonality()"
        return
    page.attempt("orthogonality", lambda: plots.plot_orthogonality(orth(), page.out / "orthogonality.png",
                                                                   labels=run.names),
                 "Mass orthonormality of the expanded shapes, V^T M V (paper Fig. 15)")


def _fig_strain_energy(page: _Page, run: _Run, plots):
    """``strain_energy.png``: strain energy share per element and flexible mode (paper Fig. 12); for many
    elements the share in each located region (and the truly changed elements) per mode."""
    se = _get(run.result, "strain_energy_share")
    if not callable(se):
        page.skipped["strain_energy"] = "result has no strain_energy_share()"
        return
    names, rigid, hl = run.names, run.rigid, run.hl

    def draw():
        S = np.asarray(se(), dtype=float)
        flexible = S.sum(axis=0) > 0                     # rigid-body modes have no strain energy
        if rigid.size == S.shape[1]:
            flexible &= ~rigid                           # ... and 0 Hz modes only round-off
        keep = np.flatnonzero(flexible)
        if keep.size == 0:
            raise ValueError("no flexible mode (all measured modes are rigid-body modes)")
        lab = [names[i] for i in keep] if names is not None and len(names) == S.shape[1] else \
            [f"mode {i + 1}" for i in keep]
        if run.summarize:
            groups = {f"R{k + 1}": r_ for k, r_ in enumerate(run.region_sets[:4])}
            if hl:
                groups["truly changed"] = hl
            return plots.plot_strain_energy_summary(S[:, keep], page.out / "strain_energy.png", groups,
                                                    sizes=run.sizes, mode_labels=lab, measure=run.measure,
                                                    word=run.word)
        return plots.plot_strain_energy(S[:, keep], page.out / "strain_energy.png", highlight=hl or None,
                                        mode_labels=lab)
    if run.summarize:
        caption = ("Share of each flexible mode's strain energy in the located regions"
                   + (" and the truly changed elements" if hl else "") + f", against their share of the "
                   f"{run.measure}; and how concentrated each mode's energy is (paper Fig. 12, summarized)")
    else:
        caption = ("Strain energy share per element and flexible mode (paper Fig. 12; rigid-body modes left out)"
                   + ("; D: truly perturbed elements" if hl else ""))
    page.attempt("strain_energy", draw, caption)


def _fig_expansion_errors(page: _Page, run: _Run, plots):
    """``expansion_errors.png``: errors of the expanded shapes against known true shapes (paper Fig. 14)."""
    ts, ee = _get(run.result, "truth_shapes"), _get(run.result, "expansion_error")
    if ts is None or not callable(ee):
        page.skipped["expansion_errors"] = "no truth_shapes to compare the expanded shapes with"
        return
    page.attempt("expansion_errors", lambda: plots.plot_expansion_errors(
        ee(ts), page.out / "expansion_errors.png", labels=run.names),
        "Relative expansion errors of the expanded mode shapes (paper Fig. 14)")


#: The matplotlib figures, in page order.
_FIGURES = (_fig_changes, _fig_frequency_errors, _fig_mac, _fig_history, _fig_parameter_sets,
            _fig_orthogonality, _fig_strain_energy, _fig_expansion_errors)


# ------------------------------------------------------------------ summary.json
def _summary(page: _Page, run: _Run, disc: _Discovery) -> dict:
    """``result.summary()`` (the discovery report's when it has one) plus what the report adds."""
    summ = _get(disc.top, "summary")
    if not callable(summ):
        summ = _get(run.result, "summary")
    summary = {}
    if callable(summ):
        try:
            summary = dict(summ())
        except Exception as exc:  # noqa: BLE001
            page.skipped["summary"] = f"{type(exc).__name__}: {exc}"
    if disc.effect is not None:
        summary.setdefault("effect", disc.effect)
    if disc.status is not None:
        summary["explained"] = disc.status["explained"]
        if disc.status["explained"] is False and disc.effect is None:
            summary["effect"] = "not explained: no candidate effect explains the gap"
    summary["element_numbering"] = _numbering(run)
    if "rhoA" in run.eff:
        summary.setdefault("effective_changes", {})
        if isinstance(summary["effective_changes"], dict):
            summary["effective_changes"]["rhoA"] = run.eff["rhoA"]
    if run.ttable:
        summary["truth_changes"] = {k: v for k, v in run.ttable.items()}
    if isinstance(run.truth, dict) and run.ne_truth:
        note = _untangle(run.truth, run.ne_truth)[1]
        if note:
            summary["truth_note"] = note
            page.notes["__truth__"] = note
    if run.rep_b or run.rep_a:
        summary["mac_subspace_before"] = {str(i + 1): d["mac"] for i, d in run.rep_b.items()}
        summary["mac_subspace_after"] = {str(i + 1): d["mac"] for i, d in run.rep_a.items()}
    if run.events:
        summary["history_events"] = [{"iteration": it, "change": t} for it, t in run.events]
    if run.regions:
        summary["regions"] = run.regions
    summary["headline"] = _headline(run)
    return summary


# ------------------------------------------------------------------ index.html

def _fmt(x, pct=False):
    try:
        v = float(x)
    except (TypeError, ValueError):
        return html.escape(str(x))
    if not math.isfinite(v):
        return "n/a"
    return f"{100 * v:+.3g} %" if pct else f"{v:.4g}"


def _largest(v, tel, n=5, where=None) -> str:
    """"<b>46</b>: +100 % (truly changed), ..." without negligible entries; a uniform field in one item.

    ``where``: region index per element (-1 outside): each element is tagged "(in R1)" or
    "(outside the regions)"."""
    fin = np.where(np.isfinite(v), v, 0.0)
    amax = float(np.max(np.abs(fin))) if fin.size else 0.0
    if amax <= 1e-9:
        return f"none: every element {_fmt(0.0, pct=True).replace('+', '')}"
    if np.ptp(fin) <= 1e-4 * amax and fin.size > 1:
        return f"all {fin.size} elements: {_fmt(float(np.mean(fin)), pct=True)}"
    order = [int(e) for e in np.argsort(-np.abs(fin), kind="stable")[:n] if abs(fin[e]) >= 1e-4 * amax]
    tag = (lambda e: f" (in R{where[e] + 1})" if where[e] >= 0 else " (outside the regions)") \
        if where is not None else (lambda e: "")
    items = [f"<b>{e + 1}</b>: {_fmt(v[e], pct=True)}{tag(e)}" + (" (truly changed)" if e in tel else "")
             for e in order]
    rest = int(np.sum(np.abs(fin) >= 1e-4 * amax)) - len(order)
    return ", ".join(items) + (f" (+{rest} more)" if rest > 0 else "")


def _row(k, v) -> str:
    return f"<tr><th>{html.escape(k)}</th><td>{v}</td></tr>"


def _mac_text(result, rep) -> str | None:
    """"mean MAC before / after", with repeated pairs compared as subspaces when there are some."""
    mb, ma = _get(result, "mac_before"), _get(result, "mac_after")
    if mb is None or ma is None or np.ndim(mb) != 2 or np.shape(mb)[0] != np.shape(mb)[1]:
        return None
    txt = f"{np.mean(np.diag(mb)):.4f} / {np.mean(np.diag(ma)):.4f}"
    rb, ra = rep
    if rb or ra:
        db, da = np.diag(mb).astype(float).copy(), np.diag(ma).astype(float).copy()
        for i, d in rb.items():
            db[i] = d["mac"]
        for i, d in ra.items():
            da[i] = d["mac"]
        txt += (f"; {np.mean(db):.4f} / {np.mean(da):.4f} with repeated pairs compared as subspaces "
                "(see the MAC figure)")
    return txt


#: A measured mode counts in the headline frequency error only when paired with at least this MAC.
MAC_HEADLINE = 0.8


def _headline(run: _Run) -> dict:
    """The headline frequency errors: flexible modes paired with MAC >= :data:`MAC_HEADLINE` only.

    A measured mode paired with a distant analytical mode at a low MAC (V.D's mechanism mode at
    489 Hz paired with a 2683 Hz mode at MAC 0.63: "+449 %") is a pairing artefact, not an error
    of the model: it is listed as weakly paired, with its error and MAC, and not counted.
    Rigid-body modes have no relative error; unpaired modes have none either (listed).
    """
    out = {"rule": f"largest |relative frequency error| over the flexible measured modes paired with MAC >= "
                   f"{MAC_HEADLINE}; rigid-body, unpaired and weakly paired modes are listed, not counted"}
    for when in ("before", "after"):
        err = _get(run.result, f"frequency_error_{when}")
        if err is None:
            continue
        e = np.asarray(err, dtype=float).ravel()
        r = e.size
        mac = _get(run.result, f"mac_{when}")
        d = np.diag(np.asarray(mac, dtype=float)) if mac is not None and np.ndim(mac) == 2 and \
            np.shape(mac)[0] == np.shape(mac)[1] == r else None
        flex = ~run.rigid if run.rigid.size == r else np.ones(r, dtype=bool)
        unp = np.isin(np.arange(r), list(map(int, _get(run.result, f"unpaired_{when}") or [])))
        paired = flex & np.isfinite(e) & ~unp
        strong = paired & (d >= MAC_HEADLINE) if d is not None else paired
        weak = np.flatnonzero(paired & ~strong)
        out[f"max_frequency_error_{when}"] = float(np.max(np.abs(e[strong]))) if strong.any() else None
        out[f"counted_{when}"] = [int(i) + 1 for i in np.flatnonzero(strong)]
        out[f"weakly_paired_{when}"] = [{"mode": int(i) + 1, "error": float(e[i]), "mac": float(d[i])} for i in weak]
        out[f"unpaired_{when}"] = [int(i) + 1 for i in np.flatnonzero(flex & ~paired)]
    return out


def _headline_text(h: dict, when: str, names) -> str:
    """"18.2 % (3 flexible modes paired with MAC >= 0.8); not counted: mode 4 (489 Hz) +449 % at MAC 0.63"."""
    name = lambda m: names[m - 1] if names is not None and m - 1 < len(names) else f"mode {m}"
    v, counted = h.get(f"max_frequency_error_{when}"), h.get(f"counted_{when}", [])
    txt = (f"{100 * v:.3g} % ({len(counted)} flexible mode{'s' if len(counted) != 1 else ''} paired with MAC >= "
           f"{MAC_HEADLINE})") if v is not None else f"n/a: no flexible mode is paired with MAC >= {MAC_HEADLINE}"
    weak = [f"{name(w['mode'])}: {100 * w['error']:+.3g} % at MAC {w['mac']:.2f} (weak pair)"
            for w in h.get(f"weakly_paired_{when}", [])]
    weak += [f"{name(m)}: unpaired" for m in h.get(f"unpaired_{when}", [])]
    return txt + ("; not counted: " + "; ".join(weak) if weak else "")


def _run_rows(run: _Run) -> list:
    """Table rows of the run itself: status, time, frequency errors, MAC, message."""
    esc, result, rows = html.escape, run.result, []
    for k, lab in (("status", "status"), ("status_reason", "status reason"), ("converged", "converged"),
                   ("iterations", "iterations"), ("method", "method")):
        v = _get(result, k)
        if v is not None and v != "":
            rows.append(_row(lab, esc(str(v))))
    sec = _get(result, "seconds")
    if sec is not None:
        rows.append(_row("time", f"{float(sec):.3g} s"))
    h = _headline(run)
    for when in ("before", "after"):
        if f"counted_{when}" in h:
            rows.append(_row(f"max |frequency error| {when}", esc(_headline_text(h, when, run.names))))
    mac = _mac_text(result, (run.rep_b, run.rep_a))
    if mac is not None:
        rows.append(_row("mean MAC diagonal before / after", mac))
    msg = _get(result, "message")
    if msg:
        rows.append(_row("message", esc(str(msg))))
    return rows


def _change_rows(run: _Run, notes: dict) -> list:
    """Table rows of the changes: largest per quantity, the true changes, the regions."""
    esc, tt, rows = html.escape, run.ttable, []
    for name, vals in [(p, run.changes[p]) for p in run.params] + list(run.eff.items()):
        v = np.asarray(vals, dtype=float).ravel()
        if not v.size:
            continue
        tel = set(np.flatnonzero(np.abs(tt[name]) > 1e-12).tolist()) if name in tt else set()
        if run.region_sets and run.word != "member":
            from .plots import _region_index
            where = _region_index(v.size, [r_[r_ < v.size] for r_ in run.region_sets])
            means = "; ".join(f"R{k + 1}: mean {_fmt(float(np.mean(v[r_[r_ < v.size]])), pct=True)} over "
                              f"{r_.size:,} {run.word}s" for k, r_ in enumerate(run.region_sets[:6]))
            rows.append(_row(f"{name} change in the located regions", esc(means)))
            rows.append(_row(f"largest single {name} changes ({run.word}: change)", _largest(v, tel, where=where)))
            continue
        rows.append(_row(f"largest {name} changes (element: change)", _largest(v, tel)))
    for k, t in tt.items():
        nz = np.flatnonzero(np.abs(t) > 1e-12)
        if not nz.size:
            rows.append(_row(f"true {k} changes", "none"))
        elif np.ptp(t) <= 1e-9 * np.max(np.abs(t)):
            rows.append(_row(f"true {k} changes", f"all {t.size} elements: {_fmt(t[0], pct=True)}"))
        elif run.summarize and nz.size > 20:              # many cells: how many and how much, not which
            vals, counts = np.unique(np.round(t[nz], 9), return_counts=True)
            rows.append(_row(f"true {k} changes", esc("; ".join(
                f"{_fmt(x, pct=True)} over {c:,} {run.word}s" for x, c in zip(vals[:6], counts[:6]))
                + (" ..." if vals.size > 6 else "") + " (outlined in black on the maps)")))
        else:
            rows.append(_row(f"true {k} changes", ", ".join(f"<b>{e + 1}</b>: {_fmt(t[e], pct=True)}"
                                                            for e in nz[:20]) + (" ..." if nz.size > 20 else "")))
    if notes.get("__truth__"):
        rows.append(_row("truth", esc(notes["__truth__"])))
    for k, rg in enumerate(run.regions):
        try:
            els = np.asarray(rg.get("elements", []), dtype=int).ravel()
            shown = ", ".join(str(e + 1) for e in els[:12]) + (" ..." if els.size > 12 else "")
            cen = rg.get("centroid")
            cen = "(" + ", ".join(f"{float(c):.3g}" for c in np.ravel(cen)) + ")" if cen is not None else "n/a"
            mean = _fmt(rg.get("mean_change"), pct=True)
            rows.append(_row(f"region {k + 1} (outlined on the maps)",
                             f"{els.size} elements ({esc(shown)}); mean change {mean}; "
                             f"{run.measure} {_fmt(rg.get('size'))}; centroid {esc(cen)}"))
        except (TypeError, ValueError, AttributeError):
            continue
    return rows


def _figure_html(f, c, notes) -> str:
    esc = html.escape
    note = notes.get(f)
    return (f'<figure><img src="{esc(f)}" alt="{esc(c)}"><figcaption>{esc(c)} '
            f'(<a href="{esc(f)}">{esc(f)}</a>)'
            + (f'<br><span class="note">{esc(note)}</span>' if note else "") + "</figcaption></figure>")


def _effect_html(page: _Page, disc: _Discovery) -> str:
    """The yellow box of a discovery report: the effect, or why there is none; explained or not."""
    esc, status, no_effect = html.escape, disc.status, disc.no_effect
    chi = ""
    if status is not None and status.get("chi2_after") is not None and status.get("chi2_critical") is not None:
        before = f"{status['chi2_before']:.4g} before, " if status.get("chi2_before") is not None else ""
        chi = (f" Misfit chi2: {before}{status['chi2_after']:.4g} after; no-effect threshold "
               f"{status['chi2_critical']:.4g}.")
    unexplained = status is not None and status.get("explained") is False
    if disc.effect:
        out = f'<div class="effect"><b>Discovered effect:</b> {esc(disc.effect)}.'
        if unexplained:
            out += (" <b>The data are still not explained</b>: with this effect added the misfit stays "
                    "above the noise threshold, so something else is missing too.")
        out += f"{esc(chi)}</div>"
        if page.effect_fig:
            out += "\n" + _figure_html(*page.effect_fig, page.notes)
        return out
    if no_effect is None:
        return ""
    if unexplained:
        extra = "" if "not explained" in no_effect.lower() or no_effect.strip() == "no missing effect" \
            else f" ({esc(no_effect)})"
        return (f'<div class="effect"><b>Discovered effect:</b> none found, and the data are <b>not '
                f'explained</b>: the model misfits them beyond the noise, but no candidate effect '
                f'explains the gap{extra}.{esc(chi)} There is nothing to draw (no effect map).</div>')
    extra = "" if no_effect.strip() == "no missing effect" else f" ({esc(no_effect)})"
    return (f'<div class="effect"><b>Discovered effect:</b> none: no missing effect{extra}; '
            f'the model agrees with the data within the noise.{esc(chi)} There is nothing to draw '
            f'(no effect map).</div>')


def _html(page: _Page, run: _Run, disc: _Discovery) -> str:
    """``index.html``: the effect (discovery), the key numbers, the figures, what was not shown."""
    esc = html.escape
    skip = ""
    if page.skipped:
        skip = "<h2>Not shown</h2><ul>" + "".join(f"<li><b>{esc(k)}</b>: {esc(v)}</li>"
                                                  for k, v in page.skipped.items()) + "</ul>"
    return _PAGE.format(title=esc(page.title), run_id=esc(page.run_id), effect=_effect_html(page, disc),
                        numbering=esc(_numbering(run)),
                        rows="".join(_run_rows(run) + _change_rows(run, page.notes)),
                        figs="\n".join(_figure_html(f, c, page.notes) for f, c in page.files), skip=skip)


_PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width, initial-scale=1">
<meta name="skfem-update-run" content="{run_id}">
<title>{title}</title>
<style>
*, *::before, *::after {{ box-sizing: border-box; }}
body {{ font-family: sans-serif; margin: 1.5em auto; padding: 0 1em; max-width: 1200px; color: #222; }}
table {{ border-collapse: collapse; margin: 1em 0; max-width: 100%; }}
th, td {{ border: 1px solid #ccc; padding: 4px 10px; text-align: left; vertical-align: top;
          overflow-wrap: anywhere; }}
th {{ background: #f4f4f4; font-weight: normal; }}
figure {{ margin: 1.5em 0; }} img {{ max-width: 100%; height: auto; border: 1px solid #ddd; }}
figcaption {{ color: #555; font-size: 0.9em; }} .note {{ color: #333; }}
.effect {{ background: #fff7bc; border: 1px solid #e0c050; padding: 0.6em 1em; margin: 1em 0; }}
</style></head><body>
<h1>{title}</h1>
{effect}
<p>Element numbering: {numbering}.
Relative changes are (updated - initial) / initial. Numbers: <a href="summary.json">summary.json</a>.</p>
<table>{rows}</table>
{figs}
{skip}
<p class="note">Run {run_id}: every figure and <a href="summary.json">summary.json</a> carry this run id.</p>
</body></html>
"""


# ------------------------------------------------------------------ paper examples: one page for all
_PAPER_TITLES = {"va": "V.A truss, stiffness (EA24 -33.3 %, EA46 +100 %)",
                 "vb": "V.B cantilever 2D, uniform E +1.0101 %",
                 "vc": "V.C cantilever 3D, A7 -1 % / -70 % (rho*A at element 7)",
                 "vd": "V.D truss, members 44 and 45 missing (mass updating)"}


def _runs(name, summ):
    """[(run, numbers)] of one example's summary: nested {run: {...}} or one flat dict."""
    if isinstance(summ, dict) and summ and all(isinstance(v, dict) for v in summ.values()) and \
            not any(k.startswith(("max_freq", "iterations")) for k in summ):
        return list(summ.items())
    return [("", summ if isinstance(summ, dict) else {})]


def _result_words(d) -> str:
    found = [(k[len("found_"):].replace("_", " and "), v) for k, v in d.items() if k.startswith("found_")]
    if found:
        return "; ".join(f"members {w} {'found' if v else 'NOT found'}" for w, v in found)
    if "E_mean_percent" in d:
        return f"E {float(d['E_mean_percent']):+.4f} % (mean)"
    for k in d:
        if k.startswith("true_") and k[len("true_"):] in d:
            q = k[len("true_"):]
            m = re.fullmatch(r"(.+)_change_(\d+)", q)
            what = f"{m.group(1).replace('rhoA', 'rho*A')} at element {m.group(2)}" if m else q
            return f"{what} {100 * float(d[q]):+.4g} % (true {100 * float(d[k]):+.4g} %)"
    return ""


def _paper_errors(d: dict, folder: Path) -> str:
    """"27.3 % -> 7.8e-10 %" of one paper run: the report's headline (paired flexible modes with MAC >=
    :data:`MAC_HEADLINE`, read back from a complete report), else the example's own numbers."""
    from .outdir import verify_report

    pc = lambda x, d: "n/a" if x is None else f"{100 * float(x):.{d}g} %"
    rep = verify_report(folder)
    h = (rep["summary"] or {}).get("headline") if rep["complete"] else None
    if h:
        fe = f"{pc(h.get('max_frequency_error_before'), 3)} -> {pc(h.get('max_frequency_error_after'), 2)}"
        left = {w["mode"] for k in ("weakly_paired_before", "weakly_paired_after") for w in h.get(k, [])} | \
            {m for k in ("unpaired_before", "unpaired_after") for m in h.get(k, [])}
        return fe + (f" (mode{'s' if len(left) > 1 else ''} {', '.join(map(str, sorted(left)))} weakly paired or "
                     "unpaired: not counted)" if left else "")
    fb, fa = d.get("max_freq_error_before"), d.get("max_freq_error_after")
    return f"{pc(fb, 3)} -> {pc(fa, 2)}" if fb is not None or fa is not None else ""


def paper_rows(out_dir: str | os.PathLike, summaries: Mapping[str, dict]) -> list[dict[str, str | None]]:
    """One row per report of the paper examples: example, run, result, frequency error, link."""
    out = Path(out_dir)
    rows = []
    for name, summ in summaries.items():
        for run, d in _runs(name, summ):
            folder = Path(f"paper_{name}") / run if run else Path(f"paper_{name}")
            sec = d.get("seconds", d.get("seconds_total"))
            rows.append({"example": name, "run": run or "-", "result": _result_words(d),
                         "frequency_error": _paper_errors(d, out / folder),
                         "iterations": str(d.get("iterations", "")),
                         "seconds": f"{float(sec):.2g} s" if sec is not None else "",
                         "link": (folder / "index.html").as_posix() if (out / folder / "index.html").is_file()
                         else None})
    return rows


def paper_index(out_dir: str | os.PathLike, summaries: Mapping[str, dict]) -> Path:
    """``out_dir/index.html``: the paper examples' reports with their key numbers."""
    esc = html.escape
    out = Path(out_dir)
    body = []
    rows = paper_rows(out, summaries)
    for name in summaries:
        body.append(f"<h2>{esc(_PAPER_TITLES.get(name, name))}</h2><table><tr><th>run</th><th>result</th>"
                    "<th>max |frequency error| before -> after</th><th>iterations</th><th>time</th></tr>")
        for r in rows:
            if r["example"] != name:
                continue
            link = f'<a href="{esc(r["link"])}">{esc(r["run"] if r["run"] != "-" else "report")}</a>' \
                if r["link"] else esc(r["run"])
            body.append(f"<tr><td>{link}</td><td>{esc(r['result'])}</td><td>{esc(r['frequency_error'])}</td>"
                        f"<td>{esc(r['iterations'])}</td><td>{esc(r['seconds'])}</td></tr>")
        body.append(f'</table><p>Numbers: <a href="paper_{esc(name)}/paper_{esc(name)}.json">'
                    f'paper_{esc(name)}.json</a></p>')
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width, initial-scale=1">
<title>Farhat &amp; Hemez 1993, Sec. V: the paper's examples</title>
<style>
*, *::before, *::after {{ box-sizing: border-box; }}
body {{ font-family: sans-serif; margin: 1.5em auto; padding: 0 1em; max-width: 1200px; color: #222; }}
table {{ border-collapse: collapse; margin: 0.5em 0; max-width: 100%; }}
th, td {{ border: 1px solid #ccc; padding: 4px 10px; text-align: left; overflow-wrap: anywhere; }}
th {{ background: #f4f4f4; font-weight: normal; }}
</style></head><body>
<h1>The paper's examples (Farhat &amp; Hemez 1993, Sec. V)</h1>
<p>One report per run (click the run). Element numbering: {esc(ELEMENT_NUMBERING)}. All summaries:
<a href="paper_summary.json">paper_summary.json</a>.</p>
{''.join(body)}
</body></html>
"""
    p = out / "index.html"
    write_atomic(p, page)
    return p
