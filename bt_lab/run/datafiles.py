"""The run folder's data files, written by subscribers to the journal's event stream.

The journal (``run.journal.JournalRecorder``) publishes every event it writes; these subscribe to it:

- ``TitrationFile``: ``data/titration.csv``, ``total_dispensed_ml,measured_pH,pH_first_derivative,time_s,
  temperature_C`` (the paper's columns first), a row per pH ``measurement`` of a ``measure`` (the journal
  line carries the row's fields), led by the 0 mL row: the last pH read before the titrant's first dose
  (a ``repeat until pH`` checks it before the first round).
- ``ColourFile``: ``data/colour.csv``, ``time_s,vial,L,a,b,delta_e``, a row per image of a vial (its
  ``action_finished``).

A resumed run writes them again from the journal by handing them its events in order: the files then have
neither the duplicate nor the missing row a kill can leave. Numbers are written at the resolution of
``events.RESOLUTION`` (docs/runs.md, "Numbers").
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bt_lab.drivers.titration import TitrationCurve

from . import events as ev
from .events import ABSENT, RESOLUTION

__all__ = ["TITRATION_COLUMNS", "COLOUR_COLUMNS", "Titration", "TitrationFile", "ColourFile"]

TITRATION_COLUMNS = ["total_dispensed_ml", "measured_pH", "pH_first_derivative", "time_s", "temperature_C"]
COLOUR_COLUMNS = ["time_s", "vial", "L", "a", "b", "delta_e"]


def _r(value: Any, kind: str) -> Any:
    if value is None or value is ABSENT or value == "":
        return ""
    return round(float(value), RESOLUTION[kind])


class _Csv:
    """A CSV file written a row at a time, flushed after each (a kill loses at most the row being written).
    ``fresh``: start it again (a resumed run's rebuild); else append, with the header if it is new."""

    def __init__(self, path: Path, columns: list[str], fresh: bool = False):
        new = fresh or not path.exists() or path.stat().st_size == 0
        self._fh = open(path, "w" if fresh else "a", newline="", encoding="utf-8")
        self._writer = csv.writer(self._fh)
        if new:
            self._writer.writerow(columns)
            self._fh.flush()

    def write(self, rows: list[list]) -> None:
        if rows:
            self._writer.writerows(rows)
            self._fh.flush()

    def close(self) -> None:
        try:
            self._fh.close()
        except OSError:
            pass


@dataclass(frozen=True)
class _Before:
    """A pH read that is not a titration row (a condition's), with what had been dosed by then."""

    value: float
    time_s: float
    temperature_C: Any
    dosed: frozenset


class Titration:
    """What a titration row needs, followed from the event stream: the titrant (``titrant``, or the
    reagent dispensed last before a pH reading), the curve so far (``drivers.titration.TitrationCurve``),
    the last pH read before the titrant's first dose (the 0 mL row) and the last temperature read."""

    def __init__(self, titrant: str | None = None):
        self.titrant = titrant
        self.curve = TitrationCurve()
        self.last_reagent: str | None = None
        self._dosed: set[str] = set()
        self._before: _Before | None = None
        self._temperature: Any = ""

    def reagent(self) -> str | None:
        return self.titrant or self.last_reagent

    def _initial(self, reagent: str | None, total_ml: float) -> _Before | None:
        """The 0 mL row of a titration whose first dosed row this is, if a pH was read before any dose."""
        before = self._before
        if self.curve.rows or before is None or reagent is None or total_ml <= 0 or reagent in before.dosed:
            return None
        return before

    def row_fields(self, value: float, dispensed_ml: dict, temperature: Any, titrant: str | None = None) -> dict:
        """The titration fields of a ``measure``'s pH reading of ``value`` when ``dispensed_ml`` had been
        dispensed (the journal line carries them): ``total_dispensed_ml``, ``pH_first_derivative`` (from
        the row before, the 0 mL row included; ``""`` on the first), ``titrant``, ``temperature_C``."""
        reagent = titrant or self.reagent()  # a titrate's reading names its titrant
        total = _r(float(dispensed_ml.get(reagent, 0.0)) if reagent else 0.0, "total")
        ph = _r(value, "ph")
        initial = self._initial(reagent, total)
        if initial is not None:
            v0, p0 = 0.0, _r(initial.value, "ph")
            slope = (ph - p0) / (total - v0) if total > v0 else None
        else:
            slope = self.curve.slope_to(total, ph)
        return {"total_dispensed_ml": total, "pH_first_derivative": "" if slope is None else _r(slope, "derivative"),
                "titrant": reagent, "temperature_C": _r(temperature, "temperature")}

    def follow(self, e: ev.Event) -> list[list]:
        """Take one event; returns the titration rows it makes (none, one, or the 0 mL row and one)."""
        if isinstance(e, ev.ActionFinished):
            if e.kind == "dispense" and e.ok is not False and e.reagent:
                self.last_reagent = e.reagent
                self._dosed.add(e.reagent)
        elif isinstance(e, ev.DispenseCancelled):
            if float(e.volume_ml or 0.0) > 0 and e.reagent:
                self.last_reagent = e.reagent  # what a cut dose delivered is titrant too
                self._dosed.add(e.reagent)
        elif isinstance(e, ev.Measurement):
            when = e.time_s if e.time_s is not ABSENT else e.time
            if e.kind == "temperature":
                self._temperature = e.value
            elif e.kind == "ph" and e.total_dispensed_ml is ABSENT:
                self._before = _Before(float(e.value), float(when or 0.0), self._temperature,
                                       frozenset(self._dosed))
            elif e.kind == "ph":
                rows = []
                total = float(e.total_dispensed_ml)
                reagent = e.titrant if e.titrant is not ABSENT else self.reagent()
                initial = self._initial(reagent, total)
                if initial is not None:
                    self.curve.add(0.0, _r(initial.value, "ph"))
                    rows.append([0.0, _r(initial.value, "ph"), "", _r(initial.time_s, "time"),
                                 _r(initial.temperature_C, "temperature")])
                self.curve.add(total, float(e.value))
                derivative = e.pH_first_derivative if e.pH_first_derivative is not ABSENT else ""
                rows.append([_r(total, "total"), _r(e.value, "ph"), derivative, _r(when, "time"),
                             e.temperature_C if e.temperature_C is not ABSENT else ""])
                return rows
        return []


class TitrationFile:
    """``data/titration.csv``, a subscriber: ``titration.follow`` makes its rows."""

    EVENTS = (ev.ActionFinished, ev.DispenseCancelled, ev.Measurement)  # what ``follow`` reads

    def __init__(self, folder: Path, titration: Titration, fresh: bool = False):
        self.titration = titration
        self._csv = _Csv(Path(folder) / "data" / "titration.csv", TITRATION_COLUMNS, fresh)

    def __call__(self, e: ev.Event) -> None:
        self._csv.write(self.titration.follow(e))

    def close(self) -> None:
        self._csv.close()


class ColourFile:
    """``data/colour.csv``, a subscriber: a row per finished image of a vial."""

    EVENTS = (ev.ActionFinished,)

    def __init__(self, folder: Path, fresh: bool = False):
        self._csv = _Csv(Path(folder) / "data" / "colour.csv", COLOUR_COLUMNS, fresh)

    def __call__(self, e: ev.Event) -> None:
        if not isinstance(e, ev.ActionFinished) or e.kind != "image" or e.ok is False:
            return
        if e.vial is None or e.vial is ABSENT or e.L is ABSENT:
            return
        when = e.time_s if e.time_s is not ABSENT else e.time
        self._csv.write([[_r(when, "time"), e.vial, _r(e.L, "colour"), _r(e.a, "colour"), _r(e.b, "colour"),
                          _r(e.delta_e, "colour")]])

    def close(self) -> None:
        self._csv.close()
