"""Quantities with units: conversion to canonical units, dimension errors, pH."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from bt_lab.config import units
from bt_lab.config.units import QuantityError, format_quantity, parse_ph, parse_quantity, ureg


@pytest.mark.parametrize("text, dimension, expected", [
    ("10 mL", "volume", 10.0),
    ("10mL", "volume", 10.0),
    ("0.1 L", "volume", 100.0),
    ("250 uL", "volume", 0.25),
    ("1 h", "duration", 3600.0),
    ("30 min", "duration", 1800.0),
    ("2.5 s", "duration", 2.5),
    ("45 degC", "temperature", 45.0),
    ("318.15 K", "temperature", 45.0),
    ("113 degF", "temperature", 45.0),
    ("180 deg", "angle", math.pi),
    ("0.8 mL/s", "flow", 0.8),
    ("48 mL/min", "flow", 0.8),
    ("0.45 M", "concentration", 450.0),
    ("0.4 mM", "concentration", 0.4),
    ("12 cm", "length", 0.12),
])
def test_canonical_units(text, dimension, expected):
    assert parse_quantity(text, dimension) == pytest.approx(expected)


def test_wrong_dimension_says_what_was_expected_and_what_was_got():
    with pytest.raises(QuantityError) as e:
        parse_quantity("10 s", "volume")
    assert str(e.value) == "expected a volume such as '10 mL', got '10 s' (a duration)"


def test_bare_numbers_need_a_unit():
    with pytest.raises(QuantityError, match=r"needs its unit \(mL\?\)"):
        parse_quantity(10, "volume")
    with pytest.raises(QuantityError, match=r"needs its unit \(s\?\)"):
        parse_quantity("10", "duration")
    with pytest.raises(QuantityError, match=r"needs its unit \(deg\?\)"):
        parse_quantity(30, "angle")


def test_minutes_written_as_m_get_a_hint():
    with pytest.raises(QuantityError, match="for minutes write 'min'"):
        parse_quantity("30 m", "duration")


@pytest.mark.parametrize("text", ["ten mL", "10 blorbs", "mL", "", "1e999 mL", "10 mL;import os",
                                  True, None, "10 degC/s", "4 " + "m" * 200])
def test_bad_quantities_raise_quantity_error_only(text):
    with pytest.raises(QuantityError):
        parse_quantity(text, "volume")


def test_dimensionless_is_not_an_angle():
    with pytest.raises(QuantityError, match="a plain number"):
        parse_quantity("30 percent", "angle")


def test_offset_temperatures_are_absolute():
    # 0 degC is 273.15 K, not a difference of zero
    assert parse_quantity("0 K", "temperature") == pytest.approx(-273.15)


def test_ph_is_a_bare_number_in_range():
    assert parse_ph(12) == 12.0 and parse_ph(4.2) == 4.2
    for bad in ("12", "12 pH", True, None, 15, -0.1, float("nan")):
        with pytest.raises(QuantityError):
            parse_ph(bad)


def test_unknown_dimension_is_a_programming_error():
    with pytest.raises(ValueError):
        parse_quantity("1 mL", "mass-ish")


def test_format_quantity_round_trips_for_people():
    assert format_quantity(4.0, "volume") == "4 mL"
    assert format_quantity(3600.0, "duration") == "1 h"
    assert format_quantity(90.0, "duration") == "1.5 min"
    assert format_quantity(45.0, "temperature") == "45 degC"


@given(st.floats(min_value=0, max_value=1e6, allow_nan=False),
       st.sampled_from(["mL", "L", "uL"]))
def test_volume_conversion_matches_pint(value, unit):
    text = f"{value!r} {unit}"
    assert parse_quantity(text, "volume") == pytest.approx(
        ureg.Quantity(value, unit).to("mL").magnitude, rel=1e-12, abs=1e-12)


@given(st.floats(min_value=0, max_value=1e6, allow_nan=False), st.sampled_from(sorted(units.FAST_UNITS)))
def test_fast_units_are_pints_own_results_bit_for_bit(value, unit):
    dimension = units.FAST_UNITS[unit][0]
    expected = float(ureg.Quantity(value, ureg.parse_units(unit)).to(units.canonical_unit(dimension)).magnitude)
    assert parse_quantity(f"{value!r} {unit}", dimension) == expected


def test_a_fast_unit_of_another_dimension_still_gets_pints_words():
    with pytest.raises(QuantityError, match=r"got '3 min' \(a duration\)"):
        parse_quantity("3 min", "volume")
    assert parse_quantity("2 hour", "duration") == 7200.0  # not in the table: pint reads it
