"""Universal files (UFF): mode shapes from datasets 15/2411 (nodes) and 55 (data at nodes).

Reading uses the strict parser of :mod:`skfem_update.io.uff_parse` (no dependency);
writing uses ``pyuff`` (optional: ``pip install skfem-update[uff]``). UFF components
1..6 of a node are ``ux, uy, uz, rx, ry, rz`` in global axes.

Measured and unmeasured components. Dataset 55 stores 3 (or 6) components per node, so
unmeasured directions of a measured node are padded with zeros. :func:`read_uff` leaves
out (by default) the components that are ``+0`` in every mode: they carry no
measurement. :func:`write_uff` writes a measured component that is zero in every mode as
``-0.0`` so that it reads back as measured, and marks its files (ID line 3
``skfem-update node_offset=<k>``) so that node labels and mode names read back exactly.
"""
from __future__ import annotations

import os
import re
import warnings
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from ..modal import ModalData
from ._common import build_modal_data, existing_file
from .complex import complex_to_real, warn_complexity
from .errors import DataFileError
from .uff_parse import Block, parse_nodes, parse_record55, read_blocks

__all__ = ["read_uff", "write_uff", "write_uff_shapes", "UffInfo"]

_DIR_NAMES = ("ux", "uy", "uz", "rx", "ry", "rz")
_MARK = re.compile(r"^skfem-update node_offset=(-?\d+)$")
_KINDS = {1: "static", 4: "transient", 5: "frequency response", 6: "buckling", 0: "unknown"}


def _pyuff(action: str = "read"):
    try:
        import pyuff
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError(f"pyuff is required to {action} UFF files; pip install skfem-update[uff]") from e
    return pyuff


@dataclass(frozen=True)
class UffInfo:
    """What :func:`read_uff` found besides the modal data (``return_info=True``).

    Attributes
    ----------
    node_coordinates : dict
        UFF node label -> (x, y, z) as written in the file (before ``length_scale``).
    node_map : dict
        UFF node label -> model node (when matched by coordinates or through ``dof_map``).
    rows : list of (int, int)
        ``(uff_node, direction)`` of each row of the returned shapes.
    skipped : list of (int, int)
        ``(uff_node, direction)`` rows left out: zero padding (``+0`` in every mode), or
        zero components the model does not have.
    complexity : dict or None
        :func:`mode_complexity` of complex shapes (None when the file holds real shapes).
    mode_numbers : list of int
        Mode number of each returned mode as written in the file.
    damping : ndarray
        Viscous damping ratio per mode (record 8 of analysis type 2, ``-Re(s)/|s|`` of the
        complex eigenvalue ``s`` for types 3 and 7).
    """

    node_coordinates: dict
    node_map: dict
    rows: list
    skipped: list
    complexity: dict | None
    mode_numbers: list
    damping: np.ndarray = field(default_factory=lambda: np.zeros(0))


# ------------------------------------------------------------------------------ reading steps
def _check_options(dof_map, model, zero_components, eigenvalue_unit):
    if zero_components not in ("keep", "drop"):
        raise ValueError(f"zero_components must be 'keep' or 'drop', got {zero_components!r}")
    if eigenvalue_unit not in ("rad/s", "Hz"):
        raise ValueError(f"eigenvalue_unit must be 'rad/s' or 'Hz', got {eigenvalue_unit!r}")
    if dof_map is not None and model is not None:
        raise ValueError("give either dof_map or model, not both")


def _node_coordinates(path, blocks) -> dict:
    """UFF node label -> (x, y, z) from every dataset 15 and 2411."""
    coords, where = {}, {}
    for b in blocks:
        if b.type not in (15, 2411):
            continue
        for lab, xyz, ln in parse_nodes(path, b):
            if lab in coords and not np.allclose(coords[lab], xyz, rtol=1e-6, atol=0.0):
                raise DataFileError(path, f"line {ln}", f"node {lab} is defined twice with different coordinates "
                                    f"{coords[lab]} (line {where[lab]}) and {xyz}")
            coords[lab], where[lab] = xyz, ln
    return coords


def _check_records(path, recs):
    """Analysis types, one node set for all records, no mode held twice."""
    for k, r in enumerate(recs):
        at = r["analysis_type"]
        if at not in (2, 3, 7):
            raise DataFileError(path, f"mode record {k} ({r['block'].where})", f"analysis type {at} "
                                f"({_KINDS.get(at, 'unsupported')}) is not a mode shape (types 2, 3, 7)")
        if len(r["ints"]) < 2 or len(r["reals"]) < (1 if at == 2 else 2):
            raise DataFileError(path, f"mode record {k} ({r['block'].where})", "records 7-8 lack the load case, "
                                "mode number or frequency / eigenvalue")
        nn = r["nodes"]
        if np.unique(nn).size != nn.size:
            vals, cnt = np.unique(nn, return_counts=True)
            raise DataFileError(path, f"mode record {k} ({r['block'].where})",
                                f"lists nodes {vals[cnt > 1].tolist()} more than once")
    first = recs[0]
    for k, r in enumerate(recs[1:], 1):
        a, b = set(first["nodes"].tolist()), set(r["nodes"].tolist())
        if a != b:
            raise DataFileError(path, f"mode record {k} ({r['block'].where})", f"has nodes {sorted(b)[:20]} but mode "
                                f"record 0 ({first['block'].where}) has {sorted(a)[:20]}: missing "
                                f"{sorted(a - b)[:20]}, extra {sorted(b - a)[:20]}")
        if r["n_per_node"] != first["n_per_node"] or r["data_type"] != first["data_type"]:
            raise DataFileError(path, f"mode record {k} ({r['block'].where})", f"holds {r['n_per_node']} values "
                                f"per node (data type {r['data_type']}), mode record 0 holds {first['n_per_node']} "
                                f"(data type {first['data_type']})")
    seen = {}
    for k, r in enumerate(recs):
        key = (r["ints"][0], r["ints"][1])
        if key in seen:
            j = seen[key]
            raise DataFileError(path, f"mode records {j} and {k} ({recs[j]['block'].where} and {r['block'].where})",
                                f"both hold mode {key[1]} of load case {key[0]} (a duplicated record?)")
        seen[key] = k


def _warn_lookalikes(path, blocks):
    """Warn about skipped datasets that parse as a dataset 55 (a damaged dataset number?)."""
    for b in blocks:
        if b.type in (15, 55, 2411):
            continue
        try:
            r = parse_record55(path, Block(55, b.first, b.last, b.lines))
        except DataFileError:
            continue
        if r["analysis_type"] in (2, 3, 7) and r["nodes"].size:
            warnings.warn(f"{path}: {b.where} has the layout of a dataset 55 (mode shape) but number {b.type}; "
                          "it is skipped", UserWarning, stacklevel=4)


def _mode_records(path, blocks, modes):
    """The parsed dataset 55 records, checked, and the selected ones."""
    _warn_lookalikes(path, blocks)
    recs = [parse_record55(path, b) for b in blocks if b.type == 55]
    if not recs:
        raise DataFileError(path, "", "no dataset 55 (mode shapes) found; datasets present: "
                            f"{sorted({b.type for b in blocks})}")
    _check_records(path, recs)
    if modes is None:
        return recs
    modes = [int(m) for m in modes]
    bad = [m for m in modes if not 0 <= m < len(recs)]
    if bad or not modes:
        raise ValueError(f"modes {bad or modes} not available: the file has {len(recs)} mode records "
                         f"(positions 0..{len(recs) - 1})")
    return [recs[m] for m in modes]


def _record_frequencies(recs, eigenvalue_unit):
    """Natural frequencies (Hz), viscous damping ratios and mode numbers of the records."""
    freqs, damping, numbers = [], [], []
    for r in recs:
        if r["analysis_type"] == 2:
            freqs.append(r["reals"][0])
            damping.append(r["reals"][2] if len(r["reals"]) > 2 else 0.0)
        else:
            s = complex(r["reals"][0], r["reals"][1])
            w = abs(s)
            freqs.append(w / (2 * np.pi) if eigenvalue_unit == "rad/s" else w)
            damping.append(-s.real / w if w > 0 else 0.0)
        numbers.append(int(r["ints"][1]))
    return np.asarray(freqs, dtype=float), np.asarray(damping, dtype=float), numbers


def _shape_matrix(path, recs, complexity_warning):
    """Rows ``(uff_node, direction)`` (nodes in file order), real shapes, padding and zero rows, complexity."""
    nodes = recs[0]["nodes"].tolist()
    nc = recs[0]["n_per_node"]
    order = [(lab, c) for lab in nodes for c in range(1, nc + 1)]
    cols = []
    for r in recs:                         # every record has the same node set (checked), in any order
        at = {int(lab): i for i, lab in enumerate(r["nodes"])}
        cols.append(r["values"][[at[lab] for lab in nodes]].reshape(-1))
    raw = np.stack(cols, axis=1)
    pad = np.all((raw == 0) & ~np.signbit(raw.real) & ~np.signbit(raw.imag), axis=1)
    zero = np.all(raw == 0, axis=1)
    complexity = None
    S = raw
    if np.iscomplexobj(raw):
        S, complexity = complex_to_real(raw, return_info=True)
        warn_complexity(complexity, path, complexity_warning)
    return order, np.asarray(S, dtype=float) + 0.0, pad, zero, complexity


def _rows_by_dof_map(path, order, pad, zero, dof_map, drop):
    labels, keep, skipped, node_map = [], [], [], {}
    for i, key in enumerate(order):
        if key in dof_map and not (drop and pad[i]):
            tgt = dof_map[key]
            labels.append(tuple(tgt) if isinstance(tgt, (tuple, list)) else int(tgt))
            keep.append(i)
            if isinstance(tgt, (tuple, list)):
                node_map.setdefault(key[0], int(tgt[0]))
        elif zero[i]:
            skipped.append(key)
        else:
            raise DataFileError(path, f"UFF node {key[0]} direction {key[1]}", f"({_DIR_NAMES[key[1] - 1]}) has "
                                "nonzero data but is not in dof_map")
    return labels, keep, skipped, node_map


def _match_nodes(path, order, coords, model, tol, length_scale):
    """UFF node label -> model node, by coordinates."""
    if model.points is None:
        raise ValueError("the model has no node coordinates (model.points is None); pass dof_map instead")
    P = np.asarray(model.points, dtype=float)
    P3 = np.zeros((P.shape[0], 3))
    P3[:, :P.shape[1]] = P
    taken, node_map = {}, {}
    for lab in dict.fromkeys(lab for lab, _ in order):
        if lab not in coords:
            raise DataFileError(path, f"UFF node {lab}", "has mode shape data but no coordinates (no dataset "
                                "15/2411 defines it); pass dof_map instead")
        x = np.asarray(coords[lab]) * length_scale
        d = np.linalg.norm(P3 - x, axis=1)
        m = int(np.argmin(d))
        if d[m] > tol:
            raise DataFileError(path, f"UFF node {lab}", f"at {tuple(np.round(x, 12).tolist())} (after length_scale "
                                f"{length_scale}) matches no model node within tol={tol}; nearest is model node {m} "
                                f"at distance {d[m]:.6g}")
        if m in taken:
            raise DataFileError(path, f"UFF nodes {taken[m]} and {lab}", f"both match model node {m} within tol={tol}")
        taken[m] = lab
        node_map[lab] = m
    return node_map


def _rows_by_model(path, order, pad, zero, coords, model, tol, length_scale, drop):
    node_map = _match_nodes(path, order, coords, model, tol, length_scale)
    labels, keep, skipped = [], [], []
    for i, (lab, c) in enumerate(order):
        name, m = _DIR_NAMES[c - 1], node_map[lab]
        has = name in model.dof_names and model.dof_table[m, model.dof_names.index(name)] >= 0
        if not has and not zero[i]:
            raise DataFileError(path, f"UFF node {lab}", f"has nonzero {name} data but model node {m} has no {name} "
                                f"DOF (model DOF: {list(model.dof_names)})")
        if not has or (drop and pad[i]):
            skipped.append((lab, c))
            continue
        labels.append((m, name))
        keep.append(i)
    return labels, keep, skipped, node_map


def _rows_by_label(order, pad, drop, offset):
    labels, keep, skipped = [], [], []
    for i, (lab, c) in enumerate(order):
        if drop and pad[i]:
            skipped.append((lab, c))
            continue
        labels.append((lab - offset, _DIR_NAMES[c - 1]))
        keep.append(i)
    return labels, keep, skipped, {}


def _writer_offset(recs):
    """The node offset recorded by :func:`write_uff` in ID line 3, or None for other files."""
    found = {m.group(1) if m else None for m in (_MARK.match(r["ids"][2]) for r in recs)}
    return int(found.pop()) if len(found) == 1 and None not in found else None


def _mode_names(recs, numbers, ours):
    ids = [r["ids"][0] for r in recs]
    if ours or (all(i and i.upper() != "NONE" for i in ids) and len(set(ids)) == len(ids)):
        return tuple(ids)                  # write_uff stores the mode names in ID line 1
    if len(set(numbers)) == len(numbers):
        return tuple(f"mode {n}" for n in numbers)
    return ()


def read_uff(path, dof_map: Mapping | None = None, model=None, tol: float = 1e-6, modes: Sequence[int] | None = None,
             length_scale: float = 1.0, *, zero_components: str = "drop", eigenvalue_unit: str = "rad/s",
             complexity_warning: float | None = 0.05, node_offset: int | None = None, return_info: bool = False):
    """Read mode shapes from a universal file (datasets 15/2411 and 55).

    Parameters
    ----------
    path : str or path-like
    dof_map : dict, optional
        ``{(uff_node, direction): (model_node, dof_name)}`` (or a free-DOF int) with
        ``direction`` the UFF component 1..6 (x, y, z, rx, ry, rz). Every component with
        nonzero data must be mapped; unmapped all-zero components are skipped.
    model : ParametricModel, optional
        Match UFF nodes to ``model.points`` by coordinates (after multiplying the file's
        coordinates by ``length_scale``) within ``tol`` (same length unit as the model);
        components map to ``"ux", "uy", "uz", "rx", "ry", "rz"``. A component the model
        does not have (``uz`` of a 2-D model) is skipped if its values are all zero, else
        an error. Labels of fixed (support) DOF are kept: they resolve against a model
        in which that support is released.
    tol : float
        Coordinate matching tolerance. Dataset 15 stores coordinates with 6 significant
        digits; dataset 2411 in double precision.
    modes : sequence of int, optional
        0-based positions among the file's mode-shape records (in file order); default all.
    length_scale : float
        Factor from the file's length unit to the model's (e.g. 0.001 for mm -> m).
    zero_components : {"drop", "keep"}
        ``"drop"`` (default) leaves out the zero padding of unmeasured directions:
        components that are ``+0`` in every mode (a measured component that is zero in
        every mode is written as ``-0`` by :func:`write_uff` and kept). ``"keep"`` returns
        them as measured zeros.
    eigenvalue_unit : {"rad/s", "Hz"}
        Unit of the complex eigenvalue of analysis types 3/7; the natural frequency is
        ``|s| / (2 pi)`` for rad/s and ``|s|`` for Hz.
    complexity_warning : float or None
        Warn when complex-to-real conversion discards more than this fraction of a mode.
    node_offset : int, optional
        Without ``dof_map`` and ``model``: DOF labels are ``(uff_node - node_offset,
        "ux")``, ... Default: the offset :func:`write_uff` recorded in the file, else 0
        (the file's labels unchanged).
    return_info : bool
        Also return a :class:`UffInfo`.

    Mode names are taken from ID line 1 of the records in files written by
    :func:`write_uff`, or when these are distinct and not "NONE", else ``"mode <number>"``.
    Rows come node by node (in the order of the first record), then by direction.

    Returns
    -------
    ModalData, or (ModalData, UffInfo) if ``return_info``

    Raises
    ------
    FileNotFoundError
        No such file.
    DataFileError
        (a ValueError) naming the file, the line / record and the problem: a dataset
        without its closing ``-1`` (truncated file), a record cut short or with a line
        too many, a field that is not a number, records with different nodes, the same
        mode (load case and mode number) in two records, no dataset 55, a non-modal
        dataset 55 (static, transient, frequency response), an unknown node (no
        coordinate match, not in ``dof_map``, no coordinates), nonzero data for a DOF the
        model lacks, two UFF nodes on one model node.
    """
    _check_options(dof_map, model, zero_components, eigenvalue_unit)
    path = existing_file(path, "UFF")
    blocks = read_blocks(path)
    coords = _node_coordinates(path, blocks)
    recs = _mode_records(path, blocks, modes)
    freqs, damping, numbers = _record_frequencies(recs, eigenvalue_unit)
    order, S, pad, zero, complexity = _shape_matrix(path, recs, complexity_warning)
    drop = zero_components == "drop"
    ours = _writer_offset(recs)
    if dof_map is not None:
        labels, keep, skipped, node_map = _rows_by_dof_map(path, order, pad, zero, dof_map, drop)
    elif model is not None:
        labels, keep, skipped, node_map = _rows_by_model(path, order, pad, zero, coords, model, tol, length_scale, drop)
    else:
        off = node_offset if node_offset is not None else (ours or 0)
        labels, keep, skipped, node_map = _rows_by_label(order, pad, drop, int(off))
    if not keep:
        raise DataFileError(path, "", f"no measured DOF left after mapping (all components skipped: {skipped[:20]})")
    data = build_modal_data(path, "", frequencies_hz=freqs, shapes=S[keep], dofs=labels,
                            names=_mode_names(recs, numbers, ours is not None))
    if return_info:
        return data, UffInfo(node_coordinates=coords, node_map=node_map, rows=[order[i] for i in keep],
                             skipped=skipped, complexity=complexity, mode_numbers=numbers, damping=damping)
    return data


# ------------------------------------------------------------------------------------ writing
def _node_sets(model, nodes, node_offset, node_dataset):
    pts = np.asarray(model.points, dtype=float)
    P3 = np.zeros((pts.shape[0], 3))
    P3[:, :pts.shape[1]] = pts
    nodes = np.asarray(nodes, dtype=int)
    lab = (nodes + node_offset).astype(int)
    return {"type": int(node_dataset), "node_nums": lab, "def_cs": np.ones(lab.size, dtype=int),
            "disp_cs": np.ones(lab.size, dtype=int), "color": np.ones(lab.size, dtype=int),
            "x": P3[nodes, 0], "y": P3[nodes, 1], "z": P3[nodes, 2]}


def _check_names(names, n):
    names = list(names) if names else [f"mode {k + 1}" for k in range(n)]
    if len(names) != n:
        raise ValueError(f"{len(names)} names for {n} modes")
    for s in names:
        s = str(s)
        if not s or s != s.strip() or len(s) > 80 or not s.isascii() or not s.isprintable():
            raise ValueError(f"mode name {s!r} cannot be stored in a UFF ID line (1-80 printable ASCII "
                             "characters without leading or trailing blanks)")
    return [str(s) for s in names]


def _components(labels):
    comp = []
    for d in labels:
        node, name = d
        if name not in _DIR_NAMES:
            raise ValueError(f"DOF {d!r}: UFF stores only {list(_DIR_NAMES)} components")
        comp.append((int(node), _DIR_NAMES.index(name)))
    return comp


def _record55(k, name, title, offset, freq, lab, R):
    ds = {"type": 55, "id1": name, "id2": title, "id3": f"skfem-update node_offset={int(offset)}", "id4": "NONE",
          "id5": "NONE", "model_type": 1, "analysis_type": 2, "data_ch": 3 if R.shape[1] == 6 else 2,
          "spec_data_type": 8, "load_case": 1, "mode_n": k + 1, "freq": float(freq), "modal_m": 0.0,
          "modal_damp_vis": 0.0, "modal_damp_his": 0.0, "node_nums": lab}
    for c in range(R.shape[1]):
        ds[f"r{c + 1}"] = R[:, c]
    return ds


def _write_uff(path, labels, freqs, S, names, model, node_offset, node_dataset, nodes=None, overwrite=True,
               title="skfem-update"):
    pyuff = _pyuff("write")
    if node_dataset not in (15, 2411):
        raise ValueError(f"node_dataset must be 15 or 2411, got {node_dataset!r}")
    freqs = np.asarray(freqs, dtype=float).ravel()
    S = np.asarray(S)
    if np.iscomplexobj(S):
        raise ValueError("write_uff writes real normal modes; convert complex shapes with complex_to_real first")
    S = S.astype(float)
    if S.ndim != 2 or S.shape[1] != freqs.size or S.shape[0] != len(labels):
        raise ValueError(f"shapes must be (n_dof={len(labels)}, n_modes={freqs.size}), got {S.shape}")
    if not np.all(np.isfinite(S)) or not np.all(np.isfinite(freqs)):
        raise ValueError("shapes and frequencies must be finite")
    names = _check_names(names, freqs.size)
    comp = _components(labels)
    used = list(dict.fromkeys(n for n, _ in comp)) if nodes is None else [int(n) for n in nodes]
    bad = sorted({n for n, _ in comp} - set(used))
    if bad:
        raise ValueError(f"DOF of nodes {bad} are not among the nodes written")
    if min(used) + node_offset < 1:
        raise ValueError(f"UFF node labels must be >= 1: node {min(used)} + node_offset {node_offset} < 1")
    pos = {n: k for k, n in enumerate(used)}
    nc = 6 if any(c >= 3 for _, c in comp) else 3
    measured_zero = np.all(S == 0, axis=1)   # written as -0.0: read back as measured, not as padding
    sets = [_node_sets(model, used, node_offset, node_dataset)] if model is not None and model.points is not None \
        else []
    lab = np.asarray(used, dtype=int) + int(node_offset)
    for k in range(freqs.size):
        R = np.zeros((len(used), nc))
        for row, (n, c) in enumerate(comp):
            R[pos[n], c] = -0.0 if measured_zero[row] else S[row, k]
        sets.append(_record55(k, names[k], title, node_offset, freqs[k], lab, R))
    path = os.fspath(path)
    if overwrite and os.path.exists(path):
        os.remove(path)
    try:
        pyuff.UFF(path).write_sets(sets, mode="add")
    except Exception as e:                 # pyuff raises bare Exception; the inputs were checked above
        raise OSError(f"{path}: pyuff could not write the universal file ({type(e).__name__}: {e})") from e
    return path


def write_uff(path, data_or_shapes, model=None, *, frequencies_hz=None, dofs=None, names=None,
              node_offset: int = 1, node_dataset: int = 15, overwrite: bool = True):
    """Write mode shapes at measured DOF as a universal file (nodes + dataset 55).

    Parameters
    ----------
    path : str or path-like
    data_or_shapes : ModalData or array_like (n_dof, r)
        With an array, give ``frequencies_hz`` and ``dofs`` too.
    model : ParametricModel, optional
        Supplies node coordinates (a node dataset is written for the nodes that carry
        data) and resolves integer (free-DOF index) labels to ``(node, dof_name)``.
        Without a model only dataset 55 is written.
    frequencies_hz, dofs, names : optional
        For an array input (``dofs``: ``(node, dof_name)`` labels or free-DOF ints).
        Names are stored in ID line 1: 1-80 printable ASCII characters.
    node_offset : int
        UFF node label = model node + ``node_offset`` (UFF labels start at 1). It is
        recorded in ID line 3, so ``read_uff(path)`` returns the model's node numbers;
        ``read_uff(path, model=model)`` matches by coordinates.
    node_dataset : {15, 2411}
        Dataset for the nodes: 15 (single precision, 6 significant digits; the classic
        format) or 2411 (double precision).
    overwrite : bool
        Replace an existing file (default) or append to it.

    Notes
    -----
    Dataset 55 records are normal modes (analysis type 2, displacement), one per mode,
    with 3 components per node (6 when any rotation is present); components without
    data are written as ``+0`` (the UFF convention for unmeasured directions), a measured
    component that is zero in every mode as ``-0``. Nodes are written in the order they
    first appear in ``dofs``; :func:`read_uff` returns the rows node by node, then by
    direction. The format stores 6 significant digits (E13.5) of frequencies and shape
    values. Standard deviations are not part of dataset 55: they are not written (a
    ``UserWarning`` says so).

    Returns
    -------
    str : the path written

    Examples
    --------
    >>> import os, tempfile
    >>> from skfem_update import ModalData
    >>> from skfem_update.data.io import write_uff, read_uff
    >>> d = ModalData(frequencies_hz=[1.5, 3.0], shapes=[[1.0, 0.25], [0.5, -1.0]], dofs=[(0, "uy"), (2, "ux")])
    >>> p = write_uff(os.path.join(tempfile.mkdtemp(), "d.unv"), d)
    >>> r = read_uff(p)
    >>> r.dofs, r.names, bool((r.shapes == d.shapes).all())
    (((0, 'uy'), (2, 'ux')), ('mode 1', 'mode 2'), True)
    """
    if isinstance(data_or_shapes, ModalData):
        d = data_or_shapes
        if frequencies_hz is not None or dofs is not None:
            raise ValueError("frequencies_hz and dofs come from the ModalData; do not pass them too")
        freqs, S, dofs, names = d.frequencies_hz, d.shapes, d.dofs, (names or d.names)
        if d.shape_std is not None or d.frequency_std is not None:
            warnings.warn("write_uff: shape_std / frequency_std are not written (dataset 55 has no place for "
                          "them); use write_csv to keep them", UserWarning, stacklevel=2)
    else:
        if frequencies_hz is None or dofs is None:
            raise ValueError("writing an array of shapes needs frequencies_hz and dofs")
        freqs, S = frequencies_hz, data_or_shapes
    labels = []
    for dd in dofs:
        if isinstance(dd, (tuple, list)):
            labels.append((int(dd[0]), str(dd[1])))
        elif isinstance(dd, (int, np.integer)):
            if model is None:
                raise ValueError(f"DOF {dd} is a free-DOF index; pass model= to turn it into a (node, dof) label")
            labels.append(model.dof_label(int(dd)))
        else:
            raise ValueError(f"a DOF must be an int index or (node, dof_name), got {dd!r}")
    return _write_uff(path, labels, freqs, S, names, model, node_offset, node_dataset, overwrite=overwrite)


def write_uff_shapes(path, model, frequencies_hz, shapes_full, names=None, *, node_offset: int = 1,
                     node_dataset: int = 15, overwrite: bool = True):
    """Write shapes defined on all model DOF (e.g. expanded or updated modes) as a universal file.

    Parameters
    ----------
    path : str or path-like
    model : ParametricModel
        With node coordinates and DOF named among ``ux, uy, uz, rx, ry, rz``.
    frequencies_hz : array_like (r,)
    shapes_full : array_like (model.ndofs, r) or (model.ndofs_full, r)
        Free-DOF vectors (as from ``model.modes``) or full-DOF vectors. Fixed DOF are
        written as zero padding (``+0``): they read back as unmeasured.
    names : sequence of str, optional

    All model nodes are written (nodes dataset and every dataset 55 record), so test
    software shows the whole structure. See :func:`write_uff` for the format.

    Examples
    --------
    >>> import os, tempfile, numpy as np
    >>> import skfem_update as su
    >>> from skfem_update.data.io import write_uff_shapes, read_uff
    >>> m = su.truss2d([[0, 0], [1, 0], [2, 0], [1, 1]], [[0, 1], [1, 2], [0, 3], [1, 3], [2, 3]],
    ...                E=1.0, A=1.0, rho=1.0, fixed=[0, (2, "uy")])
    >>> f, V = m.modes(2)
    >>> p = os.path.join(tempfile.mkdtemp(), "modes.unv")
    >>> _ = write_uff_shapes(p, m, f, V)
    >>> d = read_uff(p, model=m)
    >>> d.n_modes, d.n_measured, d.n_measured == m.ndofs     # the free DOF come back
    (2, 5, True)
    """
    if model.points is None:
        raise ValueError("write_uff_shapes needs node coordinates (model.points is None)")
    S = np.asarray(shapes_full)
    if S.ndim == 1:
        S = S[:, None]
    if S.shape[0] == model.ndofs:
        S = model.to_full(S)
    elif S.shape[0] != model.ndofs_full:
        raise ValueError(f"shapes_full must have {model.ndofs} (free) or {model.ndofs_full} (full) rows, "
                         f"got {S.shape[0]}")
    free = set(model.dof_labels())
    labels, rows = [], []
    for node in range(model.nnodes):
        for k, name in enumerate(model.dof_names):
            j = int(model.dof_table[node, k])
            if j >= 0 and (node, name) in free:
                labels.append((node, name))
                rows.append(j)
    return _write_uff(path, labels, frequencies_hz, S[rows], names, model, node_offset, node_dataset,
                      nodes=list(range(model.nnodes)), overwrite=overwrite)
