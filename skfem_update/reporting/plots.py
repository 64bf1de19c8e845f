"""Matplotlib figures of an updating run (the paper's Fig. 2, 12, 15 and Table 1, and more).

Every function draws on its own :class:`matplotlib.figure.Figure` with the Agg canvas (no
pyplot, no global state, no display), writes a PNG and returns its path. Inputs are plain
arrays and lists, so the functions work without the updater.

Element numbers are printed 1-based like the paper's members: element (array row) ``e``
is member ``e + 1``.
"""
from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

__all__ = [
    "parse_label",
    "plot_change_summary",
    "plot_expansion_errors",
    "plot_frequency_errors",
    "plot_history",
    "plot_mac",
    "plot_orthogonality",
    "plot_parameter_changes",
    "plot_parameter_sets",
    "plot_strain_energy",
    "plot_strain_energy_summary",
]

_BEFORE = "#b2182b"   # red-ish: the model before updating
_AFTER = "#2166ac"    # blue-ish: after
_DPI = 110


def _figure(w, h):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path) -> Path:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=_DPI, facecolor="white")
    return out


def _mode_labels(n, labels):
    if labels is None:
        return [f"mode {i + 1}" for i in range(n)]
    labels = [str(x) for x in labels]
    if len(labels) != n:
        raise ValueError(f"{len(labels)} labels for {n} modes")
    return labels


def _pct(x: float) -> str:
    a = abs(x)
    if a == 0:
        return "0"
    if a >= 10:
        return f"{x:.0f}"
    if a >= 1:
        return f"{x:.1f}"
    if a >= 0.01:
        return f"{x:.2f}"
    return f"{x:.0e}"


def parse_label(label: str) -> tuple:
    """Split a parameter label such as ``"A24"`` into ``("A", 24)``; ``(label, None)`` if no number.

    Examples
    --------
    >>> parse_label("A24"), parse_label("rho7"), parse_label("K_spring")
    (('A', 24), ('rho', 7), ('K_spring', None))
    """
    m = re.fullmatch(r"(.*?[^\d])(\d+)", str(label))
    if not m:
        return str(label), None
    return m.group(1), int(m.group(2))


# --------------------------------------------------------------------------- Fig. 2
def plot_frequency_errors(before, after, path, labels=None, title="Relative frequency errors",
                          na_text="n/a") -> Path:
    """Bars of the relative frequency errors (in %) of each mode before and after updating (paper Fig. 2).

    Parameters
    ----------
    before, after : array_like, shape (r,)
        Relative errors (fractions), analytical vs measured, per measured mode. NaN (e.g. an
        unpaired mode) is drawn as a grey "n/a"; rigid-body modes can be passed as NaN or 0.
    path : str or Path
        PNG to write.
    labels : sequence of str, optional
        One label per mode (default "mode 1", ...).
    title : str, optional
    na_text : str, optional
        Written where a mode has no error (NaN), e.g. "rigid" for 0 Hz modes.

    Returns
    -------
    pathlib.Path

    Examples
    --------
    >>> import tempfile, os
    >>> p = plot_frequency_errors([0.07, -0.02, 0.0], [0.005, 0.001, 0.0],
    ...                           os.path.join(tempfile.mkdtemp(), "f.png"))
    >>> p.suffix
    '.png'
    """
    b = 100 * np.asarray(before, dtype=float).ravel()
    a = 100 * np.asarray(after, dtype=float).ravel()
    if a.shape != b.shape:
        raise ValueError(f"before has {b.size} modes, after {a.size}")
    r = b.size
    names = _mode_labels(r, labels)
    fig = _figure(max(6.0, 0.75 * r + 2.5), 4.2)
    ax = fig.add_subplot(111)
    x = np.arange(r)
    wd = 0.38
    for off, vals, col, lab in ((-wd / 2, b, _BEFORE, "before"), (wd / 2, a, _AFTER, "after")):
        ok = np.isfinite(vals)
        ax.bar(x[ok] + off, vals[ok], wd, color=col, label=lab, edgecolor="black", linewidth=0.4)
        for xi, vi, good in zip(x + off, vals, ok):
            if not good:
                continue
            ax.annotate(_pct(vi), (xi, vi), xytext=(0, 2 if vi >= 0 else -2), textcoords="offset points",
                        ha="center", va="bottom" if vi >= 0 else "top", fontsize=7, color=col)
    for xi in x[~np.isfinite(b) & ~np.isfinite(a)]:
        ax.text(xi, 0, na_text, ha="center", va="bottom", fontsize=8, color="grey")
    ax.axhline(0, color="black", linewidth=0.8)
    ax.set_xlim(-0.6, r - 0.4)                  # modes without bars (rigid, n/a) keep their place
    ax.set_xticks(x)
    tilt = r * max(map(len, names)) > 70
    ax.set_xticklabels(names, rotation=30 if tilt else 0, ha="right" if tilt else "center",
                       rotation_mode="anchor", fontsize=8 if tilt else 9)
    ax.set_ylabel("relative frequency error [%]")
    fin_b, fin_a = np.abs(b[np.isfinite(b)]), np.abs(a[np.isfinite(a)])
    mb = fin_b.max() if fin_b.size else float("nan")
    ma = fin_a.max() if fin_a.size else float("nan")
    ax.set_title(f"{title}: max |error| {mb:.3g} % before, {ma:.3g} % after", fontsize=10)
    lim = np.nanmax(np.abs(np.r_[b, a, 1e-12])) if np.isfinite(np.r_[b, a]).any() else 1.0
    ax.set_ylim(min(-0.08 * lim, np.nanmin(np.r_[b, a, 0.0]) * 1.2), max(0.08 * lim, np.nanmax(np.r_[b, a, 0.0]) * 1.2))
    ax.legend(frameon=False, fontsize=9, loc="upper left", bbox_to_anchor=(1.0, 1.0))   # outside the axes
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, path)


# --------------------------------------------------------------------------- MAC
def plot_mac(mac_before, mac_after, path, labels=None, subspace_before=None, subspace_after=None) -> Path:
    """Two heat maps of the MAC matrix (measured x analytical modes) before and after updating.

    Parameters
    ----------
    mac_before, mac_after : array_like, shape (r, r) or (r, q)
        MAC values in [0, 1]; rows: measured modes, columns: paired analytical modes.
    path : str or Path
    labels : sequence of str, optional
        Measured mode labels (rows and, for square matrices, columns).
    subspace_before, subspace_after : dict of int -> float, optional
        For measured modes (0-based rows) paired with one mode of a repeated pair (several
        analytical modes at one frequency): the MAC with the pair's subspace. Printed in the
        diagonal cell ("pair 1.00") and used for the mean in the title, since the MAC with
        one mode of such a pair depends on the arbitrary basis of the pair.

    Returns
    -------
    pathlib.Path

    Examples
    --------
    >>> import numpy as np, tempfile, os
    >>> p = plot_mac(np.eye(3) * 0.9, np.eye(3), os.path.join(tempfile.mkdtemp(), "mac.png"))
    >>> p.name
    'mac.png'
    """
    mats = [np.atleast_2d(np.asarray(m, dtype=float)) for m in (mac_before, mac_after)]
    subs = [dict(subspace_before or {}), dict(subspace_after or {})]
    r = mats[0].shape[0]
    names = _mode_labels(r, labels)
    n = max(max(m.shape) for m in mats)
    side = min(max(3.2, 0.42 * n + 1.6), 8.0)
    anysub = any(subs)
    fig = _figure(2 * side + 1.2, side + (1.0 if anysub else 0.6))
    axes = [fig.add_subplot(1, 2, i + 1) for i in range(2)]
    im = None
    for ax, M, what, sub in zip(axes, mats, ("before", "after"), subs):
        im = ax.imshow(M, cmap="viridis", vmin=0.0, vmax=1.0, interpolation="nearest")
        d = np.diag(M).astype(float).copy() if M.shape[0] == M.shape[1] else np.array([np.nan])
        ttl = f"MAC {what} (mean diagonal {np.nanmean(d):.3f})"
        if sub and M.shape[0] == M.shape[1]:
            for i, v in sub.items():
                if 0 <= int(i) < d.size:
                    d[int(i)] = v
            ttl += f"\nrepeated pairs as subspaces: mean {np.nanmean(d):.3f}"
        ax.set_title(ttl, fontsize=9 if sub else 10)
        ax.set_xlabel("analytical mode (paired)")
        if what == "before":
            ax.set_ylabel("measured mode")
        ax.set_yticks(range(M.shape[0]))
        ax.set_yticklabels(names, fontsize=8)
        ax.set_xticks(range(M.shape[1]))
        ax.set_xticklabels([str(j + 1) for j in range(M.shape[1])], fontsize=8)
        if max(M.shape) <= 14:
            for (i, j), val in np.ndenumerate(M):
                txt = f"{val:.2f}"
                shown = i == j and i in sub and abs(sub[i] - val) >= 0.005      # only where it differs
                if shown:
                    txt += f"\npair {sub[i]:.2f}"
                ax.text(j, i, txt, ha="center", va="center", fontsize=(6.5 if shown else 7 if n > 8 else 8),
                        color="black" if val > 0.6 else "white")
    if anysub:
        fig.text(0.01, 0.005, "pair: MAC with the subspace of a repeated pair (analytical modes at one frequency; "
                 "any combination of them is a mode, so the MAC with one of them is basis-dependent)",
                 fontsize=7, color="#333333", ha="left", va="bottom", wrap=True)
    fig.colorbar(im, ax=axes, shrink=0.8, label="MAC")
    return _save(fig, path)


# --------------------------------------------------------------------------- history
def plot_history(history: Sequence[dict], path, events=None) -> Path:
    """Residual norm and largest |frequency error| per iteration, log scales.

    Parameters
    ----------
    history : list of dict
        One dict per iteration with "residual" (float) and optionally "iteration",
        "frequency_error" (relative errors of the modes, NaN ignored) and "step" (largest
        relative parameter change of the iteration, drawn when there are no frequency errors).
    path : str or Path
    events : sequence of (iteration, str), optional
        Iterations where something changed (e.g. "+A46", "swap A24 -> E24"): a dashed vertical
        line with the text, so that a jump of the residual there is explained.

    Returns
    -------
    pathlib.Path

    Examples
    --------
    >>> import tempfile, os
    >>> h = [{"iteration": i, "residual": 10.0 ** -i, "frequency_error": [0.1 / (i + 1)]} for i in range(4)]
    >>> plot_history(h, os.path.join(tempfile.mkdtemp(), "h.png")).name
    'h.png'
    """
    if not history:
        raise ValueError("history is empty")
    it = np.array([h.get("iteration", k) for k, h in enumerate(history)], dtype=float)
    res = np.array([float(h.get("residual", np.nan)) for h in history])
    ferr = np.full(len(history), np.nan)
    for k, h in enumerate(history):
        fe = h.get("frequency_error")
        if fe is not None:
            fe = np.abs(np.asarray(fe, dtype=float))
            fe = fe[np.isfinite(fe)]
            if fe.size:
                ferr[k] = 100 * fe.max()
    has_f = np.isfinite(ferr).any()
    step = np.array([float(h["step"]) if h.get("step") is not None else np.nan for h in history])
    has_s = not has_f and bool(np.any(np.isfinite(step) & (step > 0)))
    two = has_f or has_s
    fig = _figure(7.0, 5.2 if two else 3.2)
    ax1 = fig.add_subplot(2 if two else 1, 1, 1)
    pos = np.isfinite(res) & (res > 0)
    ax1.semilogy(it[pos], res[pos], "o-", color="black", markersize=3)
    ax1.set_ylabel("residual norm")
    ok = res[pos]
    if ok.size:
        ax1.set_title(f"Convergence: residual {ok[0]:.3g} -> {ok[-1]:.3g} in {int(it[pos][-1])} iterations",
                      fontsize=10)
    ax1.grid(True, which="both", alpha=0.3)
    if has_f:
        ax2 = fig.add_subplot(2, 1, 2, sharex=ax1)
        okf = np.isfinite(ferr) & (ferr > 0)
        ax2.semilogy(it[okf], ferr[okf], "s-", color=_AFTER, markersize=3)
        ax2.set_ylabel("max |frequency error| [%]")
        ax2.grid(True, which="both", alpha=0.3)
        ax2.set_xlabel("iteration")
    elif has_s:
        ax2 = fig.add_subplot(2, 1, 2, sharex=ax1)
        oks = np.isfinite(step) & (step > 0)
        ax2.semilogy(it[oks], 100 * step[oks], "s-", color="#555555", markersize=3)
        ax2.set_ylabel("largest parameter step [%]")
        ax2.grid(True, which="both", alpha=0.3)
        ax2.set_xlabel("iteration")
    else:
        ax1.set_xlabel("iteration")
    axes = [a for a in fig.axes]
    for k, (ev_it, ev_txt) in enumerate(events or []):
        for a in axes:
            a.axvline(ev_it, color="#b2182b", linestyle="--", linewidth=0.9, alpha=0.8)
        near_end = ev_it > np.nanmax(it) - 0.12 * max(np.nanmax(it) - np.nanmin(it), 1)
        ax1.annotate(str(ev_txt), (ev_it, 1.0), xycoords=("data", "axes fraction"),
                     xytext=(-2 if near_end else 2, -2 - 9 * (k % 3)), textcoords="offset points", fontsize=7,
                     color="#b2182b", ha="right" if near_end else "left", va="top",
                     bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.85})
    if events:
        ax1.set_title((ax1.get_title() + "\n" if ax1.get_title() else "")
                      + "dashed: corrected parameters changed (the fit restarts from the new set)", fontsize=9)
    ax1.xaxis.get_major_locator().set_params(integer=True)
    return _save(fig, path)


# --------------------------------------------------------------------------- Table 1
def plot_parameter_sets(sets: Sequence[Sequence[str]], path, highlight=None, iterations=None,
                        max_columns: int = 40) -> Path:
    """Which parameters were corrected at each iteration (paper Table 1), and how many.

    Parameters
    ----------
    sets : list of list of str
        Labels of the corrected parameters per iteration, e.g. ``[["A24", "E24"], ["A46"]]``
        (name + 1-based element number).
    path : str or Path
    highlight : iterable of int, optional
        0-based indices of truly perturbed elements: their columns are shaded and their
        labels drawn bold red (the paper's boldface).
    iterations : sequence of int, optional
        Iteration numbers of the rows (default 1, 2, ...).
    max_columns : int, optional
        With more distinct parameters than this, one column per element instead (a heat map of
        how many of the element's parameters were corrected), and the count per iteration.

    Returns
    -------
    pathlib.Path

    Examples
    --------
    >>> import tempfile, os
    >>> p = plot_parameter_sets([["A24", "E24", "A25"], ["A24"], []], os.path.join(tempfile.mkdtemp(), "t.png"),
    ...                         highlight=[23])
    >>> p.exists()
    True
    """
    sets = [list(map(str, s)) for s in sets]
    if not sets:
        raise ValueError("no iterations")
    its = list(range(1, len(sets) + 1)) if iterations is None else [int(i) for i in iterations]
    if len({lab for s in sets for lab in s}) > max_columns:
        return _parameter_sets_by_element(sets, path, highlight, its)
    labels = sorted({lab for s in sets for lab in s},
                    key=lambda s: (parse_label(s)[1] is None, parse_label(s)[1] or 0, parse_label(s)[0], s))
    hl = {int(e) + 1 for e in (highlight if highlight is not None else [])}
    col = {lab: j for j, lab in enumerate(labels)}
    n_it, n_p = len(sets), max(len(labels), 1)
    G = np.zeros((n_it, n_p))
    for i, s in enumerate(sets):
        for lab in s:
            G[i, col[lab]] = 1.0
    fig = _figure(min(max(6.0, 0.22 * n_p + 3.0), 22.0), min(max(3.0, 0.2 * n_it + 1.8), 24.0))
    gs = fig.add_gridspec(1, 2, width_ratios=[max(n_p, 4), 3])
    ax = fig.add_subplot(gs[0])
    axc = fig.add_subplot(gs[1], sharey=ax)
    for lab in labels:
        if parse_label(lab)[1] in hl:
            ax.axvspan(col[lab] - 0.5, col[lab] + 0.5, color="#fddbc7", zorder=0)
    ii, jj = np.nonzero(G)
    ax.scatter(jj, ii, marker="s", s=max(8.0, min(60.0, 2500.0 / max(n_p, n_it))),
               c=["#b2182b" if parse_label(labels[j])[1] in hl else "#333333" for j in jj], zorder=2)
    ax.set_xlim(-0.5, n_p - 0.5)
    ax.set_ylim(n_it - 0.5, -0.5)
    ax.set_xticks(range(len(labels)))
    ax.set_xticklabels(labels, rotation=90, fontsize=7 if n_p > 30 else 8)
    for tick, lab in zip(ax.get_xticklabels(), labels):
        if parse_label(lab)[1] in hl:
            tick.set_color("#b2182b")
            tick.set_fontweight("bold")
    step = max(1, n_it // 25)
    ax.set_yticks(range(0, n_it, step))
    ax.set_yticklabels([str(its[i]) for i in range(0, n_it, step)], fontsize=8)
    ax.set_ylabel("iteration")
    ax.set_xlabel("corrected parameter" + ("  (red: truly perturbed elements)" if hl else ""))
    ax.grid(True, alpha=0.2)
    counts = G.sum(axis=1)
    axc.barh(range(n_it), counts, color="#777777")
    for i, c in enumerate(counts):
        if n_it <= 40:
            axc.text(c, i, f" {int(c)}", va="center", fontsize=7)
    axc.set_xlabel("size")
    axc.tick_params(labelleft=False)
    axc.set_xlim(0, max(counts.max(), 1) * 1.3)
    ax.set_title("Corrected parameters per iteration (paper Table 1)", fontsize=10, loc="left")
    return _save(fig, path)


def _parameter_sets_by_element(sets, path, highlight, its) -> Path:
    """Table 1 for many parameters: iterations x elements, colour = corrected parameters of the element."""
    from matplotlib.colors import BoundaryNorm, ListedColormap

    parsed = [[(nm, None) if nm.strip() == "region" else (nm, e) for nm, e in map(parse_label, s)] for s in sets]
    kinds = sorted({nm for s in parsed for nm, e in s if e is not None})
    other = sorted({f"{nm}" for s in parsed for nm, e in s if e is None})
    ne = max([e for s in parsed for _, e in s if e is not None] + [1])
    n_it = len(sets)
    G = np.zeros((n_it, ne + (1 if other else 0)))
    for i, s in enumerate(parsed):
        for nm, e in s:
            G[i, (e - 1) if e is not None else ne] += 1
    kmax = int(max(G.max(), 1))
    hl = sorted({int(e) for e in (highlight if highlight is not None else [])})
    fig = _figure(min(max(7.0, 0.09 * ne + 3.5), 16.0), min(max(3.0, 0.22 * n_it + 2.0), 14.0))
    gs = fig.add_gridspec(1, 2, width_ratios=[6, 1])
    ax = fig.add_subplot(gs[0])
    axc = fig.add_subplot(gs[1], sharey=ax)
    cmap = ListedColormap(["white"] + [c for c in ("#92c5de", "#2166ac", "#053061", "#000000")][:kmax]
                          + ["#000000"] * max(0, kmax - 4))
    im = ax.imshow(G, aspect="auto", interpolation="nearest", cmap=cmap,
                   norm=BoundaryNorm(np.arange(-0.5, kmax + 1.0), cmap.N), extent=(0.5, G.shape[1] + 0.5,
                                                                                   n_it - 0.5, -0.5))
    for e in hl:
        ax.axvspan(e + 0.5, e + 1.5, ymin=0, ymax=1, fill=False, edgecolor="#b2182b", linewidth=1.2)
    ticks = _element_ticks(ne)
    ax.set_xticks(ticks + ([ne + 1] if other else []))
    ax.set_xticklabels([str(t) for t in ticks] + (["other"] if other else []), fontsize=8)
    step = max(1, n_it // 25)
    ax.set_yticks(range(0, n_it, step))
    ax.set_yticklabels([str(its[i]) for i in range(0, n_it, step)], fontsize=8)
    ax.set_ylabel("iteration")
    ax.set_xlabel(("element (paper member number)" if ne <= BAR_ELEMENTS else "element number")
                  + ("  (red frames: truly perturbed elements)" if hl else ""))
    cb = fig.colorbar(im, ax=ax, ticks=range(kmax + 1), shrink=0.9, pad=0.01)
    cb.set_label(f"parameters corrected\n(of {', '.join(kinds)})", fontsize=8)
    counts = G.sum(axis=1)
    axc.barh(range(n_it), counts, color="#777777")
    for i, c in enumerate(counts):
        if n_it <= 40:
            axc.text(c, i, f" {int(c)}", va="center", fontsize=7)
    axc.set_xlabel("parameters")
    axc.tick_params(labelleft=False)
    axc.set_xlim(0, max(counts.max(), 1) * 1.35)
    ax.set_title(f"Corrected parameters per iteration (paper Table 1): {int(counts.max())} of them at most, "
                 f"one column per element", fontsize=10, loc="left")
    return _save(fig, path)


#: Above this many elements a figure does not print one tick label per element or per five.
BAR_ELEMENTS = 200


def _element_ticks(ne: int) -> list:
    """1-based element numbers to label on an axis of ``ne`` elements: about 10 of them at most."""
    if ne <= 30:
        return list(range(1, ne + 1))
    if ne <= 120:
        return [1] + list(range(5, ne + 1, 5))
    from matplotlib.ticker import MaxNLocator
    ticks = [int(t) for t in MaxNLocator(nbins=10, integer=True).tick_values(1, ne) if 1 <= t <= ne]
    return sorted(set([1] + ticks))


# --------------------------------------------------------------------------- Fig. 15
def plot_orthogonality(VtMV, path, labels=None) -> Path:
    """Mass orthonormality of the expanded shapes: V^T M V and its distance from the identity (Fig. 15).

    Parameters
    ----------
    VtMV : array_like, shape (r, r)
    path : str or Path
    labels : sequence of str, optional

    Returns
    -------
    pathlib.Path

    Examples
    --------
    >>> import numpy as np, tempfile, os
    >>> plot_orthogonality(np.eye(4) + 1e-4, os.path.join(tempfile.mkdtemp(), "o.png")).suffix
    '.png'
    """
    M = np.atleast_2d(np.asarray(VtMV, dtype=float))
    if M.shape[0] != M.shape[1]:
        raise ValueError(f"V^T M V must be square, got {M.shape}")
    r = M.shape[0]
    names = _mode_labels(r, labels)
    D = np.abs(M - np.eye(r))
    off = D[~np.eye(r, dtype=bool)]
    side = min(max(3.2, 0.42 * r + 1.6), 8.0)
    fig = _figure(2 * side + 1.6, side + 0.7)
    ax1, ax2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    vmax = max(1.0, float(np.abs(M).max()))
    im1 = ax1.imshow(M, cmap="RdBu_r", vmin=-vmax, vmax=vmax, interpolation="nearest")
    ax1.set_title("V$^T$ M V (expanded shapes)", fontsize=10)
    from matplotlib.colors import LogNorm

    floor = 1e-12
    im2 = ax2.imshow(np.maximum(D, floor), cmap="magma_r", norm=LogNorm(vmin=max(floor, min(D.max(), 1e-6) / 10),
                                                                        vmax=max(D.max(), 1e-5)),
                     interpolation="nearest")
    ax2.set_title(f"|V$^T$ M V - I|: diag max {np.abs(np.diag(M) - 1).max():.1e}, "
                  f"off-diag max {off.max() if off.size else 0:.1e}", fontsize=9)
    for ax in (ax1, ax2):
        ax.set_xticks(range(r))
        ax.set_yticks(range(r))
        ax.set_xticklabels([str(i + 1) for i in range(r)], fontsize=8)
        ax.set_yticklabels(names, fontsize=8)
    if r <= 12:
        for (i, j), val in np.ndenumerate(M):
            ax1.text(j, i, f"{0.0 if abs(val) < 0.005 else val:.2f}", ha="center", va="center", fontsize=7,
                     color="white" if abs(val) > 0.6 * vmax else "black")
            ax2.text(j, i, f"{D[i, j]:.0e}", ha="center", va="center", fontsize=6,
                     color="white" if D[i, j] > np.sqrt(max(D.max(), 1e-300) * 1e-6) else "black")
    fig.colorbar(im1, ax=ax1, shrink=0.8)
    fig.colorbar(im2, ax=ax2, shrink=0.8)
    return _save(fig, path)


# --------------------------------------------------------------------------- Fig. 12
def plot_strain_energy(share, path, highlight=None, mode_labels=None) -> Path:
    """Share of each element in each mode's strain energy, one panel per mode (paper Fig. 12).

    Parameters
    ----------
    share : array_like, shape (ne, r)
        Fractions; each column sums to 1.
    path : str or Path
    highlight : iterable of int, optional
        0-based indices of elements to mark (bars in red, labelled "D" as the paper's damaged members).
    mode_labels : sequence of str, optional

    Returns
    -------
    pathlib.Path

    Examples
    --------
    >>> import numpy as np, tempfile, os
    >>> S = np.full((10, 2), 0.1)
    >>> plot_strain_energy(S, os.path.join(tempfile.mkdtemp(), "se.png"), highlight=[3]).exists()
    True
    """
    S = np.asarray(share, dtype=float)
    if S.ndim == 1:
        S = S[:, None]
    ne, r = S.shape
    names = _mode_labels(r, mode_labels)
    hl = sorted({int(e) for e in (highlight if highlight is not None else [])})
    fig = _figure(min(max(6.0, 0.12 * ne + 2.0), 18.0), 1.35 * r + 1.0)
    x = np.arange(1, ne + 1)
    colors = np.array(["#777777"] * ne, dtype=object)
    colors[hl] = "#b2182b"
    axes = []
    for k in range(r):
        ax = fig.add_subplot(r, 1, k + 1, sharex=axes[0] if axes else None)
        axes.append(ax)
        pct = 100 * S[:, k]
        ax.bar(x, pct, width=0.8, color=list(colors))
        top = max(pct.max(), 1e-9)
        ax.set_ylim(0, top * 1.35)
        for e in hl:
            ax.text(e + 1, pct[e] + 0.04 * top, "D", ha="center", va="bottom", fontsize=8, fontweight="bold",
                    color="#b2182b")
        share_hl = pct[hl].sum() if hl else None
        txt = names[k] + (f"  (D: {share_hl:.1f} %)" if share_hl is not None else "")
        ax.text(0.005, 0.93, txt, transform=ax.transAxes, va="top", fontsize=8)
        ax.set_ylabel("%", fontsize=8)
        ax.tick_params(labelsize=7)
        if k < r - 1:
            ax.tick_params(labelbottom=False)
    axes[-1].set_xlabel("element (paper member number)")
    axes[-1].set_xticks(_element_ticks(ne))
    axes[0].set_title("Strain energy share per element and mode" + (" (D: marked elements)" if hl else ""),
                      fontsize=10)
    return _save(fig, path)


# --------------------------------------------------------------------------- Fig. 14
def plot_expansion_errors(errors, path, labels=None) -> Path:
    """Relative expansion error of each expanded mode shape in % (paper Fig. 14).

    Parameters
    ----------
    errors : array_like, shape (r,)
        ||v - v_true|| / ||v_true|| per mode (fractions).
    path : str or Path
    labels : sequence of str, optional

    Returns
    -------
    pathlib.Path

    Examples
    --------
    >>> import tempfile, os
    >>> plot_expansion_errors([0.001, 0.004], os.path.join(tempfile.mkdtemp(), "x.png")).suffix
    '.png'
    """
    e = 100 * np.asarray(errors, dtype=float).ravel()
    names = _mode_labels(e.size, labels)
    fig = _figure(max(5.0, 0.75 * e.size + 2.0), 3.8)
    ax = fig.add_subplot(111)
    pos = e[np.isfinite(e) & (e > 0)]
    log = pos.size >= 2 and pos.max() / pos.min() > 100          # errors over decades: log scale
    ax.bar(range(e.size), e, color=_AFTER)
    if log:
        ax.set_yscale("log")
        ax.set_ylim(pos.min() / 3, pos.max() * 4)
    for i, v in enumerate(e):
        if np.isfinite(v):
            ax.text(i, v if v > 0 or not log else pos.min() / 3, _pct(v), ha="center", va="bottom", fontsize=7)
    ax.set_xticks(range(e.size))
    tilt = e.size * max(map(len, names), default=1) > 45
    ax.set_xticklabels(names, rotation=30 if tilt else 0, ha="right" if tilt else "center",
                       rotation_mode="anchor", fontsize=8)
    ax.set_ylabel("expansion error [%]" + (" (log scale)" if log else ""))
    ax.set_title(f"Relative expansion errors (max {np.nanmax(e) if e.size else 0:.3g} %)", fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, path)


# --------------------------------------------------------------------------- Fig. 3, 5, 7
def plot_parameter_changes(changes: dict, path, truth=None, title="Adjusted parameters") -> Path:
    """Relative change of each parameter per element as bars in % (paper Fig. 3, 5, 7, 8, 10).

    Parameters
    ----------
    changes : dict of str -> array_like (ne,)
        Relative changes (fractions) per parameter name; one panel each.
    path : str or Path
    truth : dict of str -> array_like (ne,) or array_like (ne,), optional
        True relative changes, drawn as black outlined bars (a plain array applies to all panels).
    title : str, optional

    Returns
    -------
    pathlib.Path

    Examples
    --------
    >>> import numpy as np, tempfile, os
    >>> dA = np.zeros(51); dA[23], dA[45] = -0.33, 1.0
    >>> plot_parameter_changes({"A": dA, "E": 0 * dA}, os.path.join(tempfile.mkdtemp(), "c.png"),
    ...                        truth={"A": dA}).exists()
    True
    """
    from matplotlib import colormaps

    names = list(changes)
    if not names:
        raise ValueError("no parameters to plot")
    vals = {k: 100 * np.asarray(changes[k], dtype=float).ravel() for k in names}

    def truth_for(k):
        if truth is None:
            return None
        if isinstance(truth, dict):
            return None if k not in truth else 100 * np.asarray(truth[k], dtype=float).ravel()
        return 100 * np.asarray(truth, dtype=float).ravel()

    ne_max = max(v.size for v in vals.values())
    fig = _figure(min(max(6.0, 0.12 * ne_max + 2.5), 18.0), 2.1 * len(names) + 0.8)
    cmap = colormaps["coolwarm"]
    # one colour scale for all panels: a parameter that hardly changed stays pale
    glim = max([np.nanmax(np.abs(v)) if v.size else 0.0 for v in vals.values()] +
               [np.nanmax(np.abs(truth_for(k))) for k in names if truth_for(k) is not None and truth_for(k).size]
               + [1e-9])
    fig_w_px = fig.get_figwidth() * _DPI * 0.85                      # axes width, roughly
    for k, nm in enumerate(names):
        ax = fig.add_subplot(len(names), 1, k + 1)
        _change_panel(ax, nm, vals[nm], truth_for(nm), cmap, glim, fig_w_px)
    fig.suptitle(title, fontsize=10)
    ax.set_xlabel("element (paper member number)")
    return _save(fig, path)


def _change_panel(ax, nm, v, t, cmap, glim, fig_w_px):
    """One parameter's bars (percent), its true changes outlined, a title and the largest values labelled."""
    from matplotlib.colors import Normalize

    v = np.where(np.isfinite(v), v, 0.0)
    if t is not None and t.size != v.size:
        t = None
    vmax = float(np.abs(v).max()) if v.size else 0.0
    lim = max(vmax, np.abs(t).max() if t is not None else 0.0)
    zero = lim <= 1e-9
    lim = 1.0 if zero else lim
    x = np.arange(1, v.size + 1)
    ax.bar(x, v, width=0.8, color=cmap(Normalize(-glim, glim)(v)), edgecolor="#555555", linewidth=0.3)
    if t is not None and np.any(t != 0):
        nz = np.flatnonzero(t != 0)
        ax.bar(x[nz], t[nz], width=0.95, fill=False, edgecolor="black", linewidth=1.2, linestyle="--",
               label="true change")
        # above the panel, right: never on the bars or their labels
        ax.legend(frameon=False, fontsize=8, loc="lower right", bbox_to_anchor=(1.0, 1.0), borderaxespad=0.1)
    uniform = v.size > 1 and vmax > 0 and np.ptp(v) <= 1e-4 * vmax
    if zero:
        ax.set_title(f"{nm}: no change (every element 0 %)", loc="left", fontsize=9)
    elif uniform:
        ax.set_title(f"{nm}: the same change in all {v.size} elements, {np.mean(v):+.4g} %", loc="left", fontsize=9)
    else:
        ax.set_title(f"{nm}: max |change| {vmax:.3g} %", loc="left", fontsize=9)
    if not zero and not uniform:
        _label_largest(ax, v, glim, lim, fig_w_px)
    ax.axhline(0, color="black", linewidth=0.6)
    ax.set_ylim(-2.0 * lim, 2.0 * lim)
    ax.set_ylabel(f"{nm} change [%]", fontsize=9)
    ax.set_xlim(0.3, v.size + 0.7)
    ax.set_xticks(_element_ticks(v.size))
    ax.tick_params(labelsize=8)
    ax.grid(axis="y", alpha=0.3)


def _label_largest(ax, v, glim, lim, fig_w_px):
    """Value labels of the largest changes, staggered in rows so that none overlaps another."""
    px_per_el = fig_w_px / max(v.size, 1)
    taken: dict = {}
    for e in np.argsort(-np.abs(v), kind="stable")[:6]:
        if abs(v[e]) < 0.25 * glim or v[e] == 0:
            continue
        txt = f"{e + 1}: {v[e]:+.3g} %"
        half = 0.5 * len(txt) * 0.62 * 8 * _DPI / 72 / px_per_el     # half width in elements (8 pt)
        up = v[e] >= 0
        xe = e + 1
        ha = "right" if xe + half > v.size + 0.7 else "left" if xe - half < 0.3 else "center"
        span = {"center": (xe - half, xe + half), "right": (xe - 2 * half, xe),
                "left": (xe, xe + 2 * half)}[ha]
        for row in range(3):
            spans = taken.setdefault((up, row), [])
            if all(span[1] + 0.4 < s0 or span[0] - 0.4 > s1 for s0, s1 in spans):
                spans.append(span)
                break
        else:
            continue
        # fixed rows beyond the longest bar (or true change): labels never overlap bars or each other
        y = (1.04 + 0.3 * row) * lim * (1 if up else -1)
        ax.annotate(txt, (xe, y), ha=ha, va="bottom" if up else "top", fontsize=8, fontweight="bold")
        if row:
            ax.plot([e + 1, e + 1], [v[e], y], color="#999999", linewidth=0.6, zorder=1)


# --------------------------------------------------------------------------- many elements: summaries
_REGION_COLORS = ("#d4007a", "#7b3294", "#e66101", "#1b7837", "#5e3c99", "#b35806")


def _region_index(ne: int, regions) -> np.ndarray:
    """Region number (0-based) of every element, -1 outside all regions (the first region wins)."""
    idx = np.full(ne, -1, dtype=int)
    for k in range(len(regions) - 1, -1, -1):
        els = np.asarray(regions[k], dtype=int).ravel()
        idx[els[(els >= 0) & (els < ne)]] = k
    return idx


def _count_words(n: int, word: str) -> str:
    return f"{n:,} {word}{'s' if n != 1 else ''}"


def _histogram_panel(ax, v, t, reg_idx, word):
    """Histogram of the changes [%] over the elements (log counts): inside the regions in colour."""
    fin = v[np.isfinite(v)]
    lo, hi = (float(fin.min()), float(fin.max())) if fin.size else (0.0, 0.0)
    if t is not None:
        lo, hi = min(lo, float(np.min(t))), max(hi, float(np.max(t)))
    pad = max(1e-9, 0.02 * (hi - lo))
    bins = np.linspace(lo - pad, hi + pad, 61)
    inside = reg_idx >= 0
    parts = [v[~inside & np.isfinite(v)], v[inside & np.isfinite(v)]]
    ax.hist(parts, bins=bins, stacked=True, color=["#9a9a9a", _REGION_COLORS[0]],
            label=["outside the located regions", "in the located regions"], log=True)
    if t is not None:
        ax.hist(t, bins=bins, histtype="step", color="black", linestyle="--", linewidth=1.0, log=True,
                label="true changes")
    ax.set_ylim(bottom=0.7)                     # a single element still shows
    ax.set_xlabel("relative change [%]")
    ax.set_ylabel(f"number of {word}s")
    ax.legend(frameon=False, fontsize=7, loc="best")
    ax.grid(axis="y", alpha=0.3)


def _regions_panel(ax, v, t, regions, reg_idx, sizes, measure, word):
    """One bar per located region (its mean change), the rest of the model, and the truly changed elements."""
    labels, vals, colors, notes = [], [], [], []
    total = float(np.sum(sizes)) if sizes is not None else None
    for k, els in enumerate(regions):
        els = np.asarray(els, dtype=int)
        labels.append(f"R{k + 1}")
        vals.append(float(np.mean(v[els])) if els.size else 0.0)
        colors.append(_REGION_COLORS[k % len(_REGION_COLORS)])
        share = f",\n{100 * float(np.sum(sizes[els])) / total:.2g} % of the {measure}" if total else ""
        notes.append(f"{_count_words(els.size, word)}{share}")
    rest = reg_idx < 0
    if rest.any():
        labels.append("rest")
        vals.append(float(np.mean(np.abs(v[rest]))))
        colors.append("#9a9a9a")
        notes.append(f"mean |change| of the\nother {_count_words(int(rest.sum()), word)}")
    if t is not None and np.any(t != 0):
        tel = np.flatnonzero(t != 0)
        labels.append("truth")
        vals.append(float(np.mean(v[tel])))
        colors.append("white")
        notes.append(f"recovered mean over the\n{_count_words(tel.size, word)} truly changed "
                     f"(true {np.mean(t[tel]):+.3g} %)")
    y = np.arange(len(labels))
    ax.barh(y, vals, 0.6, color=colors, edgecolor="black", linewidth=0.6)
    lim = max([abs(x) for x in vals] + [1e-9])
    for yi, x in zip(y, vals):
        ax.text(x, yi, f" {x:+.3g} % ", fontsize=8, va="center", ha="left" if x >= 0 else "right")
    ax.set_yticks(y)
    ax.set_yticklabels([f"{lab}: {note}" for lab, note in zip(labels, notes)], fontsize=7, wrap=True)
    ax.set_ylim(len(labels) - 0.5, -0.5)
    ax.set_xlim(-1.6 * lim, 1.6 * lim)
    ax.axvline(0, color="black", linewidth=0.6)
    ax.set_xlabel("mean relative change [%]")
    if not regions:
        ax.set_title("no located region", fontsize=8, loc="left")


def _top_panel(ax, v, reg_idx, word, n_top=10):
    """The largest single-element changes, each named with its region (or "outside")."""
    fin = np.where(np.isfinite(v), v, 0.0)
    order = [int(e) for e in np.argsort(-np.abs(fin), kind="stable")[:n_top] if fin[e] != 0]
    y = np.arange(len(order))
    cols = [_REGION_COLORS[reg_idx[e] % len(_REGION_COLORS)] if reg_idx[e] >= 0 else "#9a9a9a" for e in order]
    ax.barh(y, [fin[e] for e in order], color=cols, edgecolor="black", linewidth=0.4)
    ax.set_yticks(y)
    ax.set_yticklabels([f"{word} {e + 1} " + (f"(R{reg_idx[e] + 1})" if reg_idx[e] >= 0 else "(outside)")
                        for e in order], fontsize=7)
    ax.set_ylim(max(len(order), 1) - 0.5, -0.5)
    ax.axvline(0, color="black", linewidth=0.6)
    ax.set_xlabel("relative change [%]")
    if not order:
        ax.set_title("no element changed", fontsize=8, loc="left")


def plot_change_summary(changes: dict, path, regions=None, sizes=None, truth=None, word: str = "element",
                        measure: str = "area", title: str = "Adjusted parameters") -> Path:
    """Relative changes of models with many elements, summarized (instead of one bar per element).

    One row per parameter: the distribution of the change over the elements (histogram, log
    counts; elements in located regions in colour), one bar per located region (its mean change,
    size and share of the model), the rest of the model and, where known, the truly changed
    elements, and the ten largest single-element changes named with their region ("outside" marks
    a change no region explains, e.g. an isolated artefact at a clamp).

    Parameters
    ----------
    changes : dict of str -> array_like (ne,)
        Relative changes (fractions) per parameter name.
    path : str or Path
    regions : sequence of sequences of int, optional
        Located regions (0-based element indices), largest first.
    sizes : array_like (ne,), optional
        Element areas, volumes or lengths (for the regions' share of the model).
    truth : dict of str -> array_like (ne,), optional
        True relative changes (synthetic cases).
    word, measure : str, optional
        What an element and its size are called ("element", "cell", "member"; "area", "volume").
    title : str, optional

    Returns
    -------
    pathlib.Path

    Examples
    --------
    >>> import numpy as np, tempfile, os
    >>> dE = np.zeros(5000); dE[100:140] = -0.4; dE[4999] = 0.6
    >>> plot_change_summary({"E": dE}, os.path.join(tempfile.mkdtemp(), "c.png"),
    ...                     regions=[np.arange(100, 140)]).suffix
    '.png'
    """
    names = list(changes)
    if not names:
        raise ValueError("no parameters to plot")
    regions = [np.asarray(r, dtype=int).ravel() for r in (regions or [])]
    fig = _figure(13.0, 3.1 * len(names) + 0.7)
    gs = fig.add_gridspec(len(names), 3, width_ratios=[1.2, 1.1, 0.9])
    for k, nm in enumerate(names):
        v = 100 * np.asarray(changes[nm], dtype=float).ravel()
        t = truth.get(nm) if isinstance(truth, dict) else None
        t = 100 * np.asarray(t, dtype=float).ravel() if t is not None else None
        t = t if t is not None and t.size == v.size else None
        s = np.asarray(sizes, dtype=float).ravel() if sizes is not None else None
        s = s if s is not None and s.size == v.size else None
        reg = [r[(r >= 0) & (r < v.size)] for r in regions]
        ri = _region_index(v.size, reg)
        axes = [fig.add_subplot(gs[k, j]) for j in range(3)]
        _histogram_panel(axes[0], v, t, ri, word)
        _regions_panel(axes[1], v, t, reg, ri, s, measure, word)
        _top_panel(axes[2], v, ri, word)
        axes[0].set_title(f"{nm}: distribution over {_count_words(v.size, word)}", fontsize=9, loc="left")
        axes[1].set_title(f"{nm}: located regions" + ("" if reg else " (none)"), fontsize=9, loc="left")
        axes[2].set_title(f"{nm}: largest single {word}s", fontsize=9, loc="left")
    fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def plot_strain_energy_summary(share, path, groups: dict, sizes=None, mode_labels=None, measure: str = "area",
                               word: str = "element") -> Path:
    """Strain energy shares of models with many elements: how much of each mode's energy lies in a group.

    Left: per mode, the share of its strain energy in each group (located regions, the truly
    changed elements), with the group's share of the model's size as a dashed line (what a
    uniform energy density would give: a mode sees a group better the more its bar exceeds its
    line). Right: the energy share of the 1 % and 10 % most strained elements per mode (how
    concentrated the mode's energy is).

    Parameters
    ----------
    share : array_like, shape (ne, r)
        Fractions of each mode's strain energy per element; each column sums to 1.
    path : str or Path
    groups : dict of str -> sequence of int
        Named element sets (0-based), e.g. ``{"R1": [...], "truly changed": [...]}``.
    sizes : array_like (ne,), optional
        Element areas, volumes or lengths.
    mode_labels : sequence of str, optional
    measure, word : str, optional

    Returns
    -------
    pathlib.Path

    Examples
    --------
    >>> import numpy as np, tempfile, os
    >>> S = np.random.default_rng(0).random((3000, 2)); S /= S.sum(0)
    >>> plot_strain_energy_summary(S, os.path.join(tempfile.mkdtemp(), "s.png"), {"R1": range(50)}).exists()
    True
    """
    S = np.asarray(share, dtype=float)
    S = S[:, None] if S.ndim == 1 else S
    ne, r = S.shape
    names = _mode_labels(r, mode_labels)
    sz = np.asarray(sizes, dtype=float).ravel() if sizes is not None else np.ones(ne)
    sz = sz if sz.size == ne else np.ones(ne)
    fig = _figure(max(8.0, 1.1 * r + 5.0), 4.2)
    gs = fig.add_gridspec(1, 2, width_ratios=[2.2, 1])
    ax, ax2 = fig.add_subplot(gs[0]), fig.add_subplot(gs[1])
    x = np.arange(r)
    items = [(g, np.asarray(list(els), dtype=int)) for g, els in groups.items()]
    w = 0.8 / max(len(items), 1)
    for k, (g, els) in enumerate(items):
        col = _REGION_COLORS[k % len(_REGION_COLORS)] if g != "truly changed" else "#333333"
        vals = 100 * S[els].sum(axis=0) if els.size else np.zeros(r)
        xs = x - 0.4 + (k + 0.5) * w
        ax.bar(xs, vals, w, color=col, label=f"{g} ({_count_words(els.size, word)})")
        ref = 100 * float(sz[els].sum() / sz.sum()) if els.size else 0.0
        for xi in xs:
            ax.plot([xi - w / 2, xi + w / 2], [ref, ref], color="black", linestyle="--", linewidth=1.0)
    if not items:
        ax.text(0.5, 0.5, "no located region", transform=ax.transAxes, ha="center")
    ax.set_xticks(x)
    ax.set_xticklabels(names, fontsize=8, rotation=30 if r * max(map(len, names)) > 60 else 0, ha="right"
                       if r * max(map(len, names)) > 60 else "center")
    ax.set_ylabel("share of the mode's strain energy [%]")
    ax.set_title(f"Strain energy in each group (dashed: the group's share of the {measure})", fontsize=9, loc="left")
    if items:
        ax.legend(frameon=False, fontsize=7)
    ax.grid(axis="y", alpha=0.3)
    srt = -np.sort(-S, axis=0)
    for frac, col in ((0.01, "#b2182b"), (0.10, "#2166ac")):
        n = max(1, round(frac * ne))
        ax2.plot(x, 100 * srt[:n].sum(axis=0), "o-", color=col, label=f"top {100 * frac:.0f} % ({n:,} {word}s)")
    ax2.set_xticks(x)
    ax2.set_xticklabels([str(i + 1) for i in range(r)], fontsize=8)
    ax2.set_xlabel("mode (in the order of the left panel)")
    ax2.set_ylabel("share of the strain energy [%]")
    ax2.set_ylim(0, 100)
    ax2.set_title("Concentration of each mode's energy", fontsize=9, loc="left")
    ax2.legend(frameon=False, fontsize=7)
    ax2.grid(alpha=0.3)
    return _save(fig, path)
