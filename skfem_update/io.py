"""Readers and writers of modal test data: UFF (universal files), MATLAB .mat and CSV.

All readers return :class:`skfem_update.ModalData` (real normal modes; complex shapes
are converted with :func:`complex_to_real`, which reports how much was discarded).

UFF support uses ``pyuff`` (optional: ``pip install skfem-update[uff]``): datasets 15
and 2411 (nodes and coordinates) and 55 (data at nodes: normal modes, analysis type 2,
and complex modes, analysis types 3 and 7). UFF components 1..6 of a node are
``ux, uy, uz, rx, ry, rz`` in global axes.
"""
from __future__ import annotations

import csv
import os
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from .data import ModalData

__all__ = ["read_uff", "write_uff", "write_uff_shapes", "complex_to_real", "mode_complexity", "UffInfo",
           "read_mat", "read_csv", "write_csv"]

_DIR_NAMES = ("ux", "uy", "uz", "rx", "ry", "rz")


def _pyuff(action: str = "read"):
    try:
        import pyuff
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError(f"pyuff is required to {action} UFF files; pip install skfem-update[uff]") from e
    return pyuff


# ---------------------------------------------------------------------------- complex modes
def mode_complexity(psi) -> dict:
    """How far complex mode shapes are from real (normal) modes.

    For each column, the points ``(Re psi_j, Im psi_j)`` are decomposed along their
    principal directions (singular values ``s1 >= s2`` of ``[Re, Im]``):

    * ``mpc`` -- modal phase collinearity ``((s1^2 - s2^2) / (s1^2 + s2^2))^2`` (Pappa):
      1 for a real (or uniformly phase-rotated) mode, 0 for a fully complex one;
    * ``discarded`` -- fraction of the squared norm ``s2^2 / (s1^2 + s2^2)`` that
      :func:`complex_to_real` drops (0 ... 0.5);
    * ``phase_rad`` -- the rotation angle that maximizes the real part.

    Examples
    --------
    >>> import numpy as np
    >>> c = mode_complexity(np.exp(0.7j) * np.array([1.0, -2.0, 0.5]))
    >>> round(float(c["mpc"][0]), 12), round(float(c["discarded"][0]), 12)
    (1.0, 0.0)
    """
    P = np.asarray(psi)
    P2 = P[:, None] if P.ndim == 1 else P
    if P2.ndim != 2:
        raise ValueError(f"psi must be (n,) or (n, r), got shape {P.shape}")
    r = P2.shape[1]
    mpc, disc, phase = np.ones(r), np.zeros(r), np.zeros(r)
    for k in range(r):
        X = np.column_stack([P2[:, k].real, P2[:, k].imag]).astype(float)
        _, s, Vt = np.linalg.svd(X, full_matrices=False)
        e = s ** 2
        tot = float(e.sum())
        if tot == 0:
            raise ValueError(f"mode {k} is identically zero")
        mpc[k] = ((e[0] - e[1]) / tot) ** 2
        disc[k] = e[1] / tot
        phase[k] = np.arctan2(Vt[0, 1], Vt[0, 0])
    return {"mpc": mpc, "discarded": disc, "phase_rad": phase}


def complex_to_real(psi, return_info: bool = False):
    """Real normal modes from complex mode shapes.

    Each mode is rotated by the phase that maximizes its real part (the principal
    direction of the points ``(Re psi_j, Im psi_j)``), then the real part is kept. The
    sign is fixed so that the largest entry is positive. What this drops is reported by
    :func:`mode_complexity` (MPC and discarded fraction).

    Parameters
    ----------
    psi : array_like, (n,) or (n, r), complex or real
    return_info : bool
        Also return the :func:`mode_complexity` dict.

    Returns
    -------
    real : ndarray, same shape as ``psi``
    info : dict, only if ``return_info``

    Examples
    --------
    >>> import numpy as np
    >>> v = np.array([1.0, -2.0, 0.5])
    >>> re, info = complex_to_real(np.exp(2.0j) * v, return_info=True)
    >>> np.allclose(re, -v), round(float(info["mpc"][0]), 9)    # largest entry made positive
    (True, 1.0)
    """
    P = np.asarray(psi)
    one = P.ndim == 1
    P2 = P[:, None] if one else P
    if P2.ndim != 2:
        raise ValueError(f"psi must be (n,) or (n, r), got shape {P.shape}")
    if not np.all(np.isfinite(P2)):
        raise ValueError("psi contains NaN or inf")
    info = mode_complexity(P2)
    out = np.real(P2 * np.exp(-1j * info["phase_rad"])[None, :]) if np.iscomplexobj(P2) else P2.astype(float)
    big = np.argmax(np.abs(out), axis=0)
    sgn = np.sign(out[big, np.arange(out.shape[1])])
    out = out * np.where(sgn == 0, 1.0, sgn)
    out = out[:, 0] if one else out
    return (out, info) if return_info else out


def _warn_complexity(info, where, threshold):
    if threshold is None:
        return
    bad = np.flatnonzero(info["discarded"] > threshold)
    if bad.size:
        desc = ", ".join(f"mode {k} (MPC {info['mpc'][k]:.3f}, {100 * info['discarded'][k]:.1f} % discarded)"
                         for k in bad)
        warnings.warn(f"{where}: complex mode shapes converted to real normal modes; strongly complex: {desc}",
                      UserWarning, stacklevel=3)


# ---------------------------------------------------------------------------------- UFF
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
        ``(uff_node, direction)`` rows left out because they were identically zero and the
        model has no such DOF (or ``zero_components="drop"``).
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


def _read_sets(path):
    pyuff = _pyuff("read")
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"UFF file not found: {path}")
    uff = pyuff.UFF(path)
    n = uff.get_n_sets()
    if n == 0:
        raise ValueError(f"{path}: no UFF datasets found")
    sets = uff.read_sets(list(range(n)))
    return [sets] if isinstance(sets, dict) else list(sets)


def read_uff(path, dof_map: Mapping | None = None, model=None, tol: float = 1e-6, modes: Sequence[int] | None = None,
             length_scale: float = 1.0, *, zero_components: str = "keep", eigenvalue_unit: str = "rad/s",
             complexity_warning: float | None = 0.05, return_info: bool = False):
    """Read mode shapes from a universal file (datasets 15/2411 and 55).

    Parameters
    ----------
    path : str or path-like
    dof_map : dict, optional
        ``{(uff_node, direction): (model_node, dof_name)}`` (or a free-DOF int) with
        ``direction`` the UFF component 1..6 (x, y, z, rx, ry, rz). Every component with
        nonzero data must be mapped; unmapped all-zero components are skipped (UFF pads
        unmeasured directions with zeros).
    model : ParametricModel, optional
        Match UFF nodes to ``model.points`` by coordinates (after multiplying the file's
        coordinates by ``length_scale``) within ``tol`` (same length unit as the model);
        components map to ``"ux", "uy", "uz", "rx", "ry", "rz"``. A component the model
        does not have (``uz`` of a 2-D model) is skipped if its values are all zero, else
        ``ValueError``. Labels of fixed (support) DOF are kept: they resolve against a model
        in which that support is released.
    tol : float
        Coordinate matching tolerance. Dataset 15 stores coordinates with 6 significant
        digits; dataset 2411 in double precision.
    modes : sequence of int, optional
        0-based positions among the file's mode-shape records (in file order); default all.
    length_scale : float
        Factor from the file's length unit to the model's (e.g. 0.001 for mm -> m).
    zero_components : {"keep", "drop"}
        ``"drop"`` also leaves out components the model has but whose values are zero in
        every mode (unmeasured directions); default keeps them as measured zeros.
    eigenvalue_unit : {"rad/s", "Hz"}
        Unit of the complex eigenvalue of analysis types 3/7; the natural frequency is
        ``|s| / (2 pi)`` for rad/s and ``|s|`` for Hz.
    complexity_warning : float or None
        Warn when complex-to-real conversion discards more than this fraction of a mode.
    return_info : bool
        Also return a :class:`UffInfo`.

    Without ``dof_map`` and ``model`` the DOF labels are ``(uff_node, "ux")`` ... with the
    file's node labels unchanged. Mode names are taken from ID line 1 of the records when
    these are distinct and not "NONE" (as :func:`write_uff` writes them), else
    ``"mode <number>"``.

    Returns
    -------
    ModalData, or (ModalData, UffInfo) if ``return_info``

    Raises
    ------
    ValueError
        No dataset 55, a non-modal dataset 55 (static, transient, frequency response), an
        unknown node (no coordinate match, not in ``dof_map``, no coordinates), nonzero data
        for a DOF the model lacks, two UFF nodes on one model node.
    """
    if zero_components not in ("keep", "drop"):
        raise ValueError(f"zero_components must be 'keep' or 'drop', got {zero_components!r}")
    if eigenvalue_unit not in ("rad/s", "Hz"):
        raise ValueError(f"eigenvalue_unit must be 'rad/s' or 'Hz', got {eigenvalue_unit!r}")
    if dof_map is not None and model is not None:
        raise ValueError("give either dof_map or model, not both")
    sets = _read_sets(path)
    coords: dict = {}
    for ds in sets:
        if ds.get("type") in (15, 2411):
            for lab, x, y, z in zip(ds["node_nums"], ds["x"], ds["y"], ds["z"]):
                lab = int(round(float(lab)))
                xyz = (float(x), float(y), float(z))
                if lab in coords and not np.allclose(coords[lab], xyz, rtol=1e-6, atol=0.0):
                    raise ValueError(f"{path}: node {lab} is defined twice with different coordinates "
                                     f"{coords[lab]} and {xyz}")
                coords[lab] = xyz
    recs = [ds for ds in sets if ds.get("type") == 55]
    if not recs:
        raise ValueError(f"{path}: no dataset 55 (mode shapes) found; datasets present: "
                         f"{sorted({int(ds.get('type', -1)) for ds in sets})}")
    kinds = {1: "static", 4: "transient", 5: "frequency response", 6: "buckling", 0: "unknown"}
    for k, ds in enumerate(recs):
        at = int(ds["analysis_type"])
        if at not in (2, 3, 7):
            raise ValueError(f"{path}: dataset 55 number {k} has analysis type {at} "
                             f"({kinds.get(at, 'unsupported')}), not a mode shape (types 2, 3, 7)")
    if modes is not None:
        modes = [int(m) for m in modes]
        bad = [m for m in modes if not 0 <= m < len(recs)]
        if bad or not modes:
            raise ValueError(f"modes {bad or modes} not available: the file has {len(recs)} mode records "
                             f"(positions 0..{len(recs) - 1})")
        recs = [recs[m] for m in modes]

    freqs, damping, numbers = [], [], []
    keys: dict = {}                        # (uff_node, direction) -> row
    cols = []
    for k, ds in enumerate(recs):
        at = int(ds["analysis_type"])
        if at == 2:
            freqs.append(float(ds["freq"]))
            damping.append(float(ds.get("modal_damp_vis", 0.0)))
        else:
            s = complex(ds["eig"])
            w = abs(s)
            freqs.append(w / (2 * np.pi) if eigenvalue_unit == "rad/s" else w)
            damping.append(-s.real / w if w > 0 else 0.0)
        numbers.append(int(ds.get("mode_n", k + 1)))
        nn = np.asarray(ds["node_nums"]).astype(int)
        if len(set(nn.tolist())) != nn.size:
            dup = sorted({int(x) for x in nn if list(nn).count(x) > 1})
            raise ValueError(f"{path}: mode record {k} lists nodes {dup} more than once")
        nc = 6 if all(f"r{c}" in ds for c in range(4, 7)) else 3
        col = {}
        for c in range(1, nc + 1):
            vals = np.asarray(ds[f"r{c}"])
            for lab, v in zip(nn, vals):
                key = (int(lab), c)
                if key not in keys:
                    keys[key] = len(keys)
                col[key] = v
        cols.append(col)
    freqs = np.asarray(freqs)
    order = sorted(keys, key=lambda kv: keys[kv])
    # rows ordered by node of first appearance, then direction
    first = {}
    for (lab, c) in order:
        first.setdefault(lab, len(first))
    order = sorted(order, key=lambda kv: (first[kv[0]], kv[1]))
    is_complex = any(np.iscomplexobj(v) for col in cols for v in col.values())
    S = np.zeros((len(order), len(recs)), dtype=complex if is_complex else float)
    for j, col in enumerate(cols):
        for i, key in enumerate(order):
            if key in col:                 # absent entries are zero (UFF dataset 55, note 9)
                S[i, j] = col[key]
    complexity = None
    if is_complex:
        S, complexity = complex_to_real(S, return_info=True)
        _warn_complexity(complexity, os.fspath(path), complexity_warning)

    zero = np.all(S == 0, axis=1)
    labels, keep, skipped, node_map = [], [], [], {}
    if dof_map is not None:
        for i, key in enumerate(order):
            if key in dof_map:
                tgt = dof_map[key]
                labels.append(tuple(tgt) if isinstance(tgt, (tuple, list)) else int(tgt))
                keep.append(i)
                if isinstance(tgt, (tuple, list)):
                    node_map.setdefault(key[0], int(tgt[0]))
            elif zero[i]:
                skipped.append(key)
            else:
                raise ValueError(f"{path}: UFF node {key[0]} direction {key[1]} ({_DIR_NAMES[key[1] - 1]}) has "
                                 "nonzero data but is not in dof_map")
    elif model is not None:
        if model.points is None:
            raise ValueError("the model has no node coordinates (model.points is None); pass dof_map instead")
        P = np.asarray(model.points, dtype=float)
        P3 = np.zeros((P.shape[0], 3))
        P3[:, :P.shape[1]] = P
        used = list(dict.fromkeys(lab for lab, _ in order))
        taken: dict = {}
        for lab in used:
            if lab not in coords:
                raise ValueError(f"{path}: UFF node {lab} has mode shape data but no coordinates "
                                 "(no dataset 15/2411 defines it); pass dof_map instead")
            x = np.asarray(coords[lab]) * length_scale
            d = np.linalg.norm(P3 - x, axis=1)
            m = int(np.argmin(d))
            if d[m] > tol:
                raise ValueError(f"{path}: UFF node {lab} at {tuple(np.round(x, 12).tolist())} (after length_scale "
                                 f"{length_scale}) matches no model node within tol={tol}; nearest is model node "
                                 f"{m} at distance {d[m]:.6g}")
            if m in taken:
                raise ValueError(f"{path}: UFF nodes {taken[m]} and {lab} both match model node {m} within tol={tol}")
            taken[m] = lab
            node_map[lab] = m
        for i, (lab, c) in enumerate(order):
            name = _DIR_NAMES[c - 1]
            m = node_map[lab]
            has = name in model.dof_names and model.dof_table[m, model.dof_names.index(name)] >= 0
            if not has:
                if zero[i]:
                    skipped.append((lab, c))
                    continue
                raise ValueError(f"{path}: UFF node {lab} has nonzero {name} data but model node {m} has no {name} "
                                 f"DOF (model DOF: {list(model.dof_names)})")
            if zero_components == "drop" and zero[i]:
                skipped.append((lab, c))
                continue
            labels.append((m, name))
            keep.append(i)
    else:
        for i, (lab, c) in enumerate(order):
            if zero_components == "drop" and zero[i]:
                skipped.append((lab, c))
                continue
            labels.append((lab, _DIR_NAMES[c - 1]))
            keep.append(i)
    if not keep:
        raise ValueError(f"{path}: no measured DOF left after mapping (all components skipped: {skipped})")
    ids = [str(ds.get("id1", "")).strip() for ds in recs]
    if all(i and i.upper() != "NONE" for i in ids) and len(set(ids)) == len(ids):
        names = tuple(ids)                 # write_uff stores the mode names in ID line 1
    elif len(set(numbers)) == len(numbers):
        names = tuple(f"mode {n}" for n in numbers)
    else:
        names = ()
    data = ModalData(frequencies_hz=freqs, shapes=S[keep], dofs=labels, names=names)
    if return_info:
        return data, UffInfo(node_coordinates=coords, node_map=node_map, rows=[order[i] for i in keep],
                             skipped=skipped, complexity=complexity, mode_numbers=numbers,
                             damping=np.asarray(damping))
    return data


def _node_sets(model, nodes, node_offset, node_dataset):
    pts = np.asarray(model.points, dtype=float)
    P3 = np.zeros((pts.shape[0], 3))
    P3[:, :pts.shape[1]] = pts
    nodes = np.asarray(nodes, dtype=int)
    lab = (nodes + node_offset).astype(int)
    ds = {"type": int(node_dataset), "node_nums": lab, "def_cs": np.ones(lab.size, dtype=int),
          "disp_cs": np.ones(lab.size, dtype=int), "color": np.ones(lab.size, dtype=int),
          "x": P3[nodes, 0], "y": P3[nodes, 1], "z": P3[nodes, 2]}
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
    comp = []
    for d in labels:
        node, name = d
        if name not in _DIR_NAMES:
            raise ValueError(f"DOF {d!r}: UFF stores only {list(_DIR_NAMES)} components")
        comp.append((int(node), _DIR_NAMES.index(name)))
    used = sorted({n for n, _ in comp}) if nodes is None else [int(n) for n in nodes]
    bad = [n for n, _ in comp if n not in set(used)]
    if bad:
        raise ValueError(f"DOF of nodes {sorted(set(bad))} are not among the nodes written")
    if min(used) + node_offset < 1:
        raise ValueError(f"UFF node labels must be >= 1: node {min(used)} + node_offset {node_offset} < 1")
    pos = {n: k for k, n in enumerate(used)}
    nc = 6 if any(c >= 3 for _, c in comp) else 3
    sets = []
    if model is not None and model.points is not None:
        sets.append(_node_sets(model, used, node_offset, node_dataset))
    lab = np.asarray(used, dtype=int) + int(node_offset)
    for k in range(freqs.size):
        R = np.zeros((len(used), nc))
        for row, (n, c) in enumerate(comp):
            R[pos[n], c] = S[row, k]
        ds = {"type": 55, "id1": str(names[k])[:80] if names else f"mode {k + 1}", "id2": title, "id3": "NONE",
              "id4": "NONE", "id5": "NONE", "model_type": 1, "analysis_type": 2, "data_ch": 3 if nc == 6 else 2,
              "spec_data_type": 8, "load_case": 1, "mode_n": k + 1, "freq": float(freqs[k]), "modal_m": 0.0,
              "modal_damp_vis": 0.0, "modal_damp_his": 0.0, "node_nums": lab}
        for c in range(nc):
            ds[f"r{c + 1}"] = R[:, c]
        sets.append(ds)
    path = os.fspath(path)
    if overwrite and os.path.exists(path):
        os.remove(path)
    pyuff.UFF(path).write_sets(sets, mode="add")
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
    node_offset : int
        UFF node label = model node + ``node_offset`` (UFF labels start at 1). Reading back
        with ``read_uff(path, model=model)`` matches by coordinates, so the offset does not
        matter there; without a model, subtract it from the labels.
    node_dataset : {15, 2411}
        Dataset for the nodes: 15 (single precision, 6 significant digits; the classic
        format) or 2411 (double precision).
    overwrite : bool
        Replace an existing file (default) or append to it.

    Notes
    -----
    Dataset 55 records are normal modes (analysis type 2, displacement), one per mode,
    with 3 components per node (6 when any rotation is present); components without
    data are written as 0 (the UFF convention for unmeasured directions). The format
    stores 6 significant digits (E13.5) of frequencies and shape values. Standard
    deviations are not part of dataset 55 and are not written.

    Returns
    -------
    str : the path written
    """
    if isinstance(data_or_shapes, ModalData):
        d = data_or_shapes
        if frequencies_hz is not None or dofs is not None:
            raise ValueError("frequencies_hz and dofs come from the ModalData; do not pass them too")
        freqs, S, dofs, names = d.frequencies_hz, d.shapes, d.dofs, (names or d.names)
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
        written as zeros.
    names : sequence of str, optional

    All model nodes are written (nodes dataset and every dataset 55 record), so test
    software shows the whole structure. See :func:`write_uff` for the format.

    Examples
    --------
    >>> import os, tempfile, numpy as np
    >>> import skfem_update as su
    >>> from skfem_update.io import write_uff_shapes, read_uff
    >>> m = su.truss2d([[0, 0], [1, 0], [2, 0], [1, 1]], [[0, 1], [1, 2], [0, 3], [1, 3], [2, 3]],
    ...                E=1.0, A=1.0, rho=1.0, fixed=[0, (2, "uy")])
    >>> f, V = m.modes(2)
    >>> p = os.path.join(tempfile.mkdtemp(), "modes.unv")
    >>> _ = write_uff_shapes(p, m, f, V)
    >>> d = read_uff(p, model=m)
    >>> d.n_modes, d.n_measured           # 4 nodes x (ux, uy), fixed ones written as zeros
    (2, 8)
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
    labels, rows = [], []
    for node in range(model.nnodes):
        for k, name in enumerate(model.dof_names):
            j = int(model.dof_table[node, k])
            if j >= 0:
                labels.append((node, name))
                rows.append(j)
    return _write_uff(path, labels, frequencies_hz, S[rows], names, model, node_offset, node_dataset,
                      nodes=list(range(model.nnodes)), overwrite=overwrite)


# ---------------------------------------------------------------------------------- MAT
_AUTO = "auto"


def _map_dof(idx0, dof_map, shown):
    if dof_map is None:
        return int(idx0)
    try:
        if callable(dof_map):
            out = dof_map(int(idx0))
        else:
            out = dof_map[int(idx0)]
    except (KeyError, IndexError) as e:
        raise ValueError(f"measured DOF {shown} (0-based index {idx0}) is not in dof_map") from e
    return tuple(out) if isinstance(out, (tuple, list)) else int(out)


def read_mat(path, frequencies: str | None = None, eigenvalues: str | None = None, shapes: str = "psiExp_m",
             dofs: Any = "measDOFs", one_based: bool = True, dof_map: Mapping | Callable | Sequence | None = None,
             *, frequency_std: str | None = _AUTO, eigenvalue_std: str | None = _AUTO, shape_std: str | None = _AUTO,
             dofs_file=None, modes: Sequence[int] | None = None, names: Sequence[str] | None = None,
             complexity_warning: float | None = 0.05) -> ModalData:
    """Read modal data from a MATLAB .mat file (variables named by the caller).

    Parameters
    ----------
    path : str or path-like
    frequencies : str, optional
        Variable with natural frequencies in Hz (e.g. ``"freqExp"``).
    eigenvalues : str, optional
        Variable with eigenvalues ``omega^2`` in (rad/s)^2 (e.g. ``"lambdaExp"``),
        converted to Hz by ``sqrt(lambda) / (2 pi)``. Give one of the two; by default
        ``"freqExp"`` is used if present, else ``"lambdaExp"``.
    shapes : str
        Variable with the shapes, ``(n_measured, r)``. Complex shapes are converted with
        :func:`complex_to_real`.
    dofs : str or array_like
        Variable with the measured DOF indices (in this file, or in ``dofs_file``), or the
        indices themselves.
    one_based : bool
        The indices are MATLAB 1-based (default); they are converted to 0-based.
    dof_map : dict, callable or sequence, optional
        Maps each **0-based** index to a DOF label, e.g. ``lambda i: (i, "u")`` for a
        model from :meth:`ParametricModel.from_matrices` (labels stay valid when DOF are
        fixed). Without it, the DOF are the 0-based ints (free-DOF indices of the model
        the data belong to).
    frequency_std, eigenvalue_std, shape_std : str or None
        Standard-deviation variables. ``"auto"`` (default) uses ``std_<name>`` when the
        file has it (for shapes also ``std_psiExp`` for ``psiExp_m``: SMU's naming);
        ``None`` reads none; a name must exist. An eigenvalue std is propagated to first
        order: ``sigma_f = sigma_lambda / (8 pi^2 f)`` (from ``f = sqrt(lambda) / 2 pi``);
        at ``f = 0`` the zeroth-order ``sqrt(sigma_lambda) / (2 pi)`` is used.
    dofs_file : str or path-like, optional
        Another .mat file holding the ``dofs`` variable (for SMU's bridge,
        ``SteelPedestrianBridgeExp.mat`` holds ``measDOFs`` while the shapes are in
        ``ExpModeInfo_FEM.mat``).
    modes : sequence of int, optional
        0-based positions of the modes to keep.
    names : sequence of str, optional

    Returns
    -------
    ModalData

    Examples
    --------
    >>> import os, tempfile, numpy as np, scipy.io
    >>> from skfem_update.io import read_mat
    >>> p = os.path.join(tempfile.mkdtemp(), "m.mat")
    >>> scipy.io.savemat(p, {"lambdaExp": [[(2 * np.pi * 2.0) ** 2]], "psiExp_m": [[1.0], [0.5]],
    ...                      "measDOFs": [[3, 7]]})
    >>> d = read_mat(p)
    >>> d.frequencies_hz, d.dofs
    (array([2.]), (2, 6))
    """
    import scipy.io as sio

    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f".mat file not found: {path}")
    avail = {w[0]: w[1] for w in sio.whosmat(path)}

    def need(name, what, file=path, table=avail):
        if name not in table:
            raise ValueError(f"{file}: no variable {name!r} for {what}; variables: {sorted(table)}")
        return name

    if frequencies is not None and eigenvalues is not None:
        raise ValueError("give frequencies= or eigenvalues=, not both")
    if frequencies is None and eigenvalues is None:
        if "freqExp" in avail:
            frequencies = "freqExp"
        elif "lambdaExp" in avail:
            eigenvalues = "lambdaExp"
        else:
            raise ValueError(f"{path}: no 'freqExp' or 'lambdaExp'; name the variable with frequencies= or "
                             f"eigenvalues= (variables: {sorted(avail)})")
    fname = need(frequencies or eigenvalues, "frequencies" if frequencies else "eigenvalues")
    need(shapes, "mode shapes")
    want = [fname, shapes]

    def std_name(arg, base, label, extra=()):
        if arg is None:
            return None
        if arg == _AUTO:
            for cand in (f"std_{base}",) + tuple(extra):
                if cand in avail:
                    return cand
            return None
        return need(arg, label)

    if frequencies is not None:
        if eigenvalue_std not in (None, _AUTO):
            raise ValueError("eigenvalue_std= needs eigenvalues=; with frequencies= use frequency_std=")
        fstd = std_name(frequency_std, fname, "frequency std")
        lstd = None
    else:
        if frequency_std not in (None, _AUTO):
            raise ValueError("frequency_std= needs frequencies=; with eigenvalues= use eigenvalue_std=")
        lstd = std_name(eigenvalue_std, fname, "eigenvalue std")
        fstd = None
    sstd = std_name(shape_std, shapes, "shape std", (f"std_{shapes[:-2]}",) if shapes.endswith("_m") else ())
    want += [v for v in (fstd, lstd, sstd) if v is not None]
    dof_src = None
    if isinstance(dofs, str):
        if dofs_file is not None:
            dfile = os.fspath(dofs_file)
            if not os.path.exists(dfile):
                raise FileNotFoundError(f".mat file not found: {dfile}")
            dtab = {w[0]: w[1] for w in sio.whosmat(dfile)}
            need(dofs, "measured DOF", dfile, dtab)
            dof_src = np.asarray(sio.loadmat(dfile, variable_names=[dofs])[dofs])
        else:
            if dofs not in avail:
                raise ValueError(f"{path}: no variable {dofs!r} for the measured DOF (variables: {sorted(avail)}); "
                                 "pass dofs_file= (the file holding it) or the indices as an array")
            want.append(dofs)
    elif dofs is None:
        raise ValueError("read_mat needs dofs: a variable name or the measured DOF indices")
    else:
        if dofs_file is not None:
            raise ValueError("dofs_file= names the file of a dofs variable; with dofs given as an array omit it")
        dof_src = np.asarray(dofs)
    vals = sio.loadmat(path, variable_names=list(dict.fromkeys(want)))
    if dof_src is None:
        dof_src = np.asarray(vals[dofs])

    f = np.asarray(vals[fname]).ravel()
    if np.iscomplexobj(f):
        raise ValueError(f"{fname} is complex; expected real frequencies/eigenvalues")
    f = f.astype(float)
    fs = None
    if eigenvalues is not None:
        lam = f
        small = np.abs(lam) <= 1e-9 * max(1.0, float(np.max(np.abs(lam))))
        lam = np.where(small, 0.0, lam)
        if np.any(lam < 0):
            raise ValueError(f"{fname} has negative eigenvalues {lam[lam < 0].tolist()}")
        f = np.sqrt(lam) / (2 * np.pi)
        if lstd is not None:
            sl = np.asarray(vals[lstd], dtype=float).ravel()
            if sl.shape != f.shape:
                raise ValueError(f"{lstd} has {sl.size} entries for {f.size} eigenvalues")
            fs = np.where(f > 0, sl / (8 * np.pi ** 2 * np.where(f > 0, f, 1.0)), np.sqrt(np.abs(sl)) / (2 * np.pi))
    elif fstd is not None:
        fs = np.asarray(vals[fstd], dtype=float).ravel()
        if fs.shape != f.shape:
            raise ValueError(f"{fstd} has {fs.size} entries for {f.size} frequencies")
    S = np.asarray(vals[shapes])
    if S.ndim == 1:
        S = S[:, None]
    if S.ndim != 2:
        raise ValueError(f"{shapes} must be a 2-D array (n_measured, r), got shape {S.shape}")
    idx = np.asarray(dof_src).ravel()
    if idx.size and not np.all(np.equal(np.mod(idx.astype(float), 1), 0)):
        raise ValueError(f"measured DOF indices must be integers, got {idx[:5].tolist()} ...")
    idx = idx.astype(np.int64)
    if S.shape[1] != f.size:
        hint = " (it looks transposed: shapes must be (n_measured, r))" if S.shape[0] == f.size else ""
        raise ValueError(f"{shapes} has shape {S.shape} but there are {f.size} modes{hint}")
    if S.shape[0] != idx.size:
        raise ValueError(f"{shapes} has {S.shape[0]} rows but {idx.size} measured DOF were given")
    if one_based:
        if idx.size and idx.min() < 1:
            raise ValueError(f"one_based=True but the DOF indices contain {int(idx.min())} (< 1)")
        idx0 = idx - 1
    else:
        if idx.size and idx.min() < 0:
            raise ValueError(f"DOF indices must be >= 0, got {int(idx.min())}")
        idx0 = idx
    labels = [_map_dof(i0, dof_map, int(i)) for i0, i in zip(idx0, idx)]
    sd = None
    if sstd is not None:
        sd = np.asarray(vals[sstd], dtype=float)
        if sd.shape != S.shape:
            raise ValueError(f"shape std {sstd!r} has shape {sd.shape}, shapes have {S.shape} "
                             "(pass shape_std=None to ignore it)")
    if np.iscomplexobj(S):
        S, info = complex_to_real(S, return_info=True)
        _warn_complexity(info, path, complexity_warning)
    S = S.astype(float)
    data = ModalData(frequencies_hz=f, shapes=S, dofs=labels, shape_std=sd, frequency_std=fs,
                     names=tuple(names) if names is not None else ())
    if modes is not None:
        modes = [int(m) for m in modes]
        bad = [m for m in modes if not 0 <= m < data.n_modes]
        if bad:
            raise ValueError(f"modes {bad} not available: the file has {data.n_modes} modes")
        data = data.select(modes)
    return data


# ---------------------------------------------------------------------------------- CSV
_STD = "std:"


def write_csv(path, data: ModalData) -> str:
    """Write modal data as CSV (layout: see :func:`read_csv`); values are written exactly (repr).

    Examples
    --------
    >>> import os, tempfile, numpy as np
    >>> from skfem_update import ModalData
    >>> from skfem_update.io import write_csv, read_csv
    >>> d = ModalData(frequencies_hz=[1.5, 3.0], shapes=[[1.0, 0.2], [0.5, -1.0]], dofs=[(0, "uy"), 7])
    >>> p = write_csv(os.path.join(tempfile.mkdtemp(), "d.csv"), d)
    >>> print(open(p).read().strip())
    node,dof,mode 1,mode 2
    frequency_hz,,1.5,3.0
    0,uy,1.0,0.2
    ,7,0.5,-1.0
    >>> read_csv(p).dofs
    ((0, 'uy'), 7)
    """
    if not isinstance(data, ModalData):
        raise ValueError(f"write_csv needs a ModalData, got {type(data).__name__}")
    for n in data.names:
        if n.startswith(_STD) or n in ("node", "dof") or "\n" in n:
            raise ValueError(f"mode name {n!r} cannot be a CSV column name here")
    r = data.n_modes
    has_s = data.shape_std is not None
    head = ["node", "dof", *data.names] + ([_STD + n for n in data.names] if has_s else [])
    pad = [""] * (r if has_s else 0)
    path = os.fspath(path)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(head)
        w.writerow(["frequency_hz", "", *[repr(float(x)) for x in data.frequencies_hz]] + pad)
        if data.frequency_std is not None:
            w.writerow(["frequency_std", "", *[repr(float(x)) for x in data.frequency_std]] + pad)
        for j, d in enumerate(data.dofs):
            lead = [str(d[0]), d[1]] if isinstance(d, tuple) else ["", str(d)]
            row = lead + [repr(float(x)) for x in data.shapes[j]]
            if has_s:
                row += [repr(float(x)) for x in data.shape_std[j]]
            w.writerow(row)
    return path


def read_csv(path, modes: Sequence[int] | None = None) -> ModalData:
    """Read modal data from CSV.

    Layout (comma separated; lines starting with ``#`` are comments)::

        node,dof,<mode name 1>,...,<mode name r>[,std:<mode name 1>,...,std:<mode name r>]
        frequency_hz,,f_1,...,f_r
        frequency_std,,s_1,...,s_r                    (optional row)
        <node>,<dof name>,phi_1,...,phi_r[,std_1,...,std_r]   (one row per measured DOF)
        ,<free-DOF index>,phi_1,...                   (DOF given as an int index)

    The header names the modes; ``std:`` columns (all or none, same order as the modes)
    hold shape standard deviations. Frequencies are in Hz. Every row must have the
    header's number of cells; ``std:`` cells of the frequency rows are left empty.

    Parameters
    ----------
    path : str or path-like
    modes : sequence of int, optional
        0-based positions of the modes to keep.

    Returns
    -------
    ModalData
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"CSV file not found: {path}")
    with open(path, newline="") as fh:
        rows = [(k + 1, row) for k, row in enumerate(csv.reader(fh))
                if row and not row[0].lstrip().startswith("#") and any(c.strip() for c in row)]
    if not rows:
        raise ValueError(f"{path}: empty CSV")
    ln, head = rows[0]
    head = [c.strip() for c in head]
    if head[:2] != ["node", "dof"]:
        raise ValueError(f"{path}, line {ln}: the header must start with 'node,dof', got {head[:2]}")
    rest = head[2:]
    stds = [c for c in rest if c.startswith(_STD)]
    mnames = [c for c in rest if not c.startswith(_STD)]
    r = len(mnames)
    if r == 0:
        raise ValueError(f"{path}, line {ln}: no mode columns in the header")
    if rest[:r] != mnames or (stds and stds != [_STD + n for n in mnames]):
        raise ValueError(f"{path}, line {ln}: header must list the modes, then (optionally) 'std:<mode>' for "
                         f"every mode in the same order; got {rest}")
    has_s = bool(stds)
    ncol = 2 + r * (2 if has_s else 1)

    def num(cell, ln, what):
        try:
            v = float(cell)
        except ValueError as e:
            raise ValueError(f"{path}, line {ln}: {what} {cell!r} is not a number") from e
        return v

    freqs = fstd = None
    dofs, S, SD = [], [], []
    for ln, row in rows[1:]:
        row = [c.strip() for c in row]
        if len(row) != ncol:
            raise ValueError(f"{path}, line {ln}: {len(row)} cells, the header has {ncol}")
        key = row[0]
        if key in ("frequency_hz", "frequency_std"):
            if row[1]:
                raise ValueError(f"{path}, line {ln}: the dof cell of a {key} row must be empty")
            vals = [num(c, ln, key) for c in row[2:2 + r]]
            if has_s and any(row[2 + r:]):
                raise ValueError(f"{path}, line {ln}: std cells of the {key} row must be empty")
            if key == "frequency_hz":
                if freqs is not None:
                    raise ValueError(f"{path}, line {ln}: second frequency_hz row")
                freqs = vals
            else:
                if fstd is not None:
                    raise ValueError(f"{path}, line {ln}: second frequency_std row")
                fstd = vals
            continue
        if key == "":
            try:
                dofs.append(int(row[1]))
            except ValueError as e:
                raise ValueError(f"{path}, line {ln}: with an empty node cell the dof cell must be an int "
                                 f"index, got {row[1]!r}") from e
        else:
            try:
                node = int(key)
            except ValueError as e:
                raise ValueError(f"{path}, line {ln}: node {key!r} is not an integer (or 'frequency_hz', "
                                 "'frequency_std')") from e
            if not row[1]:
                raise ValueError(f"{path}, line {ln}: missing dof name for node {node}")
            dofs.append((node, row[1]))
        S.append([num(c, ln, "shape value") for c in row[2:2 + r]])
        if has_s:
            SD.append([num(c, ln, "shape std") for c in row[2 + r:]])
    if freqs is None:
        raise ValueError(f"{path}: no frequency_hz row")
    if not S:
        raise ValueError(f"{path}: no measured DOF rows")
    data = ModalData(frequencies_hz=freqs, shapes=np.array(S), dofs=dofs,
                     shape_std=np.array(SD) if has_s else None, frequency_std=fstd, names=tuple(mnames))
    if modes is not None:
        data = data.select([int(m) for m in modes])
    return data
