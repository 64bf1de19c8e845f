"""Missing-effect discovery (``su.discover``): library, screening, fitting, naming.

Modules: :mod:`.library` (candidate effects as directions of K and M; :data:`EFFECT_KINDS`),
:mod:`.linearize` (one linearization of the current model), :mod:`.screening` (linearized ranking,
regional patches), :mod:`.fitting` (Gauss-Newton strength fits, held-out modes), :mod:`.naming`
(words), :mod:`.context` (what every step shares, the named :class:`Effect`), :mod:`.effects` (the
effects found so far: composing, joint fits, further effects, exchange), :mod:`.core` (:func:`discover`).
The noise-whitened misfit is
:class:`skfem_update.objective.WhitenedModalMisfit`.
"""
from .context import Effect
from .core import DiscoveryReport, discover
from .library import KINDS as EFFECT_KINDS

__all__ = ["discover", "DiscoveryReport", "Effect", "EFFECT_KINDS"]
