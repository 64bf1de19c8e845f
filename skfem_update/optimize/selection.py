"""Model selection shared by the sparse searches: the Bayesian information criterion.

With ``N`` residuals and ``k`` parameters the BIC is ``N ln(RSS / N) + k ln N`` when the noise
variance is unknown (estimated from the residual itself: nothing is assumed about the noise), and
``RSS / sigma2 + k ln N`` when it is known (a whitened residual: ``sigma2 = 1``, RSS is chi2). A
further parameter pays when it lowers the BIC; :func:`bic_need` is the RSS decrease that makes
it pay.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["bic", "bic_need"]


def bic(rss: ArrayLike, n: int, k: ArrayLike, sigma2: float | None = None) -> float | np.ndarray:
    """The BIC of a fit with residual sum of squares ``rss`` (scalar or array), ``n`` residuals and
    ``k`` parameters; ``sigma2`` the known noise variance (None: estimated from ``rss``).

    Examples
    --------
    >>> bool(np.isclose(bic(2.0, 10, 1, sigma2=1.0), 2.0 + np.log(10)))
    True
    >>> bool(bic(1e-3, 100, 3) < bic(1.0, 100, 2))
    True
    """
    n = int(n)
    if n < 1:
        raise ValueError(f"bic needs at least one residual, got n={n}")
    rss = np.asarray(rss, dtype=float)
    if np.any(rss < 0):
        raise ValueError("bic: the residual sum of squares must be >= 0")
    pen = np.asarray(k, dtype=float) * np.log(max(n, 2))
    if sigma2 is not None:
        if not sigma2 > 0:
            raise ValueError(f"bic: the noise variance must be > 0, got {sigma2!r}")
        return rss / float(sigma2) + pen
    with np.errstate(divide="ignore"):
        return n * np.log(rss / n) + pen


def bic_need(rss: float, n: int, dk: float, sigma2: float | None = None) -> float:
    """The decrease of ``rss`` that ``dk`` more parameters must bring to lower the BIC:
    ``sigma2 dk ln N`` (known variance) or ``rss (1 - exp(-dk ln N / N))`` (variance estimated).

    Examples
    --------
    >>> need = bic_need(5.0, 50, 2.0)
    >>> bool(np.isclose(bic(5.0 - need, 50, 3), bic(5.0, 50, 1)))
    True
    """
    ln_n = np.log(max(int(n), 2))
    if sigma2 is not None:
        return float(sigma2) * dk * ln_n
    return float(rss) * -float(np.expm1(-dk * ln_n / int(n)))
