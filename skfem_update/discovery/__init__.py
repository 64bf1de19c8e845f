"""Missing-effect discovery (``su.discover``): library, screening, fitting, naming.

Modules: :mod:`.library` (candidate effects as directions of K and M; :data:`EFFECT_KINDS`),
:mod:`.linearize` (one linearization of the current model), :mod:`.screening` (linearized ranking,
regional patches), :mod:`.fitting` (Gauss-Newton strength fits, held-out modes), :mod:`.naming`
(words), :mod:`.core` (:func:`discover`). The noise-whitened misfit is
:class:`skfem_update.objective.WhitenedModalMisfit`.
"""
from .core import DiscoveryReport, Effect, discover
from .library import KINDS as EFFECT_KINDS

__all__ = ["discover", "DiscoveryReport", "Effect", "EFFECT_KINDS"]
