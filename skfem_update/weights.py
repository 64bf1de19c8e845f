"""Every weighting of the package's residuals, in one place.

* modal force residuals (the paper's objective, "sbebe" / "greedy"): one weight per mode,
  :func:`force_weights`;
* modal-property residuals (relative eigenvalue errors and normalized sensor-shape residuals of the
  paired modes, "modal", "modal-greedy", "regions", identifiability): :func:`modal_residual_weights`
  (measured standard deviations, or unit frequency weights and a shape weight),
  :func:`noise_weights` (measured standard deviations, or the assumed 0.1 % frequency and 1 % shape
  noise: a chi-square), :func:`default_modal_weighting` ("frequencies first" for few global
  parameters);
* weights from measured standard deviations (inverse relative variance per mode, frequency and
  shape entry): :func:`mode_weights`.

Relative eigenvalue errors have twice the relative standard deviation of the frequency, hence
``w_f = f / (2 s_f)``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .data.modal import ModalData

__all__ = ["force_weights", "modal_residual_weights", "shape_std_floored", "SHAPE_STD_FLOOR",
           "noise_weights", "default_modal_weighting", "FREQUENCIES_FIRST_SHAPE_WEIGHT",
           "has_std", "mode_weights", "ModeWeights"]


def has_std(data: ModalData) -> bool:
    """Both frequency and shape standard deviations are given (the residuals can be whitened)."""
    return data.frequency_std is not None and data.shape_std is not None


def force_weights(data: ModalData, kind: str | ArrayLike) -> np.ndarray:
    """Mode weights of the modal force residuals: "none" (1 per flexible mode), "relative" (each
    flexible mode divided by max(w_i^2, w_ref^2): its relative eigenvalue error) or an array (r,).

    Rigid-body modes (0 Hz) get weight 0: every element stiffness annihilates a rigid motion
    (dK_e v = 0) and w = 0 removes the mass term, so their columns of B vanish for exact data; with
    noisy shapes their residual K v is pure noise that the correction would otherwise "explain" by
    softening members. They are still expanded."""
    lam = data.eigenvalues
    rigid = data.frequencies_hz == 0
    if isinstance(kind, str):
        if kind == "none":
            return np.where(rigid, 0.0, 1.0)
        if kind == "relative":
            ref = lam[lam > 0].min() if np.any(lam > 0) else 1.0
            return np.where(rigid, 0.0, 1.0 / np.maximum(lam, ref))
        raise ValueError(f"weights must be 'relative', 'none', 'std' or an array, got {kind!r}")
    w = np.asarray(kind, dtype=float)
    if w.shape != lam.shape or np.any(w < 0) or not np.all(np.isfinite(w)):
        raise ValueError(f"weights must be {lam.size} finite non-negative values")
    return w



#: shape weight of the "frequencies first" default (see :func:`default_modal_weighting`)
FREQUENCIES_FIRST_SHAPE_WEIGHT = 0.01


def default_modal_weighting(data: ModalData) -> float:
    """Shape weight of ``update(method="auto")`` when it chose "modal" (few global parameters):
    frequencies first, shapes only to decide between parameter sets that fit them equally.

    Every paired mode's relative eigenvalue error weighs 1 and its normalized shape residual
    (squared norm = 1 - MAC) weighs ``FREQUENCIES_FIRST_SHAPE_WEIGHT`` = 0.01. Why, measured on
    the SMU bridge (real data, 17 substructure factors, 5 modes at 58 sensors, SMU bounds):

    * a model with model-form error cannot reach the measured shapes, only the frequencies
      (17 factors, 5 frequencies); whitening by the measured std (each of 58 shape entries by its
      std) lets the shapes swamp the frequencies: 14.8 % max frequency error, 13/17 factors on
      a bound, for a mean MAC 0.953 (nominal 0.956);
    * unit frequency weights and shape weight w trace a front: w = 0.005 and 0.01 give the
      same fit (0.262 % max error, mean MAC 0.931: the limit "frequencies only, shapes break the
      ties"), 0.05: 0.373 % / 0.932, 0.1: 0.447 % / 0.933, 0.2: 0.97 % / 0.934; 20 random starts
      at w = 0.1 found no better basin, and a constrained search (SLSQP, max error <= 0.25 %)
      found at most MAC 0.933;
    * std-whitened frequencies with small shape weights let the mode with the widest std drift
      (mode 5, 2 % std: 0.61 % error).

    The frequency std of these data is the test-to-test scatter (0.5-2 %), not the error of the
    identified mean, so it does not say how closely the model may follow the frequencies.
    """
    return FREQUENCIES_FIRST_SHAPE_WEIGHT


#: a shape standard deviation below this fraction of the median of its mode's positive ones is raised to it
SHAPE_STD_FLOOR = 0.1


def shape_std_floored(data: ModalData, floor: float = SHAPE_STD_FLOOR) -> np.ndarray:
    """``data.shape_std`` (n_M, r) with each entry raised to at least ``floor`` x the median of the
    positive std **of its own mode**.

    A zero entry (a normalization reference measured "exactly", as in SMU's data) would get an
    infinite weight; the floor bounds it. Taken per mode, the floor is scale-free: a mode's shape
    may come at any scale with its std scaled alike, and a mode measured much better than the
    others keeps its own weights. Rigid-body (0 Hz) modes, whose shape residuals are not fitted,
    get 1.

    Raises
    ------
    ValueError
        A flexible mode whose shape std is 0 at every sensor (no standard deviation to floor from;
        :class:`~skfem_update.data.modal.ModalData` refuses such data too).
    """
    S = np.asarray(data.shape_std, dtype=float)
    out = np.ones_like(S)
    flexible = np.asarray(data.frequencies_hz) > 0
    zero = [int(i) for i in np.flatnonzero(flexible & ~np.any(S > 0, axis=0))]
    if zero:
        raise ValueError(f"shape_std is 0 at every sensor for the flexible modes {[i + 1 for i in zero]}: a "
                         "standard deviation must be > 0 (leave shape_std out when unknown)")
    for i in np.flatnonzero(flexible):
        s = S[:, i]
        out[:, i] = np.maximum(s, floor * float(np.median(s[s > 0])))
    return out


def modal_residual_weights(data: ModalData, shape_weight: float = 1.0,
                           use_std: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(w_f (r,), w_s (n_M, r)) as described in the module docstring (``use_std=False``: unit
    frequency weights and ``shape_weight`` on the shapes, whatever the data's std).

    With standard deviations, ``w_f = f / (2 s_f)`` (each ``s_f`` floored at 0.1 x the median over
    the modes) and ``w_s = ||psi_m|| / s`` with ``s`` floored per mode (:func:`shape_std_floored`)."""
    f = data.frequencies_hz
    if use_std and data.frequency_std is not None:
        s = np.asarray(data.frequency_std, dtype=float)
        s = np.maximum(s, 0.1 * np.median(s[s > 0])) if np.any(s > 0) else np.ones_like(s)
        wf = np.where(f > 0, f / (2.0 * s), 0.0)
    else:
        wf = np.where(f > 0, 1.0, 0.0)
    norms = np.linalg.norm(data.shapes, axis=0)
    if use_std and data.shape_std is not None:
        ws = norms[None, :] / shape_std_floored(data)
    else:
        ws = np.full(data.shapes.shape, float(shape_weight))
    ws = ws * (f > 0)[None, :]
    return wf, ws


def noise_weights(data: ModalData, frequency_tol: float = 1e-3,
                  shape_tol: float = 1e-2) -> tuple[np.ndarray, np.ndarray]:
    """Whitening weights (w_f (r,), w_s (n_M, r)) from the measured standard deviations, or, where
    the data carry none, from assumed ones: ``frequency_tol`` relative frequency error (the relative
    eigenvalue error has twice that std) and ``shape_tol`` x each mode's largest entry (the same
    assumptions as :func:`skfem_update.discover`). With these the misfit is a chi-square and a new
    parameter must lower it by the BIC penalty to count."""
    f = data.frequencies_hz
    if data.frequency_std is not None:
        wf, _ = modal_residual_weights(data, use_std=True)
    else:
        wf = np.where(f > 0, 1.0 / (2.0 * frequency_tol), 0.0)
    norms = np.linalg.norm(data.shapes, axis=0)
    if data.shape_std is not None:
        _, ws = modal_residual_weights(data, use_std=True)
    else:
        big = np.max(np.abs(data.shapes), axis=0)
        ws = np.broadcast_to(norms / (shape_tol * np.where(big > 0, big, 1.0)), data.shapes.shape).copy()
        ws = ws * (f > 0)[None, :]
    return wf, ws


@dataclass(frozen=True, eq=False)
class ModeWeights:
    """Weights for updating residuals, from measured standard deviations (see :func:`mode_weights`).

    Attributes
    ----------
    frequency : ndarray (r,)
        Weight of each mode's relative frequency residual (mean 1).
    shape : ndarray (n_measured, r)
        Weight of each shape entry (mean 1 over all entries).
    mode : ndarray (r,)
        Weight of each mode's shape residual as a whole (mean 1).
    from_frequency_std, from_shape_std : bool
        Whether the weights come from data (False: no std given, weights are ones).
    """

    frequency: np.ndarray
    shape: np.ndarray
    mode: np.ndarray
    from_frequency_std: bool = False
    from_shape_std: bool = False


def _floored(std, floor):
    pos = std[std > 0]
    if pos.size == 0:
        return None
    return np.maximum(std, floor * float(np.median(pos)))


def mode_weights(data: ModalData, floor: float = 0.1) -> ModeWeights:
    """Inverse-variance weights from ``data.frequency_std`` and ``data.shape_std``.

    Convention
    ----------
    * Frequencies: the residual of mode ``i`` is taken relative, ``(f_a - f_m) / f_m``,
      so its variance is ``(sigma_f,i / f_i)^2`` and the weight is its inverse,
      normalized to mean 1 over the elastic modes. Rigid-body modes (``f = 0``) get
      weight 1 (the mean).
    * Shapes: entry ``(j, i)`` has relative standard deviation
      ``sigma_ji / max_j |phi_ji|`` (scale-free, as measured shapes have arbitrary
      scale); weights are the inverse variances normalized to mean 1 over all entries.
      The per-mode weight ``mode[i]`` is the inverse of the mode's mean relative
      variance, normalized to mean 1.
    * A standard deviation below ``floor`` times the median of the positive ones (over
      modes for frequencies, over all entries for shapes) is raised to that value, so a
      normalization reference entry (std exactly 0, as in SMU's data) does not get an
      infinite weight.
    * Without standard deviations the corresponding weights are all ones.

    Parameters
    ----------
    data : ModalData
    floor : float
        Relative floor of the standard deviations (see above), in (0, 1].

    Returns
    -------
    ModeWeights

    Examples
    --------
    >>> import numpy as np
    >>> from skfem_update import ModalData
    >>> d = ModalData(frequencies_hz=[10.0, 20.0], shapes=np.eye(2) + 0.1, dofs=[0, 1],
    ...               frequency_std=[0.1, 0.4])
    >>> w = mode_weights(d)
    >>> np.round(w.frequency, 3)             # relative std 1 % and 2 %: weights 4 : 1
    array([1.6, 0.4])
    >>> w.shape.tolist()
    [[1.0, 1.0], [1.0, 1.0]]
    """
    if not 0.0 < floor <= 1.0:
        raise ValueError(f"floor must be in (0, 1], got {floor}")
    f = np.asarray(data.frequencies_hz, dtype=float)
    S = np.asarray(data.shapes, dtype=float)
    r = f.size
    wf = np.ones(r)
    from_f = False
    if data.frequency_std is not None:
        el = f > 0
        sd = np.asarray(data.frequency_std, dtype=float)
        rel = np.zeros(r)
        rel[el] = sd[el] / f[el]
        fl = _floored(rel[el], floor) if np.any(el) else None
        if fl is not None:
            w = 1.0 / fl ** 2
            wf[el] = w / np.mean(w)
            from_f = True
    ws = np.ones_like(S)
    wm = np.ones(r)
    from_s = False
    if data.shape_std is not None:
        scale = np.max(np.abs(S), axis=0)
        rel = np.asarray(data.shape_std, dtype=float) / scale[None, :]
        fl = _floored(rel, floor)
        if fl is not None:
            w = 1.0 / fl ** 2
            ws = w / np.mean(w)
            m = 1.0 / np.mean(fl ** 2, axis=0)
            wm = m / np.mean(m)
            from_s = True
    return ModeWeights(frequency=wf, shape=ws, mode=wm, from_frequency_std=from_f, from_shape_std=from_s)
