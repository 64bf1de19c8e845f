"""Measured modal data: frequencies and mode shapes at a few sensors.

Measured shapes have arbitrary scale and sign; nothing here normalizes them
beyond what is asked. Sensors are named by model DOF, either as integer indices
into a model's free DOF or, preferably, as ``(node, dof_name)`` labels that are
resolved against whichever model is being updated (so that a truth model and an
analytical model with different support conditions can share one data set).
"""
from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, Callable, Sequence

import numpy as np

if TYPE_CHECKING:
    from ..model.parametric import ParametricModel

__all__ = ["ModalData", "DofLabel", "InvisibleModeWarning", "rigid_body_shapes", "free_rigid_modes",
           "register_reader"]

DofLabel = tuple  # (node: int, dof_name: str)

# File readers behind ModalData.from_<kind>. This module imports none of them (nor anything of
# skfem_update.data.io, which imports this module): the io package registers its readers, and the
# package skfem_update.data imports it, so the table is filled whenever ModalData can be imported.
_READERS: dict = {}


def register_reader(kind: str, reader: Callable) -> None:
    """Make ``ModalData.from_<kind>(path, **kwargs)`` call ``reader(path, **kwargs)``.

    Parameters
    ----------
    kind : str
        ``"uff"``, ``"mat"``, ``"csv"`` (or a new format).
    reader : callable
        ``reader(path, **kwargs) -> ModalData``.
    """
    if not callable(reader):
        raise ValueError(f"reader for {kind!r} must be callable, got {type(reader).__name__}")
    _READERS[str(kind)] = reader


def _reader(kind: str) -> Callable:
    try:
        return _READERS[kind]
    except KeyError:
        raise ValueError(f"no reader registered for {kind!r}; known: {sorted(_READERS)}") from None


def _node_index(n) -> int:
    """A node label as an int; a non-integral number (4.7) or a non-number is refused, not truncated."""
    if isinstance(n, (bool, np.bool_)) or not isinstance(n, (int, float, np.integer, np.floating)) \
            or not np.isfinite(n) or float(n) != int(n):
        raise ValueError(f"a node label must be an integer, got {n!r}")
    return int(n)


def _as_dof_list(dofs) -> tuple:
    out = []
    for d in dofs:
        if isinstance(d, (tuple, list)):
            if len(d) != 2:
                raise ValueError(f"a DOF label must be (node, dof_name), got {d!r}")
            out.append((_node_index(d[0]), str(d[1])))
        elif isinstance(d, (int, np.integer)):
            out.append(int(d))
        else:
            raise ValueError(f"a measured DOF must be an int index or (node, dof_name), got {d!r}")
    return tuple(out)


#: what a ModalData without shapes (frequencies only) is told
_NO_SHAPES_WORDS = (
    "no measured shapes (shapes has 0 rows): frequencies alone are not enough to build ModalData; with "
    "frequencies only, give each mode's shape at one DOF that moves in every mode (e.g. the roof or tip "
    "sensor, any value of the right sign or simply 1.0): a single row carries no shape information (its "
    "scale is free), so the update then fits the frequencies alone")


@dataclass(frozen=True)
class ModalData:
    """Measured natural frequencies and mode shapes at measured DOF.

    Parameters
    ----------
    frequencies_hz : array_like, shape (r,)
        Measured natural frequencies in Hz (rigid-body modes: 0).
    shapes : array_like, shape (n_measured, r)
        Mode shapes at the measured DOF; column ``i`` belongs to
        ``frequencies_hz[i]``, row ``j`` to ``dofs[j]``. Any scale and sign.
    dofs : sequence
        One entry per row of ``shapes``: an int (index into the model's free
        DOF) or a ``(node, dof_name)`` label such as ``(3, "uy")``.
    shape_std : array_like, shape (n_measured, r), optional
        Standard deviations of the shape entries (same scaling as ``shapes``).
    frequency_std : array_like, shape (r,), optional
        Standard deviations of the frequencies in Hz.
    names : sequence of str, optional
        A label per mode (default ``"mode 1"``, ...).
    notes : sequence of str, optional
        What a reader found besides the data, in words: the datasets or variables read and
        the ones skipped (with where and why), unit checks, conversions made (e.g. complex
        to real shapes). Empty for data built in code.

    Examples
    --------
    >>> import numpy as np
    >>> d = ModalData(frequencies_hz=[1.0, 2.5], shapes=np.eye(2), dofs=[(0, "uy"), (1, "uy")])
    >>> d.n_modes, d.n_measured
    (2, 2)
    >>> round(float(d.eigenvalues[1]), 3)   # (2 pi f)^2
    246.74
    """

    frequencies_hz: np.ndarray
    shapes: np.ndarray
    dofs: tuple
    shape_std: np.ndarray | None = None
    frequency_std: np.ndarray | None = None
    names: tuple = field(default=())
    notes: tuple = field(default=())

    def __post_init__(self):
        f = np.asarray(self.frequencies_hz, dtype=float)
        if f.ndim != 1 or f.size == 0:
            raise ValueError(f"frequencies_hz must be a non-empty 1-D array, got shape {f.shape}")
        if not np.all(np.isfinite(f)):
            raise ValueError(f"frequencies_hz contains NaN or inf at modes {np.flatnonzero(~np.isfinite(f)).tolist()}")
        if np.any(f < 0):
            raise ValueError(f"frequencies_hz must be >= 0, got {f[f < 0].tolist()}")
        s = np.asarray(self.shapes)
        if np.iscomplexobj(s):
            raise ValueError("shapes must be real normal modes; convert complex shapes first "
                             "(ModalData.from_uff does this, see skfem_update.data.io.complex_to_real)")
        s = s.astype(float)
        if s.ndim == 1 and f.size == 1:
            s = s[:, None]
        if s.ndim != 2:
            raise ValueError(f"shapes must be 2-D (n_measured, r), got shape {s.shape}")
        if s.shape[1] != f.size:
            raise ValueError(f"shapes has {s.shape[1]} columns but there are {f.size} frequencies "
                             "(shapes must be (n_measured, r))")
        if not np.all(np.isfinite(s)):
            bad = np.argwhere(~np.isfinite(s))
            raise ValueError(f"shapes contains NaN or inf at (row, mode) {bad[:5].tolist()}")
        if s.shape[0] == 0:
            raise ValueError(_NO_SHAPES_WORDS)
        dofs = _as_dof_list(self.dofs)
        if len(dofs) != s.shape[0]:
            raise ValueError(f"shapes has {s.shape[0]} rows but {len(dofs)} measured DOF were given")
        if len(set(dofs)) != len(dofs):
            raise ValueError(_duplicate_words(dofs))
        zero = np.flatnonzero(np.all(s == 0.0, axis=0))
        if zero.size:
            raise ValueError(f"measured shapes of modes {zero.tolist()} are identically zero")
        object.__setattr__(self, "frequencies_hz", f)
        object.__setattr__(self, "shapes", s)
        object.__setattr__(self, "dofs", dofs)
        for name, shape in (("shape_std", s.shape), ("frequency_std", f.shape)):
            v = getattr(self, name)
            if v is not None:
                v = np.asarray(v, dtype=float)
                if v.shape != shape:
                    raise ValueError(f"{name} must have shape {shape}, got {v.shape}")
                if not np.all(np.isfinite(v)) or np.any(v < 0):
                    raise ValueError(f"{name} must be finite and >= 0")
                flexible = f > 0
                zero = np.flatnonzero(flexible & (np.all(v.reshape(-1, f.size) == 0, axis=0)))
                if zero.size:
                    raise ValueError(f"{name} is 0 for the flexible modes {[int(i) + 1 for i in zero]}: a standard "
                                     "deviation must be > 0 (leave it out when unknown)")
                object.__setattr__(self, name, v)
        names = tuple(self.names) if self.names else tuple(f"mode {i + 1}" for i in range(f.size))
        if len(names) != f.size:
            raise ValueError(f"names has {len(names)} entries for {f.size} modes")
        object.__setattr__(self, "names", names)
        notes = () if self.notes is None else (self.notes,) if isinstance(self.notes, str) else tuple(self.notes)
        if not all(isinstance(n, str) for n in notes):
            raise ValueError(f"notes must be strings, got {[type(n).__name__ for n in notes]}")
        object.__setattr__(self, "notes", notes)

    # ------------------------------------------------------------------ views
    @property
    def n_modes(self) -> int:
        return int(self.frequencies_hz.size)

    @property
    def n_measured(self) -> int:
        return int(self.shapes.shape[0])

    @property
    def eigenvalues(self) -> np.ndarray:
        """Measured eigenvalues omega^2 in (rad/s)^2."""
        return (2.0 * np.pi * self.frequencies_hz) ** 2

    def resolve(self, model: ParametricModel) -> np.ndarray:
        """Indices of the measured DOF in ``model``'s free DOF (raises on unknown DOF)."""
        out = np.empty(len(self.dofs), dtype=np.int64)
        n = model.ndofs
        for j, d in enumerate(self.dofs):
            if isinstance(d, tuple):
                out[j] = model.dof(*d)
            else:
                if not 0 <= d < n:
                    raise ValueError(f"measured DOF index {d} is outside the model's {n} free DOF")
                out[j] = d
        return out

    def select(self, modes: Sequence[int]) -> "ModalData":
        """A new data set holding only the given modes (by position)."""
        idx = np.asarray(list(modes), dtype=int)
        if idx.size == 0:
            raise ValueError("select needs at least one mode")
        return replace(
            self,
            frequencies_hz=self.frequencies_hz[idx],
            shapes=self.shapes[:, idx],
            shape_std=None if self.shape_std is None else self.shape_std[:, idx],
            frequency_std=None if self.frequency_std is None else self.frequency_std[idx],
            names=tuple(self.names[i] for i in idx),
        )

    def select_dofs(self, rows: Sequence[int]) -> "ModalData":
        """A new data set holding only the given sensors (rows)."""
        idx = np.asarray(list(rows), dtype=int)
        return replace(
            self,
            shapes=self.shapes[idx],
            dofs=tuple(self.dofs[i] for i in idx),
            shape_std=None if self.shape_std is None else self.shape_std[idx],
        )

    def labelled(self, model: ParametricModel) -> "ModalData":
        """The same data with integer (free-DOF index) sensors replaced by ``(node, dof_name)`` labels.

        An integer DOF is an index into ``model``'s free DOF, so it points at another DOF as
        soon as the free DOF are renumbered (``model.with_released(...)``,
        ``with_fixed(...)``); a label does not. Call this with the model the indices were
        taken from, before the data meet any other model. Labels already present are
        kept. Models built with :meth:`ParametricModel.from_matrices` label their DOF
        ``(full_index, "u")``, which stays valid when DOF are released or fixed.

        Parameters
        ----------
        model : ParametricModel
            The model whose free-DOF numbering the integer DOF use (``ndofs`` and
            ``dof_label``). An object without ``dof_label`` has no labels to give: the
            integer DOF are kept as they are (every ParametricModel has labels).

        Returns
        -------
        ModalData
            ``self`` when no DOF is an int (or the model has no labels); else a copy with
            labelled DOF.

        Raises
        ------
        ValueError
            An index outside the model's free DOF, or two sensors that turn out to be the
            same DOF.

        Examples
        --------
        >>> import skfem_update as su
        >>> m = su.truss2d([[0, 0], [1, 0], [1, 1]], [[0, 1], [1, 2], [0, 2]], E=1.0, A=1.0, rho=1.0, fixed=[0])
        >>> d = ModalData(frequencies_hz=[1.0], shapes=[[1.0], [0.5]], dofs=[1, (2, "ux")])
        >>> d.labelled(m).dofs
        ((1, 'uy'), (2, 'ux'))
        """
        if not any(isinstance(d, int) for d in self.dofs) or getattr(model, "dof_label", None) is None:
            return self                    # nothing to convert, or a model without DOF labels: ints stay
        n = int(model.ndofs)
        out = []
        for d in self.dofs:
            if isinstance(d, int):
                if not 0 <= d < n:
                    raise ValueError(f"measured DOF index {d} is outside the model's {n} free DOF")
                lab = model.dof_label(d)
                d = (int(lab[0]), str(lab[1]))
            out.append(d)
        return replace(self, dofs=tuple(out))

    # ---------------------------------------------------------- constructors
    @classmethod
    def from_model(cls, truth_model: ParametricModel, modes: Sequence[int], dofs: Sequence[Any], noise: float = 0.0,
                   seed: int | None = None, frequency_noise: float = 0.0) -> "ModalData":
        """Synthetic measurements: the trace of a truth model's modes at ``dofs``.

        Parameters
        ----------
        truth_model : ParametricModel
            The structure as it "really" is. Only its modes at the sensors leave this function.
        modes : sequence of int
            0-based positions in the truth model's ascending spectrum (rigid-body modes count).
        dofs : sequence
            Sensors, as ``(node, dof_name)`` labels (recommended) or free-DOF indices of the truth model.
        noise : float
            Standard deviation of Gaussian shape noise relative to each mode's largest measured entry.
        frequency_noise : float
            Relative standard deviation of Gaussian frequency noise.
        seed : int, optional
            Seed of the noise generator.

        Warns
        -----
        InvisibleModeWarning
            When a requested mode does not move at the sensors (its largest sensor entry is below
            ``INVISIBLE`` of its largest DOF entry): its shapes would be round-off.
        """
        modes = [int(m) for m in modes]
        if not modes:
            raise ValueError("from_model needs at least one mode")
        if min(modes) < 0:
            raise ValueError(f"mode positions must be >= 0, got {modes}")
        f, V = truth_model.modes(max(modes) + 1)
        probe = cls(frequencies_hz=np.ones(1), shapes=np.ones((len(dofs), 1)), dofs=dofs)
        rows = probe.resolve(truth_model)
        f = np.where(np.abs(f) < 1e-6 * max(1.0, float(np.max(np.abs(f)))), 0.0, f)[modes]
        S = V[rows][:, modes]
        _check_visible(S, V[:, modes], f, modes)
        rng = np.random.default_rng(seed)
        std = None
        if noise:
            scale = np.max(np.abs(S), axis=0)
            std = np.broadcast_to(noise * scale, S.shape).copy()
            S = S + rng.standard_normal(S.shape) * std
        fstd = None
        if frequency_noise:
            fstd = frequency_noise * f
            f = f * (1.0 + frequency_noise * rng.standard_normal(f.shape))
            f = np.abs(f)
        return cls(frequencies_hz=np.abs(f), shapes=S, dofs=probe.dofs, shape_std=std, frequency_std=fstd,
                   names=tuple(f"mode {m + 1}" for m in modes))

    @classmethod
    def from_uff(cls, path: str | os.PathLike, **kwargs: Any) -> "ModalData":
        """Read a UFF file (mode shapes from datasets 55 or 2414, nodes from 15 / 2411; other datasets
        skipped and listed in ``notes``); see :func:`skfem_update.data.io.read_uff`."""
        return _reader("uff")(path, **kwargs)

    @classmethod
    def from_mat(cls, path: str | os.PathLike, **kwargs: Any) -> "ModalData":
        """Read a MATLAB .mat file; see :func:`skfem_update.data.io.read_mat`."""
        return _reader("mat")(path, **kwargs)

    @classmethod
    def from_csv(cls, path: str | os.PathLike, **kwargs: Any) -> "ModalData":
        """Read a CSV file; see :func:`skfem_update.data.io.read_csv`."""
        return _reader("csv")(path, **kwargs)


#: a mode whose largest sensor entry is below this fraction of its largest DOF entry is not seen
INVISIBLE = 1e-8


def _duplicate_words(dofs: Sequence) -> str:
    """The error for measured DOF listed more than once: which, at which rows, and what to do (one
    row per DOF: two sensors on one DOF, or a roving reference measured in every setup, are one
    measurement of that DOF)."""
    at: dict = {}
    for i, d in enumerate(dofs):
        at.setdefault(d, []).append(i)
    dup = {d: rows for d, rows in at.items() if len(rows) > 1}
    where = "; ".join(f"{d} at rows {rows}" for d, rows in list(dup.items())[:5])
    return (f"duplicate measured DOF: {list(dup)} ({where}): the update takes one row per DOF; average the "
            "rows of a DOF measured twice (their std divided by sqrt(n)), or keep one")


def _check_visible(S: np.ndarray, V: np.ndarray, f: np.ndarray, modes: Sequence[int]) -> None:
    """Warn about modes that do not move at the sensors (e.g. the axial modes of a beam measured
    transversally): their "measured" shapes are round-off, which no updater can pair or fit, and no
    test would measure them."""
    seen = np.max(np.abs(S), axis=0) if S.size else np.zeros(V.shape[1])
    bad = np.flatnonzero(seen <= INVISIBLE * np.max(np.abs(V), axis=0))
    if bad.size:
        which = ", ".join(f"mode {modes[j] + 1} ({f[j]:.4g} Hz)" for j in bad[:6])
        warnings.warn(f"{bad.size} requested modes do not move at the sensors: {which} (largest sensor entry "
                      f"<= {INVISIBLE:g} of the mode's largest); their shapes are round-off that no update can fit: "
                      "leave them out of modes or add sensors in the directions they move", InvisibleModeWarning,
                      stacklevel=3)


class InvisibleModeWarning(UserWarning):
    """:meth:`ModalData.from_model` was asked for modes that do not move at the sensors."""


def rigid_body_shapes(model: ParametricModel, dofs: Sequence[tuple[int, str]]) -> np.ndarray:
    """Rigid-body motions of ``model`` at the sensor labels ``dofs``: (n_measured, 3) in 2D
    (x, y translation; rotation about the centroid), (n_measured, 6) in 3D.

    They are modes of any free-free structure at 0 Hz, whatever its stiffness, so synthetic
    data may use them where a truth model has extra zero-frequency mechanisms.
    """
    X = np.asarray(model.points, dtype=float)
    c = X.mean(axis=0)
    dim = X.shape[1]
    out = []
    for node, name in dofs:
        p = X[int(node)] - c
        if dim == 2:
            t = {"ux": (1.0, 0.0, -p[1]), "uy": (0.0, 1.0, p[0]), "rz": (0.0, 0.0, 1.0)}
        else:
            x, y, z = p
            t = {"ux": (1, 0, 0, 0, z, -y), "uy": (0, 1, 0, -z, 0, x), "uz": (0, 0, 1, y, -x, 0),
                 "rx": (0, 0, 0, 1, 0, 0), "ry": (0, 0, 0, 0, 1, 0), "rz": (0, 0, 0, 0, 0, 1)}
        if name not in t:
            raise ValueError(f"no rigid-body motion defined for DOF {name!r}")
        out.append(t[name])
    return np.asarray(out, dtype=float)


def free_rigid_modes(model: ParametricModel, rtol: float = 1e-8) -> int:
    """How many rigid-body modes ``model`` has as a free-free structure (no DOF fixed): 0 when it is
    supported.

    A free-free structure has its rigid-body modes at 0 Hz whatever its stiffness: they are no
    mechanism, and the data need not measure them (a free-free test rarely does). A supported model
    whose supports leave a rigid motion free lacks a support the structure has (that stays a
    mechanism for the status). Counted as the dimension of the rigid motions
    (:func:`rigid_body_shapes` on every DOF) that the stiffness maps to zero: the singular values
    of ``K R`` (R orthonormal) below ``rtol`` times the largest row sum of ``|K|``. 0 as well when a
    DOF has no rigid motion defined (slopes of plate elements) or the model has no node coordinates.

    Examples
    --------
    >>> import numpy as np, skfem_update as su
    >>> X, members = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.8]]), [[0, 1], [1, 2], [2, 0]]
    >>> free_rigid_modes(su.truss2d(X, members, E=1.0, A=1.0, rho=1.0))             # free triangle
    3
    >>> free_rigid_modes(su.truss2d(X, members, E=1.0, A=1.0, rho=1.0, fixed=[0]))  # pinned: supported
    0
    """
    import scipy.sparse as sp

    if model.points is None or np.any(model.full2free < 0):
        return 0
    try:
        R = rigid_body_shapes(model, model.dof_labels())
    except (ValueError, IndexError):
        return 0
    if not R.size:
        return 0
    U, s, _ = np.linalg.svd(R, full_matrices=False)
    Q = U[:, s > 1e-10 * max(float(s[0]), 1e-300)]
    K = model.K()
    scale = float(abs(K).sum(axis=1).max()) if sp.issparse(K) else float(np.abs(K).sum(axis=1).max())
    if not Q.shape[1] or scale == 0.0:
        return int(Q.shape[1])
    sv = np.linalg.svd(np.asarray(K @ Q), compute_uv=False)
    return int(np.sum(sv <= rtol * scale))
