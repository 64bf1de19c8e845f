"""Reading and writing skeletal structures (trusses, frames) as meshio meshes.

File layout (any format meshio reads and writes with point and cell data; use VTK XML
``.vtu``, which meshio writes base64-binary by default, so every float64 round-trips
bit for bit and ParaView opens the file):

- points: node coordinates, always 3-D (z = 0 for planar structures);
- one ``"line"`` cell block: the members, row e = element e;
- cell data, one value per member: every parameter of the kind (``E``, ``A``, ``rho``;
  ``I`` for frame2d; ``Iy``, ``Iz``, ``nu`` for frame3d); ``orientation`` (frame3d: each
  member's local z axis, 3 components); ``mass_<name>`` when the value used for M
  differs from the one used for K (after a stiffness-only update); ``skeletal_kind``
  (1 truss2d, 2 frame2d, 3 frame3d) and ``consistent_mass`` (0 lumped, 1 consistent),
  constant over the members;
- point data ``fixed_<dof>`` (int8, 1 = fixed) for every DOF name of the kind.

Kind and mass type are cell data rather than field data because meshio's VTU writer
drops field data; :func:`read_skeletal` also accepts them as field data (other
formats). A plain meshio file with line cells and property cell data can be read too,
with ``kind`` (and any missing property) given by the caller.

The paper's structures (Sec. V) are files in this format: :mod:`skfem_update.gallery`.
"""
from __future__ import annotations

from pathlib import Path
import os
from typing import Any

import numpy as np

from .parametric import DOF_NAMES, ParametricModel

__all__ = ["read_skeletal", "write_skeletal", "SKELETAL_KINDS"]

#: kind -> (parameter names, DOF names)
SKELETAL_KINDS = {
    "truss2d": (("E", "A", "rho"), ("ux", "uy")),
    "frame2d": (("E", "A", "I", "rho"), ("ux", "uy", "rz")),
    "frame3d": (("E", "A", "Iy", "Iz", "nu", "rho"), DOF_NAMES),
}
_KIND_CODE = {"truss2d": 1, "frame2d": 2, "frame3d": 3}
_CODE_KIND = {v: k for k, v in _KIND_CODE.items()}
_MASS_CODE = {"lumped": 0, "consistent": 1}
_CODE_MASS = {v: k for k, v in _MASS_CODE.items()}

def _meshio():
    try:
        import meshio
    except ImportError as e:  # pragma: no cover - meshio is a core dependency
        raise ImportError("meshio is required for reading and writing meshes; pip install skfem-update") from e
    return meshio


def _constructor(kind):
    from . import skeletal
    return {"truss2d": skeletal.truss2d, "frame2d": skeletal.frame2d, "frame3d": skeletal.frame3d}[kind]


def write_skeletal(path: str | os.PathLike, model: ParametricModel, file_format: str | None = None) -> Path:
    """Write a skeletal model (truss2d, frame2d, frame3d) as a meshio mesh.

    Parameters
    ----------
    path : str or Path
        Output file; the format follows the suffix (``.vtu`` recommended: lossless binary).
    model : ParametricModel
        Built by :func:`~skfem_update.truss2d`, :func:`~skfem_update.frame2d` or
        :func:`~skfem_update.frame3d` (``model.meta["kind"]``), possibly with changed
        parameters and supports, but with no extra element groups.
    file_format : str, optional
        meshio format name, when the suffix does not tell.

    Returns
    -------
    Path of the written file.

    Examples
    --------
    >>> import tempfile, os, numpy as np, skfem_update as su
    >>> m = su.truss2d([[0, 0], [1, 0], [0, 1]], [[0, 1], [1, 2], [2, 0]], E=[1., 2., 3.], A=1., rho=1.,
    ...                fixed=[0, (1, "uy")])
    >>> with tempfile.TemporaryDirectory() as d:
    ...     p = su.write_skeletal(os.path.join(d, "t.vtu"), m)
    ...     m2 = su.read_skeletal(p)
    >>> bool(abs(m2.K() - m.K()).max() == 0), m2.ndofs
    (True, 3)
    """
    meshio = _meshio()
    kind = (model.meta or {}).get("kind")
    if kind not in SKELETAL_KINDS:
        raise ValueError(f"write_skeletal needs a skeletal model (meta['kind'] in {list(SKELETAL_KINDS)}), "
                         f"got kind {kind!r}")
    if len(model.groups) != 1:
        raise ValueError(f"write_skeletal stores the member group only; the model has {len(model.groups)} "
                         f"groups ({[g.name for g in model.groups]})")
    names, dof_names = SKELETAL_KINDS[kind]
    g = model.groups[0]
    if set(g.params) != set(names):
        raise ValueError(f"a {kind} model has parameters {list(names)}, this one has {list(g.params)}")
    mass = model.meta.get("mass", "lumped")
    if mass not in _MASS_CODE:
        raise ValueError(f"unknown mass type {mass!r} in model.meta")
    X = np.asarray(model.points, dtype=float)
    pts = np.zeros((X.shape[0], 3))
    pts[:, :X.shape[1]] = X
    cells = np.asarray(model.cells, dtype=np.int64)
    ne = cells.shape[0]
    cd = {n: [np.asarray(g.params[n], dtype=float).copy()] for n in names}
    for n in names:
        if not np.array_equal(g.mass_params[n], g.params[n]):
            cd[f"mass_{n}"] = [np.asarray(g.mass_params[n], dtype=float).copy()]
    if kind == "frame3d":
        ori = model.meta.get("orientation")
        if ori is None:
            raise ValueError("frame3d model without meta['orientation'] (member axes); rebuild it with frame3d")
        cd["orientation"] = [np.asarray(ori, dtype=float).reshape(ne, 3).copy()]
    cd["skeletal_kind"] = [np.full(ne, _KIND_CODE[kind], dtype=np.int32)]
    cd["consistent_mass"] = [np.full(ne, _MASS_CODE[mass], dtype=np.int32)]
    if tuple(model.dof_names) != tuple(dof_names):
        raise ValueError(f"a {kind} model has DOF {list(dof_names)}, this one has {list(model.dof_names)}")
    fixed = model.fixed[model.dof_table]            # (nnodes, ndpn)
    pd = {f"fixed_{d}": fixed[:, k].astype(np.int8) for k, d in enumerate(dof_names)}
    mesh = meshio.Mesh(pts, [("line", cells)], point_data=pd, cell_data=cd)
    path = Path(path)
    meshio.write(path, mesh, file_format=file_format)
    return path


def _as_per_member(name, v, ne):
    a = np.asarray(v, dtype=float)
    if a.ndim == 2 and a.shape[1] == 1:
        a = a[:, 0]
    if a.ndim not in (0, 1) or (a.ndim == 1 and a.size != ne):
        raise ValueError(f"cell data {name!r} must hold one value per member ({ne}), got shape {a.shape}")
    return a


def read_skeletal(path: str | os.PathLike, kind: str | None = None, mass: str | None = None,
                  **overrides: Any) -> ParametricModel:
    """Read a skeletal model written by :func:`write_skeletal`, or any meshio line mesh.

    Parameters
    ----------
    path : str or Path
        A file meshio reads, with ``"line"`` cells (the members, in order).
    kind : {"truss2d", "frame2d", "frame3d"}, optional
        Needed when the file does not record it; must agree with the file when it does.
    mass : {"lumped", "consistent"}, optional
        Overrides the file's mass type (default: the file's, else ``"lumped"``).
    **overrides
        Member properties (``E=..., A=...``: scalar or one per member) replacing or
        completing the file's cell data, ``fixed=`` (as in the constructors) replacing the
        file's supports, ``orientation=`` for frame3d.

    Returns
    -------
    ParametricModel
        Same K and M as the model that was written (bit for bit with ``.vtu``).

    Examples
    --------
    >>> import tempfile, os, meshio, numpy as np, skfem_update as su
    >>> mesh = meshio.Mesh(np.array([[0., 0.], [1., 0.], [1., 1.]]), [("line", np.array([[0, 1], [1, 2], [0, 2]]))],
    ...                    cell_data={"E": [np.array([1., 1., 2.])]})
    >>> with tempfile.TemporaryDirectory() as d:
    ...     meshio.write(os.path.join(d, "plain.vtu"), mesh)
    ...     m = su.read_skeletal(os.path.join(d, "plain.vtu"), kind="truss2d", A=1.0, rho=1.0, fixed=[0])
    >>> m.ndofs, m.parameters["E"].tolist()
    (4, [1.0, 1.0, 2.0])
    """
    mesh, members, cdata, fdata = _read_members(path)
    ne = members.shape[0]
    kind = _file_kind(path, fdata, cdata, kind)
    mass = _file_mass(path, fdata, cdata) if mass is None else mass
    names, dof_names = SKELETAL_KINDS[kind]
    allowed = set(names) | {"fixed", "orientation"}
    unknown = set(overrides) - allowed
    if unknown:
        raise ValueError(f"unknown arguments {sorted(unknown)} for a {kind} model; allowed: {sorted(allowed)}")
    nodes = _nodes(path, mesh, kind)
    props, mprops = _member_properties(path, names, cdata, overrides, ne)
    fixed = overrides["fixed"] if "fixed" in overrides else _supports(path, mesh, dof_names, nodes.shape[0])
    extra = _orientation(kind, cdata, overrides, ne)
    ctor = _constructor(kind)
    if mprops:
        vals = {n: mprops.get(n, props[n]) for n in names}
        model = ctor(nodes, members, **vals, mass=mass, fixed=fixed, **extra)
        return model.with_parameters(stiffness_only=True, **{n: props[n] for n in names})
    return ctor(nodes, members, **props, mass=mass, fixed=fixed, **extra)


def _mesh_formats(p: Path) -> list:
    """meshio's format names for the file's suffixes (``.vtu``, ``.msh``, ``.xdmf``, ...), as meshio reads them."""
    meshio = _meshio()
    formats, ext = [], ""
    for suffix in reversed(p.suffixes):
        ext = (suffix + ext).lower()
        formats += meshio.extension_to_filetypes.get(ext, [])
    return formats


def _why_unreadable(p: Path, fmt: str, said: str) -> str:
    """What is wrong with a file meshio could not read as ``fmt``, as precisely as can be told."""
    if p.stat().st_size == 0:
        return "the file is empty (0 bytes)"
    if fmt in ("vtu", "xdmf") or p.suffix.lower() in (".vtu", ".xdmf", ".xmf"):
        import xml.etree.ElementTree as ET
        try:
            ET.parse(p)
        except ET.ParseError as e:
            line, col = e.position
            return f"line {line}, column {col}: not well-formed XML ({str(e).split(': line')[0]}): damaged or truncated"
    return said or "damaged, truncated or not in this format"


def _meshio_read(path):
    """``meshio.read(path)``; a file meshio cannot read ends in a DataFileError naming file, format and problem.

    meshio reports a failed read by printing the reason and raising ``SystemExit(1)``, which
    ``except Exception`` does not catch; its readers raise many other types on damaged files.
    """
    import contextlib
    import io

    from ..errors import DataFileError
    meshio = _meshio()
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"mesh file not found: {p}")
    if p.is_dir():
        raise DataFileError(p, "", "is a folder, not a mesh file")
    formats = _mesh_formats(p)
    if not formats:
        what = f"the suffix {p.suffix!r} names" if p.suffix else "a file without a suffix names"
        raise DataFileError(p, "", f"{what} no mesh format meshio reads; skeletal models are written as .vtu "
                            "(write_skeletal); meshio also reads .vtk, .msh, .xdmf, .med, .inp, .obj, ...")
    problems = []
    for fmt in formats:
        said = io.StringIO()
        try:
            with contextlib.redirect_stdout(said), contextlib.redirect_stderr(io.StringIO()):
                return meshio.read(p, file_format=fmt)
        except SystemExit:
            problems.append(f"as {fmt}: {_why_unreadable(p, fmt, said.getvalue().strip())}")
        except Exception as e:  # noqa: BLE001 - meshio's readers raise any type on a damaged file
            problems.append(f"as {fmt}: {_why_unreadable(p, fmt, f'{type(e).__name__}: {e}')}")
    raise DataFileError(p, "", "meshio cannot read the mesh " + "; ".join(problems))


def _read_members(path):
    """(mesh, members (ne, 2), cell data, field data) of the file's ``"line"`` cells, in order."""
    mesh = _meshio_read(path)
    blocks = [i for i, c in enumerate(mesh.cells) if c.type == "line"]
    if not blocks:
        raise ValueError(f"{path}: no 'line' cells (members) in the mesh; found {[c.type for c in mesh.cells]}")
    members = np.concatenate([mesh.cells[i].data for i in blocks]).astype(np.int64)
    n = len(mesh.points)
    bad = np.flatnonzero((members < 0).any(axis=1) | (members >= n).any(axis=1))
    if bad.size:
        raise ValueError(f"{path}: members {bad[:10].tolist()} refer to nodes {members[bad[0]].tolist()}, ... outside "
                         f"the file's {n} points (a damaged connectivity)")
    cdata = {}
    for name, arrs in mesh.cell_data.items():
        parts = [np.asarray(arrs[i]) for i in blocks]
        cdata[name] = np.concatenate(parts)
    fdata = {k: np.asarray(v).ravel() for k, v in (mesh.field_data or {}).items()}
    return mesh, members, cdata, fdata


def _meta_code(path, fdata, cdata, key):
    """An integer the writer recorded (field data, or cell data constant over the members), else None."""
    if key in fdata and fdata[key].size:
        return int(fdata[key][0])
    if key in cdata:
        vals = np.unique(np.asarray(cdata[key]).ravel())
        if vals.size != 1:
            raise ValueError(f"{path}: cell data {key!r} must be constant over the members, got {vals.tolist()}")
        return int(vals[0])
    return None


def _file_kind(path, fdata, cdata, kind):
    """The structure kind: the one asked for, checked against the file's, else the file's."""
    code = _meta_code(path, fdata, cdata, "skeletal_kind")
    file_kind = None
    if code is not None:
        if code not in _CODE_KIND:
            raise ValueError(f"{path}: unknown skeletal_kind code {code} (known: {_CODE_KIND})")
        file_kind = _CODE_KIND[code]
    if kind is None:
        if file_kind is None:
            raise ValueError(f"{path} does not record the structure kind; pass kind= one of {list(SKELETAL_KINDS)}")
        return file_kind
    if kind not in SKELETAL_KINDS:
        raise ValueError(f"unknown kind {kind!r}; known: {list(SKELETAL_KINDS)}")
    if file_kind is not None and file_kind != kind:
        raise ValueError(f"{path} holds a {file_kind} model, but kind={kind!r} was asked for")
    return kind


def _file_mass(path, fdata, cdata):
    """The file's mass type ("lumped" when it records none)."""
    mcode = _meta_code(path, fdata, cdata, "consistent_mass")
    if mcode is not None and mcode not in _CODE_MASS:
        raise ValueError(f"{path}: unknown consistent_mass code {mcode}")
    return "lumped" if mcode is None else _CODE_MASS[mcode]


def _nodes(path, mesh, kind):
    """Node coordinates in the model's dimension (a planar model needs z = 0)."""
    pts = np.asarray(mesh.points, dtype=float)
    if not np.all(np.isfinite(pts)):
        bad = np.flatnonzero(~np.all(np.isfinite(pts), axis=1))
        raise ValueError(f"{path}: node coordinates are NaN or inf at nodes {bad[:10].tolist()}")
    dim = 2 if kind in ("truss2d", "frame2d") else 3
    if pts.shape[1] < dim:
        raise ValueError(f"{path}: a {kind} model needs {dim}-D points, the file has {pts.shape[1]}-D")
    if np.any(pts[:, dim:] != 0):
        raise ValueError(f"{path}: a planar {kind} model needs z = 0 at every node")
    return pts[:, :dim]


def _member_properties(path, names, cdata, overrides, ne):
    """(properties, mass-only properties ``mass_<name>``) per member: arguments first, then cell data."""
    props, mprops = {}, {}
    for n in names:
        if n in overrides:
            props[n] = overrides[n]
        elif n in cdata:
            props[n] = _as_per_member(n, cdata[n], ne)
        else:
            raise ValueError(f"{path}: member property {n!r} is neither in the file's cell data "
                             f"(has {sorted(cdata)}) nor given as an argument")
        if n not in overrides and f"mass_{n}" in cdata:
            mprops[n] = _as_per_member(f"mass_{n}", cdata[f"mass_{n}"], ne)
    return props, mprops


def _supports(path, mesh, dof_names, n_nodes):
    """The file's supports: (node, dof) for every nonzero ``fixed_<dof>`` point value."""
    fixed = []
    for d in dof_names:
        key = f"fixed_{d}"
        if key in mesh.point_data:
            col = np.asarray(mesh.point_data[key]).ravel()
            if col.size != n_nodes:
                raise ValueError(f"{path}: point data {key!r} has {col.size} values for {n_nodes} nodes")
            fixed += [(int(i), d) for i in np.flatnonzero(col)]
    return fixed


def _orientation(kind, cdata, overrides, ne) -> dict:
    """``{"orientation": ...}`` for a frame3d (argument, else cell data); nothing for other kinds."""
    if kind != "frame3d":
        if "orientation" in overrides:
            raise ValueError(f"orientation applies to frame3d models only, not {kind}")
        return {}
    ori = overrides.get("orientation", cdata.get("orientation"))
    if ori is not None:
        ori = np.asarray(ori, dtype=float)
        if ori.ndim == 2 and ori.shape != (ne, 3):
            raise ValueError(f"orientation must be a 3-vector or one per member ({ne}, 3), got {ori.shape}")
    return {"orientation": ori}
