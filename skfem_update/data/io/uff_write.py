"""Writing universal files (UFF): mode shapes as dataset 55 with the nodes as dataset 15 or 2411.

Writing uses ``pyuff`` (optional: ``pip install skfem-update[uff]``). A measured component
that is zero in every mode is written as ``-0.0`` so that :func:`~skfem_update.data.io.read_uff`
reads it back as measured (``+0`` is the padding of unmeasured directions), and ID line 3
records ``skfem-update node_offset=<k>`` so that node labels and mode names read back exactly.
"""
from __future__ import annotations

import os
import warnings

import numpy as np

from ..modal import ModalData

__all__ = ["write_uff", "write_uff_shapes"]

_DIR_NAMES = ("ux", "uy", "uz", "rx", "ry", "rz")


def _pyuff(action: str = "read"):
    try:
        import pyuff
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError(f"pyuff is required to {action} UFF files; pip install skfem-update[uff]") from e
    return pyuff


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
