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
    (:func:`skfem_update.report`) into ``DIR``. ``CASE.toml`` may be a folder holding exactly one
    ``.toml`` file (none or several: exit 2, naming what it holds). Files in ``DIR`` that no earlier report wrote
    are not replaced without ``--overwrite``.

``skfem-update discover CASE.toml --out DIR [--overwrite]``
    Find the effect the case's model is missing (:func:`skfem_update.discover`) and write its
    report into ``DIR``. Same case-file format; ``[update]`` is optional (checked, not used),
    discover's options go in an optional ``[discover]`` table.

Common options: ``--quiet`` (warnings and errors only), ``--verbose`` (debug logging and tracebacks).
Progress bars (tqdm) are shown only when stderr is a terminal.

Report folders: a report is written into a temporary folder beside ``DIR`` and replaces ``DIR`` as a
whole only when complete (:mod:`skfem_update.outdir`); ``DIR`` is locked for the whole run, so a
second run into it is refused at once (exit 2, naming the running process). An interrupt or a
full disk leaves the previous report (or none) in ``DIR``, and says which.

Exit codes: 0 done; 1 the run failed (a solver error, a report that could not be written such
as a full disk; the previous report is kept); 2 bad input (missing file, malformed TOML, unknown
key, a value of the wrong type or out of range, ``--out`` a file, a mount point or the current
directory, holding files no report wrote, or being written by another run); 130 interrupted
(SIGINT, Ctrl-C); 143 terminated (SIGTERM). Every error is one line on stderr,
``skfem-update: error: ...`` (``--verbose`` adds the traceback).

Case file format
----------------
TOML; relative paths are relative to the case file. The schema (:data:`SCHEMA`, checked as a
whole by :func:`validate_case` before any file it names is read) is documented key by key in
``docs/case-files.md``. Every key is checked (type and range); unknown keys and unknown effect
kinds are errors. In short::

    title = "Damaged truss"                  # optional, report title

    [model]                                  # a skeletal mesh (read_skeletal) ...
    mesh = "../meshes/truss_10bay.vtu"
    kind = "truss2d"                         # optional: truss2d | frame2d | frame3d
    # ... or matrices = "model.npz" with stiffness = ["K1", "K2"] (ParametricModel.from_matrices)

    [data]                                   # exactly one of csv / uff / mat
    csv = "case_truss_data.csv"

    [update]                                 # options of skfem_update.update (required for run)
    parameters = ["E"]
    method = "greedy"                        # auto | regions | sbebe | greedy | modal | modal-greedy
    max_seconds = 600                        # optional time limit (best result so far)

    [discover]                               # optional options of skfem_update.discover
    kinds = ["support_spring", "added_mass"]
    max_seconds = 600

Matrices in a ``.mat`` file are read with :func:`scipy.io.loadmat` (sparse kept), in an
``.npz`` with :func:`numpy.load` (dense arrays) or :func:`scipy.sparse.load_npz` (one sparse matrix).
"""
from __future__ import annotations

import argparse
import importlib.util
import logging
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .data.modal import ModalData
    from .model.parametric import ParametricModel

__all__ = [
    "PAPER",
    "SCHEMA",
    "BadInput",
    "discover_case",
    "load_data",
    "load_model",
    "main",
    "run_case",
    "run_paper",
    "update_options",
    "validate_case",
]

log = logging.getLogger("skfem_update.cli")

PAPER = ("va", "vb", "vc", "vd")

_DATA_READERS = ("csv", "uff", "mat")
def _methods() -> tuple:
    """The update methods a case file may name: :data:`skfem_update.updating.METHODS`."""
    from .updating import METHODS
    return METHODS


def _kinds() -> tuple:
    """The effect kinds :func:`skfem_update.discover` knows (:data:`skfem_update.EFFECT_KINDS`)."""
    from .discovery import EFFECT_KINDS
    return tuple(EFFECT_KINDS)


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


def _method(v):
    return _choice(*_methods())(v)


def _kind(v):
    v = _str(v)
    kinds = _kinds()
    if v not in kinds:
        raise _Bad(f"unknown effect kind {v!r} (allowed: {', '.join(kinds)})")
    return v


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
            "complexity_warning": _num(lo=0.0), "dataset": _choice(55, 2414)},
    "mat": {"mat": _path_str, "modes": _MODES, "frequencies": _str, "eigenvalues": _str, "shapes": _str,
            "dofs": lambda v: v if isinstance(v, str) else _list(lambda x: x if isinstance(x, str) else _int(lo=0)(x),
                                                                 unique=True, what="DOF indices or labels")(v),
            "frequency_unit": _choice("Hz", "rad/s"),
            "one_based": _bool, "dof_map": lambda v: _dof_map(v), "frequency_std": _str, "eigenvalue_std": _str,
            "shape_std": _str, "dofs_file": _path_str, "names": _list(_str, what="mode names"),
            "complexity_warning": _num(lo=0.0)},
}
_UPDATE = {"parameters": _str_list, "mass": _bool, "method": _method, "zoom": _bool,
           "max_iter": _int(lo=1), "bounds": _bounds, "weights": _weights, "projection": _bool,
           "shrink": _num(lo=0.0, hi=1.0, lo_open=True), "rcond": _num(lo=0.0, hi=1.0, lo_open=True),
           "tol": _num(lo=0.0, lo_open=True), "max_step": _num(lo=0.0, lo_open=True), "max_terms": _int(lo=1),
           "shape_weight": _num(lo=0.0, lo_open=True), "probe_bounds": _bool, "max_seconds": _num(lo=0.0, lo_open=True)}
_DISCOVER = {"kinds": _list(_kind, unique=True, what="effect kinds"), "n_locations": _int(lo=1),
             "frequency_tol": _num(lo=0.0, lo_open=True), "shape_tol": _num(lo=0.0, lo_open=True),
             "confidence": _num(lo=0.0, hi=1.0, lo_open=True, hi_open=True), "min_evidence": _num(lo=0.0),
             "max_iter": _int(lo=1), "max_effects": _int(lo=1), "n_runner_up": _int(lo=0),
             "units": lambda v: _units(v), "max_seconds": _num(lo=0.0, lo_open=True)}

#: The whole case-file schema, one table per entry (``docs/case-files.md`` documents exactly these keys):
#: "model" is a mesh or a matrix model, "data" one of the readers.
SCHEMA = {"": _TOP, "model (mesh)": _MESH, "model (matrices)": _MATRICES, "data (csv)": _DATA["csv"],
          "data (uff)": _DATA["uff"], "data (mat)": _DATA["mat"], "update": _UPDATE, "discover": _DISCOVER}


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
    """Every array of a .npz or .mat file (:func:`skfem_update.data.io.read_arrays`: a file that is not
    what its suffix says is named)."""
    from .data.io import read_arrays

    if path.suffix.lower() not in (".mat", ".npz"):
        raise BadInput(f"[model] matrices: must be a .mat or .npz file, got {path.name}")
    return read_arrays(path)


# ------------------------------------------------------------------ the one validator
def _model_table(table) -> tuple:
    """("mesh" | "matrices", checked [model] table)."""
    if not isinstance(table, dict):
        raise BadInput(f"[model] must be a table, got {_show(table)}")
    if "mesh" in table and "matrices" in table:
        raise BadInput("[model] mesh: give mesh or matrices, not both")
    if "mesh" in table:
        return "mesh", _check_table(table, _MESH, "[model]")
    if "matrices" in table:
        t = _check_table(table, _MATRICES, "[model]", required=("stiffness",))
        for key, parts in (("names", "stiffness"), ("mass_names", "mass_parts")):
            if key in t and len(t[key]) != len(t.get(parts, [])):
                raise BadInput(f"[model] {key}: {len(t[key])} names for {len(t.get(parts, []))} {parts}")
        return "matrices", t
    unknown = sorted(set(table) - set(_MESH) - set(_MATRICES))
    if unknown:
        raise BadInput(f"[model] {unknown[0]}: unknown key (allowed: {', '.join(sorted(_MESH))} for a mesh; "
                       f"{', '.join(sorted(_MATRICES))} for matrices)")
    raise BadInput("[model] mesh: required (or matrices = \"...\" for a matrix model)")


def _data_table(table) -> tuple:
    """("csv" | "uff" | "mat", checked [data] table); the UFF node rule checked too."""
    if not isinstance(table, dict):
        raise BadInput(f"[data] must be a table, got {_show(table)}")
    given = [k for k in _DATA_READERS if k in table]
    if len(given) != 1:
        unknown = sorted(set(table) - set().union(*_DATA.values()))
        if unknown and not given:
            raise BadInput(f"[data] {unknown[0]}: unknown key (give one of {', '.join(_DATA_READERS)} and its "
                           "options)")
        raise BadInput(f"[data] {'/'.join(given) if given else 'csv'}: give exactly one of "
                       f"{', '.join(_DATA_READERS)} (got {', '.join(given) if given else 'none'})")
    kind = given[0]
    t = _check_table(table, _DATA[kind], "[data]")
    if kind == "uff":
        offset = t.get("node_offset")
        match = t.get("match_model", offset is None)
        if match and offset is not None:
            raise BadInput("[data] node_offset: give match_model = true (nodes matched by coordinates) "
                           "or node_offset, not both")
        if not match and offset is None:
            raise BadInput("[data] match_model: false needs node_offset = N (model node = UFF label - N; "
                           "write_uff writes N = 1): UFF labels are not model node numbers")
    return kind, t


def update_options(table: dict) -> dict:
    """The checked keyword arguments of :func:`skfem_update.update` from an ``[update]`` table."""
    opts = _check_table(table, _UPDATE, "[update]", required=("parameters",))
    b = opts.get("bounds")
    if isinstance(b, dict):
        for k in b:
            if k not in opts["parameters"]:
                raise BadInput(f"[update] bounds: {k!r} is not one of the updated parameters "
                               f"({', '.join(opts['parameters'])})")
    w = opts.get("weights")
    if isinstance(w, list):
        import numpy as np
        opts["weights"] = np.asarray(w, dtype=float)
    return _method_options(opts)


def _method_options(opts: dict) -> dict:
    """The [update] keys that only one method reads, moved into ``options``
    (:mod:`skfem_update.problem`)."""
    import dataclasses

    from .problem import OPTIONS

    method_keys = {f.name for c in OPTIONS.values() for f in dataclasses.fields(c)}
    given = {k: opts.pop(k) for k in list(opts) if k in method_keys}
    if given:
        opts["options"] = given
    return opts


def validate_case(cfg: dict[str, Any], name: str = "case file", need_update: bool = True) -> dict[str, Any]:
    """Check a parsed case file against :data:`SCHEMA` (documented in ``docs/case-files.md``) before
    any file it names is read.

    Every table and key is checked: unknown keys, wrong types and out-of-range values are
    :class:`BadInput` errors naming the key and what is allowed. Returns ``{"title", "model":
    (variant, table), "data": (reader, table), "update": options or None, "discover": options}``.
    """
    if not isinstance(cfg, dict):
        raise BadInput(f"{name}: not a table")
    unknown = sorted(set(cfg) - set(_TOP))
    if unknown:
        raise BadInput(f"{name} {unknown[0]}: unknown key or table (allowed: {', '.join(sorted(_TOP))})")
    if "title" in cfg:
        _check_table({"title": cfg["title"]}, {"title": _str}, name)
    for key in ("model", "data") + (("update",) if need_update else ()):
        if key not in cfg:
            raise BadInput(f"[{key}]: missing table in {name}")
    return {"title": cfg.get("title"), "model": _model_table(cfg["model"]), "data": _data_table(cfg["data"]),
            "update": update_options(cfg["update"]) if "update" in cfg else None,
            "discover": _check_table(cfg.get("discover", {}), _DISCOVER, "[discover]")}


# ------------------------------------------------------------------ model and data
def load_model(table: dict[str, Any], base: Path) -> ParametricModel:
    """The model of a case file's ``[model]`` table (checked against the schema first)."""
    import skfem_update as su
    variant, t = _model_table(table)
    if variant == "mesh":
        kw = {k: t[k] for k in ("kind", "mass", "fixed") if k in t}
        path = _path(base, t["mesh"], "[model] mesh")
        try:
            return su.read_skeletal(path, **kw)
        except (ValueError, KeyError, IndexError) as e:
            raise BadInput(f"[model] mesh: {e}") from e
        except SystemExit as e:           # meshio ends with sys.exit on some corrupt files
            raise BadInput(f"[model] mesh: {path.name} could not be read (the mesh reader exited with "
                           f"code {e.code})") from None
    arrays = _load_arrays(_path(base, t["matrices"], "[model] matrices"))

    def get(name, key):
        if name not in arrays:
            raise BadInput(f"[model] {key}: no variable {name!r} in {t['matrices']} "
                           f"(variables: {', '.join(sorted(arrays))})")
        return arrays[name]

    try:
        return su.ParametricModel.from_matrices(
            [get(n, "stiffness") for n in t["stiffness"]],
            mass=get(t["mass_matrix"], "mass_matrix") if "mass_matrix" in t else None,
            mass_parts=[get(n, "mass_parts") for n in t.get("mass_parts", [])] or None,
            names=t.get("names"), mass_names=t.get("mass_names"),
            fixed_dofs=t.get("fixed_dofs"), K0=get(t["K0"], "K0") if "K0" in t else None)
    except (ValueError, IndexError) as e:
        raise BadInput(f"[model] matrices: {e}") from e


def load_data(table: dict[str, Any], base: Path, model: ParametricModel) -> ModalData:
    """The measured data of a case file's ``[data]`` table.

    UFF node labels are usually 1-based (``write_uff`` writes model node + 1), the model's
    nodes 0-based: reading the labels as model nodes would move every sensor by one node. So
    a ``uff`` entry matches nodes by coordinates (``match_model = true``, the default) unless
    ``node_offset = N`` says how labels relate to model nodes (model node = label - N);
    ``match_model = false`` without ``node_offset`` is refused.
    """
    from skfem_update import ModalData
    kind, t = _data_table(table)
    t = dict(t)
    path = _path(base, t.pop(kind), f"[data] {kind}")
    modes = t.pop("modes", None)
    offset = t.pop("node_offset", None)
    match = t.pop("match_model", offset is None) if kind == "uff" else False
    if kind == "uff":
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
        data = _uff_rows(data, model, offset)
    if modes is not None:
        bad = [m for m in modes if m >= data.n_modes]
        if bad:
            raise BadInput(f"[data] modes: {bad} not in the file, which has {data.n_modes} modes "
                           f"(0-based positions 0..{data.n_modes - 1})")
        data = data.select(modes)
    return data


def _uff_rows(data, model, offset):
    """UFF data read with a node offset: no negative node, zero-padded DOF the model lacks dropped."""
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
        if bad and names == {"u"}:
            raise BadInput(f"[data] uff: nonzero data for DOF the model does not have: {bad[:3]}; a model built from "
                           "matrices labels its DOF (index, \"u\"), which UFF node directions do not name: give the "
                           "data as mat (dofs = matrix indices) or csv, or map them in Python "
                           "(ModalData.from_uff(path, dof_map={(uff_node, direction): index}))")
        if bad:
            raise BadInput(f"[data] uff: nonzero data for DOF the model does not have: {bad[:3]}")
        if extra:
            data = data.select_dofs([j for j in range(len(data.dofs)) if j not in set(extra)])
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


def _check_against(opts: dict, model, data):
    """Checks that need the model and data: parameter names, weights per mode."""
    names = list(getattr(model, "parameters", {}) or {})
    for p in opts.get("parameters", []):
        if names and p not in names:
            raise BadInput(f"[update] parameters: the model has no parameter {p!r} (it has {', '.join(names)})")
    w = opts.get("weights")
    if w is not None and not isinstance(w, str) and len(w) != data.n_modes:
        raise BadInput(f"[update] weights: {len(w)} weights for {data.n_modes} measured modes")


def _case_file(case: Path) -> Path:
    """The case file itself, or the one ``.toml`` file of a case folder (a folder holding none or
    several is bad input naming what it holds)."""
    if not case.is_dir():
        return case
    found = sorted(case.glob("*.toml"))
    if len(found) == 1:
        log.info("case folder %s: case file %s", case, found[0].name)
        return found[0]
    if not found:
        raise BadInput(f"{case} is a folder, not a case file, and holds no .toml case file: give the case file "
                       "(CASE.toml, see docs/case-files.md)")
    raise BadInput(f"{case} is a folder holding {len(found)} case files ({', '.join(f.name for f in found)}): "
                   "give one of them")


def _load_case(case: Path, need_update: bool):
    case = _case_file(Path(case))
    raw = _load_toml(case)
    checked = validate_case(raw, case.name, need_update)
    cfg = {k: v for k, v in (("title", checked["title"]),) if v is not None}
    base = case.resolve().parent
    model = load_model(raw["model"], base)
    log.info("model: %d DOF, %d elements", model.ndofs, model.nelements)
    data = load_data(raw["data"], base, model)
    log.info("data: %d modes at %d DOF", data.n_modes, len(data.dofs))
    try:
        data.resolve(model)  # sensors not in the model: bad input, before the (long) run
    except (ValueError, KeyError, IndexError) as e:
        raise BadInput(f"[data] {checked['data'][0]}: sensors: {e}") from e
    opts = checked["update"]
    if opts is not None:
        _check_against(opts, model, data)
    return cfg, model, data, opts, checked["discover"]


def _time_limit(fn, opts: dict, table: str) -> dict:
    """``max_seconds`` passed on only when given, and only to a function that takes it."""
    import inspect
    if "max_seconds" not in opts:
        return opts
    try:
        params = inspect.signature(getattr(fn, "__wrapped__", fn)).parameters
    except (TypeError, ValueError):
        return opts
    if "max_seconds" not in params and not any(p.kind is p.VAR_KEYWORD for p in params.values()):
        raise BadInput(f"[{table}] max_seconds: this version of skfem_update.{table} has no time limit "
                       "(no max_seconds argument); remove the key")
    return opts


def _check_out(out, overwrite: bool = False) -> Path:
    """The report folder checked before the run (a file, a mount point, foreign files: exit 2)."""
    from .reporting.report import check_out_dir
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise BadInput(f"--out: {out} is a file, not a folder")
    try:
        check_out_dir(out, overwrite=overwrite)
    except ValueError as e:
        raise BadInput(f"--out: {e}") from e
    return out


def run_case(case: Path, out: Path, progress: bool = False, overwrite: bool = False) -> Path:
    """Run a TOML case file; returns the report folder (``overwrite``: see :func:`skfem_update.report`).

    The report folder is locked for the whole run (a second run into it is refused at once) and
    checked before the update starts."""
    import skfem_update as su

    from .reporting.outdir import folder_lock
    out = _check_out(out, overwrite)
    with folder_lock(out):
        _check_out(out, overwrite)
        cfg, model, data, opts, _ = _load_case(case, need_update=True)
        opts = _time_limit(su.update, opts, "update")
        t = time.perf_counter()
        try:
            result = su.update(model, data, progress=progress, **opts)
        except ValueError as e:
            raise BadInput(f"[update]: {e}") from e
        log.info("update: %s after %d iterations (%.1f s): %s", result.status, result.iterations,
                 time.perf_counter() - t, result.status_reason)
        return su.report(result, out, title=cfg.get("title"), overwrite=overwrite)


def discover_case(case: Path, out: Path, progress: bool = False, overwrite: bool = False) -> Path:
    """Find the effect the model of a TOML case file misses (:func:`skfem_update.discover`) and
    write its report; the ``[discover]`` table (optional) holds discover's options. An
    ``[update]`` table is checked but not used."""
    import skfem_update as su

    from .reporting.outdir import folder_lock
    out = _check_out(out, overwrite)
    with folder_lock(out):
        _check_out(out, overwrite)
        cfg, model, data, opts, dopts = _load_case(case, need_update=False)
        if opts is not None:
            log.info("[update] is not used by discover (its options are checked only)")
        dopts = _time_limit(su.discover, dopts, "discover")
        t = time.perf_counter()
        try:
            rep = su.discover(model, data, **dopts)
        except ValueError as e:
            raise BadInput(f"[discover]: {e}") from e
        log.info("discover: %s (%.1f s)", rep.summary().get("effect"), time.perf_counter() - t)
        return su.report(rep, out, title=cfg.get("title") or "Missing-effect discovery", overwrite=overwrite)


def _examples_dir() -> Path:
    """The example scripts: package data of ``skfem_update.gallery.examples`` (the repository's
    ``examples/`` folder, installed with the wheel), else the source checkout's folder."""
    from importlib import resources

    try:
        p = Path(str(resources.files("skfem_update.gallery.examples")))
        if (p / "paper_va.py").is_file():
            return p
    except ModuleNotFoundError:
        pass
    import skfem_update
    return Path(skfem_update.__file__).resolve().parents[1] / "examples"


def _load_example(name: str):
    path = _examples_dir() / f"paper_{name}.py"
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: the paper examples are installed with the package "
                                "(skfem_update.gallery.examples) or read from the checkout's examples/")
    spec = importlib.util.spec_from_file_location(f"skfem_update_paper_{name}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def run_paper(out: Path, only: Sequence[str] = PAPER, studies: bool = False, progress: bool = False,
              quiet: bool = False) -> dict[str, dict]:
    """Run the paper examples into ``out/paper_<name>``; returns {name: summary}, also written to
    ``out/paper_summary.json``, with a page linking the examples' reports and their key numbers in
    ``out/index.html``. The examples' own printing (JSON lines, also in their files) is not shown:
    a short table of the key numbers is printed instead (unless ``quiet``). ``out`` is locked for
    the run (a second ``paper`` run into it is refused); each example's report is atomic."""
    from .reporting.outdir import folder_lock, write_atomic
    from .reporting.report import paper_index, paper_rows, strict_json
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise BadInput(f"--out: {out} is a file, not a folder")
    with folder_lock(out):
        out.mkdir(parents=True, exist_ok=True)
        summaries = _paper_examples(out, only, studies, progress)
        write_atomic(out / "paper_summary.json", strict_json(summaries))
        paper_index(out, summaries)
    if not quiet:
        print(_table(paper_rows(out, summaries)))
    return summaries


def _paper_examples(out: Path, only, studies: bool, progress: bool) -> dict:
    """{name: summary} of the paper examples run into ``out/paper_<name>`` (a progress bar on a terminal)."""
    import contextlib
    import io
    import threading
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
            kw = {"study": studies} if name == "va" else {"robustness": studies} if name == "vd" else {}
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
    pr.add_argument("case", type=Path, help="case file (.toml), or a folder holding exactly one")
    pr.add_argument("--out", required=True, type=Path, help="report folder")
    pr.add_argument("--overwrite", action="store_true", help="replace files in --out that no earlier report wrote")
    pd = sub.add_parser("discover", parents=[common], help="find a missing effect for a TOML case file")
    pd.add_argument("case", type=Path, help="case file (.toml) or its folder, same format as for run")
    pd.add_argument("--out", required=True, type=Path, help="report folder")
    pd.add_argument("--overwrite", action="store_true", help="replace files in --out that no earlier report wrote")
    return p


class _Terminated(KeyboardInterrupt):
    """SIGTERM, handled like SIGINT (exit code 143)."""


def _on_sigterm(signum, frame):
    raise _Terminated()


def _interrupted(args) -> str:
    """The one line said on an interrupt: what the report folder holds now."""
    out = getattr(args, "out", None)
    if out is None:
        return "interrupted"
    from .reporting.outdir import verify_report
    rep = verify_report(out)
    if args.command == "paper":
        return f"interrupted; the paper reports written so far are complete (in {out})"
    if rep["run_id"] is None:
        return f"interrupted; no report was written ({out} holds none)"
    if rep["run_id"] == getattr(args, "_previous_run", None):
        return f"interrupted; {out} still holds the previous complete report (run {rep['run_id']})"
    return f"interrupted after the report was written: {out} holds this run's complete report (run {rep['run_id']})"


#: Exceptions that are the user's input or choice of folder (exit code 2).
def _input_errors():
    from .reporting.outdir import FolderBusyError
    return (BadInput, ValueError, FileNotFoundError, NotADirectoryError, IsADirectoryError, PermissionError,
            FileExistsError, FolderBusyError)


def _error_line(e: BaseException) -> str:
    """The first line of an exception's message (OSError: its message without "[Errno n]")."""
    msg = e.strerror if isinstance(e, OSError) and e.strerror and len(e.args) >= 2 else str(e)
    msg = msg.splitlines()[0] if msg else type(e).__name__
    if isinstance(e, OSError) and len(e.args) >= 2 and e.filename:
        msg = f"{msg}: {e.filename}"
    return msg


def _execute(args, progress: bool) -> int:
    if args.command in ("run", "discover"):
        from .reporting.outdir import verify_report
        args._previous_run = verify_report(args.out)["run_id"]
        fn = run_case if args.command == "run" else discover_case
        where = fn(args.case, args.out, progress=progress, overwrite=args.overwrite)
        log.info("report: %s", Path(where) / "index.html")
    else:
        run_paper(args.out, _parse_only(args.only), studies=args.studies, progress=progress, quiet=args.quiet)
        log.info("reports: %s; summaries: %s", Path(args.out) / "index.html", Path(args.out) / "paper_summary.json")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code: 0 done, 1 the run failed (including a report that could not
    be written: the previous one is kept), 2 bad input or an unusable ``--out``, 130 interrupted
    (SIGINT), 143 terminated (SIGTERM). Every error is one line ``skfem-update: error: ...``."""
    import signal
    import threading
    try:
        args = _parser().parse_args(argv)
    except SystemExit as e:  # argparse: --help (0) or usage error (2, message already printed)
        return int(e.code or 0)
    quiet, verbose = getattr(args, "quiet", False), getattr(args, "verbose", False)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(levelname)s: %(message)s"))
    root = logging.getLogger("skfem_update")
    root.addHandler(handler)
    old_level = root.level
    root.setLevel(logging.WARNING if quiet else logging.DEBUG if verbose else logging.INFO)
    main_thread = threading.current_thread() is threading.main_thread()
    old_term = signal.signal(signal.SIGTERM, _on_sigterm) if main_thread else None
    progress = bool(getattr(sys.stderr, "isatty", lambda: False)()) and not quiet
    try:
        return _execute(args, progress)
    except KeyboardInterrupt as e:
        print(f"skfem-update: {_interrupted(args)}", file=sys.stderr)
        return 143 if isinstance(e, _Terminated) else 130
    except BaseException as e:  # noqa: BLE001 - every error becomes one line and an exit code
        if isinstance(e, SystemExit) and e.code in (None, 0):
            return 0
        if verbose:
            import traceback
            traceback.print_exc()
        msg = _error_line(e)
        if isinstance(e, FileExistsError):
            msg = msg.replace("pass overwrite=True", "pass --overwrite (run, discover)")
        bad = isinstance(e, _input_errors())
        what = "" if bad or isinstance(e, OSError) else f"{type(e).__name__}: "
        if isinstance(e, SystemExit):
            what = f"a dependency ended the run (SystemExit {e.code}): "
        print(f"skfem-update: error: {what}{msg}", file=sys.stderr)
        return 2 if bad else 1
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, old_term)
        root.removeHandler(handler)
        root.setLevel(old_level)


if __name__ == "__main__":
    raise SystemExit(main())
