"""Write the composed and the structure-copy universal files of this folder (see README.md).

Run from the repository root: ``python tests/data/make_test_files.py [PYUFF_DATA_DIR]``.
The pyuff sample files are copied from ``PYUFF_DATA_DIR`` (pyuff's ``data`` folder) when given;
the composed file is made from the copies, and the two structure copies are written from
the numbers below (invented values in the layouts the README describes).
"""
from __future__ import annotations

import gzip
import os
import shutil
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))

#: pyuff sample file -> name here (spaces replaced; the two large 2414 files gzipped)
PYUFF = {"uff55_translation.uff": "pyuff_uff55_translation.uff",
         "uff55_translation_rotation.uff": "pyuff_uff55_translation_rotation.uff",
         "uff55 sample_test record10.uff": "pyuff_uff55_sample_test_record10.uff",
         "NX simulation output.uff": "pyuff_NX_simulation_output.uff.gz",
         "2411 and 2414.uff": "pyuff_2411_and_2414.uff.gz",
         "heat_engine_housing.uff": "pyuff_heat_engine_housing.uff",
         "TestLab 161 164 18 15 82.uff": "pyuff_TestLab_161_164_18_15_82.uff",
         "Artemis export - Geometry RPBC_setup_05_14102016_105117.uff": "pyuff_Artemis_geometry_RPBC_setup_05.uff",
         "binary8byte.uff": "pyuff_binary8byte.uff",
         "time-history-not-all-columns-filled.uff": "pyuff_time_history_not_all_columns_filled.uff"}


def copy_pyuff(src_dir: str) -> None:
    for src, dst in PYUFF.items():
        with open(os.path.join(src_dir, src), "rb") as fh:
            raw = fh.read()
        if dst.endswith(".gz"):
            with gzip.GzipFile(os.path.join(HERE, dst), "wb", mtime=0) as out:
                out.write(raw)
        else:
            shutil.copyfile(os.path.join(src_dir, src), os.path.join(HERE, dst))


def compose_mixed() -> None:
    """Dataset 55 (3 normal modes) followed by a binary dataset 58b and an ASCII dataset 58."""
    parts = ["pyuff_uff55_translation.uff", "pyuff_binary8byte.uff", "pyuff_time_history_not_all_columns_filled.uff"]
    with open(os.path.join(HERE, "mixed_55_58b_58.uff"), "wb") as out:
        for p in parts:
            with open(os.path.join(HERE, p), "rb") as fh:
                out.write(fh.read())


def _e(x: float) -> str:
    return f"{x:13.5E}"


def _record55(k, s, A, B, shape, nodes, ids):
    """A dataset 55 of analysis type 3 (complex eigenvalue), complex data, 3 values per node."""
    n_real = 4 if B is None else 6
    reals = [s.real, s.imag, A.real, A.imag] + ([] if B is None else [B.real, B.imag])
    out = ["    -1", "    55"] + [f"{t:<80s}" for t in ids]
    out += [f"{1:10d}{3:10d}{2:10d}{12:10d}{5:10d}{3:10d}", f"{2:10d}{n_real:10d}{1:10d}{k + 1:10d}",
            "".join(_e(x) for x in reals)]
    for lab, v in zip(nodes, shape):
        out.append(f"{lab:10d}")
        out.append("".join(_e(c.real) + _e(c.imag) for c in v))
    return out + ["    -1"]


def _nodes15(nodes, xyz):
    return ["    -1", "    15"] + [f"{lab:10d}{0:10d}{0:10d}{8:10d}" + "".join(_e(c) for c in p)
                                   for lab, p in zip(nodes, xyz)] + ["    -1"]


def _shaft_shapes(f_hz, rng):
    """Nearly real bending shapes (y, z) of a 9-node shaft, with a little phase scatter; x is +0 padding."""
    x = np.linspace(0.0, 0.8, 9)
    out = []
    for k in range(len(f_hz)):
        w = np.sin((k // 2 + 1) * np.pi * (x + 0.05) / 0.9)
        y, z = (w, 0.08 * w) if k % 2 == 0 else (-0.08 * w, w)
        ph = np.exp(1j * (0.3 + 0.02 * rng.standard_normal((x.size, 2))))
        out.append([[0j, yy * p[0], zz * p[1]] for yy, zz, p in zip(y, z, ph)])
    return x, out


def write_rotor_like() -> None:
    """Record 8 with four values (s, modal A); s written in Hz, A = 4 pi j Im(s) (A in rad/s)."""
    f = np.array([19.62, 24.37, 57.9, 83.4])
    zeta = np.array([-0.002, 0.008, 0.012, 0.005])
    s = -zeta * f + 1j * f * np.sqrt(1 - zeta ** 2)            # in Hz: the file's error
    x, shapes = _shaft_shapes(f, np.random.default_rng(2))
    nodes = list(range(1, 10))
    lines = _nodes15(nodes, [(xi, 0.0, 0.0) for xi in x])
    for k in range(4):
        A = 4j * np.pi * s[k].imag                              # 2 j omega_d, omega_d in rad/s
        ids = [f"Rotor_2 BandsFit mode {k + 1}", "NONE", "NONE", "NONE", "NONE"]
        lines += _record55(k, s[k], A, None, shapes[k], nodes, ids)
    with open(os.path.join(HERE, "rotor_like_eigenvalues_in_hz.uff"), "w", newline="\n") as fh:
        fh.write("\n".join(lines) + "\n")


def write_testlab_like() -> None:
    """Record 8 with six values (s, modal A, modal B) in rad/s: A = 2 j Im(s), B = -s A; FR= in ID line 4."""
    f = np.array([8.9999, 14.2, 31.05])
    zeta = np.array([0.011, 0.0065, 0.021])
    w = 2 * np.pi * f
    s = -zeta * w + 1j * w * np.sqrt(1 - zeta ** 2)
    x, shapes = _shaft_shapes(f, np.random.default_rng(3))
    nodes = [101, 102, 103, 104, 105, 106, 107, 108, 109]
    lines = _nodes15(nodes, [(xi, 0.0, 0.0) for xi in x])
    for k in range(3):
        A = 2j * s[k].imag
        ids = ["TEST:Cfg=0:C1:trans", "SWP:FS=  5.00:FE= 40.00:None:None:NONE:M",
               f"POMA:NM=  {k + 1}:MPC=99.10:N", f"FR={f[k]:.4f}:d={100 * zeta[k]:.4f}:MG= 1.0", "NONE"]
        lines += _record55(k, s[k], A, -s[k] * A, shapes[k], nodes, ids)
    with open(os.path.join(HERE, "testlab_like_eigenvalues_in_rad_s.uff"), "w", newline="\n") as fh:
        fh.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    if len(sys.argv) > 1:
        copy_pyuff(sys.argv[1])
    compose_mixed()
    write_rotor_like()
    write_testlab_like()
