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
from functools import lru_cache
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import pint

# pint is imported, and its full registry built, only when a text needs it: importing pint costs about
# 0.2 s and building the registry 0.15 s more, which ``bt-lab validate`` should not pay for "10 mL".
# The units protocols use every day are read from ``FAST_UNITS`` instead; a test holds every entry to
# pint's own result, bit for bit (tests/test_units.py). Anything else (a wrong dimension, another unit,
# an error message) goes through pint as before.


def __getattr__(name: str) -> Any:
    """``ureg`` (the project's single pint ``UnitRegistry``; quantities from different registries do not
    mix) and ``Q_`` (its ``Quantity``), made on first use."""
    if name == "ureg":
        return _pint().ureg
    if name == "Q_":
        return _pint().ureg.Quantity
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class QuantityError(ValueError):
    """A quantity that cannot be used; ``str()`` is a message fit for the chemist."""


# dimension name -> (canonical unit, example)
DIMENSIONS: dict[str, tuple[str, str]] = {
    "volume": ("mL", "10 mL"),
    "duration": ("s", "30 s"),
    "temperature": ("degC", "45 degC"),
    "angle": ("rad", "30 deg"),
    "flow": ("mL/s", "0.8 mL/s"),
    "concentration": ("mM", "0.4 mM"),
    "length": ("m", "12 cm"),
}

#: unit text -> (dimension, factor, offset): the magnitude in the dimension's canonical unit is
#: ``number * factor + offset``, exactly as pint computes it (checked against pint by the tests)
FAST_UNITS: dict[str, tuple[str, float, float]] = {
    "mL": ("volume", 1.0, 0.0), "L": ("volume", 1000.0, 0.0), "uL": ("volume", 0.001, 0.0),
    "µL": ("volume", 0.001, 0.0),
    "s": ("duration", 1.0, 0.0), "min": ("duration", 60.0, 0.0), "h": ("duration", 3600.0, 0.0),
    "degC": ("temperature", 1.0, 0.0), "K": ("temperature", 1.0, -273.15),
    "rad": ("angle", 1.0, 0.0), "deg": ("angle", math.pi / 180.0, 0.0),
    "mL/s": ("flow", 1.0, 0.0), "mL/min": ("flow", 1.0 / 60.0, 0.0),
    "mM": ("concentration", 1.0, 0.0), "M": ("concentration", 1000.0, 0.0),
    "m": ("length", 1.0, 0.0), "cm": ("length", 0.01, 0.0), "mm": ("length", 0.001, 0.0),
}

# what a wrong quantity is, in words (for "got '10 s' (a duration)")
_KNOWN = [
    ("a volume", "mL"), ("a duration", "s"), ("a temperature", "K"), ("a length", "m"),
    ("a mass", "g"), ("a flow", "mL/s"), ("a concentration", "mM"),
    ("a mass concentration", "g/L"), ("a frequency", "Hz"), ("an amount of substance", "mol"),
    ("an area", "m**2"), ("a speed", "m/s"), ("a pressure", "Pa"), ("an electric potential", "V"),
    ("a current", "A"), ("a power", "W"), ("an energy", "J"),
]
_ANGLES = ("rad", "deg", "turn", "arcmin", "arcsec", "grad")


@lru_cache(maxsize=1)
def _pint() -> SimpleNamespace:
    """pint, its registry and the dimensionalities read from it (once, on first need)."""
    import pint

    ureg: pint.UnitRegistry = pint.UnitRegistry()
    dims = {name: ureg.parse_units(u).dimensionality
            for name, u in (("volume", "mL"), ("duration", "s"), ("temperature", "K"), ("angle", "rad"),
                            ("flow", "mL/s"), ("concentration", "mM"), ("length", "m"))}
    return SimpleNamespace(
        pint=pint, ureg=ureg, dimensionality=dims,
        angle_units={ureg.parse_units(u) for u in _ANGLES},
        known_dims=[(ureg.parse_units(u).dimensionality, words) for words, u in _KNOWN])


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
    p = _pint()
    dims = quantity.dimensionality
    if not dims:
        if quantity.units in p.angle_units:
            return "an angle"
        return "a plain number"
    for known, words in p.known_dims:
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
    fast = FAST_UNITS.get(unit_text)
    if fast is not None and fast[0] == dimension:
        _, factor, offset = fast
        value = number * factor if factor != 1.0 else number
        if offset:
            value = value + offset
        if not math.isfinite(value):
            raise QuantityError(f"{expected}, got '{text}' (not a finite number)")
        return value
    p = _pint()
    try:
        units = p.ureg.parse_units(unit_text)
        quantity = p.ureg.Quantity(number, units)
    except p.pint.errors.UndefinedUnitError:
        raise QuantityError(f"{expected}, got '{text}' (unknown unit '{unit_text}')") from None
    except Exception:  # pint raises assorted errors on odd unit expressions
        raise QuantityError(f"{expected}, got '{text}' (cannot read unit '{unit_text}')") from None
    if dimension == "angle":
        ok = quantity.units in p.angle_units
    else:
        ok = quantity.dimensionality == p.dimensionality[dimension]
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
