"""Reading a run folder for the report, leniently: a killed run leaves a torn last line or CSV row, and the
report must still be written.

Every journal line goes through one function, ``parse_line``; every other part of the report reads the
``RunFolder`` this module builds.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from .. import events as ev

__all__ = ["NotARunFolder", "RunFolder", "parse_line", "read_run", "as_float"]

#: the events that open a session of a run (its start, each resume)
SESSION_EVENTS = (ev.RunStarted, ev.RunResumed)


class NotARunFolder(ValueError):
    """The folder holds neither ``journal.jsonl`` nor ``summary.json``."""


@dataclass
class RunFolder:
    """What a run folder holds, read leniently.

    ``events``: the journal's complete lines, in order; ``torn_lines``: lines that were not JSON (a run
    killed mid-write leaves one at the end). ``summary``: ``summary.json`` or None (a killed run has
    none). ``titration``: rows of ``data/titration.csv`` as dicts of floats (``total_dispensed_ml``,
    ``measured_pH``, ``time_s``, ``temperature_C``; None where empty); ``colour``: rows of
    ``data/colour.csv`` (``time_s``, ``vial``, ``L``, ``a``, ``b``, ``delta_e``). ``t0``: the run clock at
    ``run_started`` (s)."""

    folder: Path
    events: list[ev.Event]
    torn_lines: int
    summary: dict | None
    titration: list[dict]
    colour: list[dict]
    bad_rows: int = 0
    t0: float = 0.0
    t_end: float = 0.0

    def of(self, *kinds: type[ev.Event]) -> list[ev.Event]:
        return [e for e in self.events if isinstance(e, kinds)]

    def first(self, kind: type[ev.Event]) -> ev.Event | None:
        for e in self.events:
            if isinstance(e, kind):
                return e
        return None

    def last(self, kind: type[ev.Event]) -> ev.Event | None:
        for e in reversed(self.events):
            if isinstance(e, kind):
                return e
        return None

    def rel(self, t) -> float:
        """Run-clock time ``t`` as seconds since the run started (a line without a time: 0)."""
        value = as_float(t)
        return 0.0 if value is None else value - self.t0


def as_float(text) -> float | None:
    """A finite float, or None (empty, not a number, infinite)."""
    if text is None or text == "":
        return None
    try:
        value = float(text)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


def parse_line(line: str) -> ev.Event | None:
    """One journal line as its typed event (``events.parse``), or None when it is not one (a torn last
    line, a stray value, a line missing a field its event requires). The one place the report reads a
    journal line."""
    try:
        return ev.parse(json.loads(line))
    except (json.JSONDecodeError, ev.EventError):
        return None


def _read_csv(path: Path, numeric: Iterable[str], required: Iterable[str]) -> tuple[list[dict], int]:
    """Rows of a CSV with a header; rows missing a required value (a torn last row) are counted, not kept."""
    if not path.exists():
        return [], 0
    rows, bad = [], 0
    with open(path, newline="", encoding="utf-8", errors="replace") as fh:
        for raw in csv.DictReader(fh):
            row = {k: raw.get(k) for k in raw if k is not None}
            for k in numeric:
                row[k] = as_float(row.get(k))
            if any(row.get(k) in (None, "") for k in required):
                bad += 1
                continue
            rows.append(row)
    return rows, bad


def _read_summary(path: Path) -> dict | None:
    if not path.exists():
        return None
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError):
        return None
    return summary if isinstance(summary, dict) else None


def read_run(folder) -> RunFolder:
    """Read a run folder. Raises ``NotARunFolder`` when it has no journal and no summary."""
    folder = Path(folder)
    journal = folder / "journal.jsonl"
    summary_path = folder / "summary.json"
    if not folder.is_dir():
        raise NotARunFolder(f"{folder}: no such directory")
    if not journal.exists() and not summary_path.exists():
        raise NotARunFolder(f"{folder}: not a run folder (no journal.jsonl or summary.json)")
    events: list[ev.Event] = []
    torn = 0
    if journal.exists():
        for line in journal.read_text(encoding="utf-8", errors="replace").splitlines():
            if not line.strip():
                continue
            event = parse_line(line)
            if event is None:
                torn += 1
            else:
                events.append(event)
    titration, bad_t = _read_csv(folder / "data" / "titration.csv",
                                 ("total_dispensed_ml", "measured_pH", "pH_first_derivative", "time_s",
                                  "temperature_C"), ("total_dispensed_ml", "measured_pH"))
    colour, bad_c = _read_csv(folder / "data" / "colour.csv", ("time_s", "L", "a", "b", "delta_e"),
                              ("time_s", "vial", "delta_e"))
    times = [t for t in (as_float(e.get("time")) for e in events) if t is not None]
    started = next((e for e in events if isinstance(e, ev.RunStarted)), None)
    t0 = as_float(started.get("time")) if started else None
    if t0 is None:
        t0 = min(times) if times else 0.0
    t_end = max(times) if times else t0
    return RunFolder(folder, events, torn, _read_summary(summary_path), titration, colour, bad_t + bad_c, t0,
                     t_end)
