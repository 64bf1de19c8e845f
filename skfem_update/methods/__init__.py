"""The update methods behind :func:`skfem_update.update`, one module each.

:mod:`.sbebe` (the paper's staggered loop, Eq. 13 / 24, with zooming Eq. 28-31), :mod:`.greedy`
(sparse residual-guided selection on the same modal force residuals), :mod:`.modal` (fit of the
modal properties themselves: frequencies and sensor shapes; sparse variant with a BIC stop),
:mod:`.regions` (localization of compact regions for continua from one linearization).
"""
