"""MATLAB .mat reader (v4, v6, v7 via scipy.io; v7.3 HDF5 files are refused with advice)."""
from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from ..modal import ModalData
from ._common import build_modal_data, existing_file
from .complex import complex_to_real, warn_complexity
from ...errors import DataFileError
from .labels import parse_dof_label
from .mat_check import check_v5

__all__ = ["read_mat"]

_AUTO = "auto"
_V73 = "MATLAB v7.3 (HDF5) files are not supported; save with -v7 (save(name, ..., '-v7')) or -v6"


def _is_hdf5(path: str) -> bool:
    with open(path, "rb") as fh:
        head = fh.read(520)
    return head.startswith(b"MATLAB 7.3") or head[512:520] == b"\x89HDF\r\n\x1a\n" or head[:8] == b"\x89HDF\r\n\x1a\n"


def _variables(path: str) -> dict:
    """Variable name -> MATLAB shape, from the file's directory (scipy.io.whosmat)."""
    import scipy.io as sio

    if _is_hdf5(path):
        raise DataFileError(path, "", _V73)
    try:
        major = sio.matlab.matfile_version(path)[0]
    except Exception as e:
        raise DataFileError(path, "header", f"not a MATLAB .mat file, or truncated in its header "
                            f"({type(e).__name__}: {e})") from e
    if major == 2:
        raise DataFileError(path, "", _V73)
    if major == 1:
        check_v5(path)                          # scipy's compiled reader can crash on damaged tags
    try:
        return {w[0]: w[1] for w in sio.whosmat(path)}
    except NotImplementedError as e:            # scipy's own v7.3 detection
        raise DataFileError(path, "", _V73) from e
    except Exception as e:                      # scipy raises many types on damaged files
        raise DataFileError(path, "", f"not a readable MATLAB .mat file ({type(e).__name__}: {e})") from e


def _root(name: str) -> str:
    """The variable of a reference ``"var"`` or ``"var.field.field"`` (a field of a MATLAB struct)."""
    return name.split(".")[0]


def _load(path: str, names: list) -> dict:
    """The named variables (a struct field loads its struct); a failure of scipy.io.loadmat is a DataFileError."""
    import scipy.io as sio

    names = list(dict.fromkeys(_root(n) for n in names))
    try:
        vals = sio.loadmat(path, variable_names=names)
    except Exception as e:
        raise DataFileError(path, f"variables {names}", f"cannot be read, the file is damaged "
                            f"({type(e).__name__}: {e})") from e
    missing = [n for n in names if n not in vals]
    if missing:
        raise DataFileError(path, f"variables {missing}", "listed in the file's directory but could not be read")
    return vals


def _get(path: str, vals: dict, name: str):
    """The value of a variable or of a field of a struct variable (``"modal.freq"``)."""
    parts = name.split(".")
    v = vals[parts[0]]
    for k, f in enumerate(parts[1:], 1):
        owner = ".".join(parts[:k])
        fields = getattr(getattr(v, "dtype", None), "names", None)
        if not fields:
            raise DataFileError(path, f"variable {owner!r}", f"is not a struct, so it has no field {f!r}")
        if f not in fields:
            raise DataFileError(path, f"variable {owner!r}", f"struct has no field {f!r} (fields: {list(fields)})")
        if v.size != 1:
            raise DataFileError(path, f"variable {owner!r}", f"is a struct array of {v.size} elements; fields of a "
                                "single struct are read")
        v = v[f].flat[0]
    return v


def _numeric(path: str, vals: dict, name: str, what: str, allow_complex: bool = False) -> np.ndarray:
    """Variable ``name`` (or struct field ``"var.field"``) as a finite, non-empty float (or complex) array."""
    return _as_numeric(path, _get(path, vals, name), name, what, allow_complex)


def _as_numeric(path: str, v, name: str, what: str, allow_complex: bool = False) -> np.ndarray:
    import scipy.sparse as sp

    if sp.issparse(v):
        v = v.toarray()
    v = np.asarray(v)
    where = f"variable {name!r}"
    if v.dtype.kind not in "biufc":
        kind = (f"a struct with fields {list(v.dtype.names)} (name one as '{name}.{v.dtype.names[0]}')"
                if v.dtype.names else "a char array" if v.dtype.kind in "US" else
                "a cell array" if v.dtype.kind == "O" else f"dtype {v.dtype}")
        raise DataFileError(path, where, f"{what} must be a numeric array, got {kind}")
    if v.size == 0:
        raise DataFileError(path, where, f"{what} is empty (shape {v.shape})")
    if v.dtype.kind == "c" and not allow_complex:
        raise DataFileError(path, where, f"{what} is complex; expected real values")
    v = v.astype(complex if v.dtype.kind == "c" else float)
    if not np.all(np.isfinite(v)):
        bad = np.argwhere(~np.isfinite(v))[:5].tolist()
        raise DataFileError(path, where, f"{what} contains NaN or inf at {bad}")
    return v


def _map_dof(path, idx0, dof_map, shown):
    if dof_map is None:
        return int(idx0)
    try:
        out = dof_map(int(idx0)) if callable(dof_map) else dof_map[int(idx0)]
    except (KeyError, IndexError) as e:
        raise DataFileError(path, "measured DOF", f"measured DOF {shown} (0-based index {idx0}) is not in dof_map") from e
    return tuple(out) if isinstance(out, (tuple, list)) else int(out)


def _need(name, what, path, table):
    if _root(name) not in table:
        raise DataFileError(path, "", f"no variable {name!r} for {what}; variables: {sorted(table)}")
    return name


def _std_name(arg, base, label, path, avail, extra=()):
    if arg is None:
        return None
    if arg == _AUTO:
        return next((c for c in (f"std_{base}",) + tuple(extra) if c in avail), None)
    return _need(arg, label, path, avail)


def _variable_names(path, avail, frequencies, eigenvalues, shapes, frequency_std, eigenvalue_std, shape_std):
    """Resolve which variables hold frequencies or eigenvalues, shapes and the standard deviations."""
    if frequencies is not None and eigenvalues is not None:
        raise ValueError("give frequencies= or eigenvalues=, not both")
    if frequencies is None and eigenvalues is None:
        if "freqExp" in avail:
            frequencies = "freqExp"
        elif "lambdaExp" in avail:
            eigenvalues = "lambdaExp"
        else:
            raise DataFileError(path, "", "no 'freqExp' or 'lambdaExp'; name the variable with frequencies= or "
                                f"eigenvalues= (variables: {sorted(avail)})")
    fname = _need(frequencies or eigenvalues, "frequencies" if frequencies else "eigenvalues", path, avail)
    _need(shapes, "mode shapes", path, avail)
    if frequencies is not None:
        if eigenvalue_std not in (None, _AUTO):
            raise ValueError("eigenvalue_std= needs eigenvalues=; with frequencies= use frequency_std=")
        fstd, lstd = _std_name(frequency_std, fname, "frequency std", path, avail), None
    else:
        if frequency_std not in (None, _AUTO):
            raise ValueError("frequency_std= needs frequencies=; with eigenvalues= use eigenvalue_std=")
        fstd, lstd = None, _std_name(eigenvalue_std, fname, "eigenvalue std", path, avail)
    extra = (f"std_{shapes[:-2]}",) if shapes.endswith("_m") else ()
    sstd = _std_name(shape_std, shapes, "shape std", path, avail, extra)
    return {"f": fname, "eig": eigenvalues is not None, "fstd": fstd, "lstd": lstd, "sstd": sstd}


def _dof_source(path, avail, dofs, dofs_file):
    """(file, variable) holding the DOF indices, or (None, array) for indices given directly."""
    if isinstance(dofs, str):
        if dofs_file is not None:
            dfile = existing_file(dofs_file, ".mat")
            _need(dofs, "measured DOF", dfile, _variables(dfile))
            return dfile, dofs
        if _root(dofs) not in avail:
            raise DataFileError(path, "", f"no variable {dofs!r} for the measured DOF (variables: {sorted(avail)}); "
                                "pass dofs_file= (the file holding it) or the indices as an array")
        return path, dofs
    if dofs is None:
        raise ValueError("read_mat needs dofs: a variable name or the measured DOF indices")
    if dofs_file is not None:
        raise ValueError("dofs_file= names the file of a dofs variable; with dofs given as an array omit it")
    return None, np.asarray(dofs)


def _frequencies(path, vals, names):
    """Frequencies in Hz and their std (or None) from the frequency or eigenvalue variables."""
    fname = names["f"]
    f = _numeric(path, vals, fname, "eigenvalues" if names["eig"] else "frequencies").ravel()
    fs = None
    if names["eig"]:
        lam = np.where(np.abs(f) <= 1e-9 * max(1.0, float(np.max(np.abs(f)))), 0.0, f)
        if np.any(lam < 0):
            raise DataFileError(path, f"variable {fname!r}", f"negative eigenvalues {lam[lam < 0].tolist()}")
        f = np.sqrt(lam) / (2 * np.pi)
        if names["lstd"] is not None:
            sl = _numeric(path, vals, names["lstd"], "eigenvalue std").ravel()
            if sl.shape != f.shape:
                raise DataFileError(path, f"variable {names['lstd']!r}", f"{sl.size} entries for {f.size} eigenvalues")
            if np.any(sl < 0):
                raise DataFileError(path, f"variable {names['lstd']!r}", "negative standard deviations")
            fs = np.where(f > 0, sl / (8 * np.pi ** 2 * np.where(f > 0, f, 1.0)), np.sqrt(sl) / (2 * np.pi))
    else:
        if np.any(f < 0):
            raise DataFileError(path, f"variable {fname!r}", f"negative frequencies {f[f < 0].tolist()}")
        if names["fstd"] is not None:
            fs = _numeric(path, vals, names["fstd"], "frequency std").ravel()
            if fs.shape != f.shape:
                raise DataFileError(path, f"variable {names['fstd']!r}", f"{fs.size} entries for {f.size} frequencies")
        if names["unit"] == "rad/s":
            f, fs = f / (2 * np.pi), None if fs is None else fs / (2 * np.pi)
    if fs is not None and np.any(fs < 0):
        raise DataFileError(path, f"variable {names['fstd'] or names['lstd']!r}", "negative standard deviations")
    return f, fs


def _texts(v) -> list | None:
    """The strings of a char matrix, a cell array of strings or a list of str; None for anything else."""
    if isinstance(v, (list, tuple)) and v and all(isinstance(x, str) for x in v):
        return [x.strip() for x in v]
    a = np.asarray(v) if not isinstance(v, str) else np.asarray([v])
    if a.dtype.kind in "US":
        return [str(x).strip() for x in a.ravel()]
    if a.dtype.kind == "O" and a.size:
        out = []
        for x in a.ravel():
            x = np.asarray(x)
            if x.dtype.kind not in "US" or x.size != 1:
                return None
            out.append(str(x.ravel()[0]).strip())
        return out
    return None


def _measured(path, raw, name, one_based, dof_map):
    """DOF labels, row signs and notes of the measured DOF (variable ``name``, None for the ``dofs`` argument):
    indices (mapped by ``dof_map``) or sensor labels."""
    where = "dofs argument" if name is None else f"variable {name!r}"
    texts = _texts(raw)
    if texts is None:
        v = raw if name is None else _as_numeric(path, raw, name, "measured DOF")
        idx0, idx = _dof_indices(path, v, where, one_based)
        return [_map_dof(path, i0, dof_map, int(i)) for i0, i in zip(idx0, idx)], np.ones(idx.size), []
    if dof_map is not None:
        raise ValueError(f"dof_map maps integer DOF indices, but {where} names the measured DOF by text labels "
                         f"({texts[:3]} ...); omit dof_map")
    labels, signs = [], []
    for k, t in enumerate(texts):
        try:
            lab, sign = parse_dof_label(t)
        except ValueError as e:
            raise DataFileError(path, f"{where}, entry {k + 1}", str(e)) from e
        labels.append(lab)
        signs.append(sign)
    signs = np.asarray(signs, dtype=float)
    neg = int(np.sum(signs < 0))
    note = f"measured DOF from the {len(texts)} sensor labels of {where}" + \
        (f"; {neg} measure along a negative axis: their rows are negated" if neg else "")
    return labels, signs, [note]


def _dof_indices(path, src, where, one_based):
    """0-based int indices and the indices as written."""
    idx = np.asarray(src).ravel()
    if idx.size == 0:
        raise DataFileError(path, where, "no measured DOF indices (empty)")
    if idx.dtype.kind not in "biuf" or not np.all(np.isfinite(idx)) or np.any(np.abs(idx) > 2 ** 53):
        raise DataFileError(path, where, f"measured DOF indices must be finite integers, got {idx[:5].tolist()} ...")
    if not np.all(np.equal(np.mod(idx.astype(float), 1), 0)):
        raise DataFileError(path, where, f"measured DOF indices must be integers, got {idx[:5].tolist()} ...")
    idx = idx.astype(np.int64)
    low = 1 if one_based else 0
    if idx.min() < low:
        what = "one_based=True but the DOF indices contain" if one_based else "DOF indices must be >= 0, got"
        raise DataFileError(path, where, f"{what} {int(idx.min())} (< {low})")
    return idx - low, idx


def _shapes(path, vals, name, n_modes, n_dofs):
    S = _numeric(path, vals, name, "mode shapes", allow_complex=True)
    S = S[:, None] if S.ndim == 1 else S
    where = f"variable {name!r}"
    if S.ndim != 2:
        raise DataFileError(path, where, f"must be a 2-D array (n_measured, r), got shape {S.shape}")
    if S.shape[1] != n_modes:
        hint = " (it looks transposed: shapes must be (n_measured, r))" if S.shape[0] == n_modes else ""
        raise DataFileError(path, where, f"has shape {S.shape} but there are {n_modes} modes{hint}")
    if S.shape[0] != n_dofs:
        raise DataFileError(path, where, f"has {S.shape[0]} rows but {n_dofs} measured DOF were given")
    return S


def read_mat(path, frequencies: str | None = None, eigenvalues: str | None = None, shapes: str = "psiExp_m",
             dofs: Any = "measDOFs", one_based: bool = True, dof_map: Mapping | Callable | Sequence | None = None,
             *, frequency_std: str | None = _AUTO, eigenvalue_std: str | None = _AUTO, shape_std: str | None = _AUTO,
             dofs_file=None, modes: Sequence[int] | None = None, names: Sequence[str] | None = None,
             complexity_warning: float | None = 0.05, frequency_unit: str = "Hz") -> ModalData:
    """Read modal data from a MATLAB .mat file (variables named by the caller).

    Parameters
    ----------
    path : str or path-like
    frequencies : str, optional
        Variable with natural frequencies in ``frequency_unit`` (e.g. ``"freqExp"``). Any
        variable name may be a field of a MATLAB struct: ``"modal.freq"``.
    eigenvalues : str, optional
        Variable with eigenvalues ``omega^2`` in (rad/s)^2 (e.g. ``"lambdaExp"``),
        converted to Hz by ``sqrt(lambda) / (2 pi)``. Give one of the two; by default
        ``"freqExp"`` is used if present, else ``"lambdaExp"``.
    shapes : str
        Variable with the shapes, ``(n_measured, r)``. Complex shapes are converted with
        :func:`complex_to_real`.
    dofs : str or array_like
        Variable with the measured DOF (in this file, or in ``dofs_file``), or the DOF
        themselves: integer indices, or sensor labels as text (a char matrix, a cell array
        of strings or a list of str) such as ``'12:+X'``, ``'12Z-'``, ``'pt7:-RZ'`` or
        ``'12:-3'`` (UFF direction codes 1-6). A label becomes ``(node, dof_name)``; a
        sensor along a negative axis has its shape row negated (``data.notes`` says how
        many).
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
    complexity_warning : float or None
        Warn when complex-to-real conversion discards more than this fraction of a mode.
    frequency_unit : {"Hz", "rad/s"}
        Unit of the ``frequencies`` variable (and its std); rad/s values are divided by
        2 pi.

    Returns
    -------
    ModalData

    Raises
    ------
    FileNotFoundError
        No such file.
    DataFileError
        (a ValueError) naming the file, the variable and the problem: a damaged or
        non-MAT file, a MATLAB v7.3 (HDF5) file (not supported: save with ``-v7``), a
        missing, empty, non-numeric or non-finite variable (a struct: the message lists
        its fields), a struct field that does not exist, a sensor label that is not one of
        the forms read (the message lists them), inconsistent sizes.

    Examples
    --------
    >>> import os, tempfile, numpy as np, scipy.io
    >>> from skfem_update.data.io import read_mat
    >>> p = os.path.join(tempfile.mkdtemp(), "m.mat")
    >>> scipy.io.savemat(p, {"lambdaExp": [[(2 * np.pi * 2.0) ** 2]], "psiExp_m": [[1.0], [0.5]],
    ...                      "measDOFs": [[3, 7]]})
    >>> d = read_mat(p)
    >>> d.frequencies_hz, d.dofs
    (array([2.]), (2, 6))
    """
    if frequency_unit not in ("Hz", "rad/s"):
        raise ValueError(f"frequency_unit must be 'Hz' or 'rad/s', got {frequency_unit!r}")
    path = existing_file(path, ".mat")
    avail = _variables(path)
    vn = _variable_names(path, avail, frequencies, eigenvalues, shapes, frequency_std, eigenvalue_std, shape_std)
    vn["unit"] = frequency_unit
    dfile, dsrc = _dof_source(path, avail, dofs, dofs_file)
    want = [vn["f"], shapes] + [v for v in (vn["fstd"], vn["lstd"], vn["sstd"]) if v is not None]
    vals = _load(path, want + ([dsrc] if dfile == path else []))
    if dfile is None:
        labels, signs, notes = _measured(path, dsrc, None, one_based, dof_map)
    else:
        dv = vals if dfile == path else _load(dfile, [dsrc])
        labels, signs, notes = _measured(dfile, _get(dfile, dv, dsrc), dsrc, one_based, dof_map)
    f, fs = _frequencies(path, vals, vn)
    S = _shapes(path, vals, shapes, f.size, len(labels)) * signs[:, None]
    sd = None
    if vn["sstd"] is not None:
        sd = _numeric(path, vals, vn["sstd"], "shape std")
        if sd.shape != S.shape:
            raise DataFileError(path, f"variable {vn['sstd']!r}", f"shape std has shape {sd.shape}, shapes have "
                                f"{S.shape} (pass shape_std=None to ignore it)")
    if np.iscomplexobj(S):
        S, info = complex_to_real(S, return_info=True)
        warn_complexity(info, path, complexity_warning)
        notes.append("complex shapes converted to real normal modes; MPC per mode " +
                     ", ".join(f"{x:.3f}" for x in info["mpc"]))
    data = build_modal_data(path, f"variable {shapes!r}", frequencies_hz=f, shapes=S.astype(float), dofs=labels,
                            shape_std=sd, frequency_std=fs, names=tuple(names) if names is not None else (),
                            notes=tuple(notes))
    if modes is not None:
        modes = [int(m) for m in modes]
        bad = [m for m in modes if not 0 <= m < data.n_modes]
        if bad:
            raise ValueError(f"modes {bad} not available: the file has {data.n_modes} modes")
        data = data.select(modes)
    return data
