"""One folder per updating run: PNG figures, ``summary.json`` and an ``index.html`` showing them.

:func:`report` takes the result of :func:`skfem_update.update` (or of
:func:`skfem_update.discover`) and writes

* ``map_<parameter>.png``: each updated parameter's relative change drawn on the structure
  (PyVista, :func:`skfem_update.viz.render_parameter_map`), one per effective product
  (``map_effective_EA.png``) too, with the true changes and the sensors marked;
* ``changes.png`` (bars per element, paper Fig. 3), ``frequency_errors.png`` (Fig. 2),
  ``mac.png``, ``history.png``, ``parameter_sets.png`` (Table 1), ``orthogonality.png``
  (Fig. 15), ``strain_energy.png`` (Fig. 12), ``expansion_errors.png`` (Fig. 14), each when
  the result has the data for it (what was skipped, and why, is in ``summary.json``);
* ``effect.png`` (a :func:`skfem_update.discover` report with an effect): where the effect is,
  on the analytical model in grey (:func:`skfem_update.viz.render_effect_map`): a spring symbol
  at its node and DOF, a sphere for a point mass, the changed or missing element highlighted;
  first on the page, under the effect's description;
* ``summary.json``: ``result.summary()`` plus ``"files"`` and ``"skipped"``;
* ``index.html``: everything on one page, with a table of the key numbers.

The result is duck-typed: any object with the attributes documented in :func:`report` works.
"""
from __future__ import annotations

import html
import json
import math
import re
from pathlib import Path

import numpy as np

__all__ = ["report"]

_DIR = {"ux": (1.0, 0.0, 0.0), "uy": (0.0, 1.0, 0.0), "uz": (0.0, 0.0, 1.0)}
_AXIS = {"rx": (1.0, 0.0, 0.0), "ry": (0.0, 1.0, 0.0), "rz": (0.0, 0.0, 1.0)}


def _jsonable(x):
    """Plain JSON types; NaN and inf become None (JSON has no NaN)."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, Path):
        return str(x)
    return x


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
        except Exception:  # noqa: BLE001 - a sensor we cannot place is just not drawn
            continue
        if name in _DIR:
            out.append((P[int(node)], _DIR[name]))
    return out or None


def _truth_for(truth, name, ne):
    """(values, label) of the true relative change to show on the map of ``name``."""
    if truth is None:
        return None, "true change"
    if not isinstance(truth, dict):
        t = np.asarray(truth, dtype=float).ravel()
        return (t, "true change") if t.size == ne else (None, "true change")
    if name in truth:
        t = np.asarray(truth[name], dtype=float).ravel()
        return (t, "true change") if t.size == ne else (None, "true change")
    # an effective product such as "EA": combine the factors that are known
    parts = [p for p in truth if p and name.startswith(p) and name[len(p):] in truth] if len(name) > 1 else []
    if parts:
        a = parts[0]
        b = name[len(a):]
        ta, tb = (np.asarray(truth[k], dtype=float).ravel() for k in (a, b))
        if ta.size == ne and tb.size == ne:
            return (1 + ta) * (1 + tb) - 1, "true change"
    # otherwise show where the truth is, whatever parameter it was in
    for k, v in truth.items():
        t = np.asarray(v, dtype=float).ravel()
        if t.size == ne and np.any(t != 0):
            return t, f"true {k} change"
    return None, "true change"


def _truth_elements(truth, ne) -> list:
    if truth is None:
        return []
    vals = truth.values() if isinstance(truth, dict) else [truth]
    hit = np.zeros(ne, dtype=bool)
    for v in vals:
        t = np.asarray(v, dtype=float).ravel()
        if t.size == ne:
            hit |= t != 0
    return np.flatnonzero(hit).tolist()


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
        return dict(kind="spring", node=node, direction=(_AXIS if rot else _DIR)[d], rotational=rot,
                    label=f"node {node} {d}: k = {mag:.3g} {units}".rstrip(),
                    legend=f"orange {'spiral' if rot else 'zig-zag'} + hatch = "
                           f"{'rotational' if rot else 'translational'} spring to ground at {where}")
    if kind == "added_mass":
        node = int(loc[0])
        frac = None
        try:
            frac = mag / float(model.total_mass())
        except Exception:  # noqa: BLE001 - without the model's mass the sphere gets a medium size
            pass
        share = f" ({100 * frac:.2g} % of the structure)" if frac is not None and math.isfinite(frac) else ""
        return dict(kind="mass", node=node, mass_fraction=frac, label=f"node {node}: m = {mag:.3g} {units}{share}",
                    legend=f"orange sphere = point mass at node {node} (size grows with the mass)")
    if kind in ("stiffness_change", "mass_change"):
        e = int(loc[0])
        par = _get(effect, "parameter") or ("E" if kind == "stiffness_change" else "rho")
        word = "stiffer" if kind == "stiffness_change" and mag > 0 else "softer" if kind == "stiffness_change" \
            else "heavier" if mag > 0 else "lighter"
        return dict(kind="element", element=e, value=mag, label=f"{e + 1}: {par} {100 * mag:+.1f} %",
                    legend=f"thick {'red' if mag > 0 else 'blue'} member = element {e + 1}, {word} "
                           f"({par} {100 * mag:+.1f} %)")
    if kind == "missing_member":
        e = int(loc[0])
        return dict(kind="missing", element=e, label=f"{e + 1}: missing",
                    legend=f"red dashes = missing member {e + 1} (carries nothing)")
    raise ValueError(f"no drawing for effect kind {kind!r}")


def _mode_names(data, r):
    """Measured mode labels with their frequency ("mode 4 (12.3 Hz)", "mode 1 (rigid)")."""
    names = _get(data, "names")
    names = [str(n) for n in names] if names is not None and len(names) == r else \
        [f"mode {i + 1}" for i in range(r)]
    f = _get(data, "frequencies_hz")
    if f is not None and len(f) == r:
        names = [f"{n} ({float(x):.3g} Hz)" if x > 0 else f"{n} (rigid)" for n, x in zip(names, f)]
    return names


def report(result, out_dir, truth=None, title=None) -> Path:
    """Write the figures, ``summary.json`` and ``index.html`` of an updating run into ``out_dir``.

    Parameters
    ----------
    result : UpdateResult or DiscoveryReport
        Used attributes (missing optional ones skip their figure): ``model`` and
        ``initial_model`` (``points``, ``cells``, ``cell_type``, ``dof_label(i)``,
        ``nelements``), ``parameters``, ``changes`` {name: (ne,) relative}, optional
        ``effective_changes``, ``data`` (ModalData), ``sensor_dofs``, ``history`` (dicts with
        "iteration", "residual", "frequency_error", "corrected"), ``frequency_error_before``
        / ``_after``, ``mac_before`` / ``_after``, ``orthogonality()``,
        ``strain_energy_share()``, ``expansion_error(truth_shapes)`` with ``truth_shapes``,
        ``converged``, ``iterations``, ``seconds``, ``summary()``. An object with ``effect``
        and ``update_result`` (a discovery report) is reported through its update result,
        with the effect described at the top of the page.
    out_dir : str or Path
        Folder to write to (created).
    truth : dict of str -> (ne,) array or (ne,) array, optional
        True relative changes per parameter (for synthetic cases): marked on the maps
        and on the bar charts, listed in the table. A parameter without an entry is shown
        with the truth of another parameter (e.g. the true E error on the map of A) so that
        the location can be compared.
    title : str, optional
        Page title (default "Model updating report").

    Returns
    -------
    pathlib.Path
        ``out_dir``.
    """
    from . import plots, viz

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    effect = None               # the effect(s) in words
    effect_objs: list = []
    no_effect = None            # a discovery report without an effect: its message
    top = result
    if _get(result, "update_result") is not None:
        if _get(result, "effect") is not None:
            many = list(_get(result, "effects") or [])
            effect_objs = many if many and many[0] is result.effect else [result.effect]
            effect = " + ".join(_effect_text(e) for e in effect_objs)
        else:
            no_effect = str(_get(result, "message") or "no missing effect")
        result = result.update_result
    title = title or "Model updating report"
    files: list = []            # (file name, caption)
    skipped: dict = {}

    def attempt(key, fn, caption):
        try:
            p = fn()
        except Exception as exc:  # noqa: BLE001 - one bad figure must not lose the others
            skipped[key] = f"{type(exc).__name__}: {exc}"
            return
        files.append((Path(p).name, caption))

    model = _get(result, "model") or _get(result, "initial_model")
    changes = dict(_get(result, "changes") or {})
    params = [p for p in (_get(result, "parameters") or list(changes)) if p in changes]
    eff = dict(_get(result, "effective_changes") or {})
    data = _get(result, "data")

    # ---------------------------------------------------------------- maps
    geom = model is not None and _get(model, "points") is not None and _get(model, "cells") is not None
    sensors = _sensors(model, result) if geom else None
    maps = [(p, changes[p], f"map_{_safe(p)}.png", f"Adjusted {p}: relative change per element")
            for p in params]
    maps += [(k, v, f"map_effective_{_safe(k)}.png", f"Effective {k} (product): relative change per element")
             for k, v in eff.items()]
    for name, vals, fname, caption in maps:
        key = fname[:-4]
        if not geom:
            skipped[key] = "the model has no drawing geometry (points/cells)"
            continue
        vals = np.asarray(vals, dtype=float).ravel()
        ne = int(np.asarray(model.cells).shape[0])
        if vals.size != ne:
            skipped[key] = f"{vals.size} values for {ne} drawn elements (parameter of another element group)"
            continue
        t, tlabel = _truth_for(truth, name, ne)
        attempt(key, lambda: viz.render_parameter_map(
            model.points, model.cells, model.cell_type, vals, out / fname, title=f"{title}: {caption}",
            truth=t, truth_label=tlabel, sensors=sensors), caption)

    # ---------------------------------------------------------------- effect map
    effect_fig = None
    if effect_objs:
        base = _get(result, "initial_model") or model
        if base is None or _get(base, "points") is None or _get(base, "cells") is None:
            skipped["effect"] = "the model has no drawing geometry (points/cells)"
        else:
            try:
                drawn = [_effect_drawing(e, base) for e in effect_objs]
                several = len(drawn) > 1
                p = viz.render_effect_map(base.points, base.cells, base.cell_type, out / "effect.png", drawn,
                                          title=f"Discovered effect{'s' if several else ''}: {effect}",
                                          sensors=sensors)
                effect_fig = (Path(p).name, f"Where the discovered effect{'s are' if several else ' is'}, "
                                            "on the analytical model (grey)")
            except Exception as exc:  # noqa: BLE001 - the other figures are still worth having
                skipped["effect"] = f"{type(exc).__name__}: {exc}"

    # ---------------------------------------------------------------- matplotlib figures
    bars = {p: changes[p] for p in params}
    bars.update({k: v for k, v in eff.items()})
    if bars:
        tb = None
        if truth is not None:
            tb = {}
            for k, v in bars.items():
                t, lab = _truth_for(truth, k, np.asarray(v).size)
                if t is not None and lab == "true change":
                    tb[k] = t
        attempt("changes", lambda: plots.plot_parameter_changes(bars, out / "changes.png", truth=tb,
                                                                title="Adjusted parameters (relative change)"),
                "Relative change of every updated parameter per element (paper Fig. 3)")
    else:
        skipped["changes"] = "no parameter changes in the result"

    fb, fa = _get(result, "frequency_error_before"), _get(result, "frequency_error_after")
    r = len(fb) if fb is not None else 0
    names = _mode_names(data, r) if r else None
    if fb is not None and fa is not None:
        attempt("frequency_errors", lambda: plots.plot_frequency_errors(fb, fa, out / "frequency_errors.png",
                                                                        labels=names),
                "Relative frequency errors before and after updating (paper Fig. 2)")
    else:
        skipped["frequency_errors"] = "no frequency_error_before/after"

    mb, ma = _get(result, "mac_before"), _get(result, "mac_after")
    if mb is not None and ma is not None:
        mlab = names if names is not None and np.asarray(mb).shape[0] == len(names) else None
        attempt("mac", lambda: plots.plot_mac(mb, ma, out / "mac.png", labels=mlab),
                "MAC of measured vs paired analytical modes, before and after")
    else:
        skipped["mac"] = "no mac_before/mac_after"

    history = list(_get(result, "history") or [])
    if history and any("residual" in h for h in history):
        attempt("history", lambda: plots.plot_history(history, out / "history.png"),
                "Convergence: residual norm and largest frequency error per iteration")
    else:
        skipped["history"] = "no iteration history"

    steps = [h for h in history if "corrected" in h and h.get("iteration", 1) != 0]
    ne_model = int(_get(model, "nelements") or 0) if model is not None else 0
    hl = _truth_elements(truth, ne_model) if ne_model else []
    if steps and any(h["corrected"] for h in steps):
        attempt("parameter_sets", lambda: plots.plot_parameter_sets(
            [h["corrected"] for h in steps], out / "parameter_sets.png", highlight=hl or None,
            iterations=[h.get("iteration", k + 1) for k, h in enumerate(steps)]),
            "Parameters corrected at each iteration (paper Table 1)")
    else:
        skipped["parameter_sets"] = "no corrected-parameter sets in the history"

    orth = _get(result, "orthogonality")
    if callable(orth):
        attempt("orthogonality", lambda: plots.plot_orthogonality(orth(), out / "orthogonality.png",
                                                                  labels=names),
                "Mass orthonormality of the expanded shapes, V^T M V (paper Fig. 15)")
    else:
        skipped["orthogonality"] = "result has no orthogonality()"

    se = _get(result, "strain_energy_share")
    if callable(se):
        def _se():
            S = np.asarray(se(), dtype=float)
            keep = np.flatnonzero(S.sum(axis=0) > 0)          # rigid-body modes have no strain energy
            if keep.size == 0:
                raise ValueError("no mode with strain energy")
            lab = [names[i] for i in keep] if names is not None and len(names) == S.shape[1] else \
                [f"mode {i + 1}" for i in keep]
            return plots.plot_strain_energy(S[:, keep], out / "strain_energy.png", highlight=hl or None,
                                            mode_labels=lab)
        attempt("strain_energy", _se, "Strain energy share per element and mode (paper Fig. 12)"
                + ("; D: truly perturbed elements" if hl else ""))
    else:
        skipped["strain_energy"] = "result has no strain_energy_share()"

    ts, ee = _get(result, "truth_shapes"), _get(result, "expansion_error")
    if ts is not None and callable(ee):
        attempt("expansion_errors", lambda: plots.plot_expansion_errors(ee(ts), out / "expansion_errors.png",
                                                                        labels=names),
                "Relative expansion errors of the expanded mode shapes (paper Fig. 14)")
    else:
        skipped["expansion_errors"] = "no truth_shapes to compare the expanded shapes with"

    # ---------------------------------------------------------------- summary.json
    summ = _get(top, "summary")
    if not callable(summ):
        summ = _get(result, "summary")
    summary = {}
    if callable(summ):
        try:
            summary = dict(summ())
        except Exception as exc:  # noqa: BLE001
            skipped["summary"] = f"{type(exc).__name__}: {exc}"
    if effect is not None:
        summary.setdefault("effect", effect)
    names_written = ([effect_fig[0]] if effect_fig else []) + [f for f, _ in files] + ["summary.json",
                                                                                          "index.html"]
    summary["files"] = names_written
    summary["skipped"] = skipped
    (out / "summary.json").write_text(json.dumps(_jsonable(summary), indent=2))

    # ---------------------------------------------------------------- index.html
    (out / "index.html").write_text(_html(title, effect, result, files, skipped, params, changes, eff, truth,
                                          ne_model, effect_fig=effect_fig, no_effect=no_effect))
    return out


def _fmt(x, pct=False):
    try:
        v = float(x)
    except (TypeError, ValueError):
        return html.escape(str(x))
    if not math.isfinite(v):
        return "n/a"
    return f"{100 * v:+.3g} %" if pct else f"{v:.4g}"


def _html(title, effect, result, files, skipped, params, changes, eff, truth, ne, effect_fig=None,
          no_effect=None) -> str:
    esc = html.escape
    rows = []

    def row(k, v):
        rows.append(f"<tr><th>{esc(k)}</th><td>{v}</td></tr>")

    for k, lab in (("converged", "converged"), ("iterations", "iterations"), ("method", "method")):
        v = _get(result, k)
        if v is not None:
            row(lab, esc(str(v)))
    sec = _get(result, "seconds")
    if sec is not None:
        row("time", f"{float(sec):.3g} s")
    for k, lab in (("frequency_error_before", "max |frequency error| before"),
                   ("frequency_error_after", "max |frequency error| after")):
        v = _get(result, k)
        if v is not None:
            a = np.abs(np.asarray(v, dtype=float))
            a = a[np.isfinite(a)]
            row(lab, f"{100 * a.max():.3g} %" if a.size else "n/a")
    mb, ma = _get(result, "mac_before"), _get(result, "mac_after")
    if mb is not None and ma is not None and np.ndim(mb) == 2 and np.shape(mb)[0] == np.shape(mb)[1]:
        row("mean MAC diagonal before / after", f"{np.mean(np.diag(mb)):.4f} / {np.mean(np.diag(ma)):.4f}")
    msg = _get(result, "message")
    if msg:
        row("message", esc(str(msg)))
    tel = set(_truth_elements(truth, ne)) if ne else set()
    for name, vals in [(p, changes[p]) for p in params] + list(eff.items()):
        v = np.asarray(vals, dtype=float).ravel()
        if not v.size:
            continue
        order = np.argsort(-np.abs(np.where(np.isfinite(v), v, 0)))[:5]
        items = ", ".join(f"<b>{e + 1}</b>: {_fmt(v[e], pct=True)}" + (" (true element)" if e in tel else "")
                          for e in order)
        row(f"largest {name} changes (element: change)", items)
    if truth is not None:
        td = truth if isinstance(truth, dict) else {"": truth}
        for k, t in td.items():
            t = np.asarray(t, dtype=float).ravel()
            nz = np.flatnonzero(t != 0)
            if nz.size:
                row(f"true {k} changes".replace("  ", " "),
                    ", ".join(f"<b>{e + 1}</b>: {_fmt(t[e], pct=True)}" for e in nz[:20])
                    + (" ..." if nz.size > 20 else ""))
    def figure(f, c):
        return (f'<figure><img src="{esc(f)}" alt="{esc(c)}"><figcaption>{esc(c)} '
                f'(<a href="{esc(f)}">{esc(f)}</a>)</figcaption></figure>')

    figs = "\n".join(figure(f, c) for f, c in files)
    skip = ""
    if skipped:
        skip = "<h2>Not shown</h2><ul>" + "".join(f"<li><b>{esc(k)}</b>: {esc(v)}</li>"
                                                  for k, v in skipped.items()) + "</ul>"
    eff_html = ""
    if effect:
        eff_html = f'<div class="effect"><b>Discovered effect:</b> {esc(effect)}</div>'
        if effect_fig:
            eff_html += "\n" + figure(*effect_fig)
    elif no_effect is not None:
        extra = "" if no_effect.strip() == "no missing effect" else f" ({esc(no_effect)})"
        eff_html = (f'<div class="effect"><b>Discovered effect:</b> none: no missing effect{extra}; '
                    f'there is nothing to draw (no effect map).</div>')
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{esc(title)}</title>
<style>
body {{ font-family: sans-serif; margin: 1.5em auto; max-width: 1450px; color: #222; }}
table {{ border-collapse: collapse; margin: 1em 0; }}
th, td {{ border: 1px solid #ccc; padding: 4px 10px; text-align: left; vertical-align: top; }}
th {{ background: #f4f4f4; font-weight: normal; }}
figure {{ margin: 1.5em 0; }} img {{ max-width: 100%; border: 1px solid #ddd; }}
figcaption {{ color: #555; font-size: 0.9em; }}
.effect {{ background: #fff7bc; border: 1px solid #e0c050; padding: 0.6em 1em; margin: 1em 0; }}
</style></head><body>
<h1>{esc(title)}</h1>
{eff_html}
<p>Element numbers are 1-based like the paper's members (element k is array row k-1).
Relative changes are (updated - initial) / initial. Numbers: <a href="summary.json">summary.json</a>.</p>
<table>{''.join(rows)}</table>
{figs}
{skip}
</body></html>
"""
