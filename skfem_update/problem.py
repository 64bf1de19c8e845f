"""What every update method receives: the checked inputs (:class:`UpdateProblem`) and its options.

The common settings of :func:`skfem_update.update` are keywords (parameters, mass, bounds, weights,
max_iter, ...); what only one method reads is in that method's options dataclass, given as
``update(..., options={...})`` or as the dataclass itself. Unknown option names are errors; an
option the chosen method does not read is reported (never silently dropped).
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from .data.modal import ModalData
from .model.parametric import ParametricModel
from .parameters import ParameterSpace

__all__ = ["UpdateProblem", "SbebeOptions", "GreedyOptions", "ModalOptions", "RegionsOptions", "OPTIONS",
           "method_options", "TimeLimit"]


def _positive(name: str, v, allow_none: bool = False) -> None:
    if allow_none and v is None:
        return
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not np.isfinite(v) or v <= 0:
        raise ValueError(f"{name} must be a finite number > 0, got {v!r}")


def _unit(name: str, v, open_low: bool = False) -> None:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not np.isfinite(v) \
            or not 0.0 <= v <= 1.0 or (open_low and v == 0):
        raise ValueError(f"{name} must be a finite number in {'(0' if open_low else '[0'}, 1], got {v!r}")


def _count(name: str, v) -> None:
    if v is not None and (isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1):
        raise ValueError(f"{name} must be an int >= 1 or None, got {v!r}")


@dataclass(frozen=True)
class SbebeOptions:
    """Options of ``method="sbebe"`` (the paper's loop on the modal force residuals).

    projection : bool
        Project the sensitivity columns onto the complement of range(Z_N) (the joint Gauss-Newton
        step in unmeasured DOF and parameters); False is the paper's staggered step.
    shrink : float
        Appendix B's "s" (0 < s <= 1) of the zoom thresholds.
    rcond : float
        Truncated SVD rank rule of Eq. 25: singular values below ``rcond * s_max`` are dropped.
    tol : float
        Relative objective floor J / J_0 below which the loop stops. J is a squared norm: the default
        1e-14 puts the modal force residual at 1e-7 of the start, below the status's noise-free floor
        (:data:`skfem_update.status.FLOOR`, 1e-6 on the paired residuals), so that a fit the data
        determine is finished rather than stopped just short of it.
    max_step : float
        Largest change of any relative parameter in one iteration (step control).
    """

    projection: bool = True
    shrink: float = 0.5
    rcond: float = 1e-6
    tol: float = 1e-14
    max_step: float = 0.5

    def __post_init__(self):
        _unit("shrink", self.shrink, open_low=True)
        _unit("rcond", self.rcond)
        _unit("tol", self.tol)
        _positive("max_step", self.max_step)


@dataclass(frozen=True)
class GreedyOptions(SbebeOptions):
    """Options of ``method="greedy"`` (sparse selection on the modal force residuals): those of
    :class:`SbebeOptions` and

    max_terms : int, optional
        The most parameters selected (default: informative equations / 2).
    probe_bounds : bool, optional
        Also test "parameter at its lower bound" hypotheses (missing members); default on up to
        20,000 free DOF.
    """

    max_terms: int | None = None
    probe_bounds: bool | None = None

    def __post_init__(self):
        super().__post_init__()
        _count("max_terms", self.max_terms)


@dataclass(frozen=True)
class ModalOptions:
    """Options of ``method="modal"`` and ``"modal-greedy"`` (fit of frequencies and sensor shapes).

    tol : float
        Relative decrease of the misfit below which Levenberg-Marquardt stops.
    shape_weight : float, optional
        Weight of the shape residuals against the relative eigenvalue errors without
        ``weights="std"`` (None: 1 for an explicit method; "frequencies first" when "auto" chose it).
    max_terms : int, optional
        "modal-greedy": the most parameters selected.
    """

    tol: float = 1e-10
    shape_weight: float | None = None
    max_terms: int | None = None

    def __post_init__(self):
        _unit("tol", self.tol)
        _positive("shape_weight", self.shape_weight, allow_none=True)
        _count("max_terms", self.max_terms)


@dataclass(frozen=True)
class RegionsOptions:
    """Options of ``method="regions"`` (localization of compact regions for continua).

    max_terms : int, optional
        The most regions selected.
    """

    max_terms: int | None = None

    def __post_init__(self):
        _count("max_terms", self.max_terms)


#: the options class of each method
OPTIONS = {"sbebe": SbebeOptions, "greedy": GreedyOptions, "modal": ModalOptions, "modal-greedy": ModalOptions,
           "regions": RegionsOptions}


def method_options(method: str, options: Any) -> tuple:
    """(the options object of ``method``, names given that ``method`` does not read).

    ``options``: None, a dict of option names, or an options dataclass. A name no method knows is
    a ValueError naming the known ones."""
    cls = OPTIONS[method]
    if options is None:
        return cls(), []
    if dataclasses.is_dataclass(options) and not isinstance(options, type):
        options = {f.name: getattr(options, f.name) for f in dataclasses.fields(options)}
    if not isinstance(options, Mapping):
        raise ValueError(f"options must be a dict or an options dataclass, got {type(options).__name__}")
    known = sorted({f.name for c in OPTIONS.values() for f in dataclasses.fields(c)})
    unknown = sorted(set(options) - set(known))
    if unknown:
        raise ValueError(f"unknown options {unknown}; known: {known}")
    for c in set(OPTIONS.values()):             # every value is checked, whichever method runs
        names = {f.name for f in dataclasses.fields(c)}
        c(**{k: v for k, v in options.items() if k in names})
    mine = {f.name for f in dataclasses.fields(cls)}
    return cls(**{k: v for k, v in options.items() if k in mine}), sorted(set(options) - mine)


class TimeLimit:
    """The wall-clock budget of one call (``max_seconds``; None: no limit)."""

    def __init__(self, max_seconds: float | None, t_start: float | None = None):
        if max_seconds is not None:
            _positive("max_seconds", max_seconds)
        self.max_seconds = None if max_seconds is None else float(max_seconds)
        self.t_start = time.perf_counter() if t_start is None else t_start

    def expired(self) -> bool:
        return self.max_seconds is not None and time.perf_counter() - self.t_start > self.max_seconds

    def __repr__(self) -> str:
        return f"TimeLimit({self.max_seconds!r})"


@dataclass
class UpdateProblem:
    """The checked inputs of one :func:`skfem_update.update` call, as every method receives them."""

    model: ParametricModel
    data: ModalData
    space: ParameterSpace
    rows: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    mass: bool
    before: Any                      # skfem_update.result.Comparison of the initial model
    method: str
    why: str
    auto: bool
    weights_arg: Any
    options: Any
    max_iter: int
    strict: bool = False
    progress: bool | None = None
    scheduler: Any = None
    truth_shapes: np.ndarray | None = None
    limit: TimeLimit = field(default_factory=lambda: TimeLimit(None))
    #: what the up-front checks found in the data that no fit repairs (a units factor on every
    #: frequency, shape rows in mixed units), in words; the status repeats them
    findings: tuple = ()

    @property
    def t_start(self) -> float:
        return self.limit.t_start
