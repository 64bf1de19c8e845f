"""Compatibility module: ``skfem_update.discover`` is the package :mod:`skfem_update.discovery`.

``su.discover`` is the function (it shadows this module as an attribute of the package), so the
effect kinds are reachable as ``su.discover.KINDS``, ``su.KINDS`` and ``su.EFFECT_KINDS``.
"""
from .discovery import EFFECT_KINDS, KINDS, DiscoveryReport, Effect, discover  # noqa: F401
from .discovery.misfit import Misfit as _Misfit  # noqa: F401  (old private name)

__all__ = ["discover", "DiscoveryReport", "Effect", "KINDS", "EFFECT_KINDS"]
