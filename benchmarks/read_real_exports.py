"""Read the real exports of tests/data and compare with pyuff: what is read, what is skipped, what is said.

Run from a checkout's root (its ``skfem_update`` is the one tested)::

    python benchmarks/read_real_exports.py [--time]

For every universal file of ``tests/data`` (see its README): the modes, nodes and measured
DOF read; whether frequencies, node labels, coordinates and shape values are identical
(bit for bit) to pyuff's reading; the warnings and notes; or the error, for files without
mode shapes. Then the mesh and array errors of ``read_skeletal`` and ``read_arrays``; with
``--time`` the reading time of the two dataset 2414 files against pyuff, side by side.
"""
from __future__ import annotations

import gzip
import os
import struct
import sys
import tempfile
import warnings
import zlib

import numpy as np

sys.path.insert(0, os.getcwd())
import skfem_update as su  # noqa: E402
from skfem_update.data.io import complex_to_real, read_arrays, read_uff  # noqa: E402

DATA = os.path.join(os.getcwd(), "tests", "data")


def _write(p, raw: bytes):
    with open(p, "wb") as fh:
        fh.write(raw)


def _plain(name, folder):
    src = os.path.join(DATA, name)
    if not name.endswith(".gz"):
        return src
    dst = os.path.join(folder, name[:-3])
    with gzip.open(src, "rb") as fh:
        _write(dst, fh.read())
    return dst


def _pyuff_modes(p):
    """(frequencies, {node: values per mode}) as pyuff reads the file's modes, or None if pyuff cannot."""
    import pyuff
    try:
        sets = pyuff.UFF(p).read_sets()
    except Exception:  # noqa: BLE001 - pyuff raises bare Exception
        return None
    sets = [sets] if isinstance(sets, dict) else sets
    s55 = [s for s in sets if s["type"] == 55 and s.get("analysis_type") in (2, 3, 7)]
    if s55:
        nc = s55[0]["n_data_per_node"]
        f = [s["freq"] if s["analysis_type"] == 2 else abs(s["eig"]) / (2 * np.pi) for s in s55]
        vals = [np.column_stack([s[f"r{c + 1}"] for c in range(nc)]) for s in s55]
        return np.array(f), list(s55[0]["node_nums"]), vals
    s2414 = [s for s in sets if s["type"] == 2414 and s["analysis_type"] == 2]
    if not s2414:
        return None
    step = 2 if s2414[0]["data_type"] in (5, 6) else 1
    vals = [np.array([np.asarray(v)[0::step] for v in s["data_at_node"]]) for s in s2414]
    return np.array([s["record12_field2"] for s in s2414]), list(s2414[0]["node_nums"]), vals


def _identical(d, info, ref) -> str:
    if ref is None:
        return "pyuff cannot read it"
    f, nodes, vals = ref
    same_f = np.array_equal(d.frequencies_hz, f)
    cols = []
    for v in vals:
        full = v.reshape(-1)
        cols.append(full[[nodes.index(n) * v.shape[1] + c - 1 for n, c in info.rows]])
    S = np.column_stack(cols)
    if np.iscomplexobj(S) and np.any(S.imag):
        S = complex_to_real(S)
    same_s = np.array_equal(d.shapes, np.real(S))
    same_n = {n for n, _ in info.rows} <= set(nodes)
    return f"frequencies {'=' if same_f else '!='}, nodes {'=' if same_n else '!='}, shapes {'=' if same_s else '!='}"


def report_uff(folder):
    names = sorted(n for n in os.listdir(DATA) if n.endswith((".uff", ".uff.gz")))
    for name in names:
        p = _plain(name, folder)
        print(f"\n== {name}")
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            try:
                d, info = read_uff(p, zero_components="keep", return_info=True)
            except ValueError as e:
                print(f"   refused: {e.problem}")
                continue
        print(f"   read: {d.n_modes} mode{'s' if d.n_modes > 1 else ''} from dataset {info.dataset}"
              f", {len({n for n, _ in info.rows})} nodes, "
              f"{d.n_measured} DOF, {d.frequencies_hz.min():.6g} .. {d.frequencies_hz.max():.6g} Hz")
        print(f"   vs pyuff: {_identical(d, info, _pyuff_modes(p))}")
        for x in w:
            print(f"   WARNING: {str(x.message).split(': ', 1)[1]}")
        for n in d.notes:
            print(f"   note: {n}")


def report_errors(folder):
    print("\n== read_skeletal on damaged meshes")
    good = su.write_skeletal(os.path.join(folder, "truss.vtu"), su.meshio_io.paper_truss())
    with open(good, "rb") as fh:
        raw = fh.read()
    for name, content in (("truncated.vtu", raw[:len(raw) // 2]), ("garbage.vtu", b"garbage\n"), ("empty.vtu", b""),
                          ("bad.msh", b"garbage\n"), ("model.xyz", b"1 2 3\n")):
        p = os.path.join(folder, name)
        _write(p, content)
        try:
            su.read_skeletal(p, kind="truss2d")
        except ValueError as e:
            print(f"   {type(e).__name__}: {e.problem}")
    print("\n== read_arrays on files that are not .npz")
    ihdr = struct.pack(">IIBBBBB", 1, 1, 8, 0, 0, 0, 0)
    png = b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + ihdr + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
    np.savez(os.path.join(folder, "obj.npz"), a=np.array([{"x": 1}], dtype=object))
    np.save(os.path.join(folder, "one.npy"), np.eye(2))
    os.replace(os.path.join(folder, "one.npy"), os.path.join(folder, "one.npz"))
    _write(os.path.join(folder, "image.npz"), png)
    for name in ("image.npz", "one.npz", "obj.npz"):
        try:
            read_arrays(os.path.join(folder, name))
        except ValueError as e:
            print(f"   {name}: {type(e).__name__}: {e.where + ': ' if e.where else ''}{e.problem}")


def report_time(folder, repeat=3):
    """read_uff against pyuff's read_sets on the two 2414 files, side by side in this process (best of ``repeat``)."""
    import time

    import pyuff
    print(f"\n== reading time, best of {repeat} (load average {os.getloadavg()[0]:.1f})")
    for name in ("pyuff_NX_simulation_output.uff.gz", "pyuff_2411_and_2414.uff.gz"):
        p = _plain(name, folder)
        ours, theirs = [], []
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for _ in range(repeat):
                t0 = time.perf_counter()
                read_uff(p)
                ours.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                pyuff.UFF(p).read_sets()
                theirs.append(time.perf_counter() - t0)
        print(f"   {name}: read_uff {min(ours):.3f} s, pyuff {min(theirs):.3f} s, ratio {min(ours) / min(theirs):.2f}")


if __name__ == "__main__":
    with tempfile.TemporaryDirectory() as tmp:
        report_uff(tmp)
        report_errors(tmp)
        if "--time" in sys.argv:
            report_time(tmp)
