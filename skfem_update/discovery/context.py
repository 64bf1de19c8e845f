"""What every step of :func:`~skfem_update.discovery.core.discover` shares, and what it finds: the
:class:`Context` (the data, the misfit, thresholds, the analytical model's base point) and the
named :class:`Effect`. Imports nothing of the other discovery modules, which all read these."""
from __future__ import annotations

import dataclasses
import time
import types
from dataclasses import dataclass

import numpy as np

__all__ = ["Context", "Effect"]


@dataclass(frozen=True)
class Effect:
    """A named missing effect.

    Attributes
    ----------
    kind : str
        One of :data:`skfem_update.EFFECT_KINDS`.
    location : tuple
        ``(node, dof_name)`` for springs, ``(node,)`` for a mass, ``(element,)`` for element effects
        (0-based indices, as everywhere in the API; ``description`` numbers elements from 1, as the
        reports and the paper do: element k is row k-1); the element indices of a region; ``(where,
        directions)`` (lumped) or ``(where, directions, "consistent")`` for an elastic support.
    magnitude : float
        Spring stiffness, point mass, or relative change of the element parameter (-1 = removed).
    units : str
        Units of ``magnitude`` (e.g. ``"lbf in/rad"``, ``"relative change of E"``).
    description : str
        The effect in plain words.
    score : float
        Share of the initial misfit (chi2) explained by the updated model, in [0, 1].
    parameter : str
        Name of the parameter that carries the effect in ``DiscoveryReport.updated_model``.
    runner_up : tuple of dict
        The next candidates (kind, location, bic, explained).
    """

    kind: str
    location: tuple
    magnitude: float
    units: str
    description: str
    score: float
    parameter: str = ""
    runner_up: tuple = ()

    def summary(self) -> dict:
        """JSON-ready dict of the effect."""
        d = dataclasses.asdict(self)
        d["location"] = list(self.location)
        d["runner_up"] = [dict(r) for r in self.runner_up]
        return d


class Context(types.SimpleNamespace):
    """What every step shares: the data, the misfit, thresholds, the analytical model's base point."""

    def consistent(self, ev: dict) -> bool:
        return float(ev["chi2"]) <= self.crit and self.zmax(ev) <= self.zcrit

    def zmax(self, ev: dict) -> float:
        ferr = ev["ferr"]
        return float(np.nanmax(np.abs(ferr) / self.misfit.sf)) if np.any(np.isfinite(ferr)) else np.inf

    def out_of_time(self) -> bool:
        return self.deadline is not None and time.perf_counter() > self.deadline
