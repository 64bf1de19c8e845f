"""Complex mode shapes: how complex they are, and the real normal modes closest to them."""
from __future__ import annotations

import warnings

import numpy as np

__all__ = ["complex_to_real", "mode_complexity"]


def mode_complexity(psi) -> dict:
    """How far complex mode shapes are from real (normal) modes.

    For each column, the points ``(Re psi_j, Im psi_j)`` are decomposed along their
    principal directions (singular values ``s1 >= s2`` of ``[Re, Im]``):

    * ``mpc`` -- modal phase collinearity ``((s1^2 - s2^2) / (s1^2 + s2^2))^2`` (Pappa):
      1 for a real (or uniformly phase-rotated) mode, 0 for a fully complex one;
    * ``discarded`` -- fraction of the squared norm ``s2^2 / (s1^2 + s2^2)`` that
      :func:`complex_to_real` drops (0 ... 0.5);
    * ``phase_rad`` -- the rotation angle that maximizes the real part.

    Examples
    --------
    >>> import numpy as np
    >>> c = mode_complexity(np.exp(0.7j) * np.array([1.0, -2.0, 0.5]))
    >>> round(float(c["mpc"][0]), 12), round(float(c["discarded"][0]), 12)
    (1.0, 0.0)
    """
    P = np.asarray(psi)
    P2 = P[:, None] if P.ndim == 1 else P
    if P2.ndim != 2:
        raise ValueError(f"psi must be (n,) or (n, r), got shape {P.shape}")
    r = P2.shape[1]
    mpc, disc, phase = np.ones(r), np.zeros(r), np.zeros(r)
    for k in range(r):
        X = np.column_stack([P2[:, k].real, P2[:, k].imag]).astype(float)
        _, s, Vt = np.linalg.svd(X, full_matrices=False)
        e = s ** 2
        tot = float(e.sum())
        if tot == 0:
            raise ValueError(f"mode {k} is identically zero")
        mpc[k] = ((e[0] - e[1]) / tot) ** 2
        disc[k] = e[1] / tot
        phase[k] = np.arctan2(Vt[0, 1], Vt[0, 0])
    return {"mpc": mpc, "discarded": disc, "phase_rad": phase}


def complex_to_real(psi, return_info: bool = False):
    """Real normal modes from complex mode shapes.

    Each mode is rotated by the phase that maximizes its real part (the principal
    direction of the points ``(Re psi_j, Im psi_j)``), then the real part is kept. The
    sign is fixed so that the largest entry is positive. What this drops is reported by
    :func:`mode_complexity` (MPC and discarded fraction).

    Parameters
    ----------
    psi : array_like, (n,) or (n, r), complex or real
    return_info : bool
        Also return the :func:`mode_complexity` dict.

    Returns
    -------
    real : ndarray, same shape as ``psi``
    info : dict, only if ``return_info``

    Examples
    --------
    >>> import numpy as np
    >>> v = np.array([1.0, -2.0, 0.5])
    >>> re, info = complex_to_real(np.exp(2.0j) * v, return_info=True)
    >>> np.allclose(re, -v), round(float(info["mpc"][0]), 9)    # largest entry made positive
    (True, 1.0)
    """
    P = np.asarray(psi)
    one = P.ndim == 1
    P2 = P[:, None] if one else P
    if P2.ndim != 2:
        raise ValueError(f"psi must be (n,) or (n, r), got shape {P.shape}")
    if not np.all(np.isfinite(P2)):
        raise ValueError("psi contains NaN or inf")
    info = mode_complexity(P2)
    out = np.real(P2 * np.exp(-1j * info["phase_rad"])[None, :]) if np.iscomplexobj(P2) else P2.astype(float)
    big = np.argmax(np.abs(out), axis=0)
    sgn = np.sign(out[big, np.arange(out.shape[1])])
    out = out * np.where(sgn == 0, 1.0, sgn)
    out = out[:, 0] if one else out
    return (out, info) if return_info else out


def warn_complexity(info, where, threshold):
    """Warn (UserWarning) about modes whose complex-to-real conversion discarded more than ``threshold``.

    Parameters
    ----------
    info : dict
        :func:`mode_complexity` output.
    where : str
        The file (or other source) named in the message.
    threshold : float or None
        Discarded fraction above which a mode is reported; None: never warn.
    """
    if threshold is None:
        return
    bad = np.flatnonzero(info["discarded"] > threshold)
    if bad.size:
        desc = ", ".join(f"mode {k} (MPC {info['mpc'][k]:.3f}, {100 * info['discarded'][k]:.1f} % discarded)"
                         for k in bad)
        warnings.warn(f"{where}: complex mode shapes converted to real normal modes; strongly complex: {desc}",
                      UserWarning, stacklevel=3)
