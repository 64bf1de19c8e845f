"""The ``skfem-update`` command line.

Commands
--------
``skfem-update paper --out DIR [--only va,vb,vc,vd] [--studies]``
    Run the paper's examples (Farhat & Hemez 1993, Sec. V), one report folder per example:
    ``DIR/paper_va`` ... ``DIR/paper_vd``; ``DIR/index.html`` links them with their key numbers,
    ``DIR/paper_summary.json`` holds all their summaries. A short table of the key numbers is
    printed at the end. The examples are the scripts ``examples/paper_v*.py`` of the source
    checkout. Without ``--studies`` the sensor-draw studies of V.A and the robustness study of
    V.D are skipped (the whole run takes a minute or two).

``skfem-update run CASE.toml --out DIR [--overwrite]``
    Update the model of a case file with its measured data and write the report
    (:func:`skfem_update.report`) into ``DIR``. Files in ``DIR`` that no earlier report wrote
    are not replaced without ``--overwrite``.

``skfem-update discover CASE.toml --out DIR [--overwrite]``
    Find the effect the case's model is missing (:func:`skfem_update.discover`) and write its
    report into ``DIR``. Same case-file format; ``[update]`` is optional (checked, not used),
    discover's options go in an optional ``[discover]`` table.

Common options: ``--quiet`` (warnings and errors only), ``--verbose`` (debug logging).
Progress bars (tqdm) are shown only when stderr is a terminal.

Exit codes: 0 done; 1 the run failed (the exception is printed on stderr); 2 bad input
(missing file, malformed TOML, unknown key, a value of the wrong type or out of range, ``--out``
not a folder or holding files the report did not write: one line on stderr naming the key).

Case file format
----------------
TOML; relative paths are relative to the case file. Every key is checked (type and range);
unknown keys are errors. ::

    title = "Damaged truss"                  # optional, report title

    [model]                                  # either a skeletal mesh ...
    mesh = "../meshes/truss_10bay.vtu"       # read with skfem_update.read_skeletal
    kind = "truss2d"                         # optional: truss2d | frame2d | frame3d
    mass = "lumped"                          # optional: lumped | consistent
    # fixed = [0, 1]                         # optional: 0-based nodes or [node, "ux"] pairs

    # ... or matrices (.mat or .npz) for ParametricModel.from_matrices:
    # matrices = "model.npz"
    # stiffness = ["K1", "K2"]               # variable names of the stiffness parts (required)
    # names = ["k1", "k2"]                   # optional parameter names (one per part)
    # mass_matrix = "M"                      # optional fixed mass matrix
    # mass_parts = ["M1"]                    # optional mass parts ...
    # mass_names = ["m1"]                    # ... and their parameter names
    # K0 = "K0"                              # optional fixed stiffness
    # fixed_dofs = [0, 1]                    # optional, 0-based

    [data]                                   # exactly one of csv / uff / mat
    csv = "case_truss_data.csv"
    # modes = [0, 1, 2]                      # optional, 0-based positions in the file (any reader)
    # uff = "test.uff"                       # ModalData.from_uff; also tol, length_scale,
    #                                        # zero_components, eigenvalue_unit, complexity_warning
    # match_model = true                     # uff: UFF nodes matched to model nodes by coordinates
    #                                        # (the default). UFF labels are 1-based, model nodes
    #                                        # 0-based: without coordinates give instead
    # node_offset = 1                        # uff: model node = UFF label - node_offset
    #                                        # (match_model = false alone is refused)
    # mat = "test.mat"                       # ModalData.from_mat; also frequencies, eigenvalues,
    #                                        # shapes, dofs, one_based, dof_map, *_std, dofs_file, names

    [update]                                 # options of skfem_update.update (required for run)
    parameters = ["E"]                       # required; names of the model's parameters
    mass = false                             # true | false (booleans, not strings)
    method = "greedy"                        # sbebe | greedy | modal | modal-greedy
    zoom = true
    max_iter = 50                            # integer >= 1
    bounds = [-0.9, 1.0]                     # [lower, upper] relative changes, lower >= -1,
                                             # or {E = [-0.9, 1.0]} per updated parameter
    weights = "relative"                     # relative | none | std | [w_1, ..., w_r] (one per mode)
    # also: projection (bool), shrink (0 < s <= 1), rcond, tol, max_step (> 0), max_terms (int >= 1),
    # shape_weight (> 0)

    [discover]                               # optional options of skfem_update.discover
    # kinds = ["support_spring", "added_mass"]; n_locations, max_iter, max_effects (int >= 1),
    # frequency_tol, shape_tol (> 0), confidence (0 < c < 1), min_evidence (>= 0),
    # n_runner_up (int >= 0), units = ["lbf", "in"]

Matrices in a ``.mat`` file are read with :func:`scipy.io.loadmat` (sparse kept), in an
``.npz`` with :func:`numpy.load` (dense arrays) or :func:`scipy.sparse.load_npz` (one sparse matrix).
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import logging
import math
import sys
import time
from pathlib import Path

__all__ = ["main", "run_case", "discover_case", "run_paper", "load_model", "load_data", "update_options",
           "BadInput", "PAPER"]

log = logging.getLogger("skfem_update.cli")

PAPER = ("va", "vb", "vc", "vd")

_DATA_READERS = ("csv", "uff", "mat")


def _methods() -> tuple:
    """The update methods a case file may name: :data:`skfem_update.updating.METHODS`."""
    from .updating import METHODS
    return METHODS


class BadInput(ValueError):
    """A problem with the user's input (exit code 2)."""


# ------------------------------------------------------------------ case-file schema
class _Bad(Exception):
    """A value that does not fit its key (the key is added by :func:`_check_table`)."""


def _show(v) -> str:
    return repr(v) if not isinstance(v, str) else f'"{v}" (a string)'


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v) -> bool:
    return (isinstance(v, (int, float)) and not isinstance(v, bool)) and math.isfinite(float(v))


def _str(v):
    if not isinstance(v, str) or not v.strip():
        raise _Bad(f"must be a non-empty string, got {_show(v)}")
    return v


def _bool(v):
    if not isinstance(v, bool):
        raise _Bad(f"must be true or false (a TOML boolean, unquoted), got {_show(v)}")
    return v


def _choice(*options):
    def check(v):
        if v not in options:
            raise _Bad(f"must be one of {', '.join(map(repr, options))}, got {_show(v)}")
        return v
    return check


def _int(lo=None, hi=None):
    def check(v):
        if not _is_int(v):
            raise _Bad(f"must be an integer{f' >= {lo}' if lo is not None else ''}, got {_show(v)}")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            rng = f">= {lo}" if hi is None else f"in {lo}..{hi}"
            raise _Bad(f"must be an integer {rng}, got {v}")
        return v
    return check


def _num(lo=None, hi=None, lo_open=False, hi_open=False):
    def check(v):
        if not _is_num(v):
            raise _Bad(f"must be a number, got {_show(v)}")
        v = float(v)
        bad = (lo is not None and (v <= lo if lo_open else v < lo)) or \
              (hi is not None and (v >= hi if hi_open else v > hi))
        if bad:
            left = "" if lo is None else f"{'>' if lo_open else '>='} {lo}"
            right = "" if hi is None else f"{'<' if hi_open else '<='} {hi}"
            raise _Bad(f"must be a number {' and '.join(s for s in (left, right) if s)}, got {v:g}")
        return v
    return check


def _list(item, nonempty=True, unique=False, what="values"):
    def check(v):
        if not isinstance(v, list):
            raise _Bad(f"must be a list of {what}, got {_show(v)}")
        if nonempty and not v:
            raise _Bad(f"must list at least one of the {what}")
        out = []
        for k, x in enumerate(v):
            try:
                out.append(item(x))
            except _Bad as e:
                raise _Bad(f"entry {k + 1}: {e}") from None
        if unique and len(set(map(repr, out))) != len(out):
            raise _Bad(f"lists a value twice: {v}")
        return out
    return check


def _str_list(v):
    if isinstance(v, str):
        v = [v]
    return _list(_str, what="names")(v)


def _pair(v):
    """One (lower, upper) bound on a relative change."""
    if not isinstance(v, list) or len(v) != 2 or not all(_is_num(x) for x in v):
        raise _Bad(f"must be [lower, upper] (two numbers, relative changes), got {_show(v)}")
    lo, hi = float(v[0]), float(v[1])
    if lo < -1.0:
        raise _Bad(f"lower bound {lo:g} < -1: a relative change below -1 makes the parameter negative")
    if not lo < hi:
        raise _Bad(f"lower bound {lo:g} must be below the upper bound {hi:g}")
    return (lo, hi)


def _bounds(v):
    if isinstance(v, dict):
        out = {}
        for k, x in v.items():
            try:
                out[k] = _pair(x)
            except _Bad as e:
                raise _Bad(f"{k}: {e}") from None
        if not out:
            raise _Bad("the table is empty")
        return out
    return _pair(v)


def _weights(v):
    if isinstance(v, str):
        return _choice("relative", "none", "std")(v)
    return _list(_num(lo=0.0), what="non-negative mode weights")(v)


def _fixed(v):
    """[node, ...] or [[node, "dof"], ...] (0-based nodes)."""
    def item(x):
        if _is_int(x):
            return _int(lo=0)(x)
        if isinstance(x, list) and len(x) == 2 and _is_int(x[0]) and x[0] >= 0 and \
                x[1] in ("ux", "uy", "uz", "rx", "ry", "rz"):
            return (x[0], x[1])
        raise _Bad(f"must be a node index (0-based) or [node, \"ux\"|\"uy\"|\"uz\"|\"rx\"|\"ry\"|\"rz\"], "
                   f"got {_show(x)}")
    return _list(item, what="fixed nodes")(v)


def _units(v):
    if not (isinstance(v, list) and len(v) == 2):
        raise _Bad(f"must be [force unit, length unit], got {_show(v)}")
    return tuple(_list(_str, what="unit names")(v))


def _path_str(v):
    return _str(v)


_TOP = {"title": _str, "model": None, "data": None, "update": None, "discover": None}
_MESH = {"mesh": _path_str, "kind": _choice("truss2d", "frame2d", "frame3d"),
         "mass": _choice("lumped", "consistent"), "fixed": _fixed}
_MATRICES = {"matrices": _path_str, "stiffness": _list(_str, what="variable names"),
             "names": _list(_str, what="parameter names", unique=True),
             "mass_matrix": _str, "mass_parts": _list(_str, what="variable names"),
             "mass_names": _list(_str, what="parameter names", unique=True), "K0": _str,
             "fixed_dofs": _list(_int(lo=0), unique=True, what="0-based DOF indices")}
_MODES = _list(_int(lo=0), unique=True, what="0-based mode positions")
_DATA = {
    "csv": {"csv": _path_str, "modes": _MODES},
    "uff": {"uff": _path_str, "modes": _MODES, "match_model": _bool, "node_offset": _int(),
            "tol": _num(lo=0.0, lo_open=True), "length_scale": _num(lo=0.0, lo_open=True),
            "zero_components": _choice("keep", "drop"), "eigenvalue_unit": _choice("rad/s", "Hz"),
            "complexity_warning": _num(lo=0.0)},
    "mat": {"mat": _path_str, "modes": _MODES, "frequencies": _str, "eigenvalues": _str, "shapes": _str,
            "dofs": lambda v: v if isinstance(v, str) else _list(_int(lo=0), unique=True,
                                                                 what="DOF indices")(v),
            "one_based": _bool, "dof_map": lambda v: _dof_map(v), "frequency_std": _str, "eigenvalue_std": _str,
            "shape_std": _str, "dofs_file": _path_str, "names": _list(_str, what="mode names"),
            "complexity_warning": _num(lo=0.0)},
}
_UPDATE = {"parameters": _str_list, "mass": _bool, "method": _choice(*_methods()), "zoom": _bool,
           "max_iter": _int(lo=1), "bounds": _bounds, "weights": _weights, "projection": _bool,
           "shrink": _num(lo=0.0, hi=1.0, lo_open=True), "rcond": _num(lo=0.0, hi=1.0, lo_open=True),
           "tol": _num(lo=0.0, lo_open=True), "max_step": _num(lo=0.0, lo_open=True), "max_terms": _int(lo=1),
           "shape_weight": _num(lo=0.0, lo_open=True)}
_DISCOVER = {"kinds": _list(_str, unique=True, what="effect kinds"), "n_locations": _int(lo=1),
             "frequency_tol": _num(lo=0.0, lo_open=True), "shape_tol": _num(lo=0.0, lo_open=True),
             "confidence": _num(lo=0.0, hi=1.0, lo_open=True, hi_open=True), "min_evidence": _num(lo=0.0),
             "max_iter": _int(lo=1), "max_effects": _int(lo=1), "n_runner_up": _int(lo=0),
             "units": lambda v: _units(v)}


def _check_table(table, schema: dict, where: str, required=()) -> dict:
    """Every key known, every value of its type and range; returns the checked (normalized) values."""
    if not isinstance(table, dict):
        raise BadInput(f"{where} must be a table, got {_show(table)}")
    unknown = sorted(set(table) - set(schema))
    if unknown:
        raise BadInput(f"{where} {unknown[0]}: unknown key (allowed: {', '.join(sorted(schema))})")
    for k in required:
        if k not in table:
            raise BadInput(f"{where} {k}: required key missing")
    out = {}
    for k, v in table.items():
        check = schema[k]
        if check is None:
            out[k] = v
            continue
        try:
            out[k] = check(v)
        except _Bad as e:
            raise BadInput(f"{where} {k}: {e}") from None
    return out


def _load_toml(path: Path) -> dict:
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        try:
            import tomli as tomllib
        except ModuleNotFoundError as e:
            raise RuntimeError("reading case files on Python 3.10 needs the 'tomli' package") from e
    if not path.is_file():
        raise FileNotFoundError(f"case file not found: {path}")
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as e:
        raise BadInput(f"{path}: invalid TOML: {e}") from e


def _path(base: Path, value, what) -> Path:
    if not isinstance(value, str):
        raise BadInput(f"{what}: must be a path string, got {_show(value)}")
    p = (base / value).resolve()
    if not p.exists():
        raise FileNotFoundError(f"{what}: file not found: {p}")
    return p


def _load_arrays(path: Path) -> dict:
    if path.suffix.lower() == ".mat":
        import scipy.io as sio
        return {k: v for k, v in sio.loadmat(str(path)).items() if not k.startswith("__")}
    if path.suffix.lower() == ".npz":
        import numpy as np
        with np.load(path, allow_pickle=False) as z:
            keys = set(z.files)
            if {"format", "shape", "data"} <= keys and ("indices" in keys or "row" in keys or "offsets" in keys):
                import scipy.sparse as sp
                return {path.stem: sp.load_npz(path)}
            return {k: z[k] for k in z.files}
    raise BadInput(f"[model] matrices: must be a .mat or .npz file, got {path.name}")


def load_model(table: dict, base: Path):
    """The model of a case file's ``[model]`` table (checked against the schema first)."""
    import skfem_update as su
    if not isinstance(table, dict):
        raise BadInput(f"[model] must be a table, got {_show(table)}")
    if "mesh" in table and "matrices" in table:
        raise BadInput("[model] mesh: give mesh or matrices, not both")
    if "mesh" in table:
        t = _check_table(table, _MESH, "[model]")
        kw = {k: t[k] for k in ("kind", "mass", "fixed") if k in t}
        try:
            return su.read_skeletal(_path(base, t["mesh"], "[model] mesh"), **kw)
        except (ValueError, KeyError, IndexError) as e:
            raise BadInput(f"[model] mesh: {e}") from e
    if "matrices" in table:
        t = _check_table(table, _MATRICES, "[model]", required=("stiffness",))
        arrays = _load_arrays(_path(base, t["matrices"], "[model] matrices"))

        def get(name, key):
            if name not in arrays:
                raise BadInput(f"[model] {key}: no variable {name!r} in {t['matrices']} "
                               f"(variables: {', '.join(sorted(arrays))})")
            return arrays[name]

        for key, parts in (("names", "stiffness"), ("mass_names", "mass_parts")):
            if key in t and len(t[key]) != len(t.get(parts, [])):
                raise BadInput(f"[model] {key}: {len(t[key])} names for {len(t.get(parts, []))} {parts}")
        try:
            return su.ParametricModel.from_matrices(
                [get(n, "stiffness") for n in t["stiffness"]],
                mass=get(t["mass_matrix"], "mass_matrix") if "mass_matrix" in t else None,
                mass_parts=[get(n, "mass_parts") for n in t.get("mass_parts", [])] or None,
                names=t.get("names"), mass_names=t.get("mass_names"),
                fixed_dofs=t.get("fixed_dofs"), K0=get(t["K0"], "K0") if "K0" in t else None)
        except (ValueError, IndexError) as e:
            raise BadInput(f"[model] matrices: {e}") from e
    raise BadInput("[model] mesh: required (or matrices = \"...\" for a matrix model)")


def load_data(table: dict, base: Path, model):
    """The measured data of a case file's ``[data]`` table.

    UFF node labels are usually 1-based (``write_uff`` writes model node + 1), the model's
    nodes 0-based: reading the labels as model nodes would move every sensor by one node. So
    a ``uff`` entry matches nodes by coordinates (``match_model = true``, the default) unless
    ``node_offset = N`` says how labels relate to model nodes (model node = label - N);
    ``match_model = false`` without ``node_offset`` is refused.
    """
    from skfem_update import ModalData
    if not isinstance(table, dict):
        raise BadInput(f"[data] must be a table, got {_show(table)}")
    given = [k for k in _DATA_READERS if k in table]
    if len(given) != 1:
        raise BadInput(f"[data] {'/'.join(given) if given else 'csv'}: give exactly one of "
                       f"{', '.join(_DATA_READERS)} (got {', '.join(given) if given else 'none'})")
    kind = given[0]
    t = _check_table(table, _DATA[kind], "[data]")
    path = _path(base, t.pop(kind), f"[data] {kind}")
    modes = t.pop("modes", None)
    if kind == "uff":
        offset = t.pop("node_offset", None)
        match = t.pop("match_model", offset is None)
        if match and offset is not None:
            raise BadInput("[data] node_offset: give match_model = true (nodes matched by coordinates) "
                           "or node_offset, not both")
        if not match and offset is None:
            raise BadInput("[data] match_model: false needs node_offset = N (model node = UFF label - N; "
                           "write_uff writes N = 1): UFF labels are not model node numbers")
        if match:
            if getattr(model, "points", None) is None:
                raise BadInput("[data] match_model: the model has no node coordinates; give node_offset instead")
            t["model"] = model
        else:
            t["node_offset"] = offset          # the reader applies it (model node = UFF label - N)
    if "dofs_file" in t:
        t["dofs_file"] = _path(base, t["dofs_file"], "[data] dofs_file")
    reader = {"csv": ModalData.from_csv, "uff": ModalData.from_uff, "mat": ModalData.from_mat}[kind]
    try:
        data = reader(path, **t)
    except (ValueError, KeyError, IndexError) as e:
        raise BadInput(f"[data] {kind}: {e}") from e
    if kind == "uff" and not match:
        import numpy as np
        if any(isinstance(d, tuple) and d[0] < 0 for d in data.dofs):
            raise BadInput(f"[data] node_offset: {offset} makes a node negative (smallest model node "
                           f"{min(d[0] for d in data.dofs if isinstance(d, tuple))})")
        # UFF pads unmeasured directions with zeros (uz of a planar model): drop those the model lacks
        try:
            names = {lab[1] for lab in model.dof_labels() if isinstance(lab, tuple)}
        except Exception:  # noqa: BLE001 - a model without labels: keep every row
            names = set()
        if names:
            extra = [j for j, d in enumerate(data.dofs) if isinstance(d, tuple) and d[1] not in names]
            bad = [data.dofs[j] for j in extra if np.any(data.shapes[j] != 0)]
            if bad:
                raise BadInput(f"[data] uff: nonzero data for DOF the model does not have: {bad[:3]}")
            if extra:
                data = data.select_dofs([j for j in range(len(data.dofs)) if j not in set(extra)])
    if modes is not None:
        bad = [m for m in modes if m >= data.n_modes]
        if bad:
            raise BadInput(f"[data] modes: {bad} not in the file, which has {data.n_modes} modes "
                           f"(0-based positions 0..{data.n_modes - 1})")
        data = data.select(modes)
    return data


def _dof_map(value):
    """TOML form of a dof_map: a list (index -> label) of [node, "dof"] pairs or ints."""
    if not isinstance(value, list):
        raise _Bad("must be a list of [node, dof_name] pairs or ints (0-based index -> label)")
    out = []
    for k, v in enumerate(value):
        if _is_int(v) and v >= 0:
            out.append(v)
        elif isinstance(v, list) and len(v) == 2 and _is_int(v[0]) and v[0] >= 0 and isinstance(v[1], str):
            out.append((v[0], v[1]))
        else:
            raise _Bad(f"entry {k + 1}: must be [node, dof_name] or a DOF index, got {_show(v)}")
    return out


def update_options(table: dict) -> dict:
    """The checked keyword arguments of :func:`skfem_update.update` from an ``[update]`` table."""
    import dataclasses

    from .problem import OPTIONS

    opts = _check_table(table, _UPDATE, "[update]", required=("parameters",))
    method_keys = {f.name for c in OPTIONS.values() for f in dataclasses.fields(c)}
    given = {k: opts.pop(k) for k in list(opts) if k in method_keys}
    if given:
        opts["options"] = given
    w = opts.get("weights")
    if isinstance(w, list):
        import numpy as np
        opts["weights"] = np.asarray(w, dtype=float)
    return opts


def _check_against(opts: dict, model, data):
    """Checks that need the model and data: parameter names, bounds keys, weights per mode."""
    names = list(getattr(model, "parameters", {}) or {})
    for p in opts.get("parameters", []):
        if names and p not in names:
            raise BadInput(f"[update] parameters: the model has no parameter {p!r} (it has {', '.join(names)})")
    b = opts.get("bounds")
    if isinstance(b, dict):
        for k in b:
            if k not in opts["parameters"]:
                raise BadInput(f"[update] bounds: {k!r} is not one of the updated parameters "
                               f"({', '.join(opts['parameters'])})")
    w = opts.get("weights")
    if w is not None and not isinstance(w, str) and len(w) != data.n_modes:
        raise BadInput(f"[update] weights: {len(w)} weights for {data.n_modes} measured modes")


def _load_case(case: Path, need_update: bool):
    case = Path(case)
    cfg = _load_toml(case)
    if not isinstance(cfg, dict):
        raise BadInput(f"{case.name}: not a table")
    unknown = sorted(set(cfg) - set(_TOP))
    if unknown:
        raise BadInput(f"{case.name} {unknown[0]}: unknown key or table (allowed: {', '.join(sorted(_TOP))})")
    if "title" in cfg:
        _check_table({"title": cfg["title"]}, {"title": _str}, case.name)
    for key in ("model", "data") + (("update",) if need_update else ()):
        if key not in cfg:
            raise BadInput(f"[{key}]: missing table in {case.name}")
    base = case.resolve().parent
    opts = update_options(cfg["update"]) if "update" in cfg else None
    dopts = _check_table(cfg.get("discover", {}), _DISCOVER, "[discover]")
    model = load_model(cfg["model"], base)
    log.info("model: %d DOF, %d elements", model.ndofs, model.nelements)
    data = load_data(cfg["data"], base, model)
    log.info("data: %d modes at %d DOF", data.n_modes, len(data.dofs))
    try:
        data.resolve(model)  # sensors not in the model: bad input, before the (long) run
    except (ValueError, KeyError, IndexError) as e:
        raise BadInput(f"[data] {next(k for k in _DATA_READERS if k in cfg['data'])}: sensors: {e}") from e
    if opts is not None:
        _check_against(opts, model, data)
    return cfg, model, data, opts, dopts


def _check_out(out) -> Path:
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise BadInput(f"--out: {out} is a file, not a folder")
    return out


def run_case(case: Path, out: Path, progress: bool = False, overwrite: bool = False) -> Path:
    """Run a TOML case file; returns the report folder (``overwrite``: see :func:`skfem_update.report`)."""
    import skfem_update as su
    out = _check_out(out)
    cfg, model, data, opts, _ = _load_case(case, need_update=True)
    t = time.perf_counter()
    try:
        result = su.update(model, data, progress=progress, **opts)
    except ValueError as e:
        raise BadInput(f"[update]: {e}") from e
    log.info("update: %s after %d iterations (%.1f s)", "converged" if result.converged else "not converged",
             result.iterations, time.perf_counter() - t)
    return su.report(result, out, title=cfg.get("title"), overwrite=overwrite)


def discover_case(case: Path, out: Path, progress: bool = False, overwrite: bool = False) -> Path:
    """Find the effect the model of a TOML case file misses (:func:`skfem_update.discover`) and
    write its report; the ``[discover]`` table (optional) holds discover's options. An
    ``[update]`` table is checked but not used."""
    import skfem_update as su
    out = _check_out(out)
    cfg, model, data, opts, dopts = _load_case(case, need_update=False)
    if opts is not None:
        log.info("[update] is not used by discover (its options are checked only)")
    t = time.perf_counter()
    try:
        rep = su.discover(model, data, **dopts)
    except ValueError as e:
        raise BadInput(f"[discover]: {e}") from e
    log.info("discover: %s (%.1f s)", rep.summary().get("effect"), time.perf_counter() - t)
    return su.report(rep, out, title=cfg.get("title") or "Missing-effect discovery", overwrite=overwrite)


def _examples_dir() -> Path:
    import skfem_update
    return Path(skfem_update.__file__).resolve().parents[1] / "examples"


def _load_example(name: str):
    path = _examples_dir() / f"paper_{name}.py"
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: the paper examples ship with the source checkout (examples/)")
    spec = importlib.util.spec_from_file_location(f"skfem_update_paper_{name}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def run_paper(out: Path, only=PAPER, studies: bool = False, progress: bool = False, quiet: bool = False) -> dict:
    """Run the paper examples into ``out/paper_<name>``; returns {name: summary}, also written to
    ``out/paper_summary.json``, with a page linking the examples' reports and their key numbers in
    ``out/index.html``. The examples' own printing (JSON lines, also in their files) is not shown:
    a short table of the key numbers is printed instead (unless ``quiet``)."""
    import contextlib
    import io
    import threading
    from .reporting.report import paper_index, paper_rows
    out = _check_out(out)
    out.mkdir(parents=True, exist_ok=True)
    bar = None
    stop = threading.Event()
    if progress:
        try:
            from tqdm.auto import tqdm
            bar = tqdm(total=len(only), desc="paper examples", unit="example", file=sys.stderr)

            def tick():                       # keep the elapsed time moving during a long example
                while not stop.wait(1.0):
                    bar.refresh()
            threading.Thread(target=tick, daemon=True).start()
        except ImportError:
            bar = None
    summaries = {}
    try:
        for name in only:
            mod = _load_example(name)
            kw = {}
            if name == "va":
                kw["study"] = studies
            elif name == "vd":
                kw["robustness"] = studies
            t = time.perf_counter()
            if bar is not None:
                bar.set_postfix_str(f"running {name}")
            else:
                log.info("paper %s ...", name)
            with contextlib.redirect_stdout(io.StringIO()):
                summaries[name] = mod.main(out / f"paper_{name}", **kw)
            if bar is not None:
                bar.update(1)
            else:
                log.info("paper %s done in %.1f s -> %s", name, time.perf_counter() - t, out / f"paper_{name}")
    finally:
        stop.set()
        if bar is not None:
            bar.close()
    (out / "paper_summary.json").write_text(json.dumps(summaries, indent=2, default=str))
    paper_index(out, summaries)
    if not quiet:
        print(_table(paper_rows(out, summaries)))
    return summaries


def _table(rows) -> str:
    """Plain-text table of :func:`skfem_update.report.paper_rows` rows."""
    head = ("example", "run", "result", "max |f err| before -> after", "iter", "time")
    body = [(r["example"], r["run"], r["result"], r["frequency_error"], r["iterations"], r["seconds"])
            for r in rows]
    widths = [max(len(str(x)) for x in col) for col in zip(head, *body)]
    line = lambda cells: "  ".join(str(c).ljust(w) for c, w in zip(cells, widths)).rstrip()
    return "\n".join([line(head), line("-" * w for w in widths)] + [line(b) for b in body])


def _parse_only(text: str):
    names = [s.strip().lower().removeprefix("paper_") for s in text.split(",") if s.strip()]
    bad = [n for n in names if n not in PAPER]
    if bad or not names:
        raise BadInput(f"--only: unknown example(s) {', '.join(bad) or '(none given)'}; choose from {','.join(PAPER)}")
    return names


def _parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    g = common.add_mutually_exclusive_group()
    g.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only")
    g.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    p = argparse.ArgumentParser(prog="skfem-update", description="FE model updating from measured modal data "
                                "(SB-EBE, Farhat & Hemez 1993).")
    sub = p.add_subparsers(dest="command", required=True)
    pp = sub.add_parser("paper", parents=[common], help="run the paper's examples (Sec. V)")
    pp.add_argument("--out", required=True, type=Path, help="output folder (one subfolder per example)")
    pp.add_argument("--only", default=",".join(PAPER), help="comma-separated subset of va,vb,vc,vd")
    pp.add_argument("--studies", action="store_true", help="also run the sensor-draw / robustness studies")
    pr = sub.add_parser("run", parents=[common], help="run a TOML case file")
    pr.add_argument("case", type=Path, help="case file (.toml)")
    pr.add_argument("--out", required=True, type=Path, help="report folder")
    pr.add_argument("--overwrite", action="store_true", help="replace files in --out that no earlier report wrote")
    pd = sub.add_parser("discover", parents=[common], help="find a missing effect for a TOML case file")
    pd.add_argument("case", type=Path, help="case file (.toml), same format as for run")
    pd.add_argument("--out", required=True, type=Path, help="report folder")
    pd.add_argument("--overwrite", action="store_true", help="replace files in --out that no earlier report wrote")
    return p


def main(argv=None) -> int:
    """Entry point; returns the exit code (0 done, 1 failed, 2 bad input)."""
    try:
        args = _parser().parse_args(argv)
    except SystemExit as e:  # argparse: --help (0) or usage error (2, message already printed)
        return int(e.code or 0)
    quiet, verbose = getattr(args, "quiet", False), getattr(args, "verbose", False)
    level = logging.WARNING if quiet else logging.DEBUG if verbose else logging.INFO
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(levelname)s: %(message)s"))
    root = logging.getLogger("skfem_update")
    root.addHandler(handler)
    old_level = root.level
    root.setLevel(level)
    progress = bool(getattr(sys.stderr, "isatty", lambda: False)()) and not quiet
    try:
        if args.command in ("run", "discover"):
            fn = run_case if args.command == "run" else discover_case
            where = fn(args.case, args.out, progress=progress, overwrite=args.overwrite)
            log.info("report: %s", Path(where) / "index.html")
        else:
            run_paper(args.out, _parse_only(args.only), studies=args.studies, progress=progress, quiet=quiet)
            log.info("reports: %s; summaries: %s", Path(args.out) / "index.html",
                     Path(args.out) / "paper_summary.json")
        return 0
    except (BadInput, ValueError, FileNotFoundError, NotADirectoryError, PermissionError,
            FileExistsError) as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        if isinstance(e, FileExistsError):
            msg = msg.replace("pass overwrite=True", "pass --overwrite (run, discover)")
        print(f"skfem-update: error: {msg}", file=sys.stderr)
        return 2
    except Exception as e:  # noqa: BLE001 - any failure of the run
        if verbose:
            import traceback
            traceback.print_exc()
        print(f"skfem-update: failed: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    finally:
        root.removeHandler(handler)
        root.setLevel(old_level)


if __name__ == "__main__":
    raise SystemExit(main())
