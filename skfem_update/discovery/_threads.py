"""One BLAS thread while discover runs its many small dense and sparse eigen-solutions.

numpy and scipy wheels each bundle an OpenBLAS; with both pools active on a small machine their
spinning threads slow the small problems of discovery down several times (measured on 2 cores:
``eigsh`` of an 880-DOF plate 0.25 s with the default threads, 0.04 s with one). The previous
thread counts are restored on exit; where no OpenBLAS symbol is found nothing happens.
"""
from __future__ import annotations

import contextlib
import ctypes

__all__ = ["single_thread_blas"]

_NAMES = (("openblas_set_num_threads", "openblas_get_num_threads"),
          ("scipy_openblas_set_num_threads64_", "scipy_openblas_get_num_threads64_"),
          ("scipy_openblas_set_num_threads", "scipy_openblas_get_num_threads"))


def _pools():
    out = []
    try:
        with open("/proc/self/maps") as fh:
            libs = sorted({line.split()[-1] for line in fh if "openblas" in line.lower() and "/" in line})
    except OSError:
        return out
    for path in libs:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for s, g in _NAMES:
            if hasattr(lib, s) and hasattr(lib, g):
                out.append((getattr(lib, s), getattr(lib, g)))
                break
    return out


@contextlib.contextmanager
def single_thread_blas():
    pools = []
    try:
        for s, g in _pools():
            n = int(g())
            s(1)
            pools.append((s, n))
    except Exception:  # noqa: BLE001 - an optimization only
        pass
    try:
        yield
    finally:
        for s, n in pools:
            try:
                s(n)
            except Exception:  # noqa: BLE001
                pass
