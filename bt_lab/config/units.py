"""Quantities with units, as chemists write them: ``"10 mL"``, ``"1 h"``, ``"45 degC"``.

One pint ``UnitRegistry`` (``ureg``) serves the whole project. ``parse_quantity(text, dimension)``
turns a string into a float in the dimension's canonical unit:

=============  ===============  ==================
dimension      canonical unit   example
=============  ===============  ==================
volume         mL               ``"10 mL"``
duration       s                ``"1 h"``
temperature    degC             ``"45 degC"``, ``"318.15 K"``
angle          rad              ``"30 deg"``
flow           mL/s             ``"0.8 mL/s"``
concentration  mM               ``"0.4 mM"``, ``"0.45 M"``
length         m                ``"12 cm"``
=============  ===============  ==================

A bare number is an error for a dimensioned field (which unit would it be?), and so is a wrong
dimension. Temperatures are absolute (an offset unit is converted as a temperature, not a
difference: ``"318.15 K"`` is 45 degC). pH is the one bare number: ``parse_ph(12)``, in [0, 14].
"""

from __future__ import annotations

import math
import re

import pint

ureg = pint.UnitRegistry()
"""The project's single unit registry; quantities from different registries do not mix."""

Q_ = ureg.Quantity


class QuantityError(ValueError):
    """A quantity that cannot be used; ``str()`` is a message fit for the chemist."""


# dimension name -> (canonical unit, example, pint dimensionality or None for angle)
DIMENSIONS: dict[str, tuple[str, str]] = {
    "volume": ("mL", "10 mL"),
    "duration": ("s", "30 s"),
    "temperature": ("degC", "45 degC"),
    "angle": ("rad", "30 deg"),
    "flow": ("mL/s", "0.8 mL/s"),
    "concentration": ("mM", "0.4 mM"),
    "length": ("m", "12 cm"),
}

_DIMENSIONALITY = {
    "volume": ureg.parse_units("mL").dimensionality,
    "duration": ureg.parse_units("s").dimensionality,
    "temperature": ureg.parse_units("K").dimensionality,
    "angle": ureg.parse_units("rad").dimensionality,
    "flow": ureg.parse_units("mL/s").dimensionality,
    "concentration": ureg.parse_units("mM").dimensionality,
    "length": ureg.parse_units("m").dimensionality,
}

_ANGLE_UNITS = {ureg.parse_units(u) for u in ("rad", "deg", "turn", "arcmin", "arcsec", "grad")}

# what a wrong quantity is, in words (for "got '10 s' (a duration)")
_KNOWN = [
    ("a volume", "mL"), ("a duration", "s"), ("a temperature", "K"), ("a length", "m"),
    ("a mass", "g"), ("a flow", "mL/s"), ("a concentration", "mM"),
    ("a mass concentration", "g/L"), ("a frequency", "Hz"), ("an amount of substance", "mol"),
    ("an area", "m**2"), ("a speed", "m/s"), ("a pressure", "Pa"), ("an electric potential", "V"),
    ("a current", "A"), ("a power", "W"), ("an energy", "J"),
]
_KNOWN_DIMS = [(ureg.parse_units(u).dimensionality, words) for words, u in _KNOWN]

_NUMBER_UNIT = re.compile(
    r"\s*(?P<number>[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(?P<unit>.*?)\s*\Z", re.S)
_UNIT_CHARS = re.compile(r"[A-Za-z0-9µμ°%/*^ ._·()\-]*\Z")
MAX_TEXT = 80


def example_for(dimension: str) -> str:
    """An example string for a dimension, e.g. ``'10 mL'``."""
    if dimension == "duration":
        return "30 s' or '1 h"
    return DIMENSIONS[dimension][1]


def canonical_unit(dimension: str) -> str:
    """The unit ``parse_quantity`` returns magnitudes in (``'mL'`` for volume...)."""
    return DIMENSIONS[dimension][0]


def what_is(quantity: pint.Quantity) -> str:
    """In words what kind of quantity this is: ``'a duration'``, ``'a volume'``..."""
    dims = quantity.dimensionality
    if not dims:
        if quantity.units in _ANGLE_UNITS:
            return "an angle"
        return "a plain number"
    for known, words in _KNOWN_DIMS:
        if dims == known:
            return words
    return f"units of {dims}"


def parse_quantity(text, dimension: str) -> float:
    """The magnitude of ``text`` in the canonical unit of ``dimension`` (see the module table).

    Raises ``QuantityError`` with a message such as
    ``expected a volume such as '10 mL', got '10 s' (a duration)``.
    """
    if dimension not in DIMENSIONS:
        raise ValueError(f"unknown dimension {dimension!r}; known: {', '.join(DIMENSIONS)}")
    unit, _ = DIMENSIONS[dimension]
    hint = "deg" if dimension == "angle" else unit
    example = example_for(dimension)
    article = "an" if dimension[0] in "aeiou" else "a"
    expected = f"expected {article} {dimension} such as '{example}'"
    if isinstance(text, bool) or text is None:
        raise QuantityError(f"{expected}, got {_shown(text)}")
    if isinstance(text, (int, float)):
        raise QuantityError(f"{expected}: a number needs its unit ({hint}?), got the bare number "
                            f"{_number(text)}")
    if not isinstance(text, str):
        raise QuantityError(f"{expected}, got {type(text).__name__}")
    if len(text) > MAX_TEXT:
        raise QuantityError(f"{expected}, got a text of {len(text)} characters")
    m = _NUMBER_UNIT.match(text)
    if m is None:
        raise QuantityError(f"{expected}, got '{text}' (not a number with a unit)")
    number = float(m.group("number"))
    unit_text = m.group("unit")
    if not math.isfinite(number):
        raise QuantityError(f"{expected}, got '{text}' (not a finite number)")
    if not unit_text:
        raise QuantityError(f"{expected}: a number needs its unit ({hint}?), got '{text}'")
    if not _UNIT_CHARS.match(unit_text):
        raise QuantityError(f"{expected}, got '{text}' (unknown unit '{unit_text}')")
    try:
        units = ureg.parse_units(unit_text)
        quantity = Q_(number, units)
    except pint.errors.UndefinedUnitError:
        raise QuantityError(f"{expected}, got '{text}' (unknown unit '{unit_text}')") from None
    except Exception:  # pint raises assorted errors on odd unit expressions
        raise QuantityError(f"{expected}, got '{text}' (cannot read unit '{unit_text}')") from None
    if dimension == "angle":
        ok = quantity.units in _ANGLE_UNITS
    else:
        ok = quantity.dimensionality == _DIMENSIONALITY[dimension]
    if not ok:
        hint = ""
        if dimension == "duration" and unit_text.strip() == "m":
            hint = "; for minutes write 'min'"
        raise QuantityError(f"{expected}, got '{text}' ({what_is(quantity)}{hint})")
    try:
        value = float(quantity.to(unit).magnitude)
    except Exception:
        raise QuantityError(f"{expected}, got '{text}' (cannot convert to {unit})") from None
    if not math.isfinite(value):
        raise QuantityError(f"{expected}, got '{text}' (not a finite number)")
    return value


PH_MIN, PH_MAX = 0.0, 14.0


def parse_ph(value) -> float:
    """A pH: a bare number in [0, 14] (``12``, ``4.2``); strings and units are errors."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        if isinstance(value, str):
            raise QuantityError(f"expected a pH as a bare number such as 12, got '{value}'")
        raise QuantityError(f"expected a pH as a bare number such as 12, got {_shown(value)}")
    v = float(value)
    if not math.isfinite(v) or not PH_MIN <= v <= PH_MAX:
        raise QuantityError(f"a pH is between 0 and 14, got {_number(value)}")
    return v


def format_quantity(value: float, dimension: str) -> str:
    """A canonical magnitude written back for people: ``4 mL``, ``1 h``, ``45 degC``."""
    unit = DIMENSIONS[dimension][0]
    if dimension == "duration":
        for size, name in ((3600.0, "h"), (60.0, "min")):
            if value >= size and (value / size) == round(value / size, 3):
                return f"{_number(round(value / size, 3))} {name}"
    if dimension == "angle":
        return f"{_number(round(math.degrees(value), 6))} deg"
    return f"{_number(round(value, 9))} {unit}"


def _number(x) -> str:
    if isinstance(x, float) and x.is_integer() and abs(x) < 1e15:
        return str(int(x))
    return repr(x) if isinstance(x, float) else str(x)


def _shown(value) -> str:
    if value is None:
        return "nothing"
    if isinstance(value, bool):
        return f"the boolean {str(value).lower()}"
    if isinstance(value, str):
        return f"'{value}'"
    return f"{type(value).__name__}"
