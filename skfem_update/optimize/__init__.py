"""Solvers shared by the objectives: the one bounded Gauss-Newton step and acceptance loop, truncated
SVD (paper Eq. 25), bounded Levenberg-Marquardt,
the orthogonal-matching-pursuit screening of every sparse selection, and the BIC of model selection."""
from .selection import bic, bic_need
from .solvers import bounded_step, first_decrease, levenberg_marquardt, projected_gains, tsvd_solve

__all__ = ["bounded_step", "first_decrease", "levenberg_marquardt", "tsvd_solve", "projected_gains", "bic", "bic_need"]
