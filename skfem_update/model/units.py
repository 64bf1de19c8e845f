"""Unit systems a user states for a model: names for reports and effect descriptions, never a conversion.

A model carries units only when its user gives them (:meth:`ParametricModel.from_forms`'s ``units=``):
the numbers are whatever the user's forms and parameters make them, and the names only say what they
are. Nothing here guesses a unit from the numbers.
"""
from __future__ import annotations

from collections.abc import Mapping

__all__ = ["UNIT_SYSTEMS", "unit_system"]

#: Named systems: consistent (force = mass length / time^2) sets in common use.
UNIT_SYSTEMS = {
    "SI": {"length": "m", "force": "N", "mass": "kg", "time": "s"},
    "mm-N-s": {"length": "mm", "force": "N", "mass": "t", "time": "s"},
    "in-lbf-s": {"length": "in", "force": "lbf", "mass": "lbf s^2/in", "time": "s"},
    "ft-lbf-s": {"length": "ft", "force": "lbf", "mass": "slug", "time": "s"},
}
_ALIASES = {"si": "SI", "m-n-s": "SI", "m-kg-s": "SI", "mks": "SI", "n-mm-s": "mm-N-s", "mm-n-s": "mm-N-s",
            "mm-t-s": "mm-N-s", "in-lbf-s": "in-lbf-s", "lbf-in-s": "in-lbf-s", "ips": "in-lbf-s",
            "ft-lbf-s": "ft-lbf-s", "lbf-ft-s": "ft-lbf-s"}
_KEYS = ("length", "force", "mass", "time")


def unit_system(units: str | Mapping[str, str]) -> dict:
    """The unit names of ``units``: a named system or a mapping of quantity -> unit name.

    Parameters
    ----------
    units : str or mapping
        A name from :data:`UNIT_SYSTEMS` (case-insensitive; e.g. ``"SI"``, ``"mm-N-s"``,
        ``"in-lbf-s"``), or a mapping with some of the keys ``"length"``, ``"force"``, ``"mass"``,
        ``"time"``. Missing quantities are left out, except that ``"force"`` is spelled from
        ``mass``, ``length`` and ``time`` when those three are given (``"kg m/s^2"``): a name
        derived from the user's own, not invented.

    Returns
    -------
    dict
        quantity -> unit name, only the quantities known.

    Raises
    ------
    ValueError
        An unknown system name or key, or a unit name that is not a non-empty string.

    Examples
    --------
    >>> unit_system("mm-N-s")["mass"]
    't'
    >>> unit_system({"length": "m", "force": "N"})
    {'length': 'm', 'force': 'N'}
    """
    if isinstance(units, str):
        key = units if units in UNIT_SYSTEMS else _ALIASES.get(units.strip().lower())
        if key is None:
            raise ValueError(f"unknown unit system {units!r}; known: {sorted(UNIT_SYSTEMS)} or a mapping "
                             f"with keys {list(_KEYS)}")
        return dict(UNIT_SYSTEMS[key])
    if not isinstance(units, Mapping):
        raise ValueError(f"units must be a system name or a mapping with keys {list(_KEYS)}, "  # noqa: TRY004
                         f"got {type(units).__name__}")
    bad = [k for k in units if k not in _KEYS]
    if bad:
        raise ValueError(f"unknown unit quantities {bad}; allowed: {list(_KEYS)}")
    out = {}
    for k in _KEYS:
        if k in units:
            v = units[k]
            if not isinstance(v, str) or not v.strip():
                raise ValueError(f"unit of {k!r} must be a non-empty string, got {v!r}")
            out[k] = v.strip()
    if not out:
        raise ValueError(f"units needs at least one of {list(_KEYS)}")
    if "force" not in out and {"mass", "length", "time"} <= set(out):
        out["force"] = f"{out['mass']} {out['length']}/{out['time']}^2"
    return out
