"""Off-screen PyVista pictures of parameter changes and mode shapes.

Pure functions on arrays (points, cells, values): nothing here knows about the updater.
Every function renders off-screen through VTK and writes a PNG. On a machine without a
display VTK's EGL render window is used (Mesa ``llvmpipe`` is enough); the environment
variable ``VTK_DEFAULT_OPENGL_WINDOW`` is set to ``vtkEGLRenderWindow`` only if it is not
set already, and only when a function renders (importing this module has no side effects).

Conventions
-----------
* ``values`` are *relative* changes (fractions); pictures show them in percent on a
  diverging colour map centred on zero (blue: decrease, red: increase).
* Elements are numbered from 1 in pictures, like the paper's members:
  paper member ``k`` is element (row) ``k - 1``.
"""
from __future__ import annotations

import itertools
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["CELL_TYPES", "DRAWING_KINDS", "render_effect_map", "render_mode_shape", "render_parameter_map"]

#: Supported ``cell_type`` names and their number of vertices.
CELL_TYPES = {"line": 2, "triangle": 3, "quad": 4, "tetra": 4, "hexahedron": 8}

#: skfem ``MeshHex1`` vertex order -> VTK hexahedron order (as in ``skfem.io.meshio``).
_SKFEM_TO_VTK_HEX = [0, 3, 6, 2, 1, 5, 7, 4]

_CMAP = "coolwarm"           # diverging, light grey (not white) at zero: visible on white
_TRUTH_COLOR = "black"
_SENSOR_COLOR = "#1a9641"    # green: not part of the blue-grey-red colour map
_BACKGROUND = "white"


# --------------------------------------------------------------------------- helpers
def _pyvista():
    """Import pyvista configured for off-screen rendering (EGL unless told otherwise)."""
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv

    pv.OFF_SCREEN = True
    return pv


def _points3(points) -> np.ndarray:
    P = np.asarray(points, dtype=float)
    if P.ndim != 2 or P.shape[1] not in (1, 2, 3):
        raise ValueError(f"points must be (nnodes, 1, 2 or 3), got shape {P.shape}")
    if P.shape[1] < 3:
        P = np.hstack([P, np.zeros((P.shape[0], 3 - P.shape[1]))])
    return P


def _is_planar(P: np.ndarray) -> bool:
    span = np.ptp(P, axis=0)
    return bool(span[2] <= 1e-9 * max(float(span.max()), 1e-300))


def _check_cells(cells, cell_type, npoints, hex_order="auto", P=None) -> np.ndarray:
    if cell_type not in CELL_TYPES:
        raise ValueError(f"cell_type must be one of {sorted(CELL_TYPES)}, got {cell_type!r}")
    C = np.asarray(cells, dtype=np.int64)
    nv = CELL_TYPES[cell_type]
    if C.ndim != 2 or C.shape[1] != nv:
        raise ValueError(f"cells for {cell_type!r} must be (ne, {nv}), got shape {C.shape}")
    if C.size and (C.min() < 0 or C.max() >= npoints):
        raise ValueError(f"cells refer to points outside 0..{npoints - 1}")
    if cell_type == "hexahedron" and C.shape[0] and \
            (hex_order == "skfem" or (hex_order == "auto" and not _looks_like_vtk_hex(P[C[0]]))):
        C = C[:, _SKFEM_TO_VTK_HEX]
    return C


_HEX_REF = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]],
                    dtype=float)


def _looks_like_vtk_hex(X: np.ndarray) -> bool:
    """True if the 8 vertices X, read in VTK order, give a hexahedron with a regular trilinear map.

    The Jacobian determinant at 2x2x2 points inside the cell must have one sign.
    """
    g = 0.5 + np.array([-1.0, 1.0]) * 0.5 / np.sqrt(3.0)
    dets = []
    for xi in g:
        for eta in g:
            for zeta in g:
                q = np.array([xi, eta, zeta])
                f = np.where(_HEX_REF == 1, q, 1 - q)                # (8, 3) factors per vertex
                sgn = np.where(_HEX_REF == 1, 1.0, -1.0)
                dN = np.stack([sgn[:, 0] * f[:, 1] * f[:, 2], f[:, 0] * sgn[:, 1] * f[:, 2],
                               f[:, 0] * f[:, 1] * sgn[:, 2]], axis=1)  # (8, 3)
                dets.append(np.linalg.det(X.T @ dN))
    dets = np.array(dets)
    tol = 1e-9 * float(np.ptp(X, axis=0).max()) ** 3
    return bool(np.all(dets > tol) or np.all(dets < -tol))


def _grid(pv, P, C, cell_type):
    """A PyVista dataset with one cell per row of C."""
    if cell_type == "line":
        lines = np.hstack([np.full((C.shape[0], 1), 2), C]).ravel()
        return pv.PolyData(P, lines=lines)
    vtk_type = {"triangle": pv.CellType.TRIANGLE, "quad": pv.CellType.QUAD,
                "tetra": pv.CellType.TETRA, "hexahedron": pv.CellType.HEXAHEDRON}[cell_type]
    conn = np.hstack([np.full((C.shape[0], 1), C.shape[1]), C]).ravel()
    return pv.UnstructuredGrid(conn, np.full(C.shape[0], vtk_type, dtype=np.uint8), P)


def _element_size(P, C, cell_type) -> float:
    """Median element size (member length or cell diameter)."""
    if C.shape[0] == 0:
        return 1.0
    X = P[C]                                             # (ne, nv, 3)
    if cell_type == "line":
        h = np.linalg.norm(X[:, 1] - X[:, 0], axis=1)
    else:
        h = np.linalg.norm(X.max(axis=1) - X.min(axis=1), axis=1)
    h = h[h > 0]
    return float(np.median(h)) if h.size else 1.0


def _label_positions(P, C, cell_type) -> np.ndarray:
    """Where to print element numbers: member midpoints (spread where they coincide), centroids."""
    X = P[C]
    if cell_type != "line":
        return X.mean(axis=1)
    mid = X.mean(axis=1)
    scale = max(float(np.ptp(P, axis=0).max()), 1e-300)
    keys = np.round(mid / (1e-6 * scale)).astype(np.int64)
    out = mid.copy()
    groups: dict = {}
    for e, k in enumerate(map(tuple, keys)):
        groups.setdefault(k, []).append(e)
    for members in groups.values():
        if len(members) < 2:
            continue
        # crossing diagonals share a midpoint: move the labels along each member
        for j, e in enumerate(members):
            t = (0.3, 0.7)[j % 2] if j < 2 else 0.5 + (0.35 if j % 2 else -0.35) * (1 - 1.0 / (j + 1))
            out[e] = X[e, 0] + t * (X[e, 1] - X[e, 0])
    return out


def _fmt_pct(v: float) -> str:
    p = 100.0 * float(v)
    if abs(p) >= 99.95:
        return f"{p:+.0f} %"
    if abs(p) >= 9.995:
        return f"{p:+.1f} %"
    return f"{p:+.2f} %"


def _dashes(a: np.ndarray, b: np.ndarray, n: int = 6) -> list:
    """Segments of a dashed line from a to b: n dashes separated by n - 1 gaps."""
    t = np.linspace(0.0, 1.0, 2 * n)
    return [(a + t[2 * i] * (b - a), a + t[2 * i + 1] * (b - a)) for i in range(n)]


def _sensor_glyphs(pv, sensors, P, length):
    """Arrow glyphs for (xyz, direction) pairs; arrows point away from the structure centre."""
    if not sensors:
        return None
    centre = 0.5 * (P.min(axis=0) + P.max(axis=0))
    origins, dirs = [], []
    for xyz, d in sensors:
        x = _points3(np.atleast_2d(np.asarray(xyz, dtype=float)))[0]
        u = _points3(np.atleast_2d(np.asarray(d, dtype=float)))[0]
        nrm = np.linalg.norm(u)
        if nrm == 0:
            raise ValueError(f"sensor at {x.tolist()} has a zero direction vector")
        u = u / nrm
        if np.dot(u, x - centre) < 0:                     # a measured DOF has no sign: point outward
            u = -u
        origins.append(x)
        dirs.append(u)
    pts = pv.PolyData(np.array(origins))
    pts["dir"] = np.array(dirs)
    arrow = pv.Arrow(tip_length=0.35, tip_radius=0.16, shaft_radius=0.06)
    return pts.glyph(orient="dir", scale=False, factor=length, geom=arrow)


def _view(P, window_size, planar, top=0.09, bottom=0.30, side=0.04, extra=0.0) -> dict:
    """A parallel-projection camera: from +z for planar structures, isometric otherwise.

    The structure (points ``P`` grown by ``extra``) fills the band between ``top`` and
    ``bottom`` (fractions of the image height). Returns the camera and the view basis:
    "right", "up", "back" (towards the camera) unit vectors, "scale" (pixels per unit
    length), "focal", "parallel_scale", "depth", and "xy" (the points in view coordinates).
    """
    w, h = window_size
    if planar:
        right, up, back = np.eye(3)
    else:
        # axonometric: isometric for a cube; a long structure is seen from the side, a flat
        # one nearly face-on, always tilted enough to show depth; z up, x to the right
        ex, ey, ez = np.ptp(P, axis=0) + 1e-12
        az = np.radians(20.0 + 50.0 * ey / (ex + ey))              # 45 deg when ex == ey
        el = np.radians(np.clip(35.0 + 25.0 * (1.0 - 2.0 * ez / (ex + ey)), 15.0, 60.0))
        back = np.array([np.sin(az) * np.cos(el), -np.cos(az) * np.cos(el), np.sin(el)])
        up = np.array([0.0, 0.0, 1.0]) - back[2] * back
        up /= np.linalg.norm(up)
        right = np.cross(up, back)
    c0 = 0.5 * (P.min(axis=0) + P.max(axis=0))
    xy = np.c_[(P - c0) @ right, (P - c0) @ up]
    lo, hi = xy.min(axis=0) - extra, xy.max(axis=0) + extra
    W, H = max(hi[0] - lo[0], 1e-12), max(hi[1] - lo[1], 1e-12)
    s = min(w * (1 - 2 * side) / W, h * (1 - top - bottom) / H)      # pixels per unit length
    cx, cy = 0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])
    y_px = h * (bottom + 0.5 * (1 - top - bottom))                  # wanted height of the centre
    fx, fy = cx, cy - (y_px - 0.5 * h) / s
    focal = c0 + fx * right + fy * up
    depth = 10.0 * max(W, H, float(np.ptp(P, axis=0).max()))
    return {"scale": s, "focal": focal, "parallel_scale": 0.5 * h / s, "depth": depth, "right": right,
            "up": up, "back": back, "origin": c0, "xy": xy, "view_xy0": (fx - 0.5 * w / s, fy - 0.5 * h / s)}


def _to_px(view, X) -> np.ndarray:
    """Pixel coordinates (from the bottom left) of world points X."""
    X = np.atleast_2d(X) - view["origin"]
    x0, y0 = view["view_xy0"]
    return np.c_[(X @ view["right"] - x0), (X @ view["up"] - y0)] * view["scale"]


def _from_px(view, px, depth=0.0) -> np.ndarray:
    """World points on the plane through the structure centre at the given pixel coordinates."""
    px = np.atleast_2d(px) / view["scale"]
    x0, y0 = view["view_xy0"]
    return (view["origin"] + np.outer(px[:, 0] + x0, view["right"]) + np.outer(px[:, 1] + y0, view["up"])
            + depth * view["back"])


def _apply_view(pl, view):
    cam = pl.camera
    pl.enable_parallel_projection()
    f = np.asarray(view["focal"], dtype=float)
    d = view["depth"]
    cam.focal_point = tuple(f)
    cam.position = tuple(f + d * view["back"])
    cam.up = tuple(view["up"])
    cam.parallel_scale = view["parallel_scale"]
    cam.clipping_range = (1e-3 * d, 3.0 * d)


def _truth_summary(t, idx, maxlen=90, numbers=None) -> str:
    """"-40.0 % at 22, 23, 26 (+5 more); +20 % at 41" for the elements idx with true changes t."""
    groups: dict = {}
    for e in idx:
        groups.setdefault(_fmt_pct(t[e]), []).append(int(e) + 1 if numbers is None else int(numbers[e]))
    parts = []
    for val, els in groups.items():
        shown, n = [], len(val) + 24
        for k in els:
            if n + len(str(k)) + 2 > maxlen // max(1, min(len(groups), 3)) and shown:
                break
            shown.append(str(k))
            n += len(str(k)) + 2
        more = f" (+{len(els) - len(shown)} more)" if len(els) > len(shown) else ""
        parts.append(f"{val} at {'element' if len(els) == 1 else 'elements'} {', '.join(shown)}{more}")
    return "; ".join(parts)


def _layout_callouts(xs, halfs, width, max_rows, gap=10.0, margin=None):
    """Horizontal label placement in rows: returns per label (x_centre_px, row) or None if dropped.

    Labels are given most important first; ``xs`` are the preferred centres (pixels), ``halfs``
    half widths. Rows fill left to right in x order; labels that do not fit are dropped, least
    important first.
    """
    margin = 0.01 * width if margin is None else margin
    active = list(range(len(xs)))
    max_shift = 0.1 * width                  # a callout far from its element needs a long, crossing leader
    while active:
        best = None
        for nrows in range(1, max_rows + 1):
            order = sorted(active, key=lambda i: xs[i])
            rows = [order[r::nrows] for r in range(nrows)]
            placed = {}
            ok = True
            for r, row in enumerate(rows):
                cx = [min(max(xs[i], margin + halfs[i]), width - margin - halfs[i]) for i in row]
                for k in range(1, len(row)):                       # push right
                    cx[k] = max(cx[k], cx[k - 1] + halfs[row[k - 1]] + gap + halfs[row[k]])
                for k in range(len(row) - 1, -1, -1):              # then back inside from the right
                    lim = width - margin - halfs[row[k]] if k == len(row) - 1 else \
                        cx[k + 1] - halfs[row[k + 1]] - gap - halfs[row[k]]
                    cx[k] = min(cx[k], lim)
                if row and cx[0] - halfs[row[0]] < margin - 0.5:
                    ok = False
                    break
                placed.update({i: (c, r) for i, c in zip(row, cx)})
            if ok:
                shift = max(abs(placed[i][0] - xs[i]) for i in placed)
                if shift <= max_shift:
                    return [placed.get(i) for i in range(len(xs))]
                if best is None or shift < best[0]:
                    best = (shift, [placed.get(i) for i in range(len(xs))])
        if best is not None:
            return best[1]
        active = active[:-1]
    return [None] * len(xs)


def _tick_format(clim, n_labels=5) -> str:
    """printf format of the colour-bar ticks: the fewest decimals that keep the ticks distinct and
    within 1 % of a tick step of their value (no "-1 %, -1 %, 0 %" for +-1.01, no "-0 %")."""
    ticks = np.linspace(float(clim[0]), float(clim[1]), n_labels)
    step = abs(ticks[1] - ticks[0]) if n_labels > 1 else max(abs(ticks[0]), 1.0)
    for d in range(7):
        q = np.round(ticks, d)
        txt = [f"{x:.{d}f}" for x in q]
        if len(set(txt)) == len(txt) and np.all(np.abs(q - ticks) <= 0.01 * step) and \
                not any(s.startswith("-") and float(s) == 0 for s in txt):
            return f"%.{d}f %%"
    return "%.3g %%"


def _scalar_bar_args(label, window_size, n_labels=5, clim=None):
    _w, h = window_size
    return {"title": label, "vertical": False, "position_x": 0.25, "position_y": 0.04, "width": 0.5,
            "height": 0.09, "n_labels": n_labels,
            "fmt": _tick_format(clim, n_labels) if clim is not None else "%.0f %%",
            "title_font_size": max(14, h // 36), "label_font_size": max(12, h // 44), "color": "black",
            "bold": False, "shadow": False, "font_family": "arial"}


def _line_radius(size: float, diag: float) -> float:
    """Tube radius of line members (from the member length and the structure size)."""
    return min(0.035 * size, 0.01 * diag)


def _centred(view, X, strings, fs, lift):
    """Label anchors (VTK puts a label's bottom left there) that centre each text on X, moved by ``lift``."""
    px = _to_px(view, X)
    for i, st in enumerate(strings):
        ls = st.split("\n")
        px[i, 0] -= 0.5 * max(map(len, ls)) * 0.6 * fs
        px[i, 1] -= 0.5 * len(ls) * 1.2 * fs
    return _from_px(view, px) + lift


def _add_sensors(pl, pv, sensors, P, arrow_len, rdot, offset, sphere):
    """Green sensor arrows with a dot at each measured point (moved by ``offset``, towards the camera)."""
    glyphs = _sensor_glyphs(pv, sensors, P, arrow_len)
    dots = pv.PolyData(_points3(np.array([np.ravel(x) for x, _ in sensors], dtype=float)))
    glyphs.points = glyphs.points + offset
    dots.points = dots.points + offset
    pl.add_mesh(glyphs, color=_SENSOR_COLOR, smooth_shading=True)
    pl.add_mesh(dots.glyph(scale=False, factor=2 * rdot, orient=False, geom=sphere),
                color=_SENSOR_COLOR, smooth_shading=True)


def _add_element_labels(pl, view, pos, idx, font, lift, numbers=None):
    """Element numbers (1-based, or ``numbers[e]``) in small white boxes at ``pos[idx]``."""
    idx = np.asarray(idx, dtype=int)
    if not idx.size:
        return
    strs = [str(e + 1 if numbers is None else int(numbers[e])) for e in idx]
    pl.add_point_labels(_centred(view, pos[idx], strs, font, lift), strs, font_size=font,
                        text_color="#222222", shape="rounded_rect", shape_color="white",
                        shape_opacity=0.8, show_points=False, always_visible=True, margin=1, bold=False)


def _add_callouts(pl, pv, view, targets, texts, *, width, rows, y0, cfont, lift, target_lift, dot_r, sphere):
    """Yellow value boxes in a band above the structure (starting ``y0`` pixels up), leader lines
    down to ``targets``; the first ones are the most important (kept when space runs out)."""
    nlines = max(len(t.split("\n")) for t in texts)
    row_px = nlines * 1.25 * cfont + 14
    halfs = [0.5 * max(map(len, st.split("\n"))) * 0.6 * cfont + 6 for st in texts]
    tgt_px = _to_px(view, targets)
    place = _layout_callouts(list(tgt_px[:, 0]), halfs, width, max(1, int(rows // row_px)))
    keep = [i for i, q in enumerate(place) if q is not None]
    lab = _from_px(view, np.array([[place[i][0], y0 + place[i][1] * row_px] for i in keep])) + lift
    tgt = np.asarray(targets, dtype=float)[keep] + target_lift
    n = len(keep)
    leaders = pv.PolyData(np.vstack([lab, tgt]),
                          lines=np.hstack([np.full((n, 1), 2), np.c_[np.arange(n), n + np.arange(n)]]).ravel())
    pl.add_mesh(leaders, color="#333333", line_width=2)
    pl.add_mesh(pv.PolyData(tgt).glyph(scale=False, factor=2 * dot_r, geom=sphere, orient=False), color="#333333")
    strs = [texts[i] for i in keep]
    px = _to_px(view, lab)
    px[:, 0] -= [max(map(len, st.split("\n"))) * 0.3 * cfont for st in strs]   # centre horizontally
    pl.add_point_labels(_from_px(view, px) + 2 * lift, strs, font_size=cfont, text_color="black", bold=True,
                        shape="rounded_rect", shape_color="#fff7bc", shape_opacity=0.95, show_points=False,
                        always_visible=True, margin=4)


def _clear_of_arrows(pos, P, C, sensors, arrow_len, view) -> np.ndarray:
    """Move member labels that a sensor arrow would cover along their member (to 25 % or 75 %)."""
    centre = 0.5 * (P.min(axis=0) + P.max(axis=0))
    segs = []
    for xyz, d in sensors:
        x = _points3(np.atleast_2d(np.asarray(xyz, dtype=float)))[0]
        u = _points3(np.atleast_2d(np.asarray(d, dtype=float)))[0]
        n = np.linalg.norm(u)
        if n == 0:
            continue
        u = u / n
        if np.dot(u, x - centre) < 0:
            u = -u
        segs.append(_to_px(view, np.array([x, x + arrow_len * u])))
    if not segs:
        return pos
    segs = np.array(segs)                                       # (ns, 2, 2) pixels

    def clearance(q):
        a, b = segs[:, 0], segs[:, 1]
        ab = b - a
        tt = np.clip(np.einsum("ij,ij->i", q - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0, 1)
        return float(np.min(np.linalg.norm(a + tt[:, None] * ab - q, axis=1)))

    out = pos.copy()
    need = 18.0                                                 # pixels: a small number's half size + margin
    for e in range(C.shape[0]):
        q = _to_px(view, pos[e])[0]
        if clearance(q) >= need:
            continue
        a, b = P[C[e, 0]], P[C[e, 1]]
        best = max((a + s * (b - a) for s in (0.25, 0.75, 0.35, 0.65)),
                   key=lambda X: clearance(_to_px(view, X)[0]))
        out[e] = best
    return out


_REGION_COLOR = "#d4007a"


def _add_regions(pl, pv, grid, P, C, regions, is_line, planar, radius, diag, back, h):
    """Black outlines of element patches (boundary edges in 2D, outer edges of the boundary faces in 3D)."""
    for r_ in regions:
        if is_line:
            segs = [(P[C[e, 0]], P[C[e, 1]]) for e in r_]
            pts = np.array([q for sg in segs for q in sg])
            lines = np.hstack([np.full((len(segs), 1), 2), np.arange(2 * len(segs)).reshape(-1, 2)]).ravel()
            off = -3.0 * radius * back if planar else 0.0 * back
            halo = pv.PolyData(pts + off, lines=lines).tube(radius=3.2 * radius, n_sides=12, capping=True)
            pl.add_mesh(halo, color="black", opacity=0.35 if not planar else 1.0)
            continue
        patch = grid.extract_cells(r_).extract_surface(algorithm="dataset_surface")
        if planar:
            edges = patch.extract_feature_edges(boundary_edges=True, feature_edges=False, manifold_edges=False,
                                                non_manifold_edges=False)
            edges.points = edges.points + 2e-3 * diag * back
        else:
            edges = patch.extract_feature_edges(feature_angle=30, boundary_edges=True, manifold_edges=False,
                                                non_manifold_edges=False)
        if edges.n_points:
            # magenta: the truth outline is black, and the two must be told apart where they overlap
            pl.add_mesh(edges, color=_REGION_COLOR, line_width=max(3, h // 160), render_lines_as_tubes=True)



def _finish(pl, view, path, *, title, lines_txt, title_y, text_y, cfont, font) -> Path:
    """Title (top left), legend lines (bottom left), camera, screenshot; returns the PNG path."""
    w, _h = pl.window_size
    if title:
        pl.add_text(title, position=(int(0.015 * w), int(title_y)), font_size=cfont, color="black")
    if lines_txt:
        pl.add_text("\n".join(lines_txt), position=(int(0.015 * w), int(text_y)), font_size=int(0.8 * font),
                    color="#222222")
    _apply_view(pl, view)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    pl.screenshot(str(out))
    pl.close()
    return out


# --------------------------------------------------------------------------- public
def render_parameter_map(points, cells, cell_type: str, values, path, *, title: str = "",
                         label: str = "relative change [%]", truth=None, sensors=None,
                         element_labels="auto", window_size=(1400, 800), clim=None,
                         truth_label: str = "true change", hex_order: str = "auto", regions=None,
                         element_numbers=None) -> Path:
    """Draw a structure with each element coloured by a relative parameter change.

    Parameters
    ----------
    points : array_like, shape (nnodes, 2) or (nnodes, 3)
        Node coordinates.
    cells : array_like of int, shape (ne, nvert)
        Element connectivity; row ``e`` is element ``e`` (paper member ``e + 1``).
    cell_type : {"line", "triangle", "quad", "tetra", "hexahedron"}
        ``"line"``: members drawn as tubes (radius from the member lengths); otherwise
        continuum cells coloured.
    values : array_like, shape (ne,)
        Relative changes (fractions; shown in percent).
    path : str or Path
        PNG file to write (folders are created).
    title : str, optional
        Text at the top left.
    label : str, optional
        Title of the colour scale.
    truth : array_like, shape (ne,), optional
        True relative changes. Elements with a nonzero true change get a dashed black
        outline, and their true values are printed next to the recovered ones.
    sensors : sequence of (xyz, direction), optional
        Measured DOF drawn as green arrows at ``xyz`` along ``direction`` (the sign is
        irrelevant: arrows point away from the centre of the structure).
    element_labels : "auto" or bool, optional
        Print element numbers (1-based); "auto": when there are at most 60 elements.
    window_size : (int, int), optional
        Image size in pixels (width, height).
    clim : (float, float), optional
        Colour range in percent; default symmetric about zero, ``+-max|values|`` (the truth
        does not widen it: it is drawn in black).
    truth_label : str, optional
        How the true values are introduced in the picture's text.
    hex_order : {"auto", "vtk", "skfem"}, optional
        Vertex order of hexahedra; "auto" recognises scikit-fem's ``MeshHex1`` order.
    regions : sequence of sequences of int, optional
        Patches of elements (0-based rows of ``cells``), e.g. connected regions of changed cells:
        each is outlined in black (2D cells: the patch's boundary edges; solids: its boundary
        faces' outer edges; members: a black halo) and numbered "R1", "R2", ... .
    element_numbers : array_like of int, shape (ne,), optional
        The number printed for each row of ``cells`` (default ``row + 1``): for a picture of
        part of a larger mesh, the elements' numbers in the whole mesh.

    Title and legend lines too long for the picture are wrapped. A change that is the same in
    every element gets one callout ("all 20 elements: +1.01 %"). The colour-bar ticks carry as
    many decimals as they need to differ.

    Returns
    -------
    pathlib.Path
        ``path``.

    Examples
    --------
    >>> import numpy as np, tempfile, os
    >>> pts = [[0, 0], [1, 0], [0, 1]]
    >>> out = render_parameter_map(pts, [[0, 1], [1, 2], [2, 0]], "line", [0.0, -0.2, 0.1],
    ...     os.path.join(tempfile.mkdtemp(), "map.png"), truth=[0, -0.2, 0], window_size=(400, 300))
    >>> out.name
    'map.png'
    """
    pv = _pyvista()
    P = _points3(points)
    C = _check_cells(cells, cell_type, P.shape[0], hex_order, P)
    fr = _frame(P, C, cell_type, window_size, element_numbers)
    ne = fr.ne
    v, t = _checked_values(values, truth, ne)
    pct = 100.0 * np.where(np.isfinite(v), v, 0.0)
    amax = float(np.max(np.abs(pct))) if ne else 0.0
    clim = _colour_range(clim, amax, t, ne)
    show_labels = (ne <= 60) if element_labels == "auto" else bool(element_labels)
    truth_idx = np.flatnonzero(np.abs(t) > 1e-12) if t is not None else np.array([], dtype=int)
    reg = _checked_regions(regions, ne)
    uniform = ne > 1 and amax > 1e-9 and float(np.ptp(pct)) <= 1e-4 * amax
    callout, region_callouts = _callout_elements(fr, pct, amax, truth_idx, reg, uniform)
    texts = _callout_texts(v, t, truth_idx, reg, callout, region_callouts, uniform, truth_label, fr.numbers)
    lines_txt = _legend_lines(fr, v, t, pct, amax, truth_idx, reg, sensors, uniform, truth_label,
                              labelled=bool(show_labels or callout.size or truth_idx.size))
    lines_txt, title_lines = _wrapped(fr, lines_txt, title)
    lay = _layout(fr, sensors, callout.size > 0, len(lines_txt), len(title_lines))

    pl = pv.Plotter(off_screen=True, window_size=(fr.w, fr.h))
    pl.set_background(_BACKGROUND)
    grid = _grid(pv, P, C, cell_type)
    grid.cell_data["change [%]"] = pct
    sbar = _scalar_bar_args(label, (fr.w, fr.h), clim=clim)
    sphere = pv.Sphere(theta_resolution=16, phi_resolution=16)
    _draw_changes(pl, pv, fr, grid, pct, amax, clim, sbar, sphere)
    _draw_truth(pl, pv, fr, grid, truth_idx, lay["back"])
    if reg:
        _add_regions(pl, pv, grid, P, C, reg, fr.is_line, fr.planar, fr.radius, fr.diag, lay["back"], fr.h)
    if sensors:
        _add_sensors(pl, pv, sensors, P, lay["arrow_len"], 1.8 * fr.radius if fr.is_line else 0.008 * fr.diag,
                     3 * fr.radius * lay["back"] if fr.planar else 0.0 * lay["back"], sphere)
    pos = _label_positions(P, C, cell_type)
    if sensors and fr.is_line:
        pos = _clear_of_arrows(pos, P, C, sensors, lay["arrow_len"], lay["view"])
    _draw_labels(pl, fr, lay, reg, region_callouts, show_labels, uniform, callout, pos)
    if callout.size:
        # callouts in the band above the structure, leader lines down to the elements
        view, lift = lay["view"], lay["lift"]
        _add_callouts(pl, pv, view, pos[callout], texts, width=fr.w, rows=lay["band"] * fr.h - 18,
                      y0=float(_to_px(view, P)[:, 1].max()) + lay["extra"] * view["scale"] + 18, cfont=fr.cfont,
                      lift=lift, target_lift=lift if fr.planar else 0.0,
                      dot_r=1.2 * fr.radius if fr.is_line else 0.004 * fr.diag, sphere=sphere)
    return _finish(pl, lay["view"], path, title="\n".join(title_lines), lines_txt=lines_txt,
                   title_y=fr.h - 0.03 * fr.h - 1.5 * fr.cfont * max(1, len(title_lines)), text_y=0.155 * fr.h,
                   cfont=fr.cfont, font=fr.font)


# ------------------------------------------------------------------ render_parameter_map's steps
@dataclass(frozen=True)
class _Frame:
    """Geometry and picture sizes shared by the steps of :func:`render_parameter_map`."""

    P: np.ndarray
    C: np.ndarray
    ne: int
    is_line: bool
    planar: bool
    size: float                  # typical element size
    diag: float                  # diagonal of the bounding box
    w: int
    h: int
    font: int
    cfont: int                   # callout and title font
    radius: float                # member tube radius
    numbers: np.ndarray          # the number printed for each element (1-based)


def _frame(P, C, cell_type, window_size, element_numbers=None) -> _Frame:
    size = _element_size(P, C, cell_type)
    diag = float(np.linalg.norm(np.ptp(P, axis=0))) or 1.0
    w, h = (int(window_size[0]), int(window_size[1]))
    font = max(10, h // 50)
    numbers = np.arange(1, C.shape[0] + 1) if element_numbers is None else \
        np.asarray(element_numbers, dtype=np.int64).ravel()
    if numbers.shape != (C.shape[0],):
        raise ValueError(f"element_numbers must have one entry per element ({C.shape[0]}), got {numbers.shape}")
    return _Frame(P=P, C=C, ne=C.shape[0], is_line=cell_type == "line", planar=_is_planar(P), size=size,
                  diag=diag, w=w, h=h, font=font, cfont=int(font * 1.2), radius=_line_radius(size, diag),
                  numbers=numbers)


def _checked_values(values, truth, ne):
    """(values, truth or None) as float arrays of one entry per element; ValueError otherwise."""
    v = np.asarray(values, dtype=float).ravel()
    if v.shape != (ne,):
        raise ValueError(f"values must have one entry per element ({ne}), got shape {v.shape}")
    t = None
    if truth is not None:
        t = np.asarray(truth, dtype=float).ravel()
        if t.shape != (ne,):
            raise ValueError(f"truth must have one entry per element ({ne}), got shape {t.shape}")
    return v, t


def _colour_range(clim, amax, t, ne):
    """The colour range in percent: given, else symmetric about zero from the recovered values."""
    if clim is None:        # the recovered values set the scale (the truth is drawn in black, not coloured)
        vmax = amax if amax > 1e-12 else (float(np.max(np.abs(100 * t))) if t is not None and ne else 0.0)
        vmax = vmax if vmax > 1e-12 else 1.0
        clim = (-vmax, vmax)
    return (float(clim[0]), float(clim[1]))


def _checked_regions(regions, ne) -> list:
    """The non-empty regions as sorted unique element arrays; ValueError for an element outside the mesh."""
    reg = []
    for k, r_ in enumerate(regions or []):
        r_ = np.unique(np.asarray(r_, dtype=np.int64).ravel())
        if r_.size and (r_.min() < 0 or r_.max() >= ne):
            raise ValueError(f"region {k + 1} refers to elements outside 0..{ne - 1}")
        if r_.size:
            reg.append(r_)
    return reg


def _largest_elements(fr: _Frame, pct, amax) -> np.ndarray:
    """Elements worth a value callout: the largest changes (members), or up to three separate peaks (cells)."""
    if amax <= 1e-9:
        return np.array([], dtype=int)
    if fr.is_line:
        order = np.argsort(-np.abs(pct), kind="stable")
        return np.array([e for e in order[:8] if abs(pct[e]) >= 0.25 * amax], dtype=int)
    # cells: the largest change and up to two more peaks well away from it
    cent = fr.P[fr.C].mean(axis=1)
    picked: list = []
    for e in np.argsort(-np.abs(pct), kind="stable")[:5000]:
        if abs(pct[e]) < 0.25 * amax or len(picked) == 3:
            break
        if all(np.linalg.norm(cent[e] - cent[q]) > 0.12 * fr.diag for q in picked):
            picked.append(int(e))
    return np.array(picked, dtype=int)


def _callout_elements(fr: _Frame, pct, amax, truth_idx, reg, uniform):
    """(elements with a callout, most important first; whether the callouts are per region)."""
    P, C = fr.P, fr.C
    big = _largest_elements(fr, pct, amax)
    if uniform:
        # one value everywhere: one callout, at the middle element, instead of one per element
        callout = [int(np.argsort(np.linalg.norm(P[C].mean(axis=1) - P[C].mean(axis=(0, 1)), axis=1))[0])]
    elif fr.is_line:
        tsorted = truth_idx[np.argsort(-np.abs(pct[truth_idx]), kind="stable")]
        callout = list(dict.fromkeys([int(e) for e in tsorted] + [int(e) for e in big]))[:12]
    else:
        callout = [int(e) for e in big]
    region_callouts = bool(reg) and not fr.is_line and not uniform
    if region_callouts:
        # continua with regions: one callout per region (its mean change), at the cell nearest its centroid
        cen = P[C].mean(axis=1)
        callout = [int(r_[np.argmin(np.linalg.norm(cen[r_] - cen[r_].mean(axis=0), axis=1))]) for r_ in reg[:6]]
    return np.array(callout, dtype=int), region_callouts


def _callout_texts(v, t, truth_idx, reg, callout, region_callouts, uniform, truth_label, numbers) -> list:
    """The callouts' words: a region's mean change, or an element's change (and its true change)."""
    if region_callouts:
        return [f"R{k + 1}: mean {_fmt_pct(float(np.mean(v[reg[k]])))} ({reg[k].size} elements)"
                for k in range(len(callout))]
    texts = []
    for e in callout:
        s = f"all {v.size} elements: {_fmt_pct(np.mean(v))}" if uniform else f"{numbers[e]}: {_fmt_pct(v[e])}"
        if t is not None and e in truth_idx:
            s += f"\n({truth_label} {_fmt_pct(t[e])})"
        texts.append(s)
    return texts


def _legend_lines(fr: _Frame, v, t, pct, amax, truth_idx, reg, sensors, uniform, truth_label, labelled) -> list:
    """The legend (bottom left): the change, the truth, the regions, the sensors, the numbering."""
    ne, is_line, lines_txt = fr.ne, fr.is_line, []
    if ne and amax <= 1e-9:
        lines_txt.append(f"no change: every element {_fmt_pct(0.0).lstrip('+')}")
    elif uniform:
        lines_txt.append(f"uniform change: all {ne} elements {_fmt_pct(np.mean(v))}")
    elif ne and reg and not is_line:
        lines_txt.append(_regions_line(v, pct, reg, fr.numbers))
    elif ne:
        e_max = int(np.argmax(np.abs(pct)))
        lines_txt.append(f"largest change: element {fr.numbers[e_max]} {_fmt_pct(v[e_max])}"
                         f"   (range {_fmt_pct(np.min(v))} .. {_fmt_pct(np.max(v))})")
    if truth_idx.size:
        t_uniform = truth_idx.size == ne and ne > 1 and \
            float(np.ptp(t)) <= 1e-4 * max(float(np.max(np.abs(t))), 1e-300)
        mark = "dashed black" if is_line else ("black outline" if fr.planar or truth_idx.size <= 200 else
                                               "dark shell")
        prefix = f"{mark} = {truth_label}: "
        budget = int(0.97 * fr.w / (0.85 * int(0.8 * fr.font))) - len(prefix) - 14   # characters that fit
        if t_uniform:
            words = f"{_fmt_pct(t[0])} at all {ne} elements"
        elif not is_line and truth_idx.size > 12:          # cells: how many, not which
            vals, counts = np.unique(np.round(t[truth_idx], 6), return_counts=True)
            words = "; ".join(f"{_fmt_pct(x)} over {c} elements" for x, c in zip(vals[:4], counts[:4])) + \
                (" ..." if vals.size > 4 else "")
        else:
            words = _truth_summary(t, truth_idx, maxlen=max(30, budget), numbers=fr.numbers)
        lines_txt.append(prefix + words)
    if reg:
        frame = "black frame" if is_line else "magenta frame"
        lines_txt.append(f"{frame} = region (patch of changed elements), R1 .. R{len(reg)} largest first"
                         if len(reg) > 1 else f"{frame} = region R1 (patch of changed elements)")
    if sensors:
        end_on = fr.planar and any(abs(_points3(np.atleast_2d(np.asarray(d, dtype=float)))[0][2])
                                   > 0.9 * max(float(np.linalg.norm(d)), 1e-300) for _, d in sensors)
        lines_txt.append(f"green arrows = {len(sensors)} sensor{'s' if len(sensors) > 1 else ''} (measured DOF)"
                         + ("; green dots = sensors along the viewing direction (out of the picture)"
                            if end_on else ""))
    if labelled:
        lines_txt.append("element numbers: 1-based, element k = paper member k = array row k-1" if is_line
                         else "element numbers: 1-based, element k = array row k-1")
    return lines_txt


def _regions_line(v, pct, reg, numbers) -> str:
    """The legend's headline on a continuum with located regions: the regions, not the largest element
    (a single cell at a clamp corner can carry the largest change and mean nothing); a largest change
    outside every region is named as such."""
    parts = [f"R{k + 1}: {r_.size} element{'s' if r_.size != 1 else ''}, mean {_fmt_pct(float(np.mean(v[r_])))}"
             for k, r_ in enumerate(reg[:3])]
    txt = ("located region " if len(reg) == 1 else "located regions ") + "; ".join(parts) + \
        (f" (+{len(reg) - 3} more)" if len(reg) > 3 else "")
    e_max = int(np.argmax(np.abs(pct)))
    if not any(np.isin(e_max, r_) for r_ in reg):
        txt += f"; largest single change {_fmt_pct(v[e_max])} at element {numbers[e_max]}, outside the regions"
    return txt


def _wrapped(fr: _Frame, lines_txt, title):
    """(legend lines, title lines) wrapped to the picture's width (the title to at most 3 lines)."""
    import textwrap

    wrap_at = max(30, int(0.97 * fr.w / (0.62 * int(0.8 * fr.font) * 1.35)))
    lines_txt = [q for ln in lines_txt for q in (textwrap.wrap(ln, wrap_at) or [""])]
    title_lines = textwrap.wrap(title, max(20, int(0.96 * fr.w / (1.02 * fr.cfont))))[:3] if title else []
    return lines_txt, title_lines


def _layout(fr: _Frame, sensors, has_callouts, n_lines, n_title) -> dict:
    """Camera and margins: the structure between the title (+ callout band) and the legend + colour bar."""
    is_line, radius, diag = fr.is_line, fr.radius, fr.diag
    arrow_len = (max(0.45 * fr.size, 0.04 * diag) if is_line else 0.07 * diag) if sensors else 0.0
    extra = max(4 * radius if is_line else 0.0, arrow_len)
    band = 0.2 if has_callouts else 0.0
    bottom = 0.16 + 0.035 * n_lines
    top = 0.03 + 0.055 * max(1, n_title) + band
    view = _view(fr.P, (fr.w, fr.h), fr.planar, top=top, bottom=bottom, extra=extra)
    back = view["back"]
    lift = (6 * radius if is_line else 2e-3 * diag) * back if fr.planar else diag * back   # labels in front
    return {"view": view, "back": back, "lift": lift, "arrow_len": arrow_len, "extra": extra, "band": band}


def _draw_changes(pl, pv, fr: _Frame, grid, pct, amax, clim, sbar, sphere):
    """The structure coloured by the change: member tubes and joints, planar cells, or a translucent solid."""
    if fr.is_line:
        tubes = grid.tube(radius=fr.radius, n_sides=16, capping=True)
        pl.add_mesh(tubes, scalars="change [%]", cmap=_CMAP, clim=clim, scalar_bar_args=sbar,
                    smooth_shading=True, ambient=0.35, diffuse=0.75, specular=0.1)
        joints = pv.PolyData(fr.P[np.unique(fr.C)]).glyph(scale=False, factor=2.4 * fr.radius, geom=sphere,
                                                          orient=False)
        pl.add_mesh(joints, color="#555555", smooth_shading=True)
    elif fr.planar or amax <= 1e-9:
        pl.add_mesh(grid, scalars="change [%]", cmap=_CMAP, clim=clim, scalar_bar_args=sbar,
                    show_edges=fr.ne <= 5000, edge_color="#666666", line_width=1, ambient=0.3)
    else:
        # solids: large changes are often inside; draw the skin translucent and those cells opaque
        skin = grid.extract_surface(algorithm="dataset_surface")
        pl.add_mesh(skin, scalars="change [%]", cmap=_CMAP, clim=clim, opacity=0.18, show_scalar_bar=False,
                    show_edges=fr.ne <= 5000, edge_color="#999999")
        strong = np.flatnonzero(np.abs(pct) >= 0.4 * amax)
        pl.add_mesh(grid.extract_cells(strong), scalars="change [%]", cmap=_CMAP, clim=clim,
                    scalar_bar_args=sbar, show_edges=strong.size <= 300, edge_color="#444444", ambient=0.3)


def _draw_truth(pl, pv, fr: _Frame, grid, truth_idx, back):
    """The truly changed elements: dashed black members, or the outline of the changed cells."""
    if not truth_idx.size:
        return
    P, C, radius = fr.P, fr.C, fr.radius
    if fr.is_line:
        segs = []
        off = -2.0 * radius * back if fr.planar else 0.0 * back
        for e in truth_idx:
            a, b = P[C[e, 0]], P[C[e, 1]]
            segs += _dashes(a + off, b + off, n=max(3, round(6 * np.linalg.norm(b - a) / fr.size)))
        seg_pts = np.array([q for sg in segs for q in sg])
        lines = np.hstack([np.full((len(segs), 1), 2), np.arange(2 * len(segs)).reshape(-1, 2)]).ravel()
        # 2D: a dashed black band behind the member; 3D: black dashes on the member
        dash = pv.PolyData(seg_pts, lines=lines).tube(radius=(2.4 if fr.planar else 1.4) * radius, n_sides=16,
                                                       capping=True)
        pl.add_mesh(dash, color=_TRUTH_COLOR)
        return
    # outline of the region of truly changed cells (2D: its boundary; 3D: its corners and ridges)
    region = grid.extract_cells(truth_idx).extract_surface(algorithm="dataset_surface")
    if fr.planar:
        edges = region.extract_feature_edges(boundary_edges=True, feature_edges=False, manifold_edges=False,
                                             non_manifold_edges=False)
        edges.points = edges.points + 1e-3 * fr.diag * back
    elif truth_idx.size <= 200:
        edges = region.extract_feature_edges(feature_angle=60, boundary_edges=True, manifold_edges=False,
                                             non_manifold_edges=False)
    else:                                    # many small cells: a dark translucent shell instead
        edges = None
        pl.add_mesh(region, color=_TRUTH_COLOR, opacity=0.3)
    if edges is not None:
        pl.add_mesh(edges, color=_TRUTH_COLOR, line_width=max(3, fr.h // 200), render_lines_as_tubes=True)


def _draw_labels(pl, fr: _Frame, lay, reg, region_callouts, show_labels, uniform, callout, pos):
    """Region names ("R1", ...) where the callouts do not name them, and the element numbers."""
    P, C, ne = fr.P, fr.C, fr.ne
    if reg and not region_callouts:
        cen = P[C].mean(axis=1)
        rpos = np.array([cen[r_].mean(axis=0) for r_ in reg])
        strs = [f"R{k + 1}" for k in range(len(reg))]
        pl.add_point_labels(_centred(lay["view"], rpos, strs, fr.cfont, lay["lift"]), strs, font_size=fr.cfont,
                            text_color="black", bold=True, shape="rounded_rect", shape_color="white",
                            shape_opacity=0.85, show_points=False, always_visible=True, margin=2)
    if show_labels and ne:
        _add_element_labels(pl, lay["view"], pos, np.arange(ne) if uniform else np.setdiff1d(np.arange(ne), callout),
                            fr.font, lay["lift"], fr.numbers)


def render_mode_shape(points, cells, cell_type: str, shape, path, *, title: str = "", scale=None,
                      sensors=None, window_size=(1400, 800), hex_order: str = "auto") -> Path:
    """Draw a mode shape: undeformed structure in grey, deformed one coloured by |u|.

    Parameters
    ----------
    points : array_like, shape (nnodes, 2) or (nnodes, 3)
    cells : array_like of int, shape (ne, nvert)
    cell_type : {"line", "triangle", "quad", "tetra", "hexahedron"}
    shape : array_like, shape (nnodes, dim)
        Nodal translations of the mode (any scale).
    path : str or Path
        PNG file to write.
    title : str, optional
    scale : float, optional
        Displacement magnification; default: largest displacement = 10 % of the size.
    sensors : sequence of (xyz, direction), optional
        Measured DOF, drawn as green arrows on the undeformed structure.
    window_size : (int, int), optional
    hex_order : {"auto", "vtk", "skfem"}, optional

    Returns
    -------
    pathlib.Path

    Examples
    --------
    >>> import tempfile, os
    >>> out = render_mode_shape([[0, 0], [1, 0]], [[0, 1]], "line", [[0, 0], [0, 1]],
    ...     os.path.join(tempfile.mkdtemp(), "mode.png"), window_size=(300, 200))
    >>> out.suffix
    '.png'
    """
    pv = _pyvista()
    P = _points3(points)
    C = _check_cells(cells, cell_type, P.shape[0], hex_order, P)
    U = _points3(np.asarray(shape, dtype=float).reshape(P.shape[0], -1))
    diag = float(np.linalg.norm(np.ptp(P, axis=0))) or 1.0
    umax = float(np.max(np.linalg.norm(U, axis=1))) if U.size else 0.0
    if scale is None:
        scale = 0.1 * diag / umax if umax > 0 else 1.0
    w, h = (int(window_size[0]), int(window_size[1]))
    font = max(10, h // 50)
    planar = _is_planar(P) and _is_planar(P + U)
    size = _element_size(P, C, cell_type)

    pl = pv.Plotter(off_screen=True, window_size=(w, h))
    pl.set_background(_BACKGROUND)
    base = _grid(pv, P, C, cell_type)
    deformed = _grid(pv, P + scale * U, C, cell_type)
    deformed.point_data["u"] = np.linalg.norm(U, axis=1) / (umax if umax > 0 else 1.0)
    sbar = {"title": "displacement / largest", "vertical": False, "position_x": 0.3, "position_y": 0.04,
            "width": 0.4, "height": 0.08, "n_labels": 3, "fmt": "%.1f", "color": "black",
            "title_font_size": max(14, h // 36), "label_font_size": max(12, h // 44)}
    if cell_type == "line":
        r = min(0.03 * size, 0.01 * diag)
        pl.add_mesh(base.tube(radius=0.5 * r), color="#bbbbbb")
        pl.add_mesh(deformed.tube(radius=r, n_sides=12), scalars="u", cmap="viridis", clim=(0, 1),
                    scalar_bar_args=sbar, smooth_shading=True)
    else:
        pl.add_mesh(base.extract_all_edges(), color="#bbbbbb", line_width=1)
        pl.add_mesh(deformed, scalars="u", cmap="viridis", clim=(0, 1), scalar_bar_args=sbar,
                    show_edges=C.shape[0] <= 5000, edge_color="#444444")
    if sensors:
        glyphs = _sensor_glyphs(pv, sensors, P, max(0.45 * size, 0.04 * diag))
        pl.add_mesh(glyphs, color=_SENSOR_COLOR)
    if title:
        pl.add_text(title, position=(int(0.015 * w), int(h - 0.075 * h)), font_size=int(font * 1.35),
                    color="black")
    pl.add_text(f"displacements x {scale:.3g}", position=(int(0.015 * w), int(0.15 * h)), font_size=font,
                color="#222222")
    _apply_view(pl, _view(np.vstack([P, P + scale * U]), (w, h), planar, top=0.09, bottom=0.2))
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    pl.screenshot(str(out))
    pl.close()
    return out


#: What :func:`render_effect_map` can draw.
DRAWING_KINDS = ("spring", "mass", "element", "missing", "region", "boundary_spring", "joint", "global")

_EFFECT_COLOR = "#e66101"      # orange: springs and masses (not in the grey structure or the green sensors)
_STRUCTURE_COLOR = "#b4b4b4"
_GROUND_COLOR = "#333333"
_INCREASE_COLOR, _DECREASE_COLOR, _MISSING_COLOR = "#c0392b", "#2c5fc0", "#d7191c"


def _unit(v) -> np.ndarray:
    v = _points3(np.atleast_2d(np.asarray(v, dtype=float)))[0]
    n = float(np.linalg.norm(v))
    if n == 0:
        raise ValueError("the effect direction is a zero vector")
    return v / n


def _away(x, centre, candidates) -> np.ndarray:
    """The candidate unit vector pointing most away from the structure centre (ties: the first)."""
    d = x - centre
    scores = [float(np.dot(c, d)) for c in candidates]
    tol = 1e-9 * max(float(np.linalg.norm(d)), 1e-300)
    best = int(np.argmax(scores))
    return candidates[0] if scores[best] <= scores[0] + tol else candidates[best]


def _ground(end, u, p, L) -> list:
    """Ground symbol at ``end``: a bar across the spring axis ``u`` (along ``p``) and hatch strokes beyond it."""
    a, b = end - 0.32 * L * p, end + 0.32 * L * p
    polys = [np.array([a, b])]
    for t in np.linspace(0.0, 1.0, 6):
        q = a + t * (b - a)
        polys.append(np.array([q, q + 0.16 * L * u - 0.12 * L * p]))
    return polys


def _spring_polylines(x, u, p, L, rotational, axis=None, r0=0.0) -> tuple:
    """(spring polylines, ground polylines) of a spring from node ``x`` towards ``u`` over length ``L``.

    Translational: a zig-zag along ``u`` (teeth along ``p``). Rotational: a spiral around ``axis``
    through ``x`` (from radius ``r0`` out to ``0.42 L``, ending towards ``u``) and a lead to the ground.
    """
    if not rotational:
        n = 7
        t = np.r_[0.0, 0.22, 0.22 + (np.arange(n) + 0.5) * 0.56 / n, 0.78, 1.0] * L
        off = np.r_[0.0, 0.0, 0.16 * L * (-1.0) ** np.arange(n), 0.0, 0.0]
        spring = x + np.outer(t, u) + np.outer(off, p)
        return [spring], _ground(x + L * u, u, p, L)
    e1 = u
    e2 = np.cross(axis, u)
    turns = 2.25
    th = np.linspace(0.0, 2 * np.pi * turns, 240)
    r = r0 + (0.42 * L - r0) * th / th[-1]
    ang = th - th[-1]                                     # ends at angle 0, i.e. along u
    spiral = x + np.outer(r * np.cos(ang), e1) + np.outer(r * np.sin(ang), e2)
    lead = np.array([spiral[-1], x + L * u])
    return [spiral, lead], _ground(x + L * u, u, p, L)


def _polylines(pv, polys):
    pts = np.vstack(polys)
    cells, k = [], 0
    for q in polys:
        cells += [len(q)] + list(range(k, k + len(q)))
        k += len(q)
    return pv.PolyData(pts, lines=np.array(cells))


_EFFECT_KEYS = {"kind", "node", "direction", "rotational", "element", "elements", "nodes", "value", "label",
                "mass_fraction", "legend"}
_EFFECT_LEGENDS = {"spring": "orange {shape} + hatch = {rot}spring to ground",
                   "mass": "orange sphere = point mass",
                   "element": "thick member = changed element (red: increase, blue: decrease)",
                   "missing": "red dashes = missing member",
                   "region": "filled patch + black outline = region of changed elements (red: increase, blue: "
                             "decrease)",
                   "boundary_spring": "orange boundary + zig-zags + hatch = elastic support (distributed spring "
                                      "to ground)",
                   "joint": "orange spiral = rotational spring between a member and its joint (semi-rigid)",
                   "global": "every element tinted = global change (red: increase, blue: decrease)"}


def _index_list(v, n, what, kind) -> list:
    vals = [] if v is None else [int(x) for x in np.atleast_1d(np.asarray(v)).ravel()]
    if not vals or min(vals) < 0 or max(vals) >= n:
        raise ValueError(f"a {kind} effect needs {what} in 0..{n - 1}, got {v!r}")
    return vals


def _effect_spec(e, P, ne) -> dict:
    """Check one effect mapping of :func:`render_effect_map` and fill in its defaults."""
    e = dict(e)
    kind = e.get("kind")
    if kind not in DRAWING_KINDS:
        raise ValueError(f"effect kind must be one of {list(DRAWING_KINDS)}, got {kind!r}")
    unknown = set(e) - _EFFECT_KEYS
    if unknown:
        raise ValueError(f"unknown effect keys {sorted(unknown)}")
    if kind in ("spring", "mass", "joint"):
        e["node"] = _index_list(e.get("node"), P.shape[0], "a node", kind)[0]
        if kind == "spring" and e.get("direction") is None:
            raise ValueError("a spring needs a direction (translation or rotation axis)")
    if kind in ("element", "missing", "joint"):
        e["element"] = _index_list(e.get("element"), ne, "an element", kind)[0]
    if kind == "region":
        e["elements"] = _index_list(e.get("elements"), ne, "elements", kind)
    if kind == "boundary_spring":
        e["nodes"] = _index_list(e.get("nodes"), P.shape[0], "nodes", kind)
        if e.get("direction") is None:
            raise ValueError("a boundary_spring needs a direction (of the springs, e.g. the boundary's normal)")
    rot = bool(e.get("rotational", False)) or kind == "joint"
    e["rotational"] = rot
    if not e.get("legend"):
        e["legend"] = _EFFECT_LEGENDS[kind].format(shape="spiral" if rot else "zig-zag",
                                                   rot="rotational " if rot else "")
    e.setdefault("label", "")
    return e


def _effect_frame(P, C, cell_type, effects, title, sensors, element_labels, window_size):
    """Sizes, fonts, title and legend lines and a first camera (symbol scale) of an effect map."""
    import textwrap
    ne = C.shape[0]
    f = {"P": P, "C": C, "cell_type": cell_type, "ne": ne, "planar": _is_planar(P), "is_line": cell_type == "line",
         "size": _element_size(P, C, cell_type), "diag": float(np.linalg.norm(np.ptp(P, axis=0))) or 1.0,
         "w": int(window_size[0]), "h": int(window_size[1]), "centre": 0.5 * (P.min(axis=0) + P.max(axis=0))}
    f["font"] = max(10, f["h"] // 50)
    f["cfont"] = int(f["font"] * 1.2)
    f["radius"] = _line_radius(f["size"], f["diag"])
    f["show_labels"] = (ne <= 60) if element_labels == "auto" else bool(element_labels)
    f["title_lines"] = textwrap.wrap(title, max(20, int(0.96 * f["w"] / (1.02 * f["cfont"]))))[:3] if title else []
    legend = list(dict.fromkeys(e["legend"] for e in effects))
    if sensors:
        legend.append(f"green arrows = {len(sensors)} sensor{'s' if len(sensors) > 1 else ''} (measured DOF)")
    legend.append("grey = analytical model" + ("; element numbers k = paper member k (array row k-1)"
                                               if f["show_labels"] and ne else ""))
    f["legend"] = legend
    f["labelled"] = [e for e in effects if e["label"]]
    f["band"] = 0.16 if f["labelled"] else 0.0
    f["bottom"] = 0.05 + 0.035 * len(legend)
    f["top"] = 0.03 + 0.055 * max(1, len(f["title_lines"])) + f["band"]
    f["arrow_len"] = ((max(0.45 * f["size"], 0.04 * f["diag"]) if f["is_line"] else 0.07 * f["diag"])
                      if sensors else 0.0)
    f["margin"] = max(f["arrow_len"], 4 * f["radius"])
    f["view0"] = _view(P, (f["w"], f["h"]), f["planar"], top=f["top"], bottom=f["bottom"], extra=f["margin"])
    s0 = f["view0"]["scale"]
    f["L"] = float(np.clip(0.8 * f["size"], 60.0 / s0, 120.0 / s0))          # spring length
    f["pos"] = _label_positions(P, C, cell_type) if ne else np.zeros((0, 3))
    return f


def _spiral_at(f, x, axis, ground=True):
    """(spring polylines, ground polylines) of a rotational spring at ``x`` around ``axis``."""
    d = _unit(axis)
    b0 = next(v for v in np.eye(3) if abs(np.dot(v, d)) < 0.9)
    e1 = b0 - np.dot(b0, d) * d
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    u = _away(x, f["centre"], [-e2, -e1, e1, e2])
    polys, gr = _spring_polylines(x, u, np.cross(d, u), f["L"], True, axis=d, r0=4.0 / f["view0"]["scale"])
    return (polys, gr) if ground else (polys[:1], [])


def _zigzag_at(f, x, direction, scale=1.0):
    """(spring polylines, ground polylines) of a translational spring from ``x`` along ``direction``."""
    d = _unit(direction)
    u = _away(x, f["centre"], [-d, d])
    p = np.cross(f["view0"]["back"], u)
    if np.linalg.norm(p) < 1e-6:                  # seen end-on: teeth along the view's x
        p = f["view0"]["right"]
    return _spring_polylines(x, u, p / np.linalg.norm(p), scale * f["L"], False)


def _place_effect(f, e):
    """Symbol geometry (``polys``, ``ground``), callout target and extent points of one effect."""
    P, kind = f["P"], e["kind"]
    if kind == "spring":
        x = P[e["node"]]
        e["polys"], e["ground"] = (_spiral_at(f, x, e["direction"]) if e["rotational"]
                                   else _zigzag_at(f, x, e["direction"]))
        e["target"] = x
        return e["polys"] + e["ground"]
    if kind == "joint":
        x = P[e["node"]]
        axis = e.get("direction")
        e["polys"], e["ground"] = _spiral_at(f, x, (0, 0, 1) if axis is None else axis, ground=False)
        e["target"] = x
        return e["polys"]
    if kind == "mass":
        m = e.get("mass_fraction")
        m = 0.05 if m is None or not np.isfinite(m) else max(float(m), 0.0)
        e["r"] = float(np.clip(16.0 * np.cbrt(m / 0.05), 7.0, 40.0)) / f["view0"]["scale"]
        e["target"] = P[e["node"]]
        return [P[e["node"]] + e["r"] * np.vstack([np.eye(3), -np.eye(3)])]
    if kind == "boundary_spring":
        nodes = np.asarray(e["nodes"])
        order = nodes[np.lexsort(P[nodes].T[::-1])]          # along the boundary (sorted coordinates)
        pick = order[np.unique(np.linspace(0, order.size - 1, min(order.size, 7)).round().astype(int))]
        polys, ground = [], []
        for n in pick:
            a, b = _zigzag_at(f, P[n], e["direction"])
            polys += a
            ground += b
        e["polys"], e["ground"], e["line"] = polys, ground, P[order]
        e["target"] = P[order[order.size // 2]]
        return polys + ground
    if kind in ("element", "missing"):
        e["target"] = f["pos"][e["element"]]
    elif kind in ("region", "global"):
        els = np.asarray(e["elements"]) if kind == "region" else np.arange(f["ne"])
        c = f["pos"][els]
        e["target"] = c[int(np.argmin(np.linalg.norm(c - c.mean(axis=0), axis=1)))]
    return []


def _effect_view(f, effects, sensors):
    """Camera on the structure and the symbols; stroke sizes from its scale."""
    extent = [f["P"]] + [q for e in effects for q in _place_effect(f, e)]
    f["Pv"] = np.vstack(extent)
    view = _view(f["Pv"], (f["w"], f["h"]), f["planar"], top=f["top"], bottom=f["bottom"], extra=f["margin"])
    f["view"], f["s_px"], back = view, view["scale"], view["back"]
    r, diag = f["radius"], f["diag"]
    f["lift"] = (6 * r if f["is_line"] else 2e-3 * diag) * back if f["planar"] else diag * back
    f["front"] = (3 * r if f["is_line"] else 2e-3 * diag) * back if f["planar"] else 0.0 * back
    f["line_r"] = 2.6 / f["s_px"]                       # symbol strokes: about 5 px wide
    return view


def _draw_structure(pl, pv, f, gone, sphere):
    P, C, ne = f["P"], f["C"], f["ne"]
    grid = _grid(pv, P, C[np.setdiff1d(np.arange(ne), gone)], f["cell_type"])
    if f["is_line"]:
        pl.add_mesh(grid.tube(radius=f["radius"], n_sides=16, capping=True), color=_STRUCTURE_COLOR,
                    smooth_shading=True, ambient=0.35, diffuse=0.75, specular=0.1)
        pl.add_mesh(pv.PolyData(P[np.unique(C)]).glyph(scale=False, factor=2.4 * f["radius"], geom=sphere,
                                                       orient=False), color="#777777", smooth_shading=True)
    elif f["planar"]:
        pl.add_mesh(grid, color="#dddddd", show_edges=ne <= 5000, edge_color="#888888", line_width=1, ambient=0.3)
    else:
        pl.add_mesh(grid.extract_surface(algorithm="dataset_surface"), color="#dddddd", opacity=0.25,
                    show_edges=ne <= 5000, edge_color="#aaaaaa")


def _draw_strokes(pl, pv, f, e, sphere, dot=True):
    """The polylines of a spring-like symbol (orange), its ground hatch (dark) and a dot at its node."""
    front, lr = f["front"], f["line_r"]
    if e.get("polys"):
        pl.add_mesh(_polylines(pv, e["polys"]).translate(front, inplace=False).tube(radius=lr, n_sides=12),
                    color=_EFFECT_COLOR, smooth_shading=True, ambient=0.3)
    if e.get("ground"):
        pl.add_mesh(_polylines(pv, e["ground"]).translate(front, inplace=False).tube(radius=0.7 * lr, n_sides=8),
                    color=_GROUND_COLOR)
    if dot:
        pl.add_mesh(pv.PolyData(f["P"][e["node"]][None] + front).glyph(
            scale=False, factor=2 * max(2.2 * f["radius"], 1.6 * lr), geom=sphere, orient=False),
            color=_EFFECT_COLOR, smooth_shading=True)


def _draw_cells(pl, pv, f, els, colour, outline):
    """Elements ``els`` filled (lines: thick tubes) in ``colour``, with a black outline of the patch."""
    one = _grid(pv, f["P"], f["C"][np.asarray(els)], f["cell_type"])
    if f["is_line"]:
        pl.add_mesh(one.tube(radius=max(2.4 * f["radius"], 3.5 / f["s_px"]), n_sides=20, capping=True),
                    color=colour, smooth_shading=True, ambient=0.3, specular=0.2)
        return
    pl.add_mesh(one.translate(f["front"], inplace=False), color=colour, show_edges=len(els) <= 2000,
                edge_color="#333333" if outline else "black", line_width=1 if outline else 2, ambient=0.5,
                diffuse=0.6)
    if outline:
        patch = one.extract_surface(algorithm="dataset_surface")
        edges = patch.extract_feature_edges(boundary_edges=True, feature_edges=not f["planar"], feature_angle=30,
                                            manifold_edges=False, non_manifold_edges=False)
        if edges.n_points:
            edges.points = edges.points + 2.0 * f["front"]
            pl.add_mesh(edges, color="black", line_width=max(3, f["h"] // 160), render_lines_as_tubes=True)


def _draw_missing(pl, pv, f, el):
    P, C, front, radius, size = f["P"], f["C"], f["front"], f["radius"], f["size"]
    if f["is_line"]:
        a, b = P[C[el, 0]], P[C[el, 1]]
        segs = _dashes(a + front, b + front, n=max(4, round(7 * np.linalg.norm(b - a) / size)))
    else:
        ring = np.vstack([P[C[el]], P[C[el, :1]]]) + front
        segs = [sg for q0, q1 in itertools.pairwise(ring) for sg in _dashes(q0, q1, n=3)]
    pts = np.array([q for sg in segs for q in sg])
    lines = np.hstack([np.full((len(segs), 1), 2), np.arange(2 * len(segs)).reshape(-1, 2)]).ravel()
    pl.add_mesh(pv.PolyData(pts, lines=lines).tube(radius=max(1.8 * radius, 2.6 / f["s_px"]), n_sides=16,
                                                    capping=True), color=_MISSING_COLOR)


def _draw_effect(pl, pv, f, e, sphere):
    """One effect's symbol on the plotter."""
    kind = e["kind"]
    v = e.get("value")
    colour = _INCREASE_COLOR if (v is not None and v > 0) else _DECREASE_COLOR
    if kind in ("spring", "joint"):
        if kind == "joint":
            _draw_cells(pl, pv, f, [e["element"]], _EFFECT_COLOR, outline=False)
        _draw_strokes(pl, pv, f, e, sphere)
    elif kind == "boundary_spring":
        pl.add_mesh(pv.lines_from_points(e["line"] + f["front"]).tube(radius=2.2 * f["line_r"], n_sides=12),
                    color=_EFFECT_COLOR, smooth_shading=True)
        _draw_strokes(pl, pv, f, e, sphere, dot=False)
    elif kind == "mass":
        r = e["r"]
        pl.add_mesh(pv.Sphere(radius=r, center=f["P"][e["node"]] + (r * f["view"]["back"] if f["planar"] else 0.0),
                              theta_resolution=32, phi_resolution=32),
                    color=_EFFECT_COLOR, smooth_shading=True, ambient=0.25, specular=0.4)
    elif kind == "element":
        _draw_cells(pl, pv, f, [e["element"]], colour, outline=False)
    elif kind == "region":
        _draw_cells(pl, pv, f, e["elements"], colour, outline=True)
    elif kind == "global":
        _draw_cells(pl, pv, f, np.arange(f["ne"]), colour, outline=False)
    else:
        _draw_missing(pl, pv, f, e["element"])


def render_effect_map(points, cells, cell_type: str, path, effects, *, title: str = "", sensors=None,
                      element_labels="auto", window_size=(1400, 800), hex_order: str = "auto") -> Path:
    """Draw where (discovered) effects are: the structure in grey, each effect as a symbol.

    Parameters
    ----------
    points, cells, cell_type
        The structure, as in :func:`render_parameter_map`.
    path : str or Path
        PNG file to write.
    effects : mapping or sequence of mappings
        One effect, or several (drawn together, the first one's callout kept first). Keys:

        ``kind`` : one of :data:`DRAWING_KINDS`
            ``"spring"``: a grounded spring at ``node`` along ``direction`` (a zig-zag with a
            ground hatch; with ``rotational=True`` a spiral around the axis ``direction``, in
            the plane normal to it). ``"mass"``: a sphere at ``node`` (radius growing with
            ``mass_fraction``). ``"element"``: ``element`` drawn as a thick tube (cells:
            filled), red for an increase (``value`` > 0), blue for a decrease. ``"missing"``:
            ``element`` drawn as red dashes instead of the grey member. ``"region"``: the cells
            ``elements`` filled red / blue with a black outline of the patch. ``"boundary_spring"``:
            a distributed spring to ground along the boundary ``nodes`` (the boundary in orange,
            zig-zags with ground hatches along ``direction`` at a few of its nodes).
            ``"joint"``: a spiral at ``node`` around ``direction`` (default the z axis) and the
            member ``element`` in orange (a rotational spring between that member and its joint).
            ``"global"``: every element tinted red / blue by the sign of ``value``.
        ``node`` : int -- node (0-based) of a spring, mass or joint.
        ``nodes`` : sequence of int -- boundary nodes of a boundary spring.
        ``direction`` : array_like -- spring direction, or rotation axis of a rotational spring.
        ``rotational`` : bool, optional.
        ``element`` : int -- row of ``cells`` (0-based; pictures number it ``element + 1``).
        ``elements`` : sequence of int -- the rows of a region.
        ``value`` : float, optional -- relative change of an element effect (its sign sets the colour).
        ``label`` : str, optional -- yellow callout pointing at the effect (e.g. ``"k = 5e+04 lbf in/rad"``).
        ``mass_fraction`` : float, optional -- point mass / structure mass (sphere size).
        ``legend`` : str, optional -- the symbol in words (a legend line; default from ``kind``).
    title : str, optional
        Wrapped onto a second line when it is too long for the picture.
    sensors : sequence of (xyz, direction), optional
        Measured DOF as green arrows (as in :func:`render_parameter_map`).
    element_labels : "auto" or bool, optional
        Print element numbers (1-based); "auto": at most 60 elements.
    window_size : (int, int), optional
    hex_order : {"auto", "vtk", "skfem"}, optional

    Returns
    -------
    pathlib.Path

    Examples
    --------
    >>> import tempfile, os
    >>> out = render_effect_map([[0, 0], [1, 0], [2, 0]], [[0, 1], [1, 2]], "line",
    ...     os.path.join(tempfile.mkdtemp(), "effect.png"),
    ...     {"kind": "spring", "node": 2, "direction": (0, 1), "label": "k = 10"}, window_size=(400, 300))
    >>> out.name
    'effect.png'
    """
    pv = _pyvista()
    P = _points3(points)
    C = _check_cells(cells, cell_type, P.shape[0], hex_order, P)
    effects = [effects] if isinstance(effects, dict) else list(effects)
    if not effects:
        raise ValueError("effects is empty: nothing to draw")
    effects = [_effect_spec(e, P, C.shape[0]) for e in effects]
    f = _effect_frame(P, C, cell_type, effects, title, sensors, element_labels, window_size)
    view = _effect_view(f, effects, sensors)
    pl = pv.Plotter(off_screen=True, window_size=(f["w"], f["h"]))
    pl.set_background(_BACKGROUND)
    sphere = pv.Sphere(theta_resolution=24, phi_resolution=24)
    _draw_structure(pl, pv, f, [e["element"] for e in effects if e["kind"] == "missing"], sphere)
    for e in effects:
        _draw_effect(pl, pv, f, e, sphere)
    is_line, radius, diag = f["is_line"], f["radius"], f["diag"]
    if sensors:
        _add_sensors(pl, pv, sensors, P, f["arrow_len"], 1.8 * radius if is_line else 0.008 * diag, f["front"],
                     sphere)
    if f["show_labels"] and f["ne"]:
        marked = [e["element"] for e in effects if e["kind"] in ("element", "missing") and e["label"]]
        _add_element_labels(pl, view, f["pos"], np.setdiff1d(np.arange(f["ne"]), marked), f["font"], f["lift"])
    lab = f["labelled"]
    if lab:
        y0 = float(_to_px(view, f["Pv"])[:, 1].max()) + f["margin"] * f["s_px"] + 18
        _add_callouts(pl, pv, view, np.array([e["target"] for e in lab]), [e["label"] for e in lab],
                      width=f["w"], rows=f["band"] * f["h"] - 18, y0=y0, cfont=f["cfont"], lift=f["lift"],
                      target_lift=f["lift"] if f["planar"] else 0.0,
                      dot_r=1.2 * radius if is_line else 0.004 * diag, sphere=sphere)
    return _finish(pl, view, path, title="\n".join(f["title_lines"]), lines_txt=f["legend"],
                   title_y=f["h"] - 0.03 * f["h"] - 1.5 * f["cfont"] * len(f["title_lines"]), text_y=0.02 * f["h"],
                   cfont=f["cfont"], font=f["font"])
