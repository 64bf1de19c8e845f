"""Errors of the file readers outside modal data: meshes (meshio) and FE matrices (.npz / .mat).

Every failure is a ValueError subclass naming the file and the problem: meshio's SystemExit(1) (which
``except Exception`` does not catch) and numpy's pickle advice for a file that is not an .npz do not
reach the user."""
import os
import struct
import zlib

import meshio
import numpy as np
import pytest
import scipy.io as sio
import scipy.sparse as sp

import skfem_update as su
from skfem_update.data.io import DataFileError, read_arrays


def write_bytes(p, raw):
    with open(p, "wb") as fh:
        fh.write(raw)
    return os.fspath(p)


def png_bytes():
    ihdr = struct.pack(">IIBBBBB", 1, 1, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + ihdr + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))


@pytest.fixture
def good_vtu(tmp_path):
    return os.fspath(su.write_skeletal(tmp_path / "good.vtu", su.paper_truss()))


def _raw(p):
    with open(p, "rb") as fh:
        return fh.read()


# ---------------------------------------------------------------------------------- meshes
@pytest.mark.parametrize("name, content, problem", [
    ("garbage.vtu", b"garbage\n", (r"meshio cannot read the mesh as vtu: line 1, column 0: not well-formed XML "
                                   r"\(syntax error\): damaged or truncated")),
    ("empty.vtu", b"", r"meshio cannot read the mesh as vtu: the file is empty \(0 bytes\)"),
    ("bad.vtk", b"garbage\n", r"meshio cannot read the mesh as vtk: Illegal VTK header"),
    ("bad.msh", b"garbage\n", r"meshio cannot read the mesh as ansys: .*; as gmsh: "),
    ("model.xyz", b"1 2 3\n", (r"the suffix '.xyz' names no mesh format meshio reads; skeletal models are "
                               r"written as .vtu \(write_skeletal\)")),
])
def test_read_skeletal_corrupt_mesh_is_a_value_error(tmp_path, capsys, name, content, problem):
    p = write_bytes(tmp_path / name, content)
    with pytest.raises(DataFileError, match=problem) as e:
        su.read_skeletal(p, kind="truss2d")
    assert isinstance(e.value, ValueError) and e.value.path == p and str(e.value).startswith(p)
    out = capsys.readouterr()
    assert out.out == "" and out.err == ""               # meshio's own printing is kept from the terminal


def test_read_skeletal_truncated_vtu_names_the_line(tmp_path, good_vtu):
    raw = _raw(good_vtu)
    p = write_bytes(tmp_path / "cut.vtu", raw[:len(raw) // 2])
    with pytest.raises(DataFileError, match=r"cut.vtu: meshio cannot read the mesh as vtu: line \d+, column \d+: not "
                                            r"well-formed XML"):
        su.read_skeletal(p)
    try:                                                  # what a caller (the CLI) does: it is an Exception now
        su.read_skeletal(p)
    except Exception as err:  # noqa: BLE001 - the point: SystemExit used to slip through
        assert "cut.vtu" in str(err)


def test_read_skeletal_damaged_contents(tmp_path):
    pts = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [np.nan, 1.0, 0.0]])
    p = os.fspath(tmp_path / "nan.vtu")
    meshio.write(p, meshio.Mesh(pts, [("line", np.array([[0, 1], [1, 2]]))]))
    with pytest.raises(ValueError, match=r"nan.vtu: node coordinates are NaN or inf at nodes \[2\]"):
        su.read_skeletal(p, kind="truss2d", E=1.0, A=1.0, rho=1.0)
    q = os.fspath(tmp_path / "conn.vtu")
    meshio.write(q, meshio.Mesh(pts[:2], [("line", np.array([[0, 1], [1, 7]]))]))
    with pytest.raises(ValueError, match=r"conn.vtu: members \[1\] refer to nodes \[1, 7\], ... outside the file's "
                                         r"2 points"):
        su.read_skeletal(q, kind="truss2d", E=1.0, A=1.0, rho=1.0)
    with pytest.raises(FileNotFoundError, match="mesh file not found"):
        su.read_skeletal(tmp_path / "missing.vtu")
    with pytest.raises(DataFileError, match="is a folder, not a mesh file"):
        su.read_skeletal(tmp_path)


def test_read_skeletal_still_reads_good_files(good_vtu):
    m = su.read_skeletal(good_vtu)
    assert m.ndofs == 44 and abs(m.K() - su.paper_truss().K()).max() == 0


# ------------------------------------------------------------------------- .npz and .mat arrays
def test_read_arrays_good_files(tmp_path):
    p = os.fspath(tmp_path / "k.npz")
    np.savez(p, K1=np.eye(3), M=np.ones(3))
    r = read_arrays(p)
    assert sorted(r) == ["K1", "M"] and np.array_equal(r["K1"], np.eye(3))
    q = os.fspath(tmp_path / "Ks.npz")
    sp.save_npz(q, sp.eye(4, format="csr"))
    assert abs(read_arrays(q)["Ks"] - sp.eye(4)).max() == 0
    m = os.fspath(tmp_path / "m.mat")
    sio.savemat(m, {"K": sp.eye(3, format="csc"), "M": np.eye(3)})
    r = read_arrays(m)
    assert sorted(r) == ["K", "M"] and sp.issparse(r["K"])


def test_read_arrays_says_what_a_file_is_instead(tmp_path):
    img = write_bytes(tmp_path / "model.npz", png_bytes())
    with pytest.raises(DataFileError, match=r"model.npz: not an .npz file: an .npz file is a zip archive of .npy "
                                            r"arrays \(numpy.savez or scipy.sparse.save_npz\); this file is a PNG "
                                            r"image$") as e:
        read_arrays(img)
    assert "allow_pickle" not in str(e.value)
    one = os.fspath(tmp_path / "one.npy")
    np.save(one, np.eye(2))
    os.replace(one, tmp_path / "one.npz")
    with pytest.raises(DataFileError, match=r"a single .npy array \(numpy.save\): save with numpy.savez"):
        read_arrays(tmp_path / "one.npz")
    with pytest.raises(DataFileError, match=r"this file is text \('K = \[1, 2\]"):
        read_arrays(write_bytes(tmp_path / "k.npz", b"K = [1, 2]\n"))
    with pytest.raises(DataFileError, match=r"arrays are read from .npz .* or .mat .* files, not .npy"):
        read_arrays(write_bytes(tmp_path / "x.npy", b"\x93NUMPY"))


def test_read_arrays_damaged_and_unsafe_archives(tmp_path):
    p = os.fspath(tmp_path / "k.npz")
    np.savez(p, K1=np.arange(300.0))
    raw = _raw(p)
    with pytest.raises(DataFileError, match=r"damaged or truncated .npz \(BadZipFile"):
        read_arrays(write_bytes(tmp_path / "cut.npz", raw[:len(raw) // 2]))
    b = bytearray(raw)
    b[len(b) // 3] ^= 0xFF
    with pytest.raises(DataFileError, match=r"flip.npz, array 'K1': damaged or truncated .npz \(BadZipFile: Bad CRC"):
        read_arrays(write_bytes(tmp_path / "flip.npz", bytes(b)))
    q = os.fspath(tmp_path / "obj.npz")
    np.savez(q, a=np.array([{"x": 1}], dtype=object))
    with pytest.raises(DataFileError, match=r"obj.npz, array 'a': holds Python objects .* not loaded: save numeric "
                                            r"arrays only"):
        read_arrays(q)
    with pytest.raises(DataFileError, match=r"not a MATLAB .mat file|damaged|not a readable MATLAB"):
        read_arrays(write_bytes(tmp_path / "img.mat", png_bytes()))
