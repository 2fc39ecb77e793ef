"""Readers for located values: each reads one field, reports a located problem when it is wrong.

Every reader takes the located node and a phrase naming the field for messages (``what``), adds a
problem to its ``Problems`` when the value is wrong and then returns ``INVALID``. A value that the
YAML loader already refused (``YRefused``) returns ``INVALID`` silently: its problem is reported.
"""

from __future__ import annotations

import difflib
import enum
import math
import re
from collections.abc import Iterable, Sequence
from typing import Final, Literal

from bt_lab.config.located import Mark, Problems, YMap, YNode, YRefused, YScalar, YSeq, describe_value, key_text
from bt_lab.config.units import QuantityError, example_for, format_quantity, parse_ph, parse_quantity


class _Invalid(enum.Enum):
    """The result of a reader whose value was wrong (already reported).

    A one-member enum so that ``value is INVALID`` narrows a ``T | _Invalid`` to ``T`` for mypy.
    """

    INVALID = "INVALID"

    def __repr__(self) -> str:
        return "INVALID"

    def __bool__(self) -> Literal[False]:
        return False


INVALID: Final = _Invalid.INVALID

NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+\-]*\Z")
"""Names of objects, reagents, relays, probes, vials: letters, digits, ``_ . + -``; no spaces."""


def suggest(word: str, choices: Iterable[str]) -> str:
    """`` (did you mean 'x'?)`` for the closest choice (the same word in other letter case first), or ``''``."""
    same = [c for c in sorted(set(choices)) if c.lower() == word.lower()]
    close = same or difflib.get_close_matches(word, sorted(set(choices)), n=1, cutoff=0.6)
    return f" (did you mean '{close[0]}'?)" if close else ""


def one_of(choices: Iterable[str]) -> str:
    items = sorted(set(choices))
    if not items:
        return "none"
    return ", ".join(items)


class Reader:
    """Field readers sharing one ``Problems`` collector."""

    def __init__(self, problems: Problems):
        self.problems = problems

    # -- structure ------------------------------------------------------------------------

    def mapping(self, node: YNode | None, what: str, allowed: Sequence[str],
                required: Sequence[str] = (), at: Mark | None = None) -> YMap | _Invalid:
        """``node`` as a mapping whose keys are all in ``allowed``; reports unknown keys (at the
        key, with a suggestion) and missing required keys (at ``at`` or the mapping)."""
        if node is None or isinstance(node, YRefused):
            return INVALID
        if not isinstance(node, YMap):
            self.problems.add(node, f"{what} must be a mapping of keys to values, "
                                    f"got {node.describe()}")
            return INVALID
        self.unknown_keys(node, what, allowed)
        for key in required:
            if key not in node:
                self.problems.add(at or node.mark, f"{what} is missing '{key}'")
        return node

    def unknown_keys(self, node: YMap, what: str, allowed: Sequence[str]) -> None:
        for k, _ in node.items:
            name = key_text(k)
            if name not in allowed:
                self.problems.add(k, f"unknown key '{name}' in {what}{suggest(name, allowed)}; "
                                     f"expected one of: {one_of(allowed)}")

    def sequence(self, node: YNode | None, what: str) -> YSeq | _Invalid:
        if node is None or isinstance(node, YRefused):
            return INVALID
        if not isinstance(node, YSeq):
            self.problems.add(node, f"{what} must be a list, got {node.describe()}")
            return INVALID
        return node

    # -- scalars ----------------------------------------------------------------------------

    def _scalar(self, node: YNode | None, what: str, expected: str):
        if node is None or isinstance(node, YRefused):
            return INVALID
        if not isinstance(node, YScalar):
            self.problems.add(node, f"{what} must be {expected}, got {node.describe()}")
            return INVALID
        return node

    def string(self, node: YNode | None, what: str, allow_empty: bool = False):
        s = self._scalar(node, what, "a text")
        if s is INVALID:
            return INVALID
        if not isinstance(s.value, str):
            self.problems.add(s, f"{what} must be a text, got {s.describe()}")
            return INVALID
        if not allow_empty and not s.value.strip():
            self.problems.add(s, f"{what} must not be empty")
            return INVALID
        return s.value

    def name(self, node: YNode | None, what: str):
        """A name (of an object, reagent...): letters, digits, ``_ . + -``, no spaces."""
        s = self._scalar(node, what, "a name")
        if s is INVALID:
            return INVALID
        value = s.value
        if not isinstance(value, str):
            if isinstance(value, int) and not isinstance(value, bool):
                value = s.text  # a name such as 1 is fine as text
            else:
                self.problems.add(s, f"{what} must be a name, got {s.describe()}")
                return INVALID
        if not NAME_PATTERN.match(value):
            self.problems.add(s, f"{what} must be a name (letters, digits, '_', '-', '.', no "
                                 f"spaces), got {describe_value(value)}")
            return INVALID
        return value

    def key_name(self, key: YScalar, what: str):
        return self.name(key, what)

    def integer(self, node: YNode | None, what: str, minimum: int | None = None,
                maximum: int | None = None):
        s = self._scalar(node, what, "a whole number")
        if s is INVALID:
            return INVALID
        v = s.value
        if isinstance(v, bool) or not isinstance(v, int):
            self.problems.add(s, f"{what} must be a whole number, got {s.describe()}")
            return INVALID
        if minimum is not None and v < minimum:
            self.problems.add(s, f"{what} must be at least {minimum}, got {v}")
            return INVALID
        if maximum is not None and v > maximum:
            self.problems.add(s, f"{what} must be at most {maximum}, got {v}")
            return INVALID
        return v

    def number(self, node: YNode | None, what: str, minimum: float | None = None,
               maximum: float | None = None, positive: bool = False):
        s = self._scalar(node, what, "a number")
        if s is INVALID:
            return INVALID
        v = s.value
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self.problems.add(s, f"{what} must be a number, got {s.describe()}")
            return INVALID
        v = float(v)
        if not math.isfinite(v):
            self.problems.add(s, f"{what} must be a finite number, got {s.text}")
            return INVALID
        if not self._in_range(s, what, v, minimum, maximum, positive, s.text):
            return INVALID
        return v

    def boolean(self, node: YNode | None, what: str):
        s = self._scalar(node, what, "true or false")
        if s is INVALID:
            return INVALID
        if not isinstance(s.value, bool):
            self.problems.add(s, f"{what} must be true or false, got {s.describe()}")
            return INVALID
        return s.value

    def choice(self, node: YNode | None, what: str, choices: Sequence[str]):
        s = self._scalar(node, what, f"one of: {', '.join(choices)}")
        if s is INVALID:
            return INVALID
        value = s.value if isinstance(s.value, str) else s.text
        if value not in choices:
            self.problems.add(s, f"{what} must be one of: {', '.join(choices)}; got "
                                 f"{describe_value(s.value)}{suggest(str(value), choices)}")
            return INVALID
        return value

    def quantity(self, node: YNode | None, what: str, dimension: str,
                 minimum: float | None = None, maximum: float | None = None,
                 positive: bool = False):
        """A quantity string, converted to the canonical unit of ``dimension``."""
        s = self._scalar(node, what, f"a {dimension} such as '{example_for(dimension)}'")
        if s is INVALID:
            return INVALID
        try:
            v = parse_quantity(s.value, dimension)
        except QuantityError as e:
            self.problems.add(s, f"{what}: {e}")
            return INVALID
        if not self._in_range(s, what, v, minimum, maximum, positive, str(s.value), dimension):
            return INVALID
        return v

    def ph(self, node: YNode | None, what: str):
        s = self._scalar(node, what, "a pH (a bare number such as 12)")
        if s is INVALID:
            return INVALID
        try:
            return parse_ph(s.value)
        except QuantityError as e:
            self.problems.add(s, f"{what}: {e}")
            return INVALID

    def _in_range(self, s: YScalar, what: str, v: float, minimum, maximum, positive,
                  shown: str, dimension: str | None = None) -> bool:
        """``v`` within its bounds, else a problem; ``dimension``: a quantity's, whose bounds are written
        with its unit (``720 h``, not ``2.592e+06``)."""

        def bound(x: float) -> str:
            return format_quantity(x, dimension) if dimension is not None else f"{x:g}"

        if positive and v <= 0:
            sign = "negative" if v < 0 else "zero"
            self.problems.add(s, f"{what} must be more than zero, got {shown} ({sign})")
            return False
        if minimum is not None and v < minimum:
            sign = " (negative)" if v < 0 and minimum == 0 else ""
            self.problems.add(s, f"{what} must not be less than {bound(minimum)}, got {shown}{sign}")
            return False
        if maximum is not None and v > maximum:
            self.problems.add(s, f"{what} must be at most {bound(maximum)}, got {shown}")
            return False
        return True

    def numbers(self, node: YNode | None, what: str, count: int):
        """A list of exactly ``count`` numbers (e.g. a position in metres)."""
        seq = self.sequence(node, what)
        if seq is INVALID:
            return INVALID
        if len(seq) != count:
            self.problems.add(seq, f"{what} must be a list of {count} numbers, got {len(seq)} "
                                   f"item{'s' if len(seq) != 1 else ''}")
            return INVALID
        values = [self.number(item, f"{what} item {i + 1}") for i, item in enumerate(seq)]
        if any(v is INVALID for v in values):
            return INVALID
        return values

    def quantities(self, node: YNode | None, what: str, count: int, dimension: str):
        seq = self.sequence(node, what)
        if seq is INVALID:
            return INVALID
        if len(seq) != count:
            self.problems.add(seq, f"{what} must be a list of {count} values such as "
                                   f"'{example_for(dimension)}', got {len(seq)} items")
            return INVALID
        values = [self.quantity(item, f"{what} item {i + 1}", dimension)
                  for i, item in enumerate(seq)]
        if any(v is INVALID for v in values):
            return INVALID
        return values
