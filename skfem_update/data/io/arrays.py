"""Named arrays (FE matrices) from .npz and MATLAB .mat files, with clear errors for files that are not."""
from __future__ import annotations

import os
import zipfile
import zlib

import numpy as np

from ._common import existing_file
from ...errors import DataFileError

__all__ = ["read_arrays"]

_MAGIC = ((b"\x89PNG\r\n\x1a\n", "a PNG image"), (b"\xff\xd8\xff", "a JPEG image"), (b"%PDF", "a PDF document"),
          (b"\x1f\x8b", "a gzip file"), (b"\x89HDF\r\n\x1a\n", "an HDF5 file"), (b"MATLAB", "a MATLAB .mat file"),
          (b"\x93NUMPY", "a single .npy array (numpy.save): save with numpy.savez to get an .npz"),
          (b"GIF8", "a GIF image"), (b"BM", "a BMP image"), (b"\x7fELF", "an executable"))
_NPZ = "an .npz file is a zip archive of .npy arrays (numpy.savez or scipy.sparse.save_npz)"


def _looks_like(head: bytes) -> str:
    for magic, what in _MAGIC:
        if head.startswith(magic):
            return what
    if not head:
        return "an empty file"
    try:
        head.decode("utf-8")
        return f"text ({head[:24].decode('utf-8', errors='replace')!r} ...)"
    except UnicodeDecodeError:
        return f"an unknown binary format (first bytes {head[:8]!r})"


def _sparse_npz(path: str, keys: set):
    if not ({"format", "shape", "data"} <= keys and keys & {"indices", "row", "offsets"}):
        return None
    import scipy.sparse as sp
    try:
        return sp.load_npz(path)
    except (ValueError, KeyError, OSError, zipfile.BadZipFile, zlib.error, EOFError) as e:
        raise DataFileError(path, "", f"looks like a scipy.sparse .npz but cannot be read as one "
                            f"({type(e).__name__}: {e})") from e


def _read_npz(path: str) -> dict:
    with open(path, "rb") as fh:
        head = fh.read(64)
    if not head.startswith((b"PK\x03\x04", b"PK\x05\x06")):
        raise DataFileError(path, "", f"not an .npz file: {_NPZ}; this file is {_looks_like(head)}")
    out, name = {}, None
    try:
        with np.load(path, allow_pickle=False) as z:
            keys = set(z.files)
            sparse = _sparse_npz(path, keys)
            if sparse is not None:
                return {os.path.splitext(os.path.basename(path))[0]: sparse}
            for name in z.files:
                out[name] = z[name]
    except DataFileError:
        raise
    except ValueError as e:
        if "allow_pickle" in str(e):
            raise DataFileError(path, f"array {name!r}" if name else "", "holds Python objects (an object array, "
                                "stored with pickle), which are not loaded: save numeric arrays only") from e
        raise DataFileError(path, f"array {name!r}" if name else "", f"not a readable .npz ({e})") from e
    except (OSError, EOFError, KeyError, zipfile.BadZipFile, zlib.error) as e:
        raise DataFileError(path, f"array {name!r}" if name else "", f"damaged or truncated .npz "
                            f"({type(e).__name__}: {e})") from e
    return out


def _read_mat(path: str) -> dict:
    from .mat import _load, _variables
    names = list(_variables(path))
    if not names:
        raise DataFileError(path, "", "holds no variables")
    return {k: v for k, v in _load(path, names).items() if not k.startswith("__")}


def read_arrays(path) -> dict:
    """All arrays of an ``.npz`` or MATLAB ``.mat`` file, by name.

    Parameters
    ----------
    path : str or path-like
        ``.npz``: arrays saved with :func:`numpy.savez` (returned by their names), or one
        sparse matrix saved with :func:`scipy.sparse.save_npz` (returned under the file's
        stem). ``.mat``: MATLAB v4 / v6 / v7 variables (sparse ones as scipy sparse
        matrices), after the structure check of :mod:`~skfem_update.data.io.mat_check`.

    Returns
    -------
    dict
        Variable name -> ndarray or scipy sparse matrix.

    Raises
    ------
    FileNotFoundError
        No such file.
    DataFileError
        (a ValueError) naming the file and the problem: a suffix other than .npz / .mat,
        a file that is not what its suffix says (e.g. a PNG named ``.npz``: the message
        says what it looks like), object arrays (pickled Python objects, not loaded), a
        damaged or truncated archive, a MATLAB v7.3 (HDF5) file.

    Examples
    --------
    >>> import os, tempfile, numpy as np
    >>> from skfem_update.data.io import read_arrays
    >>> p = os.path.join(tempfile.mkdtemp(), "k.npz")
    >>> np.savez(p, K1=np.eye(2))
    >>> sorted(read_arrays(p))
    ['K1']
    >>> q = os.path.join(tempfile.mkdtemp(), "fake.npz")
    >>> _ = open(q, "wb").write(b"\\x89PNG\\r\\n\\x1a\\n" + bytes(20))
    >>> try:
    ...     read_arrays(q)
    ... except ValueError as e:
    ...     print(e.problem)
    not an .npz file: an .npz file is a zip archive of .npy arrays (numpy.savez or scipy.sparse.save_npz); this file is a PNG image
    """
    p = existing_file(path, "array (.npz or .mat)")
    ext = os.path.splitext(p)[1].lower()
    if ext == ".npz":
        return _read_npz(p)
    if ext == ".mat":
        return _read_mat(p)
    raise DataFileError(p, "", f"arrays are read from .npz (numpy.savez, scipy.sparse.save_npz) or .mat (MATLAB "
                        f"v4-v7) files, not {ext or 'a file without a suffix'}")
