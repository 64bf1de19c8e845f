"""Sensor labels as test software writes them: node and direction with a sign (``12:+X``, ``12Z-``, ``7:-3``).

Test-lab exports name a measured DOF by a node (point) and a direction along a global axis,
often with a sign: ``+Z`` is a sensor measuring ``uz``, ``-Z`` one measuring ``-uz`` (mounted
upside down, or a geometry whose axis points the other way). A ``-`` sensor's shape row is
negated so that every row is the component along the positive axis.
"""
from __future__ import annotations

import re

__all__ = ["parse_direction", "parse_dof_label"]

_AXES = {"x": "ux", "y": "uy", "z": "uz", "rx": "rx", "ry": "ry", "rz": "rz", "ux": "ux", "uy": "uy", "uz": "uz"}
_CODES = {1: "ux", 2: "uy", 3: "uz", 4: "rx", 5: "ry", 6: "rz"}
_AXIS = r"(?:[ur][xyz]|r?[xyz])"
_DIRECTION = re.compile(rf"^(?P<s1>[+-])?\s*(?P<axis>{_AXIS})\s*(?P<s2>[+-])?$", re.IGNORECASE)
_LABEL = re.compile(rf"^[A-Za-z_]*\s*[:._ ]?\s*(?P<node>\d+)\s*(?:[:._ ]\s*)?(?P<dir>[+-]?\s*{_AXIS}\s*[+-]?)$",
                    re.IGNORECASE)
_CODED = re.compile(r"^[A-Za-z_]*\s*[:._ ]?\s*(?P<node>\d+)\s*:\s*(?P<code>[+-]?[1-6])$")
_SUPPORTED = ("a node number and a direction: '12:+X', '12+X', '12X-', 'pt12:-RZ', '12:uy', or a UFF direction code "
              "'12:-3' (1-6: x, y, z, rx, ry, rz)")


def parse_direction(text: str, bare: bool = True):
    """``(dof_name, sign)`` of a direction such as ``+Z``, ``-uy``, ``RX-``; None if ``text`` is not one.

    Parameters
    ----------
    text : str
    bare : bool
        Accept a direction without a sign (``X``, ``uy``: sign +1). With ``bare=False`` only a
        signed direction (``+Z``, ``Z-``) or an upper-case axis (``X``, ``RZ``) is taken.

    Examples
    --------
    >>> parse_direction("-Z"), parse_direction("RX+"), parse_direction("uy"), parse_direction("w")
    (('uz', -1), ('rx', 1), ('uy', 1), None)
    """
    m = _DIRECTION.match(text.strip())
    if m is None or (m.group("s1") and m.group("s2")):
        return None
    signed = bool(m.group("s1") or m.group("s2"))
    if not bare and not signed and m.group("axis") != m.group("axis").upper():
        return None
    sign = -1 if "-" in (m.group("s1") or "") + (m.group("s2") or "") else 1
    return _AXES[m.group("axis").lower()], sign


def parse_dof_label(text: str) -> tuple:
    """``((node, dof_name), sign)`` of a sensor label such as ``'12:+X'``, ``'12Z-'`` or ``'12:-3'``.

    Raises
    ------
    ValueError
        The text is not such a label (the message lists the forms read).

    Examples
    --------
    >>> parse_dof_label("12:+X"), parse_dof_label("pt7 Z-"), parse_dof_label("3:-5")
    (((12, 'ux'), 1), ((7, 'uz'), -1), ((3, 'ry'), -1))
    """
    s = str(text).strip()
    m = _CODED.match(s)
    if m is not None:
        code = int(m.group("code"))
        return (int(m.group("node")), _CODES[abs(code)]), (-1 if code < 0 else 1)
    m = _LABEL.match(s)
    d = parse_direction(m.group("dir").replace(" ", "")) if m is not None else None
    if d is None:
        raise ValueError(f"sensor label {text!r} is not {_SUPPORTED}")
    return (int(m.group("node")), d[0]), d[1]
