"""Missing-effect discovery (``su.discover``): library, screening, fitting, naming.

Modules: :mod:`.misfit` (residual vector, sensor labels), :mod:`.library` (candidate effects as
directions of K and M), :mod:`.linearize` (one linearization of the current model),
:mod:`.screening` (linearized ranking, regional patches), :mod:`.fitting` (Gauss-Newton strength
fits, held-out modes), :mod:`.naming` (words), :mod:`.core` (:func:`discover`).
"""
from .core import DiscoveryReport, Effect, discover
from .library import KINDS

EFFECT_KINDS = KINDS

__all__ = ["discover", "DiscoveryReport", "Effect", "KINDS", "EFFECT_KINDS"]
