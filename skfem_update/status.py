"""The status of an update: one rule, computed here, used by every method.

A method reports what it reached (its objective before and after, whether its own convergence test
passed, and what stopped it otherwise); :func:`finalize` turns that and the independent checks (the
paired frequency errors before and after) into ``res.status`` and ``res.converged``.
"""
from __future__ import annotations

import numpy as np

from .result import UpdateResult

__all__ = ["STATUSES", "finalize", "UpdateNotConverged", "noise_basis"]

STATUSES = ("converged", "max_iter", "stagnated", "no_step", "worse_than_start")


class UpdateNotConverged(RuntimeError):
    """The update did not converge (with ``strict=True``); ``result`` holds the partial UpdateResult."""

    def __init__(self, msg, result=None):
        super().__init__(msg)
        self.result = result


def finalize(res: UpdateResult, obj0: float, obj1: float, passed: bool, stopped: str, strict: bool):
    """Set ``res.status`` and ``res.converged`` from what the numbers show, and raise when ``strict``.

    ``passed``: the method's convergence test passed; ``stopped``: "max_iter" | "stagnated" |
    "no_step" otherwise. Whatever the method says, the status is "worse_than_start" when its
    objective rose, or when the independent check got worse: the largest paired flexible frequency
    error grew by more than 10 % (relative, plus 1e-4 absolute), or more measured modes are left
    unpaired. ``converged`` is True only for "converged", which also needs a decreased objective."""
    flex = res.data.frequencies_hz > 0
    e0 = np.abs(res.frequency_error_before[flex])
    e1 = np.abs(res.frequency_error_after[flex])
    m0 = float(np.nanmax(e0)) if e0.size and not np.all(np.isnan(e0)) else 0.0
    m1 = float(np.nanmax(e1)) if e1.size and not np.all(np.isnan(e1)) else 0.0
    worse_f = (np.isnan(e1).sum() > np.isnan(e0).sum()) or m1 > 1.1 * m0 + 1e-4
    worse_pairs = len(res.unpaired_after) > len(res.unpaired_before)
    if stopped == "no_step" or res.iterations == 0:
        status = "no_step"
    elif not np.isfinite(obj1) or obj1 > obj0 * (1 + 1e-12) or worse_f or worse_pairs:
        status = "worse_than_start"
        why = ("the objective rose" if not np.isfinite(obj1) or obj1 > obj0 * (1 + 1e-12) else
               f"the largest paired frequency error rose from {100 * m0:.3g} % to {100 * m1:.3g} %" if worse_f
               else f"{len(res.unpaired_after)} measured modes are unpaired after, {len(res.unpaired_before)} before")
        res.message = (res.message + "; " if res.message else "") + f"worse than the start: {why}"
    elif passed and obj1 < obj0:
        status = "converged"
    elif passed:
        status = "no_step"
    else:
        status = stopped
    res.status = status
    res.converged = status == "converged"
    if strict and not res.converged:
        raise UpdateNotConverged(f"update did not converge ({status}): {res.message}", result=res)
    return res


def noise_basis(data) -> str:
    """What the whitening of "regions" rests on: "measured" (both standard deviations given) or the
    assumed levels of :func:`skfem_update.methods.modal.noise_weights` for what is missing."""
    missing = [w for w, v in (("0.1 % frequency", data.frequency_std), ("1 % shape", data.shape_std)) if v is None]
    return "measured" if not missing else "assumed noise (" + ", ".join(missing) + ")"
