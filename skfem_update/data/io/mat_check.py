"""Structure check of MATLAB level-5 (v6/v7) MAT-files before scipy reads them.

``scipy.io.loadmat`` reads element tags with compiled code that trusts them: a damaged
data-type code can crash the interpreter (segmentation fault) instead of raising. This
module walks every data element (decompressing ``miCOMPRESSED`` ones) and checks each tag
(known type, size within the enclosing element, a whole number of values, as many values
as the dimensions say) so that a damaged file ends in a :class:`DataFileError` naming the
variable and byte offset.
"""
from __future__ import annotations

import struct
import zlib

from ...errors import DataFileError

__all__ = ["check_v5"]

_SIZE = {1: 1, 2: 1, 3: 2, 4: 2, 5: 4, 6: 4, 7: 4, 9: 8, 12: 8, 13: 8, 16: 1, 17: 2, 18: 4}
_MATRIX, _COMPRESSED = 14, 15
_NUMERIC_CLASSES = set(range(6, 16))     # mxDOUBLE .. mxUINT64
_CHAR, _CELL, _STRUCT, _OBJECT, _SPARSE = 4, 1, 2, 3, 5


class _Bad(Exception):
    def __init__(self, offset, problem):
        super().__init__(problem)
        self.offset, self.problem = offset, problem


def _tag(buf, pos, end, e):
    """(type, nbytes, data start, next element start) of the tag at ``pos``."""
    if pos + 8 > end:
        raise _Bad(pos, f"a data element tag needs 8 bytes, {end - pos} left")
    a, b = struct.unpack(e + "II", buf[pos:pos + 8])
    if a >> 16:                                     # small data element: type and size in 4 bytes
        typ, nbytes = a & 0xFFFF, a >> 16
        if nbytes > 4:
            raise _Bad(pos, f"small data element of {nbytes} bytes (at most 4)")
        return typ, nbytes, pos + 4, pos + 8
    typ, nbytes = a, b
    if nbytes > end - pos - 8:
        raise _Bad(pos, f"element of type {typ} claims {nbytes} bytes, only {end - pos - 8} left")
    nxt = pos + 8 + nbytes
    if typ != _COMPRESSED:
        nxt += -nbytes % 8
        nxt = min(nxt, end) if nxt - end < 8 else nxt
    return typ, nbytes, pos + 8, nxt


def _values(buf, pos, end, e, count=None, types=None, what="values"):
    typ, nbytes, start, nxt = _tag(buf, pos, end, e)
    if typ not in _SIZE or (types is not None and typ not in types):
        raise _Bad(pos, f"{what}: data type {typ} is not valid here")
    if nbytes % _SIZE[typ]:
        raise _Bad(pos, f"{what}: {nbytes} bytes is not a whole number of type-{typ} values")
    n = nbytes // _SIZE[typ]
    if count is not None and typ not in (16, 17, 18) and n != count:
        raise _Bad(pos, f"{what}: {n} values, the dimensions say {count}")
    return typ, start, n, nxt


def _ints(buf, start, n, typ, e):
    fmt = {5: "i", 6: "I"}[typ]
    return struct.unpack(e + fmt * n, buf[start:start + 4 * n])


def _matrix(buf, pos, end, e, depth=0):
    """Check one miMATRIX element whose data occupy ``buf[pos:end]``; return its name."""
    if depth > 20:
        raise _Bad(pos, "cell/struct nesting deeper than 20")
    _, start, _, p = _values(buf, pos, end, e, count=2, types={6}, what="array flags")
    flags = _ints(buf, start, 2, 6, e)
    cls, cplx = flags[0] & 0xFF, bool(flags[0] & 0x800)
    _, start, nd, p = _values(buf, p, end, e, types={5}, what="dimensions")
    dims = _ints(buf, start, nd, 5, e)
    if nd < 2 or any(d < 0 for d in dims):
        raise _Bad(p, f"dimensions {dims} are not valid")
    count = 1
    for d in dims:
        count *= d
    _, start, nn, p = _values(buf, p, end, e, types={1, 2}, what="array name")
    name = bytes(buf[start:start + nn]).decode("latin-1")
    if cls in _NUMERIC_CLASSES or cls == _CHAR:
        num = set(_SIZE) - {16, 17, 18} if cls != _CHAR else set(_SIZE)
        _, _, _, p = _values(buf, p, end, e, count=count, types=num, what=f"{name!r} real part")
        if cplx:
            _, _, _, p = _values(buf, p, end, e, count=count, types=num, what=f"{name!r} imaginary part")
    elif cls == _SPARSE:
        for part in ("row indices", "column indices", "values") + (("imaginary values",) if cplx else ()):
            _, _, _, p = _values(buf, p, end, e, types=set(_SIZE), what=f"{name!r} sparse {part}")
    elif cls in (_CELL, _STRUCT, _OBJECT):
        p = _containers(buf, p, end, e, cls, count, name, depth)
    else:
        raise _Bad(pos, f"variable {name!r} has MATLAB class {cls}, which is not read (not a numeric array)")
    return name


def _containers(buf, p, end, e, cls, count, name, depth):
    nfields = 1
    if cls == _OBJECT:
        _, _, _, p = _values(buf, p, end, e, types={1}, what=f"{name!r} class name")
    if cls in (_STRUCT, _OBJECT):
        _, start, _, p = _values(buf, p, end, e, count=1, types={5}, what=f"{name!r} field name length")
        width = _ints(buf, start, 1, 5, e)[0]
        _, _, nb, p = _values(buf, p, end, e, types={1}, what=f"{name!r} field names")
        if width <= 0 or nb % width:
            raise _Bad(p, f"{name!r}: field names of {nb} bytes do not split into width {width}")
        nfields = nb // width
    for _ in range(count * nfields):
        typ, nbytes, start, nxt = _tag(buf, p, end, e)
        if typ != _MATRIX:
            raise _Bad(p, f"{name!r}: element of type {typ} where a cell/field array is expected")
        if nbytes:
            _matrix(buf, start, start + nbytes, e, depth + 1)
        p = nxt
    return p


def _element(buf, pos, end, e):
    """Check the top-level element at ``pos``; return (name or None, next position)."""
    typ, nbytes, start, nxt = _tag(buf, pos, end, e)
    if typ == _COMPRESSED:
        try:
            inner = zlib.decompress(bytes(buf[start:start + nbytes]))
        except zlib.error as err:
            raise _Bad(pos, f"compressed element does not decompress ({err})") from err
        ityp, inb, istart, _ = _tag(inner, 0, len(inner), e)
        if ityp != _MATRIX:
            raise _Bad(pos, f"compressed element holds type {ityp}, not a matrix")
        return _matrix(inner, istart, istart + inb, e), nxt
    if typ != _MATRIX:
        raise _Bad(pos, f"top-level element of type {typ} (expected a matrix, 14, or compressed, 15)")
    return _matrix(buf, start, start + nbytes, e), nxt


def check_v5(path: str) -> None:
    """Raise :class:`DataFileError` if the level-5 MAT-file at ``path`` is structurally damaged.

    Parameters
    ----------
    path : str
        A MAT-file whose header says level 5 (MATLAB v6/v7).
    """
    with open(path, "rb") as fh:
        buf = fh.read()
    if len(buf) < 128:
        raise DataFileError(path, "header", f"{len(buf)} bytes: shorter than the 128-byte MAT-file header")
    e = {b"IM": "<", b"MI": ">"}.get(buf[126:128])
    if e is None:
        raise DataFileError(path, "header", f"endian indicator {buf[126:128]!r} is not 'IM' or 'MI'")
    pos, name = 128, None
    try:
        while pos < len(buf):
            name, pos = _element(buf, pos, len(buf), e)
    except _Bad as b:
        after = f" (after variable {name!r})" if name else ""
        raise DataFileError(path, f"byte {b.offset}{after}", f"damaged MAT-file: {b.problem}") from None
    except struct.error as err:  # pragma: no cover - every read is bounds-checked above
        raise DataFileError(path, f"byte {pos}", f"damaged MAT-file ({err})") from None
