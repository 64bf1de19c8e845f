"""Sparse linear algebra of the method: factorizations, expansion, sensitivities, low-rank updates.

Modules: :mod:`.factor` (every sparse factorization: SuperLU or MKL PARDISO), :mod:`.threads` (the
thread limits for small problems), :mod:`.expansion` (paper Eq. 15: the measured shapes expanded by
sparse least squares), :mod:`.sensitivity` (exact eigenvalue and mode-shape derivatives: Fox & Kapoor,
Nelson adjoint), :mod:`.lowrank` (Woodbury updates of kept expansion factorizations for trials that
move a few elements).
"""
